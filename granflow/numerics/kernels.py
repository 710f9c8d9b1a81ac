"""Numba kernels shared by the PDE backends (model-agnostic).

Small pure functions over arrays, compiled with ``@numba.njit(cache=True)``:
tridiagonal (Thomas) solves, the channel width of a silo or hopper, the
growing step sequence, finite-difference weights on any grid and the
monotone cubic Hermite output of ``psi``, ``v = psi_x`` and ``u``.  This
module imports numba at import time: import it only inside functions.

Compile time (a fresh install compiles every kernel once): the kernels are
element loops over C-contiguous float64 / int64 arrays.  They avoid what
makes numba compile far more than the loop itself: ``np.linalg`` (the
second-derivative weights are in closed form), slice assignment, broadcasting,
``np.full`` / ``np.searchsorted`` / reductions (each brings an error path
with a formatted message: ``str(int)``, unicode concatenation), formatted
messages or ``raise`` with computed text, and builtin ``min`` / ``max`` /
``int`` on scalars (each a separate compile; written as conditionals that
evaluate exactly as the builtins do).

Geometry conventions (PHYSICS.md): the stream function is solved in the
mapped coordinate ``eta = x / Lz(z)`` (dimensionless) on a fixed, possibly
non-uniform grid; silo ``Lz = L``, hopper ``Lz = min(L, W + 2 z cot(theta))``.
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "thomas",
    "thomas2",
    "width",
    "build_steps",
    "deriv_weights",
    "deriv2_weights",
    "postprocess",
]


@numba.njit(cache=True)
def thomas(lo, di, up, rhs, cp, x):  # pragma: no cover - compiled
    """Solve a tridiagonal system (Thomas algorithm, no pivoting).

    ``lo[i] x[i-1] + di[i] x[i] + up[i] x[i+1] = rhs[i]``; ``lo[0]`` and
    ``up[-1]`` are ignored.  ``cp`` is scratch of the same length; the
    solution is written to ``x``.  Safe for diagonally dominant matrices.
    """
    n = di.shape[0]
    beta = di[0]
    cp[0] = up[0] / beta
    x[0] = rhs[0] / beta
    for i in range(1, n):
        beta = di[i] - lo[i] * cp[i - 1]
        cp[i] = up[i] / beta
        x[i] = (rhs[i] - lo[i] * x[i - 1]) / beta
    for i in range(n - 2, -1, -1):
        x[i] -= cp[i] * x[i + 1]


@numba.njit(cache=True)
def thomas2(lo, di, up, rhs, w1, w2, w3, w4, x):  # pragma: no cover
    """Tridiagonal solve by two-sided ("twisted") elimination.

    Same system as :func:`thomas`; eliminates downward from the top and upward
    from the bottom at once (two independent dependency chains, about twice
    the instruction-level parallelism of the one-sided sweep), meets in the
    middle, then back-substitutes outward.  ``w1..w4`` are scratch arrays.
    Safe for diagonally dominant matrices.
    """
    n = di.shape[0]
    if n < 4:
        thomas(lo, di, up, rhs, w1, x)
        return
    p = n // 2
    cp = w1  # top sweep: x_i = dp_i - cp_i x_{i+1}, i < p
    dp = w2
    ap = w3  # bottom sweep: x_i = ep_i - ap_i x_{i-1}, i > p
    ep = w4
    inv = 1.0 / di[0]
    cp[0] = up[0] * inv
    dp[0] = rhs[0] * inv
    inv = 1.0 / di[n - 1]
    ap[n - 1] = lo[n - 1] * inv
    ep[n - 1] = rhs[n - 1] * inv
    nb = n - 1 - p  # rows below p eliminated upward: n-1 .. p+1
    tmax = nb if nb > p else p  # max(p, nb) (no builtin max: one compile fewer)
    for t in range(1, tmax):
        i = t
        if i < p:
            inv = 1.0 / (di[i] - lo[i] * cp[i - 1])
            cp[i] = up[i] * inv
            dp[i] = (rhs[i] - lo[i] * dp[i - 1]) * inv
        k = n - 1 - t
        if k > p:
            inv = 1.0 / (di[k] - up[k] * ap[k + 1])
            ap[k] = lo[k] * inv
            ep[k] = (rhs[k] - up[k] * ep[k + 1]) * inv
    x[p] = ((rhs[p] - lo[p] * dp[p - 1] - up[p] * ep[p + 1])
            / (di[p] - lo[p] * cp[p - 1] - up[p] * ap[p + 1]))
    for t in range(1, tmax + 1):
        i = p - t
        if i >= 0:
            x[i] = dp[i] - cp[i] * x[i + 1]
        k = p + t
        if k <= n - 1:
            x[k] = ep[k] - ap[k] * x[k - 1]


@numba.njit(cache=True)
def _width(z, kind, L, W, cot, zt):
    """Channel width Lz (m) and dLz/dz on the lower side of z."""
    if kind == 0:
        return L, 0.0
    if z < zt:
        return W + 2.0 * z * cot, 2.0 * cot
    return L, 0.0


@numba.njit(cache=True)
def deriv_weights(xn):  # pragma: no cover
    """Five-point (fourth-order) first-derivative weights on any grid.

    Returns ``(w, start)``: the derivative at node j is
    ``sum_k w[j, k] y[start[j] + k]``; stencils are shifted inward at the ends.
    """
    n = xn.shape[0]
    w = np.empty((n, 5))
    start = np.empty(n, dtype=np.int64)
    for j in range(n):
        s0 = 0 if 0 > j - 2 else j - 2  # min(max(j - 2, 0), n - 5)
        if n - 5 < s0:
            s0 = n - 5
        start[j] = s0
        xj = xn[j]
        for k in range(5):
            xk = xn[s0 + k]
            if s0 + k == j:
                acc = 0.0
                for m in range(5):
                    if m != k:
                        acc += 1.0 / (xj - xn[s0 + m])
                w[j, k] = acc
            else:
                num = 1.0
                den = 1.0
                for m in range(5):
                    if m != k:
                        den *= xk - xn[s0 + m]
                        if s0 + m != j:
                            num *= xj - xn[s0 + m]
                w[j, k] = num / den
    return w, start


@numba.njit(cache=True)
def deriv2_weights(xn, start):  # pragma: no cover
    """Five-point second-derivative weights (third order or better).

    On the stencils ``start[j] .. start[j]+4`` of :func:`deriv_weights`: the
    second derivative at node j of the Lagrange interpolant through the five
    stencil nodes, in closed form, ``w2[j, k] = l_k''(x_j)`` with
    ``l_k'' = (2 / prod_{m != k} (x_k - x_m)) sum_{a < b; a, b != k}
    prod_{m != k, a, b} (x - x_m)``.
    """
    n = xn.shape[0]
    w2 = np.empty((n, 5))
    for j in range(n):
        s0 = start[j]
        xj = xn[j]
        for k in range(5):
            xk = xn[s0 + k]
            den = 1.0
            for m in range(5):
                if m != k:
                    den *= xk - xn[s0 + m]
            acc = 0.0
            for a in range(5):
                if a == k:
                    continue
                for c in range(a + 1, 5):
                    if c == k:
                        continue
                    p = 1.0
                    for m in range(5):
                        if m != k and m != a and m != c:
                            p *= xj - xn[s0 + m]
                    acc += p
            w2[j, k] = 2.0 * acc / den
    return w2


@numba.njit(cache=True)
def postprocess(eta, phi, w, start, w2, Lz, dLz, b, Q, xq, psi, v, u):  # pragma: no cover
    """Nodal slopes, monotone Hermite interpolation and u, row by row.

    Parameters
    ----------
    eta : (N,) mapped nodes on [-1/2, 1/2] (full channel)
    phi : (R, N) stream function at the nodes (m^2/s)
    w, start : derivative weights from :func:`deriv_weights`
    w2 : second-derivative weights from :func:`deriv2_weights`
    Lz, dLz : (R,) channel width (m) and its z-derivative per row
    b : (R, N) diffusion length at the nodes (m); u = b psi_xx
    Q : flux (m^2/s)
    xq : (M,) output abscissae (m), sorted
    psi, v, u : (R, M) outputs, NaN outside the walls

    Returns
    -------
    flux : (R,) relative error of the interpolant's integral of v (Simpson on
        the solver grid, exact for its piecewise-quadratic v)
    mind : (R,) most negative psi increment between nodes (m^2/s)
    """
    R = phi.shape[0]
    N = eta.shape[0]
    M = xq.shape[0]
    m = np.empty(N)
    un = np.empty(N)
    du = np.empty(N)
    flux = np.empty(R)
    mind = np.empty(R)
    for r in range(R):
        L = Lz[r]
        pr = phi[r]  # row views: 1-D indexing types and lowers faster
        br = b[r]
        ps = psi[r]
        vr = v[r]
        ur = u[r]
        # slopes d phi / d eta
        for j in range(N):
            acc = 0.0
            for k in range(5):
                acc += w[j, k] * pr[start[j] + k]
            m[j] = acc if acc > 0.0 else 0.0
        # u nodes: b phi_etaeta / L^2 (five-point), walls from tangency
        for j in range(1, N - 1):
            acc = 0.0
            for k in range(5):
                acc += w2[j, k] * pr[start[j] + k]
            un[j] = br[j] / (L * L) * acc
        un[0] = 0.5 * (m[0] / L) * dLz[r]
        un[N - 1] = -0.5 * (m[N - 1] / L) * dLz[r]
        # slopes of u (for its cubic Hermite interpolant)
        for j in range(N):
            acc = 0.0
            for k in range(5):
                acc += w[j, k] * un[start[j] + k]
            du[j] = acc
        # limiter
        md = 0.0
        for j in range(N - 1):
            dp = pr[j + 1] - pr[j]
            if dp < md:
                md = dp
            dl = dp / (eta[j + 1] - eta[j])
            if dl < 0.0:
                dl = 0.0
            if m[j] > 3.0 * dl:
                m[j] = 3.0 * dl
            if m[j + 1] > 3.0 * dl:
                m[j + 1] = 3.0 * dl
        mind[r] = md
        # flux check: Simpson per interval of the derivative of the cubic
        tot = 0.0
        for j in range(N - 1):
            h = eta[j + 1] - eta[j]
            dl = (pr[j + 1] - pr[j]) / h
            dmid = 1.5 * dl - 0.25 * (m[j] + m[j + 1])
            tot += h / 6.0 * (m[j] + 4.0 * dmid + m[j + 1])
        flux[r] = abs(tot - Q) / Q
        # evaluate
        j = 0
        xl = eta[0] * L
        xr = eta[N - 1] * L
        for i in range(M):
            x = xq[i]
            if x < xl or x > xr:
                ps[i] = np.nan
                vr[i] = np.nan
                ur[i] = np.nan
                continue
            e = x / L
            while j < N - 2 and eta[j + 1] <= e:
                j += 1
            h = eta[j + 1] - eta[j]
            t = (e - eta[j]) / h
            if t < 0.0:
                t = 0.0
            if t > 1.0:
                t = 1.0
            p0 = pr[j]
            p1 = pr[j + 1]
            m0 = m[j]
            m1 = m[j + 1]
            t2 = t * t
            t3 = t2 * t
            ps[i] = ((2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + t) * h * m0
                         + (-2 * t3 + 3 * t2) * p1 + (t3 - t2) * h * m1)
            dl = (p1 - p0) / h
            d = 6 * t * (1 - t) * dl + (1 - 4 * t + 3 * t2) * m0 + (3 * t2 - 2 * t) * m1
            vr[i] = (d if d > 0.0 else 0.0) / L
            ur[i] = ((2 * t3 - 3 * t2 + 1) * un[j] + (t3 - 2 * t2 + t) * h * du[j]
                       + (-2 * t3 + 3 * t2) * un[j + 1] + (t3 - t2) * h * du[j + 1])
            if x == xl:
                ps[i] = pr[0]
            elif x == xr:
                ps[i] = pr[N - 1]
    return flux, mind


@numba.njit(cache=True)
def _sig(z, zs, kappa, kind, W, cot, L):
    s = math.log1p(z / zs)
    if kind == 1 and kappa > 0.0:
        lz = W + 2.0 * z * cot
        s += kappa * math.log((lz if lz < L else L) / W)  # min(L, lz)
    return s


@numba.njit(cache=True)
def _dsig(z, zs, kappa, kind, W, cot, L, funnel):
    d = 1.0 / (zs + z)
    if kind == 1 and kappa > 0.0 and funnel:
        d += kappa * 2.0 * cot / (W + 2.0 * z * cot)
    return d


@numba.njit(cache=True)
def build_steps(brk, level, r0, zs, kappa, kind, W, cot, L, zt, n_be):  # pragma: no cover
    """Step end points uniform in ``sigma(z) = ln(1+z/zs) + kappa ln(Lz/W)``.

    ``brk``: sorted break points (m) starting at 0 (requested heights and the
    kink).  Segment i gets ``ceil(dsigma_i / r0) * level`` steps; the first
    step is split into ``n_be`` equal sub-steps.  sigma is inverted by
    safeguarded Newton iteration (sigma is increasing and concave on each
    segment).  Returns (zsteps, is_output_end) arrays.
    """
    nb = brk.shape[0]
    counts = np.empty(nb - 1, dtype=np.int64)
    tot = 0
    for i in range(nb - 1):
        ds = (_sig(brk[i + 1], zs, kappa, kind, W, cot, L)
              - _sig(brk[i], zs, kappa, kind, W, cot, L))
        m = math.ceil(ds / r0 - 1e-9)  # an int64
        if m < 1:
            m = 1
        counts[i] = m * level
        tot += m * level
    zsteps = np.empty(tot + n_be)
    isend = np.empty(tot + n_be, dtype=np.bool_)
    for q in range(tot + n_be):
        isend[q] = False
    k = 0
    zsteps[0] = 0.0
    for i in range(nb - 1):
        za = brk[i]
        zb = brk[i + 1]
        sa = _sig(za, zs, kappa, kind, W, cot, L)
        sb = _sig(zb, zs, kappa, kind, W, cot, L)
        funnel = kind == 1 and za < zt
        m = counts[i]
        zprev = za
        for j in range(1, m + 1):
            if j == m:
                zz = zb
            else:
                target = sa + (sb - sa) * j / m
                lo = zprev
                hi = zb
                zz = hi
                for _ in range(60):
                    f = _sig(zz, zs, kappa, kind, W, cot, L) - target
                    if f > 0.0:
                        hi = zz
                    else:
                        lo = zz
                    if abs(f) < 1e-14 * (1.0 + abs(target)):
                        break
                    zn = zz - f / _dsig(zz, zs, kappa, kind, W, cot, L, funnel)
                    if not (lo < zn < hi):
                        zn = 0.5 * (lo + hi)
                    zz = zn
            k += 1
            if k == 1:
                # Rannacher sub-steps
                for q in range(1, n_be):
                    zsteps[q] = zz * q / n_be
                k = n_be
            zsteps[k] = zz
            zprev = zz
        isend[k] = True
    return zsteps, isend


width = _width


@numba.njit(cache=True)
def step_plan(zout, level, r0, zs, kappa, kind, W, cot, L, zt, n_be,
              kink_be=0):  # pragma: no cover
    """:func:`build_steps` from the requested heights, plus the step flags.

    ``zout``: sorted unique positive heights (m).  The kink ``zt`` of a
    hopper (``kind == 1``) below the top height is added as a break point.
    With ``kink_be > 0`` the first step above the kink is also split into
    ``kink_be`` backward-Euler sub-steps (a second Rannacher start: the wall's
    corner at the kink is a new non-smooth datum that Crank-Nicolson's large
    steps would otherwise not damp).  Returns ``(zsteps, be, out_at)``: step
    end points (m), backward-Euler flag per step (the first ``n_be``, and the
    kink's sub-steps), and per step the index of the requested height it
    ends on (-1 if none).
    """
    nz = zout.shape[0]
    add = kind == 1 and 0.0 < zt < zout[nz - 1]
    if add:
        for i in range(nz):
            if zout[i] == zt:
                add = False
    brk = np.empty(nz + 1 + (1 if add else 0))
    brk[0] = 0.0
    k = 1
    for i in range(nz):
        if add and zt < zout[i]:
            brk[k] = zt
            k += 1
            add = False
        brk[k] = zout[i]
        k += 1
    zsteps, _ = build_steps(brk, level, r0, zs, kappa, kind, W, cot, L, zt, n_be)
    ns = zsteps.shape[0] - 1
    kk = -1  # index of the step starting at the kink
    if kind == 1 and kink_be > 1 and zt < zout[nz - 1]:
        for j in range(n_be, ns):
            if zsteps[j] == zt:
                kk = j
                break
    if kk >= 0:
        za = zsteps[kk]
        zb = zsteps[kk + 1]
        zn = np.empty(ns + kink_be)
        for q in range(kk + 1):
            zn[q] = zsteps[q]
        for q in range(1, kink_be):
            zn[kk + q] = za + (zb - za) * q / kink_be
        for q in range(kk + 1, ns + 1):
            zn[q + kink_be - 1] = zsteps[q]
        zsteps = zn
        ns = zsteps.shape[0] - 1
    # element loops throughout (no slice assignment, np.full or searchsorted:
    # each pulls a formatted-message error path into the compile)
    be = np.empty(ns, dtype=np.bool_)
    out_at = np.empty(ns, dtype=np.int64)
    for q in range(ns):
        be[q] = q < n_be or (kk >= 0 and kk <= q < kk + kink_be)
        out_at[q] = -1
    # searchsorted(zsteps, zout) - 1: the step ending at or just below zout[i]
    q = 0
    for i in range(nz):
        while q < ns and zsteps[q + 1] < zout[i]:
            q += 1
        out_at[q] = i
    return zsteps, be, out_at


@numba.njit(cache=True)
def row_widths(z, kind, L, W, cot, zt):  # pragma: no cover
    """``(Lz, dLz)`` at heights z (m).

    As ``Geometry.width`` and ``Geometry.dwidth`` (the funnel side,
    ``dLz = 2 cot``, at ``z = zt``).
    """
    n = z.shape[0]
    Lz = np.empty(n)
    dLz = np.empty(n)
    for i in range(n):
        if kind == 0:
            Lz[i] = L
            dLz[i] = 0.0
        else:
            lz = W + 2.0 * z[i] * cot
            Lz[i] = lz if lz < L else L  # min(L, lz)
            dLz[i] = 2.0 * cot if z[i] <= zt else 0.0
    return Lz, dLz


@numba.njit(cache=True)
def rel_diff(a, b):  # pragma: no cover
    """Max over rows of ``max|a - b| / max|b|``, NaNs ignored.

    Rows where every difference is NaN, or where ``b`` is zero, are skipped;
    0.0 if no row counts.  ``a, b``: (rows, n) arrays.
    """
    worst = 0.0
    for r in range(a.shape[0]):
        d = -1.0
        s = 0.0
        for i in range(a.shape[1]):
            x = abs(a[r, i] - b[r, i])
            if x == x and x > d:
                d = x
            y = abs(b[r, i])
            if y == y and y > s:
                s = y
        if d >= 0.0 and s > 0.0 and d / s > worst:
            worst = d / s
    return worst


@numba.njit(cache=True)
def monotone_rows(psi, Q):  # pragma: no cover
    """Running maximum along each row, clipped to ``[-Q/2, Q/2]``.

    NaNs are skipped and kept; returns a new array.
    """
    out = psi.copy()
    for r in range(out.shape[0]):
        run = -math.inf
        for i in range(out.shape[1]):
            a = out[r, i]
            if a != a:
                continue
            if a > run:
                run = a
            c = -0.5 * Q if -0.5 * Q > run else run  # min(max(run, -Q/2), Q/2)
            out[r, i] = 0.5 * Q if 0.5 * Q < c else c
    return out


@numba.njit(cache=True)
def wall_values(x, xl, xr, psi, Q):  # pragma: no cover
    """Set psi to exactly -Q/2 (Q/2) where x equals the row's left (right) wall."""
    for r in range(psi.shape[0]):
        for i in range(x.shape[0]):
            if x[i] == xl[r]:
                psi[r, i] = -0.5 * Q
            elif x[i] == xr[r]:
                psi[r, i] = 0.5 * Q


@numba.njit(cache=True)
def distinct_positive(z):  # pragma: no cover
    """True if the sorted heights z are all > 0 and strictly increasing."""
    if z.shape[0] == 0 or not z[0] > 0.0:
        return False
    for i in range(1, z.shape[0]):
        if not z[i] > z[i - 1]:
            return False
    return True
