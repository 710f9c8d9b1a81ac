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
  Rannacher start-up, see ``_pde``); but ``"plug"``, the quasi-static limit
  ``v = Q/L(z)``, when ``b >> L`` makes its error bound ``L cot(theta)/(3 b)``
  at most tol/2 (see ``_limits``).  ``angle = 90`` (or ``W = L``) is a
  vertical channel of width W with exact plug flow (``"series"``).  The free
  solution is never used for a hopper: its walls touch the orifice edges.

Extremes: the series term counts are bounded and chosen relative to Q/L, so
no ``b`` or ``Q`` can make them loop for ever; ``b z`` beyond the float range
is the exact plug flow ``v = Q/L`` in a silo.  The PDE path refuses ``b > 1e6
L`` (its ``u = b psi_xx`` would be round-off); ``Q`` must keep the speeds
``Q/L`` and ``Q/W`` within [1e-100, 1e100] m/s; a result that still
overflows inside the walls is a :class:`KinematicError`.

Accuracy control (PDE)
----------------------
The error measure is ``max over rows of max_x |v - v_exact| / max_x v`` at
the requested heights and abscissae.  Resolution level ``s`` = 1, 2, 4, 8,
...: ``n0 s`` cells across the half channel (smoothly graded, orifice edges
on nodes; ``n0 = 16``, or 8 for ``tol >= 5e-3``, where the three levels the
control needs at least would otherwise all be far finer than tol asks) and
``s`` times the level-1 steps (step 0.5 in the stretched variable
``sigma``); consecutive levels are nested in x and z, so the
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
  extrapolation when available (needs levels >= 8 and no undershoot of v
  beyond 1e-13 max v, the latter set to 0), else the plain level-s
  solution; either only if the level's nodal psi dips change v by at most
  0.1 tol (:func:`granflow.numerics.continuum.monotone_enough`, the one
  criterion of both continuum backends; the dips are removed from the
  output).  ``error_estimate`` is the estimate of what is returned.
* If the observed convergence predicts that the cap ``max_nx`` (cells across
  the half channel) cannot reach tol, or the cap is hit,
  :class:`KinematicToleranceError` states the last trusted estimate, or,
  when no level pair was asymptotic yet, says so and gives the last
  difference between levels (an estimate that was not trusted is never
  quoted as the error reached).

The factor-10 agreement of ``error_estimate`` with the true error is a
property of the PDE path (tested); for "series" and "erf" it is a bound.
"""
from __future__ import annotations

import math
import time

import numpy as np

from granflow.numerics.continuum import monotone_enough, plug_channel
from granflow_kinematic._control import (
    _SAFE,
    _base_cells,
    _hopper_geometry,
    _plain_estimate,
    _rel_diff,
    _run,
    _solve_pde,
)
from granflow_kinematic._limits import check_finite, pde_allows_b, plug_bound, solve_plug
from granflow_kinematic._problem import (
    KinematicError,
    KinematicSolution,
    KinematicToleranceError,
    _check,
    _Problem,
)

__all__ = [
    "KinematicError",
    "KinematicToleranceError",
    "ToleranceError",
    "KinematicSolution",
    "solve_kinematic",
    "estimate_kinematic",
]

#: Deprecated alias of :class:`KinematicToleranceError` (the name before 0.2, which
#: shadowed :class:`granflow.ToleranceError`); kept for one release, then removed.
ToleranceError = KinematicToleranceError

_MAX_NX = 16384   # default cap on cells across the half channel
_SERIES_FLOOR = 1e-13  # series tails below this fraction of Q/L whatever tol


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
    nz = p.z.size
    psi, v, u, xl, xr = plug_channel(p.x, p.z, p.Q, p.W)
    reason = (f"angle = {p.angle:g} deg with W = {p.W:g} m: a vertical channel of width W, "
              "whose exact solution is plug flow v = Q/W")
    return KinematicSolution(psi, v, u, xl, xr, p.z, p.x, "series", reason, 0.0,
                             {"forms": ["plug"] * nz, "n_terms": [0] * nz})



def _choose(p: _Problem) -> tuple[str, str]:
    if p.kind == "channel":
        return "series", "vertical channel: exact plug flow"
    if p.kind == "hopper":
        if p.method in ("series", "erf"):
            raise KinematicError(
                f"method = {p.method!r} is exact only for a flat-bottom silo; angle = "
                f"{p.angle!r} is a hopper: use 'pde' or 'auto'")
        if p.method == "auto" and plug_bound(p) <= _SAFE * p.tol:
            return "plug", (f"hopper with b = {p.b:g} m >> L = {p.L:g} m: the quasi-static "
                            f"limit, plug flow v = Q/L(z), is within {plug_bound(p):.2g} of "
                            "the exact solution (below tol/2)")
        pde_allows_b(p, "hoppers" if p.method == "auto" else "method 'pde'")
        return "pde", (f"hopper at {p.angle:g} deg: inclined walls have no closed-form "
                       "solution, so the mapped-coordinate PDE is integrated")
    if p.method == "pde":
        pde_allows_b(p, "method 'pde'")
        return "pde", "method 'pde' was requested (the exact series exists for this silo)"
    if p.method == "series":
        return "series", "method 'series' was requested"
    ok, _ = _free_ok(p)
    if p.method == "erf":
        if not ok:
            raise KinematicToleranceError(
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
    KinematicToleranceError
        tol cannot be met within ``max_nx``, or a forced method cannot meet it.
    """
    t0 = time.perf_counter()
    p = _check(L, W, xc, angle, Q, b, z, x, tol, method, max_nx)
    meth, reason = _choose(p)
    if p.kind == "channel":
        sol = _solve_channel(p)
    elif meth == "plug":
        sol = solve_plug(p, reason)
    elif meth == "pde":
        sol = _solve_pde(p, reason)
    else:
        sol = _solve_series(p, meth == "erf", reason)
        if sol.error_estimate > p.tol:
            raise KinematicToleranceError(
                f"tol = {p.tol:g} not met by method {meth!r}: bound {sol.error_estimate:.3g}")
    check_finite(p, sol)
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
    ``tol`` (pde, which meets tol or raises :class:`KinematicToleranceError`).
    """
    p = _check(kwargs.get("L"), kwargs.get("W"), kwargs.get("xc", 0.0), kwargs.get("angle", 0.0),
               kwargs.get("Q"), kwargs.get("b"), kwargs.get("z"), kwargs.get("x"),
               kwargs.get("tol", 1e-3), kwargs.get("method", "auto"),
               kwargs.get("max_nx", _MAX_NX))
    meth, _ = _choose(p)
    if p.kind == "channel":
        return "series", 2e-5, 0.0
    if meth == "plug":
        return "plug", 2e-5, float(plug_bound(p))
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
    mono = monotone_enough(rs[2].dip, p.tol)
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
