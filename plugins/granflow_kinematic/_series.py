"""Exact solutions of the linear Kinematic Model (flat-bottom silo, free space).

All lengths in m, the flow rate ``Q`` in m^2/s (per unit depth), ``b`` in m.
Coordinates follow PHYSICS.md: ``x`` horizontal (centred on the silo axis),
``z`` upward from the orifice plane; ``v >= 0`` is the downward speed,
``psi`` the stream function (``v = dpsi/dx``, ``u = dpsi/dz = b psi_xx``).

Three exact forms are provided:

* free space (no walls): the orifice box convolved with the heat kernel
  (:func:`erf_box`), the point source as its ``W = 0`` limit
  (:func:`point_source`);
* the silo with vertical walls at ``x = +-L/2`` and an orifice of width
  ``W`` centred at ``xc``: the Neumann cosine series in
  ``cos(n pi (x + L/2)/L)`` (:func:`silo_cosine`), converging fast for
  large ``b z / L^2``, and the equivalent sum of mirror images of the erf
  box (:func:`silo_images`), converging fast for small ``b z / L^2``.

:func:`silo_exact` picks, per height, the cheaper of the two forms with
term counts chosen from rigorous tail bounds.  All functions here use NumPy
only; :func:`silo_exact` can use compiled kernels (``fast=True``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "initial_data",
    "erf_box",
    "point_source",
    "cosine_coefficients",
    "cosine_terms",
    "silo_cosine",
    "image_count",
    "silo_images",
    "free_wall_effect",
    "silo_exact",
    "SeriesRow",
]

_SQPI = math.sqrt(math.pi)


def _erf(a: np.ndarray) -> np.ndarray:
    from scipy.special import erf

    return erf(a)


def initial_data(x: np.ndarray, Q: float, W: float, xc: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact data at z = 0 (:func:`granflow.numerics.continuum.orifice_profile`).

    ``psi = clip(Q (x - xc)/W, -Q/2, Q/2)``, ``v`` the orifice box (``Q/(2W)``
    on an edge), ``u = 0``; a point orifice: the step in psi, ``v = 0``.
    Units: m, m^2/s, m/s.
    """
    from granflow.numerics.continuum import orifice_profile

    return orifice_profile(x, Q, W, xc)


def erf_box(x: np.ndarray, z: float, Q: float, b: float, W: float, xc: float = 0.0
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Free-space solution (no walls) for a uniform orifice of width W (m).

    ``v = Q/(2W) [erf((y + W/2)/s) - erf((y - W/2)/s)]`` with ``y = x - xc``
    and ``s = sqrt(4 b z)``; ``psi`` runs from -Q/2 to Q/2; ``u = b v_x``.
    ``z > 0`` (m).  Evaluated without cancellation: a narrow box (``W <
    0.02 s``; ``W = 0`` is :func:`point_source`) as a 4-point Gauss-Legendre
    average of point sources, a wide one in closed form on the side of the
    box where the differences do not cancel.
    """
    from scipy.special import erfc

    y = np.asarray(x, dtype=float) - xc
    sd = math.sqrt(4.0 * b * z)
    if W == 0:
        return point_source(x, z, Q, b, xc)
    if W < 0.02 * sd:
        gx, gw = np.polynomial.legendre.leggauss(4)
        psi = np.zeros_like(y)
        v = np.zeros_like(y)
        u = np.zeros_like(y)
        for xk, wk in zip(0.5 * W * gx, 0.5 * gw):
            p_, v_, u_ = point_source(y, z, Q, b, xk)
            psi += wk * p_
            v += wk * v_
            u += wk * u_
        return psi, v, u

    def F(t):
        return 0.5 * (t * erfc(-t) + np.exp(-t * t) / _SQPI)

    a = (y - 0.5 * W) / sd
    c = (y + 0.5 * W) / sd
    left = a + c < 0
    P = np.where(left, sd * (F(c) - F(a)) / W, 1.0 - sd * (F(-a) - F(-c)) / W)
    v = Q * np.where(left, 0.5 * (erfc(-c) - erfc(-a)), 0.5 * (erfc(a) - erfc(c))) / W
    u = b * Q * (np.exp(-c * c) - np.exp(-a * a)) / (_SQPI * W * sd)
    return Q * (P - 0.5), v, u


def point_source(x: np.ndarray, z: float, Q: float, b: float, xc: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Similarity solution ``v = Q/sqrt(4 pi b z) exp(-y^2/(4 b z))``, y = x - xc.

    ``psi = (Q/2) erf(y/sqrt(4bz))``, ``u = b v_x``.  Units m, m^2/s, m/s.
    """
    y = np.asarray(x, dtype=float) - xc
    sd = math.sqrt(4.0 * b * z)
    t = y / sd
    g = np.exp(-t * t)
    v = Q * g / (_SQPI * sd)
    return 0.5 * Q * _erf(t), v, -2.0 * b * t * v / sd


# ---------------------------------------------------------------- cosine form
def cosine_coefficients(n: np.ndarray, L: float, Q: float, W: float, xc: float
                        ) -> np.ndarray:
    """Neumann coefficients ``c_n`` (m/s) of the orifice box, n >= 1.

    ``c_n = (2Q/L) cos(k_n (xc + L/2)) sinc(k_n W/2)``, ``k_n = n pi/L``.
    For ``xc = 0`` only even ``n = 2m`` survive and reduce to PHYSICS.md's
    ``a_m = (2Q/L) sin(pi m W/L)/(pi m W/L)``.
    """
    k = np.asarray(n, dtype=float) * math.pi / L
    h = 0.5 * W * k
    sinc = np.ones_like(h) if W == 0 else np.sin(h) / h
    return 2.0 * Q / L * np.cos(k * (xc + 0.5 * L)) * sinc


def _cosine_tail_rel(N: int, a: float, L: float, W: float) -> float:
    """:func:`cosine_tail` relative to ``Q/L`` for ``a = b (pi/L)^2 z`` (free of Q).

    ``a = inf`` (a diffusion length so large that ``b z`` overflows) is the
    plug-flow limit: every term has decayed, the tail is 0.
    """
    if not a > 0:
        return math.inf
    if math.isinf(a):
        return 0.0
    fac = 1.0 if W == 0 else min(1.0, 2.0 * L / (math.pi * W * (N + 1)))
    tail = math.erfc(N * math.sqrt(a)) if N > 0 else 1.0
    return 2.0 * fac * 0.5 * math.sqrt(math.pi / a) * tail


def _decay_rate(z: float, L: float, b: float) -> float:
    """``a = b (pi/L)^2 z`` (dimensionless); ``inf`` when it overflows (never an error)."""
    k = math.pi / L
    return b * k * k * z


def cosine_tail(N: int, z: float, L: float, Q: float, b: float, W: float) -> float:
    """Rigorous bound (m/s) on ``sup_x |v - v_N|`` for the N-term cosine series.

    Uses ``|c_n| <= (2Q/L) min(1, 2/(k_n W))`` and
    ``sum_{n>N} exp(-a n^2) <= int_N^inf exp(-a t^2) dt``, ``a = b (pi/L)^2 z``.
    """
    return _cosine_tail_rel(N, _decay_rate(z, L, b), L, W) * Q / L


def cosine_terms(eps: float, z: float, L: float, Q: float, b: float, W: float,
                 n_max: int = 10**7) -> tuple[int, float]:
    """Fewest terms N with the v tail bound <= ``eps Q/L`` (Q/L <= max v).

    Returns ``(N, tail bound of v in m/s)``.  The accuracy of ``u`` and
    ``psi`` is not controlled separately (their tails are of the same order
    relative to their own scales).  The count is chosen relative to ``Q/L``
    (the problem is linear in Q), so no flow rate can overflow the search,
    and every loop is bounded by ``n_max``.
    """
    N, rel = _cosine_terms_rel(eps, _decay_rate(z, L, b), L, W, n_max)
    return N, rel * Q / L


def _cosine_terms_rel(eps: float, a: float, L: float, W: float, n_max: int
                      ) -> tuple[int, float]:
    """:func:`cosine_terms` with the tail relative to ``Q/L``."""
    if not a > 0:
        return n_max, math.inf
    sa = math.sqrt(a)
    # guess from tail <= (2Q/L) fac sqrt(pi/a)/2 exp(-a N^2) / (N sqrt(pi a)) ...
    # then walk: the bound is decreasing in N
    pref = math.sqrt(math.pi / a)
    N = int(min(math.sqrt(max(math.log(max(pref / eps, 1.0)), 0.0)) / sa, float(n_max)))
    t = _cosine_tail_rel(N, a, L, W)
    if t <= eps:
        while N > 0:
            t2 = _cosine_tail_rel(N - 1, a, L, W)
            if t2 > eps:
                break
            N -= 1
            t = t2
        return N, t
    step = 1
    while t > eps and N < n_max:
        N = min(N + step, n_max)
        step *= 2
        t = _cosine_tail_rel(N, a, L, W)
    lo, hi = N - step // 2, N  # tail(lo) > eps >= tail(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _cosine_tail_rel(mid, a, L, W) <= eps:
            hi = mid
        else:
            lo = mid
    return hi, _cosine_tail_rel(hi, a, L, W)


def silo_cosine(x: np.ndarray, z: float, Q: float, b: float, L: float, W: float,
                xc: float = 0.0, n_terms: int = 200
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Silo solution by the Neumann cosine series with ``n_terms`` terms (NumPy).

    ``v = Q/L + sum c_n exp(-b k_n^2 z) cos(k_n s)``, ``s = x + L/2``,
    ``psi = -Q/2 + Q s/L + sum c_n e_n sin(k_n s)/k_n``,
    ``u = -b sum c_n e_n k_n sin(k_n s)``.
    """
    s = np.asarray(x, dtype=float) + 0.5 * L
    n = np.arange(1, n_terms + 1)
    k = n * math.pi / L
    a = cosine_coefficients(n, L, Q, W, xc) * np.exp(-b * k * k * z)
    ks = np.outer(k, s)
    C, S = np.cos(ks), np.sin(ks)
    v = Q / L + a @ C
    psi = -0.5 * Q + Q * s / L + (a / k) @ S
    u = -b * ((a * k) @ S)
    return psi, v, u


# ---------------------------------------------------------------- image form
#: Orifices narrower than this fraction of L are point orifices (Q/W would overflow).
_POINT_ORIFICE = 1e-14

#: Mirror-image orders beyond this are never worth evaluating.
_MAX_IMAGES = 100_000


def image_count(eps: float, z: float, L: float, Q: float, b: float,
                max_images: int = _MAX_IMAGES) -> int:
    """Mirror-image order M so the omitted images add < ``eps Q/L`` to v.

    The omitted sources lie at least ``2 M L`` from any point of the silo;
    also asks their flux (psi error) to be below ``1e-16 Q``.  Returns
    ``max_images + 1`` ("not worth it: use the cosine series") when more
    images would be needed, so the search is bounded whatever ``b`` and
    ``z`` (a spread ``sqrt(4 b z)`` that is huge, infinite or 0).  ``Q``
    scales out (the problem is linear in Q) and is not used.
    """
    sd = math.sqrt(4.0 * b * z)
    # erfc(D / sd) <= 2.5e-17 needs D / sd > 5.8: start there, and give up
    # (the cosine series is then far cheaper) beyond max_images; compared as
    # a float first, so a huge or infinite spread cannot overflow the integer
    start = 5.8 * sd / (2.0 * L)
    if not start <= max_images + 2:
        return max_images + 1
    M = max(0, math.floor(start) - 1)
    while M <= max_images:
        if M > 0:
            if sd == 0.0:  # no spread at all: every image is infinitely far
                return M
            r = 2.0 * M * L / sd
            vt = 8.0 * L / (_SQPI * sd) * math.exp(-r * r)  # relative to Q/L
            if vt <= eps and 4.0 * math.erfc(r) <= 1e-16:
                return M
        M += 1
    return max_images + 1


def _image_edges(M: int, L: float, W: float, xc: float) -> tuple[np.ndarray, np.ndarray]:
    sc = xc + 0.5 * L
    s1, s2 = sc - 0.5 * W, sc + 0.5 * W
    m = np.arange(-M, M + 1) * 2.0 * L
    lo = np.concatenate([s1 + m, -s2 + m])
    hi = np.concatenate([s2 + m, -s1 + m])
    return lo, hi


def silo_images(x: np.ndarray, z: float, Q: float, b: float, L: float, W: float,
                xc: float = 0.0, M: int = 3
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Silo solution as the orifice erf box plus its mirror images (NumPy).

    Reflecting the box about both walls (even images for ``v``) gives the
    Neumann solution; ``M`` periods ``2L`` are kept either side.
    """
    s = np.asarray(x, dtype=float) + 0.5 * L
    lo, hi = _image_edges(M, L, W, xc)
    psi = np.full_like(s, -0.5 * Q)
    v = np.zeros_like(s)
    u = np.zeros_like(s)
    for a, c in zip(lo, hi):
        p, vv, uu = erf_box(s, z, Q, b, c - a, 0.5 * (a + c))
        psi += p
        v += vv
        u += uu
    return psi, v, u


def _free_v(y: float, z: float, b: float, W: float) -> float:
    """Free erf-box v/Q (1/m) at offset y (m) from the orifice centre."""
    sd = math.sqrt(4.0 * b * z)
    if W == 0:
        r = y / sd
        return math.exp(-r * r) / (_SQPI * sd)
    return 0.5 * (math.erf((y + 0.5 * W) / sd) - math.erf((y - 0.5 * W) / sd)) / W


def free_wall_effect(z: float, L: float, Q: float, b: float, W: float, xc: float
                     ) -> tuple[float, float]:
    """Size of the walls' effect on the free erf-box solution at height z.

    Returns ``(dv, dm)``: a bound (relative to the free max v) on the change
    the walls make to v anywhere inside (the first images are bounded by the
    free v at the walls, with a factor 1.5 for the further ones), and the free
    flux fraction outside the walls (relative to Q).
    """
    spread = 4.0 * b * z
    if spread == 0.0:  # no spread at all (b z underflows): the walls cannot matter
        return 0.0, 0.0
    vmax = _free_v(0.0, z, b, W) if math.isfinite(spread) else 0.0
    if not vmax > 0.0:  # spread beyond the float range: the walls are all that matters
        return math.inf, 1.0
    dv = 1.5 * (_free_v(-0.5 * L - xc, z, b, W) + _free_v(0.5 * L - xc, z, b, W)) / vmax
    sd = math.sqrt(4.0 * b * z)
    dl = (0.5 * L + xc - 0.5 * W) / sd
    dr = (0.5 * L - xc - 0.5 * W) / sd
    dm = 0.5 * (math.erfc(dl) + math.erfc(dr)) if dl > 0 and dr > 0 else 1.0
    return float(dv), float(dm)


# ---------------------------------------------------------------- per height
@dataclass
class SeriesRow:
    """How one height was evaluated.

    ``form`` in {"initial", "cosine", "images", "free"}, ``terms`` (n terms
    or images per side), ``bound`` (relative error bound of v).
    """

    form: str
    terms: int
    bound: float


def silo_exact(x: np.ndarray, z: np.ndarray, Q: float, b: float, L: float, W: float,
               xc: float = 0.0, eps: float = 1e-12, fast: bool = True, free: bool = False
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[SeriesRow]]:
    """Exact silo solution at heights ``z`` (m) and abscissae ``x`` (m).

    For each height the cheaper of the cosine and image forms is chosen with
    tail bounds below ``eps * Q/L`` (so relative to max v, which is at least
    Q/L); ``z = 0`` gives :func:`initial_data`.  ``free=True`` evaluates the
    free erf box only (the caller has checked the walls do not matter).
    Points outside the walls are not special-cased here.

    Returns ``psi, v, u`` of shape ``(len(z), len(x))`` and per-row info.
    """
    x = np.ascontiguousarray(x, dtype=float)
    z = np.asarray(z, dtype=float)
    if W < _POINT_ORIFICE * L:  # narrower than round-off of x: a point orifice
        W = 0.0
    nz, nx = z.size, x.size
    psi = np.empty((nz, nx))
    v = np.empty((nz, nx))
    u = np.empty((nz, nx))
    rows: list[SeriesRow] = []
    if fast:
        from . import _kernels as K

        if not free:
            return _silo_exact_compiled(K, x, z, Q, b, L, W, xc, eps, psi, v, u)
    s = x + 0.5 * L
    cos_rows: list[int] = []
    cos_N: list[int] = []
    for i, zi in enumerate(z.tolist()):
        if zi == 0.0 or 4.0 * b * zi == 0.0:  # no spread (b z underflows): the orifice data
            psi[i], v[i], u[i] = initial_data(x, Q, W, xc)
            rows.append(SeriesRow("initial", 0, 0.0))
            continue
        if free:
            if fast:
                K.image_sum(x, np.array([xc - 0.5 * W]), np.array([xc + 0.5 * W]), Q, W,
                            math.sqrt(4 * b * zi), b, psi[i], v[i], u[i])
            else:
                psi[i], v[i], u[i] = erf_box(x, zi, Q, b, W, xc)
            rows.append(SeriesRow("free", 0, 0.0))
            continue
        N, tail = cosine_terms(eps, zi, L, Q, b, W)
        M = image_count(eps, zi, L, Q, b)
        if 4 * (2 * M + 1) * 10 < N:
            lo, hi = _image_edges(M, L, W, xc)
            if fast:
                K.image_sum(s, lo, hi, Q, W, math.sqrt(4 * b * zi), b, psi[i], v[i], u[i])
                psi[i] -= 0.5 * Q
            else:
                psi[i], v[i], u[i] = silo_images(x, zi, Q, b, L, W, xc, M)
            sdi = math.sqrt(4 * b * zi)
            r = 2 * M * L / sdi
            rows.append(SeriesRow("images", M, 8.0 * L / (_SQPI * sdi) * math.exp(-r * r)))
        else:
            if not fast:
                psi[i], v[i], u[i] = silo_cosine(x, zi, Q, b, L, W, xc, N)
            cos_rows.append(i)
            cos_N.append(N)
            rows.append(SeriesRow("cosine", N, tail * L / Q))
    if fast and cos_rows:
        Nm = max(max(cos_N), 1)
        n = np.arange(1, Nm + 1)
        k = n * (math.pi / L)
        c = cosine_coefficients(n, L, Q, W, xc)
        zr = z[cos_rows]
        av = c * np.exp(-b * (k * k)[None, :] * zr[:, None])
        av[np.arange(Nm)[None, :] >= np.asarray(cos_N)[:, None]] = 0.0
        pr = np.empty((len(cos_rows), nx))
        vr = np.empty_like(pr)
        ur = np.empty_like(pr)
        K.cosine_series(s, L, Q, av, av / k, -b * av * k, pr, vr, ur)
        psi[cos_rows], v[cos_rows], u[cos_rows] = pr, vr, ur
    return psi, v, u, rows


_FORMS = ("initial", "cosine", "images")


#: Output values per compiled call of :func:`_silo_exact_compiled` (a few 0.1 s at most):
#: between calls the interpreter runs, so Ctrl-C (SIGINT) is seen within a second.
_CHUNK = 2**18


def _silo_exact_compiled(K, x, z, Q, b, L, W, xc, eps, psi, v, u):
    """:func:`silo_exact` with the per-row choice and evaluation in numba, in row blocks.

    Rows are independent, so blocks of ``_CHUNK // len(x)`` rows give the same
    values as one call, while no compiled call holds the GIL for long.
    """
    info = np.empty((3, z.size))  # form (0 initial, 1 cosine, 2 images), terms, bound
    step = max(1, _CHUNK // max(x.size, 1))
    for a in range(0, z.size, step):
        c = min(a + step, z.size)
        K.silo_rows(x, z[a:c], Q, b, L, W, xc, eps, 10**7, _MAX_IMAGES, psi[a:c], v[a:c],
                    u[a:c], info[0, a:c], info[1, a:c], info[2, a:c])
    rows = []
    for i, (f, t, c) in enumerate(zip(*info.tolist())):
        if f == 0:  # z = 0: the orifice data
            psi[i], v[i], u[i] = initial_data(x, Q, W, xc)
        rows.append(SeriesRow(_FORMS[int(f)], int(t), c))
    return psi, v, u, rows
