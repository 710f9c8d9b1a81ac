"""Profile metrics against exact Kinematic Model fields (erf box, silo cosine series)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr
from scipy.special import erf

import granflow
from granflow import metrics
from granflow.analysis import _builtin_metrics

D = 3.0e-3
B = 1.3 * D


def erf_box(x, z, Q, W, b, xc=0.0):
    """``v, u, psi`` of a W-wide orifice without walls (shape ``(z, x)``)."""
    s = np.sqrt(4.0 * b * np.asarray(z, float))[:, None]
    X = np.asarray(x, float)[None, :] - xc
    ap, am = (X + W / 2) / s, (X - W / 2) / s
    c = Q / (2.0 * W)
    v = c * (erf(ap) - erf(am))
    u = b * c * 2.0 / math.sqrt(math.pi) / s * (np.exp(-ap**2) - np.exp(-am**2))

    def F(y):
        return y * erf(y / s) + s / math.sqrt(math.pi) * np.exp(-(y / s) ** 2)

    psi = c * (F(X + W / 2) - F(X - W / 2))
    return v, u, psi


def silo_series(x, z, Q, L, W, b, terms=400):
    """``v, u, psi`` of the flat-bottom silo (cosine series, PHYSICS.md)."""
    m = np.arange(1, terms + 1)
    k = 2.0 * math.pi * m / L
    a = (2.0 * Q / L) * np.sinc(m * W / L)  # np.sinc(t) = sin(pi t) / (pi t)
    E = np.exp(-b * np.outer(np.asarray(z, float), k**2)) * a  # (z, m)
    X = np.asarray(x, float)
    v = Q / L + E @ np.cos(np.outer(k, X))
    u = -b * (E * k) @ np.sin(np.outer(k, X))
    psi = Q * X / L + (E / k) @ np.sin(np.outer(k, X))
    return v, u, psi


def wide_scene(Q=1e-3):
    return granflow.Scene(granflow.Silo(2.0, 0.016, 1.0), D, Q)


_Z_D = np.arange(1.0, 21.0)


def erf_field(z_d=_Z_D, dx=D / 4, half=0.3, b=B, runs=None):
    scene = wide_scene()
    x = np.arange(-half, half + dx / 2, dx)
    z = np.asarray(z_d) * D
    v, u, psi = erf_box(x, z, scene.flow_rate, scene.geometry.orifice, b)
    if runs is None:
        return granflow.field_dataset(x, z, v, u, scene=scene, psi=psi)
    rep = lambda a: np.repeat(a[None], runs, axis=0)  # noqa: E731
    return granflow.field_dataset(x, z, rep(v), rep(u), run=np.arange(runs), scene=scene,
                                  psi=rep(psi))


def silo_field(z_d=(9.1, 29.1, 60.0, 120.0, 160.0), nx=269, b=B):
    scene = granflow.scenes.choi2005()
    g = scene.geometry
    x = np.linspace(-g.width / 2, g.width / 2, nx)
    z = np.asarray(z_d) * D
    v, u, psi = silo_series(x, z, scene.flow_rate, g.width, g.orifice, b)
    return granflow.field_dataset(x, z, v, u, scene=scene, psi=psi)


def test_exact_helpers_are_solutions():
    ds = erf_field()
    assert np.allclose(metrics.flux(ds), ds.attrs["scene_flow_rate"], rtol=1e-6)
    sf = silo_field()
    assert np.allclose(metrics.flux(sf), sf.attrs["scene_flow_rate"], rtol=1e-6)
    assert np.allclose(sf["psi"].isel(x=-1), sf.attrs["scene_flow_rate"] / 2, rtol=1e-9)


def test_variance_matches_exact_growth():
    ds = erf_field()
    W = ds.attrs["scene_orifice"]
    expected = 2 * B * ds["z"] + W**2 / 12
    assert np.allclose(metrics.variance(ds), expected, rtol=1e-4)
    assert metrics.variance(ds).attrs["units"] == "m2"


def test_b_from_variance_equals_b_on_exact_fields():
    res = metrics.b_from_variance(erf_field(), z_max=20 * D)
    assert float(res["b"]) == pytest.approx(B, rel=1e-4)
    assert float(res["b_stderr"]) < 1e-4 * B
    assert float(res["intercept"]) == pytest.approx(0.016**2 / 12, rel=1e-2)
    assert int(res["n_rows"]) == 20
    assert res["b"].attrs["units"] == "m"


def test_b_from_variance_keeps_runs_and_uses_only_low_rows():
    res = metrics.b_from_variance(erf_field(runs=3), z_max=5.5 * D)
    assert res["b"].dims == ("run",)
    assert np.allclose(res["b"], B, rtol=1e-4)
    assert np.all(res["n_rows"] == 5)


def test_b_from_variance_needs_two_rows():
    with pytest.raises(granflow.FitError, match="at least two rows"):
        metrics.b_from_variance(erf_field(), z_max=1.5 * D)


def _erf_local():
    return erf_field(z_d=np.arange(5.0, 21.0), dx=D / 8)


@pytest.mark.parametrize("make", [_erf_local, silo_field], ids=["erf", "silo"])
def test_local_b_is_b_where_threshold_passes(make):
    ds = make()
    lb = metrics.local_b(ds)
    ok = lb.notnull()
    assert int(ok.sum()) > 50
    assert np.allclose(lb.values[ok.values], B, rtol=3e-3)
    assert lb.attrs["units"] == "m" and lb.name == "b_local"


def test_local_b_error_is_second_order_in_the_spacing():
    errs = []
    for dx in (D / 4, D / 8, D / 16):
        lb = metrics.local_b(erf_field(z_d=np.array([2.0, 5.0]), dx=dx, half=0.1))
        errs.append(float(np.nanmax(np.abs(lb.values / B - 1))))
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.15)
    assert errs[1] / errs[2] == pytest.approx(4.0, rel=0.15)


def test_local_b_threshold_masks_flat_cells():
    ds = silo_field()
    scene = granflow.Scene.from_attrs(ds.attrs)
    cut = 0.05 * scene.plug_speed / D
    grad = ds["u"] / B  # exact dv/dx
    lb = metrics.local_b(ds)
    clear_pass = np.abs(grad) > 1.05 * cut
    clear_fail = np.abs(grad) < 0.95 * cut
    assert bool(lb.where(clear_pass).notnull().sum() == clear_pass.isel(x=slice(1, -1)).sum())
    assert bool(lb.where(clear_fail).isnull().all())
    assert metrics.local_b(ds, threshold=0.0).notnull().sum() > lb.notnull().sum()


def test_phi_estimate_is_one_for_the_kinematic_model():
    ds = silo_field()
    tab = metrics.phi_estimate(ds, bins=6)
    assert set(tab.data_vars) >= {"phi", "phi_stderr", "count", "b_local"}
    assert tab["s"].dims == ("s",) and np.all(np.diff(tab["s"].values) > 0)
    assert np.allclose(tab["phi"], 1.0, rtol=3e-3)
    assert tab.attrs["b_star"] == pytest.approx(B, rel=2e-3)
    given = metrics.phi_estimate(ds, bins=[0.0, 1.0, 2.0, 50.0], b_star=2 * B)
    assert np.allclose(given["phi"], 0.5, rtol=3e-3)
    assert int(given["count"].sum()) == int(metrics.local_b(ds).notnull().sum())


def test_flow_rate_from_the_plug():
    ds = silo_field()
    res = metrics.flow_rate(ds, rows=2)
    scene = granflow.Scene.from_attrs(ds.attrs)
    assert float(res["v_star"]) == pytest.approx(scene.plug_speed, rel=1e-6)
    assert float(res["Q"]) == pytest.approx(scene.flow_rate, rel=1e-6)
    assert res["Q"].attrs["units"] == "m2 s-1"
    assert np.allclose(res.attrs["z_rows"], [120 * D, 160 * D])
    assert 0 < float(res["flatness"]) < 1.0


def test_flow_rate_needs_rows_above_the_funnel():
    scene = granflow.scenes.choi2005("hopper", angle=60)
    x = np.linspace(-0.1, 0.1, 41)
    z = np.array([0.01, 0.02])
    v = np.ones((2, 41))
    ds = granflow.field_dataset(x, z, v, 0 * v, scene=scene)
    with pytest.raises(granflow.FitError, match="above the funnel"):
        metrics.flow_rate(ds)


def test_beverloo_fit_recovers_exponent_and_k(rng):
    w_over_d = np.array([4.0, 5.0, 5.33, 6.0, 6.67, 8.0, 10.0, 12.0])
    Q = 0.02 * (w_over_d - 0.94) ** 1.5 * (1 + 1e-3 * rng.standard_normal(w_over_d.size))
    res = metrics.beverloo_fit(Q, w_over_d * D, D)
    assert float(res["n"]) == pytest.approx(1.5, abs=0.03)
    assert float(res["k"]) == pytest.approx(0.94, abs=0.1)
    assert abs(float(res["n"]) - 1.5) < 4 * float(res["n_stderr"]) + 1e-3
    assert float(res["C"]) == pytest.approx(0.02, rel=0.05)
    fixed = metrics.beverloo_fit(Q[:3], w_over_d[:3] * D, D, k=0.94)
    assert float(fixed["n"]) == pytest.approx(1.5, abs=0.02)
    assert float(fixed["k_stderr"]) == 0.0
    with pytest.raises(granflow.FitError, match="k="):
        metrics.beverloo_fit(Q[:3], w_over_d[:3] * D, D)


def test_shocks_find_a_discontinuity():
    smooth = metrics.shocks(silo_field())
    assert float(smooth["max_jump"]) < 0.1
    scene = granflow.scenes.choi2005()
    x = np.linspace(-0.1, 0.1, 101)
    v = np.where(np.abs(x) < 0.02, 2.0, 0.5)[None, :] * np.ones((2, 1))
    ds = granflow.field_dataset(x, [0.03, 0.06], v, 0 * v, scene=scene)
    res = metrics.shocks(ds)
    assert np.allclose(res["jump"], 0.75)
    assert abs(abs(float(res["x_jump"][0])) - 0.02) < 0.003
    assert res["jump"].attrs["units"] == "1"


def tracks_dataset():
    scene = granflow.scenes.choi2005()
    x = np.zeros((3, 4))
    return granflow.tracks_dataset(x, x + 0.05, np.arange(4.0), scene=scene)


def without_scene(ds):
    out = ds.copy()
    out.attrs = {k: v for k, v in ds.attrs.items() if not k.startswith("scene_")}
    return out


DATASET_METRICS = [(name, func) for name, func, _, kinds in _builtin_metrics.BUILTIN if kinds]


def _call(name, func, ds):
    if name == "compare":
        return func(ds, ds)
    if name == "b_from_variance":
        return func(ds, 0.05)
    return func(ds)


@pytest.mark.parametrize(("name", "func"), DATASET_METRICS, ids=[n for n, _ in DATASET_METRICS])
def test_metrics_reject_tracks_with_a_useful_message(name, func):
    with pytest.raises(granflow.SchemaError,
                       match=r"needs a granflow field dataset.*field_dataset"):
        _call(name, func, tracks_dataset())


@pytest.mark.parametrize(("name", "func"), DATASET_METRICS, ids=[n for n, _ in DATASET_METRICS])
def test_metrics_need_the_scene(name, func):
    ds = without_scene(silo_field())
    with pytest.raises(granflow.SchemaError, match=r"scene_width.*scene="):
        _call(name, func, ds)


def test_metrics_reject_plain_datasets():
    with pytest.raises(granflow.SchemaError, match="granflow_kind=None"):
        metrics.local_b(xr.Dataset())


def test_builtin_metrics_are_registered():
    from granflow.plugin.manager import get_metric_registry

    names = get_metric_registry().names()
    for name, *_ in _builtin_metrics.BUILTIN:
        assert name in names
    assert get_metric_registry().get("beverloo_fit").kinds == ()


def test_results_carry_units():
    ds = silo_field()
    for out in (metrics.flow_rate(ds), metrics.shocks(ds), metrics.b_from_variance(ds, 30 * D),
                metrics.phi_estimate(ds)):
        for var in out.data_vars.values():
            assert "units" in var.attrs
