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
``x``.  In a hopper (``walls`` of :func:`plan_mass`) the walls instead hold
the ends of the psi range while ``v > 0`` there and release them as fronts
(:func:`granflow_nonlinear._mass_walls_kernels.march_mass_walls`); the speed on a
wall that holds an end is the one-sided limit of :func:`wall_fix`, and the
steps end on the kink (:func:`hopper_steps`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MassLevel", "grading_exponent", "hopper_steps", "mass_level", "mass_output",
           "mass_output_power", "orifice_grading", "orifice_steps", "plan_mass", "richardson",
           "slopes", "speed", "start_nodes", "wall_fix"]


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
    """sigma nodes, psi nodes, control-volume masses, h, cell masses, midpoint weights and
    the nodes' :func:`_end_offset` (cached).

    The masses and cell masses near either end are differences of
    :func:`_end_offset` (no cancellation against ``+-Q/2``).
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
    :func:`granflow._numerics.grid.make_steps`) but ``2 sqrt(z / zs)`` near it.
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
    """``v`` at the abscissae ``x`` from nodal ``X``, ``X_sigma`` (compiled ``mass_output``
    without psi and u)."""
    from granflow_nonlinear._mass_kernels import mass_speed

    X = np.ascontiguousarray(X)
    D = np.ascontiguousarray(D)
    x = np.ascontiguousarray(x, dtype=float)
    N = X.shape[1] - 1
    v = np.empty((X.shape[0], x.size))
    sc = np.empty((3, x.size))
    mass_speed(X, D, 2.0 / N, float(k), _beta_const(k), float(Q), x, v, sc[0], sc[1], sc[2])
    return v


def front_term(X: np.ndarray, D: np.ndarray, dX: np.ndarray, k: float, Q: float,
               vmax: np.ndarray) -> float:
    """Largest ``v`` within ``dX`` (m) of either front, relative to max v (per row, max).

    A front known to ``+-dX`` leaves ``v`` uncertain by about this much next
    to it (the conditioning limit ``(dX/x_f)**(1/n)``), wherever the
    abscissae of the output fall.
    """
    nr = X.shape[0]
    xs = np.concatenate((X[:, 0] + dX[:, 0], X[:, -1] - dX[:, 1]))  # every row's two points
    v = speed(X, D, k, Q, xs)  # (rows, 2 rows): row r's own points are r and nr + r
    r = np.arange(nr)
    own = np.maximum(v[r, r], v[r, nr + r])
    return float(np.max(own / vmax))


def plan_mass(*, L: float, W: float, xc: float, Q: float, b_star: float, v_star: float,
              c: float, n: float, k: float, z0: float, psi0, x: np.ndarray, tol: float,
              steps, n0: int, max_n: int, maxit: int, max_split: int, closure,
              walls: tuple | None = None, zrows: np.ndarray | None = None,
              ) -> dict | None:
    """Levels 1, 2, 4, ... with Richardson in the mass coordinate; None if a front meets a wall.

    The answer is the extrapolated solution ``R_s`` (from levels s/2 and s,
    on the level-s/2 nodes); its error estimate is ``max(|v(R_2s) - v(R_s)|
    / max v * r/(r - 1), front term)``: the difference ``d`` to the next
    extrapolated solution bounds the error of ``R_s`` by ``d r/(r - 1)``
    when ``R_2s`` is ``r`` times as accurate (:func:`_bound_factor`: ``r =
    2**q``, ``q`` the observed order of the extrapolations clipped to [2, 3],
    2 before one is observed; measured on the paper's silo, s**0.5: the
    error of ``R_s`` is 1.03-1.05 ``d``, so ``d`` alone fell just short of
    it), and the front term of :func:`front_term` with the
    front's change between the two, doubled (a bound on the front's error
    when ``R_2s`` is at least twice as accurate; the conditioning amplifies
    a front error ``e`` to about ``e**(1/n)`` in v).  The
    fronts' change relative to the half-width of the wet zone must also be
    <= ``tol/2`` (front positions within tol).  Accepted when the estimate is
    <= ``tol/2``.  Failing that, the newest extrapolation ``R_2s`` is accepted
    by its observed order (:func:`_order_accept`) when three extrapolations
    converge regularly, which saves the level ``4s``.  Returns a dict with
    ``failed`` (the caller raises) when
    ``max_n`` cells are reached, with the estimate reached.  ``u`` is
    ``b* c s**n dv/dx`` (:func:`mass_output_power`); ``closure`` is that
    closure (kept for the callers, not evaluated).  The reported front
    estimate is twice the fronts' change (their error at any order >= 1).

    ``walls = (L, W, cot)`` (a hopper's walls, ``-+ min(L, W + 2 z cot)/2``,
    with ``zrows`` the output heights above the orifice, m): the walls hold
    the fronts (:func:`mass_level`), the extrapolated ends are clipped to
    them, and on a wall that holds an end the speed is the one-sided limit of
    :func:`wall_fix` (also in the estimate's differences).
    """
    # Newton tolerance on X (relative to L): v near a front moves by about
    # (e / x_f)**min(1, 1/n) for a front error e, so 1e-3 tol in v needs
    # e ~ (1e-3 tol)**max(1, n); a further 1e-2 for fronts far inside the walls
    eps = max(1e-13, min(1e-9, 1e-2 * (1e-3 * tol) ** max(1.0, n)))
    levels: list[int] = []
    raws: list[np.ndarray] = []
    Rs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (X, D, v)
    ests: list[float] = []
    ds: list[tuple[float, float]] = []  # (v, front) differences of successive R
    stats_tot = np.zeros(8)
    steps_tot = 0
    half = dhalf = None
    if walls is not None:
        zr = np.asarray(zrows, dtype=float)
        half = 0.5 * np.minimum(walls[0], walls[1] + 2.0 * zr * walls[2])
        dhalf = np.where(walls[1] + 2.0 * zr * walls[2] < walls[0], walls[2], 0.0)

    def output(Xo, Do):
        psi, v, u = mass_output_power(Xo, Do, k, Q, x, b_star, v_star, c, n)
        if half is not None:
            wall_fix(Xo, k, Q, x, half, dhalf, v, u, psi)
        return psi, v, u
    plans: dict = {}  # the step plan of each level (also reported for the answer)
    s = 1
    while True:
        N = 2 * n0 * s
        if N > max_n:
            return {"reached": ests[-1] if ests else np.inf, "levels": levels,
                    "n_cells": N // 2, "failed": True}
        plans[s] = zsteps, be, out_at = steps(s)
        lev, status, stats = mass_level(s, n0, k, L=L, W=W, xc=xc, Q=Q, b_star=b_star,
                                        v_star=v_star, c=c, n=n, z0=z0, psi0=psi0,
                                        zsteps=zsteps, be=be, out_at=out_at,
                                        n_out=out_at.max() + 1, eps=eps, maxit=maxit,
                                        max_split=max_split, walls=walls)
        if status == 3:
            return None
        if status != 0:
            return {"converge_fail": True, "stats": stats, "level": s, "n_cells": N}
        stats_tot += stats
        steps_tot += zsteps.size - 1
        levels.append(s)
        raws.append(lev.X)
        if len(raws) >= 2:
            hc = 2.0 / (raws[-2].shape[1] - 1)
            XR = richardson(raws[-1], raws[-2])
            if half is not None:
                XR[:, 0] = np.maximum(XR[:, 0], -half)
                XR[:, -1] = np.minimum(XR[:, -1], half)
            DR = slopes(XR, hc)
            vR = speed(XR, DR, k, Q, x)
            if half is not None:
                wall_fix(XR, k, Q, x, half, dhalf, vR)
            Rs.append((XR, DR, vR))
            if len(Rs) >= 2:
                Xa, Da, va = Rs[-2]
                vmax = np.max(va, axis=1)
                d = float(np.max(np.max(np.abs(vR - va), axis=1) / vmax))
                # twice the front's change bounds its error when R_2s is at least twice
                # as accurate (v amplifies a front error e to about e**(1/n))
                dX = 2.0 * np.abs(XR[:, [0, -1]] - Xa[:, [0, -1]])
                ft = front_term(Xa, Da, dX, k, Q, vmax)
                # the front positions too, relative to the half-width of the wet zone
                fe = float(np.max(np.abs(XR[:, [0, -1]] - Xa[:, [0, -1]])
                                  / (0.5 * (Xa[:, [-1]] - Xa[:, [0]]))))
                if half is None:
                    est = max(d * _bound_factor(ds[-1][0] if ds else None, d), ft)
                else:
                    est = max(d * _wall_bound_factor(ds[-1][0] if ds else None, d), ft)
                ests.append(max(est, fe))
                ds.append((d, fe))
                # fe <= tol/2 bounds the fronts' error by tol at any order >= 1
                if est <= 0.5 * tol and fe <= 0.5 * tol:
                    psi, v, u = output(Xa, Da)
                    return {"psi": psi, "v": v, "u": u, "est": est, "levels": levels,
                            "level": levels[-3], "n_cells": Xa.shape[1] - 1,
                            "n_steps": int(plans[levels[-3]][0].size - 1),
                            # twice the change bounds the fronts' error at any order >= 1
                            # (measured: the extrapolated fronts converge at order 1.8-2.0,
                            # so the change times 4/3 fell up to 4 % short)
                            "front_term": ft, "front_estimate": 2.0 * fe,
                            "stats": stats_tot, "X": Xa, "n_steps_total": steps_tot}
                # (with walls the extrapolations converge too irregularly to predict
                # the next one's error: measured orders 0.5 .. 2.7 from level to level)
                got = None if half is not None else _order_accept(ds, XR, DR, vR, Xa, k, Q, tol)
                if got is not None:
                    est2, ft2, fe2 = got
                    psi, v, u = output(XR, DR)
                    return {"psi": psi, "v": v, "u": u, "est": est2, "levels": levels,
                            "level": levels[-2], "n_cells": XR.shape[1] - 1,
                            "n_steps": int(plans[levels[-2]][0].size - 1),
                            "front_term": ft2, "front_estimate": fe2, "stats": stats_tot,
                            "X": XR, "n_steps_total": steps_tot}
        s *= 2


def _bound_factor(prev: float | None, cur: float) -> float:
    """``r / (r - 1)``, ``r = 2**q``: bounds the error of ``R_s`` by ``|R_2s - R_s| r/(r-1)``.

    ``q = log2(prev / cur)`` (the observed order of the extrapolations from
    their last two differences) clipped to [2, 3]; 2 before two differences
    exist.  The lower clip: extrapolating a second-order scheme leaves at
    least order 2 in the smooth part of v; a lower observed order comes from
    the fronts' conditioning (n > 1: the Barenblatt fronts for n = 3 gave
    order 0.6-1.8 from level to level), which the front term bounds instead
    (twice the front's change, :func:`front_term`).  Measured: on the paper's
    silo (s**0.5) the error of ``R_s`` is 1.03-1.05 ``d`` at observed orders
    3-3.7, on the Barenblatt solution (n = 0.5) 1.0-1.06 ``d``: ``d`` alone
    fell just short of the error.
    """
    if prev is None or not (prev > 0.0 and cur > 0.0):
        q = 2.0
    else:
        q = min(3.0, max(2.0, math.log2(prev / cur)))
    return 1.0 / (1.0 - 2.0 ** -q)


#: safety factor of the estimate with walls (:func:`_wall_bound_factor`)
_WALL_SAFETY = 2.0


def _wall_bound_factor(prev: float | None, cur: float) -> float:
    """:func:`_bound_factor` for a hopper's walls: the observed order clipped to [1, 3],
    1 before one is observed, times ``_WALL_SAFETY``.

    Where the walls hold the ends and let them go (a hopper) the extrapolations
    converge irregularly: measured on the paper's hoppers (30, 45, 60 degrees,
    s**0.5 and s**1, against the grid in x at 16384 cells, itself within
    1e-7 .. 3e-6) observed orders 0.5 .. 2.7 from level to level, and the bound
    with the order clipped to [2, 3] fell to 0.54 .. 0.7 of the error (45
    degrees); with the observed order (clipped to [1, 3]) and the factor 2 it
    stays 1.4 .. 10.8 times the error (benchmarks/nonlinear.py --only hopper).
    """
    if prev is None or not (prev > 0.0 and cur > 0.0):
        q = 1.0
    else:
        q = min(3.0, max(1.0, math.log2(prev / cur)))
    return _WALL_SAFETY / (1.0 - 2.0 ** -q)


def _order_accept(ds, XR, DR, vR, Xa, k, Q, tol):
    """Accept the newest extrapolation ``R_2s`` by its observed order, or None.

    With three extrapolations whose two differences ``d_prev``, ``d`` (in v,
    and in the front positions) shrink at an observed order
    ``q = log2(d_prev / d) >= 1`` the error of ``R_2s`` is estimated as
    ``d / (2**q - 1)`` with ``q`` capped at 2 (the extrapolated fronts
    converge at order 2 to 4: the cap errs on the safe side), its front's
    error likewise, doubled, through :func:`front_term`.  This saves the level
    ``4s`` that the bound of :func:`plan_mass` needs; a less regular
    convergence (q < 1 in v or in the fronts) falls back to that bound.
    """
    if len(ds) < 2:
        return None
    (dp, fp), (d, f) = ds[-2], ds[-1]
    if not (d > 0.0 and dp > 0.0) or d > 0.5 * dp:
        return None
    if f > 0.0 and fp > 0.0 and f > 0.5 * fp:
        return None
    q = min(2.0, math.log2(dp / d))
    if f > 0.0 and fp > 0.0:
        q = min(q, math.log2(fp / f))
    fac = 1.0 / (2.0 ** q - 1.0)
    vmax = np.max(vR, axis=1)
    dX = 2.0 * fac * np.abs(XR[:, [0, -1]] - Xa[:, [0, -1]])
    ft = front_term(XR, DR, dX, k, Q, vmax)
    est = max(d * fac, ft)
    fe = f * fac
    if est <= 0.5 * tol and fe <= 0.5 * tol:
        return est, ft, fe
    return None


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
