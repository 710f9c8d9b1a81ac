"""Level control of the mass coordinate: :func:`plan_mass` (Richardson, error bounds).

Runs the levels of :func:`granflow_nonlinear._mass.mass_level` (1, 2, 4,
...), extrapolates consecutive ones (:func:`granflow_nonlinear._mass.richardson`)
and accepts the first extrapolation whose error bound, with the fronts'
term (:func:`front_term`), is below ``tol/2``; see
:mod:`granflow_nonlinear._mass` for the coordinate and its discretisation.
Units: lengths in m, ``Q`` in m^2/s, speeds in m/s.
"""
from __future__ import annotations

import math

import numpy as np

from granflow_nonlinear._mass import (
    mass_level,
    mass_output_power,
    richardson,
    slopes,
    speed,
    wall_fix,
)

__all__ = ["front_term", "plan_mass"]


def front_term(X: np.ndarray, D: np.ndarray, dX: np.ndarray, k: float, Q: float,
               vmax: np.ndarray) -> float:
    """Largest ``v`` within ``dX`` (m) of either front, relative to max v (per row, max).

    A front known to ``+-dX`` leaves ``v`` uncertain by about this much next
    to it (the conditioning limit ``(dX/x_f)**(1/n)``), wherever the
    abscissae of the output fall.
    """
    nr = X.shape[0]
    xs = np.concatenate((X[:, 0] + dX[:, 0], X[:, -1] - dX[:, 1]))  # every row's two points
    v = speed(X, D, k, Q, xs)  # (rows, 2 rows): row r's own points are r and nr + r
    r = np.arange(nr)
    own = np.maximum(v[r, r], v[r, nr + r])
    return float(np.max(own / vmax))


def plan_mass(*, L: float, W: float, xc: float, Q: float, b_star: float, v_star: float,
              c: float, n: float, k: float, z0: float, psi0, x: np.ndarray, tol: float,
              steps, n0: int, max_n: int, maxit: int, max_split: int, closure,
              walls: tuple | None = None, zrows: np.ndarray | None = None,
              ) -> dict | None:
    """Levels 1, 2, 4, ... with Richardson in the mass coordinate; None if a front meets a wall.

    The answer is the extrapolated solution ``R_s`` (from levels s/2 and s,
    on the level-s/2 nodes); its error estimate is ``max(|v(R_2s) - v(R_s)|
    / max v * r/(r - 1), front term)``: the difference ``d`` to the next
    extrapolated solution bounds the error of ``R_s`` by ``d r/(r - 1)``
    when ``R_2s`` is ``r`` times as accurate (:func:`_bound_factor`: ``r =
    2**q``, ``q`` the observed order of the extrapolations clipped to [2, 3],
    2 before one is observed; measured on the paper's silo, s**0.5: the
    error of ``R_s`` is 1.03-1.05 ``d``, so ``d`` alone fell just short of
    it), and the front term of :func:`front_term` with the
    front's change between the two, doubled (a bound on the front's error
    when ``R_2s`` is at least twice as accurate; the conditioning amplifies
    a front error ``e`` to about ``e**(1/n)`` in v).  The
    fronts' change relative to the half-width of the wet zone must also be
    <= ``tol/2`` (front positions within tol).  Accepted when the estimate is
    <= ``tol/2``.  Failing that, the newest extrapolation ``R_2s`` is accepted
    by its observed order (:func:`_order_accept`) when three extrapolations
    converge regularly, which saves the level ``4s``.  Returns a dict with
    ``failed`` (the caller raises) when
    ``max_n`` cells are reached, with the estimate reached.  ``u`` is
    ``b* c s**n dv/dx`` (:func:`mass_output_power`); ``closure`` is that
    closure (kept for the callers, not evaluated).  The reported front
    estimate is twice the fronts' change (their error at any order >= 1).

    ``walls = (L, W, cot)`` (a hopper's walls, ``-+ min(L, W + 2 z cot)/2``,
    with ``zrows`` the output heights above the orifice, m): the walls hold
    the fronts (:func:`mass_level`), the extrapolated ends are clipped to
    them, and on a wall that holds an end the speed is the one-sided limit of
    :func:`wall_fix` (also in the estimate's differences).
    """
    # Newton tolerance on X (relative to L): v near a front moves by about
    # (e / x_f)**min(1, 1/n) for a front error e, so 1e-3 tol in v needs
    # e ~ (1e-3 tol)**max(1, n); a further 1e-2 for fronts far inside the walls
    eps = max(1e-13, min(1e-9, 1e-2 * (1e-3 * tol) ** max(1.0, n)))
    levels: list[int] = []
    raws: list[np.ndarray] = []
    Rs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (X, D, v)
    ests: list[float] = []
    ds: list[tuple[float, float]] = []  # (v, front) differences of successive R
    stats_tot = np.zeros(8)
    steps_tot = 0
    half = dhalf = None
    if walls is not None:
        zr = np.asarray(zrows, dtype=float)
        half = 0.5 * np.minimum(walls[0], walls[1] + 2.0 * zr * walls[2])
        dhalf = np.where(walls[1] + 2.0 * zr * walls[2] < walls[0], walls[2], 0.0)

    def output(Xo, Do):
        psi, v, u = mass_output_power(Xo, Do, k, Q, x, b_star, v_star, c, n)
        if half is not None:
            wall_fix(Xo, k, Q, x, half, dhalf, v, u, psi)
        return psi, v, u
    plans: dict = {}  # the step plan of each level (also reported for the answer)
    s = 1
    while True:
        N = 2 * n0 * s
        if N > max_n:
            return {"reached": ests[-1] if ests else np.inf, "levels": levels,
                    "n_cells": N // 2, "failed": True}
        plans[s] = zsteps, be, out_at = steps(s)
        lev, status, stats = mass_level(s, n0, k, L=L, W=W, xc=xc, Q=Q, b_star=b_star,
                                        v_star=v_star, c=c, n=n, z0=z0, psi0=psi0,
                                        zsteps=zsteps, be=be, out_at=out_at,
                                        n_out=out_at.max() + 1, eps=eps, maxit=maxit,
                                        max_split=max_split, walls=walls)
        if status == 3:
            return None
        if status != 0:
            return {"converge_fail": True, "stats": stats, "level": s, "n_cells": N}
        stats_tot += stats
        steps_tot += zsteps.size - 1
        levels.append(s)
        raws.append(lev.X)
        if len(raws) >= 2:
            hc = 2.0 / (raws[-2].shape[1] - 1)
            XR = richardson(raws[-1], raws[-2])
            if half is not None:
                XR[:, 0] = np.maximum(XR[:, 0], -half)
                XR[:, -1] = np.minimum(XR[:, -1], half)
            DR = slopes(XR, hc)
            vR = speed(XR, DR, k, Q, x)
            if half is not None:
                wall_fix(XR, k, Q, x, half, dhalf, vR)
            Rs.append((XR, DR, vR))
            if len(Rs) >= 2:
                Xa, Da, va = Rs[-2]
                vmax = np.max(va, axis=1)
                d = float(np.max(np.max(np.abs(vR - va), axis=1) / vmax))
                # twice the front's change bounds its error when R_2s is at least twice
                # as accurate (v amplifies a front error e to about e**(1/n))
                dX = 2.0 * np.abs(XR[:, [0, -1]] - Xa[:, [0, -1]])
                ft = front_term(Xa, Da, dX, k, Q, vmax)
                # the front positions too, relative to the half-width of the wet zone
                fe = float(np.max(np.abs(XR[:, [0, -1]] - Xa[:, [0, -1]])
                                  / (0.5 * (Xa[:, [-1]] - Xa[:, [0]]))))
                if half is None:
                    est = max(d * _bound_factor(ds[-1][0] if ds else None, d), ft)
                else:
                    est = max(d * _wall_bound_factor(ds[-1][0] if ds else None, d), ft)
                ests.append(max(est, fe))
                ds.append((d, fe))
                # fe <= tol/2 bounds the fronts' error by tol at any order >= 1
                if est <= 0.5 * tol and fe <= 0.5 * tol:
                    psi, v, u = output(Xa, Da)
                    return {"psi": psi, "v": v, "u": u, "est": est, "levels": levels,
                            "level": levels[-3], "n_cells": Xa.shape[1] - 1,
                            "n_steps": int(plans[levels[-3]][0].size - 1),
                            # twice the change bounds the fronts' error at any order >= 1
                            # (measured: the extrapolated fronts converge at order 1.8-2.0,
                            # so the change times 4/3 fell up to 4 % short)
                            "front_term": ft, "front_estimate": 2.0 * fe,
                            "stats": stats_tot, "X": Xa, "n_steps_total": steps_tot}
                # (with walls the extrapolations converge too irregularly to predict
                # the next one's error: measured orders 0.5 .. 2.7 from level to level)
                got = None if half is not None else _order_accept(ds, XR, DR, vR, Xa, k, Q, tol)
                if got is not None:
                    est2, ft2, fe2 = got
                    psi, v, u = output(XR, DR)
                    return {"psi": psi, "v": v, "u": u, "est": est2, "levels": levels,
                            "level": levels[-2], "n_cells": XR.shape[1] - 1,
                            "n_steps": int(plans[levels[-2]][0].size - 1),
                            "front_term": ft2, "front_estimate": fe2, "stats": stats_tot,
                            "X": XR, "n_steps_total": steps_tot}
        s *= 2


def _bound_factor(prev: float | None, cur: float) -> float:
    """``r / (r - 1)``, ``r = 2**q``: bounds the error of ``R_s`` by ``|R_2s - R_s| r/(r-1)``.

    ``q = log2(prev / cur)`` (the observed order of the extrapolations from
    their last two differences) clipped to [2, 3]; 2 before two differences
    exist.  The lower clip: extrapolating a second-order scheme leaves at
    least order 2 in the smooth part of v; a lower observed order comes from
    the fronts' conditioning (n > 1: the Barenblatt fronts for n = 3 gave
    order 0.6-1.8 from level to level), which the front term bounds instead
    (twice the front's change, :func:`front_term`).  Measured: on the paper's
    silo (s**0.5) the error of ``R_s`` is 1.03-1.05 ``d`` at observed orders
    3-3.7, on the Barenblatt solution (n = 0.5) 1.0-1.06 ``d``: ``d`` alone
    fell just short of the error.
    """
    if prev is None or not (prev > 0.0 and cur > 0.0):
        q = 2.0
    else:
        q = min(3.0, max(2.0, math.log2(prev / cur)))
    return 1.0 / (1.0 - 2.0 ** -q)


#: safety factor of the estimate with walls (:func:`_wall_bound_factor`)
_WALL_SAFETY = 2.0


def _wall_bound_factor(prev: float | None, cur: float) -> float:
    """:func:`_bound_factor` for a hopper's walls, times ``_WALL_SAFETY``.

    The observed order is clipped to [1, 3], 1 before one is observed.

    Where the walls hold the ends and let them go (a hopper) the extrapolations
    converge irregularly: measured on the paper's hoppers (30, 45, 60 degrees,
    s**0.5 and s**1, against the grid in x at 16384 cells, itself within
    1e-7 .. 3e-6) observed orders 0.5 .. 2.7 from level to level, and the bound
    with the order clipped to [2, 3] fell to 0.54 .. 0.7 of the error (45
    degrees); with the observed order (clipped to [1, 3]) and the factor 2 it
    stays 1.4 .. 10.8 times the error (benchmarks/nonlinear.py --only hopper).
    """
    if prev is None or not (prev > 0.0 and cur > 0.0):
        q = 1.0
    else:
        q = min(3.0, max(1.0, math.log2(prev / cur)))
    return _WALL_SAFETY / (1.0 - 2.0 ** -q)


def _order_accept(ds, XR, DR, vR, Xa, k, Q, tol):
    """Accept the newest extrapolation ``R_2s`` by its observed order, or None.

    With three extrapolations whose two differences ``d_prev``, ``d`` (in v,
    and in the front positions) shrink at an observed order
    ``q = log2(d_prev / d) >= 1`` the error of ``R_2s`` is estimated as
    ``d / (2**q - 1)`` with ``q`` capped at 2 (the extrapolated fronts
    converge at order 2 to 4: the cap errs on the safe side), its front's
    error likewise, doubled, through :func:`front_term`.  This saves the level
    ``4s`` that the bound of :func:`plan_mass` needs; a less regular
    convergence (q < 1 in v or in the fronts) falls back to that bound.
    """
    if len(ds) < 2:
        return None
    (dp, fp), (d, f) = ds[-2], ds[-1]
    if not (d > 0.0 and dp > 0.0) or d > 0.5 * dp:
        return None
    if f > 0.0 and fp > 0.0 and f > 0.5 * fp:
        return None
    q = min(2.0, math.log2(dp / d))
    if f > 0.0 and fp > 0.0:
        q = min(q, math.log2(fp / f))
    fac = 1.0 / (2.0 ** q - 1.0)
    vmax = np.max(vR, axis=1)
    dX = 2.0 * fac * np.abs(XR[:, [0, -1]] - Xa[:, [0, -1]])
    ft = front_term(XR, DR, dX, k, Q, vmax)
    est = max(d * fac, ft)
    fe = f * fac
    if est <= 0.5 * tol and fe <= 0.5 * tol:
        return est, ft, fe
    return None
