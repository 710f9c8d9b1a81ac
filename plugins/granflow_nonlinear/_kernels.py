"""Numba kernels of the nonlinear Kinematic Model backend.

``psi_z = b* Phi(psi_x / v*) psi_xx``, in the mapped coordinate
``eta = x / Lz(z)`` (dimensionless) with ``phi(eta, z) = psi(x, z)``:

    phi_z = (b*/Lz^2) Phi(phi_eta / (Lz v*)) phi_etaeta + eta (Lz'/Lz) phi_eta.

One z-step is the theta-scheme ``phi1 - phi0 = dz A(th phi1 + (1 - th) phi0)``
(``th = 1``: backward Euler, the Rannacher start; ``th = 1/2``: the implicit
midpoint rule, which for ``Phi = 1`` is exactly the kinematic backend's
Crank-Nicolson step).  The diffusion term is in flux form,
``d/dx F(psi_x)`` with ``F(v) = b* v* G(v/v*)`` and ``G(s) = integral_0^s Phi``
(cell slopes ``s+-`` on either side of a node), which is exact in ``psi``
(``d/dx F(psi_x) = b* Phi(psi_x/v*) psi_xx``), conservative in ``v`` and
the standard form for the degenerate (porous-medium) case.  Its Newton
Jacobian is tridiagonal with off-diagonals ``~ Phi(s+-) >= 0``.  The hopper's
advection term ``eta (Lz'/Lz) phi_eta`` is centred, blended with the upwind
difference where the cell Peclet number exceeds 2 (stagnant zones of a
degenerate closure, coarse levels) by the least fraction that keeps the
matrix an M-matrix.  Newton needs no derivative of Phi and no floor at
``Phi(0) = 0``: a node between two flat cells has an identity row.  A step
that does not converge within ``maxit`` updates is split into 2, 4, ...,
``max_split`` sub-steps; if that fails too the march stops with a status code (the caller raises
:class:`granflow.ConvergenceError`).

The closure is evaluated cell by cell in :func:`faces` from a family code
and parameters (see ``granflow.closures.Closure.kernel_spec``): 0 constant,
1 power ``scale s**n``, 3 piecewise cubic (PCHIP table), 4 piecewise cubic
on a sampling grid (rise_fall, plain callables), extended by constants
beyond its ends.

The shared model-agnostic kernels (Thomas solves, channel width) come from
``granflow.numerics.kernels``.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granflow.numerics.kernels import (  # noqa: F401  (distinct_positive re-exported)
    _width,
    distinct_positive,
    postprocess,
    row_widths,
    step_plan,
    thomas2,
)

__all__ = ["distinct_positive", "faces", "level_nl", "march_nl", "phi_eval", "phi_point"]


@numba.njit(cache=True, inline="always")
def _interval(code, p0, p1, xb, s):  # pragma: no cover - compiled
    """Index i of the piece with ``xb[i] <= s < xb[i+1]``, for ``xb[0] < s < xb[m]``.

    Code 4 (breaks ``p0 t^2`` on a uniform t grid of ``p1`` intervals): a direct
    index, corrected for round-off; code 3: bisection.
    """
    m = xb.shape[0] - 1
    if code == 4:
        i = int(math.sqrt(s / p0) * p1)
        if i > m - 1:
            i = m - 1
        while i > 0 and xb[i] > s:
            i -= 1
        while i < m - 1 and xb[i + 1] <= s:
            i += 1
        return i
    return np.searchsorted(xb, s, side="right") - 1


@numba.njit(cache=True)
def faces(code, p, xb, cb, gb, y, ih, sc, isc, fs, fp):  # pragma: no cover - compiled
    """Cell quantities for ``Phi`` and ``G(s) = integral_0^s Phi`` (odd in s).

    For each cell ``j`` with slope ``s = (y[j+1] - y[j]) ih[j] sc`` (in units
    of ``v*``): ``fs[j] = Phi(|s|) ih[j]`` and ``fp[j] = G(s) isc``.  The
    closure is ``(code, p, xb, cb, gb)``: 0 constant ``p[0]``; 1 power
    ``p[0] s**p[1]``; 3 piecewise cubic (PPoly breaks ``xb``, coefficients
    ``cb``, ``gb[i] = G(xb[i])``), constant beyond its ends; 4 the same with
    breaks ``p[0] t^2`` on a uniform grid of ``p[1] + 1`` values of t in
    [0, 1] (a sampled closure: the cell is found without a search).  Written out in
    one loop (no per-cell calls with array arguments, which cost reference
    counting in numba).  Returns -1, or the index of the first cell whose Phi
    is negative or not finite (its value is then left in ``fs[j]``).
    """
    n = fs.shape[0]
    p0 = p[0]
    en = p[1]
    m = cb.shape[1]
    for j in range(n):
        sl = (y[j + 1] - y[j]) * ih[j] * sc
        sg = 1.0
        if sl < 0.0:
            sl = -sl
            sg = -1.0
        if code == 0:
            P = p0
            G = p0 * sl
        elif code == 1:
            if en == 0.0:
                P = p0
                G = p0 * sl
            elif sl <= 0.0:
                P = 0.0
                G = 0.0
            elif en == 1.0:
                P = p0 * sl
                G = 0.5 * P * sl
            elif en == 2.0:
                P = p0 * sl * sl
                G = P * sl / 3.0
            else:
                P = p0 * math.exp(en * math.log(sl))
                G = P * sl / (en + 1.0)
        else:
            if sl <= xb[0]:
                P = cb[3, 0]
                G = P * sl
            elif sl >= xb[m]:
                i = m - 1
                t = xb[m] - xb[i]
                P = ((cb[0, i] * t + cb[1, i]) * t + cb[2, i]) * t + cb[3, i]
                G = gb[m] + P * (sl - xb[m])
            else:
                i = _interval(code, p0, en, xb, sl)
                t = sl - xb[i]
                P = ((cb[0, i] * t + cb[1, i]) * t + cb[2, i]) * t + cb[3, i]
                G = gb[i] + (((0.25 * cb[0, i] * t + cb[1, i] / 3.0) * t + 0.5 * cb[2, i]) * t
                             + cb[3, i]) * t
        if not (P >= 0.0 and P < math.inf and abs(G) < math.inf):
            fs[j] = P
            return j
        fs[j] = P * ih[j]
        fp[j] = sg * G * isc
    return -1


def phi_eval(code: int, p: np.ndarray, xb: np.ndarray, cb: np.ndarray, gb: np.ndarray,
             s: float) -> tuple[float, float]:
    """``(Phi(s), G(s))`` at one ``s`` through :func:`faces` (for tests)."""
    fs = np.empty(1)
    fp = np.empty(1)
    bad = faces(code, p, xb, cb, gb, np.array([0.0, float(s)]), np.ones(1), 1.0, 1.0, fs, fp)
    if bad >= 0:
        return math.nan, math.nan
    return float(fs[0]), float(fp[0])


@numba.njit(cache=True)
def _weights(eta):  # pragma: no cover
    """Rows: central first-derivative weights (3), 1/h per cell, 2/(h- + h+) per node."""
    n = eta.shape[0] - 1
    W = np.zeros((5, n))
    for j in range(n):
        W[3, j] = 1.0 / (eta[j + 1] - eta[j])
    for j in range(1, n):
        hm = eta[j] - eta[j - 1]
        hp = eta[j + 1] - eta[j]
        s = hm + hp
        W[0, j - 1] = -hp / (hm * s)
        W[2, j - 1] = hm / (hp * s)
        W[1, j - 1] = (hp - hm) / (hp * hm)
        W[4, j - 1] = 2.0 / s
    return W


@numba.njit(cache=True)
def accept(prev2, prev, x, x1):  # pragma: no cover - compiled
    """After an accepted step: ``prev2 <- prev <- x <- x1`` (in place), the predictor's history."""
    for j in range(x.shape[0]):
        prev2[j] = prev[j]
        prev[j] = x[j]
        x[j] = x1[j]


@numba.njit(cache=True)
def restart(x, prev, start):  # pragma: no cover - compiled
    """Back to the step's ``start`` (in place) before it is split into more sub-steps."""
    for j in range(x.shape[0]):
        x[j] = start[j]
        prev[j] = start[j]


@numba.njit(cache=True)
def split(status, nsub, max_split, stats, z0, dz):  # pragma: no cover - compiled
    """The sub-steps to retry a failed step from ``z0`` (m) of ``dz`` (m) with: ``2 nsub``.

    0 (give up) when the failure is not one of convergence (``status`` 2) or
    ``nsub`` has reached ``max_split``, with the height and sub-step of the
    fault in ``stats[5]``, ``stats[6]``; else counts a refined step in ``stats[1]``.
    """
    if status == 2 or nsub >= max_split:
        stats[5] = z0
        stats[6] = dz / nsub
        return 0
    stats[1] += 1.0
    return 2 * nsub


@numba.njit(cache=True)
def newton_update(dl, x, off):  # pragma: no cover - compiled
    """Add the Newton update ``dl`` to ``x[off:off + len(dl)]``; its max-norm (-1 if not finite).

    Stops at the first entry that is not finite (the step has failed).
    """
    dmax = 0.0
    for j in range(dl.shape[0]):
        a = abs(dl[j])
        if not (a < math.inf):
            return -1.0
        if a > dmax:
            dmax = a
        x[j + off] += dl[j]
    return dmax


@numba.njit(cache=True)
def newton_stop(it, dmax, dprev, eps, stats):  # pragma: no cover - compiled
    """Whether Newton's update ``dmax`` (iteration ``it``, the previous ``dprev``) ends it.

    Below ``eps``; or at the first update when the quadratic-convergence constant
    ``C = d1 / d0^2`` measured on the last step that took two updates
    (``stats[4]``, set here) puts the next update below ``eps / 4`` (accepted
    without a second solve); or once the updates converge quadratically with the
    next one below ``eps``.
    """
    if dmax <= eps:
        return True
    if it == 0 and stats[4] > 0.0 and 4.0 * stats[4] * dmax * dmax <= eps:
        return True
    if it == 1 and dprev > 0.0:
        stats[4] = dmax / (dprev * dprev)
    if it >= 1 and dmax < 0.5 * dprev and dmax * dmax / dprev <= eps:
        return True
    return False


@numba.njit(cache=True)
def _step(eta, W, y0, y1, dz, th, Lz, dLz, bstar, vstar, code, p, xb, cb, gb, epsQ, maxit,
          lo, di, up, rhs, w1, w2, w3, w4, dl, fs, fp, y, ih, stats):  # pragma: no cover
    """Solve one theta-step by Newton's method; ``y1`` holds the guess.

    Flux form: ``A_j = (b*/Lz^2) (2/(h- + h+)) Lz v* (G(s+) - G(s-)) + eta_j
    (Lz'/Lz) phi_eta``, ``s+-`` the cell slopes in units of ``v*``.  Its
    Jacobian has the off-diagonals ``(b*/Lz^2) (2/(h- + h+)) Phi(s+-)/h+-``
    (``Phi >= 0``), so Newton needs no derivative of Phi.

    Returns 0 on convergence, 1 on non-convergence, 2 on an invalid Phi value
    (``stats[2]`` = s, ``stats[3]`` = Phi(s)).
    """
    n = eta.shape[0] - 1
    m = n - 1
    D = bstar / (Lz * Lz)
    Gad = dLz / Lz
    sc = 1.0 / (Lz * vstar)
    isc = Lz * vstar
    tdz = th * dz
    dprev = math.inf
    for it in range(maxit):
        for j in range(n + 1):
            y[j] = th * y1[j] + (1.0 - th) * y0[j]
        # cell quantities: Phi(s) and G(s) at s = slope / (Lz v*)
        bad = faces(code, p, xb, cb, gb, y, ih, sc, isc, fs, fp)
        if bad >= 0:
            sl = abs(y[bad + 1] - y[bad]) * ih[bad] * sc
            stats[2] = sl
            stats[3] = fs[bad]
            return 2
        for jj in range(m):
            j = jj + 1
            c = D * W[4, jj]
            A = c * (fp[j] - fp[j - 1])
            jl = c * fs[j - 1]
            ju = c * fs[j]
            jd = -(jl + ju)
            if Gad != 0.0:
                # advection: central, blended with the upwind difference by the
                # least fraction that keeps the matrix an M-matrix (psi monotone
                # where Phi vanishes: stagnant zones, fronts, coarse levels)
                e = eta[j] * Gad
                wl = W[0, jj]
                wd = W[1, jj]
                wu = W[2, jj]
                if e > 0.0:
                    tu = 1.0 - jl / (e * -wl)
                    if tu > 0.0:
                        ihp = W[3, j]
                        wl = (1.0 - tu) * wl
                        wd = (1.0 - tu) * wd - tu * ihp
                        wu = (1.0 - tu) * wu + tu * ihp
                elif e < 0.0:
                    tu = 1.0 - ju / (-e * wu)
                    if tu > 0.0:
                        ihm = W[3, j - 1]
                        wl = (1.0 - tu) * wl - tu * ihm
                        wd = (1.0 - tu) * wd + tu * ihm
                        wu = (1.0 - tu) * wu
                A += e * (wl * y[j - 1] + wd * y[j] + wu * y[j + 1])
                jl += e * wl
                ju += e * wu
                jd += e * wd
            lo[jj] = -tdz * jl
            di[jj] = 1.0 - tdz * jd
            up[jj] = -tdz * ju
            rhs[jj] = dz * A - (y1[j] - y0[j])
        thomas2(lo, di, up, rhs, w1, w2, w3, w4, dl)
        dmax = newton_update(dl, y1, 1)
        if dmax < 0.0:
            return 1
        stats[0] += 1.0
        if code == 0:
            return 0  # Phi constant: the step is linear, one Newton update is exact
        if newton_stop(it, dmax, dprev, epsQ, stats):
            return 0
        dprev = dmax
    return 1


@numba.njit(cache=True)
def march_nl(eta, phi0, zsteps, be, out_at, n_out, kind, bstar, vstar, L, W, cot, zt,
             code, p, xb, cb, gb, epsQ, maxit, max_split):  # pragma: no cover
    """March the nonlinear model over the steps ``zsteps`` (m).

    Parameters as for the kinematic ``march``; ``bstar`` (m), ``vstar`` (m/s),
    the closure ``(code, p, xb, cb)``, ``epsQ`` the Newton tolerance on the
    update of phi (m^2/s), ``maxit`` iterations per step, ``max_split`` the
    largest number of sub-steps a failing step is split into.

    Returns
    -------
    out : (n_out, n+1) phi at the output steps
    status : 0 ok, 1 no convergence, 2 invalid Phi
    stats : [iterations, refined steps, s at fault, Phi there, Newton constant C,
             z at fault, dz at fault, max sub-steps]
    """
    n = eta.shape[0] - 1
    m = n - 1
    out = np.zeros((n_out, n + 1))
    stats = np.zeros(8)
    Wt = _weights(eta)
    lo = np.empty(m)
    di = np.empty(m)
    up = np.empty(m)
    rhs = np.empty(m)
    w1 = np.empty(m)
    w2 = np.empty(m)
    w3 = np.empty(m)
    w4 = np.empty(m)
    dl = np.empty(m)
    fs = np.empty(n)
    fp = np.empty(n)
    ybuf = np.empty(n + 1)
    ihv = np.ascontiguousarray(Wt[3])
    phi = phi0.copy()
    prev = phi0.copy()
    prev2 = phi0.copy()
    dzprev2 = 0.0
    y1 = phi0.copy()
    start = phi0.copy()
    K = zsteps.shape[0] - 1
    dzprev = 0.0
    left = phi0[0]
    right = phi0[n]
    for k in range(K):
        z0 = zsteps[k]
        z1 = zsteps[k + 1]
        dz = z1 - z0
        th = 1.0 if be[k] else 0.5
        funnel_Lz, dLz = _width(0.5 * (z0 + z1), kind, L, W, cot, zt)
        for j in range(n + 1):
            start[j] = phi[j]
        nsub = 1
        while True:
            status = 0
            for q in range(nsub):
                za = z0 + dz * q / nsub
                zb = z0 + dz * (q + 1) / nsub
                h = zb - za
                ze = zb if be[k] else 0.5 * (za + zb)
                Lz = funnel_Lz
                if dLz != 0.0:
                    Lz = W + ze * dLz
                # predictor (first try only): quadratic extrapolation through the
                # last three states when the last two steps were midpoint steps,
                # else linear through the last two (the first Newton update then
                # measures only the predictor's O(dz^3) or O(dz^2) error)
                if nsub == 1 and dzprev > 0.0 and dzprev2 > 0.0 and not be[k]:
                    t0 = -(dzprev + dzprev2)
                    t1 = -dzprev
                    l0 = (h - t1) * h / ((t0 - t1) * t0)
                    l1 = (h - t0) * h / ((t1 - t0) * t1)
                    l2 = 1.0 - l0 - l1
                    for j in range(1, n):
                        g = l0 * prev2[j] + l1 * prev[j] + l2 * phi[j]
                        y1[j] = min(max(g, left), right)
                elif nsub == 1 and dzprev > 0.0:
                    r = h / dzprev
                    for j in range(1, n):
                        g = phi[j] + r * (phi[j] - prev[j])
                        y1[j] = min(max(g, left), right)
                else:
                    for j in range(1, n):
                        y1[j] = phi[j]
                y1[0] = left
                y1[n] = right
                status = _step(eta, Wt, phi, y1, h, th, Lz, dLz, bstar, vstar, code, p, xb,
                               cb, gb, epsQ, maxit, lo, di, up, rhs, w1, w2, w3, w4, dl, fs,
                               fp, ybuf, ihv, stats)
                if status != 0:
                    break
                accept(prev2, prev, phi, y1)
                # a backward-Euler step does not continue a midpoint trajectory
                dzprev2 = dzprev if not be[k] else 0.0
                dzprev = h
            if status == 0:
                break
            nsub = split(status, nsub, max_split, stats, z0, dz)
            if nsub == 0:
                return out, status, stats
            restart(phi, prev, start)
            dzprev = 0.0
            dzprev2 = 0.0
        if nsub > stats[7]:
            stats[7] = nsub
        if out_at[k] >= 0:
            out[out_at[k], :] = phi
    return out, 0, stats


@numba.njit(cache=True)
def phi_point(code, p, xb, cb, s):  # pragma: no cover - compiled
    """``Phi(s)`` at one ``s >= 0`` (the same closure forms as :func:`faces`)."""
    if code == 0:
        return p[0]
    if code == 1:
        en = p[1]
        if en == 0.0:
            return p[0]
        if s <= 0.0:
            return 0.0
        if en == 1.0:
            return p[0] * s
        if en == 2.0:
            return p[0] * s * s
        return p[0] * math.exp(en * math.log(s))
    m = cb.shape[1]
    if s <= xb[0]:
        return cb[3, 0]
    if s >= xb[m]:
        i = m - 1
        t = xb[m] - xb[i]
    else:
        i = _interval(code, p[0], p[1], xb, s)
        t = s - xb[i]
    return ((cb[0, i] * t + cb[1, i]) * t + cb[2, i]) * t + cb[3, i]


@numba.njit(cache=True)
def level_nl(zpos, zabs, level, r0, zs, kappa, n_be, eta, phi0, kind, bstar, vstar, L, W,
             cot, zt, code, p, xb, cb, gb, epsQ, maxit, max_split, symmetric, eta_f, w,
             start, w2, Q, xq, psi, v, u):  # pragma: no cover
    """One whole resolution level in one compiled call (heights distinct, > 0).

    ``zpos``: the heights above the start (m, sorted, distinct, > 0), ``zabs``
    the same heights above the orifice (the channel widths).  The step plan
    (:func:`granflow.numerics.kernels.step_plan`, Rannacher sub-steps at the
    start and above a hopper's kink), :func:`march_nl`, the mirrored
    full-channel nodes of a symmetric scene, ``b = b* Phi(v/v*)`` at the nodes
    and :func:`granflow.numerics.kernels.postprocess` into ``psi, v, u``.

    Returns ``(n_steps, status, stats, dip)``: ``status`` and ``stats`` as
    :func:`march_nl` (nothing is written unless ``status == 0``); ``dip`` the
    largest nodal dip of psi as a relative error of v (``-mind / (h_min Lz) /
    max v``, 0 where none).
    """
    zsteps, be, out_at = step_plan(zpos, level, r0, zs, kappa, kind, W, cot, L, zt, n_be,
                                   n_be)
    nz = zpos.shape[0]
    sol, status, stats = march_nl(eta, phi0, zsteps, be, out_at, nz, kind, bstar, vstar, L,
                                  W, cot, zt, code, p, xb, cb, gb, epsQ, maxit, max_split)
    ns = zsteps.shape[0] - 1
    if status != 0:
        return ns, status, stats, 0.0
    m = eta.shape[0]
    if symmetric:
        nf = 2 * m - 1
        phi_f = np.empty((nz, nf))
        for r in range(nz):
            for j in range(m):
                phi_f[r, m - 1 + j] = sol[r, j]
            for j in range(1, m):
                phi_f[r, m - 1 - j] = -sol[r, j]
    else:
        nf = m
        phi_f = sol
    Lz, dLz = row_widths(zabs, kind, L, W, cot, zt)
    bn = np.empty((nz, nf))
    for r in range(nz):
        isc = 1.0 / (Lz[r] * vstar)
        for j in range(nf):
            acc = 0.0
            for k in range(5):
                acc += w[j, k] * phi_f[r, start[j] + k]
            s = acc * isc if acc > 0.0 else 0.0
            P = phi_point(code, p, xb, cb, s)
            if not (P >= 0.0 and P < math.inf):
                stats[2] = s
                stats[3] = P
                return ns, 2, stats, 0.0
            bn[r, j] = bstar * P
    _, mind = postprocess(eta_f, phi_f, w, start, w2, Lz, dLz, bn, Q, xq, psi, v, u)
    hmin = math.inf
    for j in range(m - 1):
        h = eta[j + 1] - eta[j]
        if h < hmin:
            hmin = h
    dip = 0.0
    for r in range(nz):
        vmax = 0.0
        for i in range(xq.shape[0]):
            a = v[r, i]
            if a == a and a > vmax:
                vmax = a
        if vmax > 0.0 and mind[r] < 0.0:
            d = -mind[r] / (hmin * Lz[r]) / vmax
            if d > dip:
                dip = d
    return ns, 0, stats, dip
