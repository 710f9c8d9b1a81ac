"""The search behind :func:`granflow.analysis.fitting.fit_b`: a surrogate Gauss-Newton.

:class:`Search` fits one parameter value per :class:`Group` (a height, or
all heights when joint; one sample of the data each), sharing every model
run between the groups: a run evaluates the model (:class:`~granflow.analysis._fitdata.Model`, one
:func:`~granflow.plugin.solve.solve` call) at one parameter value at every
fitted height.

The model row ``m(p)`` enters the residual as set by ``flow``: ``"scene"``
as it is (the scene's Q), ``"rows"`` scaled per row so that its integral
over the fitted cells equals the data's (trapezoid weights on the same
cells), ``"free"`` times a least-squares amplitude per row, fitted with
``p``. After the search, :meth:`Search.finish` linearises the estimate at
the optimum (its influence vector ``h``: ``dp = h . dy``) and states errors
with the rules of :mod:`granflow.analysis._uncertainty`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from granflow.analysis._fitdata import Model, trapezoid_weights
from granflow.analysis._rows import Z_ATOL_D
from granflow.analysis._uncertainty import (
    inflation,
    lag_system,
    pooled_rho,
    residual_correlation,
    satterthwaite,
    scatter,
    series_variance,
    window,
)
from granflow.exceptions import FitError

__all__ = ["FLOW_RATES", "Z_ATOL_D", "Group", "Search"]

#: The ``flow_rate=`` choices of :func:`~granflow.analysis.fitting.fit_b`.
FLOW_RATES = ("scene", "rows", "free")
#: Convergence tolerance in ``p`` and the model-run budget (at least 4 per group).
XTOL, MAX_RUNS = 1e-4, 40


class Group:
    """One fitted value: the masked cells of some rows of one sample.

    ``frames`` (``N, rows, x``), when given, are the samples whose mean is
    ``v`` (``average=`` in :func:`~granflow.analysis.fitting.fit_b`), with
    correlation time ``tau`` (in samples). Groups of the same ``sample``
    (one run or frame of the data) pool their residuals' correlation.
    """

    def __init__(self, rows: np.ndarray, v: np.ndarray, sigma: np.ndarray | None,
                 guess: float, frames: np.ndarray | None = None, tau: float = 1.0,
                 sample: int = 0) -> None:
        self.rows, self.sample = rows, sample
        self.v = v  # (len(rows), nx)
        self.sigma = sigma
        self.frames, self.tau = frames, tau
        self.p = guess
        self.mask: np.ndarray | None = None
        self.lin: dict[str, Any] = {}
        self.result: dict[str, float] = {}
        self.row_result: dict[str, np.ndarray] = {}


class Search:
    """Bounded Gauss-Newton on a polynomial surrogate, sharing model runs between groups.

    Every model run (one :func:`granflow.solve` call at one parameter value,
    all fitted rows at once) is kept. For each group (a height, or all of
    them when ``joint``; and each run) the model rows are interpolated in
    ``p`` (``log`` of the parameter when it is positive) through the two or
    three runs nearest the group's estimate, the weighted sum of squares of
    that interpolant is minimised inside the bounds (exactly, by the roots
    of a cubic, with the scene's flow rate; else on a grid refined by
    Brent's method), no farther than ``ext`` beyond the runs, and the model
    is run next at the estimate farthest from any run. A group has converged
    when a run lies within ``xtol`` of its estimate (or, with a quadratic
    surrogate, within a tenth of its standard error), so its residuals
    there are the model's own.
    """

    def __init__(self, ev: Model, heights: np.ndarray, lo: float, hi: float, *,
                 flow: str = "scene", xtol: float | None = None, max_runs: int | None = None,
                 ext: float = 0.5) -> None:
        self.ev, self.heights, self.flow = ev, heights, flow
        self.log = lo > 0
        self.lo, self.hi = lo, hi
        self.plo, self.phi = self.to_p(lo), self.to_p(hi)
        self.xtol = XTOL if xtol is None else xtol
        self.max_runs = MAX_RUNS if max_runs is None else max_runs
        self.ext = ext
        self.gw = trapezoid_weights(ev.xd)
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

    def _prepare(self, g: Group) -> None:
        first = self.runs[0][g.rows]
        mask = np.isfinite(g.v) & np.isfinite(first)
        if g.sigma is not None:
            mask &= np.isfinite(g.sigma)
        per_row = mask.sum(axis=1)
        need = 2 if self.flow == "scene" else 3
        if int(mask.sum()) < need or (self.flow != "scene" and int(per_row.min()) < 2):
            msg = (
                f"fit_b: fewer than {need} cells (2 per row with flow_rate={self.flow!r}) where "
                f"both the data and model {self.ev.model!r} are finite at "
                f"z = {self.heights[g.rows].tolist()} m"
            )
            raise FitError(msg)
        g.mask = mask
        ri, xi = np.nonzero(mask)
        g.lin = {"R": (ri[:, None] == np.arange(len(g.rows))[None, :]).astype(float),
                 "gw": self.gw[xi], "y": g.v[mask],
                 "w": 1.0 / g.sigma[mask] if g.sigma is not None else np.ones(ri.size)}

    def _shape(self, g: Group, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model vectors ``m`` (``..., n``) as they enter the residual, and the amplitudes."""
        L = g.lin
        R, y = L["R"], L["y"]
        if self.flow == "scene":
            return m, np.ones(m.shape[:-1] + (R.shape[1],))
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.flow == "rows":
                den = (m * L["gw"]) @ R
                amp = ((y * L["gw"]) @ R) / den
            else:
                w2 = L["w"] ** 2
                den = (w2 * m * m) @ R
                amp = ((w2 * m * y) @ R) / den
        amp = np.where(den > 0, amp, np.nan)
        return m * (amp @ R.T), amp

    def _minimise(self, g: Group, a: np.ndarray, b: np.ndarray, c: np.ndarray,
                  tlo: float, thi: float) -> float:
        y, w = g.lin["y"], g.lin["w"]
        if self.flow == "scene":  # S(t) is a quartic: its minimum among the roots of S'
            A, B, C = w * (a - y), w * b, w * c
            coeffs = [4 * C @ C, 6 * B @ C, 2 * (B @ B + 2 * A @ C), 2 * A @ B]
            cand = [tlo, thi]
            if np.any(np.abs(coeffs) > 0) and any(coeffs[:3]):
                roots = np.roots(np.trim_zeros(np.asarray(coeffs), "f"))
                cand += [float(r.real) for r in np.atleast_1d(roots)
                         if abs(r.imag) <= 1e-9 * (1 + abs(r.real)) and tlo <= r.real <= thi]

            def quartic(t: float) -> float:
                e = A + B * t + C * t * t
                return float(e @ e)

            return min(cand, key=quartic)

        def S(ts: np.ndarray) -> np.ndarray:
            m = a + b * ts[:, None] + c * ts[:, None] ** 2
            mu, _ = self._shape(g, m)
            s = ((w * (mu - y)) ** 2).sum(axis=-1)
            return np.where(np.isfinite(s), s, np.inf)

        ts = np.linspace(tlo, thi, 65)
        values = S(ts)
        k = int(np.argmin(values))
        lo_t, hi_t = ts[max(k - 1, 0)], ts[min(k + 1, ts.size - 1)]
        if hi_t <= lo_t:
            return float(ts[k])
        from scipy.optimize import minimize_scalar  # lazy: import granflow stays light

        best = minimize_scalar(lambda t: float(S(np.array([t]))[0]), bounds=(lo_t, hi_t),
                               method="bounded", options={"xatol": 1e-10 * (1 + abs(hi_t))})
        return float(best.x) if float(best.fun) <= float(values[k]) else float(ts[k])

    def _linearise(self, g: Group, a: np.ndarray, b: np.ndarray, c: np.ndarray,
                   t: float) -> None:
        L = g.lin
        R, y, w, gw = L["R"], L["y"], L["w"], L["gw"]
        n, K = y.size, R.shape[1]
        m, dm = a + b * t + c * t * t, b + 2 * c * t
        mu, amp = self._shape(g, m)
        if self.flow == "scene":
            J = dm[:, None]
        elif self.flow == "rows":
            with np.errstate(divide="ignore", invalid="ignore"):
                fm, dfm = (m * gw) @ R, (dm * gw) @ R
                J = ((amp @ R.T) * (dm - m * ((dfm / fm) @ R.T)))[:, None]
        else:
            J = np.column_stack([(amp @ R.T) * dm, m[:, None] * R])
        Jw = J * w[:, None]
        H = Jw.T @ Jw
        ok = bool(np.all(np.isfinite(H))) and H[0, 0] > 0
        if ok:
            try:
                G = np.linalg.solve(H, (Jw * w[:, None]).T)  # (P, n): d(params) = G dy
            except np.linalg.LinAlgError:
                ok = False
        if not ok:
            G = np.full((J.shape[1], n), np.nan)
        h = G[0]
        if self.flow == "rows":  # the normalisation is a linear function of the data too
            with np.errstate(divide="ignore", invalid="ignore"):
                corr = ((h * m) @ R) / ((m * gw) @ R)
            h = h - gw * (corr @ R.T)
        dof = max(n - 1 - (0 if self.flow == "scene" else K), 1)
        L.update(m=m, mu=mu, amp=amp, G=G, h=h, dof=dof, J=J,
                 s_min=float(((w * (mu - y)) ** 2).sum()))

    def update(self, g: Group) -> float:
        """Refresh ``g``'s estimate; return its distance to the nearest run over its tolerance."""
        if g.mask is None:
            self._prepare(g)
        pts = np.asarray(self.points)
        near = np.argsort(np.abs(pts - g.p), kind="stable")[: min(3, pts.size)]
        key = tuple(int(k) for k in near)
        if g.lin.get("near") == key:  # the same surrogate: the same estimate
            return float(g.lin["dist_over_tol"])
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
        tlo = max(self.plo, pts.min() - self.ext) - p0
        thi = min(self.phi, pts.max() + self.ext) - p0
        t = self._minimise(g, a, b, c, tlo, thi)
        g.p = p0 + t
        self._linearise(g, a, b, c, t)
        L = g.lin
        s2 = 1.0 if g.sigma is not None else L["s_min"] / L["dof"]
        var = s2 * float(((L["h"] / L["w"]) ** 2).sum())
        p_err = math.sqrt(var) if math.isfinite(var) else math.inf
        k_near = int(np.argmin(np.abs(pts - g.p)))
        dist = float(abs(pts[k_near] - g.p))
        span = self.phi - self.plo
        interior = (g.p - self.plo) > 1e-6 * span and (self.phi - g.p) > 1e-6 * span
        # A run within a tenth of the group's own standard error suffices once the
        # surrogate is quadratic: its error there is far below the statistical one.
        tol = max(self.xtol, 0.1 * p_err) if near.size == 3 and math.isfinite(p_err) else self.xtol
        ratio = dist / tol if near.size >= 2 else math.inf
        L.update(k_near=k_near, p_err_white=p_err, interior=interior, near=key,
                 dist_over_tol=ratio, converged=int(dist <= tol and near.size >= 2 and interior))
        return ratio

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
        # residual correlation along x: pooled over the groups of one sample (its rows)
        by_sample: dict[int, list[Group]] = {}
        for g in groups:
            by_sample.setdefault(g.sample, []).append(g)
        for members in by_sample.values():
            noise = self._rho_x(members)
            for g in members:
                self.finish(g, noise)

    # -- stated errors ---------------------------------------------------------------

    def _grid(self, g: Group, vec: np.ndarray) -> np.ndarray:
        assert g.mask is not None
        out = np.full(g.mask.shape, np.nan)
        out[g.mask] = vec
        return out

    def _variance(self, g: Group, h: np.ndarray, sig: np.ndarray, chi2: float,
                  noise: tuple[float, np.ndarray, np.ndarray]) -> tuple[float, float]:
        """Stated and white variance of the linear estimate ``h . y``.

        ``noise`` is ``(ratio, rho)`` of :meth:`_rho_x` (the understatement of
        correlated residuals' variance and their correlation along x), used
        without ``frames``: the variance is the white one times
        ``max(1, chi2 ratio h K h / h h)``. With frames the random part is the
        frames' own, scaled by ``chi2`` only where that exceeds 1 by more than
        twice its noise ``sqrt(2 / dof)`` (the frames' scatter already holds
        the noise; estimated weights bias chi2 a little above 1). ``chi2`` is the group's
        own reduced chi-squared (NaN when unweighted: the white variance then
        uses the residual scatter already).
        """
        hs = h * sig
        white = float(hs @ hs)
        if g.frames is not None:
            assert g.mask is not None
            dev = np.nan_to_num(g.frames[:, g.mask] - g.lin["y"])
            var = series_variance(dev @ h, g.tau)
            # the frames measure the noise; chi2 beyond its own noise shows a misfit
            misfit = math.isfinite(chi2) and chi2 > 1.0 + 2.0 * math.sqrt(2.0 / g.lin["dof"])
            return var * (chi2 if misfit else 1.0), white
        ratio, rho, _ = noise
        factor = inflation(np.nan_to_num(self._grid(g, hs)), rho) * ratio
        if math.isfinite(chi2):
            factor *= chi2
        return white * max(1.0, factor), white

    def _rho_x(self, members: list[Group]) -> tuple[float, np.ndarray, np.ndarray]:
        """Variance ratio and correlation along x of the noise behind ``members``' residuals.

        The lags used are the leading ones whose raw pooled correlation is
        significant; the values then come from
        :func:`~granflow.analysis._uncertainty.residual_correlation`, which
        undoes the bias of the fitted directions; the third value is its
        ``theta``. Each member keeps its own lag system (``lin["lags"]``) for
        the degrees of freedom of its error (:func:`satterthwaite`).
        """
        parts, grids = [], []
        for g in members:
            L = g.lin
            assert g.mask is not None
            sig = 1.0 / L["w"] if g.sigma is not None else math.sqrt(L["s_min"] / L["dof"])
            e = (L["mu"] - L["y"]) / sig
            grids.append(self._grid(g, e))
            cols = [L["J"] * L["w"][:, None]]
            if self.flow == "rows":
                cols.append((L["w"] * L["m"])[:, None] * L["R"])
            basis = np.column_stack(cols)
            basis = basis[:, np.all(np.isfinite(basis), axis=0)]
            U = np.linalg.qr(basis)[0] if basis.shape[1] else np.zeros((e.size, 0))
            parts.append((e, g.mask, U))
        grid = np.concatenate(grids, axis=0)
        rho, pairs = pooled_rho(grid, max(1, grid.shape[-1] // 4))
        lags = window(rho, pairs)[0].size
        ratio, corr, theta = residual_correlation(parts, lags)
        for g, part in zip(members, parts, strict=True):
            g.lin["lags"] = lag_system([part], corr.size)[0] if corr.size else None
        return ratio, corr, theta

    def finish(self, g: Group, noise: tuple[float, np.ndarray, np.ndarray]) -> None:
        """State ``g``'s results: the fitted value, honest errors, the flux diagnostics.

        ``noise`` is the residuals' variance and correlation along x (:meth:`_rho_x`).
        """
        L = g.lin
        R, y, w, gw = L["R"], L["y"], L["w"], L["gw"]
        n, K = y.size, R.shape[1]
        weighted = g.sigma is not None
        chi2 = L["s_min"] / L["dof"] if weighted else math.nan
        sig = 1.0 / w if weighted else np.full(n, math.sqrt(L["s_min"] / L["dof"]))
        var, white = self._variance(g, L["h"], sig, chi2, noise)
        p_err = math.sqrt(var) if math.isfinite(var) and var >= 0 else math.inf
        value = self.to_value(g.p)
        err = value * p_err if self.log else p_err * (self.hi - self.lo)
        # the data's flux against the model's on the same cells; its error from the
        # data alone (a flux mismatch, absorbed into the fit, must not hide itself)
        with np.errstate(divide="ignore", invalid="ignore"):
            fm, fd = (L["m"] * gw) @ R, (y * gw) @ R
            ratio = fd / fm
        sig_a, scale_a = scatter(self._grid(g, y), self._grid(g, 1.0 / w) if weighted else None)
        sig_a = sig_a[g.mask]
        white_noise = (1.0, np.zeros(0), np.ones(1))
        ratio_err = np.array([math.sqrt(self._variance(g, gw * R[:, r] / fm[r], sig_a,
                                                       scale_a[r], white_noise)[0])
                              for r in range(K)])
        if self.flow == "scene":
            amp, amp_err = np.ones(K), np.zeros(K)
        elif self.flow == "rows":
            amp, amp_err = ratio, ratio_err
        else:
            amp = L["amp"]
            amp_err = np.array([math.sqrt(self._variance(g, L["G"][1 + r], sig, chi2, noise)[0])
                                for r in range(K)])
        if g.frames is not None:
            dof = max(1.0, g.frames.shape[0] / g.tau - 1.0)
        elif L.get("lags") is not None:  # correlated residuals: Satterthwaite
            assert g.mask is not None
            dof = satterthwaite(g.mask, L["lags"], np.nan_to_num(self._grid(g, L["h"] * sig)),
                                noise[2])
            dof = max(1.0, dof) if math.isfinite(dof) else float(L["dof"])
        else:  # white residuals: a known error, or one scaled by a chi2 of dof degrees
            dof = math.inf if weighted and not chi2 > 1.0 else float(L["dof"])
        k_near = L["k_near"]
        mu_run, _ = self._shape(g, np.nan_to_num(self._vectors(g, k_near)))
        g.result = {
            "b": value,
            "b_stderr": err,
            "rmse": float(np.sqrt(np.mean((mu_run - y) ** 2))),
            "chi2_reduced": chi2,
            "converged": L["converged"],
            "at_bound": int(not L["interior"]),
            "n_cells": n,
            "stderr_scale": math.sqrt(var / white) if white > 0 and math.isfinite(var)
            else math.nan,
            "n_eff": g.frames.shape[0] / g.tau if g.frames is not None else math.nan,
            "stderr_dof": dof,
        }
        g.row_result = {"flux": fd, "flux_ratio": ratio, "flux_ratio_stderr": ratio_err,
                        "amplitude": amp, "amplitude_stderr": amp_err}
