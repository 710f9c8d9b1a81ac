"""granflow_nonlinear in hoppers with degenerate power closures ``Phi = s**n``.

The mass coordinate ``X(psi, z)`` with walls that hold the ends of the psi
range while ``v > 0`` there and release them as free fronts
(``_mass_walls_kernels.march_mass_walls``), checked against a much finer solve of
its own (fixed levels, Richardson; :func:`_mass_ref`) and against the grid in
x (mapped coordinates, an independent discretisation), with the invariants
(exact flux, ``v >= 0``), the wall condition and the clear error where tol
cannot be met (s**3: the fronts' conditioning).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import granflow
from granflow import closures as C
from granflow.numerics.grid import default_params
from granflow_nonlinear import _mass as M
from granflow_nonlinear import _problem as P
from granflow_nonlinear._march import _run
from granflow_nonlinear._mass_solve import _mass_grading, _r0_orifice
from granflow_nonlinear.solver import DEFAULT_SETTINGS, NonlinearToleranceError, solve_nonlinear

d = 3e-3
L = 0.2
Q = 1e-4
b = 1.3 * d
W = 0.018
ZP = np.array([9.1 * d, 29.1 * d])
XP = np.linspace(-L / 2, L / 2, 201)
# the 5d-wide narrow hopper (kink z_t = 1.75d)
NARROW = dict(L=5 * d, W=1.5 * d, angle=45.0, z=np.array([1 * d, 2 * d, 5 * d, 20 * d]),
              x=np.linspace(-2.5 * d, 2.5 * d, 201))


def rel_rows(a, r):
    return float(np.max(np.nanmax(np.abs(a - r), axis=1) / np.nanmax(np.abs(r), axis=1)))


def _mass_ref(Lw, Wo, angle, n, z, x, level=64):
    """v from the mass coordinate at the fixed levels ``level/2`` and ``level``
    (``32 level`` cells), Richardson-extrapolated, Newton to 1e-12 L.

    Measured at level 64 (2048 cells) against level 128 (4096 cells): within
    3e-8 .. 4.2e-7 on the paper's hoppers (s**0.5, s**1, 30/45/60 degrees) and
    5e-8 .. 4.6e-7 on the narrow hopper (s**0.5 .. s**2), at least 5x below the
    errors the tests below compare with it.
    """
    p = P._check(Lw, Wo, 0.0, angle, Q, b, C.power(n), z, x, 1e-6, 16384, None)
    g = P._geometry(p, P._b_eff(p))
    k = _mass_grading(p)
    zs, _ = default_params(g)
    r0 = _r0_orifice(1e-6, n)
    Xs = []
    for s in (level // 2, level):
        zst, be, oa = M.hopper_steps(z, s, r0, zs, P._N_BE, g.zt)
        lev, status, _ = M.mass_level(s, 16, k, L=Lw, W=Wo, xc=0.0, Q=Q, b_star=b,
                                      v_star=Q / Lw, c=1.0, n=n, z0=0.0, psi0=None,
                                      zsteps=zst, be=be, out_at=oa, n_out=oa.max() + 1,
                                      eps=1e-12, maxit=60, max_split=64,
                                      walls=(Lw, Wo, g.cot))
        assert status == 0
        Xs.append(lev.X)
    XR = M.richardson(Xs[1], Xs[0])
    half = 0.5 * np.minimum(Lw, Wo + 2.0 * z * g.cot)
    XR[:, 0] = np.maximum(XR[:, 0], -half)
    XR[:, -1] = np.minimum(XR[:, -1], half)
    D = M.slopes(XR, 2.0 / (XR.shape[1] - 1))
    v = M.speed(XR, D, k, Q, x)
    M.wall_fix(XR, k, Q, x, half, np.where(Wo + 2.0 * z * g.cot < Lw, g.cot, 0.0), v)
    v[np.abs(x)[None, :] > half[:, None] * (1 + 1e-12)] = np.nan
    return v


def invariants(s, Qv=Q):
    inside = np.isfinite(s.psi)
    assert np.all(np.isfinite(s.v[inside])) and np.nanmin(s.v) >= 0.0
    dpsi = np.diff(s.psi, axis=1)
    assert np.all(dpsi[np.isfinite(dpsi)] >= -1e-12 * Qv)
    assert np.nanmax(np.abs(s.psi)) <= 0.5 * Qv * (1 + 1e-12)
    # NaN exactly outside the walls
    out = np.abs(s.x)[None, :] > s.x_right[:, None] * (1 + 1e-12)
    assert np.all(np.isnan(s.v[out])) and np.all(np.isfinite(s.v[~out]))


# measured (est / true error against _mass_ref, tol 1e-2 .. 1e-5): 1.4 .. 10.8 on the
# paper's hoppers for s**0.5 and s**1, 1.7 .. 2.4 on the narrow hopper for s**0.5 .. s**2
CASES = [(a, n) for a in (30.0, 45.0, 60.0) for n in (0.5, 1.0)]


@pytest.mark.parametrize("angle, n", CASES)
@pytest.mark.parametrize("tol", [1e-3, pytest.param(1e-4, marks=pytest.mark.slow)])
def test_paper_hoppers_meet_tol_with_a_bounding_estimate(angle, n, tol) -> None:
    kw = dict(L=L, W=W, angle=angle, Q=Q, b_star=b, phi=C.power(n), z=ZP, x=XP)
    s = solve_nonlinear(tol=tol, **kw)
    assert s.resolution["coordinate"] == "mass"
    invariants(s)
    err = rel_rows(s.v, _mass_ref(L, W, angle, n, ZP, XP))
    assert err <= s.error_estimate <= tol


@pytest.mark.slow
@pytest.mark.parametrize("angle", [30.0, 60.0])
def test_paper_hoppers_square_closure_at_1e_3(angle) -> None:
    """s**2, fronts released by the walls: the estimate is the front term (v within
    twice the fronts' change of them; measured 4e3 .. 5e3 above the error at the
    output abscissae).  The answer has 1024 cells (from levels up to 4096), so the
    reference is finer than the solver's cap: 4096 cells from 8192 (within 1.4e-10 ..
    2.3e-8 of 2048 from 4096; the error is 4.5e-8 .. 5.8e-8)."""
    kw = dict(L=L, W=W, angle=angle, Q=Q, b_star=b, phi=C.power(2.0), z=ZP, x=XP)
    s = solve_nonlinear(tol=1e-3, **kw)
    assert s.resolution["coordinate"] == "mass"
    invariants(s)
    err = rel_rows(s.v, _mass_ref(L, W, angle, 2.0, ZP, XP, level=256))
    assert err <= s.error_estimate <= 1e-3


@pytest.mark.parametrize("n", [0.5, 1.0, 2.0])
def test_narrow_hopper_meets_tight_tol(n) -> None:
    kw = dict(NARROW, Q=Q, b_star=b, phi=C.power(n))
    s = solve_nonlinear(tol=1e-4, **kw)
    assert s.resolution["coordinate"] == "mass"
    invariants(s)
    err = rel_rows(s.v, _mass_ref(NARROW["L"], 1.5 * d, 45.0, n, NARROW["z"], NARROW["x"]))
    assert err <= s.error_estimate <= 1e-4


def test_mass_coordinate_agrees_with_the_grid_in_x() -> None:
    """An independent discretisation: the grid in x (mapped coordinates) at 4096 cells
    across the half channel.  Its own error is about its change from 2048 cells
    (measured: order 2 at the output abscissae here, change 1.2e-6)."""
    kw = dict(L=L, W=W, angle=45.0, Q=Q, b_star=b, phi=C.power(1.0), z=ZP, x=XP)
    s = solve_nonlinear(tol=1e-4, **kw)
    p = P._check(L, W, 0.0, 45.0, Q, b, C.power(1.0), ZP, XP, 1e-4, 16384, None)
    g = P._geometry(p, P._b_eff(p))
    spec = P._kernel_spec(p.closure, P._s_top(p))
    g128 = _run(p, g, spec, 128).v
    g256 = _run(p, g, spec, 256).v
    assert rel_rows(s.v, g256) <= s.error_estimate + rel_rows(g256, g128)


@pytest.mark.parametrize("angle, n, zd, held", [(60.0, 1.0, 9.1, True), (45.0, 2.0, 9.1, True),
                                                (30.0, 0.5, 9.1, False),
                                                (30.0, 1.0, 29.1, False)])
def test_walls_hold_or_release_the_ends(angle, n, zd, held) -> None:
    """Abscissae through both walls of one row: the flux is exactly Q, and either the
    ends are on the walls with v > 0 and the velocity tangent to the wall (u = -+ v
    cot(theta) below the kink, 0 above), or they are fronts with a stagnant zone."""
    z = zd * d
    cot = 1.0 / math.tan(math.radians(angle))
    hw = 0.5 * min(L, W + 2.0 * z * cot)
    x = np.linspace(-hw, hw, 4001)
    s = solve_nonlinear(L=L, W=W, angle=angle, Q=Q, b_star=b, phi=C.power(n),
                        z=np.array([z]), x=x, tol=1e-4)
    invariants(s)
    assert s.psi[0, -1] - s.psi[0, 0] == pytest.approx(Q, rel=1e-14)
    # the interpolant's integral; measured 2e-11 .. 4e-8 (trapezoid rule on 4001 points)
    assert np.trapezoid(s.v[0], x) == pytest.approx(Q, rel=1e-6)
    assert s.resolution["on_wall"] == [[held, held]]
    if held:
        assert s.v[0, 0] > 0.1 * s.v[0].max() and s.v[0, -1] > 0.1 * s.v[0].max()
        slope = cot if 2.0 * hw < L else 0.0
        assert s.u[0, -1] == pytest.approx(-slope * s.v[0, -1], rel=1e-12)
        assert s.u[0, 0] == pytest.approx(slope * s.v[0, 0], rel=1e-12)
    else:
        fr = s.resolution["fronts"][0]
        assert -hw < fr[0] and fr[1] < hw
        assert np.all(s.v[0, x > fr[1]] == 0.0) and np.all(s.v[0, x < fr[0]] == 0.0)


def test_cubic_closure_in_a_hopper_is_a_clear_tolerance_error() -> None:
    """s**3: a front known to e relative gives v to about e**(1/3); the mass coordinate
    declines and the grid in x (order 1/3) says it cannot reach tol."""
    with pytest.raises(NonlinearToleranceError, match="cannot be met.*mass-coordinate"):
        solve_nonlinear(L=L, W=W, angle=30.0, Q=Q, b_star=b, phi=C.power(3.0), z=ZP, x=XP,
                        tol=1e-3)
    assert issubclass(NonlinearToleranceError, granflow.ToleranceError)


def test_hopper_mass_path_can_be_disabled() -> None:
    """Without it the grid in x answers as before (a loose tol for s**0.5)."""
    settings = dataclasses.replace(DEFAULT_SETTINGS, hopper_mass=False)
    s = solve_nonlinear(L=L, W=W, angle=45.0, Q=Q, b_star=b, phi=C.power(0.5), z=ZP, x=XP,
                        tol=1e-2, settings=settings)
    assert s.resolution.get("coordinate") is None
    invariants(s)
