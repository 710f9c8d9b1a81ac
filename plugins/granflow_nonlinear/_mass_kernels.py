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

:func:`granflow_nonlinear._mass_walls_kernels.march_mass_walls` is the same
march with walls that hold the ends (a hopper's, ``-+ min(L, W + 2 z cot)/2``),
built on this module's fluxes (:func:`assemble`), predictor (:func:`predict`)
and work arrays (:func:`workspace`).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granflow.numerics.kernels import thomas2
from granflow_nonlinear._kernels import accept, newton_stop, newton_update, restart, split

__all__ = ["march_mass"]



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
def assemble(wv, mass, x0, x1, dz, th, bstar, vstar, c, en, lo, di, up, rhs, F, A,
             y):  # pragma: no cover - compiled
    """The Newton system ``(lo, di, up) dl = rhs`` of a theta-step at the guess ``x1``.

    ``y`` the theta-average of ``x0`` and ``x1``; ``F``, ``A`` as for
    :func:`_flux`, zero outer flux at both ends.  False if a cell folds (dX <= 0).
    """
    N = x0.shape[0]
    tdz = th * dz
    for j in range(N):
        y[j] = th * x1[j] + (1.0 - th) * x0[j]
    if not _flux(wv, y, bstar, vstar, c, en, F, A):
        return False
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
    return True


@numba.njit(cache=True)
def _step(wv, mass, x0, x1, dz, th, bstar, vstar, c, en, epsX, maxit,
          lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y, stats):  # pragma: no cover
    """One theta-step by Newton; ``x1`` holds the guess.  0 ok, 1 failure."""
    dprev = math.inf
    for it in range(maxit):
        if not assemble(wv, mass, x0, x1, dz, th, bstar, vstar, c, en, lo, di, up, rhs, F, A,
                        y):
            return 1
        thomas2(lo, di, up, rhs, w1, w2, w3, w4, dl)
        dmax = newton_update(dl, x1, 0)
        if dmax < 0.0:
            return 1
        stats[0] += 1.0
        if newton_stop(it, dmax, dprev, epsX, stats):
            break
        dprev = dmax
    else:
        return 1
    if not increasing(x1):
        return 1
    return 0


@numba.njit(cache=True)
def increasing(x):  # pragma: no cover - compiled
    """True if ``x`` is strictly increasing."""
    for j in range(x.shape[0] - 1):
        if not x[j + 1] > x[j]:
            return False
    return True


@numba.njit(cache=True)
def workspace(N):  # pragma: no cover - compiled
    """Scratch arrays of a march over ``N`` nodes.

    ``(lo, di, up, rhs, w1, w2, w3, w4, dl)`` of length N (the tridiagonal
    system, the Thomas work arrays and the update), ``(F, A)`` of N - 1 (the
    cells) and ``y`` of N (the theta-average).
    """
    return (np.empty(N), np.empty(N), np.empty(N), np.empty(N), np.empty(N), np.empty(N),
            np.empty(N), np.empty(N), np.empty(N), np.empty(N - 1), np.empty(N - 1),
            np.empty(N))


@numba.njit(cache=True)
def predict(x1, X, prev, prev2, h, dzprev, dzprev2, be_k):  # pragma: no cover - compiled
    """Newton's start ``x1`` for a step of ``h`` from ``X`` (``prev``, ``prev2`` before it).

    After two midpoint steps (``dzprev``, ``dzprev2`` > 0, not a backward-Euler
    step) the quadratic extrapolation through the last three states (as in the
    grid-in-x march); after one the linear one; else ``X``.
    """
    N = X.shape[0]
    if dzprev > 0.0 and dzprev2 > 0.0 and not be_k:
        t0 = -(dzprev + dzprev2)
        t1 = -dzprev
        l0 = (h - t1) * h / ((t0 - t1) * t0)
        l1 = (h - t0) * h / ((t1 - t0) * t1)
        l2 = 1.0 - l0 - l1
        for j in range(N):
            x1[j] = l0 * prev2[j] + l1 * prev[j] + l2 * X[j]
    elif dzprev > 0.0:
        r = h / dzprev
        for j in range(N):
            x1[j] = X[j] + r * (X[j] - prev[j])
    else:
        for j in range(N):
            x1[j] = X[j]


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
    lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y = workspace(N)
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
            for _q in range(nsub):
                h = dz / nsub
                if nsub == 1:
                    predict(x1, X, prev, prev2, h, dzprev, dzprev2, be[k])
                    if not increasing(x1):
                        for j in range(N):
                            x1[j] = X[j]
                else:
                    for j in range(N):
                        x1[j] = X[j]
                status = _step(wv, mass, X, x1, h, th, bstar, vstar, c, en, epsX, maxit,
                               lo, di, up, rhs, w1, w2, w3, w4, dl, F, A, y, stats)
                if status != 0:
                    break
                accept(prev2, prev, X, x1)
                # a backward-Euler step does not continue a midpoint trajectory
                dzprev2 = dzprev if not be[k] else 0.0
                dzprev = h
            if status == 0:
                break
            nsub = split(status, nsub, max_split, stats, z0, dz)
            if nsub == 0:
                return out, 1, stats
            restart(X, prev, start)
            dzprev = 0.0
            dzprev2 = 0.0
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
