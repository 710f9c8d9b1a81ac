"""fit_b and predict: recovery of known b, standard errors, errors, any fit-capable backend."""

from __future__ import annotations

import json
import math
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
