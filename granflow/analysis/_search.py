"""The search behind :func:`granflow.analysis.fitting.fit_b`: a surrogate Gauss-Newton.

:class:`Search` fits one parameter value per :class:`Group` (a height, or
all heights when joint; one sample of the data each), sharing every model
run between the groups: a run evaluates the model (:class:`Model`, one
:func:`~granflow.plugin.solve.solve` call) at one parameter value at every
fitted height. :func:`start_value` is the starting value from the data's
variance (the no-wall Kinematic Model). The least-squares and error
conventions are those of :func:`~granflow.analysis.fitting.fit_b`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from granflow.core.scene import Scene
from granflow.exceptions import FitError
from granflow.plugin.solve import solve

__all__ = ["Z_ATOL_D", "Group", "Model", "Search", "start_value"]

#: Heights within ``Z_ATOL_D`` grain diameters are the same row.
Z_ATOL_D = 1e-3


class Model:
    """Evaluates ``v`` of a backend at given heights, interpolated onto the data's ``x``."""

    def __init__(self, model: str, scene: Scene, pname: str, fixed: dict[str, Any],
                 xd: np.ndarray) -> None:
        self.model, self.scene, self.pname, self.fixed, self.xd = model, scene, pname, fixed, xd

    def rows(self, heights: np.ndarray, value: float) -> np.ndarray:
        """``v`` (heights, data x) of one model run with the fit parameter at ``value``."""
        scene = self.scene.replace(heights=tuple(float(h) for h in heights),
                                   observables=("velocity",))
        out = solve(scene, model=self.model, **{self.pname: value}, **self.fixed)
        v = out["v"]
        extra = [dim for dim in v.dims if dim not in ("z", "x")]
        if extra:
            v = v.mean(extra)
        zm = np.asarray(out["z"].values, dtype=float)
        pick = [int(np.argmin(np.abs(zm - h))) for h in heights]
        off = float(np.max(np.abs(zm[pick] - heights)))
        if off > Z_ATOL_D * self.scene.grain_diameter:
            msg = (
                f"fit_b: model {self.model!r} did not return the requested heights "
                f"{heights.tolist()} m (its rows: {zm.tolist()} m)"
            )
            raise FitError(msg)
        xm = np.asarray(out["x"].values, dtype=float)
        vm = np.asarray(v.transpose("z", "x").values, dtype=float)[pick]
        if xm.shape == self.xd.shape and np.allclose(xm, self.xd, rtol=0, atol=1e-12):
            return vm
        res = np.full((len(heights), self.xd.size), np.nan)
        for i, row in enumerate(vm):
            ok = np.isfinite(row)
            if ok.sum() >= 2:
                res[i] = np.interp(self.xd, xm[ok], row[ok], left=np.nan, right=np.nan)
        return res


def start_value(v: np.ndarray, xd: np.ndarray, heights: np.ndarray, scene: Scene,
                lo: float, hi: float) -> float:
    """Starting value from the rows' speed-weighted variance (no-wall Kinematic Model)."""
    g = scene.geometry
    vv = np.nan_to_num(v, nan=0.0)
    x = xd - g.orifice_center
    dx = np.diff(xd)

    def trapezoid(f: np.ndarray) -> np.ndarray:
        return 0.5 * ((f[..., 1:] + f[..., :-1]) * dx).sum(axis=-1)

    den = trapezoid(vv)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = trapezoid(vv * x**2) / den
        guess = (var - g.orifice**2 / 12.0) / (2.0 * heights)
    guess = guess[np.isfinite(guess) & (guess > 0)]
    if guess.size:
        b0 = float(np.median(guess))
    else:
        b0 = math.sqrt(lo * hi) if lo > 0 else 0.5 * (lo + hi)
    return min(max(b0, lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))


class Group:
    """One fitted value: the masked cells of some rows of one sample."""

    def __init__(self, rows: np.ndarray, v: np.ndarray, sigma: np.ndarray | None,
                 guess: float) -> None:
        self.rows = rows
        self.v = v  # (len(rows), nx)
        self.sigma = sigma
        self.p = guess
        self.mask: np.ndarray | None = None
        self.result: dict[str, float] = {}


class Search:
    """Bounded Gauss-Newton on a polynomial surrogate, sharing model runs between groups.

    Every model run (one :func:`granflow.solve` call at one parameter value,
    all fitted rows at once) is kept. For each group (a height, or all of
    them when ``joint``; and each run) the model rows are interpolated in
    ``p`` (``log`` of the parameter when it is positive) through the two or
    three runs nearest the group's estimate, the weighted sum of squares of
    that interpolant is minimised exactly (roots of a cubic) inside the
    bounds, no farther than ``ext`` beyond the runs, and the model is run
    next at the estimate farthest from any run. A group has converged when a
    run lies within ``xtol`` of its estimate (or, with a quadratic surrogate,
    within a tenth of its standard error), so its residuals there are the
    model's own.
    """

    def __init__(self, ev: Model, heights: np.ndarray, lo: float, hi: float,
                 xtol: float = 1e-4, max_runs: int = 40, ext: float = 0.5) -> None:
        self.ev, self.heights = ev, heights
        self.log = lo > 0
        self.lo, self.hi = lo, hi
        self.plo, self.phi = self.to_p(lo), self.to_p(hi)
        self.xtol, self.max_runs, self.ext = xtol, max_runs, ext
        self.points: list[float] = []
        self.runs: list[np.ndarray] = []

    def to_p(self, value: float) -> float:
        return math.log(value) if self.log else (value - self.lo) / (self.hi - self.lo)

    def to_value(self, p: float) -> float:
        return math.exp(p) if self.log else self.lo + p * (self.hi - self.lo)

    def run(self, p: float) -> None:
        p = min(max(p, self.plo), self.phi)
        if self.points and min(abs(q - p) for q in self.points) < 1e-3 * self.xtol:
            return
        self.runs.append(self.ev.rows(self.heights, self.to_value(p)))
        self.points.append(p)

    def _vectors(self, g: Group, k: int) -> np.ndarray:
        return self.runs[k][g.rows][g.mask]

    def update(self, g: Group) -> float:
        """Refresh ``g``'s estimate; return its distance to the nearest run over its tolerance."""
        if g.mask is None:
            first = self.runs[0][g.rows]
            mask = np.isfinite(g.v) & np.isfinite(first)
            if g.sigma is not None:
                mask &= np.isfinite(g.sigma)
            if int(mask.sum()) < 2:
                msg = (
                    f"fit_b: fewer than two cells where both the data and model "
                    f"{self.ev.model!r} are finite at z = {self.heights[g.rows].tolist()} m"
                )
                raise FitError(msg)
            g.mask = mask
        y = g.v[g.mask]
        w = 1.0 / g.sigma[g.mask] if g.sigma is not None else np.ones(y.size)
        pts = np.asarray(self.points)
        near = np.argsort(np.abs(pts - g.p), kind="stable")[: min(3, pts.size)]
        p0 = pts[near[0]]
        m0 = np.nan_to_num(self._vectors(g, near[0]))
        a, b, c = m0, np.zeros_like(m0), np.zeros_like(m0)
        if near.size >= 2:
            p1 = pts[near[1]]
            m1 = np.nan_to_num(self._vectors(g, near[1]))
            f01 = (m1 - m0) / (p1 - p0)
            b = f01
            if near.size == 3:
                p2 = pts[near[2]]
                m2 = np.nan_to_num(self._vectors(g, near[2]))
                f012 = ((m2 - m1) / (p2 - p1) - f01) / (p2 - p0)
                b, c = f01 - f012 * (p1 - p0), f012
        A, B, C = w * (a - y), w * b, w * c
        tlo = max(self.plo, pts.min() - self.ext) - p0
        thi = min(self.phi, pts.max() + self.ext) - p0
        coeffs = [4 * C @ C, 6 * B @ C, 2 * (B @ B + 2 * A @ C), 2 * A @ B]  # S'(t)
        cand = [tlo, thi]
        if np.any(np.abs(coeffs) > 0):
            roots = np.roots(np.trim_zeros(np.asarray(coeffs), "f")) if any(coeffs[:3]) else []
            cand += [float(r.real) for r in np.atleast_1d(roots)
                     if abs(r.imag) <= 1e-9 * (1 + abs(r.real)) and tlo <= r.real <= thi]

        def S(t: float) -> float:
            e = A + B * t + C * t * t
            return float(e @ e)

        t = min(cand, key=S)
        g.p = p0 + t
        J = B + 2 * C * t
        jj = float(J @ J)
        n = y.size
        s_min = S(t)
        s2 = 1.0 if g.sigma is not None else s_min / max(n - 1, 1)
        p_err = math.sqrt(s2 / jj) if jj > 0 else math.inf
        value = self.to_value(g.p)
        err = value * p_err if self.log else p_err * (self.hi - self.lo)
        k_near = int(np.argmin(np.abs(pts - g.p)))
        dist = float(abs(pts[k_near] - g.p))
        resid = np.nan_to_num(self._vectors(g, k_near)) - y
        span = self.phi - self.plo
        interior = (g.p - self.plo) > 1e-6 * span and (self.phi - g.p) > 1e-6 * span
        # A run within a tenth of the group's own standard error suffices once the
        # surrogate is quadratic: its error there is far below the statistical one.
        tol = max(self.xtol, 0.1 * p_err) if near.size == 3 and math.isfinite(p_err) else self.xtol
        g.result = {
            "b": value,
            "b_stderr": err,
            "rmse": float(np.sqrt(np.mean(resid**2))),
            "chi2_reduced": s_min / max(n - 1, 1) if g.sigma is not None else math.nan,
            "converged": int(dist <= tol and near.size >= 2 and interior),
            "n_cells": n,
        }
        return dist / tol if near.size >= 2 else math.inf

    def fit(self, groups: list[Group]) -> None:
        guesses = [g.p for g in groups]
        pa, pb = min(guesses), max(guesses)
        if pb - pa < 0.1:
            pa, pb = pa - 0.05, pb + 0.05
        self.run(pa)
        self.run(pb)
        cap = max(self.max_runs, 4 * len(groups))
        while True:
            dists = [self.update(g) for g in groups]
            worst = int(np.argmax(dists))
            if dists[worst] <= 1.0 or len(self.runs) >= cap:
                break
            before = len(self.runs)
            self.run(groups[worst].p)
            if len(self.runs) == before:  # already run there (clipped to a bound)
                break
