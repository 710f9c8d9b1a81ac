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


def as_model_output(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy()
    out.attrs["granflow_model"] = "kinematic"
    return out


def test_negative_v_within_noise_is_accepted(scene):
    v = np.ones((3, 11))
    v[0, 0] = -0.01
    std = np.full((3, 11), 0.05)
    count = np.full((3, 11), 25)
    # model output too: 6 standard errors are 6 * 0.05 / 5 = 0.06 > 0.01
    validate(as_model_output(field_dataset(X, Z, v, scene=scene, v_std=std, count=count)))
    v[0, 0] = -1e-15  # round-off
    validate(as_model_output(field_dataset(X, Z, v, scene=scene)))


def test_binned_model_field_may_creep_upward_in_a_stagnant_cell(scene):
    """A stagnant cell of a particle model: a few correlated grain-steps creeping up.

    The spot model's tiny study wrote such a cell (-0.2 % of the fastest |v|, 9 of
    its naive standard errors); up to 1 % of the fastest |v| is accepted in a binned
    field, a larger upward mean beyond its noise is still refused.
    """
    v = np.full((3, 11), 0.1)
    std, count = np.full((3, 11), 0.05), np.full((3, 11), 25)
    v[0, 0], std[0, 0], count[0, 0] = -1.7e-4, 4.4e-5, 6  # 9.5 standard errors below 0
    validate(as_model_output(field_dataset(X, Z, v, scene=scene, v_std=std, count=count)))
    v[0, 0] = -2e-3  # 2 % of the fastest |v|: refused
    with pytest.raises(SchemaError, match="negative beyond round-off .* 1% of its fastest"):
        validate(as_model_output(field_dataset(X, Z, v, scene=scene, v_std=std, count=count)))
    # a continuum field (no v_std / count) keeps the round-off tolerance only
    v[0, 0] = -1.7e-4
    with pytest.raises(SchemaError, match="negative beyond round-off"):
        validate(as_model_output(field_dataset(X, Z, v, scene=scene)))


def test_measured_v_may_be_negative(scene):
    """Issue 17: a measured field with noise or backflow is data, not an error."""
    v = np.ones((3, 11))
    v[0, :3] = [-0.01, -0.2, -1.0]  # stagnant noise and real backflow, no v_std/count
    ds = field_dataset(X, Z, v, scene=scene)
    assert not granflow.core.schema.is_model_output(ds)
    np.testing.assert_array_equal(ds["v"].values, v)  # held as measured
    assert validate(ds) is ds
    with pytest.raises(SchemaError, match="'v' .* negative beyond round-off .* 3 point"):
        validate(ds, check_sign=True)  # what granflow.solve asks of a backend's result
    # a binned field of measured tracks (to_field writes granflow_model="tracks") is data
    ds.attrs["granflow_model"] = "tracks"
    validate(ds)


def test_model_output_must_have_non_negative_v(scene):
    v = -np.ones((3, 11))
    model = as_model_output(field_dataset(X, Z, v, scene=scene))
    with pytest.raises(SchemaError, match="'v' .* negative beyond round-off .* model output"):
        validate(model)
    assert validate(model, check_sign=False) is model
    # beyond 6 standard errors with v_std and count: refused
    std, count = np.full((3, 11), 0.05), np.full((3, 11), 25)
    noisy = as_model_output(field_dataset(X, Z, np.where(v < 0, -0.07, v), scene=scene,
                                          v_std=std, count=count))
    with pytest.raises(SchemaError, match="negative beyond round-off"):
        validate(noisy)


def test_solve_refuses_a_backend_returning_negative_v(scene):
    """granflow.solve validates every backend result with check_sign=True."""
    from granflow.plugin.solve import stamp

    result = field_dataset(X, Z, -np.ones((3, 11)), scene=scene)
    result.attrs["granflow_error_estimate"] = 1e-6
    with pytest.raises(granflow.PluginError, match="(?s)returned an invalid dataset.*negative"):
        stamp(result, model="toy", params={}, wall_time=0.0)
    result["v"] = -result["v"]
    assert stamp(result, model="toy", params={}, wall_time=0.0).attrs["granflow_model"] == "toy"


@pytest.mark.parametrize(
    ("name", "value", "match"),
    [
        ("v_std", -0.1, r"variable 'v_std' \(a standard deviation\) is negative at 1 point"),
        ("u_std", -0.1, r"variable 'u_std' \(a standard deviation\) is negative"),
        ("v_std", np.inf, "variable 'v_std' has 1 infinite"),
        ("count", -3, r"variable 'count' is negative at 1 point\(s\), down to -3"),
        ("count", 2.5, "variable 'count' must hold whole numbers of samples; got 2.5"),
        ("count", np.nan, r"variable 'count' has NaN at 1 point\(s\)"),
        ("count", np.inf, "variable 'count' must hold whole numbers"),
    ],
)
def test_bad_spread_and_counts(scene, name, value, match):
    """Issue 19 item 9: impossible spreads and counts are refused, naming the variable."""
    arr = np.full((3, 11), 0.05 if name.endswith("_std") else 10.0)
    arr[1, 2] = value
    with pytest.raises(SchemaError, match=match):
        field_dataset(X, Z, np.ones((3, 11)), scene=scene, **{name: arr})
    good = field_dataset(X, Z, np.ones((3, 11)), scene=scene)
    bad = good.assign({name: (("z", "x"), arr, {"units": "1" if name == "count" else "m s-1"})})
    with pytest.raises(SchemaError, match=match):
        validate(bad)


def test_zero_spread_zero_count_and_unknown_spread_are_allowed(scene, recwarn):
    v = np.ones((3, 11))
    std = np.full((3, 11), 0.05)
    std[0, 0] = 0.0  # identical samples (a stagnant lattice cell)
    std[0, 1] = np.nan  # spread unknown (one sample)
    count = np.full((3, 11), 8)
    count[0, 1] = 1
    v[0, 2], count[0, 2] = np.nan, 0  # a cell without samples
    ds = field_dataset(X, Z, v, scene=scene, v_std=std, count=count)
    assert ds["v_std"].values[0, 0] == 0.0 and np.isnan(ds["v_std"].values[0, 1])
    assert not [w for w in recwarn if issubclass(w.category, granflow.GranflowWarning)]
    v[0, 2] = 0.5  # a value without samples: kept, with a warning
    with pytest.warns(granflow.GranflowWarning, match="'count' is 0 at 1 cell"):
        field_dataset(X, Z, v, scene=scene, v_std=std, count=count)


def test_dtypes_are_promoted_or_kept_as_documented(scene):
    x32, z32 = X.astype(np.float32), Z.astype(np.float32)
    v32 = np.ones((3, 11), dtype=np.float32) / 3
    ds = field_dataset(x32, z32, v32, np.zeros((3, 11), dtype=np.int16), scene=scene,
                       count=np.full((3, 11), 4, dtype=np.int32),
                       v_std=xr.DataArray(np.ones((3, 11), np.float32), dims=("z", "x")))
    for name in ("x", "z", "v", "u", "v_std"):
        assert ds[name].dtype == np.float64, name
    np.testing.assert_array_equal(ds["v"].values, v32.astype(np.float64))  # exact
    assert ds["count"].dtype == np.int32
    tr = tracks_dataset(np.zeros((2, 3), np.float32), np.zeros((2, 3), np.int64),
                        np.arange(3, dtype=np.float32), scene=scene)
    assert tr["x"].dtype == tr["z"].dtype == tr["time"].dtype == np.float64


def test_tracks_problems(scene):
    with pytest.raises(SchemaError, match="coordinate 'particle' has duplicate"):
        tracks_dataset(np.zeros((2, 3)), np.zeros((2, 3)), [0, 1, 2], particle=[4, 4], scene=scene)
    with pytest.raises(SchemaError, match="coordinate 'time' must be strictly increasing"):
        tracks_dataset(np.zeros((2, 3)), np.zeros((2, 3)), [0, 2, 1], scene=scene)
    ds = tracks_dataset(np.zeros((2, 3)), np.zeros((2, 3)), [0, 1, 2], scene=scene)
    del ds.attrs["featureType"]
    with pytest.raises(SchemaError, match="featureType"):
        validate(ds)


def test_conformance_checks_model_v_within_its_error_estimate(scene):
    from granflow.testing.conformance import ERROR_ESTIMATE_FACTOR, assert_v_nonnegative

    v = np.ones((3, 11))
    v[1, :] = np.nan  # a row without data is skipped
    v[0, 0] = -0.5 * ERROR_ESTIMATE_FACTOR * 1e-3  # within 10 x a 1e-3 relative error
    ds = as_model_output(field_dataset(X, Z, v, scene=scene))
    ds.attrs["granflow_error_estimate"] = 1e-3
    assert_v_nonnegative(ds)
    ds["v"][0, 0] = -2 * ERROR_ESTIMATE_FACTOR * 1e-3
    with pytest.raises(AssertionError, match="1 cell.* v < 0 beyond 10 x the error estimate"):
        assert_v_nonnegative(ds)
