"""Accuracy control of the Kinematic Model's PDE path (hoppers, and ``method="pde"``).

Richardson extrapolation over nested levels ``s = 1, 2, 4, ...`` of
:func:`granflow_kinematic._pde.solve_level` (:func:`_pde_plan`); the rules
are described in :mod:`granflow_kinematic.solver`, "Accuracy control (PDE)".
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from granflow.numerics.continuum import DIP_FRACTION, monotone_enough, unmet_reason
from granflow_kinematic._problem import KinematicSolution, KinematicToleranceError, _Problem

_N0 = 16          # cells across the half channel at level s = 1 ...
_N0_LOOSE = 8     # ... and when tol >= _LOOSE_TOL, where the three levels the error
_LOOSE_TOL = 5e-3  # control needs at least are already finer than tol asks
_R0 = 0.5         # step in sigma at level s = 1
_N_BE = 4         # Rannacher: backward-Euler sub-steps replacing the first step
#                   (4 quarter steps: with 2 half steps u = b psi_xx kept a visible
#                   remnant of the orifice kink at large first steps; v was alike)
_SAFE = 0.5       # accept when estimate <= _SAFE * tol


def _hopper_geometry(p: _Problem):
    from ._pde import Geometry

    if p.kind == "silo":
        return Geometry(0, p.L, p.W, p.xc, p.b, p.Q)
    th = math.radians(p.angle)
    cot = math.cos(th) / math.sin(th)
    zt = 0.5 * (p.L - p.W) / cot if cot > 0 else math.inf
    return Geometry(1, p.L, p.W, 0.0, p.b, p.Q, cot, zt)



def _rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Max over rows of max|a - b| / max|b| (NaNs, and rows where b is 0, ignored)."""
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


def _unmet(p: _Problem, r, trusted: float, dP: list, why: str) -> str:
    """What a :class:`KinematicToleranceError` says about the finest level ``r``.

    Only an estimate the control trusted (``trusted``: the Richardson estimate
    of a level pair in its asymptotic regime) is quoted as the error reached;
    a trusted estimate below tol/2 comes with the reason the level was still
    refused (``why``); without one, the last difference between levels is
    given as such.
    """
    return unmet_reason(trusted, why, dP, safe_tol=_SAFE * p.tol, n_cells=r.n_cells,
                        n_steps=r.n_steps)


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
            # a level is acceptable only if its nodal psi dips (strong funnel
            # advection can leave small wiggles on coarse grids) change v by far
            # less than tol: the shared criterion of the continuum backends
            mono = monotone_enough(r.dip, p.tol)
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
                # nodal psi may dip (by at most 0.1 tol in v): remove it
                return (_Pick(_monotone_rows(r.psi, p.Q), r.v, r.u, est_plain, False,
                              _plain_order(dP)), r, levels)
        # the estimate the control trusts at this level, and why it was refused
        # (as in the acceptance above, whatever the dips)
        trusted, why = math.inf, ""
        if len(runs) >= 3:
            valid_r = len(dR) >= 2 and asym2 and estR <= est_plain
            trusted = min(estR if valid_r else math.inf, est_plain)
            why = (f"its nodal psi dips change v by {r.dip:.3g} (relative), more than "
                   f"{DIP_FRACTION:g} tol" if not mono else
                   "its extrapolation undershoots v < 0 beyond round-off")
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
                raise KinematicToleranceError(
                    f"tol = {p.tol:g} cannot be met within max_nx = {p.max_nx} cells across "
                    f"the half channel: {_unmet(p, r, trusted, dP, why)}, and the observed "
                    f"convergence predicts about {n0 * min(cand):.3g} cells would be needed")
        if 2 * s > smax:
            raise KinematicToleranceError(
                f"tol = {p.tol:g} cannot be met within max_nx = {p.max_nx} cells across the "
                f"half channel: {_unmet(p, r, trusted, dP, why)}")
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
