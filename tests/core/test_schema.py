from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

import granflow
from granflow import SchemaError, field_dataset, tracks_dataset, validate
from granflow.core.presets import choi2005
from granflow.core.schema import SCHEMA_VERSION

X = np.linspace(-0.1, 0.1, 11)
Z = np.array([0.01, 0.03, 0.05])


@pytest.fixture
def scene():
    return choi2005()


def test_field_dataset_dims_units_and_attrs(scene):
    v = np.ones((2, 4, 3, 11))
    ds = field_dataset(X, Z, v, 0 * v, run=[0, 1], time=np.arange(4.0), scene=scene,
                       psi=np.zeros_like(v), count=np.ones(v.shape, dtype=int))
    assert ds["v"].dims == ("run", "time", "z", "x")
    assert ds["v"].attrs["units"] == "m s-1"
    assert ds["psi"].attrs["units"] == "m2 s-1"
    assert ds["count"].dtype.kind == "i"
    assert ds["z"].attrs["positive"] == "up"
    assert ds.attrs["Conventions"] == "CF-1.10"
    assert ds.attrs["granflow_kind"] == "field"
    assert ds.attrs["granflow_schema_version"] == SCHEMA_VERSION
    assert granflow.Scene.from_attrs(ds.attrs) == scene
    assert ds.granflow.scene() == scene


def test_leading_dims_only_when_given(scene):
    ds = field_dataset(X, Z, np.ones((3, 11)), scene=scene)
    assert ds["v"].dims == ("z", "x")
    assert "u" not in ds


def test_tracks_dataset(scene):
    x = np.zeros((2, 5, 7))
    ds = tracks_dataset(x, x + 0.1, np.arange(7) / 125, run=[0, 1], scene=scene)
    assert ds["x"].dims == ("run", "particle", "time")
    assert ds.attrs["featureType"] == "trajectory"
    assert ds["particle"].attrs["cf_role"] == "trajectory_id"
    np.testing.assert_array_equal(ds["particle"], np.arange(5))


def test_extra_variables(scene):
    extra = xr.DataArray(np.ones((3, 11)), dims=("z", "x"), attrs={"units": "s-1"})
    ds = field_dataset(X, Z, np.ones((3, 11)), scene=scene, shear=extra)
    assert ds["shear"].attrs["units"] == "s-1"
    with pytest.raises(SchemaError, match="variable 'shear' has no 'units'"):
        field_dataset(X, Z, np.ones((3, 11)), scene=scene, shear=extra.drop_attrs())
    with pytest.raises(SchemaError, match="unknown variable 'pressure'"):
        field_dataset(X, Z, np.ones((3, 11)), scene=scene, pressure=np.ones((3, 11)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"v": np.ones((3, 10))}, r"variable 'v' must have shape \(3, 11\)"),
        ({"u": np.ones((2, 11))}, r"variable 'u' must have shape"),
        ({"x": X[::-1]}, "coordinate 'x' must be strictly increasing"),
        ({"z": [0.01, np.nan, 0.05]}, "coordinate 'z' has NaN"),
        ({"v": -np.ones((3, 11))}, "variable 'v' .* negative beyond round-off"),
        ({"run": [0.5]}, "coordinate 'run' must hold integers"),
        ({"v": np.full((3, 11), "a")}, "variable 'v' must be numeric"),
        ({"scene": None}, "scene must be a granflow.Scene"),
        ({"scene": {}}, "dataset has no scene"),
    ],
)
def test_bad_field_input(scene, kwargs, match):
    args = {"x": X, "z": Z, "v": np.ones((3, 11)), "scene": scene, **kwargs}
    if "run" in kwargs:
        args["v"] = np.ones((1, 3, 11))
    with pytest.raises(SchemaError, match=match):
        field_dataset(**args)


def test_validate_lists_every_problem(scene):
    ds = field_dataset(X, Z, np.ones((3, 11)), scene=scene)
    bad = ds.drop_vars("v").assign(u=ds["x"] * 0 + ds["z"] * 0)
    bad.attrs = {k: v for k, v in ds.attrs.items() if k != "scene_flow_rate"}
    bad.attrs["granflow_schema_version"] = 99
    bad["z"].attrs["units"] = "cm"
    with pytest.raises(SchemaError) as info:
        validate(bad)
    text = str(info.value)
    assert "6 problem(s)" in text
    assert "variable 'u' has dims ('x', 'z'); expected ('z', 'x')" in text
    assert "variable 'u' must have units 'm s-1', got 'm'" in text
    assert "newer than this granflow" in text
    assert "scene_flow_rate" in text
    assert "coordinate 'z' must have units 'm', got 'cm'" in text
    assert "variable 'v' is missing" in text


def test_validate_kind_and_type(scene):
    with pytest.raises(SchemaError, match="expected an xarray.Dataset"):
        validate(np.ones(3))
    with pytest.raises(SchemaError, match="granflow_kind"):
        validate(xr.Dataset())
    ds = field_dataset(X, Z, np.ones((3, 11)), scene=scene)
    ds.attrs["granflow_schema_version"] = "one"
    with pytest.raises(SchemaError, match="must be an integer"):
        validate(ds)


def test_negative_v_within_noise_is_accepted(scene):
    v = np.ones((3, 11))
    v[0, 0] = -0.01
    std = np.full((3, 11), 0.05)
    count = np.full((3, 11), 25)
    field_dataset(X, Z, v, scene=scene, v_std=std, count=count)
    v[0, 0] = -1e-15  # round-off
    field_dataset(X, Z, v, scene=scene)


def test_tracks_problems(scene):
    with pytest.raises(SchemaError, match="coordinate 'particle' has duplicate"):
        tracks_dataset(np.zeros((2, 3)), np.zeros((2, 3)), [0, 1, 2], particle=[4, 4], scene=scene)
    with pytest.raises(SchemaError, match="coordinate 'time' must be strictly increasing"):
        tracks_dataset(np.zeros((2, 3)), np.zeros((2, 3)), [0, 2, 1], scene=scene)
    ds = tracks_dataset(np.zeros((2, 3)), np.zeros((2, 3)), [0, 1, 2], scene=scene)
    del ds.attrs["featureType"]
    with pytest.raises(SchemaError, match="featureType"):
        validate(ds)
