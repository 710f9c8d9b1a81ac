"""Property tests: the netCDF archive round trip is exact for random datasets.

``open_dataset(to_netcdf(ds, path)).identical(ds)`` for random field and
tracks datasets from :mod:`granflow.testing.strategies` (random shapes,
NaNs, ``run``/``time`` dimensions, extra variables, attributes of every
netCDF-awkward type), and for scenes through TOML.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import granflow
from granflow.testing import strategies as gst

_SETTINGS = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow,
                                                         HealthCheck.data_too_large]}


def _round_trip(ds: xr.Dataset) -> xr.Dataset:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "archive.nc"
        granflow.to_netcdf(ds, path)
        back = granflow.open_dataset(path)
        leftovers = sorted(p.name for p in Path(tmp).iterdir())
    assert leftovers == ["archive.nc"], leftovers  # no temporary files left behind
    return back


def _assert_identical(back: xr.Dataset, ds: xr.Dataset) -> None:
    assert back.identical(ds), xr.testing.assert_identical(back, ds)
    for name in ds.attrs:  # attribute types too (identical compares values)
        assert type(back.attrs[name]) is type(ds.attrs[name]), name
    for name, var in ds.variables.items():
        assert back[name].dtype == var.dtype, name


@settings(max_examples=40, **_SETTINGS)
@given(gst.field_datasets())
def test_field_round_trip_is_exact(ds: xr.Dataset) -> None:
    _assert_identical(_round_trip(ds), ds)


@settings(max_examples=40, **_SETTINGS)
@given(gst.tracks_datasets())
def test_tracks_round_trip_is_exact(ds: xr.Dataset) -> None:
    _assert_identical(_round_trip(ds), ds)


@settings(max_examples=40, **_SETTINGS)
@given(gst.scenes())
def test_scene_round_trips_through_toml_and_attrs(scene: granflow.Scene) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        back = granflow.Scene.from_toml(scene.to_toml(Path(tmp) / "scene.toml"))
    assert back == scene
    assert granflow.Scene.from_attrs(scene.to_attrs()) == scene


@settings(max_examples=20, **_SETTINGS)
@given(gst.field_datasets(), st.integers(0, 2))
def test_a_second_round_trip_changes_nothing(ds: xr.Dataset, extra: int) -> None:
    once = _round_trip(ds)
    again = once
    for _ in range(extra + 1):
        again = _round_trip(again)
    _assert_identical(again, ds)


@pytest.mark.slow
@settings(max_examples=300, **_SETTINGS)
@given(st.one_of(gst.field_datasets(max_side=8), gst.tracks_datasets(max_side=8)))
def test_round_trip_is_exact_many(ds: xr.Dataset) -> None:
    _assert_identical(_round_trip(ds), ds)


def test_solved_field_round_trips(tmp_path: Path) -> None:
    scene = granflow.scenes.choi2005("hopper", angle=45, tol=1e-2)
    ds = granflow.solve(scene, "kinematic")
    back = granflow.open_dataset(granflow.to_netcdf(ds, tmp_path / "hopper.nc"))
    _assert_identical(back, ds)
    assert np.isnan(back["v"].values).any()  # NaN outside the funnel walls survives
