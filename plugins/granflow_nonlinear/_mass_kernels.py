"""Numba kernels of the mass-coordinate (Lagrangian) solver of the degenerate model.

For ``Phi(s) = c s**n`` (``Phi(0) = 0``) the stream function ``psi`` is
constant (``+-Q/2``) outside the fronts, so its inverse ``X(psi, z)`` (the
abscissa, m, of the streamline ``psi``) is single valued on
``psi in [-Q/2, Q/2]`` and the fronts are the fixed ends ``psi = +-Q/2``.
With ``v = 1/X_psi`` and ``F(v) = b* v* c (v/v*)**(n+1) / (n+1)`` (so that
``F'(v) = b* Phi(v/v*)``) the model ``psi_z = d/dx F(psi_x)`` becomes

    X_z = -d/dpsi F(1/X_psi),

a conservation law in ``psi`` whose flux vanishes at the fronts.  Nodes
``psi_j = Psi(sigma_j)`` on a uniform ``sigma`` grid; control volumes of
exact mass ``M_j = Psi(sigma_j + h/2) - Psi(sigma_j - h/2)`` (clipped at
the ends, where the outer flux is ``F(0) = 0``); cell speeds
``v = w_j / (X_{j+1} - X_j)`` with ``w_j = h Psi'(sigma_{j+1/2})`` (the
speed at the cell's midpoint in sigma; the cell mass ``psi_{j+1} - psi_j``,
the mean speed, is the alternative).  One z-step is the theta-scheme
(backward Euler for the Rannacher start, then the implicit midpoint rule)
solved by Newton's method on the tridiagonal Jacobian, an M-matrix with
off-diagonals ``-dz th b* Phi(v/v*) v / (dX M_j)``.  A step whose Newton
iteration does not converge, or makes ``X`` non-monotone, is split into 2,
4, ... sub-steps.

:func:`march_mass_walls` is the same march with walls that hold the ends
(a hopper's, ``-+ min(L, W + 2 z cot)/2``): an end is either on its wall
(``v > 0`` there, Dirichlet) or a free front (zero outer flux), decided per
step by complementarity (:func:`_step_walls`), the release located within
its step; its steps are TR-BDF2 (L-stable) instead of the midpoint rule.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granflow._numerics._kernels import thomas2

__all__ = ["march_mass", "march_mass_walls"]


@numba.njit(cache=True)
def _flux(wv, y, bstar, vstar, c, en, F, A):  # pragma: no cover - compiled
    """Cell fluxes ``F`` and Jacobian weights ``A = b* Phi(v/v*) v / dX``; False if dX <= 0.

    The cell speed is ``v = wv[j] / (y[j+1] - y[j])`` (see :func:`march_mass`).
    """
    n = F.shape[0]
    m1 = en + 1.0
    for j in range(n):
        dx = y[j + 1] - y[j]
        if not dx > 0.0:
            return False
        v = wv[j] / dx
        s = v / vstar
        if en == 1.0:
            P = c * s
        elif en == 2.0:
            P = c * s * s
        elif en == 3.0:
            P = c * s * s * s
        elif en == 0.5:
            P = c * math.sqrt(s)
        else:
            P = c * math.exp(en * math.log(s)) if s > 0.0 else 0.0
        F[j] = bstar * vstar * P * s / m1
        A[j] = bstar * P * v / dx
    return True


@numba.njit(cache=True)
def _step(wv, mass, x0, x1, dz, th, bstar, vstar, c, en, epsX, maxit,
          lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y, stats):  # pragma: no cover
    """One theta-step by Newton; ``x1`` holds the guess.  0 ok, 1 failure."""
    N = x0.shape[0]
    tdz = th * dz
    dprev = math.inf
    for it in range(maxit):
        for j in range(N):
            y[j] = th * x1[j] + (1.0 - th) * x0[j]
        if not _flux(wv, y, bstar, vstar, c, en, F, A):
            return 1
        for j in range(N):
            fr = F[j] if j < N - 1 else 0.0
            fl = F[j - 1] if j > 0 else 0.0
            ar = A[j] if j < N - 1 else 0.0
            al = A[j - 1] if j > 0 else 0.0
            q = tdz / mass[j]
            lo[j] = -q * al
            up[j] = -q * ar
            di[j] = 1.0 + q * (al + ar)
            rhs[j] = -(x1[j] - x0[j]) - dz * (fr - fl) / mass[j]
        thomas2(lo, di, up, rhs, w1, w2, w3, w4, dl)
        dmax = 0.0
        for j in range(N):
            a = abs(dl[j])
            if not (a < math.inf):
                return 1
            if a > dmax:
                dmax = a
            x1[j] += dl[j]
        stats[0] += 1.0
        if dmax <= epsX:
            break
        if it == 0 and stats[4] > 0.0 and 4.0 * stats[4] * dmax * dmax <= epsX:
            # quadratic convergence with the constant C = d1 / d0^2 measured on the
            # last step that took two updates (stats[4]): the next update would be
            # below epsX / 4, so this one is accepted without a second solve
            break
        if it == 1 and dprev > 0.0:
            stats[4] = dmax / (dprev * dprev)
        if it >= 1 and dmax < 0.5 * dprev and dmax * dmax / dprev <= epsX:
            break
        dprev = dmax
    else:
        return 1
    for j in range(N - 1):
        if not x1[j + 1] > x1[j]:
            return 1
    return 0


@numba.njit(cache=True)
def march_mass(wv, mass, X0, zsteps, be, out_at, n_out, bstar, vstar, c, en, epsX, maxit,
               max_split, xlo, xhi):  # pragma: no cover
    """March ``X`` (m) over the steps ``zsteps`` (m).

    ``wv`` the cell weights (m^2/s) with cell speed ``v = wv[j] / (X[j+1] -
    X[j])``: the cell mass ``psi[j+1] - psi[j]`` (the mean speed) or ``h
    Psi'(sigma_{j+1/2})`` (the speed at the cell's midpoint in sigma), ``mass``
    control-volume masses
    (m^2/s), ``X0`` the start, ``be`` backward-Euler flags, ``out_at`` the
    output row of each step (-1: none), ``(c, en)`` the closure
    ``Phi = c s**en``, ``epsX`` the Newton tolerance (m), ``[xlo, xhi]`` the
    walls (m): the march stops with status 3 when a front reaches one.

    Returns ``(out, status, stats)``: status 0 ok, 1 no convergence even with
    ``max_split`` sub-steps, 3 a front reached a wall; ``stats`` =
    [Newton iterations, refined steps, (unused), (unused), Newton constant C,
    z at fault, dz at fault, max sub-steps].
    """
    N = X0.shape[0]
    out = np.zeros((n_out, N))
    stats = np.zeros(8)
    lo = np.empty(N)
    di = np.empty(N)
    up = np.empty(N)
    rhs = np.empty(N)
    w1 = np.empty(N)
    w2 = np.empty(N)
    w3 = np.empty(N)
    w4 = np.empty(N)
    dl = np.empty(N)
    F = np.empty(N - 1)
    A = np.empty(N - 1)
    y = np.empty(N)
    X = X0.copy()
    prev = X0.copy()
    prev2 = X0.copy()
    x1 = X0.copy()
    start = X0.copy()
    dzprev = 0.0
    dzprev2 = 0.0
    K = zsteps.shape[0] - 1
    for k in range(K):
        z0 = zsteps[k]
        dz = zsteps[k + 1] - z0
        th = 1.0 if be[k] else 0.5
        for j in range(N):
            start[j] = X[j]
        nsub = 1
        while True:
            status = 0
            for q in range(nsub):
                h = dz / nsub
                if nsub == 1 and dzprev > 0.0 and dzprev2 > 0.0 and not be[k]:
                    # quadratic extrapolation through the last three states (after
                    # two midpoint steps), as in the grid-in-x march
                    t0 = -(dzprev + dzprev2)
                    t1 = -dzprev
                    l0 = (h - t1) * h / ((t0 - t1) * t0)
                    l1 = (h - t0) * h / ((t1 - t0) * t1)
                    l2 = 1.0 - l0 - l1
                    for j in range(N):
                        x1[j] = l0 * prev2[j] + l1 * prev[j] + l2 * X[j]
                    ok = True
                    for j in range(N - 1):
                        if not x1[j + 1] > x1[j]:
                            ok = False
                    if not ok:
                        for j in range(N):
                            x1[j] = X[j]
                elif nsub == 1 and dzprev > 0.0:
                    r = h / dzprev
                    for j in range(N):
                        x1[j] = X[j] + r * (X[j] - prev[j])
                    ok = True
                    for j in range(N - 1):
                        if not x1[j + 1] > x1[j]:
                            ok = False
                    if not ok:
                        for j in range(N):
                            x1[j] = X[j]
                else:
                    for j in range(N):
                        x1[j] = X[j]
                status = _step(wv, mass, X, x1, h, th, bstar, vstar, c, en, epsX, maxit,
                               lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y, stats)
                if status != 0:
                    break
                for j in range(N):
                    prev2[j] = prev[j]
                    prev[j] = X[j]
                    X[j] = x1[j]
                # a backward-Euler step does not continue a midpoint trajectory
                dzprev2 = dzprev if not be[k] else 0.0
                dzprev = h
            if status == 0:
                break
            if nsub >= max_split:
                stats[5] = z0
                stats[6] = dz / nsub
                return out, 1, stats
            for j in range(N):
                X[j] = start[j]
                prev[j] = start[j]
            dzprev = 0.0
            dzprev2 = 0.0
            nsub *= 2
            stats[1] += 1.0
        if nsub > stats[7]:
            stats[7] = nsub
        if X[0] <= xlo or X[N - 1] >= xhi:
            stats[5] = zsteps[k + 1]
            return out, 3, stats
        if out_at[k] >= 0:
            out[out_at[k], :] = X
    return out, 0, stats


@numba.njit(cache=True)
def invert_hermite(X, D, h, x, sig, Xs, Xss):  # pragma: no cover - compiled
    """Invert the cubic Hermite ``X(sigma)`` (nodes ``X``, slopes ``D``, spacing ``h``).

    For each abscissa ``x[i]`` strictly between the ends: ``sig[i]`` with
    ``X(sig) = x[i]`` (safeguarded Newton in the cell found by binary search,
    bisection as the fall-back, to rounding), and ``Xs[i]``, ``Xss[i]`` the first and second
    derivatives of the cubic there.  Outside: ``sig = -+1``, ``Xs = Xss = 0``.
    """
    N = X.shape[0] - 1
    for q in range(x.shape[0]):
        xq = x[q]
        if xq <= X[0] or xq >= X[N]:
            sig[q] = -1.0 if xq <= X[0] else 1.0
            Xs[q] = 0.0
            Xss[q] = 0.0
            continue
        i = np.searchsorted(X, xq, side="right") - 1  # X[i] <= xq < X[i+1]
        x0 = X[i]
        x1 = X[i + 1]
        d0 = D[i] * h
        d1 = D[i + 1] * h
        # safeguarded Newton on the bracket [a, b] (H(a) < xq <= H(b)); bisection
        # when a Newton step leaves it; stops at rounding (|step| or width ~1e-16)
        a = 0.0
        b = 1.0
        dx = x1 - x0
        t = (xq - x0) / dx if dx > 0.0 else 0.5
        if not (0.0 < t < 1.0):
            t = 0.5
        for _ in range(100):
            Ht = ((1 + 2 * t) * (1 - t) ** 2 * x0 + t * (1 - t) ** 2 * d0
                  + t * t * (3 - 2 * t) * x1 + t * t * (t - 1) * d1)
            f = Ht - xq
            if f < 0.0:
                a = t
            else:
                b = t
            if f == 0.0 or b - a <= 4e-16:
                break
            dH = ((6 * t * t - 6 * t) * x0 + (3 * t * t - 4 * t + 1) * d0
                  + (6 * t - 6 * t * t) * x1 + (3 * t * t - 2 * t) * d1)
            tn = t - f / dH if dH != 0.0 else 0.5 * (a + b)
            if not (a < tn < b):
                tn = 0.5 * (a + b)
            if abs(tn - t) <= 2e-16:
                t = tn
                break
            t = tn
        Xs[q] = ((6 * t * t - 6 * t) * x0 + (3 * t * t - 4 * t + 1) * d0
                 + (6 * t - 6 * t * t) * x1 + (3 * t * t - 2 * t) * d1) / h
        Xss[q] = ((12 * t - 6) * x0 + (6 * t - 4) * d0 + (6 - 12 * t) * x1
                  + (6 * t - 2) * d1) / (h * h)
        sig[q] = -1.0 + (i + t) * h


@numba.njit(cache=True)
def mass_speed(X, D, h, k, B, Q, x, v, sig, Xs, Xss):  # pragma: no cover - compiled
    """``v = Psi'(sigma) / X_sigma`` (m/s) at the abscissae ``x`` (m), row by row.

    ``X, D``: (rows, N+1) nodal abscissae and slopes ``X_sigma``; ``h`` the
    sigma spacing; ``Psi' = (Q/2) (1 - sigma^2)^(k-1) / B``.  The same as
    ``_mass.mass_output(..., closure=None, need_psi=False)`` in one call;
    ``sig, Xs, Xss`` are (len(x),) scratch arrays.
    """
    for r in range(X.shape[0]):
        invert_hermite(X[r], D[r], h, x, sig, Xs, Xss)
        for i in range(x.shape[0]):
            w = 1.0 - sig[i] * sig[i]
            if w < 0.0:
                w = 0.0
            if Xs[i] > 0.0:
                a = 0.5 * Q * w ** (k - 1.0) / B / Xs[i]
                v[r, i] = a if a > 0.0 else 0.0
            else:
                v[r, i] = 0.0


@numba.njit(cache=True)
def slopes_nb(X, h, D):  # pragma: no cover - compiled
    """``_mass.slopes`` (fourth-order ``X_sigma``) for a (rows, N+1) array into ``D``."""
    n = X.shape[1]
    for r in range(X.shape[0]):
        x = X[r]
        for j in range(2, n - 2):
            D[r, j] = (x[j - 2] - 8.0 * x[j - 1] + 8.0 * x[j + 1] - x[j + 2]) / 12.0 / h
        D[r, 0] = (-25 * x[0] + 48 * x[1] - 36 * x[2] + 16 * x[3] - 3 * x[4]) / 12.0 / h
        D[r, 1] = (-3 * x[0] - 10 * x[1] + 18 * x[2] - 6 * x[3] + x[4]) / 12.0 / h
        D[r, n - 1] = (25 * x[n - 1] - 48 * x[n - 2] + 36 * x[n - 3] - 16 * x[n - 4]
                       + 3 * x[n - 5]) / 12.0 / h
        D[r, n - 2] = (3 * x[n - 1] + 10 * x[n - 2] - 18 * x[n - 3] + 6 * x[n - 4]
                       - x[n - 5]) / 12.0 / h


@numba.njit(cache=True)
def orifice_plan(zout, level, r0, zs, n_be):  # pragma: no cover - compiled
    """Steps uniform in ``tau = 2 asinh(sqrt(z/zs))`` (see ``_mass.orifice_steps``).

    Returns ``(zsteps, be, out_at)``: step end points (m), backward-Euler flag
    per step (the ``n_be`` sub-steps of the first step) and per step the
    index of the requested height it ends on (-1 if none).
    """
    nz = zout.shape[0]
    counts = np.empty(nz, dtype=np.int64)
    tot = 0
    ta = 0.0
    for i in range(nz):
        tb = 2.0 * math.asinh(math.sqrt(zout[i] / zs))
        m = int(math.ceil((tb - ta) / r0 - 1e-9))
        if m < 1:
            m = 1
        counts[i] = m * level
        tot += m * level
        ta = tb
    nb = n_be if n_be > 1 else 1
    ns = tot + nb - 1
    z = np.empty(ns + 1)
    be = np.zeros(ns, dtype=np.bool_)
    out_at = np.full(ns, -1, dtype=np.int64)
    z[0] = 0.0
    k = 0
    ta = 0.0
    for i in range(nz):
        tb = 2.0 * math.asinh(math.sqrt(zout[i] / zs))
        m = counts[i]
        for j in range(1, m + 1):
            if j == m:
                zz = zout[i]
            else:
                sh = math.sinh(0.5 * (ta + (tb - ta) * j / m))
                zz = zs * sh * sh
            k += 1
            if k == 1:
                for q in range(1, nb):
                    z[q] = zz * q / nb
                k = nb
            z[k] = zz
        out_at[k - 1] = i
        ta = tb
    be[:nb] = True
    return z, be, out_at


@numba.njit(cache=True)
def _ibeta_int(t, k):  # pragma: no cover - compiled
    """``I_t(k, k)`` for an integer ``k`` and ``0 <= t <= 1/2`` (binomial sum, no cancellation)."""
    m = 2 * k - 1
    tot = 0.0
    c = 1.0  # C(m, j), from j = 0
    for j in range(0, m + 1):
        if j >= k:
            tot += c * t ** j * (1.0 - t) ** (m - j)
        c = c * (m - j) / (j + 1)
    return tot


@numba.njit(cache=True)
def mass_fields(X, D, h, k, B, Q, x, bstar, vstar, c, en, psi, v, u,
                sig, Xs, Xss):  # pragma: no cover - compiled
    """``_mass.mass_output`` for ``Phi = c s**en`` and an integer ``k``, row by row.

    ``psi``, ``v``, ``u``: (rows, len(x)) outputs (m^2/s, m/s, m/s);
    ``psi = -+Q/2 +- Q I_t(k, k)`` from the nearer end (``t = (1 -+ sigma)/2``),
    ``v = Psi'/X_sigma``, ``u = b* Phi(v/v*) dv/dx`` (0 where not finite).
    """
    ki = int(k + 0.5)
    for r in range(X.shape[0]):
        invert_hermite(X[r], D[r], h, x, sig, Xs, Xss)
        for i in range(x.shape[0]):
            s = sig[i]
            w = 1.0 - s * s
            if w < 0.0:
                w = 0.0
            gp = 0.5 * Q * w ** (k - 1.0) / B
            if s <= 0.0:
                psi[r, i] = -0.5 * Q + Q * _ibeta_int(0.5 * (1.0 + s), ki)
            else:
                psi[r, i] = 0.5 * Q - Q * _ibeta_int(0.5 * (1.0 - s), ki)
            if Xs[i] > 0.0:
                vv = gp / Xs[i]
                if not vv > 0.0:
                    vv = 0.0
                gpp = 0.5 * Q * (k - 1.0) * w ** (k - 2.0) * (-2.0 * s) / B if w > 0.0 else 0.0
                dv = (gpp * Xs[i] - gp * Xss[i]) / (Xs[i] * Xs[i] * Xs[i])
                sv = vv / vstar
                P = c * sv ** en if sv > 0.0 else (c if en == 0.0 else 0.0)
                uu = bstar * P * dv
                u[r, i] = uu if abs(uu) < math.inf else 0.0
            else:
                vv = 0.0
                u[r, i] = 0.0
            v[r, i] = vv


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
    for sw in range(5):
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
        tdz = th * dz
        dprev = math.inf
        conv = False
        for it in range(maxit):
            for j in range(N):
                y[j] = th * x1[j] + (1.0 - th) * x0[j]
            if not _flux(wv, y, bstar, vstar, c, en, F, A):
                return 1
            for j in range(N):
                fr = F[j] if j < N - 1 else 0.0
                fl = F[j - 1] if j > 0 else 0.0
                ar = A[j] if j < N - 1 else 0.0
                al = A[j - 1] if j > 0 else 0.0
                q = tdz / mass[j]
                lo[j] = -q * al
                up[j] = -q * ar
                di[j] = 1.0 + q * (al + ar)
                rhs[j] = -(x1[j] - x0[j]) - dz * (fr - fl) / mass[j]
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
            for j in range(N - 1):
                if not x1[j + 1] > x1[j]:
                    return 1
            return 0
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
    """One step of ``h`` (m) from ``X`` at height ``zb``: backward Euler (``be_step``) or
    TR-BDF2, with the walls of :func:`_step_walls`; ``x1`` the guess in, the result out.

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
    lo = np.empty(N)
    di = np.empty(N)
    up = np.empty(N)
    rhs = np.empty(N)
    w1 = np.empty(N)
    w2 = np.empty(N)
    w3 = np.empty(N)
    w4 = np.empty(N)
    dl = np.empty(N)
    F = np.empty(N - 1)
    A = np.empty(N - 1)
    y = np.empty(N)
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
                if nsub == 1 and dzprev > 0.0 and dzprev2 > 0.0 and not be[k]:
                    t0 = -(dzprev + dzprev2)
                    t1 = -dzprev
                    l0 = (h - t1) * h / ((t0 - t1) * t0)
                    l1 = (h - t0) * h / ((t1 - t0) * t1)
                    l2 = 1.0 - l0 - l1
                    for j in range(N):
                        x1[j] = l0 * prev2[j] + l1 * prev[j] + l2 * X[j]
                elif nsub == 1 and dzprev > 0.0:
                    r = h / dzprev
                    for j in range(N):
                        x1[j] = X[j] + r * (X[j] - prev[j])
                else:
                    for j in range(N):
                        x1[j] = X[j]
                if x1[0] < -hw:
                    x1[0] = -hw
                if x1[N - 1] > hw:
                    x1[N - 1] = hw
                ok = True
                for j in range(N - 1):
                    if not x1[j + 1] > x1[j]:
                        ok = False
                if not ok:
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
                for j in range(N):
                    prev2[j] = prev[j]
                    prev[j] = X[j]
                    X[j] = x1[j]
                dzprev2 = dzprev if not be[k] else 0.0
                dzprev = h
            if status == 0:
                break
            if nsub >= max_split:
                stats[5] = z0
                stats[6] = dz / nsub
                return out, pins, 1, stats
            for j in range(N):
                X[j] = start[j]
                prev[j] = start[j]
            pin[0] = pin_start[0]
            pin[1] = pin_start[1]
            dzprev = 0.0
            dzprev2 = 0.0
            nsub *= 2
            stats[1] += 1.0
        if nsub > stats[7]:
            stats[7] = nsub
        if out_at[k] >= 0:
            out[out_at[k], :] = X
            pins[out_at[k], 0] = pin[0]
            pins[out_at[k], 1] = pin[1]
    return out, pins, 0, stats
