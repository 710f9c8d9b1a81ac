"""PDE solver of the Kinematic Model (granflow_kinematic._pde, _kernels).

References: the exact silo series (independent code path), scipy's banded
solver, finite differences of the solver's own output in z at fixed x (the
physical PDE psi_z = b psi_xx, which checks the mapped-coordinate derivation),
and finer runs.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from granflow_kinematic import _kernels as K
from granflow_kinematic import _pde as P
from granflow_kinematic import _series as S

d = 3e-3
L = 0.2
b = 1.3 * d
Q = 1e-4
ZS = np.array([9.1 * d, 29.1 * d])


def silo(W=0.016, xc=0.0, L_=L, b_=b):
    return P.Geometry(0, L_, W, xc, b_, Q)


def hopper(angle, W=0.018, L_=L, b_=b):
    th = math.radians(angle)
    cot = math.cos(th) / math.sin(th)
    return P.Geometry(1, L_, W, 0.0, b_, Q, cot, 0.5 * (L_ - W) / cot)


def rel(a, r):
    return float(np.max(np.nanmax(np.abs(a - r), axis=1) / np.nanmax(np.abs(r), axis=1)))


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 51, 200])
def test_thomas_matches_solve_banded(n):
    from scipy.linalg import solve_banded

    rng = np.random.default_rng(n)
    lo, up = rng.normal(size=n), rng.normal(size=n)
    di = 2.5 + np.abs(lo) + np.abs(up)
    rhs = rng.normal(size=n)
    ab = np.zeros((3, n))
    ab[0, 1:] = up[:-1]
    ab[1] = di
    ab[2, :-1] = lo[1:]
    ref = solve_banded((1, 1), ab, rhs)
    x = np.empty(n)
    K.thomas(lo, di, up, rhs, np.empty(n), x)
    assert np.allclose(x, ref, rtol=1e-12, atol=1e-12)
    x2 = np.empty(n)
    K.thomas2(lo, di, up, rhs, *(np.empty(n) for _ in range(4)), x2)
    assert np.allclose(x2, ref, rtol=1e-12, atol=1e-12)


def test_steps_land_on_heights_and_kink():
    g = hopper(45)
    zout = np.sort(np.array([0.5 * g.zt, 9.1 * d, 40 * d]))
    assert zout[-1] > g.zt
    for lev in (1, 2, 4):
        zs, be, out_at = P.make_steps(g, zout, lev, 0.5, 0.01, 1.0, 4)
        assert zs[0] == 0 and np.all(np.diff(zs) > 0)
        assert g.zt in zs
        assert np.array_equal(zs[1:][out_at >= 0], zout)
        assert be.sum() == 4 and np.all(be[:4])
    # nesting: the coarse step end points are a subset of the fine ones
    z1 = P.make_steps(g, zout, 2, 0.5, 0.01, 1.0, 4)[0][4:]
    z2 = P.make_steps(g, zout, 4, 0.5, 0.01, 1.0, 4)[0][4:]
    gap = np.min(np.abs(z1[:, None] - z2[None, :]), axis=1)
    assert np.all(gap <= 1e-12 * z1)


def test_grid_nodes_on_orifice_edges_and_nested():
    g = silo(W=0.016, xc=0.03)
    e1 = P.make_grid(g, 2)
    e2 = P.make_grid(g, 4)
    for edge in ((0.03 - 0.008) / L, (0.03 + 0.008) / L):
        assert np.min(np.abs(e1 - edge)) < 1e-15
    assert np.all(np.isin(np.round(e1, 14), np.round(e2, 14)))
    assert e1[0] == -0.5 and e1[-1] == 0.5


@pytest.mark.parametrize("W,xc", [(0.016, 0.0), (0.016, 0.04), (0.0, 0.0)])
def test_silo_second_order_against_series(W, xc):
    x = np.linspace(-L / 2, L / 2, 201)
    ref = S.silo_exact(x, ZS, Q, b, L, W, xc, eps=1e-15)[1]
    errs = [rel(P.solve_level(silo(W, xc), ZS, x, s).v, ref) for s in (8, 16, 32)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 1.8) and np.all(orders < 2.3), (errs, orders)


def test_richardson_raises_order():
    x = np.linspace(-L / 2, L / 2, 201)
    ref = S.silo_exact(x, ZS, Q, b, L, 0.016, 0.0, eps=1e-15)[1]
    v = {s: P.solve_level(silo(), ZS, x, s).v for s in (4, 8, 16)}
    e8 = rel(v[8] + (v[8] - v[4]) / 3, ref)
    e16 = rel(v[16] + (v[16] - v[8]) / 3, ref)
    assert math.log2(e8 / e16) > 2.7


def test_symmetric_half_domain_equals_full_domain():
    x = np.linspace(-L / 2, L / 2, 201)
    ref = S.silo_exact(x, ZS, Q, b, L, 0.016, 0.0, eps=1e-15)[1]
    half = P.solve_level(silo(), ZS, x, 16)
    full = P.solve_level(silo(xc=1e-300), ZS, x, 16)  # forces the full interval
    assert not silo(xc=1e-300).symmetric
    e_half, e_full = rel(half.v, ref), rel(full.v, ref)
    assert e_half < 3e-4 and e_full < 3e-4
    # oddness of psi, evenness of v
    assert np.allclose(half.psi, -half.psi[:, ::-1], atol=1e-15 * Q)
    assert np.allclose(half.v, half.v[:, ::-1], rtol=1e-12)


@pytest.mark.parametrize("angle", [0.5, 30, 60, 89.9])
def test_hopper_satisfies_physical_pde(angle):
    """Mapped-coordinate derivation check: at fixed x, dpsi/dz = u = b psi_xx."""
    g = hopper(angle)
    z0 = 20 * d if angle != 0.5 else 5 * d
    dz = 1e-3 * z0
    zz = np.array([z0 - dz, z0, z0 + dz])
    Lz = float(g.width(z0 - dz))
    x = np.linspace(-0.45 * Lz, 0.45 * Lz, 81)
    r = P.solve_level(g, zz, x, 64)
    dpsidz = (r.psi[2] - r.psi[0]) / (2 * dz)
    scale = np.max(np.abs(r.u[1]))
    assert np.max(np.abs(dpsidz - r.u[1])) < 2e-3 * max(scale, 1e-3 * Q / L)


def test_hopper_wall_tangency_and_flux():
    g = hopper(30)
    zq = np.array([0.0, 5 * d, g.zt, 29.1 * d])
    Lz = g.width(zq)
    for i in range(zq.size):
        x = np.array([-Lz[i] / 2, 0.0, Lz[i] / 2])
        r = P.solve_level(g, zq, x, 16)
        assert r.psi[i, 0] == -Q / 2 and r.psi[i, -1] == Q / 2
    r = P.solve_level(g, zq, np.linspace(-L / 2, L / 2, 101), 16)
    assert r.flux_rel_error < 1e-12
    # outside the funnel: NaN
    assert np.isnan(r.v[1, 0]) and np.isfinite(r.v[3, 0])
    assert np.allclose(r.x_right - r.x_left, Lz)


def _uniform_steps(zend, n, n_be):
    zs = np.linspace(0.0, zend, n + 1)
    if n_be:
        zs = np.concatenate([zs[1] * np.arange(n_be) / n_be, zs[1:]])
    be = np.zeros(zs.size - 1, dtype=np.bool_)
    be[:n_be] = True
    out_at = np.full(zs.size - 1, -1, dtype=np.int64)
    out_at[-1] = 0
    return zs, be, out_at


@pytest.mark.parametrize("n_be", [0, 2, 4])
def test_rannacher_removes_ringing_point_orifice(n_be):
    """Point orifice, 4 huge uniform steps (b dz/h^2 ~ 60): pure CN rings
    (psi not monotone at the nodes), Rannacher start-up does not."""
    g = silo(W=0.0)
    eta = P.make_grid(g, 8)
    phi0 = np.full(eta.size, Q / 2)
    phi0[0] = 0.0
    zs, be, out_at = _uniform_steps(2 * d, 4, n_be)
    phi = K.march(eta, phi0, zs, be, out_at, 1, 0, b, L, 0.0, 0.0, math.inf)
    dmin = np.min(np.diff(phi[0]))
    if n_be == 0:
        assert dmin < -1e-3 * Q
    else:
        assert dmin >= -1e-15 * Q


@pytest.mark.parametrize("lev", [4, 8, 16])
def test_no_ringing_point_orifice_solver_steps(lev):
    """Point orifice with large sigma steps: v >= 0, psi monotone at nodes,
    and v single-peaked once the grid resolves the Gaussian."""
    g = silo(W=0.0)
    x = np.linspace(-L / 2, L / 2, 801)
    zq = np.array([2 * d, 9.1 * d, 29.1 * d])
    r = P.solve_level(g, zq, x, lev, r0=2.0)
    assert r.min_delta >= -1e-15 * Q and np.all(r.v >= 0)
    for row in r.v:
        half = row[400:]
        assert np.all(np.diff(half) <= 1e-12 * half.max()), "oscillation in v"


def test_tall_integration_plug_and_conservation():
    g = silo()
    x = np.linspace(-L / 2, L / 2, 101)
    zq = np.array([300 * d, 1000 * d, 3000 * d])
    r = P.solve_level(g, zq, x, 16)
    ref = S.silo_exact(x, zq, Q, b, L, 0.016, 0.0, eps=1e-15)[1]
    assert rel(r.v, ref) < 1e-4
    assert r.flux_rel_error < 1e-12


def test_compiled_helpers_match_numpy():
    from granflow.numerics import kernels as NK

    rng = np.random.default_rng(5)
    a = rng.normal(size=(3, 40))
    c = rng.normal(size=(3, 40))
    a[1, :5] = np.nan
    c[2] = np.nan  # a row with no data is skipped
    d_ = np.nanmax(np.abs(a - c)[:2], axis=1) / np.nanmax(np.abs(c)[:2], axis=1)
    assert NK.rel_diff(a, c) == pytest.approx(np.max(d_), rel=1e-15)
    assert NK.rel_diff(np.full((1, 3), np.nan), np.ones((1, 3))) == 0.0
    psi = np.cumsum(rng.normal(0.1, 1.0, size=(2, 30)), axis=1)
    psi[0, 3] = np.nan
    ref = psi.copy()
    for r in range(2):
        ok = np.isfinite(ref[r])
        ref[r, ok] = np.clip(np.maximum.accumulate(ref[r, ok]), -1.0, 1.0)
    out = NK.monotone_rows(psi, 2.0)
    np.testing.assert_array_equal(out, ref)
    assert np.isnan(out[0, 3])


@pytest.mark.parametrize("angle", [30.0, 60.0])
def test_step_plan_lands_on_heights_and_kink_and_flags_outputs(angle):
    g = hopper(angle)
    z = np.array([0.2 * g.zt, g.zt * 1.5, 2.5 * g.zt])
    zs, kappa = P.default_params(g)
    zsteps, be, out_at = P.make_steps(g, z, 2, 0.5, zs, kappa, 4)
    assert zsteps[0] == 0.0 and np.all(np.diff(zsteps) > 0)
    assert g.zt in zsteps and all(zi in zsteps for zi in z)
    assert be[:4].all() and not be[4:].any()
    ends = np.flatnonzero(out_at >= 0)
    np.testing.assert_array_equal(out_at[ends], np.arange(z.size))
    np.testing.assert_array_equal(zsteps[ends + 1], z)
