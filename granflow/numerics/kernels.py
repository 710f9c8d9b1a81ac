"""Numba kernels shared by the PDE backends (model-agnostic).

Small pure functions over arrays, compiled with ``@numba.njit(cache=True)``:
tridiagonal (Thomas) solves, the channel width of a silo or hopper, the
growing step sequence, finite-difference weights on any grid and the
monotone cubic Hermite output of ``psi``, ``v = psi_x`` and ``u``.  This
module imports numba at import time: import it only inside functions.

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
    for t in range(1, max(p, nb)):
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
    for t in range(1, max(p, nb) + 1):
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
        s0 = min(max(j - 2, 0), n - 5)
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

    On the stencils ``start[j] .. start[j]+4`` of :func:`deriv_weights`.
    """
    n = xn.shape[0]
    w2 = np.empty((n, 5))
    A = np.empty((5, 5))
    rhs = np.zeros(5)
    for j in range(n):
        s0 = start[j]
        hs = abs(xn[min(j + 1, n - 1)] - xn[max(j - 1, 0)])
        for k in range(5):
            t = (xn[s0 + k] - xn[j]) / hs
            p = 1.0
            for q in range(5):
                A[q, k] = p
                p *= t
        rhs[:] = 0.0
        rhs[2] = 2.0 / (hs * hs)
        w2[j, :] = np.linalg.solve(A, rhs)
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
    flux = np.zeros(R)
    mind = np.zeros(R)
    for r in range(R):
        L = Lz[r]
        # slopes d phi / d eta
        for j in range(N):
            acc = 0.0
            for k in range(5):
                acc += w[j, k] * phi[r, start[j] + k]
            m[j] = acc if acc > 0.0 else 0.0
        # u nodes: b phi_etaeta / L^2 (five-point), walls from tangency
        for j in range(1, N - 1):
            acc = 0.0
            for k in range(5):
                acc += w2[j, k] * phi[r, start[j] + k]
            un[j] = b[r, j] / (L * L) * acc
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
            dp = phi[r, j + 1] - phi[r, j]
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
            dl = (phi[r, j + 1] - phi[r, j]) / h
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
                psi[r, i] = np.nan
                v[r, i] = np.nan
                u[r, i] = np.nan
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
            p0 = phi[r, j]
            p1 = phi[r, j + 1]
            m0 = m[j]
            m1 = m[j + 1]
            t2 = t * t
            t3 = t2 * t
            psi[r, i] = ((2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + t) * h * m0
                         + (-2 * t3 + 3 * t2) * p1 + (t3 - t2) * h * m1)
            dl = (p1 - p0) / h
            d = 6 * t * (1 - t) * dl + (1 - 4 * t + 3 * t2) * m0 + (3 * t2 - 2 * t) * m1
            v[r, i] = (d if d > 0.0 else 0.0) / L
            u[r, i] = ((2 * t3 - 3 * t2 + 1) * un[j] + (t3 - 2 * t2 + t) * h * du[j]
                       + (-2 * t3 + 3 * t2) * un[j + 1] + (t3 - t2) * h * du[j + 1])
            if x == xl:
                psi[r, i] = phi[r, 0]
            elif x == xr:
                psi[r, i] = phi[r, N - 1]
    return flux, mind


@numba.njit(cache=True)
def _sig(z, zs, kappa, kind, W, cot, L):
    s = math.log1p(z / zs)
    if kind == 1 and kappa > 0.0:
        s += kappa * math.log(min(L, W + 2.0 * z * cot) / W)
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
        m = int(math.ceil(ds / r0 - 1e-9))
        if m < 1:
            m = 1
        counts[i] = m * level
        tot += m * level
    zsteps = np.empty(tot + n_be)
    isend = np.zeros(tot + n_be, dtype=np.bool_)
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
        zn[:kk + 1] = zsteps[:kk + 1]
        for q in range(1, kink_be):
            zn[kk + q] = za + (zb - za) * q / kink_be
        zn[kk + kink_be:] = zsteps[kk + 1:]
        zsteps = zn
        ns = zsteps.shape[0] - 1
    be = np.zeros(ns, dtype=np.bool_)
    be[:n_be] = True
    if kk >= 0:
        be[kk:kk + kink_be] = True
    out_at = np.full(ns, -1, dtype=np.int64)
    idx = np.searchsorted(zsteps, zout)
    for i in range(nz):
        out_at[idx[i] - 1] = i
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
            Lz[i] = min(L, W + 2.0 * z[i] * cot)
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
            out[r, i] = min(max(run, -0.5 * Q), 0.5 * Q)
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
