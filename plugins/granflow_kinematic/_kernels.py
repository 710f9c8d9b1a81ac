"""Numba kernels for the Kinematic Model backend.

Small pure functions over arrays, compiled with ``@numba.njit(cache=True)``.
This is the only module of the backend that imports numba at import time;
``solver`` and ``_pde`` import it lazily.  The model-agnostic kernels
(Thomas solves, the step builder, derivative weights, the monotone Hermite
output) live in the core's ``granflow.numerics.kernels`` and are
re-exported here.

Geometry conventions (see PHYSICS.md): the PDE is solved for the stream
function in a mapped coordinate ``eta = x / Lz(z)`` (m/m, dimensionless) on a
fixed, possibly non-uniform grid, with Dirichlet values at both ends.  For a
silo ``Lz = L``; for a hopper ``Lz = min(L, W + 2 z cot(theta))``.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granflow.numerics.kernels import (  # noqa: F401  (re-exported)
    _width,
    build_steps,
    deriv2_weights,
    deriv_weights,
    distinct_positive,
    postprocess,
    row_widths,
    step_plan,
    thomas,
    thomas2,
)

__all__ = [
    "thomas",
    "thomas2",
    "march",
    "build_steps",
    "cosine_series",
    "box_point",
    "image_sum",
    "deriv_weights",
    "deriv2_weights",
    "postprocess",
]


@numba.njit(cache=True)
def march(eta, phi0, zsteps, be, out_at, n_out, kind, b, L, W, cot, zt):  # pragma: no cover
    """March ``phi_z = (b/Lz^2) phi_etaeta + eta (Lz'/Lz) phi_eta`` in z.

    Parameters
    ----------
    eta : (n+1,) float array
        Fixed grid of the mapped coordinate ``eta = x/Lz`` (dimensionless).
    phi0 : (n+1,) float array
        Stream function at z = 0 (m^2/s); its end values are the Dirichlet
        values kept for all z.
    zsteps : (K+1,) float array
        Step end points (m), ``zsteps[0] = 0``; a kink of Lz must be one of them.
    be : (K,) bool array
        True: backward Euler for that step (Rannacher start-up); else
        Crank-Nicolson with the operator at the step midpoint.
    out_at : (K,) int array
        Output row written after step k, or -1.
    n_out : int
        Number of output rows.
    kind : int
        0 silo (Lz = L), 1 hopper.
    b, L, W, cot, zt : float
        Diffusion length (m), silo width (m), orifice width (m),
        1/tan(theta), kink height (m).

    Returns
    -------
    (n_out, n+1) float array of phi at the requested steps.
    """
    n = eta.shape[0] - 1
    m = n - 1
    out = np.empty((n_out, n + 1))
    # finite-difference weights (non-uniform grid), interior nodes 1..n-1
    a2 = np.empty(m)
    b2 = np.empty(m)
    c2 = np.empty(m)
    a1 = np.empty(m)
    b1 = np.empty(m)
    c1 = np.empty(m)
    for j in range(1, n):
        hm = eta[j] - eta[j - 1]
        hp = eta[j + 1] - eta[j]
        s = hm + hp
        a2[j - 1] = 2.0 / (hm * s)
        c2[j - 1] = 2.0 / (hp * s)
        b2[j - 1] = -a2[j - 1] - c2[j - 1]
        a1[j - 1] = -hp / (hm * s)
        c1[j - 1] = hm / (hp * s)
        b1[j - 1] = (hp - hm) / (hp * hm)
    phi = phi0.copy()
    lo = np.empty(m)
    di = np.empty(m)
    up = np.empty(m)
    rhs = np.empty(m)
    cp = np.empty(m)
    w2 = np.empty(m)
    w3 = np.empty(m)
    w4 = np.empty(m)
    sol = np.empty(m)
    K = zsteps.shape[0] - 1
    left = phi0[0]
    right = phi0[n]
    for k in range(K):
        z0 = zsteps[k]
        z1 = zsteps[k + 1]
        dz = z1 - z0
        if be[k]:
            ze = z1
            th = 1.0
        else:
            ze = 0.5 * (z0 + z1)
            th = 0.5
        # steps never straddle the kink: the side is that of the midpoint
        Lz, dLz = _width(0.5 * (z0 + z1), kind, L, W, cot, zt)
        if dLz != 0.0:
            Lz = W + ze * dLz
        D = b / (Lz * Lz)
        G = dLz / Lz
        for j in range(m):
            e = eta[j + 1]
            al = D * a2[j] + e * G * a1[j]
            ad = D * b2[j] + e * G * b1[j]
            au = D * c2[j] + e * G * c1[j]
            lo[j] = -th * dz * al
            di[j] = 1.0 - th * dz * ad
            up[j] = -th * dz * au
            if be[k]:
                r = phi[j + 1]
            else:
                r = phi[j + 1] + (1.0 - th) * dz * (al * phi[j] + ad * phi[j + 1]
                                                    + au * phi[j + 2])
            if j == 0:
                r -= lo[j] * left
            if j == m - 1:
                r -= up[j] * right
            rhs[j] = r
        thomas2(lo, di, up, rhs, cp, w2, w3, w4, sol)
        for j in range(m):
            phi[j + 1] = sol[j]
        r = out_at[k]
        if r >= 0:
            for j in range(n + 1):
                out[r, j] = phi[j]
    return out


@numba.njit(cache=True)
def cosine_series(s, L, Q, av, ap, au, psi, v, u):  # pragma: no cover
    """Evaluate the Neumann cosine series at several heights.

    Row r: ``v = Q/L + sum_n av[r, n] cos(k_n s)``,
    ``psi = -Q/2 + Q s/L + sum_n ap[r, n] sin(k_n s)``,
    ``u = sum_n au[r, n] sin(k_n s)``, with ``s = x + L/2`` (m),
    ``k_n = (n+1) pi / L`` (1/m); the caller folds coefficients, decay
    factors and the k_n factors into ``av, ap, au``.  ``psi, v, u`` are
    (rows, len(s)) outputs.  Angle-addition recurrence: one cos/sin per
    abscissa.
    """
    N = av.shape[1]
    R = av.shape[0]
    M = s.shape[0]
    c1 = np.empty(M)
    s1 = np.empty(M)
    cn = np.empty(M)
    sn = np.empty(M)
    for i in range(M):
        th = math.pi * s[i] / L
        c1[i] = math.cos(th)
        s1[i] = math.sin(th)
        cn[i] = 1.0
        sn[i] = 0.0
    for r in range(R):
        for i in range(M):
            v[r, i] = Q / L
            psi[r, i] = -0.5 * Q + Q * s[i] / L
            u[r, i] = 0.0
    for n in range(N):
        for i in range(M):
            c = cn[i] * c1[i] - sn[i] * s1[i]
            sn[i] = sn[i] * c1[i] + cn[i] * s1[i]
            cn[i] = c
        for r in range(R):
            a_v = av[r, n]
            a_p = ap[r, n]
            a_u = au[r, n]
            if a_v == 0.0 and a_p == 0.0 and a_u == 0.0:
                continue
            for i in range(M):
                v[r, i] += a_v * cn[i]
                psi[r, i] += a_p * sn[i]
                u[r, i] += a_u * sn[i]


_GL_X = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563,
                  0.8611363115940526])
_GL_W = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461,
                  0.3478548451374538])


@numba.njit(cache=True)
def _Fint(t):
    """Antiderivative of erfc(-t)/2: F(t) = (t erfc(-t) + exp(-t^2)/sqrt(pi))/2."""
    return 0.5 * (t * math.erfc(-t) + math.exp(-t * t) / math.sqrt(math.pi))


@numba.njit(cache=True)
def box_point(yy, lo, hi, sd):  # pragma: no cover
    """Free box source of unit flux on [lo, hi] (m) seen at yy (m).

    Returns ``(P, v, dv)``: the flux fraction left of yy, v (1/m) and dv/dy
    (1/m^2) at spread ``sd = sqrt(4 b z)``.  Narrow boxes (width < 0.02 sd,
    including a point) use a 4-point Gauss-Legendre average of the point
    source over the box (no cancellation, exact point limit); wide boxes the
    closed form, evaluated on the side where it does not cancel.
    """
    rs = 1.0 / math.sqrt(math.pi)
    w = hi - lo
    if w < 0.02 * sd:
        P = 0.0
        vv = 0.0
        dv = 0.0
        for k in range(4):
            xk = 0.5 * (lo + hi) + 0.5 * w * _GL_X[k]
            t = (yy - xk) / sd
            g = math.exp(-t * t)
            P += 0.5 * _GL_W[k] * 0.5 * math.erfc(-t)
            vv += 0.5 * _GL_W[k] * rs * g / sd
            dv += 0.5 * _GL_W[k] * (-2.0 * t * rs * g / (sd * sd))
        return P, vv, dv
    a = (yy - hi) / sd
    c = (yy - lo) / sd
    if a + c < 0.0:
        P = sd * (_Fint(c) - _Fint(a)) / w
        vv = 0.5 * (math.erfc(-c) - math.erfc(-a)) / w
    else:
        P = 1.0 - sd * (_Fint(-a) - _Fint(-c)) / w
        vv = 0.5 * (math.erfc(a) - math.erfc(c)) / w
    dv = rs * (math.exp(-c * c) - math.exp(-a * a)) / (w * sd)
    return P, vv, dv


@numba.njit(cache=True)
def image_sum(y, lo_edges, hi_edges, Q, W, sd, b, psi, v, u):  # pragma: no cover
    """Sum of erf boxes (orifice and its mirror images) at one height.

    Each source ``i`` is a box ``[lo_edges[i], hi_edges[i]]`` (m) carrying
    flux ``Q`` (see :func:`box_point`; a point source if W = 0).  ``sd =
    sqrt(4 b z)`` (m).  ``psi`` is accumulated as ``sum Q (P_i(y) - 1/2)``
    where ``P_i`` is the fraction of the box's flux left of y, so that the
    free solution alone runs from -Q/2 to +Q/2.
    """
    nsrc = lo_edges.shape[0]
    for i in range(y.shape[0]):
        sp = 0.0
        sv = 0.0
        su = 0.0
        for j in range(nsrc):
            P, vv, dv = box_point(y[i], lo_edges[j], hi_edges[j], sd)
            sp += P - 0.5
            sv += vv
            su += dv
        psi[i] = Q * sp
        v[i] = Q * sv
        u[i] = b * Q * su




# ------------------------------------------------------------ whole silo rows
@numba.njit(cache=True)
def cosine_tail_nb(N, a, L, W):  # pragma: no cover
    """Compiled twin of ``_series._cosine_tail_rel``: the tail relative to Q/L.

    ``a = b (pi/L)^2 z``; ``a = inf`` is the plug-flow limit (tail 0).
    """
    if not a > 0:
        return math.inf
    if math.isinf(a):
        return 0.0
    fac = 1.0
    if W != 0:
        f = 2.0 * L / (math.pi * W * (N + 1))
        if f < 1.0:
            fac = f  # min(1, f)
    tail = math.erfc(N * math.sqrt(a)) if N > 0 else 1.0
    return 2.0 * fac * 0.5 * math.sqrt(math.pi / a) * tail


@numba.njit(cache=True)
def cosine_terms_nb(eps, z, L, b, W, n_max):  # pragma: no cover
    """Compiled twin of ``_series._cosine_terms_rel``: ``(N, tail relative to Q/L)``.

    Free of Q (the problem is linear in it); every loop is bounded by ``n_max``.
    """
    k = math.pi / L
    a = b * k * k * z
    if not a > 0:
        return n_max, math.inf
    sa = math.sqrt(a)
    pref = math.sqrt(math.pi / a)
    # int(min(sqrt(max(log(max(pref / eps, 1)), 0)) / sa, n_max)), written out as
    # the builtins evaluate it (no builtin min, max or int: fewer compiles)
    r = pref / eps
    lg = math.log(1.0 if 1.0 > r else r)
    nf = math.sqrt(0.0 if 0.0 > lg else lg) / sa
    N = n_max if n_max < nf else math.floor(nf)  # nf >= 0: floor is int()
    t = cosine_tail_nb(N, a, L, W)
    if t <= eps:
        while N > 0:
            t2 = cosine_tail_nb(N - 1, a, L, W)
            if t2 > eps:
                break
            N -= 1
            t = t2
        return N, t
    step = 1
    while t > eps and N < n_max:
        N = N + step if N + step < n_max else n_max
        step *= 2
        t = cosine_tail_nb(N, a, L, W)
    lo = N - step // 2
    hi = N
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if cosine_tail_nb(mid, a, L, W) <= eps:
            hi = mid
        else:
            lo = mid
    return hi, cosine_tail_nb(hi, a, L, W)


@numba.njit(cache=True)
def image_count_nb(eps, z, L, b, max_images):  # pragma: no cover
    """Compiled twin of ``_series.image_count`` (bounded: at most ``max_images`` steps).

    The start is compared as a float before it becomes an integer, so a huge
    or infinite spread ``sqrt(4 b z)`` returns ``max_images + 1`` at once
    instead of overflowing int64.
    """
    sd = math.sqrt(4.0 * b * z)
    start = 5.8 * sd / (2.0 * L)
    if not start <= max_images + 2:
        return max_images + 1
    M = math.floor(start) - 1
    if M < 0:
        M = 0
    rs = 1.0 / math.sqrt(math.pi)
    while M <= max_images:
        if M > 0:
            if sd == 0.0:
                return M
            r = 2.0 * M * L / sd
            vt = 8.0 * L * rs / sd * math.exp(-r * r)  # relative to Q/L
            if vt <= eps and 4.0 * math.erfc(r) <= 1e-16:
                return M
        M += 1
    return max_images + 1


@numba.njit(cache=True)
def silo_rows(x, z, Q, b, L, W, xc, eps, n_max, max_images, psi, v, u, form, terms,
              bound):  # pragma: no cover
    """The exact silo solution at every height ``z > 0`` in one compiled call.

    Per row, the cheaper of the Neumann cosine series and the mirror-image erf
    sum, each truncated by its rigorous tail bound below ``eps Q/L`` (the same
    choices as ``_series.silo_exact``).  Fills ``psi, v, u`` (rows, len(x))
    and per row ``form`` (1 cosine, 2 images; rows with z = 0 are left to the
    caller with form 0, as are rows whose spread ``4 b z`` underflows to 0),
    ``terms`` and ``bound`` (relative to Q/L).  The term counts are chosen
    relative to Q/L and bounded (``n_max``, ``max_images``), so no value of
    ``b`` or ``Q`` can make the call loop for ever; ``b z`` beyond the float
    range is the exact plug-flow limit (no cosine term left).
    """
    nx = x.shape[0]
    s = np.empty(nx)
    for i in range(nx):
        s[i] = x[i] + 0.5 * L
    rsq = 1.0 / math.sqrt(math.pi)
    sc = xc + 0.5 * L
    for r in range(z.shape[0]):
        zr = z[r]
        if zr == 0.0 or 4.0 * b * zr == 0.0:  # no spread (b z underflows): the orifice data
            form[r] = 0
            terms[r] = 0
            bound[r] = 0.0
            continue
        N, tail = cosine_terms_nb(eps, zr, L, b, W, n_max)
        M = image_count_nb(eps, zr, L, b, max_images)
        sd = math.sqrt(4.0 * b * zr)
        if 4 * (2 * M + 1) * 10 < N:
            ns = 2 * M + 1
            lo = np.empty(2 * ns)
            hi = np.empty(2 * ns)
            for j in range(ns):
                m = (j - M) * 2.0 * L
                lo[j] = sc - 0.5 * W + m
                hi[j] = sc + 0.5 * W + m
                lo[ns + j] = -(sc + 0.5 * W) + m
                hi[ns + j] = -(sc - 0.5 * W) + m
            image_sum(s, lo, hi, Q, W, sd, b, psi[r], v[r], u[r])
            for i in range(nx):
                psi[r, i] -= 0.5 * Q
            rr = 2 * M * L / sd
            form[r] = 2
            terms[r] = M
            bound[r] = 8.0 * L * rsq / sd * math.exp(-rr * rr)
            continue
        av = np.empty((1, N))
        ap = np.empty((1, N))
        au = np.empty((1, N))
        for n in range(N):
            k = (n + 1) * (math.pi / L)
            h = 0.5 * W * k
            sinc = 1.0 if W == 0 else math.sin(h) / h
            av[0, n] = 2.0 * Q / L * math.cos(k * sc) * sinc * math.exp(-b * (k * k) * zr)
            ap[0, n] = av[0, n] / k
            au[0, n] = -b * av[0, n] * k
        cosine_series(s, L, Q, av, ap, au, psi[r:r + 1], v[r:r + 1], u[r:r + 1])
        form[r] = 1
        terms[r] = N
        bound[r] = tail


@numba.njit(cache=True)
def level_run(zreq, level, r0, zs, kappa, n_be, eta, phi0, kind, b, L, W, cot, zt,
              symmetric, eta_f, w, start, w2, Q, xq, psi, v, u):  # pragma: no cover
    """One whole resolution level for distinct positive heights ``zreq`` (m).

    :func:`step_plan` (Rannacher sub-steps at the start and above a hopper's
    kink), :func:`march` to every requested height, the row widths and
    :func:`postprocess` (constant ``b``) in one call.  ``symmetric``: ``eta``
    is the half channel [0, 1/2] and psi is odd, so the full-channel nodes
    ``eta_f`` get the mirrored values.  Returns ``(n_steps, max flux error,
    min psi increment per row, Lz, dLz)``.
    """
    zsteps, be, out_at = step_plan(zreq, level, r0, zs, kappa, kind, W, cot, L, zt, n_be,
                                   n_be)
    Lz, dLz = row_widths(zreq, kind, L, W, cot, zt)
    nz = psi.shape[0]
    sol = march(eta, phi0, zsteps, be, out_at, nz, kind, b, L, W, cot, zt)
    m = eta.shape[0]
    nf = eta_f.shape[0]
    phi_f = np.empty((nz, nf))
    bn = np.empty((nz, nf))
    for r in range(nz):
        for j in range(nf):
            bn[r, j] = b
        if symmetric:
            for j in range(m):
                phi_f[r, m - 1 + j] = sol[r, j]
            for j in range(1, m):
                phi_f[r, m - 1 - j] = -sol[r, j]
        else:
            for j in range(m):
                phi_f[r, j] = sol[r, j]
    flux, mind = postprocess(eta_f, phi_f, w, start, w2, Lz, dLz, bn, Q, xq, psi, v, u)
    fmax = flux[0]  # flux.max(), NaN-propagating, without numpy's reduction machinery
    for r in range(1, nz):
        if flux[r] > fmax or flux[r] != flux[r]:
            fmax = flux[r]
    return zsteps.shape[0] - 1, fmax, mind, Lz, dLz
