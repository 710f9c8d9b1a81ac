"""Accuracy control of the grid-in-x path of :func:`granflow_nonlinear.solver.solve_nonlinear`.

:func:`_plan` runs levels 1, 2, 4, ... (:func:`granflow_nonlinear._march._run`)
until a Richardson estimate between nested levels, with the observed order,
is below ``safe tol`` (see the solver's module docstring, "Accuracy
control"), or raises :class:`granflow_nonlinear.solver.NonlinearToleranceError`
when the observed convergence predicts that ``max_nx`` cannot reach tol.  The
factors ``safe`` and ``undershoot`` are read from the problem's
:class:`~granflow_nonlinear._problem.SolverSettings`.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from granflow.numerics.continuum import DIP_FRACTION, monotone_enough, unmet_reason
from granflow_nonlinear._march import _run
from granflow_nonlinear._problem import _N0, NonlinearToleranceError, _Level, _Problem

if TYPE_CHECKING:
    from granflow import Closure


def _rel_diff(a: np.ndarray, b: np.ndarray, rows: np.ndarray) -> float:
    """Max over the rows ``rows`` of ``max|a - b| / max|b|`` (NaNs ignored; compiled)."""
    from granflow.numerics.kernels import rel_diff

    if rows.all():
        return float(rel_diff(a, b))
    return float(rel_diff(np.ascontiguousarray(a[rows]), np.ascontiguousarray(b[rows])))


def _monotone_rows(psi: np.ndarray, Q: float) -> np.ndarray:
    """Running maximum along each row (NaNs kept), clipped to ``[-Q/2, Q/2]`` (compiled)."""
    from granflow.numerics.kernels import monotone_rows

    return monotone_rows(np.ascontiguousarray(psi), float(Q))


def _undershoot(v: np.ndarray) -> float:
    """Largest ``-min v / max v`` over the rows (0 if v >= 0)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.nanmin(v, axis=1)
        hi = np.nanmax(v, axis=1)
        r = np.where(hi > 0, -lo / hi, np.where(lo < 0, np.inf, 0.0))
    return float(max(np.max(r), 0.0))


def _front_order(closure: Closure) -> float:
    """Max-norm order of v on a grid in x at a front: ``min(1, 1/n)``, ``Phi ~ s**n`` at 0.

    A front placed to O(h) moves ``v ~ (x_f - x)**(1/n)`` by O(h**(1/n)); the
    exponent n is read off the closure at small s (a power law: exactly).
    """
    d = closure.to_dict()
    if d.get("family") == "power":
        n = float(d["params"]["n"])
    else:
        a, b = closure(np.array([1e-4, 2e-4]))
        n = math.log2(b / a) if a > 0 and b > 0 else 1.0
    return min(1.0, 1.0 / max(n, 1e-3))


#: cells across the thinnest diffusive layer before a varying Phi's estimate is trusted
_LAYER_CELLS = 8


def _thinnest_layer(p: _Problem, z0: float) -> tuple[float, float]:
    """``(width, z)``: the thinnest diffusive layer and its height.

    The layer ``sqrt(4 b* min Phi (z - z0))`` (m) at the lowest requested
    height z above the start, ``min Phi`` over the speeds the flow can reach
    (``0 <= s <= L/W``).
    """
    z = float(p.z[p.z > z0].min())
    smax = min(p.L / p.W, 1e3) if p.W > 0 else 1e3
    phi_min = float(np.min(p.closure(np.linspace(0.0, smax, 257))))
    return math.sqrt(4.0 * p.b_star * max(phi_min, 0.0) * (z - z0)), z


def _trusted(p: _Problem, r: _Level, runs: list, est: float, estR: float, settled: bool,
             mono: bool, resolved) -> tuple[float, str]:
    """``(estimate the control trusts at level r, why that level was refused)``.

    The plain estimate counts with three levels in the asymptotic regime
    (``settled``) and the thinnest layer resolved; the extrapolated one
    (``estR``, computed only when valid) always.  Only these are quoted in
    a :class:`NonlinearToleranceError`.
    """
    plain = est if len(runs) >= 3 and settled and resolved(r) else math.inf
    trusted = min(plain, estR)
    if not mono:
        why = (f"its nodal psi dips change v by {r.dip:.3g} (relative), more than "
               f"{DIP_FRACTION:g} tol")
    else:
        why = "its extrapolation undershoots v < 0 beyond the accepted round-off"
    return trusted, why


def _unmet(p: _Problem, r: _Level, trusted: float, dv: list, why: str) -> str:
    """What a :class:`NonlinearToleranceError` says about the finest level ``r``.

    Only a trusted estimate is quoted as the error reached (one below tol/2
    with the reason its level was refused); without one, the last difference
    between levels is given as such.
    """
    return unmet_reason(trusted, why, dv, safe_tol=p.settings.safe * p.tol,
                        n_cells=r.n_cells, n_steps=r.n_steps)


def _plan(p: _Problem, g, spec):
    """Levels 1, 2, 4, ... until an estimate is <= tol/2; see the module docstring."""
    z0 = p.start[0] if p.start is not None else 0.0
    safe = p.settings.safe
    rows = p.z > z0
    if not rows.any():
        r = _run(p, g, spec, 1)
        return r, r.psi, r.v, r.u, 0.0, False, 2.0, [1]
    smax = max(1, p.max_nx // _N0)
    # degenerate closures (Phi(0) = 0): fronts limit the max-norm convergence
    pmax = _front_order(p.closure) if p.closure.degenerate else 2.0
    runs: list[_Level] = []
    levels: list[int] = []
    dv: list[float] = []
    orders: list[float] = []
    raw: list[float] = []  # unclipped observed orders
    R: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    dR: list[float] = []
    # a varying smooth Phi converges erratically until its thinnest diffusive
    # layer is resolved (measured: b* = 1e-3 d and Phi from 0.1 to 10 gave
    # level differences falling at order 2 up to 2048 cells, then a jump 8x
    # larger: an estimate 27x below the error, accepted at tol 3e-4); its
    # estimates count only once that layer spans _LAYER_CELLS cells
    guard = pmax == 2.0 and spec[0] != 0
    layer: list[float] = []  # (layer width, grid extent there), computed when first needed

    def resolved(r: _Level) -> bool:
        if not guard:
            return True
        if not layer:
            w, zl = _thinnest_layer(p, z0)
            layer.extend((w, (0.5 if g.symmetric else 1.0) * float(g.width(zl))))
        return layer[1] / r.n_cells <= layer[0] / _LAYER_CELLS
    s = 1
    while True:
        r = _run(p, g, spec, s)
        runs.append(r)
        levels.append(s)
        est, order = math.inf, 2.0
        if len(runs) >= 2:
            c = runs[-2]
            dv.append(_rel_diff(r.v, c.v, rows))
            if len(dv) >= 2 and dv[-1] > 0 and dv[-2] > 0:
                # degenerate fronts: max-norm order about 1/n, observed down to 0.2
                raw.append(math.log2(dv[-2] / dv[-1]))
                order = min(pmax, max(0.2 if pmax < 2.0 else 0.5, raw[-1]))
                orders.append(order)
            elif pmax < 2.0:
                order = pmax
            est = dv[-1] / (2.0 ** order - 1.0)
            R.append((r.psi + (r.psi - c.psi) / 3.0, r.v + (r.v - c.v) / 3.0,
                      r.u + (r.u - c.u) / 3.0))
            if len(R) >= 2:
                dR.append(_rel_diff(R[-1][1], R[-2][1], rows))
            # nodal psi may dip where Phi vanishes; accept dips whose effect on
            # v is far below the tolerance (they are removed from the output)
            mono = monotone_enough(r.dip, p.tol)
            estR = math.inf
            # the extrapolation is valid while the plain levels are second order:
            # the last observed order >= 1.7 and the last two within 2 +- 1/2 (as
            # in the kinematic backend; measured: a 2.8 then 1.9 pair, b* << dx,
            # gave an extrapolated estimate 3.5x below its error)
            asym2 = len(raw) >= 2 and all(1.5 <= q <= 2.5 for q in raw[-2:])
            if (pmax == 2.0 and len(dR) >= 2 and dR[-1] > 0 and dR[-2] > 0 and order >= 1.7
                    and asym2):
                qo = min(3.0, max(2.0, math.log2(dR[-2] / dR[-1])))
                estR = dR[-1] / (2.0 ** qo - 1.0)
            elif (pmax == 2.0 and len(dR) == 1 and dR[-1] > 0 and len(dv) == 2
                  and dv[-1] > 0 and 1.7 <= math.log2(dv[-2] / dv[-1]) <= 2.3):
                # level 4: the plain levels show their nominal order 2 (one ratio,
                # within 2^(2 +- 0.3)); the extrapolation's single difference is
                # taken at its lowest order, 2 (about 2x above its measured error,
                # which converges at order 3)
                qo = 2.0
                estR = dR[-1] / 3.0
            if estR <= safe * p.tol and estR < est and mono and resolved(r):
                Rp, Rv, Ru = R[-1]
                # an undershoot of the extrapolated v below 0 far below tol (the
                # stagnant corners, where v ~ 1e-12 .. 1e-8 max v) is set to 0,
                # which only reduces the error
                if _undershoot(Rv) <= p.settings.undershoot * p.tol:
                    Rv = np.where(Rv < 0, 0.0, Rv)
                    return r, _monotone_rows(Rp, p.Q), Rv, Ru, estR, True, qo, levels
            # a non-constant smooth closure's raw estimate needs the asymptotic
            # regime: two successive observed orders that agree (three differences;
            # strongly varying closures converge erratically on coarse levels).  A
            # constant closure is the linear model: as in the kinematic backend
            settled = (pmax < 2.0 or spec[0] == 0
                       or (len(orders) >= 2 and abs(orders[-1] - orders[-2]) <= 0.3))
            if mono and len(runs) >= 3 and settled and est <= safe * p.tol and resolved(r):
                return r, _monotone_rows(r.psi, p.Q), r.v, r.u, est, False, order, levels
        trusted, why = _trusted(p, r, runs, est, estR if len(runs) >= 2 else math.inf,
                                settled if len(runs) >= 2 else False,
                                mono if len(runs) >= 2 else True, resolved)
        if len(runs) >= 3 and est > 0:
            # optimistic: the best order the method allows (coarse levels are
            # often pre-asymptotic, with a lower observed order); a smooth closure
            # is extrapolated, whose error converges at order 3
            pbest = 3.0 if pmax == 2.0 else pmax
            need = s * (est / (safe * p.tol)) ** (1.0 / pbest)
            if need > 2 * smax:
                raise NonlinearToleranceError(
                    f"tol = {p.tol:g} cannot be met within max_nx = {p.max_nx} cells across "
                    f"the half channel: {_unmet(p, r, trusted, dv, why)} (observed order "
                    f"{order:.2f}); even at order {pbest:g} about {_N0 * need:.3g} cells "
                    "would be needed")
        if 2 * s > smax:
            raise NonlinearToleranceError(
                f"tol = {p.tol:g} cannot be met within max_nx = {p.max_nx} cells across the "
                f"half channel: {_unmet(p, r, trusted, dv, why)}")
        s *= 2
