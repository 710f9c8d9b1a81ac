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


# -- flow_rate measures the discharge (issue 17, failure 5) --------------------------
def cell_field(rng, *, top=110, noise=0.02, surface=3, runs=None):
    """The paper's silo on 1.6 d cells (centres from the left wall), as binned tracks are.

    ``v`` is the exact silo series at the cell centres plus Gaussian noise of
    ``noise * v*`` per cell, stated by ``v_std / sqrt(count)``; the top
    ``surface`` rows are a draining free surface: grains only over the
    middle third, rolling down the crater at twice the plug speed (their
    flux is 2/3 of Q, but their mean speed over the observed span is 2 v*).
    """
    scene = granflow.scenes.choi2005()
    g = scene.geometry
    c = 1.6 * D
    x = -g.width / 2 + (np.arange(round(g.width / c)) + 0.5) * c
    z = (np.arange(top) + 0.5) * c
    v, u, _ = silo_series(x, z, scene.flow_rate, g.width, g.orifice, B)
    vstar = scene.plug_speed
    shape = v.shape if runs is None else (runs,) + v.shape
    cnt = np.full(shape, 100)
    vn = v + rng.normal(0.0, noise * vstar, shape)
    if surface:
        mid = np.abs(x) < g.width / 6
        vn[..., -surface:, :] = np.where(mid, 2.0 * vstar, np.nan)
    std = np.full(shape, noise * vstar * 10.0)
    run = None if runs is None else np.arange(runs)
    ds = granflow.field_dataset(x, z, vn, np.broadcast_to(u, shape), run=run, scene=scene,
                                v_std=std, count=cnt)
    return ds, v


def test_flow_rate_skips_a_free_surface_instead_of_doubling_the_discharge(rng):
    ds, exact = cell_field(rng)
    scene = granflow.Scene.from_attrs(ds.attrs)
    res = metrics.flow_rate(ds)
    z_used = res.attrs["z_rows"]
    assert z_used.max() < ds["z"].values[-3]  # the surface rows are left out
    assert int(res["steady"]) == 1 and int(res["n_rows"]) == z_used.size >= 50
    # the flux of the noise-free cells over the rows used (midpoint rule) is the truth of the
    # estimator; its stated error (the per-row noise, not credited for averaging rows) covers it
    c = 1.6 * D
    used = np.isin(ds["z"].values, z_used)
    truth = float((exact[used] * c).sum(axis=1).mean())
    assert abs(float(res["Q"]) - truth) < 3 * float(res["Q_err"])
    assert float(res["Q"]) == pytest.approx(scene.flow_rate, rel=0.01)
    assert float(res["v_star"]) == pytest.approx(float(res["Q"]) / scene.geometry.width)
    assert float(res["flux_flatness"]) < 0.1
    # the old default (the three top rows) read the surface's 2 v* and returned 2 Q;
    # rows=3 now takes the three highest rows of the steady region
    top3 = metrics.flow_rate(ds, rows=3)
    assert int(top3["n_rows"]) == 3
    assert float(top3["Q"]) == pytest.approx(scene.flow_rate, rel=0.03)
    assert res["steady_row"].values[-3:].tolist() == [0, 0, 0]
    for name in res.data_vars:
        assert "units" in res[name].attrs


def test_flow_rate_keeps_runs_and_uses_their_scatter(rng):
    ds, _ = cell_field(rng, runs=3, top=60)
    res = metrics.flow_rate(ds)
    assert res["Q"].dims == ("run",) and res["flux"].dims == ("run", "z")
    scene = granflow.Scene.from_attrs(ds.attrs)
    assert np.allclose(res["Q"], scene.flow_rate, rtol=0.02)


def test_flow_rate_warns_without_a_steady_region(rng):
    # a field whose flux grows by 4 % per row (far beyond its 0.1 % noise): no steady region
    scene = granflow.scenes.choi2005()
    x = np.linspace(-0.1, 0.1, 41)
    z = np.arange(1, 9) * 0.01
    v = scene.plug_speed * (1.0 + 0.04 * np.arange(8))[:, None] * np.ones((1, 41))
    v = v * (1 + 1e-3 * rng.standard_normal(v.shape))
    ds = granflow.field_dataset(x, z, v, 0 * v, scene=scene)
    with pytest.warns(granflow.GranflowWarning, match="no steady region"):
        res = metrics.flow_rate(ds)
    assert int(res["steady"]) == 0


def test_flow_rate_leaves_out_rows_whose_bulk_flux_changes_near_the_orifice(rng):
    # dilation near the orifice (packing fraction 0.815 against 0.835 in the bulk) raises
    # the bulk flux of the lowest rows by up to 2.5 %; the noise is far smaller, so flat
    # means within k (about 3.4) times the rtol floor of 0.1 %: rows 1 % off must go
    ds, _ = cell_field(rng, noise=0.001, surface=0, top=40)
    zd = ds["z"].values / D
    excess = 0.025 * np.exp(-zd / 4.0)
    ds["v"] = ds["v"] * xr.DataArray(1 + excess, dims="z")
    res = metrics.flow_rate(ds)
    used = np.isin(ds["z"].values, res.attrs["z_rows"])
    assert not used[excess > 0.01].any() and used[excess < 1e-4].all()
    assert float(res["Q"]) == pytest.approx(granflow.scenes.choi2005().flow_rate, rel=2e-3)


# -- honest errors: b_from_variance and beverloo_fit (issue 17, item 3) ---------------
def _coverage(dev):
    dev = np.abs(np.asarray(dev))
    return float((dev < 1).mean()), float((dev < 2).mean())


def _expected_coverage(dof, scaled_only_up):
    """Coverage of +-1 and +-2 stated errors for a Gaussian estimate.

    ``scaled_only_up``: the error is multiplied by ``max(1, s)`` with
    ``s^2 ~ chi2_dof / dof`` independent of the estimate; otherwise by ``s``
    (Student's t).
    """
    from scipy import integrate, stats

    out = []
    for c in (1.0, 2.0):
        if not scaled_only_up:
            out.append(2 * stats.t.cdf(c, dof) - 1)
            continue

        def f(x, c=c):
            return (2 * stats.norm.cdf(c * max(1.0, math.sqrt(x / dof))) - 1) * stats.chi2.pdf(
                x, dof)

        out.append(integrate.quad(f, 0, np.inf, limit=200)[0])
    return out


def _binomial_tol(p, n):
    return 3 * math.sqrt(p * (1 - p) / n)


@pytest.mark.parametrize(("under", "weights"), [(1.0, "auto"), (3.0, "auto"), (1.0, "none")],
                         ids=["stated", "understated-3x", "unweighted"])
def test_b_from_variance_errors_cover_b_at_the_nominal_rate(under, weights):
    """200 noisy copies of the exact erf field (20 rows): white noise of 2 % of the peak.

    ``stated``: v_std / sqrt(count) is the true noise; ``understated``: a third
    of it (as frame-correlated samples counted as independent would give);
    ``unweighted``: no cell errors used. Expected coverage: Gaussian with the
    error scaled up only (stated), Student's t with 18 dof (scaled by the
    residuals both ways: understated, unweighted); tolerance 3 binomial
    standard deviations of 200 trials.
    """
    rng = np.random.default_rng(17)
    base = erf_field()
    v0 = base["v"].values
    s = 0.02 * v0.max()
    dev, chi2 = [], []
    for _ in range(200):
        ds = granflow.field_dataset(base["x"].values, base["z"].values,
                                    v0 + rng.normal(0.0, s, v0.shape), base["u"].values,
                                    scene=base.attrs, v_std=np.full(v0.shape, 10 * s / under),
                                    count=np.full(v0.shape, 100))
        res = metrics.b_from_variance(ds, 20 * D, weights=weights)
        dev.append((float(res["b"]) - B) / float(res["b_stderr"]))
        chi2.append(float(res["chi2_reduced"]))
    got = _coverage(dev)
    want = _expected_coverage(18, scaled_only_up=(under == 1.0 and weights == "auto"))
    for g, w in zip(got, want):
        assert abs(g - w) < _binomial_tol(w, 200), (got, want)
    if weights == "auto":
        # chi2_reduced averages 1 for stated errors, under^2 for understated ones
        # (its mean over 200 fits has a relative standard error sqrt(2 / 18 / 200) = 2.4 %)
        assert np.mean(chi2) == pytest.approx(under**2, rel=0.08)
        assert "weighted" in res.attrs["granflow_weights"]
    else:
        assert np.isnan(chi2).all() and res.attrs["granflow_weights"] == "unweighted"


def test_b_from_variance_t_intervals_cover_b_with_correlated_rows():
    """Noise correlated from row to row (AR(1), 0.7) over 20 rows, 200 fits.

    The lag-1 correction inflates the error and cuts its degrees of freedom
    to the effective row count; ``b +- t(stderr_dof) b_stderr`` must cover b
    at the nominal 68.3 % and 95.4 % within 3 binomial standard deviations.
    Before (correction only above 2/sqrt(n), z-intervals): about 60 % and 83 %.
    """
    from scipy import stats

    rng = np.random.default_rng(5)
    base = erf_field()
    v0 = base["v"].values
    s = 0.02 * v0.max()
    dev, dof, scale = [], [], []
    for _ in range(200):
        e = rng.normal(0.0, s, v0.shape)
        for j in range(1, e.shape[0]):
            e[j] = 0.7 * e[j - 1] + math.sqrt(1 - 0.49) * e[j]
        ds = granflow.field_dataset(base["x"].values, base["z"].values, v0 + e, base["u"].values,
                                    scene=base.attrs, v_std=np.full(v0.shape, 10 * s),
                                    count=np.full(v0.shape, 100))
        res = metrics.b_from_variance(ds, 20 * D)
        dev.append(abs(float(res["b"]) - B) / float(res["b_stderr"]))
        dof.append(float(res["stderr_dof"]))
        scale.append(float(res["error_scale"]))
    dev, dof = np.array(dev), np.array(dof)
    assert np.mean(scale) > 1.5
    for p in (0.6827, 0.9545):
        covered = float((dev < stats.t.ppf(0.5 + p / 2, dof)).mean())
        assert abs(covered - p) < _binomial_tol(p, 200), (p, covered)


@pytest.mark.parametrize(("under", "k"), [(1.0, None), (3.0, None), (1.0, 0.94), (None, None)],
                         ids=["stated", "understated-3x", "k-fixed", "no-Q_err"])
def test_beverloo_errors_cover_the_exponent_at_the_nominal_rate(under, k):
    """300 noisy sets of 8 flow rates (1 % noise) of Q = 0.02 (W/d - 0.94)^1.5.

    Expected coverage as for b_from_variance, with 5 (k fitted) or 6 (k
    fixed) degrees of freedom; tolerance 3 binomial standard deviations.
    """
    rng = np.random.default_rng(3)
    w = np.array([4.0, 5.0, 5.33, 6.0, 6.67, 8.0, 10.0, 12.0])
    q0 = 0.02 * (w - 0.94) ** 1.5
    dev = []
    for _ in range(300):
        q = q0 * (1 + 0.01 * rng.standard_normal(w.size))
        kw = {} if under is None else {"Q_err": 0.01 * q0 / under}
        res = metrics.beverloo_fit(q, w * D, D, k=k, **kw)
        dev.append((float(res["n"]) - 1.5) / float(res["n_stderr"]))
        assert int(res["at_bound"]) == 0
    dof = 5 if k is None else 6
    want = _expected_coverage(dof, scaled_only_up=(under == 1.0))
    got = _coverage(dev)
    for g, w_ in zip(got, want):
        assert abs(g - w_) < _binomial_tol(w_, 300), (got, want)
    if under == 3.0:
        assert float(res["error_scale"]) > 1.5


def test_beverloo_fit_at_a_bound_warns_and_is_flagged():
    # rates that fall with W: the exponent runs to its lower bound 0.1
    w = np.array([4.0, 5.0, 6.0, 8.0, 10.0])
    q = 0.02 * (w - 0.94) ** -0.5
    with pytest.warns(granflow.GranflowWarning, match="ends on a bound"):
        res = metrics.beverloo_fit(q, w * D, D, k=0.94)
    assert int(res["at_bound"]) == 1


# -- flux integrates from wall to wall (the wedge between the last column and the wall) ---
def _flux_bound(ds, geometry):
    """The quadrature's error bound per row, relative to Q (second order in the spacing h).

    ``h^2 (L(z)/12 + 5h/6) max|v''|``: the trapezoid rule over the columns and the
    straight line from the outer columns to the walls (metrics.flux). ``max|v''|`` is
    estimated by the largest second difference of the row, times 2 for what falls
    between the samples (or beyond the last one).
    """
    x = ds["x"].values
    h = float(np.max(np.diff(x)))
    v = ds["v"].values
    d2 = np.nanmax(np.abs(v[:, 2:] - 2 * v[:, 1:-1] + v[:, :-2]), axis=1) / h**2
    lz = geometry.width_at(ds["z"].values)
    return 2.0 * h**2 * (lz / 12 + 5 * h / 6) * d2 / ds.attrs["scene_flow_rate"]


def _trapezoid_nan_zero(ds):
    """The old rule: the trapezoid over all columns, cells beyond the walls counted as 0."""
    return ds["v"].fillna(0.0).integrate("x")


_HOPPER_Z_D = (1.0, 2.0, 3.0, 5.0, 9.1, 20.0, 29.1, 50.0)


@pytest.mark.parametrize("angle", [30.0, 45.0, 60.0, 89.9])
def test_flux_reaches_the_funnel_walls_to_second_order(angle):
    # the kinematic backend's v is the derivative of a psi that is exactly -+Q/2 on the
    # walls, so its integral from wall to wall is exactly Q: what flux() misses is the
    # quadrature's error alone. The old rule (cells beyond a wall as 0) erred by up to
    # half a spacing of v at each wall: 4.7e-3 to 4.1e-2 at h = d/4, first order
    g = granflow.Hopper(40 * D, 6 * D, angle, 60 * D)
    scene = granflow.Scene(g, D, 1e-4, heights=tuple(z * D for z in _HOPPER_Z_D))
    err, old = [], []
    for nx in (161, 321):  # h = d/4, d/8
        f = granflow.solve(scene, model="kinematic", nx=nx)
        q = metrics.flux(f).values / scene.flow_rate
        assert np.all(np.abs(q - 1) <= _flux_bound(f, g) + 1e-12), (nx, q - 1)
        err.append(np.max(np.abs(q - 1)))
        old.append(np.max(np.abs(_trapezoid_nan_zero(f).values / scene.flow_rate - 1)))
    assert err[0] / err[1] > 3.0  # second order (4); the old rule: 2.0-2.5
    assert old[0] > 5 * err[0]


def test_flux_of_a_nearly_vertical_channel_is_q():
    # the finding: 89.9 deg, 6 d orifice, default grid: 0.9935 and 0.9821 of Q at z1, z2
    scene = granflow.scenes.choi2005("hopper", angle=89.9, orifice=6 * D)
    f = granflow.solve(scene, model="kinematic")
    q = metrics.flux(f).values / scene.flow_rate
    old = _trapezoid_nan_zero(f).values / scene.flow_rate
    assert np.all(np.abs(old - 1) > 5e-3)
    assert np.all(np.abs(q - 1) <= _flux_bound(f, scene.geometry) + 1e-12), q - 1
    assert np.all(np.abs(q - 1) < 1e-4)


@pytest.mark.parametrize("cells", [42, 84])  # 1.6 d and 0.8 d
def test_flux_of_cell_centred_silo_data_reaches_the_walls(cells):
    # binned particle data: centres half a cell from the walls; the old rule stopped
    # there and lost a strip of half a cell of v at each wall
    scene = granflow.scenes.choi2005()
    g = scene.geometry
    cell = g.width / cells
    x = -g.width / 2 + (np.arange(cells) + 0.5) * cell
    z = np.array([2.0, 9.1, 29.1, 60.0, 120.0, 160.0]) * D
    v, u, _ = silo_series(x, z, scene.flow_rate, g.width, g.orifice, B)
    ds = granflow.field_dataset(x, z, v, u, scene=scene)
    q = metrics.flux(ds).values / scene.flow_rate
    assert np.all(np.abs(q - 1) <= _flux_bound(ds, g) + 1e-12), q - 1
    wall, _, _ = silo_series(np.array([g.width / 2]), z, scene.flow_rate, g.width, g.orifice, B)
    strip = cell * wall[:, 0] / scene.flow_rate  # both half cells
    old = _trapezoid_nan_zero(ds).values / scene.flow_rate
    high = strip > 1e-3
    assert high.sum() >= 2
    np.testing.assert_allclose(1 - old[high], strip[high], rtol=0.05)
    assert np.all(np.abs(q[high] - 1) < 0.05 * strip[high])  # O(h^2) against O(h)


def test_flux_of_a_window_is_its_own_span_and_keeps_dims():
    # a field that stops more than a spacing short of the walls is not extended
    sf = silo_field()
    window = sf.isel(x=slice(60, 200))
    np.testing.assert_allclose(metrics.flux(window), _trapezoid_nan_zero(window), rtol=1e-12)
    runs = erf_field(runs=3)
    out = metrics.flux(runs)
    assert out.dims == ("run", "z") and out.attrs["units"] == "m2 s-1" and out.name == "flux"
    one = metrics.flux(sf.isel(z=[1]))
    assert float(one[0]) == pytest.approx(float(metrics.flux(sf)[1]), rel=1e-12)
    # empty cells between data, and next to a wall, count as no flow, as before
    holes = sf.copy()
    holes["v"] = sf["v"].where((np.abs(sf["x"]) > 0.01) & (sf["x"] < sf["x"][-3]))
    np.testing.assert_allclose(metrics.flux(holes), _trapezoid_nan_zero(holes), rtol=1e-12)
