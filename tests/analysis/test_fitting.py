"""fit_b and predict: recovery of known b, standard errors, errors, any fit-capable backend."""

from __future__ import annotations

import json
import math
import warnings
from typing import ClassVar

import numpy as np
import pytest
from scipy.special import erf

import granflow
from granflow import ParameterSpec
from granflow.analysis.fitting import fit_b, predict

D = 3.0e-3


def erf_box_v(x, z, Q, W, b):
    s = np.sqrt(4.0 * b * np.asarray(z, float))[:, None]
    X = np.asarray(x, float)[None, :]
    return Q / (2 * W) * (erf((X + W / 2) / s) - erf((X - W / 2) / s))


def silo_series_v(x, z, Q, L, W, b, terms=400):
    m = np.arange(1, terms + 1)
    k = 2.0 * math.pi * m / L
    E = np.exp(-b * np.outer(np.asarray(z, float), k**2)) * (2.0 * Q / L) * np.sinc(m * W / L)
    return Q / L + E @ np.cos(np.outer(k, np.asarray(x, float)))


class ErfBoxModel(granflow.ModelBackend):
    """A third-party style backend: the wall-free orifice, fit parameter ``b_star``."""

    name: ClassVar[str] = "erfbox_test"
    observables: ClassVar[frozenset[str]] = frozenset({"velocity"})
    geometries: ClassVar[frozenset[str]] = frozenset({"silo"})
    parameters: ClassVar[tuple[ParameterSpec, ...]] = (
        ParameterSpec(name="b_star", units="m", default=None, positive=True, fit=True),
        ParameterSpec(name="nx", type=int, units="1", default=201, bounds=(3, 100_000)),
    )

    def solve(self, scene, /, *, b_star=None, nx=201):  # type: ignore[no-untyped-def]
        g = scene.geometry
        x = np.linspace(-g.width / 2, g.width / 2, nx)
        z = np.asarray(scene.heights)
        v = erf_box_v(x, z, scene.flow_rate, g.orifice, 1.3 * D if b_star is None else b_star)
        ds = granflow.field_dataset(x, z, v, 0 * v, scene=scene)
        ds.attrs.update(granflow_method="exact", granflow_error_estimate=0.0)
        return ds


class NoFitModel(ErfBoxModel):
    name: ClassVar[str] = "nofit_test"
    parameters: ClassVar[tuple[ParameterSpec, ...]] = (
        ParameterSpec(name="b_star", units="m", default=1e-3, positive=True),
        ParameterSpec(name="nx", type=int, units="1", default=201),
    )


@pytest.fixture
def erfbox(register_backend):
    register_backend(ErfBoxModel)
    register_backend(NoFitModel)
    return "erfbox_test"


def wide_field(b=1.3 * D, z_d=(4.0, 9.1), x=None, noise=0.0, rng=None, runs=None):
    scene = granflow.Scene(granflow.Silo(0.6, 0.016, 1.0), D, 1e-3,
                           heights=tuple(np.array(z_d) * D))
    if x is None:
        x = np.arange(-0.3 + 0.8 * D, 0.3, 1.6 * D)  # cell centres, not spanning the walls
    z = np.asarray(z_d) * D
    v = erf_box_v(x, z, scene.flow_rate, 0.016, b)
    if runs is None:
        return granflow.field_dataset(x, z, v, 0 * v, scene=scene), scene
    sig = noise * v.max()
    vv = v[None] + sig * rng.standard_normal((runs,) + v.shape)
    return granflow.field_dataset(
        x, z, np.abs(vv), 0 * vv, run=np.arange(runs), scene=scene,
        v_std=np.full(vv.shape, sig * 4.0), count=np.full(vv.shape, 16),
    ), scene


def paper_silo(b_z=(1.3 * D, 1.3 * D), nx=268, noise=None, trials=None, seed=7):
    """The paper's silo at z1, z2 (series, b per row); optional noisy runs with v_std, count."""
    scene = granflow.scenes.choi2005()
    g = scene.geometry
    x = np.linspace(-g.width / 2, g.width / 2, nx)
    z = np.asarray(scene.heights)
    v = np.vstack([silo_series_v(x, [zi], scene.flow_rate, g.width, g.orifice, bi)
                   for zi, bi in zip(z, b_z, strict=True)])
    if trials is None:
        return granflow.field_dataset(x, z, v, 0 * v, scene=scene)
    streams = np.random.SeedSequence(seed).spawn(trials)
    sig = noise * scene.plug_speed
    vv = np.stack([v + sig * np.clip(np.random.default_rng(s).standard_normal(v.shape),
                                     -2.99, 2.99)
                   for s in streams])
    count = np.full(vv.shape, 25)
    return granflow.field_dataset(x, z, vv, 0 * vv, run=np.arange(trials), scene=scene,
                                  v_std=np.full(vv.shape, sig * 5.0), count=count)


# -- recovery ----------------------------------------------------------------------


def test_third_party_fit_parameter_on_cell_centres(erfbox):
    ds, _ = wide_field()
    res = fit_b(ds, model=erfbox)
    assert res.attrs["granflow_fit_parameter"] == "b_star"
    assert res["b"].dims == ("z",)
    assert np.allclose(res["b"], 1.3 * D, rtol=2e-2)  # linear interpolation from a 1 d grid
    res_fine = fit_b(ds, model=erfbox, nx=2001)
    assert np.allclose(res_fine["b"], 1.3 * D, rtol=2e-5)
    assert res_fine["converged"].dtype == np.int8 and bool(res_fine["converged"].all())


def test_search_matches_scipy_least_squares(erfbox, rng):
    from scipy.optimize import least_squares

    x = np.linspace(-0.3, 0.3, 201)  # the backend's own grid: no interpolation
    ds, scene = wide_field(x=x, noise=0.03, rng=rng, runs=1)
    ds = ds.drop_vars(["v_std", "count"])
    res = fit_b(ds, 9.1 * D, model=erfbox)
    y = ds["v"].isel(run=0).sel(z=9.1 * D, method="nearest").values

    def resid(p):
        return erf_box_v(x, [9.1 * D], 1e-3, 0.016, math.exp(p[0]))[0] - y

    ref = math.exp(least_squares(resid, [math.log(2 * D)], xtol=1e-12, ftol=1e-12).x[0])
    b, err = float(res["b"].squeeze()), float(res["b_stderr"].squeeze())
    assert abs(b - ref) < 0.02 * err + 1e-6 * ref


@pytest.mark.parametrize("b_z", [(1.3 * D, 1.3 * D), (1.3 * D, 2.3 * D)],
                         ids=["1.3d", "1.3d-2.3d"])
def test_kinematic_fit_recovers_b_per_height(b_z):
    ds = paper_silo(b_z)
    res = fit_b(ds)
    assert np.allclose(res["b"], b_z, rtol=1e-5)
    assert bool(res["converged"].all())
    assert res.attrs["granflow_fit_nfev"] <= 8
    assert float(res["rmse"].max()) < 1e-6 * ds.attrs["scene_flow_rate"] / ds.attrs["scene_width"]


def test_joint_fit_is_one_value():
    ds = paper_silo((1.3 * D, 1.3 * D))
    res = fit_b(ds, joint=True)
    assert res["b"].dims == ()
    assert float(res["b"]) == pytest.approx(1.3 * D, rel=1e-5)
    mixed = fit_b(paper_silo((1.3 * D, 2.3 * D)), joint=True)
    assert 1.3 * D < float(mixed["b"]) < 2.3 * D


def test_kinematic_fit_on_a_hopper():
    scene = granflow.scenes.choi2005("hopper", angle=45)
    model = granflow.solve(scene, model="kinematic", b=2.1 * D)
    ds = granflow.field_dataset(model.x.values, model.z.values, model.v.values, model.u.values,
                                scene=scene)
    res = fit_b(ds)
    assert np.allclose(res["b"], 2.1 * D, rtol=1e-4)


def test_standard_errors_cover_the_truth_in_50_seeded_trials():
    ds = paper_silo(noise=0.05, trials=50)
    res = fit_b(ds)
    assert res["b"].dims == ("z", "run")
    assert res.attrs["granflow_fit_weighted"] == 1
    inside = np.abs(res["b"] - 1.3 * D) <= 2 * res["b_stderr"]
    assert float(inside.mean("run").min()) >= 0.9
    assert bool(res["converged"].all())
    chi2 = res["chi2_reduced"]
    assert float(np.abs(chi2.mean() - 1.0)) < 0.1


def test_unweighted_errors_from_residuals():
    ds = paper_silo(noise=0.05, trials=20).drop_vars(["v_std", "count"])
    res = fit_b(ds, 29.1 * D)
    assert res.attrs["granflow_fit_weighted"] == 0
    inside = np.abs(res["b"] - 1.3 * D) <= 2 * res["b_stderr"]
    assert float(inside.mean()) >= 0.8
    one = fit_b(ds.isel(run=[3]), 29.1 * D)
    assert float(one["b"].squeeze()) == pytest.approx(float(res["b"].isel(run=3).squeeze()),
                                                      rel=1e-3)


def test_bounds_are_respected_and_flagged():
    ds = paper_silo((2.3 * D, 2.3 * D))
    res = fit_b(ds, bounds=(0.5 * D, 1.5 * D))
    assert np.allclose(res["b"], 1.5 * D)
    assert not bool(res["converged"].any())
    with pytest.raises(granflow.ParameterError, match="bounds"):
        fit_b(ds, bounds=(2 * D, D))


def test_provenance():
    ds = paper_silo()
    res = fit_b(ds, 9.1 * D, method="series")
    assert res.attrs["granflow_model"] == "kinematic"
    assert json.loads(res.attrs["granflow_params"])["method"] == "series"
    assert "b" not in json.loads(res.attrs["granflow_params"])
    assert res.attrs["granflow_version"] == granflow.__version__
    assert "fit_b(model='kinematic'" in res.attrs["history"]
    assert granflow.Scene.from_attrs(res.attrs) == granflow.Scene.from_attrs(ds.attrs)
    for name in ("b", "b_stderr", "rmse"):
        assert "units" in res[name].attrs
    assert res["b"].attrs["units"] == "m"


# -- predict ---------------------------------------------------------------------


def test_predict_reproduces_a_constant_b_field():
    ds = paper_silo((1.3 * D, 1.3 * D))
    z1, z2 = ds["z"].values
    pred = predict(ds, z1, z2)
    assert pred.attrs["granflow_kind"] == "field"
    assert np.allclose(pred["v"].sel(z=z2), ds["v"].sel(z=z2), rtol=1e-6, atol=1e-9)
    assert pred.attrs["granflow_fit_value"][0] == pytest.approx(1.3 * D, rel=1e-5)


def test_predict_is_narrower_when_b_grows_with_height():
    ds = paper_silo((1.3 * D, 2.3 * D))
    z1, z2 = ds["z"].values
    pred = predict(ds, z1, z2)
    assert float(pred["v"].sel(z=z2).max()) > 1.05 * float(ds["v"].sel(z=z2).max())
    fit = fit_b(ds)
    again = predict(ds, z1, [z2], fit=fit)
    assert np.allclose(again["v"], pred["v"])


def test_predict_keeps_runs():
    ds = paper_silo(noise=0.05, trials=3)
    z1, z2 = ds["z"].values
    pred = predict(ds, z1, z2)
    assert pred["v"].dims == ("run", "z", "x")
    assert pred.sizes["run"] == 3


# -- errors ------------------------------------------------------------------------


def test_errors_name_what_is_wrong(erfbox):
    ds = paper_silo()
    with pytest.raises(granflow.SchemaError, match=r"z=0\.5 m is not a row"):
        fit_b(ds, 0.5)
    no_flow = ds.copy()
    no_flow["v"] = no_flow["v"].where(no_flow["z"] > 0.05, 0.0)
    with pytest.raises(granflow.FitError, match="has no flow"):
        fit_b(no_flow, float(ds["z"][0]))
    with pytest.raises(granflow.FitError, match="no row of the field has flow"):
        fit_b(no_flow.assign(v=0 * no_flow["v"]))
    bare = ds.copy()
    bare.attrs = {k: v for k, v in ds.attrs.items() if not k.startswith("scene_")}
    with pytest.raises(granflow.SchemaError, match="scene"):
        fit_b(bare)
    with pytest.raises(granflow.FitError, match="declares no fit parameter"):
        fit_b(ds, model="nofit_test")
    with pytest.raises(granflow.ModelNotFoundError, match="no_such_model"):
        fit_b(ds, model="no_such_model")
    with pytest.raises(granflow.ParameterError, match="is the one fit_b fits"):
        fit_b(ds, b=0.004)
    with pytest.raises(granflow.ParameterError, match="method"):
        fit_b(ds, method="nope")
    tracks = granflow.tracks_dataset(np.zeros((2, 3)), np.zeros((2, 3)), np.arange(3.0),
                                     scene=granflow.scenes.choi2005())
    with pytest.raises(granflow.SchemaError, match="needs a granflow field dataset"):
        fit_b(tracks)
    with pytest.raises(granflow.SchemaError, match="needs a granflow field dataset"):
        predict(tracks, 0.01, 0.02)


def test_hopper_data_on_cells_with_nan_outside_the_walls():
    scene = granflow.scenes.choi2005("hopper", angle=30)
    model = granflow.solve(scene, model="kinematic", b=2.1 * D, nx=1601)
    half = scene.geometry.width / 2
    xc = np.arange(-half + 0.8 * D, half, 1.6 * D)
    v = np.vstack([np.interp(xc, model.x.values, row, left=np.nan, right=np.nan)
                   for row in model["v"].values])  # NaN propagates from outside the walls
    assert np.isnan(v[0]).sum() > 10
    ds = granflow.field_dataset(xc, model.z.values, v, 0 * v, scene=scene)
    res = fit_b(ds)
    assert np.allclose(res["b"], 2.1 * D, rtol=2e-3)
    assert bool(res["converged"].all())


def test_predict_with_a_given_fit_checks_its_height():
    ds = paper_silo()
    z1, z2 = ds["z"].values
    fit = fit_b(ds, z2)
    with pytest.raises(granflow.SchemaError, match="has no height z_from"):
        predict(ds, z1, z2, fit=fit)
    pred = predict(ds, z2, z1, fit=fit)
    assert "predict(model='kinematic'" in pred.attrs["history"]


# -- issue 17: the flux, honest errors, rows anywhere ------------------------------

SMALL = granflow.Scene(granflow.Silo(30 * D, 5 * D, 60 * D), D, 3e-3,
                       heights=(6 * D, 12 * D, 20 * D))


@pytest.fixture(scope="module")
def exact_small():
    """An exact kinematic field (b = 1.5 d) on the model's own 61-column grid."""
    return granflow.solve(SMALL, model="kinematic", b=1.5 * D, nx=61)


def _field(ex, v, **extra):
    return granflow.field_dataset(ex["x"].values, ex["z"].values, v, 0 * v, scene=SMALL, **extra)


def test_a_flux_mismatch_is_not_absorbed_silently(exact_small):
    """Failure 3: the data's flux is 0.92 of the scene's Q."""
    ds = _field(exact_small, 0.92 * exact_small["v"].values)
    with pytest.warns(granflow.GranflowWarning, match="flux differs.*flow_rate='rows'"):
        scene = fit_b(ds, nx=61)
    assert bool(scene["flux_mismatch"].all())
    assert np.allclose(scene["flux_ratio"], 0.92, rtol=1e-9)
    assert float(scene["b"].min()) > 1.05 * 1.5 * D  # the mismatch went into b
    rows = fit_b(ds, nx=61, flow_rate="rows")
    assert np.allclose(rows["b"], 1.5 * D, rtol=1e-6)
    assert np.allclose(rows["amplitude"], 0.92, rtol=1e-9)
    free = fit_b(ds, nx=61, flow_rate="free")
    assert np.allclose(free["b"], 1.5 * D, rtol=1e-6)
    assert np.allclose(free["amplitude"], 0.92, rtol=1e-6)
    assert free.attrs["granflow_fit_flow_rate"] == "free"
    with pytest.raises(granflow.ParameterError, match="flow_rate must be one of"):
        fit_b(ds, flow_rate="data")


def test_no_flux_warning_on_the_models_own_field(exact_small):
    with warnings.catch_warnings():
        warnings.simplefilter("error", granflow.GranflowWarning)
        res = fit_b(_field(exact_small, exact_small["v"].values), nx=61)
    assert not bool(res["flux_mismatch"].any())
    assert np.allclose(res["flux_ratio"], 1.0, atol=1e-9)
    assert float(res["flux_ratio_stderr"].max()) < 1e-3  # the curvature bound, not zero


def test_misfit_scales_the_error(exact_small, rng):
    """Failure 4: v_std five times too small; the chi-squared restores the error."""
    sig = 0.02 * SMALL.plug_speed
    v = exact_small["v"].values[None] + sig * rng.standard_normal((20, 3, 61))
    runs = np.arange(20)

    def fit(f):
        ds = granflow.field_dataset(exact_small["x"].values, exact_small["z"].values, v, 0 * v,
                                    run=runs, scene=SMALL, v_std=np.full(v.shape, f * sig),
                                    count=np.ones(v.shape))
        return fit_b(ds, nx=61)

    right, small = fit(1.0), fit(0.2)
    # chi2 of 58 degrees of freedom: relative sd sqrt(2 / 58) per fit, 60 fits
    assert float(small["chi2_reduced"].mean()) == pytest.approx(25.0, rel=5 * 0.19 / 60**0.5)
    ratio = small["b_stderr"] / right["b_stderr"]  # sqrt(chi2) / 5 per fit, sd ~ 0.09
    assert float(np.median(ratio)) == pytest.approx(1.0, abs=0.1)
    assert np.allclose(small["b"], right["b"], rtol=1e-6)  # same weights up to a factor


def test_cells_without_spread_get_the_rows_median_error(exact_small):
    v = exact_small["v"].values.copy()
    std = 0.02 * SMALL.plug_speed * (0.2 + v / SMALL.plug_speed)  # heteroscedastic
    cnt = np.ones(v.shape)
    k = 36
    v[:, k] += 5 * std[:, k]  # an outlier, in a cell that reports no spread
    zero = std.copy()
    zero[:, k] = 0.0
    fixed = std.copy()
    fixed[:, k] = np.median(np.delete(std, k, axis=1), axis=1)  # the others' median
    tiny = std.copy()
    tiny[:, k] = 1e-4 * fixed[:, k]
    floored = std.copy()
    floored[:, k] = 0.2 * np.median(tiny, axis=1)  # a positive spread counts in the median
    b = {name: fit_b(_field(exact_small, v, v_std=s, count=cnt), nx=61)["b"].values
         for name, s in (("zero", zero), ("fixed", fixed), ("tiny", tiny),
                         ("floored", floored))}
    assert np.allclose(b["zero"], b["fixed"], rtol=1e-9)
    assert np.allclose(b["tiny"], b["floored"], rtol=1e-9)
    nan = std.copy()
    nan[:, k] = np.nan
    assert np.allclose(fit_b(_field(exact_small, v, v_std=nan, count=cnt), nx=61)["b"],
                       b["fixed"], rtol=1e-9)


def test_unusable_errors_warn_and_say_why(exact_small):
    """Issue 19: v_std zero, NaN or count 0 gave chi2_reduced = NaN without a word."""
    v = exact_small["v"].values
    for std, cnt in ((0 * v, 1 + 0 * v), (np.nan + 0 * v, 1 + 0 * v), (1e-3 + 0 * v, 0 * v)):
        ds = _field(exact_small, v)
        ds["v_std"], ds["count"] = (ds["v"].dims, std, {"units": "m s-1"}), \
            (ds["v"].dims, cnt, {"units": "1"})
        with pytest.warns(granflow.GranflowWarning, match="no usable standard error"):
            res = fit_b(ds, nx=61)
        assert res.attrs["granflow_fit_weighted"] == 0
        assert "unweighted" in res["chi2_reduced"].attrs["comment"]
        assert bool(np.isfinite(res["b_stderr"]).all())
    bad = _field(exact_small, v, v_std=1e-3 + 0 * v, count=1 + 0 * v)
    bad["v_std"].values[0, 3] = -1e-3
    with pytest.raises(granflow.SchemaError, match="v_std"):
        fit_b(bad, nx=61)
    only = _field(exact_small, v, v_std=1e-3 + 0 * v)
    with pytest.warns(granflow.GranflowWarning, match="without count"):
        fit_b(only, nx=61)


def test_bounds_and_convergence_are_flagged_and_warned(exact_small, monkeypatch):
    ds = _field(exact_small, exact_small["v"].values)
    with pytest.warns(granflow.GranflowWarning, match="stopped at a bound"):
        res = fit_b(ds, nx=61, bounds=(0.5 * D, 1.0 * D))
    assert res["at_bound"].dtype == np.int8 and bool(res["at_bound"].all())
    assert not bool(res["converged"].any())
    from granflow.analysis import _search

    real = _search.Search.run

    def capped(self, p):  # a run budget of two
        if len(self.runs) < 2:
            real(self, p)

    monkeypatch.setattr(_search.Search, "run", capped)
    with pytest.warns(granflow.GranflowWarning, match="did not converge"):
        res = fit_b(ds, nx=61)
    assert not bool(res["converged"].any()) and not bool(res["at_bound"].any())


def test_heights_between_rows(exact_small):
    """Failure 7: fit, predict and compare between 1.6 d cell rows."""
    zc = np.arange(0.8 * D, 40 * D, 1.6 * D)
    ex = granflow.solve(SMALL.replace(heights=tuple(zc)), model="kinematic", b=1.5 * D, nx=61)
    ds = granflow.field_dataset(ex["x"].values, zc, ex["v"].values, 0 * ex["v"].values,
                                scene=SMALL)
    res = fit_b(ds, [10 * D, 12 * D], nx=61)
    assert np.allclose(res["z"], [10 * D, 12 * D])
    assert np.allclose(res["z_row_distance"], [0.4 * D, 0.0], atol=1e-12)
    # the row itself is exact; linear interpolation 0.4 d from a row costs 0.3 % here
    assert float(res["b"][1]) == pytest.approx(1.5 * D, rel=1e-6)
    assert float(res["b"][0]) == pytest.approx(1.5 * D, rel=5e-3)
    pred = predict(ds, 10 * D, 20 * D, nx=61)  # its own search: within the 1e-4 of log b
    assert pred.attrs["granflow_fit_value"][0] == pytest.approx(float(res["b"][0]), rel=2e-4)
    with pytest.raises(granflow.SchemaError, match=r"z=0\.3 m is not a row") as info:
        fit_b(ds, 0.3)
    text = str(info.value)
    assert "above the highest row, z = 0.1176 m (39.20 d)" in text
    assert "37.60 d" not in text and "0.80 d" not in text  # the nearest row, not all of them
    for bad, match in (([], "heights z is empty"), ({0.03: 1}, "must be numbers"),
                       ([math.inf], r"z=inf m is not a row of the data: heights must be finite")):
        with pytest.raises(granflow.SchemaError, match=match):
            fit_b(ds, bad)
    with pytest.raises(granflow.SchemaError, match="nearest rows: z = .*9.60 d.*11.20 d"):
        predict(ds, 10 * D, 20 * D, fit=fit_b(ds, [9.6 * D, 11.2 * D], nx=61).isel(z=[0, 1]))


def test_interpolated_rows_propagate_errors():
    from granflow.analysis._rows import plan_rows

    plan = plan_rows(np.array([1.0, 2.0, 4.0]) * D, [1.5 * D, 2.0 * D], D, "t")
    assert np.allclose(plan.f, [0.5, 0.0]) and np.array_equal(plan.k0, [0, 1])
    sig = np.array([[[3.0], [4.0], [9.0]]])
    assert np.allclose(plan.sigmas(sig)[0, :, 0], [2.5, 4.0])  # sqrt(1.5^2 + 2^2), exact row
    assert np.allclose(plan.values(sig)[0, :, 0], [3.5, 4.0])


def test_average_over_runs_and_its_errors(exact_small, rng):
    sig = 0.02 * SMALL.plug_speed
    v = exact_small["v"].values[None] + sig * rng.standard_normal((48, 3, 61))
    ds = granflow.field_dataset(exact_small["x"].values, exact_small["z"].values, v, 0 * v,
                                run=np.arange(48), scene=SMALL, v_std=np.full(v.shape, sig),
                                count=np.ones(v.shape))
    res = fit_b(ds, nx=61, average="run")
    assert res["b"].dims == ("z",) and np.all(res["n_eff"] == 48)
    assert np.all(res["stderr_dof"] == 47)  # the runs' spread: 47 degrees of freedom
    per_run = fit_b(ds, nx=61)
    # the mean of 48 runs: sqrt(48) times tighter than one run's fit; the mean's error,
    # from 47 degrees of freedom, scatters by 1 / sqrt(94) = 0.10 per row
    ratio = per_run["b_stderr"].median("run") / res["b_stderr"]
    assert np.allclose(ratio, 48**0.5, rtol=3 * 0.10)
    assert res.attrs["granflow_fit_average"] == "run"
    with pytest.raises(granflow.ParameterError, match=r"average must name dims of v.*\['run'\]"):
        fit_b(ds, nx=61, average="time")
    with pytest.raises(granflow.ParameterError, match="at least 4 runs, got 3"):
        fit_b(ds.isel(run=[0, 1, 2]), nx=61, average="run")
