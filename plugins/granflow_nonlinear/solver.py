"""Solver of the nonlinear Kinematic Model: :func:`solve_nonlinear`.

``u = b dv/dx`` with ``b = b* Phi(v / v*)``, ``v* = Q / L``, so

    psi_z = b* Phi(psi_x / v*) psi_xx,   psi(walls) = -+ Q/2.

Units: lengths in m (L, W, xc, b*, z, x), ``Q`` in m^2/s, velocities in m/s,
psi in m^2/s.  Conventions of PHYSICS.md (x centred on the axis, z up from the
orifice, ``v = psi_x >= 0`` downward, ``u = psi_z``).

Numerics (shared with the kinematic backend through ``granflow._numerics``:
the mapped coordinate ``eta = x / Lz(z)``, the half domain for a symmetric
scene, the graded nested grids with the orifice edges on nodes, the growing
steps landing on the requested heights and the hopper kink, the Rannacher
start, the Thomas solves and the monotone Hermite output):

* second-order finite differences in eta in flux form,
  ``psi_z = d/dx F(psi_x)`` with ``F(v) = b* v* integral_0^(v/v*) Phi``
  taken on the cell slopes (exact in psi, conservative in v; the integral
  is exact for constant and power closures, and from the piecewise cubic for
  tables and sampled closures, see ``Closure.kernel_spec``: ``rise_fall``
  and plain callables are sampled on ``[0, 2 L/W]`` and interpolated by
  PCHIP to a relative accuracy of 1e-9 (recorded as
  ``closure_sample_error``), constant beyond);
* per step the theta-scheme (4 backward-Euler quarter steps first, then the
  implicit midpoint rule) solved by Newton's method on the tridiagonal
  Jacobian (an M-matrix); convergence is checked at every step; a
  step that does not converge is split (up to 64 sub-steps), and then
  :class:`NonlinearConvergenceError` (a :class:`granflow.ConvergenceError`)
  names the height and the step; no result is returned silently;
* exact mass conservation: psi is held at ``+-Q/2`` on the walls, so
  ``integral v dx = Q`` at every height (the output interpolant integrates
  exactly to the nodal difference); ``v >= 0`` by the limited Hermite slopes;
* degenerate ``Phi(0) = 0`` (power law, finite-speed fronts) needs no floor:
  a node whose two cells are both flat has ``Phi = 0`` and its Jacobian row
  is the identity; the front advances when the neighbouring cell steepens.

Accuracy control (Richardson between nested levels, as in the kinematic
backend, but with the observed order): at level ``s`` (``16 s`` cells across
the half channel, ``s`` times the level-1 steps, ``_R0`` = 0.25 in the
stretched height: half the kinematic backend's, since the z-error dominates
for non-constant closures) the difference
``d_s = max_rows max|v_s - v_{s/2}| / max v`` and the observed order
``p = log2(d_{s/2} / d_s)`` (clipped to [0.5, 2]; to [0.2, min(1, 1/n)]
for a degenerate closure, ``Phi(0) = 0`` with ``Phi ~ s**n`` at small s,
whose fronts limit the max-norm convergence to order ``min(1, 1/n)``) give
the estimate ``d_s / (2^p - 1)`` of the level-s error.  For a non-constant
smooth closure that estimate is used only once two successive observed
orders agree within 0.3 (strongly varying closures converge erratically on
coarse levels, where a single observed order underestimated the error up
to 3x), and only once the thinnest diffusive layer, ``sqrt(4 b* min Phi
z1)`` at the lowest height, spans 8 cells (before that the level
differences can fall at order 2 and then jump: b* = 1e-3 d with Phi from
0.1 to 10 was accepted with an estimate 27x below its error).  Where the observed order is near 2 the extrapolation
``R_s = v_s + (v_s - v_{s/2})/3`` is used with its own estimate, as the
kinematic backend does: from level 8, ``|R_s - R_{s/2}| / (2^q - 1)`` with
``q`` the observed order of the extrapolations (clipped to [2, 3]), valid
while the plain levels are second order (the last observed order >= 1.7,
the last two within 2 +- 1/2); at level 4, where one plain ratio exists,
only if it is within 2^(2 +- 0.3), with the lowest order ``q = 2`` (the
extrapolations converge at order 3 on the paper's silo: the estimate is
then 2x to 10x above the true error).  An undershoot of the extrapolated
``v`` below 0 up to ``1e-3 tol`` (stagnant corners) is set to 0.
:class:`NonlinearToleranceError` is raised when
the observed convergence predicts that ``max_nx`` cannot reach ``tol`` (even
at the best order the method allows: 3 for the extrapolated smooth case,
``min(1, 1/n)`` for fronts) or when the cap is reached.  Newton stops when
its update is below ``min(_NEWTON_REL tol / cells, 1e-6)`` of Q (so at most
about ``1e-2 tol`` in v), or after one update when the quadratic-convergence
constant measured on the previous steps predicts the next one below that;
the predictor extrapolates the last three states (quadratic in z).

Cost: one level (step plan, march, ``b = b* Phi`` at the nodes and the
monotone Hermite output) is one compiled call
(:func:`granflow_nonlinear._kernels.level_nl`) for distinct heights above
the start; the closure is evaluated inside the kernel from its family code
(constant, power, PCHIP table, or a sampled cubic: ``rise_fall`` as a
cubic Hermite with its exact slopes, 1025 points for 1e-9; a plain callable
as PCHIP, up to 65537 points, so it may be slower).

Degenerate power closures ``Phi = c s**n`` in a silo (n a ratio of small
integers, a start profile or an orifice of width W > 0) are solved instead in
the mass coordinate, ``X(psi, z)``, where the fronts are fixed
(:mod:`granflow_nonlinear._mass`), while both fronts stay inside the walls;
when a front reaches a wall the grid in x takes over (level-1 cells
``_N0``, or 8 for ``tol >= 5e-3`` as in the kinematic backend).  Cap: ``_MASS_MAX_N``
= 4096 cells across the stream-function range; measured reachable tol for the
Barenblatt benchmark (walls far; the max-norm error over all x): 1e-6 for
n = 0.5 and 1, 1e-5 for n = 2, 3e-4 for n = 3 (the conditioning limit: a
front known to ``e`` relative gives ``v`` to about ``e**(1/n)``).  From an
orifice (top-hat start, fronts at the orifice edges) the mass path's steps
are uniform in ``2 asinh(sqrt(z / z_s))`` (level-1 step :func:`_r0_orifice`;
:func:`granflow_nonlinear._mass.orifice_steps`): the fronts leave the edges
like ``sqrt(z)``, and steps uniform in ``ln(1 + z/z_s)`` left a z-error of
order 1.5; and for n = 0.5 and 1 the grading exponent is doubled
(:func:`granflow_nonlinear._mass.orifice_grading`), which turns the fronts'
``h**2 log h`` error into a smooth expansion.  Measured on the paper's silo
with s**0.5 at tol 1e-5: levels 1..32 and 7.6x the kinematic PDE path's time
before, 1..16 and 2.8x with the steps alone, 1..8 and 1.6x with both.

In a hopper a degenerate power closure is solved in the mass coordinate too
(:func:`_try_mass_hopper`, flag ``_HOPPER_MASS``): at the orifice psi spans
the whole bottom, so both ends of the psi range start on the walls; the
walls hold them while ``v > 0`` there (the closure is not degenerate at a
wall where the flow touches it, and the velocity is tangent to the wall),
and release them as free fronts (a stagnant zone between front and wall) when the wall
would have to pull them (the implied outer flux ``F(v_wall)`` would be
negative; the release height is located within its step), and take them
back when they reach it again (``_mass_kernels.march_mass_walls``, TR-BDF2
steps, L-stable: the held ends' almost massless cells rang under the
midpoint rule).  Grading: :func:`granflow_nonlinear._mass.grading_exponent`
alone (``_HOPPER_GRADING`` False; the doubled grading made the held end
cells narrower than the rounding of X from 1024 cells for s**0.5).  The
estimate uses the observed order of the extrapolations clipped to [1, 3]
and a safety factor 2 (``_mass._wall_bound_factor``).  Measured
(``benchmarks/nonlinear.py --only hopper``) on the paper's hoppers (30, 45,
60 degrees, heights 9.1d and 29.1d) against the mass coordinate at 4096
cells from 8192 (beyond the cap; within 1e-7 of 2048 cells): s**0.5 and
s**1 meet tol 1e-2 .. 1e-5 with estimate / error 1.4 .. 10.8, in 1 ms ..
0.2 s (1.3 s for s**1 at 45 degrees, tol 1e-5); s**2 meets 1e-2 and 1e-3 at
30 and 60 degrees (1024 cells, about 1 s; the front term, the
conditioning, puts the estimate 1.5e3 .. 5e3 above the error at the
abscissae) and 1e-2 at 45 degrees; s**3 only 1e-2 at 45 degrees (within
3e-5 of the grid in x at 16384 cells).  On the 5d narrow hopper (ends held
throughout) s**0.5 .. s**2 meet 1e-2 .. 1e-5 with estimate / error 1.7 ..
2.4 (2 .. 280 ms); s**3 does not.  Where the mass coordinate cannot meet tol (its
cap, or a march that does not converge: s**3, and s**2 from 2048 cells,
where a released end strands its outermost node) the grid in x answers or
raises its :class:`NonlinearToleranceError`, which then also says why the
mass coordinate declined (``granflow_resolution`` records it as
``mass_coordinate_declined`` when the grid in x answers).
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import granflow.exceptions as gx
from granflow._numerics.checks import finite
from granflow.closures import Closure, resolve

__all__ = [
    "NonlinearConvergenceError",
    "NonlinearError",
    "NonlinearSolution",
    "NonlinearToleranceError",
    "solve_nonlinear",
]

_N0 = 16
#: level-1 step in the stretched height sigma (grid in x).  Half the kinematic
#: backend's: for non-constant closures the z-error dominates there (measured on
#: the paper's silo: rise_fall at tol 1e-5 needs 256 cells instead of 1024)
_R0 = 0.25
#: the same for the mass coordinate (its space error dominates)
_R0_MASS = 0.5
#: the mass coordinate's level-1 step from an orifice (steps uniform in 2 asinh(sqrt(z/zs)),
#: see ``_mass.orifice_steps``), and the looser one of :func:`_r0_orifice`.  Measured on
#: the paper's silo: s**0.5 (grading k = 6) at tol 1e-4..1e-6 meets tol with levels
#: 1..4 / 1..8 / 1..8 at 0.5, where 1.0 needs 1..8 / 1..8 / 1..16 (its z-error brings the
#: v estimate near tol/2); at tol 1e-2 and 1e-3 both need 1..4, and 1.0 costs 15 % less.
#: s**2 at tol 1e-3 needs 1..8 at 0.5, 1..16 at 1.0 (the front term, which the
#: conditioning amplifies for n > 1), at tol 1e-2 1..8 at 0.5 and 1..4 at 1.0
_R0_ORIFICE = 0.5
_R0_ORIFICE_LOOSE = 1.0
#: from an orifice, grade the mass coordinate so that the fronts' speed is smooth in
#: sigma (``_mass.orifice_grading``)
_ORIFICE_GRADING = True
#: level-1 cells of the mass coordinate (half range) for tol >= _LOOSE_TOL
_N0_LOOSE = 8
_LOOSE_TOL = 5e-3
_N_BE = 4
_SAFE = 0.5
_MAX_NX = 16384
_MAXIT = 60
#: Newton tolerance on psi: _NEWTON_REL * tol / cells, Q (so about _NEWTON_REL * tol in v)
_NEWTON_REL = 1e-2
_NEWTON_CAP = 1e-6
_MAX_SPLIT = 64
#: largest undershoot below 0 of the extrapolated v (relative to max v per row,
#: in units of tol) still accepted (and set to 0)
_UNDERSHOOT = 1e-3
#: cap on the cells (across the whole stream-function range) of the mass-coordinate path
_MASS_MAX_N = 4096
#: degenerate power closures in a hopper: the mass coordinate with the walls holding
#: the fronts (``_mass_kernels.march_mass_walls``)
_HOPPER_MASS = True
#: the grading of :func:`granflow_nonlinear._mass.orifice_grading` there too
_HOPPER_GRADING = False


class NonlinearError(gx.ParameterError):
    """Invalid input to the nonlinear solver (names the parameter and its range)."""


class NonlinearToleranceError(NonlinearError, gx.ToleranceError):
    """``tol`` cannot be met within ``max_nx``."""


class NonlinearConvergenceError(gx.ConvergenceError):
    """Newton did not converge on a step even after splitting it into sub-steps."""


@dataclass
class NonlinearSolution:
    """Result of :func:`solve_nonlinear` (arrays ``(len(z), len(x))``, NaN outside walls)."""

    psi: np.ndarray
    v: np.ndarray
    u: np.ndarray
    x_left: np.ndarray
    x_right: np.ndarray
    z: np.ndarray
    x: np.ndarray
    method: str
    reason: str
    error_estimate: float
    v_star: float
    resolution: dict = field(default_factory=dict)
    compute_seconds: float = 0.0


@dataclass
class _Problem:
    L: float
    W: float
    xc: float
    angle: float
    Q: float
    b_star: float
    closure: Closure
    z: np.ndarray
    x: np.ndarray
    tol: float
    max_nx: int
    kind: str
    start: tuple[float, Callable[[np.ndarray], np.ndarray]] | None

    @property
    def v_star(self) -> float:
        return self.Q / self.L


def _finite(name: str, val: Any, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
    return finite(name, val, lo, hi, lo_open, error=NonlinearError)


def _check(L, W, xc, angle, Q, b_star, phi, z, x, tol, max_nx, start) -> _Problem:
    L = _finite("L", L, 0.0, lo_open=True)
    W = _finite("W", W, 0.0, L)
    xc = _finite("xc", xc)
    lim = 0.5 * (L - W)
    if abs(xc) > lim * (1 + 1e-12):
        raise NonlinearError(f"xc = {xc!r} puts the orifice across a wall: need |xc| <= {lim!r}")
    xc = max(-lim, min(lim, xc))
    angle = 0.0 if angle is None else _finite("angle", angle, 0.0, 90.0)
    Q = _finite("Q", Q, 0.0, lo_open=True)
    b_star = _finite("b_star", b_star, 0.0, lo_open=True)
    tol = _finite("tol", tol, 1e-12)
    if tol >= 1.0:
        raise NonlinearError(f"tol = {tol!r} is out of range: need 1e-12 <= tol < 1")
    max_nx = int(max_nx)
    if max_nx < 64:
        raise NonlinearError(f"max_nx = {max_nx} is out of range: need max_nx >= 64")
    closure = resolve(phi)
    z = np.ascontiguousarray(z, dtype=float)
    x = np.ascontiguousarray(x, dtype=float)
    for nm, a in (("z", z), ("x", x)):
        if a.ndim != 1 or a.size == 0 or not np.isfinite(a).all():
            raise NonlinearError(f"{nm} must be a non-empty 1-D array of finite values")
        if a.size > 1 and (a[1:] < a[:-1]).any():
            raise NonlinearError(f"{nm} must be sorted in increasing order")
    if z[0] < 0:
        raise NonlinearError(f"z must be >= 0 (heights above the orifice), got min {z[0]!r}")
    if angle == 0.0:
        kind = "silo"
    else:
        if xc != 0.0:
            raise NonlinearError(f"xc = {xc!r}: a hopper (angle = {angle!r}) needs xc = 0")
        if W == 0.0:
            raise NonlinearError(f"W = 0 with angle = {angle!r}: a hopper needs W > 0")
        kind = "channel" if (angle == 90.0 or W == L) else "hopper"
    if start is not None:
        z0 = _finite("start z0", start[0], 0.0, lo_open=True)
        if kind != "silo" or not callable(start[1]):
            raise NonlinearError("start = (z0, psi0) needs a silo and a callable psi0(x)")
        if z[0] <= z0:
            raise NonlinearError(f"with start z0 = {z0!r} every height must be > z0")
        start = (z0, start[1])
    return _Problem(L, W, xc, angle, Q, b_star, closure, z, x, tol, max_nx, kind, start)


def _geometry(p: _Problem, b_eff: float):
    from granflow._numerics.grid import Geometry

    if p.kind == "silo":
        return Geometry(0, p.L, p.W, p.xc, b_eff, p.Q)
    th = math.radians(p.angle)
    cot = math.cos(th) / math.sin(th)
    return Geometry(1, p.L, p.W, 0.0, b_eff, p.Q, cot, 0.5 * (p.L - p.W) / cot)


def _s_top(p: _Problem) -> float:
    """Largest v/v* expected: the orifice speed Q/W (a point orifice: 4 cells)."""
    w = p.W if p.W > 0 else p.L / (4.0 * p.max_nx)
    return 2.0 * p.L / w


_PHI_MAX: dict = {}


def _b_eff(p: _Problem) -> float:
    """Diffusion length scale (m) for the step stretching: b* max Phi on [1, L/W]."""
    top = max(2.0, min(_s_top(p), 1e4))
    d = p.closure.to_dict()
    key = None
    if d.get("family") != "callable":
        import json

        key = (json.dumps(d, sort_keys=True), top)
        got = _PHI_MAX.get(key)
        if got is not None:
            return p.b_star * got
    ph = max(float(np.max(p.closure(np.geomspace(1.0, top, 33)))), 1e-3)
    if key is not None:
        if len(_PHI_MAX) > 64:
            _PHI_MAX.clear()
        _PHI_MAX[key] = ph
    return p.b_star * ph


@dataclass
class _Level:
    psi: np.ndarray
    v: np.ndarray
    u: np.ndarray
    x_left: np.ndarray
    x_right: np.ndarray
    n_cells: int
    n_steps: int
    min_delta: float  # largest nodal dip of psi, as a relative error of v
    stats: np.ndarray


def _run(p: _Problem, g, spec, level: int) -> _Level:
    from granflow._numerics import _kernels as KS
    from granflow._numerics.grid import default_params, make_steps

    from . import _kernels as K

    code, prm, xb, cb, gb = spec
    eta, eta_f, w, st, w2, idx = _setup(g, level)
    Q, L, W = p.Q, p.L, p.W
    if p.start is not None:
        z0 = p.start[0]
        phi0 = np.clip(np.asarray(p.start[1](eta * L), dtype=float), -0.5 * Q, 0.5 * Q)
    else:
        z0 = 0.0
        if g.kind == 0:
            y = eta * L - g.xc
            phi0 = 0.5 * Q * np.sign(y) if W == 0 else np.clip(Q * y / W, -0.5 * Q, 0.5 * Q)
        else:
            phi0 = Q * eta
    phi0[0] = 0.0 if g.symmetric else -0.5 * Q
    phi0[-1] = 0.5 * Q
    zreq = p.z
    nz = zreq.size
    zpos = zreq[zreq > z0] - z0
    zs, kappa = default_params(g)
    eps = max(1e-14, min(_NEWTON_CAP, _NEWTON_REL * p.tol / (_N0 * level)))
    if zpos.size == nz and K.distinct_positive(zpos):
        # the usual case (distinct heights above the start): one compiled call
        x = p.x
        psi = np.empty((nz, x.size))
        v = np.empty((nz, x.size))
        u = np.empty((nz, x.size))
        n_steps, status, stats, dip = K.level_nl(
            zpos, zreq, level, _R0, zs, kappa, _N_BE, eta, phi0, 1 if g.kind == 1 else 0,
            p.b_star, p.v_star, L, W, g.cot, g.zt, code, prm, xb, cb, gb, eps * Q, _MAXIT,
            _MAX_SPLIT, g.symmetric, eta_f, w, st, w2, Q, x, psi, v, u)
        _raise_status(p, status, stats, z0, level, eta.size - 1)
        Lz = g.width(zreq)
        return _Level(psi, v, u, -0.5 * Lz, 0.5 * Lz, int(eta.size - 1), int(n_steps),
                      float(dip), stats)
    n_steps = 0
    stats = np.zeros(8)
    nrow = np.empty((nz, eta.size))
    if zpos.size:
        zsteps, be, out_at = make_steps(g, zpos, level, _R0, zs, kappa, _N_BE, kink_be=_N_BE)
        n_steps = zsteps.size - 1
        sol, status, stats = K.march_nl(eta, phi0, zsteps, be, out_at, zpos.size,
                                        1 if g.kind == 1 else 0, p.b_star, p.v_star, L, W,
                                        g.cot, g.zt, code, prm, xb, cb, gb, eps * Q, _MAXIT,
                                        _MAX_SPLIT)
        _raise_status(p, status, stats, z0, level, eta.size - 1)
        pos = np.searchsorted(zpos, zreq - z0)
        for i in range(nz):
            nrow[i] = phi0 if zreq[i] <= z0 else sol[pos[i]]
    else:
        nrow[:] = phi0
    if g.symmetric:
        m = eta.size
        phi_f = np.empty((nz, 2 * m - 1))
        phi_f[:, m - 1:] = nrow
        phi_f[:, :m - 1] = -nrow[:, :0:-1]
    else:
        phi_f = np.ascontiguousarray(nrow)
    Lz = g.width(zreq)
    dLz = g.dwidth(zreq)
    vn = np.maximum(np.einsum("jk,rjk->rj", w, phi_f[:, idx]), 0.0) / Lz[:, None]
    bn = p.b_star * p.closure(vn / p.v_star)
    x = p.x
    psi = np.empty((nz, x.size))
    v = np.empty((nz, x.size))
    u = np.empty((nz, x.size))
    _, mind = KS.postprocess(eta_f, phi_f, w, st, w2, Lz, dLz, np.ascontiguousarray(bn), Q,
                             x, psi, v, u)
    if p.start is None and np.any(zreq == 0.0):
        z0m = zreq == 0.0
        u[z0m] = np.where(np.isnan(u[z0m]), np.nan, 0.0)
        if g.kind == 0:
            y = x - p.xc
            if W == 0:
                psi[z0m] = 0.5 * Q * np.sign(y)
                v[z0m] = 0.0
            else:
                psi[z0m] = np.clip(Q * y / W, -0.5 * Q, 0.5 * Q)
                v[z0m] = np.where(np.abs(y) < 0.5 * W, Q / W,
                                  np.where(np.abs(y) == 0.5 * W, 0.5 * Q / W, 0.0))
    # nodal dips of psi (where Phi vanishes the midpoint rule is not
    # positivity-preserving) as an error of v: dip / cell width / max v
    hmin = float(np.min(np.diff(eta)))
    with np.errstate(invalid="ignore", divide="ignore"):
        vmax = np.nanmax(v, axis=1)
        dip = np.where(vmax > 0, np.maximum(-mind, 0.0) / (hmin * Lz) / vmax, 0.0)
    return _Level(psi, v, u, -0.5 * Lz, 0.5 * Lz, int(eta.size - 1), int(n_steps),
                  float(np.max(dip[zreq > z0])) if np.any(zreq > z0) else 0.0, stats)


def _raise_status(p: _Problem, status: int, stats: np.ndarray, z0: float, level: int,
                  cells: int) -> None:
    """The march's status as an exception (0: nothing)."""
    if status == 2:
        raise gx.ParameterError(
            f"closure phi = {p.closure!r} returned {stats[3]!r} at s = v/v* = "
            f"{stats[2]:.6g}; Phi must be finite and non-negative")
    if status != 0:
        raise NonlinearConvergenceError(
            f"Newton iteration did not converge at z = {stats[5] + z0:.6g} m even "
            f"with the step split into {_MAX_SPLIT} sub-steps of {stats[6]:.3g} m "
            f"(level {level}, {cells} cells); closure {p.closure!r}")


_CACHE: dict = {}


def _setup(g, level: int):
    """Grid, mirrored grid and derivative weights (cached per geometry and level)."""
    key = (g, level)
    got = _CACHE.get(key)
    if got is None:
        from granflow._numerics import _kernels as KS
        from granflow._numerics.grid import make_grid

        eta = make_grid(g, level, _N0)
        eta_f = np.concatenate([-eta[:0:-1], eta]) if g.symmetric else eta
        w, st = KS.deriv_weights(eta_f)
        w2 = KS.deriv2_weights(eta_f, st)
        idx = st[:, None] + np.arange(5)[None, :]
        got = (eta, eta_f, w, st, w2, idx)
        for a in got:
            a.flags.writeable = False
        if len(_CACHE) > 256:
            _CACHE.clear()
        _CACHE[key] = got
    return got


_SPECS: dict = {}


def _kernel_spec(closure: Closure, s_top: float):
    """The closure's compiled form (cached by its JSON description when reproducible)."""
    d = closure.to_dict()
    if d.get("family") == "callable":
        return closure.kernel_spec(s_top)
    import json

    key = (json.dumps(d, sort_keys=True), s_top)
    got = _SPECS.get(key)
    if got is None:
        got = closure.kernel_spec(s_top)
        if len(_SPECS) > 64:
            _SPECS.clear()
        _SPECS[key] = got
    return got


def _rel_diff(a: np.ndarray, b: np.ndarray, rows: np.ndarray) -> float:
    """Max over the rows ``rows`` of ``max|a - b| / max|b|`` (NaNs ignored; compiled)."""
    from granflow._numerics._kernels import rel_diff

    if rows.all():
        return float(rel_diff(a, b))
    return float(rel_diff(np.ascontiguousarray(a[rows]), np.ascontiguousarray(b[rows])))


def _monotone_rows(psi: np.ndarray, Q: float) -> np.ndarray:
    """Running maximum along each row (NaNs kept), clipped to ``[-Q/2, Q/2]`` (compiled)."""
    from granflow._numerics._kernels import monotone_rows

    return monotone_rows(np.ascontiguousarray(psi), float(Q))


def _undershoot(v: np.ndarray) -> float:
    """Largest ``-min v / max v`` over the rows (0 if v >= 0)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.nanmin(v, axis=1)
        hi = np.nanmax(v, axis=1)
        r = np.where(hi > 0, -lo / hi, np.where(lo < 0, np.inf, 0.0))
    return float(max(np.max(r), 0.0))


def _front_order(closure: Closure) -> float:
    """Max-norm order of v on a grid in x at a front: ``min(1, 1/n)``, ``Phi ~ s**n`` at 0.

    A front placed to O(h) moves ``v ~ (x_f - x)**(1/n)`` by O(h**(1/n)); the
    exponent n is read off the closure at small s (a power law: exactly).
    """
    d = closure.to_dict()
    if d.get("family") == "power":
        n = float(d["params"]["n"])
    else:
        a, b = closure(np.array([1e-4, 2e-4]))
        n = math.log2(b / a) if a > 0 and b > 0 else 1.0
    return min(1.0, 1.0 / max(n, 1e-3))


_LAYER_CELLS = 8  # cells across the thinnest diffusive layer before a varying Phi's estimate is trusted


def _thinnest_layer(p: _Problem, z0: float) -> tuple[float, float]:
    """``(width, z)``: the thinnest diffusive layer ``sqrt(4 b* min Phi (z - z0))``
    (m) at the lowest requested height z above the start, ``min Phi`` over the
    speeds the flow can reach (``0 <= s <= L/W``)."""
    z = float(p.z[p.z > z0].min())
    smax = min(p.L / p.W, 1e3) if p.W > 0 else 1e3
    phi_min = float(np.min(p.closure(np.linspace(0.0, smax, 257))))
    return math.sqrt(4.0 * p.b_star * max(phi_min, 0.0) * (z - z0)), z


def _plan(p: _Problem, g, spec):
    """Levels 1, 2, 4, ... until an estimate is <= tol/2; see the module docstring."""
    z0 = p.start[0] if p.start is not None else 0.0
    rows = p.z > z0
    if not rows.any():
        r = _run(p, g, spec, 1)
        return r, r.psi, r.v, r.u, 0.0, False, 2.0, [1]
    smax = max(1, p.max_nx // _N0)
    # degenerate closures (Phi(0) = 0): fronts limit the max-norm convergence
    pmax = _front_order(p.closure) if p.closure.degenerate else 2.0
    runs: list[_Level] = []
    levels: list[int] = []
    dv: list[float] = []
    orders: list[float] = []
    raw: list[float] = []  # unclipped observed orders
    R: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    dR: list[float] = []
    # a varying smooth Phi converges erratically until its thinnest diffusive
    # layer is resolved (measured: b* = 1e-3 d and Phi from 0.1 to 10 gave
    # level differences falling at order 2 up to 2048 cells, then a jump 8x
    # larger: an estimate 27x below the error, accepted at tol 3e-4); its
    # estimates count only once that layer spans _LAYER_CELLS cells
    guard = pmax == 2.0 and spec[0] != 0
    layer: list[float] = []  # (layer width, grid extent there), computed when first needed

    def resolved(r: _Level) -> bool:
        if not guard:
            return True
        if not layer:
            w, zl = _thinnest_layer(p, z0)
            layer.extend((w, (0.5 if g.symmetric else 1.0) * float(g.width(zl))))
        return layer[1] / r.n_cells <= layer[0] / _LAYER_CELLS
    s = 1
    while True:
        r = _run(p, g, spec, s)
        runs.append(r)
        levels.append(s)
        est, order = math.inf, 2.0
        if len(runs) >= 2:
            c = runs[-2]
            dv.append(_rel_diff(r.v, c.v, rows))
            if len(dv) >= 2 and dv[-1] > 0 and dv[-2] > 0:
                # degenerate fronts: max-norm order about 1/n, observed down to 0.2
                raw.append(math.log2(dv[-2] / dv[-1]))
                order = min(pmax, max(0.2 if pmax < 2.0 else 0.5, raw[-1]))
                orders.append(order)
            elif pmax < 2.0:
                order = pmax
            est = dv[-1] / (2.0 ** order - 1.0)
            R.append((r.psi + (r.psi - c.psi) / 3.0, r.v + (r.v - c.v) / 3.0,
                      r.u + (r.u - c.u) / 3.0))
            if len(R) >= 2:
                dR.append(_rel_diff(R[-1][1], R[-2][1], rows))
            # nodal psi may dip where Phi vanishes; accept dips whose effect on
            # v is far below the tolerance (they are removed from the output)
            mono = r.min_delta <= 0.1 * p.tol
            estR = math.inf
            # the extrapolation is valid while the plain levels are second order:
            # the last observed order >= 1.7 and the last two within 2 +- 1/2 (as
            # in the kinematic backend; measured: a 2.8 then 1.9 pair, b* << dx,
            # gave an extrapolated estimate 3.5x below its error)
            asym2 = len(raw) >= 2 and all(1.5 <= q <= 2.5 for q in raw[-2:])
            if (pmax == 2.0 and len(dR) >= 2 and dR[-1] > 0 and dR[-2] > 0 and order >= 1.7
                    and asym2):
                qo = min(3.0, max(2.0, math.log2(dR[-2] / dR[-1])))
                estR = dR[-1] / (2.0 ** qo - 1.0)
            elif (pmax == 2.0 and len(dR) == 1 and dR[-1] > 0 and len(dv) == 2
                  and dv[-1] > 0 and 1.7 <= math.log2(dv[-2] / dv[-1]) <= 2.3):
                # level 4: the plain levels show their nominal order 2 (one ratio,
                # within 2^(2 +- 0.3)); the extrapolation's single difference is
                # taken at its lowest order, 2 (about 2x above its measured error,
                # which converges at order 3)
                qo = 2.0
                estR = dR[-1] / 3.0
            if estR <= _SAFE * p.tol and estR < est and mono and resolved(r):
                Rp, Rv, Ru = R[-1]
                # an undershoot of the extrapolated v below 0 far below tol (the
                # stagnant corners, where v ~ 1e-12 .. 1e-8 max v) is set to 0,
                # which only reduces the error
                if _undershoot(Rv) <= _UNDERSHOOT * p.tol:
                    Rv = np.where(Rv < 0, 0.0, Rv)
                    return r, _monotone_rows(Rp, p.Q), Rv, Ru, estR, True, qo, levels
            # a non-constant smooth closure's raw estimate needs the asymptotic
            # regime: two successive observed orders that agree (three differences;
            # strongly varying closures converge erratically on coarse levels).  A
            # constant closure is the linear model: as in the kinematic backend
            settled = (pmax < 2.0 or spec[0] == 0
                       or (len(orders) >= 2 and abs(orders[-1] - orders[-2]) <= 0.3))
            if mono and len(runs) >= 3 and settled and est <= _SAFE * p.tol and resolved(r):
                return r, _monotone_rows(r.psi, p.Q), r.v, r.u, est, False, order, levels
        if len(runs) >= 3 and est > 0:
            # optimistic: the best order the method allows (coarse levels are
            # often pre-asymptotic, with a lower observed order); a smooth closure
            # is extrapolated, whose error converges at order 3
            pbest = 3.0 if pmax == 2.0 else pmax
            need = s * (est / (_SAFE * p.tol)) ** (1.0 / pbest)
            if need > 2 * smax:
                raise NonlinearToleranceError(
                    f"tol = {p.tol:g} cannot be met within max_nx = {p.max_nx} cells across "
                    f"the half channel: the estimated relative error of v is {est:.3g} with "
                    f"{r.n_cells} cells and {r.n_steps} steps (observed order {order:.2f}); "
                    f"even at order {pbest:g} about {_N0 * need:.3g} cells would be needed")
        if 2 * s > smax:
            raise NonlinearToleranceError(
                f"tol = {p.tol:g} cannot be met within max_nx = {p.max_nx} cells across the "
                f"half channel: the estimated relative error of v reached {est:.3g}")
        s *= 2


def _mass_grading(p: _Problem) -> float | None:
    """Grading exponent of the mass-coordinate path, or None where it does not apply."""
    from granflow_nonlinear._mass import grading_exponent

    d = p.closure.to_dict()
    if d.get("family") != "power":
        return None
    if p.kind == "hopper":
        if not _HOPPER_MASS:
            return None
        n = float(d["params"]["n"])
        k = grading_exponent(n)
        if k is not None and _HOPPER_GRADING:
            from granflow_nonlinear._mass import orifice_grading

            k = orifice_grading(k, n)
        return k
    if p.kind != "silo":
        return None
    if p.start is None and p.W <= 0.0:
        return None  # a point orifice has no finite start in the mass coordinate
    n = float(d["params"]["n"])
    k = grading_exponent(n)
    if k is not None and p.start is None and _ORIFICE_GRADING:
        from granflow_nonlinear._mass import orifice_grading

        k = orifice_grading(k, n)
    return k


def _mass_n0(tol: float) -> int:
    """Level-1 cells (half of the stream-function range) of the mass-coordinate path.

    ``_N0``, or ``_N0_LOOSE`` for ``tol >= _LOOSE_TOL``: the three levels its
    error bound needs at least would otherwise all be far finer than tol asks
    (as in the kinematic backend).
    """
    return _N0_LOOSE if tol >= _LOOSE_TOL else _N0


def _r0_orifice(tol: float, n: float) -> float:
    """Level-1 step (in ``2 asinh(sqrt(z/zs))``) of the mass path from an orifice.

    ``_R0_ORIFICE_LOOSE`` for ``tol >= _LOOSE_TOL``, and for ``tol >= 1e-3``
    where ``n <= 1`` (the fronts' conditioning does not amplify their z-error
    in v); else ``_R0_ORIFICE`` (measurements at the constants).
    """
    if tol >= _LOOSE_TOL or (tol >= 1e-3 and n <= 1.0):
        return _R0_ORIFICE_LOOSE
    return _R0_ORIFICE


def _try_mass(p: _Problem, g, t0: float) -> NonlinearSolution | str | None:
    """The mass-coordinate path for ``Phi = c s**n`` in a silo (None: not applicable),
    or in a hopper (:func:`_try_mass_hopper`; a str: why it declined).

    Used while both fronts stay inside the walls at the highest requested
    height (the march reports a front meeting a wall, and the grid in x
    takes over); see :mod:`granflow_nonlinear._mass`.
    """
    from granflow._numerics.grid import default_params, make_steps
    from granflow_nonlinear._mass import orifice_steps, plan_mass

    k = _mass_grading(p)
    if k is None:
        return None
    if p.kind == "hopper":
        return _try_mass_hopper(p, g, t0, k)
    d = p.closure.to_dict()["params"]
    z0 = p.start[0] if p.start is not None else 0.0
    rows = p.z > z0
    if not rows.any():
        return None
    zpos = p.z[rows] - z0
    zs, kappa = default_params(g)

    def steps(level: int):
        if p.start is None:  # orifice start: steps graded like sqrt(z) near it
            return orifice_steps(zpos, level, _r0_orifice(p.tol, float(d["n"])), zs, _N_BE)
        return make_steps(g, zpos, level, _R0_MASS, zs, kappa, _N_BE)

    max_n = min(_MASS_MAX_N, 2 * p.max_nx)
    res = plan_mass(L=p.L, W=p.W, xc=p.xc, Q=p.Q, b_star=p.b_star, v_star=p.v_star,
                    c=float(d["scale"]), n=float(d["n"]), k=k, z0=z0,
                    psi0=None if p.start is None else p.start[1], x=p.x, tol=p.tol,
                    steps=steps, n0=_mass_n0(p.tol), max_n=max_n, maxit=_MAXIT,
                    max_split=_MAX_SPLIT,
                    closure=p.closure)
    if res is None:
        return None
    if res.get("converge_fail"):
        st = res["stats"]
        raise NonlinearConvergenceError(
            f"Newton iteration did not converge at z = {st[5] + z0:.6g} m even with the step "
            f"split into {_MAX_SPLIT} sub-steps of {st[6]:.3g} m (mass coordinate, "
            f"{res['n_cells']} cells); closure {p.closure!r}")
    if res.get("failed"):
        raise NonlinearToleranceError(
            f"tol = {p.tol:g} cannot be met within the mass-coordinate cap of {max_n} cells "
            f"(Phi = s**{d['n']:g}, fronts inside the walls): the estimated relative error of v "
            f"reached {res['reached']:.3g} (levels {res['levels']}); near a front "
            f"v ~ (x_f - x)**(1/n), so an error e in v needs the front to about e**n")
    nz, nx = p.z.size, p.x.size
    psi = np.empty((nz, nx))
    v = np.empty((nz, nx))
    u = np.empty((nz, nx))
    psi[rows], v[rows], u[rows] = res["psi"], res["v"], res["u"]
    if not rows.all():  # z = 0: the orifice profile
        y = p.x - p.xc
        psi[~rows] = np.clip(p.Q * y / p.W, -0.5 * p.Q, 0.5 * p.Q)
        v[~rows] = np.where(np.abs(y) < 0.5 * p.W, p.Q / p.W,
                            np.where(np.abs(y) == 0.5 * p.W, 0.5 * p.Q / p.W, 0.0))
        u[~rows] = 0.0
    xl = np.full(nz, -0.5 * p.L)
    xr = np.full(nz, 0.5 * p.L)
    psi[p.x[None, :] <= xl[:, None]] = -0.5 * p.Q
    psi[p.x[None, :] >= xr[:, None]] = 0.5 * p.Q
    fronts = np.full((nz, 2), np.nan)
    fronts[rows] = res["X"][:, [0, -1]]
    if not rows.all():
        fronts[~rows] = [p.xc - 0.5 * p.W, p.xc + 0.5 * p.W]
    st = res["stats"]
    reason = ("silo, degenerate power closure with the fronts inside the walls: "
              "X(psi, z) in the mass coordinate (fronts at fixed psi = +-Q/2), "
              "Newton-implicit midpoint rule with a Rannacher start, Richardson-extrapolated")
    resd = {"n_cells": int(res["n_cells"]), "n_steps": int(res["n_steps"]),
            "n_rannacher": _N_BE, "coordinate": "mass", "grading_k": k,
            "level": res["level"], "levels": res["levels"], "extrapolated": True,
            "front_term": float(res["front_term"]),
            "front_error_estimate": float(res["front_estimate"]),
            "fronts": fronts.tolist(),
            "newton_iterations": int(st[0]), "n_steps_total": int(res["n_steps_total"]),
            "refined_steps": int(st[1]),
            "max_substeps": int(max(st[7], 1)), "closure": p.closure.to_dict(),
            "r0": _R0_MASS if p.start is not None else _r0_orifice(p.tol, float(d["n"])),
            "n0": _mass_n0(p.tol), "symmetric": False}
    if p.start is not None:
        resd["start_z0"] = p.start[0]
    return NonlinearSolution(psi, v, u, xl, xr, p.z, p.x, "pde", reason, float(res["est"]),
                             p.v_star, resd, time.perf_counter() - t0)


def _try_mass_hopper(p: _Problem, g, t0: float, k: float) -> NonlinearSolution | str:
    """The mass coordinate for ``Phi = c s**n`` in a hopper (see :func:`_try_mass`).

    At the orifice the stream function spans the whole bottom (both ends of
    the psi range on the walls).  The walls hold the ends while ``v > 0``
    there; an end leaves its wall (a front, with a stagnant zone between it
    and the wall) when the wall would have to pull it, and returns to it
    when it reaches it again (``_mass_kernels.march_mass_walls``).  Steps
    as from a silo's orifice, with one ending on the kink ``z_t``.  Returns
    a reason (str) instead where the mass coordinate cannot meet tol (its cap,
    or a march that does not converge: measured for s**3, and s**2 from 2048
    cells, where an end leaving its wall strands its outermost node); the
    grid in x then answers or raises.
    """
    from granflow._numerics.grid import default_params
    from granflow_nonlinear._mass import hopper_steps, plan_mass

    d = p.closure.to_dict()["params"]
    n = float(d["n"])
    rows = p.z > 0.0
    nz, nx = p.z.size, p.x.size
    xl = -0.5 * g.width(p.z)
    xr = 0.5 * g.width(p.z)
    psi = np.full((nz, nx), np.nan)
    v = np.full((nz, nx), np.nan)
    u = np.full((nz, nx), np.nan)
    res: dict = {"levels": [], "n_cells": 0, "n_steps": 0, "level": 0, "est": 0.0,
                 "front_term": 0.0, "front_estimate": 0.0, "stats": np.zeros(8),
                 "n_steps_total": 0, "X": np.zeros((0, 2))}
    if rows.any():
        zpos = p.z[rows]
        zs, _ = default_params(g)
        r0 = _r0_orifice(p.tol, n)

        def steps(level: int):
            return hopper_steps(zpos, level, r0, zs, _N_BE, g.zt)

        max_n = min(_MASS_MAX_N, 2 * p.max_nx)
        res = plan_mass(L=p.L, W=p.W, xc=0.0, Q=p.Q, b_star=p.b_star, v_star=p.v_star,
                        c=float(d["scale"]), n=n, k=k, z0=0.0, psi0=None, x=p.x, tol=p.tol,
                        steps=steps, n0=_mass_n0(p.tol), max_n=max_n, maxit=_MAXIT,
                        max_split=_MAX_SPLIT, closure=p.closure,
                        walls=(p.L, p.W, g.cot), zrows=zpos)
        if res.get("converge_fail") or res.get("failed"):
            # the grid in x answers (or raises its ToleranceError), told why
            if res.get("converge_fail"):
                st = res["stats"]
                why = (f"the mass-coordinate march did not converge at z = {st[5]:.6g} m "
                       f"({res['n_cells']} cells)")
            else:
                why = (f"the mass coordinate reached an estimated error {res['reached']:.3g} "
                       f"within its cap of {max_n} cells (levels {res['levels']}; near a front "
                       f"v ~ (x_f - x)**(1/n), so an error e in v needs the front to about e**n)")
            return why
        psi[rows], v[rows], u[rows] = res["psi"], res["v"], res["u"]
    if not rows.all():  # z = 0: the orifice spans the bottom
        psi[~rows] = p.Q * p.x / p.W
        v[~rows] = p.Q / p.W
        u[~rows] = 0.0
    out = (p.x[None, :] < xl[:, None] * (1 + 1e-12)) | (p.x[None, :] > xr[:, None] * (1 + 1e-12))
    psi[out] = v[out] = u[out] = np.nan
    fronts = np.column_stack((xl, xr))
    if rows.any():
        fronts[rows] = res["X"][:, [0, -1]]
    st = res["stats"]
    reason = ("hopper, degenerate power closure: X(psi, z) in the mass coordinate, the walls "
              "holding the ends of the psi range while v > 0 there (fronts free elsewhere), "
              "Newton-implicit midpoint rule with a Rannacher start, Richardson-extrapolated")
    resd = {"n_cells": int(res["n_cells"]), "n_steps": int(res["n_steps"]),
            "n_rannacher": _N_BE, "coordinate": "mass", "grading_k": k,
            "level": res["level"], "levels": res["levels"], "extrapolated": True,
            "front_term": float(res["front_term"]),
            "front_error_estimate": float(res["front_estimate"]),
            "fronts": fronts.tolist(),
            "on_wall": (np.abs(fronts) >= np.abs(np.column_stack((xl, xr)))).tolist(),
            "newton_iterations": int(st[0]), "n_steps_total": int(res["n_steps_total"]),
            "refined_steps": int(st[1]), "wall_switches": int(st[2]),
            "max_substeps": int(max(st[7], 1)), "closure": p.closure.to_dict(),
            "r0": _r0_orifice(p.tol, n), "n0": _mass_n0(p.tol), "symmetric": False,
            "z_t": g.zt}
    return NonlinearSolution(psi, v, u, xl, xr, p.z, p.x, "pde", reason, float(res["est"]),
                             p.v_star, resd, time.perf_counter() - t0)


def solve_nonlinear(*, L: float, W: float, xc: float = 0.0, angle: float | None = 0.0,
                    Q: float, b_star: float, phi: Any = "constant", z: np.ndarray,
                    x: np.ndarray, tol: float = 1e-3, max_nx: int = _MAX_NX,
                    start: tuple[float, Callable[[np.ndarray], np.ndarray]] | None = None,
                    ) -> NonlinearSolution:
    """Solve the nonlinear Kinematic Model for a silo or hopper.

    Parameters
    ----------
    L, W, xc, angle, Q, z, x, tol, max_nx
        As for the kinematic backend's solver: silo width (m), orifice width
        (m), orifice centre (m), hopper angle from the horizontal (degrees; 0
        or None a flat silo), flow rate per unit depth (m^2/s), sorted heights
        (m) and abscissae (m), max-norm tolerance on v relative to max v per
        row, cap on cells across the half channel.
    b_star : float
        Diffusion length scale b* (m), > 0.
    phi : closure
        Anything :func:`granflow.closures.resolve` accepts.
    start : (z0, psi0), optional
        Start from the stream function ``psi0(x)`` (m^2/s) at height ``z0``
        (m) instead of the orifice (silo only; every height must exceed z0).
        Used for similarity solutions whose point-source start is singular.

    Returns
    -------
    NonlinearSolution

    Raises
    ------
    NonlinearError
        Invalid input (a :class:`granflow.ParameterError`), including a Phi
        that is NaN, infinite or negative at some ``s``.
    NonlinearToleranceError
        tol cannot be met within ``max_nx``.
    NonlinearConvergenceError
        A step did not converge even after splitting it into 64 sub-steps.
    """
    t0 = time.perf_counter()
    p = _check(L, W, xc, angle, Q, b_star, phi, z, x, tol, max_nx, start)
    if p.kind == "channel":
        nz, nx = p.z.size, p.x.size
        xl, xr = np.full(nz, -0.5 * p.W), np.full(nz, 0.5 * p.W)
        psi = np.broadcast_to(p.Q * p.x / p.W, (nz, nx)).copy()
        v = np.full((nz, nx), p.Q / p.W)
        u = np.zeros((nz, nx))
        out = (p.x[None, :] < xl[:, None]) | (p.x[None, :] > xr[:, None])
        psi[out] = v[out] = u[out] = np.nan
        p.closure(np.array([p.L / p.W]))
        return NonlinearSolution(psi, v, u, xl, xr, p.z, p.x, "series",
                                 "vertical channel: exact plug flow v = Q/W (psi_xx = 0)",
                                 0.0, p.v_star, {"forms": ["plug"] * nz},
                                 time.perf_counter() - t0)
    g = _geometry(p, _b_eff(p))
    got = _try_mass(p, g, t0)
    mass_why = None
    if isinstance(got, str):
        mass_why = got
    elif got is not None:
        return got
    spec = _kernel_spec(p.closure, _s_top(p))
    try:
        r, psi, v, u, est, extrap, order, levels = _plan(p, g, spec)
    except NonlinearToleranceError as exc:
        if mass_why is None:
            raise
        raise NonlinearToleranceError(f"{exc} (before that, {mass_why})") from None
    xl, xr = r.x_left, r.x_right
    psi[p.x[None, :] == xl[:, None]] = -0.5 * p.Q
    psi[p.x[None, :] == xr[:, None]] = 0.5 * p.Q
    what = "hopper" if p.kind == "hopper" else "silo"
    reason = (f"{what}: nonlinear psi_z = b* Phi(psi_x/v*) psi_xx has no closed form; "
              "Newton-implicit midpoint rule with a Rannacher start in mapped coordinates")
    res = {"n_cells": r.n_cells, "n_steps": r.n_steps, "n_rannacher": _N_BE,
           "level": levels[-1], "levels": levels, "extrapolated": extrap,
           "observed_order": order, "symmetric": g.symmetric,
           "newton_iterations": int(r.stats[0]), "refined_steps": int(r.stats[1]),
           "max_substeps": int(max(r.stats[7], 1)),
           "closure": p.closure.to_dict(), "r0": _R0, "n0": _N0}
    if g.kind == 1:
        res["z_t"] = g.zt
    if mass_why is not None:
        res["mass_coordinate_declined"] = mass_why
    if p.start is not None:
        res["start_z0"] = p.start[0]
    sample = getattr(p.closure, "sample_error", None)
    if sample is not None:
        res["closure_sample_error"] = float(sample)
    return NonlinearSolution(psi, v, u, xl, xr, p.z, p.x, "pde", reason, float(est),
                             p.v_star, res, time.perf_counter() - t0)
