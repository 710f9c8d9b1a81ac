"""Single entry point of the Kinematic Model backend: :func:`solve_kinematic`.

Units: lengths in m (L, W, xc, b, z, x), the flow rate per unit depth ``Q`` in
m^2/s, velocities in m/s, the stream function in m^2/s.  Conventions are those
of PHYSICS.md: x horizontal centred on the silo axis, z upward from the
orifice plane, ``v >= 0`` downward speed, ``v = dpsi/dx``, ``u = dpsi/dz``,
walls ``psi = -Q/2`` (left) and ``+Q/2`` (right).

Method choice (``method="auto"``)
---------------------------------
* Flat-bottom silo (``angle`` 0 or None):

  - ``"erf"`` (free erf box, no walls) when at every requested height the
    walls cannot matter: a bound on the walls' effect on v (1.5 x the free v
    at the walls, relative to its maximum) is below ``tol/10`` and the free
    flux outside the walls is below 1e-12 Q (so Q is conserved);
  - otherwise ``"series"``: the exact Neumann solution, per height the
    cheaper of the cosine series (large ``b z/L^2``) and the mirror-image sum
    of erf boxes (small ``b z/L^2``), with term counts from rigorous tail
    bounds at ``min(tol/10, 1e-13)`` (the estimate reported is that bound: it may be far
    below the true error's tolerance, and the factor-10 agreement rule does
    not apply to it).
  - At ``z = 0`` the exact initial data are returned (v is the orifice box,
    discontinuous; for a point orifice the delta is carried by psi and v = 0).

* Hopper (0 < angle < 90): ``"pde"`` (mapped-coordinate Crank-Nicolson with
  Rannacher start-up, see ``_pde``).  ``angle = 90`` (or ``W = L``) is a
  vertical channel of width W with exact plug flow (``"series"``).  The free
  solution is never used for a hopper: its walls touch the orifice edges.

Accuracy control (PDE)
----------------------
The error measure is ``max over rows of max_x |v - v_exact| / max_x v`` at
the requested heights and abscissae.  Resolution level ``s`` = 1, 2, 4, 8,
...: ``n0 s`` cells across the half channel (smoothly graded, orifice edges
on nodes; ``n0 = 16``, or 8 for ``tol >= 5e-3``, where the three levels the
control needs at least would otherwise all be far finer than tol asks) and ``s`` times the level-1 steps (step 0.5 in the stretched
variable ``sigma``); consecutive levels are nested in x and z, so the
second-order error expands cleanly in ``1/s``.  After each level:

* plain estimate ``E_s = |v_s - v_{s/2}| / (2^p - 1)`` (Richardson), trusted
  only once two successive level pairs agree with an asymptotic expansion
  (see ``_plain_estimate``): at level 4 the ratio of the (1, 2) and (2, 4)
  differences must match the nominal order 2 (2^(2 +- 1/2)); later the last
  two ratios must both show order >= 1.5, or agree with each other within
  2^(1/2) at an order >= 1/2 (reduced order, e.g. first order in flat or
  huge-b hoppers), ``p`` the smaller observed order capped at 2; differences
  below ``max(1e-11, 1e-3 tol)`` in both pairs count as converged.
  Pre-asymptotic coarse levels can agree far better than they converge (a
  flat 11 deg hopper: ratio 7 then 2; a b = 100 L hopper: levels 1-4 carry
  the same error above the kink), so a single pair is never trusted;
* extrapolation ``R_s = v_s + (v_s - v_{s/2}) / 3`` (also for psi and u)
  with estimate ``|R_s - R_{s/2}| / (2^p - 1)``, ``p`` the observed order of
  the extrapolations (from three of them, clipped to [2, 3]); valid only
  while the plain levels are second order (their last two ratios within
  2^(2 +- 1/2)) and when it is below the plain estimate;
* the first level (>= 4) where either estimate is <= tol/2 is returned: the
  extrapolation when available (needs levels >= 8, nodal psi monotone and no
  undershoot of v beyond 1e-13 max v, the latter set to 0), else the plain
  level-s solution.  ``error_estimate`` is the estimate of what is returned.
* If the observed convergence predicts that the cap ``max_nx`` (cells across
  the half channel) cannot reach tol, or the cap is hit,
  :class:`ToleranceError` states the error reached.

The factor-10 agreement of ``error_estimate`` with the true error is a
property of the PDE path (tested); for "series" and "erf" it is a bound.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import granflow.exceptions
from granflow.numerics.checks import finite

__all__ = [
    "KinematicError",
    "ToleranceError",
    "KinematicSolution",
    "solve_kinematic",
    "estimate_kinematic",
]

_METHODS = ("auto", "series", "erf", "pde")
_N0 = 16          # cells across the half channel at level s = 1 ...
_N0_LOOSE = 8     # ... and when tol >= _LOOSE_TOL, where the three levels the error
_LOOSE_TOL = 5e-3  # control needs at least are already finer than tol asks
_R0 = 0.5         # step in sigma at level s = 1
_N_BE = 4         # Rannacher: backward-Euler sub-steps replacing the first step
#                   (4 quarter steps: with 2 half steps u = b psi_xx kept a visible
#                   remnant of the orifice kink at large first steps; v was alike)
_SAFE = 0.5       # accept when estimate <= _SAFE * tol
_MAX_NX = 16384   # default cap on cells across the half channel
_SERIES_FLOOR = 1e-13  # series tails below this fraction of Q/L whatever tol


class KinematicError(granflow.exceptions.ParameterError):
    """Invalid input to the Kinematic Model solver."""


class ToleranceError(KinematicError, granflow.exceptions.ToleranceError):
    """The requested tolerance cannot be met within the resolution cap."""


@dataclass
class KinematicSolution:
    """Result of :func:`solve_kinematic`.

    Attributes
    ----------
    psi, v, u : (len(z), len(x)) arrays
        Stream function (m^2/s), downward speed (m/s), horizontal velocity
        (m/s); NaN at abscissae outside the walls at that height.
    x_left, x_right : (len(z),) arrays
        Wall positions (m) per row.
    z, x : the requested heights and abscissae (m).
    method : "series" | "erf" | "pde"
    reason : why this method was chosen.
    error_estimate : estimated (pde) or bounded (series, erf) max over rows of
        ``max|v - v_exact| / max v`` at that row.
    resolution : dict of resolution data (n_terms per row, or n_cells,
        n_steps, n_rannacher, level, ...).
    compute_seconds : wall time of the solve (s).
    """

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
    resolution: dict = field(default_factory=dict)
    compute_seconds: float = 0.0


# ------------------------------------------------------------------ checking
def _finite(name: str, val: Any, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
    return finite(name, val, lo, hi, lo_open, error=KinematicError)


@dataclass
class _Problem:
    L: float
    W: float
    xc: float
    angle: float
    Q: float
    b: float
    z: np.ndarray
    x: np.ndarray
    tol: float
    method: str
    max_nx: int
    kind: str  # "silo" | "hopper" | "channel"


def _check(L, W, xc, angle, Q, b, z, x, tol, method, max_nx) -> _Problem:
    L = _finite("L", L, 0.0, lo_open=True)
    W = _finite("W", W, 0.0, L)
    if W < 1e-14 * L:  # below round-off of the positions: a point orifice
        W = 0.0
    xc = _finite("xc", xc)
    lim = 0.5 * (L - W)
    if abs(xc) > lim * (1 + 1e-12):
        raise KinematicError(
            f"xc = {xc!r} puts the orifice (width W = {W!r}) across a wall: need "
            f"|xc| <= (L - W)/2 = {lim!r}")
    xc = max(-lim, min(lim, xc))
    angle = 0.0 if angle is None else _finite("angle", angle, 0.0, 90.0)
    Q = _finite("Q", Q, 0.0, lo_open=True)
    b = _finite("b", b, 0.0, lo_open=True)
    tol = _finite("tol", tol, 1e-12)
    if tol >= 1.0:
        raise KinematicError(f"tol = {tol!r} is out of range: need 1e-12 <= tol < 1")
    if not isinstance(method, str) or method not in _METHODS:
        raise KinematicError(f"method = {method!r} is not one of {_METHODS}")
    try:
        max_nx = int(max_nx)
    except (TypeError, ValueError):
        raise KinematicError(f"max_nx must be an integer, got {max_nx!r}") from None
    if max_nx < 64:
        raise KinematicError(f"max_nx = {max_nx} is out of range: need max_nx >= 64")
    z = np.asarray(z, dtype=float)
    x = np.asarray(x, dtype=float)
    for nm, a in (("z", z), ("x", x)):
        if a.ndim != 1 or a.size == 0:
            raise KinematicError(f"{nm} must be a non-empty 1-D array, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise KinematicError(f"{nm} must contain only finite values")
        if a.size > 1 and (a[1:] < a[:-1]).any():
            raise KinematicError(f"{nm} must be sorted in increasing order")
    if z[0] < 0:
        raise KinematicError(f"z must be >= 0 (heights above the orifice), got min {z[0]!r}")
    if angle == 0.0:
        kind = "silo"
    else:
        if xc != 0.0:
            raise KinematicError(
                f"xc = {xc!r}: a hopper (angle = {angle!r}) needs a centred orifice, xc = 0")
        if W == 0.0:
            raise KinematicError(
                f"W = 0 with angle = {angle!r}: a hopper needs an orifice of width W > 0 "
                "(point-orifice wedges are not supported)")
        kind = "channel" if (angle == 90.0 or W == L) else "hopper"
    return _Problem(L, W, xc, angle, Q, b, np.ascontiguousarray(z), np.ascontiguousarray(x),
                    tol, method, max_nx, kind)


# ------------------------------------------------------------------ pieces
def _hopper_geometry(p: _Problem):
    from ._pde import Geometry

    if p.kind == "silo":
        return Geometry(0, p.L, p.W, p.xc, p.b, p.Q)
    th = math.radians(p.angle)
    cot = math.cos(th) / math.sin(th)
    zt = 0.5 * (p.L - p.W) / cot if cot > 0 else math.inf
    return Geometry(1, p.L, p.W, 0.0, p.b, p.Q, cot, zt)


def _free_ok(p: _Problem) -> tuple[bool, float]:
    """Can the walls be ignored at all requested heights?  (ok, max bound)."""
    from ._series import free_wall_effect

    worst = 0.0
    for zi in p.z:
        if zi == 0.0:
            continue
        dv, dm = free_wall_effect(float(zi), p.L, p.Q, p.b, p.W, p.xc)
        if dm > 1e-12 or dv > 0.1 * p.tol:
            return False, max(dv, dm)
        worst = max(worst, dv)
    return True, worst


def _walls_nan(p: _Problem, psi, v, u, xl: float, xr: float) -> None:
    """NaN outside walls fixed at ``xl, xr`` (m), exact wall values of psi on them (x sorted)."""
    x = p.x
    first, last = float(x[0]), float(x[-1])
    if first > xl and last < xr:
        return
    if x.size > 1 and first >= xl and last <= xr and x[1] > xl and x[-2] < xr:
        # the usual grid from wall to wall: only its end points are on the walls
        if first == xl:
            psi[:, 0] = -0.5 * p.Q
        if last == xr:
            psi[:, -1] = 0.5 * p.Q
        return
    # x is sorted: [0, i0) left of the wall, [i0, i1) on it; likewise right
    i0, i1 = np.searchsorted(x, xl, "left"), np.searchsorted(x, xl, "right")
    j0, j1 = np.searchsorted(x, xr, "left"), np.searchsorted(x, xr, "right")
    for a in (psi, v, u):
        a[:, :i0] = np.nan
        a[:, j1:] = np.nan
    psi[:, i0:i1] = -0.5 * p.Q
    psi[:, j0:j1] = 0.5 * p.Q


def _solve_series(p: _Problem, free: bool, reason: str) -> KinematicSolution:
    from ._series import silo_exact

    # the truncation tail is also kept below 1e-13 Q/L so that the series'
    # undershoot (v >= -tail) stays far below 1e-12 Q/W
    psi, v, u, rows = silo_exact(p.x, p.z, p.Q, p.b, p.L, p.W, p.xc,
                                 eps=min(0.1 * p.tol, _SERIES_FLOOR), free=free)
    nz = p.z.size
    xl = np.full(nz, -0.5 * p.L)
    xr = np.full(nz, 0.5 * p.L)
    _walls_nan(p, psi, v, u, -0.5 * p.L, 0.5 * p.L)
    if free:
        est = _free_ok(p)[1]
        method = "erf"
    else:
        est = max((r.bound for r in rows), default=0.0)
        method = "series"
    res = {"forms": [r.form for r in rows], "n_terms": [r.terms for r in rows]}
    return KinematicSolution(psi, v, u, xl, xr, p.z, p.x, method, reason, float(est), res)


def _solve_channel(p: _Problem) -> KinematicSolution:
    nz, nx = p.z.size, p.x.size
    xl = np.full(nz, -0.5 * p.W)
    xr = np.full(nz, 0.5 * p.W)
    psi = np.broadcast_to(p.Q * p.x / p.W, (nz, nx)).copy()
    v = np.full((nz, nx), p.Q / p.W)
    u = np.zeros((nz, nx))
    _walls_nan(p, psi, v, u, -0.5 * p.W, 0.5 * p.W)
    reason = (f"angle = {p.angle:g} deg with W = {p.W:g} m: a vertical channel of width W, "
              "whose exact solution is plug flow v = Q/W")
    return KinematicSolution(psi, v, u, xl, xr, p.z, p.x, "series", reason, 0.0,
                             {"forms": ["plug"] * nz, "n_terms": [0] * nz})


def _rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    """max over rows of max|a - b| / max|b| (NaNs, and rows where b is 0, ignored)."""
    from granflow.numerics.kernels import rel_diff

    return float(rel_diff(a, b))


def _base_cells(tol: float) -> int:
    """Cells across the half channel at level 1 for this tolerance."""
    return _N0_LOOSE if tol >= _LOOSE_TOL else _N0


def _run(g, p: _Problem, s: int):
    from ._pde import solve_level

    return solve_level(g, p.z, p.x, int(s), n0=_base_cells(p.tol), r0=_R0, n_be=_N_BE)


@dataclass
class _Pick:
    psi: np.ndarray
    v: np.ndarray
    u: np.ndarray
    est: float
    extrapolated: bool
    order: float


def _monotone_rows(psi: np.ndarray, Q: float) -> np.ndarray:
    """Running maximum along x (NaN outside the walls kept), clipped to +-Q/2."""
    from granflow.numerics.kernels import monotone_rows

    return monotone_rows(psi, Q)


_ROUND = 1e-11    # plain differences below this (relative) are round-off: converged
_P_WIN = 0.5      # a ratio of consecutive differences matches order p if within 2^(p +- 0.5)


def _plain_order(dP: list) -> float:
    """Observed order of the plain levels from the last two differences (2 if unknown)."""
    if len(dP) >= 2 and dP[-1] > 0 and dP[-2] > 0:
        return math.log2(dP[-2] / dP[-1])
    return 2.0


def _plain_estimate(dP: list, tol: float) -> tuple[float, bool]:
    """(error estimate of the finest plain level, in the second-order regime?).

    ``dP[k] = |v_{s_k} - v_{s_k/2}|`` (relative).  A single difference says
    nothing about the order, so at least two successive level pairs must
    agree with an asymptotic expansion before an estimate is trusted
    (pre-asymptotic coarse levels can agree far better than they converge,
    e.g. a flat hopper whose first ratio is 7 and later ratios 2, or a
    huge-b hopper whose coarse levels all carry the same error above the
    kink).  With ``p_k = log2(dP[k-1]/dP[k])``:

    * both of the last two differences below ``max(1e-11, 1e-3 tol)``
      (converged to round-off or far below tol): ``max`` of the two;
    * the last two orders both >= 1.5: ``dP[-1] / (2^p - 1)``, ``p`` the
      smaller, capped at the nominal 2;
    * the last two orders agree within 1/2 and are >= 1/2 (a reduced order,
      e.g. first order from a corner singularity): the same with the smaller;
    * the last order within ``2 +- 1/2`` (the only test possible at level 4,
      levels 1, 2, 4): ``dP[-1] / (2^p - 1)``, ``p`` capped at 2.

    Otherwise the estimate is infinite (not asymptotic yet).  The flag is
    true when the last two orders (the last one at level 4) are within
    ``2 +- 1/2``, the regime where the Richardson extrapolation is valid.
    """
    if len(dP) < 2:
        return math.inf, False
    d1, d2 = dP[-2], dP[-1]
    if max(d1, d2) <= max(_ROUND, 1e-3 * tol):
        return max(d1, d2), False
    if d2 <= 0 or d1 <= 0:
        return math.inf, False
    p2 = math.log2(d1 / d2)
    nominal2 = abs(p2 - 2.0) <= _P_WIN
    asym2 = nominal2
    if len(dP) >= 3 and dP[-3] > 0:
        p1 = math.log2(dP[-3] / d1)
        asym2 = asym2 and abs(p1 - 2.0) <= _P_WIN
        pm = min(p1, p2)
        if pm >= 1.5 or (abs(p1 - p2) <= _P_WIN and pm >= 0.5):
            return d2 / (2.0 ** min(pm, 2.0) - 1.0), asym2
    if nominal2:
        return d2 / (2.0 ** min(p2, 2.0) - 1.0), asym2
    return math.inf, False


def _best_estimate(estR: float, est_plain: float, dP: list) -> float:
    """Error to report in a ToleranceError: the smaller finite estimate, else the
    last plain difference (not yet asymptotic), else inf."""
    best = min(estR, est_plain)
    if not math.isfinite(best) and dP:
        best = dP[-1]
    return best


def _pde_plan(g, p: _Problem):
    """Accuracy control by Richardson extrapolation over nested levels.

    Levels s = 1, 2, 4, 8, ... (cells and steps doubled each time).  For each
    level s >= 2 the extrapolation ``R_s = v_s + (v_s - v_{s/2})/3`` removes
    the second-order error; its error is estimated from consecutive
    extrapolations, ``|R_s - R_{s/2}| / (2^p - 1)`` with p the observed order
    of the extrapolations (from three of them, clipped to [2, 3]); it is used
    only while the plain levels are second order and when it is below the
    plain estimate.  The plain level-s solution has the estimate of
    :func:`_plain_estimate` (never from one level pair alone).  The first
    level whose extrapolation (if it has no undershoot) or plain solution has
    an estimate <= tol/2 is returned.  Returns (pick, finest run, levels run).
    """
    zpos = p.z[p.z > 0]
    if zpos.size == 0:
        r = _run(g, p, 1)
        return _Pick(r.psi, r.v, r.u, 0.0, False, 2.0), r, [1]
    n0 = _base_cells(p.tol)
    smax = max(1, p.max_nx // n0)
    runs = []
    R = []  # extrapolations of v, index aligned with runs[1:]
    dR = []
    dP = []  # plain differences |v_s - v_{s/2}|, index aligned with runs[1:]
    s = 1
    levels = []
    while True:
        r = _run(g, p, s)
        runs.append(r)
        levels.append(s)
        if len(runs) >= 2:
            c = runs[-2]
            Rv = r.v + (r.v - c.v) / 3.0
            R.append(Rv)
            dP.append(_rel_diff(r.v, c.v))
            est_plain, asym2 = _plain_estimate(dP, p.tol)
            if len(R) >= 2:
                dR.append(_rel_diff(R[-1], R[-2]))
            if len(dR) >= 2 and dR[-1] > 0 and dR[-2] > 0:
                order = min(3.0, max(2.0, math.log2(dR[-2] / dR[-1])))
            else:
                order = 2.0
            estR = dR[-1] / (2.0 ** order - 1.0) if dR else math.inf
            # a level is acceptable only if its nodal psi is monotone (strong
            # funnel advection can leave small wiggles on coarse grids)
            mono = r.min_delta >= -1e-12 * p.Q
            # the extrapolation removes the second-order term only if the
            # plain levels are in their second-order regime (asym2: the last
            # two plain ratios both match 2^2); it must also beat the plain
            # solution's own estimate, and have no undershoot
            good = mono and len(dR) >= 2 and asym2 and estR <= est_plain
            if good and estR <= _SAFE * p.tol:
                with np.errstate(invalid="ignore"):
                    good = np.nanmin(Rv) >= -1e-13 * np.nanmax(Rv)
            if good and estR <= _SAFE * p.tol:
                # the extrapolation is not monotone by construction: remove
                # round-off-size undershoots (|change| <= 1e-13 max v, far
                # below the error estimate) so v >= 0 and psi is monotone
                Rv = np.where(Rv < 0, 0.0, Rv)
                Rp = _monotone_rows(r.psi + (r.psi - c.psi) / 3.0, p.Q)
                Ru = r.u + (r.u - c.u) / 3.0
                return _Pick(Rp, Rv, Ru, estR, True, order), r, levels
            if mono and est_plain <= _SAFE * p.tol and len(runs) >= 3:
                # nodal psi may dip by round-off (<= 1e-12 Q): remove it
                return (_Pick(_monotone_rows(r.psi, p.Q), r.v, r.u, est_plain, False,
                              _plain_order(dP)), r, levels)
        if len(runs) >= 3:
            # predicted level needed from the current estimates (give up early
            # rather than run levels that cannot reach tol within the cap)
            cand = []
            if asym2 and dR and 0 < estR < math.inf:
                cand.append(s * (estR / (_SAFE * p.tol)) ** (1.0 / 3.0))
            if 0 < est_plain < math.inf:
                p_obs = min(2.0, max(0.5, _plain_order(dP)))
                cand.append(s * (est_plain / (_SAFE * p.tol)) ** (1.0 / p_obs))
            if cand and min(cand) > 2 * smax:
                best = _best_estimate(estR if dR else math.inf, est_plain, dP)
                raise ToleranceError(
                    f"tol = {p.tol:g} cannot be met within max_nx = {p.max_nx} cells across "
                    f"the half channel: the estimated relative error of v is {best:.3g} with "
                    f"{r.n_cells} cells and {r.n_steps} steps, and the observed convergence "
                    f"predicts about {n0 * min(cand):.3g} cells would be needed")
        if 2 * s > smax:
            best = _best_estimate(estR if len(dR) else math.inf,
                                  est_plain if len(runs) > 1 else math.inf, dP)
            raise ToleranceError(
                f"tol = {p.tol:g} cannot be met within max_nx = {p.max_nx} cells across the "
                f"half channel: the estimated relative error of v reached {best:.3g} "
                f"(with {r.n_cells} cells and {r.n_steps} steps)")
        s *= 2


def _solve_pde(p: _Problem, reason: str) -> KinematicSolution:
    g = _hopper_geometry(p)
    pick, r, levels = _pde_plan(g, p)
    res = {"n_cells": r.n_cells, "n_steps": r.n_steps, "n_rannacher": _N_BE,
           "level": levels[-1], "levels": levels, "extrapolated": pick.extrapolated,
           "observed_order": pick.order, "symmetric": g.symmetric,
           "flux_rel_error": r.flux_rel_error, "z_s": r.extra["zs"],
           "kappa": r.extra["kappa"], "r0": _R0, "n0": _base_cells(p.tol)}
    if g.kind == 1:
        res["z_t"] = g.zt
    psi, v, u = pick.psi, pick.v, pick.u
    xl, xr = r.x_left, r.x_right
    from granflow.numerics.kernels import wall_values

    wall_values(p.x, xl, xr, psi, p.Q)
    return KinematicSolution(psi, v, u, xl, xr, p.z, p.x, "pde", reason, float(pick.est), res)


def _choose(p: _Problem) -> tuple[str, str]:
    if p.kind == "channel":
        return "series", "vertical channel: exact plug flow"
    if p.kind == "hopper":
        if p.method in ("series", "erf"):
            raise KinematicError(
                f"method = {p.method!r} is exact only for a flat-bottom silo; angle = "
                f"{p.angle!r} is a hopper: use 'pde' or 'auto'")
        return "pde", (f"hopper at {p.angle:g} deg: inclined walls have no closed-form "
                       "solution, so the mapped-coordinate PDE is integrated")
    if p.method == "pde":
        return "pde", "method 'pde' was requested (the exact series exists for this silo)"
    if p.method == "series":
        return "series", "method 'series' was requested"
    ok, _ = _free_ok(p)
    if p.method == "erf":
        if not ok:
            raise ToleranceError(
                f"method 'erf' cannot meet tol = {p.tol:g}: the walls at x = +-{0.5 * p.L:g} m "
                "matter at some requested height (use 'series' or 'auto')")
        return "erf", "method 'erf' was requested and the walls do not matter within tol"
    if ok:
        return "erf", ("the walls cannot matter at any requested height within tol "
                       "(free erf-box solution, Gaussian tail at the walls below tol/10)")
    return "series", ("flat-bottom silo: exact Neumann solution (cosine series or mirror "
                      "images, whichever converges faster at each height)")


# ------------------------------------------------------------------ public
def solve_kinematic(*, L: float, W: float, xc: float = 0.0, angle: float | None = 0.0,
                    Q: float, b: float, z: np.ndarray, x: np.ndarray, tol: float = 1e-3,
                    method: str = "auto", max_nx: int = _MAX_NX) -> KinematicSolution:
    """Solve the linear Kinematic Model for a silo or hopper.

    Parameters
    ----------
    L : float
        Silo width (m), walls at ``x = +-L/2`` above a hopper's funnel.
    W : float
        Orifice width (m), ``0 <= W <= L``; ``W = 0`` is a point orifice (silo).
    xc : float
        Orifice centre (m), ``|xc| <= (L - W)/2``; must be 0 for a hopper.
    angle : float or None
        Hopper angle from the horizontal (degrees), ``0 < angle <= 90``;
        0 or None is the flat-bottom silo.
    Q : float
        Flow rate per unit depth (m^2/s), > 0.
    b : float
        Diffusion length (m), > 0.
    z : array
        Sorted heights (m), >= 0.
    x : array
        Sorted output abscissae (m).
    tol : float
        Max-norm error of v at each height relative to max v there,
        ``1e-12 <= tol < 1``.
    method : {"auto", "series", "erf", "pde"}
    max_nx : int
        Cap on the PDE cells across the (half) channel.

    Returns
    -------
    KinematicSolution

    Raises
    ------
    KinematicError
        Invalid parameter (message names it, its value and the allowed range).
    ToleranceError
        tol cannot be met within ``max_nx``, or a forced method cannot meet it.
    """
    t0 = time.perf_counter()
    p = _check(L, W, xc, angle, Q, b, z, x, tol, method, max_nx)
    meth, reason = _choose(p)
    if p.kind == "channel":
        sol = _solve_channel(p)
    elif meth == "pde":
        sol = _solve_pde(p, reason)
    else:
        sol = _solve_series(p, meth == "erf", reason)
        if sol.error_estimate > p.tol:
            raise ToleranceError(
                f"tol = {p.tol:g} not met by method {meth!r}: bound {sol.error_estimate:.3g}")
    sol.compute_seconds = time.perf_counter() - t0
    return sol


_COST: dict = {}


def _calibrate() -> tuple[float, float]:
    """(seconds per node-step, seconds of overhead per PDE run), measured once."""
    if not _COST:
        from ._pde import Geometry, solve_level

        g = Geometry(1, 0.2, 0.018, 0.0, 0.0039, 1e-4, 1.0, 0.091)
        zq = np.array([0.03, 0.09])
        xq = np.linspace(-0.1, 0.1, 101)
        solve_level(g, zq, xq, 2)  # JIT / cache load
        ts = []
        for lev in (1, 32):
            best = math.inf
            for _ in range(3):
                t = time.perf_counter()
                res = solve_level(g, zq, xq, lev)
                best = min(best, time.perf_counter() - t)
            ts.append((res.n_cells * res.n_steps, best))
        (w1, t1), (w2, t2) = ts
        per = max((t2 - t1) / (w2 - w1), 1e-10)
        _COST["per"] = per
        _COST["over"] = max(t1 - per * w1, 1e-6)
    return _COST["per"], _COST["over"]


def estimate_kinematic(**kwargs) -> tuple[str, float, float]:
    """Predict (method, compute seconds, error) of :func:`solve_kinematic`.

    Same keyword arguments.  Cheap: the series is costed from its term counts,
    the PDE from its pilot runs (levels 1 and 2, a small fraction of the
    solve) and a once-measured cost per node-step.  The error returned is an
    upper bound of what the solve delivers: the tail bound (series, erf) or
    ``tol`` (pde, which meets tol or raises :class:`ToleranceError`).
    """
    t0 = time.perf_counter()
    p = _check(kwargs.get("L"), kwargs.get("W"), kwargs.get("xc", 0.0), kwargs.get("angle", 0.0),
               kwargs.get("Q"), kwargs.get("b"), kwargs.get("z"), kwargs.get("x"),
               kwargs.get("tol", 1e-3), kwargs.get("method", "auto"),
               kwargs.get("max_nx", _MAX_NX))
    meth, _ = _choose(p)
    if p.kind == "channel":
        return "series", 2e-5, 0.0
    if meth != "pde":
        from ._series import cosine_terms

        n = sum(cosine_terms(min(0.1 * p.tol, _SERIES_FLOOR), float(zi), p.L, p.Q, p.b, p.W)[0]
                for zi in p.z if zi > 0)
        n = min(n, 2000 * max(p.z.size, 1))
        secs = 4e-5 + 4e-9 * n * p.x.size + 1e-5 * p.z.size
        err = min(0.1 * p.tol, _SERIES_FLOOR) if meth == "series" else _free_ok(p)[1]
        return meth, secs, float(min(err, p.tol))
    per, _ = _calibrate()
    g = _hopper_geometry(p)
    rs, ts = [], []
    for s_ in (1, 2, 4):
        t = time.perf_counter()
        rs.append(_run(g, p, s_))
        ts.append(time.perf_counter() - t)
    t = time.perf_counter()
    R2 = rs[1].v + (rs[1].v - rs[0].v) / 3.0
    R4 = rs[2].v + (rs[2].v - rs[1].v) / 3.0
    estR = _rel_diff(R4, R2) / 7.0  # assume third order
    t_cmp = (time.perf_counter() - t) * 2.0  # per level: extrapolations, comparisons
    over = max(ts[0] - per * rs[0].n_cells * rs[0].n_steps, 1e-6)  # per-run overhead
    w4 = rs[2].n_cells * rs[2].n_steps
    est_plain = _rel_diff(rs[2].v, rs[1].v) / 3.0
    est4, _ = _plain_estimate([_rel_diff(rs[1].v, rs[0].v), 3.0 * est_plain], p.tol)
    mono = rs[2].min_delta >= -1e-12 * p.Q
    secs = sum(ts) + t_cmp * 2
    if mono and est4 <= _SAFE * p.tol:  # the solver stops at level 4
        return "pde", float(secs), float(p.tol)
    # mirror the solver: the first level (8, 16, ...) whose extrapolation
    # (third order) or plain solution (second order) is estimated below tol/2
    s, eR, eP = 4, estR, est_plain
    smax = p.max_nx // _base_cells(p.tol)
    while True:
        s *= 2
        eR /= 8.0
        eP /= 4.0
        if s > smax:
            return "pde", math.inf, float(min(eR, eP))
        secs += over + per * w4 * (s / 4.0) ** 2 + t_cmp
        if min(eR, eP) <= _SAFE * p.tol:
            return "pde", float(secs), float(p.tol)
