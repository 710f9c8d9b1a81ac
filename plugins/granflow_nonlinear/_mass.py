"""Mass-coordinate solver of the degenerate model ``Phi(s) = c s**n`` (walls far).

Units: lengths in m, ``Q`` in m^2/s, speeds in m/s.

Where ``Phi(0) = 0`` the flow has sharp fronts: ``v = 0`` beyond them and,
near a front, ``v ~ (x_f - x)**(1/n)``.  On a grid in ``x`` the max-norm
error of ``v`` then converges at order about ``1/n`` at best, and erratically
(it depends on where the front falls between nodes).  Solved instead for the
abscissa ``X(psi, z)`` of each streamline (see
:mod:`granflow_nonlinear._mass_kernels`), the fronts are the fixed ends
``psi = +-Q/2``, and with the grading

    psi = (Q/2) g(sigma),  g(sigma) = 2 I_{(1+sigma)/2}(k, k) - 1

(``I`` the regularised incomplete beta function, ``g' ~ (1 - sigma**2)**(k-1)``,
``k`` the integer of :func:`grading_exponent`: ``k = p + q`` for ``n = p/q``)
near a front ``Q/2 - psi ~ (1 - sigma)**k`` and ``x_f - X ~ (1 -
sigma)**(k n/(n+1))``, integer powers: ``X`` and the flux are smooth in
``sigma`` up to the fronts.  The scheme is second order in ``h = 1/N``;
Richardson extrapolation between nested levels removes the ``h**2`` term
(measured on the Barenblatt solution: extrapolated fronts converge at about
fourth order for n = 2 and 3, second for n = 0.5 and 1: with ``k n/(n+1) =
1`` the front's speed has a slope in sigma and the control volumes' offset
from their nodes leaves the fronts an ``h**2 log h`` error; from an orifice
:func:`orifice_grading` doubles k there, and the extrapolated fronts of the
paper's silo converge at order 3.2-4 instead of 2).  From an orifice the
steps follow :func:`orifice_steps` (fronts leaving the orifice edges like
``sqrt(z)``).  The speed at an
abscissa ``x`` is ``v = Psi'(sigma) / X_sigma(sigma)`` at the ``sigma`` with
``X(sigma) = x`` (cubic Hermite in sigma through the nodal values and
fourth-order slopes), which keeps the front's ``(x_f - x)**(1/n)`` shape.

The conditioning limit stays: an error ``e`` in the front position moves
``v`` near the front by about ``(e / x_f)**(1/n)`` relative to max v, so a
max-norm tolerance ``tol`` needs the front to about ``tol**n`` relative.
Valid while both fronts are inside the walls (the stagnant zone between a
front and a wall then has ``u = v = 0``, so the walls do not act): the march
reports a front reaching a wall, and the caller falls back to the grid in
``x``.  In a hopper (``walls`` of :func:`mass_level`) the walls instead hold
the ends of the psi range while ``v > 0`` there and release them as fronts
(:func:`granflow_nonlinear._mass_walls_kernels.march_mass_walls`); the speed on a
wall that holds an end is the one-sided limit of :func:`wall_fix`, and the
steps end on the kink (:func:`hopper_steps`).  The levels and their
Richardson error control are :func:`granflow_nonlinear._mass_plan.plan_mass`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MassLevel", "grading_exponent", "hopper_steps", "mass_level", "mass_output",
           "mass_output_power", "orifice_grading", "orifice_steps", "richardson", "slopes",
           "speed", "start_nodes", "wall_fix"]


def grading_exponent(n: float) -> float | None:
    """Integer ``k`` with ``k n / (n + 1)`` an integer (``n = p/q``: ``k = p + q``), or None.

    Near a front ``Q/2 - psi ~ (1 - sigma)**k``, the flux ``F ~ (1 - sigma)**k``
    and ``x_f - X ~ (1 - sigma)**(k n/(n+1))``: both smooth in sigma.  None
    for an exponent that is not a ratio of small integers (q <= 4, k <= 8).
    """
    from fractions import Fraction

    if not n > 0:
        return None
    fr = Fraction(n).limit_denominator(4)
    if abs(float(fr) - n) > 1e-12 * n:
        return None
    k = fr.numerator + fr.denominator
    return float(k) if k <= 8 else None


def orifice_grading(k: float, n: float) -> float:
    """``2 k`` where ``k n/(n+1) = 1`` and ``2 k <= 6`` (n = 0.5: 6, n = 1: 4), else ``k``.

    With ``k n/(n+1) = 1`` the distance to a front is linear in sigma, ``x_f
    - X ~ (1 - sigma)``, so the speed ``X_z`` has a non-zero slope in sigma at
    the front; the control volumes' psi-midpoints sit ``O(h/j)`` (in sigma)
    off their nodes ``j`` cells from a front (``Psi' ~ (1 - sigma)**(k-1)``),
    a truncation error ``O(h/j)`` that leaves the fronts an error ``~ h**2
    log h``: measured on the paper's silo with s**0.5 (k = 3) the raw fronts
    converge at order 1.7-1.9 and the extrapolated ones at 2.0, which set
    the levels at tol <= 1e-4.  With ``2 k`` (``x_f - X ~ (1 - sigma)**2``)
    the slope vanishes at the front and the extrapolated fronts converge at
    order 3.2-4.
    """
    return 2.0 * k if abs(k * n / (n + 1.0) - 1.0) < 1e-12 and 2.0 * k <= 6.0 else k


@dataclass
class MassLevel:
    """Nodal ``X`` (m) at the requested rows of one level, and its cost."""

    X: np.ndarray  # (n_rows, N + 1)
    n_cells: int
    n_steps: int
    stats: np.ndarray
    pins: np.ndarray | None = None  # (n_rows, 2): an end on its wall (1) or a free front (0)


#: use the cell-mean speed instead of the midpoint speed (for experiments)
_CELL_MEAN = False
_GRIDS: dict = {}


def _end_offset(s: np.ndarray, k: float, Q: float) -> np.ndarray:
    """Distance in psi (m^2/s) from the nearer end, ``Q I_{(1 - |sigma|)/2}(k, k)``.

    Accurate to rounding relative to itself: near an end, where it is
    ``~ Q (1 - |sigma|)**k``, ``psi`` itself (about ``-+Q/2``) would lose it
    (for ``k = 6`` the first cell's mass falls below ``1e-16 Q`` from 512
    cells).
    """
    from scipy.special import betainc

    return Q * betainc(k, k, 0.5 * (1.0 - np.minimum(np.abs(s), 1.0)))


def _grid(N: int, k: float, Q: float):
    """The grid of ``N`` cells in sigma with grading ``k`` (cached).

    Returns the sigma nodes, psi nodes, control-volume masses, h, cell
    masses, midpoint weights and the nodes' :func:`_end_offset`.  The masses
    and cell masses near either end are differences of :func:`_end_offset`
    (no cancellation against ``+-Q/2``).
    """
    key = (N, k, Q)
    got = _GRIDS.get(key)
    if got is None:
        from scipy.special import beta

        sig = np.linspace(-1.0, 1.0, N + 1)
        h = 2.0 / N

        def psi_and_offset(t):
            o = _end_offset(t, k, Q)
            return np.where(t <= 0.0, -0.5 * Q + o, 0.5 * Q - o), o

        def masses(ta, tb):  # psi(tb) - psi(ta), ta < tb
            (pa, oa), (pb, ob) = psi_and_offset(ta), psi_and_offset(tb)
            return np.where(tb <= 0.0, ob - oa, np.where(ta >= 0.0, oa - ob, pb - pa))

        ps, off = psi_and_offset(sig)
        ps[0], ps[-1] = -0.5 * Q, 0.5 * Q
        off[0] = off[-1] = 0.0
        edges = np.concatenate(([-1.0], 0.5 * (sig[1:] + sig[:-1]), [1.0]))
        mass = masses(edges[:-1], edges[1:])
        sm = 0.5 * (sig[1:] + sig[:-1])
        wmid = h * 0.5 * Q * (1.0 - sm * sm) ** (k - 1.0) / (2.0 ** (2.0 * k - 2.0) * beta(k, k))
        got = (sig, ps, mass, h, masses(sig[:-1], sig[1:]), wmid, off)
        if len(_GRIDS) > 64:
            _GRIDS.clear()
        _GRIDS[key] = got
    return got


def orifice_steps(zout: np.ndarray, level: int, r0: float, zs: float, n_be: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step end points (m), backward-Euler flags and output map for an orifice start.

    Steps uniform in ``tau(z) = 2 asinh(sqrt(z / zs))`` (``z = zs sinh(tau/2)**2``):
    like ``ln(4 z / zs)`` far above the orifice (the grid's stretching of
    :func:`granflow.numerics.grid.make_steps`) but ``2 sqrt(z / zs)`` near it.
    The top-hat start has fronts at the orifice edges, which first move like
    ``sqrt(z)`` (the local similarity solution of a jump in v, ``x ~ sqrt(z)``
    at a fixed amplitude): ``X(psi, z)`` is smooth in ``sqrt(z)``, not in z.
    Measured on the paper's silo with s**0.5: steps uniform in ``ln(1 + z/zs)``
    leave a z-error of order 1.5 (the raw levels' observed order 1.6-1.9 and
    the extrapolations' 1.0-1.6), steps uniform in ``tau`` restore order 2
    (raw levels 2.00, extrapolations about 3).  Segments between the requested
    heights ``zout`` (sorted, positive) get ``ceil(dtau / r0) * level`` steps;
    the first step is split into ``n_be`` backward-Euler sub-steps (Rannacher).
    """
    from granflow_nonlinear._mass_kernels import orifice_plan

    return orifice_plan(np.ascontiguousarray(zout, dtype=float), int(level), float(r0),
                        float(zs), int(n_be))


def start_nodes(ps: np.ndarray, L: float, Q: float, W: float, xc: float, psi0,
                off: np.ndarray | None = None) -> np.ndarray:
    """``X0`` with ``psi0(X0) = ps`` (bisection on the start profile; exact for an orifice).

    For an orifice (``psi0`` None) ``X0`` is measured from the nearer edge
    (:func:`_end_offset` of ``ps``) and made strictly increasing by at most
    a few ulps where the graded cells at the ends are narrower than the
    rounding of ``X`` (``k = 6`` from about 2048 cells; ``off``: the nodes'
    :func:`_end_offset`, else from ``ps``): the first
    backward-Euler step evaluates its fluxes at the new positions only, so
    this moves the start by rounding only.
    """
    if psi0 is None:
        if off is None:
            off = np.minimum(ps + 0.5 * Q, 0.5 * Q - ps)
        d = off * (W / Q)
        X0 = np.where(ps <= 0.0, xc - 0.5 * W + d, xc + 0.5 * W - d)
        # the cells widen away from the ends: stop at the first one wide enough
        for j in range(1, X0.size // 2 + 1):
            if X0[j] > X0[j - 1]:
                break
            X0[j] = np.nextafter(X0[j - 1], np.inf)
        for j in range(X0.size - 2, X0.size // 2 - 1, -1):
            if X0[j] < X0[j + 1]:
                break
            X0[j] = np.nextafter(X0[j + 1], -np.inf)
        return X0
    lo = np.full(ps.shape, -0.5 * L)
    hi = np.full(ps.shape, 0.5 * L)
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        pm = np.asarray(psi0(mid), dtype=float)
        # left half: the last x with psi0 <= target; right: the first with >=
        below = np.where(ps <= 0.0, pm <= ps, pm < ps)
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def mass_level(level: int, n0: int, k: float, *, L: float, W: float, xc: float, Q: float,
               b_star: float, v_star: float, c: float, n: float, z0: float,
               psi0, zsteps: np.ndarray, be: np.ndarray, out_at: np.ndarray, n_out: int,
               eps: float, maxit: int, max_split: int, walls: tuple | None = None,
               ) -> tuple[MassLevel | None, int, np.ndarray]:
    """March one level; returns (level, status, stats) (status 3: a front met a wall).

    ``walls = (L, W, cot)``: the walls at ``-+ min(L, W + 2 z cot) / 2`` hold the
    fronts (:func:`granflow_nonlinear._mass_walls_kernels.march_mass_walls`) instead
    of stopping the march.
    """
    from granflow_nonlinear import _mass_kernels as K
    from granflow_nonlinear import _mass_walls_kernels as KW

    N = 2 * n0 * level
    _, ps, mass, _, wmean, wmid, off = _grid(N, k, Q)
    X0 = start_nodes(ps, L, Q, W, xc, psi0, off)
    # the speed at the cell's midpoint in sigma (measured: its Richardson-extrapolated
    # fronts converge at about fourth order for n = 2 and 3, the cell mean's at second)
    wv = wmean if _CELL_MEAN else wmid
    if walls is not None:
        out, pins, status, stats = KW.march_mass_walls(
            wv, mass, X0, zsteps, be, out_at, n_out, b_star, v_star, c, n, eps * L, maxit,
            max_split, float(walls[0]), float(walls[1]), float(walls[2]))
        if status != 0:
            return None, status, stats
        return MassLevel(out, N, zsteps.size - 1, stats, pins), 0, stats
    out, status, stats = K.march_mass(wv, mass, X0, zsteps, be, out_at, n_out, b_star,
                                      v_star, c, n, eps * L, maxit, max_split,
                                      -0.5 * L, 0.5 * L)
    if status != 0:
        return None, status, stats
    return MassLevel(out, N, zsteps.size - 1, stats), 0, stats


def slopes(X: np.ndarray, h: float) -> np.ndarray:
    """``X_sigma`` at the nodes, fourth order (5-point central, one-sided at the ends).

    Fourth order matters at a front where ``X_sigma`` vanishes like
    ``(1 - sigma)**e`` (``e = k n/(n+1) - 1 >= 1`` for n > 1): there the
    slope error relative to ``X_sigma`` is ``O(h**(4 - e))``.
    """
    if X.ndim == 2 and X.shape[1] >= 5:
        from granflow_nonlinear._mass_kernels import slopes_nb

        Xc = np.ascontiguousarray(X, dtype=float)
        D = np.empty_like(Xc)
        slopes_nb(Xc, float(h), D)
        return D
    D = np.empty_like(X)
    D[..., 2:-2] = (X[..., :-4] - 8.0 * X[..., 1:-3] + 8.0 * X[..., 3:-1] - X[..., 4:]) / 12.0
    a = X[..., :5]
    D[..., 0] = -25 * a[..., 0] + 48 * a[..., 1] - 36 * a[..., 2] + 16 * a[..., 3] - 3 * a[..., 4]
    D[..., 1] = -3 * a[..., 0] - 10 * a[..., 1] + 18 * a[..., 2] - 6 * a[..., 3] + a[..., 4]
    b = X[..., -1:-6:-1]
    D[..., -1] = 25 * b[..., 0] - 48 * b[..., 1] + 36 * b[..., 2] - 16 * b[..., 3] + 3 * b[..., 4]
    D[..., -2] = 3 * b[..., 0] + 10 * b[..., 1] - 18 * b[..., 2] + 6 * b[..., 3] - b[..., 4]
    D[..., 0] /= 12.0
    D[..., 1] /= 12.0
    D[..., -1] /= 12.0
    D[..., -2] /= 12.0
    return D / h


def richardson(fine: np.ndarray, coarse: np.ndarray) -> np.ndarray:
    """Extrapolated ``X`` on the coarse nodes from nested levels (error O(h^2) -> O(h^4))."""
    Xf = fine[..., ::2]
    return Xf + (Xf - coarse) / 3.0


def mass_output(X: np.ndarray, D: np.ndarray, k: float, Q: float, x: np.ndarray,
                b_star: float, v_star: float, closure, need_psi: bool = True,
                ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None]:
    """``(psi, v, u)`` at the abscissae ``x`` from nodal ``X`` and ``X_sigma`` per row.

    ``v = Psi'(sigma) / X_sigma`` and ``u = b* Phi(v/v*) dv/dx`` at the sigma
    where the cubic Hermite ``X(sigma)`` equals ``x``; ``psi = Psi(sigma)``.
    ``closure`` None (or ``need_psi`` False) skips u (psi).
    """
    from scipy.special import beta, betainc

    from granflow_nonlinear._mass_kernels import invert_hermite

    nr, n1 = X.shape
    N = n1 - 1
    h = 2.0 / N
    B = 2.0 ** (2.0 * k - 2.0) * beta(k, k)  # g' = (1 - s^2)^(k-1) / B
    x = np.ascontiguousarray(x, dtype=float)
    sig = np.empty((nr, x.size))
    Xs = np.empty((nr, x.size))
    Xss = np.empty((nr, x.size))
    for r in range(nr):
        invert_hermite(np.ascontiguousarray(X[r]), np.ascontiguousarray(D[r]), h, x,
                       sig[r], Xs[r], Xss[r])
    w = np.maximum(1.0 - sig * sig, 0.0)
    gp = 0.5 * Q * w ** (k - 1.0) / B  # dpsi/dsigma
    ok = Xs > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(ok, gp / Xs, 0.0)
    v = np.maximum(v, 0.0)
    psi = u = None
    if need_psi:
        psi = 0.5 * Q * (2.0 * betainc(k, k, 0.5 * (1.0 + sig)) - 1.0)
    if closure is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            gpp = np.where(w > 0, 0.5 * Q * (k - 1.0) * w ** (k - 2.0) * (-2.0 * sig) / B, 0.0)
            dv = np.where(ok, (gpp * Xs - gp * Xss) / Xs ** 3, 0.0)
            u = b_star * closure(v / v_star) * dv
        u = np.where(np.isfinite(u), u, 0.0)
    return psi, v, u


_BETA: dict = {}


def _beta_const(k: float) -> float:
    """``B = 2**(2k-2) B(k, k)`` (``Psi' = (Q/2) (1 - sigma**2)**(k-1) / B``), cached."""
    got = _BETA.get(k)
    if got is None:
        from scipy.special import beta

        got = _BETA[k] = float(2.0 ** (2.0 * k - 2.0) * beta(k, k))
    return got


def mass_output_power(X: np.ndarray, D: np.ndarray, k: float, Q: float, x: np.ndarray,
                      b_star: float, v_star: float, c: float, n: float,
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`mass_output` for ``Phi = c s**n`` in one compiled call (integer ``k``)."""
    from granflow_nonlinear._mass_kernels import mass_fields

    if abs(k - round(k)) > 1e-12:
        from granflow import closures as _C

        return mass_output(X, D, k, Q, x, b_star, v_star, _C.power(n, c))
    X = np.ascontiguousarray(X, dtype=float)
    D = np.ascontiguousarray(D, dtype=float)
    x = np.ascontiguousarray(x, dtype=float)
    nr = X.shape[0]
    psi = np.empty((nr, x.size))
    v = np.empty((nr, x.size))
    u = np.empty((nr, x.size))
    sc = np.empty((3, x.size))
    mass_fields(X, D, 2.0 / (X.shape[1] - 1), float(k), _beta_const(k), float(Q), x,
                float(b_star), float(v_star), float(c), float(n), psi, v, u, sc[0], sc[1], sc[2])
    return psi, v, u


def speed(X: np.ndarray, D: np.ndarray, k: float, Q: float, x: np.ndarray) -> np.ndarray:
    """``v`` at the abscissae ``x`` from nodal ``X``, ``X_sigma``.

    The compiled :func:`mass_output` without psi and u.
    """
    from granflow_nonlinear._mass_kernels import mass_speed

    X = np.ascontiguousarray(X)
    D = np.ascontiguousarray(D)
    x = np.ascontiguousarray(x, dtype=float)
    N = X.shape[1] - 1
    v = np.empty((X.shape[0], x.size))
    sc = np.empty((3, x.size))
    mass_speed(X, D, 2.0 / N, float(k), _beta_const(k), float(Q), x, v, sc[0], sc[1], sc[2])
    return v


def wall_fix(X: np.ndarray, k: float, Q: float, x: np.ndarray, half: np.ndarray,
             dhalf: np.ndarray, v: np.ndarray, u: np.ndarray | None = None,
             psi: np.ndarray | None = None) -> None:
    """On a wall that holds an end (``X`` there equal to ``-+half``): ``v`` its one-sided limit.

    ``v = Psi' / X_sigma`` is 0/0 at a held end (``X - half ~ (1 - sigma)**k``):
    the speed at the wall is extrapolated linearly in ``x`` from the mean
    speeds of the two outermost cells (second order in their width, which the
    grading makes ``O(h**k)``).  Abscissae on that wall (within ``1e-12`` of
    the half-width) get that speed, ``u = -+ v * dhalf`` (the velocity tangent
    to the wall, ``dhalf`` the half-width's slope) and ``psi = -+Q/2``; in place.
    """
    N = X.shape[1] - 1
    cm = _grid(N, k, Q)[4]  # cell masses (m^2/s)
    tiny = 1e-12 * float(np.max(half))
    for r in range(X.shape[0]):
        for side in (0, 1):
            e = 0 if side == 0 else N
            sgn = -1.0 if side == 0 else 1.0
            if not sgn * X[r, e] >= half[r]:
                continue
            if side == 0:
                xa, xb, xc_ = X[r, 0], X[r, 1], X[r, 2]
                v1, v2 = cm[0] / (xb - xa), cm[1] / (xc_ - xb)
            else:
                xa, xb, xc_ = X[r, N], X[r, N - 1], X[r, N - 2]
                v1, v2 = cm[N - 1] / (xa - xb), cm[N - 2] / (xb - xc_)
            c1, c2 = 0.5 * (xa + xb), 0.5 * (xb + xc_)
            vw = max(v1 + (v1 - v2) * (xa - c1) / (c1 - c2), 0.0)
            on = np.abs(x - sgn * half[r]) <= tiny
            v[r, on] = vw
            if u is not None:
                u[r, on] = -sgn * vw * dhalf[r]
            if psi is not None:
                psi[r, on] = sgn * 0.5 * Q


def hopper_steps(zout: np.ndarray, level: int, r0: float, zs: float, n_be: int, zt: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`orifice_steps` with a step ending on the hopper's kink ``zt`` (m).

    Below ``zt`` the walls move out at ``cot(theta)``, above it they stand: a
    held end's speed jumps there, so a step must end on it.
    """
    zout = np.asarray(zout, dtype=float)
    if not (0.0 < zt < zout[-1]) or np.any(zout == zt):
        return orifice_steps(zout, level, r0, zs, n_be)
    zall = np.sort(np.concatenate((zout, [zt])))
    zsteps, be, out_at = orifice_steps(zall, level, r0, zs, n_be)
    ik = int(np.searchsorted(zall, zt))
    out_at = np.where(out_at == ik, -1, np.where(out_at > ik, out_at - 1, out_at))
    return zsteps, be, out_at
