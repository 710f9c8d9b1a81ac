"""Ingestion of trackpy-shaped DataFrames and SI arrays (granflow.ingest)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import granflow
from granflow.analysis.ingest import tracks_from_arrays, tracks_from_dataframe, tracks_to_dataframe

PX = 3.0e-3 / 7.7  # the paper's calibration: d = 7.7 px
FPS = 125.0
ORIFICE = (128.0, 1280.0)  # orifice centre in a 256 x 1280 px image (bottom middle)


@pytest.fixture
def scene() -> granflow.Scene:
    return granflow.scenes.choi2005()


def trackpy_frame(rng: np.random.Generator, n: int = 20, frames: int = 15,
                  run: int | None = None) -> pd.DataFrame:
    """A trackpy-like table: particles falling in pixels (y grows downward), some unseen."""
    rows = []
    for p in range(n):
        x0 = rng.uniform(20, 236)
        y0 = rng.uniform(200, 900)
        for f in range(frames):
            if rng.random() < 0.1:
                continue  # not detected in this frame
            rows.append({"y": y0 + 0.4 * f + rng.normal(0, 0.05), "x": x0 + rng.normal(0, 0.05),
                         "mass": 100.0, "frame": f + 3, "particle": 10 * p + 7})
    df = pd.DataFrame(rows)
    if run is not None:
        df["run"] = run
    return df


def test_conversion_to_si(scene):
    df = pd.DataFrame({"x": [128.0, 138.0], "y": [1280.0, 1180.0], "frame": [0, 1],
                       "particle": [5, 5]})
    ds = tracks_from_dataframe(df, pixel_size=PX, frame_rate=FPS, orifice_px=ORIFICE, scene=scene)
    assert ds.attrs["granflow_kind"] == "tracks"
    np.testing.assert_allclose(ds["x"].values, [[0.0, 10 * PX]])
    np.testing.assert_allclose(ds["z"].values, [[0.0, 100 * PX]])  # image y down -> z up
    np.testing.assert_allclose(ds["time"].values, [0.0, 1 / FPS])
    assert ds["particle"].values.tolist() == [5]


def test_dataframe_round_trip(scene, rng):
    df = trackpy_frame(rng)
    ds = tracks_from_dataframe(df, pixel_size=PX, frame_rate=FPS, orifice_px=ORIFICE, scene=scene)
    assert ds.sizes["particle"] == 20 and ds.sizes["time"] == 15
    assert int(ds["x"].notnull().sum()) == len(df)
    back = tracks_to_dataframe(ds)
    want = df.sort_values(["frame", "particle"]).reset_index(drop=True)
    assert list(back.columns) == ["x", "y", "frame", "particle"]
    np.testing.assert_array_equal(back["frame"], want["frame"])
    np.testing.assert_array_equal(back["particle"], want["particle"])
    np.testing.assert_allclose(back["x"], want["x"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(back["y"], want["y"], rtol=0, atol=1e-9)


def test_dataframe_round_trip_with_runs(scene, rng):
    df = pd.concat([trackpy_frame(rng, run=r) for r in (1, 2, 3)], ignore_index=True)
    ds = tracks_from_dataframe(df, pixel_size=PX, frame_rate=FPS, orifice_px=ORIFICE, scene=scene)
    assert ds["x"].dims == ("run", "particle", "time")
    assert ds["run"].values.tolist() == [1, 2, 3]
    back = tracks_to_dataframe(ds)
    want = df.sort_values(["run", "frame", "particle"]).reset_index(drop=True)
    for col in ("run", "frame", "particle"):
        np.testing.assert_array_equal(back[col], want[col])
    np.testing.assert_allclose(back[["x", "y"]], want[["x", "y"]], atol=1e-9)


def test_missing_columns(scene):
    df = pd.DataFrame({"x": [1.0], "y": [1.0], "frame": [0]})
    with pytest.raises(granflow.SchemaError, match=r"missing column\(s\) \['particle'\]"):
        tracks_from_dataframe(df, pixel_size=PX, frame_rate=FPS, orifice_px=ORIFICE, scene=scene)


def _base() -> pd.DataFrame:
    return pd.DataFrame({"x": [128.0, 129.0, 130.0, 100.0], "y": [1000.0, 999.0, 998.0, 900.0],
                         "frame": [0, 1, 2, 0], "particle": [1, 1, 1, 2]})


def _ingest(df, scene, **kw):
    return tracks_from_dataframe(df, pixel_size=PX, frame_rate=FPS, orifice_px=ORIFICE,
                                 scene=scene, **kw)


@pytest.mark.parametrize(
    ("edit", "match", "reason"),
    [
        (lambda df: df.assign(frame=[0, 1.5, 2, 0]), r"column 'frame' must hold whole.*1\.5",
         "non-integer frame"),
        (lambda df: df.assign(particle=[1, 1, 1, np.nan]), r"column 'particle' must hold whole",
         "non-integer particle"),
        (lambda df: df.assign(x=[128.0, np.nan, 130.0, 100.0]), r"column 'x' must be finite.*nan",
         "non-finite x"),
        (lambda df: df.assign(y=[1000.0, np.inf, 998.0, 900.0]), r"column 'y' must be finite.*inf",
         "non-finite y"),
        (lambda df: df.assign(frame=[0, 1, 1, 0]), r"each \(particle, frame\) must appear once",
         "duplicate (particle, frame)"),
        (lambda df: df.assign(x=[128.0, 129.0, 130.0, 400.0]), r"outside the silo",
         "outside container"),
        (lambda df: df.assign(y=[1000.0, 999.0, 998.0, 1300.0]), r"outside the silo",
         "outside container"),
    ],
)
def test_bad_rows_raise_or_drop(scene, edit, match, reason):
    df = edit(_base())
    with pytest.raises(granflow.SchemaError, match=match):
        _ingest(df, scene)
    ds, report = _ingest(df, scene, drop_invalid=True)
    assert set(report["reason"]) == {reason}
    assert len(report) == (2 if reason.startswith("duplicate") else 1)
    assert json.loads(ds.attrs["granflow_dropped"]) == {reason: len(report)}
    assert int(ds["x"].notnull().sum()) == 4 - len(report)


def test_error_names_rows(scene):
    df = _base().assign(x=[128.0, 129.0, 130.0, 400.0])
    with pytest.raises(granflow.SchemaError, match=r"1 row\(s\) \[3\]"):
        _ingest(df, scene)


def test_position_tolerance_is_half_a_grain(scene):
    d_px = scene.grain_diameter / PX
    left_wall_px = ORIFICE[0] - 0.1 / PX
    ok = _base().assign(x=[128.0, 129.0, 130.0, left_wall_px - 0.45 * d_px])
    assert int(_ingest(ok, scene)["x"].notnull().sum()) == 4
    bad = _base().assign(x=[128.0, 129.0, 130.0, left_wall_px - 0.55 * d_px])
    with pytest.raises(granflow.SchemaError, match="outside"):
        _ingest(bad, scene)


@pytest.mark.parametrize(("kw", "name"), [({"pixel_size": 0.0}, "pixel_size"),
                                          ({"frame_rate": -1.0}, "frame_rate"),
                                          ({"orifice_px": (np.nan, 3.0)}, "orifice_px")])
def test_bad_calibration(scene, kw, name):
    args = {"pixel_size": PX, "frame_rate": FPS, "orifice_px": ORIFICE, **kw}
    with pytest.raises(granflow.SchemaError, match=name):
        tracks_from_dataframe(_base(), scene=scene, **args)


def test_arrays_validate_and_drop(scene):
    x = np.array([[0.0, 0.001, np.inf], [0.01, np.nan, 0.5]])
    z = np.array([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]])
    t = np.arange(3) / FPS
    with pytest.raises(granflow.SchemaError, match=r"'x' must be finite.*particle=0, time=2"):
        tracks_from_arrays(x, z, t, scene=scene)
    ds, report = tracks_from_arrays(x, z, t, scene=scene, drop_invalid=True)
    want = ["NaN in only one of x, z", "infinite x", "outside container"]
    assert sorted(report["reason"]) == want
    assert int(ds["x"].notnull().sum()) == 3
    assert np.isnan(ds["x"].values[1, 2]) and np.isnan(ds["z"].values[1, 2])


def test_arrays_shape_errors(scene):
    with pytest.raises(granflow.SchemaError, match="same shape"):
        tracks_from_arrays(np.zeros((2, 3)), np.zeros((2, 4)), np.arange(3), scene=scene)
    with pytest.raises(granflow.SchemaError, match="strictly increasing"):
        tracks_from_arrays(np.zeros((2, 3)), np.full((2, 3), 0.1), [0, 2, 1], scene=scene)


def test_to_dataframe_needs_tracks(scene):
    field = granflow.field_dataset([0.0], [0.1], [[1.0]], scene=scene)
    with pytest.raises(granflow.SchemaError, match="needs a granflow tracks dataset"):
        tracks_to_dataframe(field)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8), frames=st.integers(1, 6),
       runs=st.sampled_from([None, (0,), (2, 5)]))
def test_round_trip_property(seed, n, frames, runs):
    """Any set of distinct (run, particle, frame) rows inside the silo round-trips."""
    scene = granflow.scenes.choi2005()
    rng = np.random.default_rng(seed)
    keys = [(r, p, f) for r in (runs or (None,)) for p in range(n) for f in range(frames)]
    keep = [k for k in keys if rng.random() < 0.7] or keys[:1]
    df = pd.DataFrame({
        "x": rng.uniform(0.5, 255.5, len(keep)),
        "y": rng.uniform(1.0, 1279.0, len(keep)),
        "frame": [k[2] * 2 + 1 for k in keep],
        "particle": [k[1] * 3 for k in keep],
    })
    if runs is not None:
        df["run"] = [k[0] for k in keep]
    ds = _ingest(df, scene)
    back = tracks_to_dataframe(ds)
    sort = (["run"] if runs is not None else []) + ["frame", "particle"]
    want = df.sort_values(sort).reset_index(drop=True)
    np.testing.assert_array_equal(back[sort], want[sort])
    np.testing.assert_allclose(back[["x", "y"]], want[["x", "y"]], atol=1e-9)


def test_arrays_in_grain_diameters_and_tau_float32(scene):
    """Issue 17: a LAMMPS-style record in d and tau (float32) is stored in SI."""
    d = scene.grain_diameter
    tau = np.sqrt(d / 9.81)
    t = (np.arange(5) * 0.5).astype(np.float32)
    x = np.array([[1.0, 1.1, 1.2, 1.3, 1.4], [-3.0, -3.0, -3.0, -3.0, 500.0]], np.float32)
    z = np.array([[40.0, 39.5, 39.0, 38.5, 38.0], [20.0, 19.0, 18.0, 17.0, 16.0]], np.float32)
    units = {"length": "d", "time": "tau"}
    with pytest.raises(granflow.SchemaError, match=r"outside the silo .*particle=1, time=4"):
        tracks_from_arrays(x, z, t, scene=scene, units=units)
    ds, report = tracks_from_arrays(x, z, t, scene=scene, units=units, drop_invalid=True)
    eps = np.finfo(float).eps
    np.testing.assert_allclose(ds["time"].values, t.astype(float) * tau, rtol=4 * eps)
    want = z.astype(float) * d
    want[1, 4] = np.nan  # dropped
    np.testing.assert_allclose(ds["z"].values, want, rtol=4 * eps)
    assert ds["x"].dtype == np.float64
    assert ds["x"].attrs["granflow_original_units"] == "d"
    assert ds["time"].attrs["granflow_original_units"] == "tau"
    assert json.loads(ds.attrs["granflow_unit_calibration"]) == {"grain_diameter": d, "g": 9.81}
    # the report is in SI, like the dataset
    assert report["x"].tolist() == pytest.approx([500.0 * d], rel=4 * eps)
    assert report["time"].tolist() == pytest.approx([2.0 * tau], rel=4 * eps)
    with pytest.raises(granflow.SchemaError, match="no frame_rate was given"):
        tracks_from_arrays(x, z, t, scene=scene, units={"time": "frame"})
