"""granflow_nonlinear.solver: Phi = 1 against the kinematic backend, the
Barenblatt solution for Phi = s**n, strongly varying Phi, Q-scaling, the hard
cases of PHYSICS.md, convergence failures and closure errors.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

import granflow
from granflow import closures as C
from granflow_kinematic.solver import solve_kinematic
from granflow_nonlinear._exact import barenblatt, barenblatt_front
from granflow_nonlinear.solver import (
    DEFAULT_SETTINGS,
    NonlinearConvergenceError,
    NonlinearToleranceError,
    solve_nonlinear,
)

#: the grid in x only (the mass coordinate off)
GRID_IN_X = dataclasses.replace(DEFAULT_SETTINGS, mass_coordinate=False)

d = 3e-3
L = 0.2
Q = 1e-4
b = 1.3 * d
ZP = np.array([9.1 * d, 29.1 * d])
XP = np.linspace(-L / 2, L / 2, 201)


def rel_rows(a, r):
    return float(np.max(np.nanmax(np.abs(a - r), axis=1) / np.nanmax(np.abs(r), axis=1)))


def flux_ok(sol, rtol=1e-9):
    """Q at every height: psi(right wall) - psi(left wall), and the interpolant's integral."""
    x = sol.x
    for i in range(sol.z.size):
        inside = np.isfinite(sol.psi[i])
        span = sol.psi[i, inside][-1] - sol.psi[i, inside][0]
        if x[inside][0] <= sol.x_left[i] + 1e-15 and x[inside][-1] >= sol.x_right[i] - 1e-15:
            assert span == pytest.approx(Q, rel=rtol)
    return True


def invariants(sol):
    assert np.all(np.isfinite(sol.v[np.isfinite(sol.psi)]))
    assert np.nanmin(sol.v) >= 0.0
    assert np.all(np.diff(sol.psi, axis=1)[np.isfinite(np.diff(sol.psi, axis=1))] >= -1e-12 * Q)
    flux_ok(sol)
    assert math.isfinite(sol.error_estimate)


# ------------------------------------------------------------------ Phi = 1
@pytest.mark.parametrize("case", [dict(W=0.016), dict(W=0.018, angle=45.0),
                                  dict(W=0.012, xc=0.03), dict(W=0.018, angle=30.0)])
@pytest.mark.parametrize("tol", [1e-3, 1e-5])
def test_constant_phi_equals_kinematic(case, tol) -> None:
    s = solve_nonlinear(L=L, Q=Q, b_star=b, phi="constant", z=ZP, x=XP, tol=tol, **case)
    k = solve_kinematic(L=L, Q=Q, b=b, z=ZP, x=XP, tol=tol, method="pde", **case)
    ref = solve_kinematic(L=L, Q=Q, b=b, z=ZP, x=XP, tol=min(1e-8, tol / 100),
                          method="pde" if "angle" in case else "auto", **case)
    assert rel_rows(s.v, ref.v) <= tol
    assert s.error_estimate <= tol
    assert rel_rows(s.v, k.v) <= tol
    invariants(s)
    # scaled closure: Phi = c is the kinematic model with b = c b*
    s2 = solve_nonlinear(L=L, Q=Q, b_star=b / 2, phi=C.constant(2.0), z=ZP, x=XP, tol=tol, **case)
    assert rel_rows(s2.v, ref.v) <= tol


# ------------------------------------------------------------------ Barenblatt
LB = 0.4  # wide silo: the front stays inside 0.3 L


def _bb_heights(n):
    vs = Q / LB
    xf = lambda z: barenblatt_front(z, Q, b, vs, n)  # noqa: E731
    zf = lambda frac: brentq(lambda z: xf(z) - frac * LB, 1e-14, 1e8)  # noqa: E731
    return zf(0.02), np.array([zf(0.1), zf(0.3)]), xf


@pytest.mark.parametrize("n", [0.5, 1.0, 2.0, 3.0])
def test_barenblatt_satisfies_the_pde(n) -> None:
    vs = Q / LB
    z = 0.05
    xf = barenblatt_front(z, Q, b, vs, n)
    x = np.linspace(-1.6 * xf, 1.6 * xf, 40001)
    h = x[1] - x[0]
    dz = 1e-6 * z
    _, v = barenblatt(x, z, Q, b, vs, n)
    vz = (barenblatt(x, z + dz, Q, b, vs, n)[1] - barenblatt(x, z - dz, Q, b, vs, n)[1]) / (2 * dz)
    F = b * (0.5 * (v[1:] + v[:-1]) / vs) ** n * np.diff(v) / h   # b* Phi(v/v*) v_x
    rhs = np.diff(F) / h
    inner = np.abs(x[1:-1]) < 0.8 * xf
    assert np.max(np.abs(vz[1:-1] - rhs)[inner]) <= 1e-5 * np.max(np.abs(vz))
    assert np.trapezoid(v, x) == pytest.approx(Q, rel=1e-4)  # trapezoid error at the front
    psi, _ = barenblatt(x, z, Q, b, vs, n)
    assert np.allclose(np.gradient(psi, x)[1:-1][inner], v[1:-1][inner], rtol=1e-3,
                       atol=1e-4 * v.max())
    assert barenblatt(np.array([1.0001 * xf]), z, Q, b, vs, n)[1][0] == 0.0


# tolerances the backend accepts for the Barenblatt case (walls far; mass coordinate,
# cap settings.mass_max_n cells): every one must be met, with an estimate within 10x
BB_TOLS = {0.5: (1e-2, 1e-4, 1e-6), 1.0: (1e-2, 1e-4, 1e-6), 2.0: (1e-1, 1e-3, 1e-4, 1e-5),
           3.0: (1e-1, 1e-2, 1e-3, 3e-4)}
BB_SLOW = {(0.5, 1e-6), (1.0, 1e-6), (2.0, 1e-5), (3.0, 3e-4)}


def _near_fronts(x, fronts):
    """x plus abscissae 10^-2 .. 10^-13 relative on either side of each front: near a
    front of order 1/n the error of v sits within the front's own error of it, so the
    max over these is the max-norm error over all x."""
    eps = 10.0 ** -np.arange(2, 14)
    extra = [sg * f * (1.0 + side * eps) for f in fronts for sg in (-1, 1) for side in (-1, 1)]
    return np.unique(np.concatenate([x, *extra]))


def _bb_solve(n, tol, nx=801, settings=DEFAULT_SETTINGS):
    vs = Q / LB
    z0, Z, xf = _bb_heights(n)
    X = _near_fronts(np.linspace(-LB / 2, LB / 2, nx), [xf(z) for z in Z])
    s = solve_nonlinear(L=LB, W=0.0, Q=Q, b_star=b, phi=C.power(n), z=Z, x=X, tol=tol,
                        start=(z0, lambda x: barenblatt(x, z0, Q, b, vs, n)[0]),
                        settings=settings)
    ref = np.array([barenblatt(X, z, Q, b, vs, n)[1] for z in Z])
    return s, ref, X, Z, xf


@pytest.mark.parametrize("n, tol", [
    pytest.param(n, t, marks=[pytest.mark.slow] if (n, t) in BB_SLOW else [])
    for n, ts in BB_TOLS.items() for t in ts])
def test_barenblatt(n, tol) -> None:
    """Started from the Barenblatt profile at z0 (front at 0.02 L: a point source is
    singular); max-norm error of v and the front position within tol, estimate within
    10x of the true error.  The top height puts the front exactly on an abscissa of
    the output (the worst case of the conditioning limit)."""
    s, ref, X, Z, xf = _bb_solve(n, tol)
    err = rel_rows(s.v, ref)
    assert err <= tol
    assert s.error_estimate <= tol
    assert err / 10 <= s.error_estimate <= 10 * err
    assert s.resolution["coordinate"] == "mass"
    dx = LB / 800
    for i, z in enumerate(Z):
        # the computed fronts (the ends of the mass coordinate)
        left, right = s.resolution["fronts"][i]
        assert abs(right - xf(z)) <= tol * xf(z) and abs(left + xf(z)) <= tol * xf(z)
        # front seen in v: the outermost abscissa where v exceeds tol * max v
        wet = X[s.v[i] > tol * s.v[i].max()]
        xt = xf(z) * math.sqrt(1.0 - tol ** n)  # exact: [1 - (x/xf)^2]^(1/n) = tol
        assert abs(wet[-1] - xt) <= tol * xf(z) + dx
        assert abs(-wet[0] - xt) <= tol * xf(z) + dx
    invariants(s)


@pytest.mark.parametrize("n, tol", [(3.0, 1e-4), pytest.param(2.0, 1e-6, marks=pytest.mark.slow)])
def test_barenblatt_tight_tol_is_a_clear_error(n, tol) -> None:
    """Beyond the reachable tol (the fronts' conditioning) the error says what it reached."""
    with pytest.raises(granflow.ToleranceError, match=r"cannot be met.*reached \d"):
        _bb_solve(n, tol, nx=201)


def test_barenblatt_grid_in_x_estimate_is_not_optimistic() -> None:
    """Without the mass coordinate (grid in x, max-norm order min(1, 1/n) at the
    fronts) the estimate uses that order: it does not fall below the true error, and
    n = 3 (order 1/3) says at once that it cannot reach 0.1 within the cap."""
    s, ref, *_ = _bb_solve(2.0, 1e-1, settings=GRID_IN_X)
    assert s.resolution.get("coordinate") is None
    assert s.resolution["observed_order"] == pytest.approx(0.5)
    err = rel_rows(s.v, ref)
    assert err <= 1e-1 and err <= s.error_estimate <= 10 * err
    with pytest.raises(NonlinearToleranceError, match="order 0.33"):
        _bb_solve(3.0, 1e-1, settings=GRID_IN_X)


@pytest.mark.parametrize("n", [0.5, 1.0])
def test_mass_coordinate_agrees_with_the_grid_in_x(n) -> None:
    """The paper's silo, orifice start, fronts inside the walls: the two methods of the
    backend (mass coordinate, grid in x) agree within their tolerances."""
    kw = dict(L=L, W=0.016, Q=Q, b_star=b, phi=C.power(n), z=ZP, x=XP, tol=1e-3)
    m = solve_nonlinear(**kw)
    assert m.resolution["coordinate"] == "mass"
    invariants(m)
    g = solve_nonlinear(**kw, settings=GRID_IN_X)
    assert g.resolution.get("coordinate") is None
    assert rel_rows(m.v, g.v) <= 2e-3


def test_mass_coordinate_hands_over_when_a_front_reaches_a_wall() -> None:
    """Tall heights: the fronts reach the walls, the grid in x answers."""
    s = solve_nonlinear(L=L, W=0.016, Q=Q, b_star=b, phi=C.power(1.0),
                        z=np.array([9.1 * d, 300 * d]), x=XP, tol=1e-2)
    assert s.resolution.get("coordinate") is None
    invariants(s)


def test_mass_coordinate_scale_q_and_the_orifice_row() -> None:
    """Mass coordinate: Phi = c s**n is b* -> c b*; v/Q is invariant under rescaling
    Q; a row at z = 0 is the orifice profile."""
    z = np.array([0.0, 9.1 * d, 29.1 * d])
    kw = dict(L=L, W=0.016, z=z, x=XP, tol=1e-4)
    a = solve_nonlinear(Q=Q, b_star=b, phi=C.power(2.0, scale=3.0), **kw)
    c = solve_nonlinear(Q=Q, b_star=3.0 * b, phi=C.power(2.0), **kw)
    q = solve_nonlinear(Q=37.0 * Q, b_star=b, phi=C.power(2.0, scale=3.0), **kw)
    for s in (a, c, q):
        assert s.resolution["coordinate"] == "mass"
    invariants(a)
    assert np.allclose(a.v, c.v, rtol=1e-9, atol=1e-12 * np.max(a.v))
    assert np.allclose(q.v / (37.0 * Q), a.v / Q, rtol=1e-9, atol=1e-12 * np.max(a.v / Q))
    inside = np.abs(XP) < 0.008
    assert np.allclose(a.v[0, inside], Q / 0.016) and np.all(a.v[0, np.abs(XP) > 0.008] == 0)
    assert a.resolution["fronts"][0] == pytest.approx([-0.008, 0.008])


def test_orifice_steps_are_uniform_in_the_sqrt_stretching() -> None:
    """From an orifice the mass path steps uniformly in tau = 2 asinh(sqrt(z/zs)), lands on
    every height, splits the first step into backward-Euler sub-steps, nests by level."""
    from granflow_nonlinear._mass import orifice_steps

    zs, zout = 2e-3, np.array([9.1 * d, 29.1 * d])
    for level in (1, 2, 8):
        z, be, out_at = orifice_steps(zout, level, 1.0, zs, 4)
        assert np.all(np.diff(z) > 0) and z[0] == 0.0
        assert list(z[1:][out_at >= 0]) == list(zout) and list(out_at[out_at >= 0]) == [0, 1]
        assert be[:4].all() and not be[4:].any()
        assert np.allclose(z[1:4], z[4] * np.arange(1, 4) / 4)  # Rannacher sub-steps
        tau = 2.0 * np.arcsinh(np.sqrt(z[4:] / zs))
        seg = np.searchsorted(z[4:], zout[0])  # the first segment's steps, then the second
        assert np.allclose(np.diff(tau[:seg + 1]), tau[0], rtol=1e-9)
        assert np.allclose(np.diff(tau[seg:]), np.diff(tau[seg:])[0], rtol=1e-9)
        assert z.size - 4 == level * (orifice_steps(zout, 1, 1.0, zs, 4)[0].size - 4)


@pytest.mark.parametrize("tol", [1e-3, 1e-4, 1e-5])
def test_mass_coordinate_estimate_bounds_the_error_on_the_paper_silo(tol) -> None:
    """The paper's silo with Phi = s**0.5 from the orifice (top-hat start, fronts at the
    orifice edges): the estimate bounds the true error (against a tol = 1e-9 reference,
    whose own estimate, 3.4e-10, is added to the error; it agrees with an independent
    4096-cell k = 3 extrapolation to 1.3e-10), and so do the fronts' estimates; tol =
    1e-5 is met with the levels 1..8 (steps graded like sqrt(z) at the start and the
    doubled grading k = 6; before, 1..32).  Measured: estimate / error = 1.34, 1.26, 1.05
    for v, 1.9, 1.8, 1.9 for the fronts."""
    kw = dict(L=L, W=0.016, Q=Q, b_star=b, phi=C.power(0.5), z=ZP, x=XP)
    ref = solve_nonlinear(tol=1e-9, **kw)
    s = solve_nonlinear(tol=tol, **kw)
    assert s.resolution["coordinate"] == "mass" and ref.resolution["coordinate"] == "mass"
    err = rel_rows(s.v, ref.v)
    assert err + ref.error_estimate <= s.error_estimate <= tol
    # the fronts (ends of the mass coordinate), relative to the wet half-width
    fr, fref = np.array(s.resolution["fronts"]), np.array(ref.resolution["fronts"])
    half = 0.5 * (fref[:, 1] - fref[:, 0])
    assert np.max(np.abs(fr - fref) / half[:, None]) <= s.resolution["front_error_estimate"]
    assert s.resolution["front_error_estimate"] <= tol
    if tol == 1e-5:
        assert s.resolution["levels"][-1] <= 8
    invariants(s)


def test_mass_grading_exponents() -> None:
    from granflow_nonlinear._mass import grading_exponent

    assert [grading_exponent(n) for n in (0.5, 1.0, 2.0, 3.0)] == [3.0, 2.0, 3.0, 4.0]
    assert grading_exponent(math.pi) is None and grading_exponent(0.0) is None


# ------------------------------------------------------------------ other closures
def _strong(s):
    return 0.1 + 9.9 * s * s / (1.0 + s * s)  # from 0.1 to 10: ratio 100


@pytest.mark.parametrize("phi", [_strong, C.table([0.0, 1.0, 3.0, 20.0], [0.1, 1.0, 10.0, 10.0]),
                                 C.rise_fall(low=0.05, peak=5.0)])
@pytest.mark.parametrize("angle", [0.0, 45.0])
@pytest.mark.parametrize("tol", [1e-2, pytest.param(1e-3, marks=pytest.mark.slow)])
def test_strongly_varying_phi(phi, angle, tol) -> None:
    W = 0.016 if angle == 0 else 0.018
    s = solve_nonlinear(L=L, W=W, angle=angle, Q=Q, b_star=b, phi=phi, z=ZP, x=XP, tol=tol)
    ref = solve_nonlinear(L=L, W=W, angle=angle, Q=Q, b_star=b, phi=phi, z=ZP, x=XP,
                          tol=tol / 100)
    assert rel_rows(s.v, ref.v) <= tol
    assert s.error_estimate <= tol
    invariants(s)


def test_rescaling_q_scales_v() -> None:
    kw = dict(L=L, W=0.016, b_star=b, phi=C.rise_fall(), z=ZP, x=XP, tol=1e-4)
    a = solve_nonlinear(Q=Q, **kw)
    c = solve_nonlinear(Q=37.0 * Q, **kw)
    assert np.allclose(c.v / (37.0 * Q), a.v / Q, rtol=1e-9, atol=1e-12 * np.max(a.v / Q))
    assert np.allclose(c.u / (37.0 * Q), a.u / Q, rtol=1e-8,
                       atol=1e-9 * np.nanmax(np.abs(a.u / Q)))
    assert c.v_star == pytest.approx(37.0 * Q / L)


def test_u_is_the_local_b_times_dv_dx() -> None:
    clo = C.rise_fall()
    s = solve_nonlinear(L=L, W=0.016, Q=Q, b_star=b, phi=clo, z=ZP, x=XP, tol=1e-6)
    dvdx = np.gradient(s.v, XP, axis=1)
    bl = b * clo(s.v / (Q / L))
    inner = slice(5, -5)
    assert np.allclose(s.u[:, inner], (bl * dvdx)[:, inner], rtol=0,
                       atol=2e-3 * np.abs(s.u).max())


# ------------------------------------------------------------------ hard cases
HARD = {
    "point orifice": dict(W=0.0),
    "W near L": dict(W=0.99 * L),
    "b << dx": dict(W=0.016, b_star=1e-3 * d),
    "b >> L": dict(W=0.016, b_star=50 * L),
    "tall": dict(W=0.016, z=np.array([9.1 * d, 300 * d, 600 * d])),
    "hopper 89.9": dict(W=0.018, angle=89.9),
    "hopper 90": dict(W=0.018, angle=90.0),
    "hopper 3": dict(W=0.018, angle=3.0, z=np.array([2 * d, 5 * d])),
    "hopper kink": dict(W=0.018, angle=60.0, z=None),
    "off-centre": dict(W=0.012, xc=-0.09 + 0.006),
    "narrow 5d": dict(L=5 * d, W=2 * d, x=np.linspace(-2.5 * d, 2.5 * d, 41)),
    "wide 1000d": dict(L=1000 * d, W=5 * d, x=np.linspace(-500 * d, 500 * d, 801)),
}
CLOSURES = {"constant": C.constant(), "power1": C.power(1.0), "power0.5": C.power(0.5),
            "rise_fall": C.rise_fall(), "strong": _strong}


@pytest.mark.parametrize("case", list(HARD))
@pytest.mark.parametrize("phi", ["constant", "power1", "rise_fall"])
def test_hard_cases(case, phi) -> None:
    _hard(case, phi, 1e-2)


@pytest.mark.slow
@pytest.mark.parametrize("case", list(HARD))
@pytest.mark.parametrize("phi", list(CLOSURES))
@pytest.mark.parametrize("tol", [1e-3, 1e-4])
def test_hard_cases_tight(case, phi, tol) -> None:
    _hard(case, phi, tol)


#: the hard cases that cannot meet tol (measured; every other one must meet it):
#: (case, closure, tol) -> what the clear error must say.  Phi = s (fronts, order 1 on
#: the grid in x where the mass coordinate does not apply) at tol 1e-4: the observed
#: convergence predicts more cells than the cap (measured: estimates 0.027, 0.021 and
#: 9.5e-4 at 128, 256 and 2048 cells)
_BEYOND = "cannot be met within max_nx"
HARD_UNMET: dict = {("point orifice", "power1", 1e-4): _BEYOND,
                    ("hopper kink", "power1", 1e-4): _BEYOND,
                    ("narrow 5d", "power1", 1e-4): _BEYOND}


def _hard(case, phi, tol) -> None:
    """Each hard case either meets tol (invariants, estimate <= tol) or, where listed
    in HARD_UNMET, raises the clear ToleranceError: the outcome is pinned, not free."""
    kw = dict(L=L, Q=Q, b_star=b, z=ZP, x=XP, tol=tol)
    kw.update(HARD[case])
    if kw["z"] is None:  # heights around the kink z_t of a 60 degree hopper
        zt = 0.5 * (L - kw["W"]) * math.tan(math.radians(kw["angle"]))
        kw["z"] = np.array([0.5 * zt, zt, 1.01 * zt, 2 * zt])
    expect = HARD_UNMET.get((case, phi, tol))
    if expect is not None:
        with pytest.raises(NonlinearToleranceError, match=expect):
            solve_nonlinear(phi=CLOSURES[phi], **kw)
        return
    s = solve_nonlinear(phi=CLOSURES[phi], **kw)
    invariants(s)
    assert s.error_estimate <= tol


# ------------------------------------------------------------------ failures
def test_non_convergence_is_a_clear_error() -> None:
    settings = dataclasses.replace(DEFAULT_SETTINGS, maxit=1, max_split=2)
    with pytest.raises(NonlinearConvergenceError, match=r"did not converge at z = "):
        solve_nonlinear(L=L, W=0.016, Q=Q, b_star=b, phi=C.power(2.0), z=ZP, x=XP,
                        settings=settings)
    assert issubclass(NonlinearConvergenceError, granflow.ConvergenceError)


def test_bad_phi_in_the_solve_names_s() -> None:
    def phi(s):
        return np.where(s > 5.0, -1.0, 1.0)

    with pytest.raises(granflow.ParameterError, match=r"at s = v/v\* = 5(\.\d+)?;"):
        solve_nonlinear(L=L, W=0.016, Q=Q, b_star=b, phi=phi, z=ZP, x=XP)


def test_cap_gives_tolerance_error() -> None:
    with pytest.raises(NonlinearToleranceError, match="max_nx"):
        solve_nonlinear(L=L, W=0.016, Q=Q, b_star=b, phi="rise_fall", z=ZP, x=XP, tol=1e-9,
                        max_nx=64)


@pytest.mark.parametrize("kw, match", [(dict(b_star=0.0), "b_star"), (dict(W=2 * L), "W"),
                                       (dict(tol=2.0), "tol"), (dict(angle=120.0), "angle"),
                                       (dict(phi="nope"), "closure name")])
def test_invalid_input(kw, match) -> None:
    args = dict(L=L, W=0.016, Q=Q, b_star=b, z=ZP, x=XP)
    args.update(kw)
    with pytest.raises(granflow.ParameterError, match=match):
        solve_nonlinear(**args)


# ------------------------------------------------------------------ compiled paths
@pytest.mark.parametrize("case", [dict(W=0.016), dict(W=0.018, angle=60.0),
                                  dict(W=0.012, xc=0.03)])
@pytest.mark.parametrize("phi", [C.rise_fall(), C.table([0, 1, 2, 4, 12], [1, 2.5, 3.4, 2.5, 1.5]),
                                 _strong])
def test_fused_level_equals_the_general_path(case, phi, monkeypatch) -> None:
    """One compiled call per level (distinct heights) gives what the step-by-step path
    gives: psi and v exactly, u to the closure's sampling accuracy (the kernel uses
    the sampled interpolant, the general path the closure itself)."""
    from granflow_nonlinear import _kernels as K

    kw = dict(L=L, Q=Q, b_star=b, phi=phi, z=np.array([9.1 * d, 29.1 * d, 100 * d]), x=XP,
              tol=1e-3, **case)
    a = solve_nonlinear(**kw)
    monkeypatch.setattr(K, "distinct_positive", lambda z: False)
    g = solve_nonlinear(**kw)
    assert np.array_equal(a.v, g.v, equal_nan=True)
    assert np.array_equal(a.psi, g.psi, equal_nan=True)
    # u = b* Phi(v/v*) v_x with the sampled Phi (PCHIP of a plain callable: its
    # error between the samples exceeds the midpoint error it records)
    assert np.nanmax(np.abs(a.u - g.u)) <= 1e-6 * np.nanmax(np.abs(g.u))
    assert a.error_estimate == g.error_estimate


@pytest.mark.parametrize("k", [1.0, 2.0, 3.5, 8.0])
def test_rise_fall_kernel_spec_hermite(k) -> None:
    """rise_fall is sampled as a cubic Hermite with its exact slopes: 1e-9 relative
    with 1025 points, and the compiled Phi and its integral agree with the closure."""
    from scipy.integrate import quad

    from granflow_nonlinear._kernels import phi_eval

    clo = C.rise_fall(sharpness=k)
    spec = clo.kernel_spec(25.0)
    assert spec[2].size == 1025 and clo.sample_error <= 1e-9
    for s in (0.0, 1e-6, 0.37, 2.0, 7.7, 24.9):
        P, G = phi_eval(*spec, s)
        assert P == pytest.approx(float(clo(np.array([s]))[0]), rel=1e-8, abs=1e-12)
        Gq = quad(lambda t: float(clo(np.array([t]))[0]), 0.0, s, limit=200)[0]
        assert G == pytest.approx(Gq, rel=1e-8, abs=1e-12)
    # the slope at s = 0 (finite for k = 1)
    assert np.isfinite(clo.derivative(np.array([0.0]))[0])


@pytest.mark.parametrize("k, n, c", [(3.0, 0.5, 1.0), (6.0, 0.5, 2.5), (4.0, 1.0, 1.0),
                                     (4.0, 3.0, 0.7)])
def test_compiled_mass_output_equals_mass_output(k, n, c) -> None:
    """The compiled psi, v, u for Phi = c s**n equal the numpy ``mass_output``."""
    from granflow_nonlinear._mass import mass_output, mass_output_power, slopes

    sig = np.linspace(-1.0, 1.0, 65)
    X = np.array([0.05 * sig + 0.01 * np.sin(2.0 * sig), 0.03 * sig])
    D = slopes(X, 2.0 / 64)
    x = np.linspace(-0.07, 0.07, 301)
    vs = Q / L
    ref = mass_output(X, D, k, Q, x, b, vs, C.power(n, c))
    got = mass_output_power(X, D, k, Q, x, b, vs, c, n)
    for a, r in zip(got, ref, strict=True):
        # rounding only: psi from the binomial sum of I_t(k, k), the rest in the same order
        assert np.allclose(a, r, rtol=1e-12, atol=1e-14 * np.abs(r).max())


def test_mass_speed_equals_mass_output() -> None:
    from granflow_nonlinear._mass import mass_output, slopes, speed

    sig = np.linspace(-1.0, 1.0, 65)
    X = np.array([0.05 * sig + 0.01 * np.sin(2.0 * sig), 0.03 * sig])
    D = slopes(X, 2.0 / 64)
    x = np.linspace(-0.07, 0.07, 301)
    ref = mass_output(X, D, 3.0, Q, x, 0.0, 1.0, None, False)[1]
    assert np.allclose(speed(X, D, 3.0, Q, x), ref, rtol=1e-12, atol=1e-15 * ref.max())


def test_strongly_varying_phi_with_tiny_b_is_not_accepted_before_its_layers_resolve() -> None:
    # b* = 1e-3 d with Phi from 0.1 to 10: the level differences fell at order 2
    # up to 2048 cells, then jumped 8x once the thinnest diffusive layer
    # (sqrt(4 b* 0.1 z1) = 0.18 mm, 3.7 cells at 2048) began to be resolved;
    # the solver accepted there at tol 3e-4 with an estimate of 8e-5 and a true
    # error of 2.2e-3.  Its estimate now counts only with 8 cells per layer.
    kw = dict(L=L, W=0.016, Q=Q, b_star=1e-3 * d, phi=_strong, z=ZP, x=XP)
    s = solve_nonlinear(tol=3e-3, **kw)
    ref = solve_nonlinear(tol=1e-4, **kw)  # 16384 cells (the cap), estimate 2.6e-6
    assert rel_rows(s.v, ref.v) <= 3e-3
    assert s.error_estimate <= 3e-3
    layer = math.sqrt(4 * 1e-3 * d * 0.1 * ZP[0])
    assert (0.5 * L) / s.resolution["n_cells"] <= layer / 8
