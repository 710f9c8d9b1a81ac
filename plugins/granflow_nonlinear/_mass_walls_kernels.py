"""Numba kernels of the mass-coordinate march with walls (a hopper's, or a silo's).

:func:`march_mass_walls` is :func:`granflow_nonlinear._mass_kernels.march_mass`
with walls that hold the ends of the psi range (a hopper's,
``-+ min(L, W + 2 z cot)/2``): an end is either on its wall (``v > 0``
there, Dirichlet) or a free front (zero outer flux), decided per step by
complementarity (:func:`_step_walls`), the release located within its step
(regula falsi on the released end's implied outer flux); its steps are
TR-BDF2 (:func:`_full_step`, L-stable) instead of the midpoint rule.  The
cell fluxes, the Newton system and the predictor are those of
:mod:`granflow_nonlinear._mass_kernels`.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granflow.numerics.kernels import thomas2
from granflow_nonlinear._kernels import accept, restart, split
from granflow_nonlinear._mass_kernels import _flux, assemble, increasing, predict, workspace

__all__ = ["march_mass_walls", "wall_half"]


@numba.njit(cache=True)
def wall_half(z, L, W, cot):  # pragma: no cover - compiled
    """Half-width (m) of the container at height ``z``: ``min(L, W + 2 z cot) / 2``.

    A silo passes ``W = L`` (or ``cot = 0``): ``L / 2`` at every height.
    """
    w = W + 2.0 * z * cot
    return 0.5 * (w if w < L else L)


@numba.njit(cache=True)
def _unfold(x, pin):  # pragma: no cover - compiled
    """Make ``x`` strictly increasing by ulps from either end inwards (in place).

    The graded cells at the ends can be narrower than the rounding of ``X``
    (as :func:`granflow_nonlinear._mass.start_nodes` notes); stops at the
    first cell wide enough on either side.  A held end stays on its wall.
    """
    N = x.shape[0]
    for j in range(1, N // 2 + 1):
        if x[j] > x[j - 1]:
            break
        x[j] = np.nextafter(x[j - 1], np.inf)
    for j in range(N - 2, N // 2 - 1, -1):
        if x[j] < x[j + 1]:
            break
        x[j] = np.nextafter(x[j + 1], -np.inf)


#: TR-BDF2: the trapezoidal stage's fraction of the step, and the BDF2 stage's weight
_GAM = 2.0 - math.sqrt(2.0)
_ABD = (1.0 - _GAM) / (2.0 - _GAM)


@numba.njit(cache=True)
def _step_walls(wv, mass, x0, x1, dz, th, bstar, vstar, c, en, epsX, maxit, wl, wr, pin,
                hold, foa, lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y,
                stats):  # pragma: no cover
    """One theta-step by Newton with the ends held by the walls where they must be.

    ``pin[0]``, ``pin[1]``: the left and right end node is on its wall (1) or a
    free front (0), in and out.  A free end has zero outer flux; a pinned end
    sits on the wall (``wl``, ``wr`` at the step's end, m).  Complementarity:
    a free end beyond its wall is pinned, and a pinned end whose implied outer
    flux (``F`` of the speed at the wall, >= 0 in the model) is negative is
    released; the step is re-solved after each switch (at most 4).  ``hold``
    1: no switching (the ends keep ``pin``).  ``foa[e]``: the implied outer
    flux of a pinned end (m^3/s^2), +inf for a free one.  0 ok, 1 failure.
    """
    N = x0.shape[0]
    g0 = x1.copy()
    tried = np.zeros(2, dtype=np.int64)  # per end: 1 held tried, 2 free tried
    relf = np.zeros(2, dtype=np.int64)
    for _sw in range(5):
        for j in range(N):
            x1[j] = g0[j]
        # a pinned end's half of the guess is stretched onto its wall (about the middle
        # node): the wall's motion spreads over the nodes instead of the outermost cell
        mid = N // 2
        xm = x1[mid]
        if pin[0] == 1 or x1[0] < wl:
            r = (wl - xm) / (x1[0] - xm)
            for j in range(mid):
                x1[j] = xm + r * (x1[j] - xm)
            x1[0] = wl
        if pin[1] == 1 or x1[N - 1] > wr:
            r = (wr - xm) / (x1[N - 1] - xm)
            for j in range(mid + 1, N):
                x1[j] = xm + r * (x1[j] - xm)
            x1[N - 1] = wr
        _unfold(x1, pin)
        dprev = math.inf
        conv = False
        for it in range(maxit):
            if not assemble(wv, mass, x0, x1, dz, th, bstar, vstar, c, en, lo, di, up, rhs,
                            F, A, y):
                return 1
            if pin[0] == 1:
                lo[0] = 0.0
                up[0] = 0.0
                di[0] = 1.0
                rhs[0] = wl - x1[0]
            if pin[1] == 1:
                lo[N - 1] = 0.0
                up[N - 1] = 0.0
                di[N - 1] = 1.0
                rhs[N - 1] = wr - x1[N - 1]
            thomas2(lo, di, up, rhs, w1, w2, w3, w4, dl)
            dmax = 0.0
            for j in range(N):
                a = abs(dl[j])
                if not (a < math.inf):
                    return 1
                if a > dmax:
                    dmax = a
            # damped where the full update would fold X (a pinned end's first steps:
            # the cells next to it carry almost no mass and nearly no diffusivity)
            lam = 1.0
            for _ in range(30):
                ok = True
                for j in range(N - 1):
                    a = x1[j] + lam * dl[j]
                    # a fold within a few ulps (graded end cells narrower than the
                    # rounding of X) is repaired below, not damped
                    if not (x1[j + 1] + lam * dl[j + 1] > a - 8e-16 * abs(a)):
                        ok = False
                        break
                if ok:
                    break
                lam *= 0.5
            if lam < 1.0:
                dprev = math.inf
                dmax = math.inf
            for j in range(N):
                x1[j] += lam * dl[j]
            _unfold(x1, pin)
            stats[0] += 1.0
            if dmax <= epsX:
                conv = True
                break
            if it >= 1 and dmax < 0.5 * dprev and dmax * dmax / dprev <= epsX:
                conv = True
                break
            dprev = dmax
        if not conv:
            return 1
        if pin[0] == 1:
            x1[0] = wl
        if pin[1] == 1:
            x1[N - 1] = wr
        for j in range(N):
            y[j] = th * x1[j] + (1.0 - th) * x0[j]
        if not _flux(wv, y, bstar, vstar, c, en, F, A):
            return 1
        switched = False
        release = False
        # the outer fluxes implied by pinned ends (theta-averages of F at the walls);
        # a negative one (beyond rounding of the Newton tolerance) releases the end.
        # Where neither state is consistent over the whole step (the end leaves its
        # wall within it: free it overshoots the wall, held its flux is negative) the
        # held solution is kept and the end released for the next step
        for e in range(2):
            je = 0 if e == 0 else N - 1
            foa[e] = math.inf
            if pin[e] == 1:
                tried[e] |= 1
                if e == 0:
                    fo = F[0] + mass[0] * (x1[0] - x0[0]) / dz
                    fs = abs(F[0])
                else:
                    fo = F[N - 2] - mass[N - 1] * (x1[N - 1] - x0[N - 1]) / dz
                    fs = abs(F[N - 2])
                foa[e] = fo
                if hold == 1:
                    continue
                if fo < -1e-12 * (fs + 1e-300) - 4.0 * mass[je] * epsX / dz:
                    if tried[e] & 2:
                        release = True
                        relf[e] = 1
                    else:
                        pin[e] = 0
                        switched = True
            elif hold == 0:
                tried[e] |= 2
                if (e == 0 and x1[0] < wl) or (e == 1 and x1[N - 1] > wr):
                    pin[e] = 1
                    switched = True
        if not switched:
            if release:
                for e in range(2):
                    if relf[e] == 1:
                        pin[e] = 0
            return 0 if increasing(x1) else 1
    return 1


@numba.njit(cache=True)
def _released_flux(pb, pin, foa):  # pragma: no cover - compiled
    """The least implied outer flux of the ends held before a step and released by it."""
    g = math.inf
    for e in range(2):
        if pb[e] == 1 and pin[e] == 0 and foa[e] < g:
            g = foa[e]
    return g


@numba.njit(cache=True)
def _full_step(wv, mass, X, x1, h, zb, be_step, bstar, vstar, c, en, epsX, maxit, L, W, cot,
               pin, hold, foa, xp, xg, x0e, lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y,
               stats):  # pragma: no cover - compiled
    """One step of ``h`` (m) from ``X`` at height ``zb`` with the walls of :func:`_step_walls`.

    Backward Euler (``be_step``) or TR-BDF2; ``x1`` the guess in, the result out.

    TR-BDF2 is L-stable: the held ends' cells carry almost no mass and are the
    stiffest modes; the midpoint rule let them ring, and with Phi(0) = 0 a cell
    whose speed rang to near 0 stayed a gap.
    """
    N = X.shape[0]
    hw = wall_half(zb + h, L, W, cot)
    if be_step:
        return _step_walls(wv, mass, X, x1, h, 1.0, bstar, vstar, c, en, epsX, maxit, -hw, hw,
                           pin, hold, foa, lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y, stats)
    for j in range(N):
        xp[j] = x1[j]
        xg[j] = X[j] + _GAM * (x1[j] - X[j])
    hg = wall_half(zb + _GAM * h, L, W, cot)
    status = _step_walls(wv, mass, X, xg, _GAM * h, 0.5, bstar, vstar, c, en, epsX, maxit,
                         -hg, hg, pin, hold, foa, lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y,
                         stats)
    if status != 0:
        return status
    for j in range(N):
        x0e[j] = (xg[j] / _GAM - (1.0 - _GAM) ** 2 / _GAM * X[j]) / (2.0 - _GAM)
        x1[j] = xp[j]
    return _step_walls(wv, mass, x0e, x1, _ABD * h, 1.0, bstar, vstar, c, en, epsX, maxit,
                       -hw, hw, pin, hold, foa, lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y,
                       stats)


@numba.njit(cache=True)
def march_mass_walls(wv, mass, X0, zsteps, be, out_at, n_out, bstar, vstar, c, en, epsX,
                     maxit, max_split, L, W, cot):  # pragma: no cover
    """:func:`march_mass` with walls that hold the fronts (a hopper's, or a silo's).

    The walls are at ``-+ wall_half(z, L, W, cot)`` (m).  An end node is
    either a free front (zero outer flux, inside its wall) or on its wall
    (``v > 0`` there); :func:`_step_walls` decides which at every step.
    Returns ``(out, pins, status, stats)``: ``pins[r]`` the two ends' state at
    output row r (1 on the wall); status 0 ok, 1 no convergence even with
    ``max_split`` sub-steps; ``stats`` as for :func:`march_mass` (``stats[2]``
    counts the ends' switches between wall and front).
    """
    N = X0.shape[0]
    out = np.zeros((n_out, N))
    pins = np.zeros((n_out, 2), dtype=np.int64)
    stats = np.zeros(8)
    lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y = workspace(N)
    X = X0.copy()
    prev = X0.copy()
    prev2 = X0.copy()
    x1 = X0.copy()
    start = X0.copy()
    xp = X0.copy()
    xg = X0.copy()
    x0e = X0.copy()
    xs = X0.copy()
    xe = X0.copy()
    pb = np.zeros(2, dtype=np.int64)
    hold_pin = np.zeros(2, dtype=np.int64)
    foa = np.full(2, math.inf)
    foprev = np.full(2, math.inf)
    pin = np.zeros(2, dtype=np.int64)
    h0 = wall_half(zsteps[0], L, W, cot)
    pin[0] = 1 if X0[0] <= -h0 else 0
    pin[1] = 1 if X0[N - 1] >= h0 else 0
    pin_start = pin.copy()
    dzprev = 0.0
    dzprev2 = 0.0
    K = zsteps.shape[0] - 1
    for k in range(K):
        z0 = zsteps[k]
        dz = zsteps[k + 1] - z0
        for j in range(N):
            start[j] = X[j]
        pin_start[0] = pin[0]
        pin_start[1] = pin[1]
        nsub = 1
        while True:
            status = 0
            for q in range(nsub):
                h = dz / nsub
                hw = wall_half(z0 + (q + 1) * h, L, W, cot)
                if nsub == 1:
                    predict(x1, X, prev, prev2, h, dzprev, dzprev2, be[k])
                else:
                    for j in range(N):
                        x1[j] = X[j]
                if x1[0] < -hw:
                    x1[0] = -hw
                if x1[N - 1] > hw:
                    x1[N - 1] = hw
                if not increasing(x1):
                    for j in range(N):
                        x1[j] = X[j]
                p0 = pin[0]
                p1 = pin[1]
                zb = z0 + q * h
                for j in range(N):
                    xs[j] = x1[j]
                pb[0] = pin[0]
                pb[1] = pin[1]
                status = _full_step(wv, mass, X, x1, h, zb, be[k], bstar, vstar, c, en, epsX,
                                    maxit, L, W, cot, pin, 0, foa, xp, xg, x0e, lo, di, up, rhs,
                                    w1, w2, w3, w4, dl, F, A, y, stats)
                if (status == 0 and nsub == 1 and not be[k]
                        and ((pb[0] == 1 and pin[0] == 0 and foprev[0] > 0.0)
                             or (pb[1] == 1 and pin[1] == 0 and foprev[1] > 0.0))):
                    # an end left its wall within the step: locate the height where its
                    # implied outer flux crosses 0 (held steps of f h, regula falsi) and
                    # release it there, so that the steps stay smooth across the event
                    ga = 0.0
                    for e in range(2):
                        if pb[e] == 1 and pin[e] == 0:
                            ga = foprev[e] if ga == 0.0 else min(ga, foprev[e])
                    fa, fb = 0.0, 1.0
                    hold_pin[0] = pb[0]
                    hold_pin[1] = pb[1]
                    for j in range(N):
                        xe[j] = xs[j]
                    st2 = _full_step(wv, mass, X, xe, h, zb, False, bstar, vstar, c, en, epsX,
                                     maxit, L, W, cot, hold_pin, 1, foa, xp, xg, x0e, lo, di,
                                     up, rhs, w1, w2, w3, w4, dl, F, A, y, stats)
                    gb = _released_flux(pb, pin, foa)
                    if st2 == 0 and gb < 0.0 and ga > 0.0:
                        fm = 1.0
                        side = 0
                        for _ in range(12):
                            fm = (fa * gb - fb * ga) / (gb - ga)
                            for j in range(N):
                                xe[j] = X[j] + fm * (xs[j] - X[j])
                            hold_pin[0] = pb[0]
                            hold_pin[1] = pb[1]
                            st2 = _full_step(wv, mass, X, xe, fm * h, zb, False, bstar, vstar,
                                             c, en, epsX, maxit, L, W, cot, hold_pin, 1, foa,
                                             xp, xg, x0e, lo, di, up, rhs, w1, w2, w3, w4, dl,
                                             F, A, y, stats)
                            if st2 != 0:
                                break
                            gm = _released_flux(pb, pin, foa)
                            if abs(gm) <= 1e-6 * ga or fb - fa <= 1e-9:
                                break
                            if gm > 0.0:  # Illinois: halve the kept end's value
                                fa, ga = fm, gm
                                if side == 1:
                                    gb *= 0.5
                                side = 1
                            else:
                                fb, gb = fm, gm
                                if side == -1:
                                    ga *= 0.5
                                side = -1
                        if st2 == 0 and 0.0 < fm < 1.0:
                            # from the event (held ends there), the rest of the step free
                            for j in range(N):
                                x1[j] = xe[j] + (1.0 - fm) * (xs[j] - X[j])
                            rel0 = pin[0]
                            rel1 = pin[1]
                            pin[0] = pb[0] if rel0 == 1 else 0
                            pin[1] = pb[1] if rel1 == 1 else 0
                            st3 = _full_step(wv, mass, xe, x1, (1.0 - fm) * h, zb + fm * h,
                                             False, bstar, vstar, c, en, epsX, maxit, L, W,
                                             cot, pin, 0, foa, xp, xg, x0e, lo, di, up, rhs,
                                             w1, w2, w3, w4, dl, F, A, y, stats)
                            if st3 == 0:
                                stats[3] += 1.0
                            else:
                                status = st3
                if status != 0:
                    break
                foprev[0] = foa[0]
                foprev[1] = foa[1]
                if pin[0] != p0 or pin[1] != p1:
                    stats[2] += 1.0
                accept(prev2, prev, X, x1)
                dzprev2 = dzprev if not be[k] else 0.0
                dzprev = h
            if status == 0:
                break
            nsub = split(status, nsub, max_split, stats, z0, dz)
            if nsub == 0:
                return out, pins, 1, stats
            restart(X, prev, start)
            pin[0] = pin_start[0]
            pin[1] = pin_start[1]
            dzprev = 0.0
            dzprev2 = 0.0
        if nsub > stats[7]:
            stats[7] = nsub
        if out_at[k] >= 0:
            out[out_at[k], :] = X
            pins[out_at[k], 0] = pin[0]
            pins[out_at[k], 1] = pin[1]
    return out, pins, 0, stats
