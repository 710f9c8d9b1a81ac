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

Degenerate power closures ``Phi = c s**n`` are solved instead in the mass
coordinate, ``X(psi, z)``, where the fronts are fixed: in a silo while both
fronts stay inside the walls, in a hopper with the walls holding the ends of
the psi range (:mod:`granflow_nonlinear._mass_solve`, which describes both
paths, their caps and measurements; ``_HOPPER_MASS`` enables the hopper's).
Where the mass coordinate cannot meet tol the grid in x answers or raises its
:class:`NonlinearToleranceError`, which then also says why the mass
coordinate declined (``granflow_resolution`` records it as
``mass_coordinate_declined`` when the grid in x answers).  The level control
of the grid in x is :func:`granflow_nonlinear._levels._plan`.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import granflow as gx
from granflow.numerics.checks import finite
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
    from granflow.numerics.grid import Geometry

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
    from granflow.numerics import kernels as KS
    from granflow.numerics.grid import default_params, make_steps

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
        from granflow.numerics import kernels as KS
        from granflow.numerics.grid import make_grid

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
    from granflow_nonlinear._levels import _plan
    from granflow_nonlinear._mass_solve import _try_mass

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
