"""Fitting a model's parameter to a measured field: :func:`fit_b` and :func:`predict`.

The paper's procedure: run the model in the same geometry as the data (the
scene stored in the dataset's attributes), at exactly the heights being
fitted, and choose the parameter (the kinematic ``b``, the nonlinear
``b_star``, or a third-party model's fit parameter) that minimises the
least-squares misfit of ``v(x)``, weighted by the standard error
``v_std / sqrt(count)`` when the dataset carries both. The model is always
called through :func:`granflow.solve` (the registry), evaluated on its own
``x`` grid and interpolated linearly onto the data's ``x``; data cells
outside the model's walls are left out.

The search is bounded and shares model runs: each run evaluates the model
at one parameter value at every fitted height (one :func:`granflow.solve`
call), and every height and every ``run`` of the data uses every model run
(:class:`_Search`, a Gauss-Newton iteration on a polynomial surrogate of the
model's rows in ``log(parameter)``). A two-height fit on the paper's silo
takes about four model runs. The start is the variance of the data
(``b ~ (<x^2>_v - W^2/12) / (2 z)``). Standard errors come from the
Jacobian at the optimum: absolute when the fit is weighted, scaled by the
residuals otherwise.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import xarray as xr

from granflow._version import __version__
from granflow.analysis.checks import require_kind, require_scene
from granflow.core.provenance import append_history, params_to_json
from granflow.core.scene import Scene
from granflow.core.schema import COORDS
from granflow.exceptions import FitError, ParameterError, SchemaError
from granflow.plugin.solve import solve

__all__ = ["fit_b", "predict"]

_Z_ATOL_D = 1e-3  # heights within 1e-3 d are the same row


def _backend(model: str) -> Any:
    from granflow.plugin.manager import get_model_registry

    return get_model_registry().get(model)


def _fit_parameter(backend: Any, model: str, fixed: dict[str, Any]) -> Any:
    names = backend.fit_parameters()
    if not names:
        msg = (
            f"model {model!r} cannot be fitted: it declares no fit parameter "
            f"(ParameterSpec(..., fit=True)); its parameters: "
            f"{', '.join(p.name for p in backend.parameters) or '(none)'}"
        )
        raise FitError(msg)
    name = names[0]
    if name in fixed:
        msg = (
            f"parameter {name!r} of model {model!r} is the one fit_b fits; do not pass it "
            f"(got {name}={fixed[name]!r}); use bounds=(low, high) to limit the search"
        )
        raise ParameterError(msg)
    return backend.parameter(name)


def _bounds(spec: Any, scene: Scene, bounds: Sequence[float] | None) -> tuple[float, float]:
    d = scene.grain_diameter
    lo, hi = spec.bounds
    if bounds is None:
        lo = 1e-2 * d if lo is None else float(lo)
        hi = 1e2 * d if hi is None else float(hi)
        if spec.positive and lo <= 0:
            lo = 1e-2 * d
    else:
        try:
            lo, hi = (float(b) for b in bounds)
        except (TypeError, ValueError):
            msg = f"bounds must be (low, high) in {spec.units or 'the parameter units'}, got {bounds!r}"
            raise ParameterError(msg) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi) or (spec.positive and lo <= 0):
        msg = (
            f"bounds for {spec.name!r} must be finite with low < high"
            f"{' and low > 0' if spec.positive else ''}, got ({lo!r}, {hi!r})"
        )
        raise ParameterError(msg)
    return lo, hi


def match_heights(ds: xr.Dataset, z: Any, scene: Scene, what: str) -> np.ndarray:
    """Indices of the data rows at the requested heights (every flowing row for None)."""
    zd = np.asarray(ds["z"].values, dtype=float)
    v = ds["v"]
    other = [dim for dim in v.dims if dim not in ("z", "x")]
    flowing = (v.fillna(0.0) > 0).any("x")
    if other:
        flowing = flowing.all(other)
    flowing = np.asarray(flowing.transpose("z").values)
    if z is None:
        idx = np.flatnonzero(flowing & (zd > 0))
        if idx.size == 0:
            msg = f"{what}: no row of the field has flow above z = 0 (every v is 0 or NaN)"
            raise FitError(msg)
        return idx
    want = np.atleast_1d(np.asarray(z, dtype=float))
    atol = _Z_ATOL_D * scene.grain_diameter
    idx = []
    for zi in want:
        hit = np.flatnonzero(np.abs(zd - zi) <= atol)
        if hit.size == 0:
            msg = (
                f"{what}: z={float(zi)!r} m is not a row of the data; rows (m): "
                f"{np.round(zd, 6).tolist()}"
            )
            raise SchemaError(msg)
        k = int(hit[0])
        if not flowing[k]:
            msg = f"{what}: the row z={float(zi)!r} m has no flow (v is 0 or NaN everywhere); choose rows with flow"
            raise FitError(msg)
        if zd[k] <= 0.0:
            msg = f"{what}: z={float(zi)!r} m is the orifice plane, where v does not depend on the model parameter"
            raise FitError(msg)
        idx.append(k)
    return np.unique(np.asarray(idx, dtype=int))


def _samples(ds: xr.Dataset, name: str) -> tuple[np.ndarray, list[str], dict[str, Any]]:
    """``ds[name]`` as an array ``(sample, z, x)`` with the stacked leading dims."""
    da = ds[name]
    other = [dim for dim in da.dims if dim not in ("z", "x")]
    da = da.transpose(*other, "z", "x")
    arr = np.asarray(da.values, dtype=float).reshape((-1, da.sizes["z"], da.sizes["x"]))
    coords = {dim: ds[dim] for dim in other}
    return arr, other, coords


def _sigma(ds: xr.Dataset) -> np.ndarray | None:
    if "v_std" not in ds.data_vars or "count" not in ds.data_vars:
        return None
    std, _, _ = _samples(ds, "v_std")
    cnt, _, _ = _samples(ds, "count")
    with np.errstate(divide="ignore", invalid="ignore"):
        sig = np.where(cnt > 0, std / np.sqrt(cnt), np.nan)
    positive = sig[np.isfinite(sig) & (sig > 0)]
    if positive.size == 0:
        return None
    return np.where(np.isfinite(sig) & (sig > 0), sig, positive.min())


class _Model:
    """Evaluates ``v`` of a backend at given heights, interpolated onto the data's ``x``."""

    def __init__(self, model: str, scene: Scene, pname: str, fixed: dict[str, Any],
                 xd: np.ndarray) -> None:
        self.model, self.scene, self.pname, self.fixed, self.xd = model, scene, pname, fixed, xd

    def rows(self, heights: np.ndarray, value: float) -> np.ndarray:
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
        if off > _Z_ATOL_D * self.scene.grain_diameter:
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


def _start(v: np.ndarray, xd: np.ndarray, heights: np.ndarray, scene: Scene,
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
    b0 = float(np.median(guess)) if guess.size else math.sqrt(lo * hi) if lo > 0 else 0.5 * (lo + hi)
    return min(max(b0, lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))


class _Group:
    """One fitted value: the masked cells of some rows of one sample."""

    def __init__(self, rows: np.ndarray, v: np.ndarray, sigma: np.ndarray | None,
                 guess: float) -> None:
        self.rows = rows
        self.v = v  # (len(rows), nx)
        self.sigma = sigma
        self.p = guess
        self.mask: np.ndarray | None = None
        self.result: dict[str, float] = {}


class _Search:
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

    def __init__(self, ev: _Model, heights: np.ndarray, lo: float, hi: float,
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

    def _vectors(self, g: _Group, k: int) -> np.ndarray:
        return self.runs[k][g.rows][g.mask]

    def update(self, g: _Group) -> float:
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

    def fit(self, groups: list[_Group]) -> None:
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


def fit_b(
    ds: xr.Dataset,
    z: float | Sequence[float] | None = None,
    *,
    model: str = "kinematic",
    joint: bool = False,
    bounds: Sequence[float] | None = None,
    **fixed_params: Any,
) -> xr.Dataset:
    """Fit a model's parameter to ``v(x)`` of a field at each height.

    Parameters
    ----------
    ds : Dataset
        Field dataset with its scene attributes; ``run`` (and ``time``) dims
        are fitted separately. ``v_std`` with ``count`` weight the fit by the
        standard error ``v_std / sqrt(count)``.
    z : float or sequence of float, optional
        Heights to fit (m), each a row of ``ds``; default every row above
        ``z = 0`` with flow.
    model : str
        A registered backend that declares a fit parameter
        (``backend.fit_parameters()``, e.g. ``b`` of ``kinematic``).
    joint : bool
        Fit one value across all heights instead of one per height.
    bounds : (low, high), optional
        Search interval in the parameter's units (m for ``b``); default the
        parameter's declared bounds, else ``(0.01 d, 100 d)``.
    **fixed_params
        Other parameters of the model, held fixed (e.g. ``method``, ``nx``).

    Returns
    -------
    Dataset
        ``b`` (the fitted value, in the parameter's units), ``b_stderr``,
        ``rmse`` (m s-1, unweighted), ``chi2_reduced`` (weighted fits),
        ``converged`` (int8: 1 when the search converged inside the bounds)
        and ``n_cells``, on ``(z, run?)`` (no ``z`` when ``joint``);
        provenance attributes ``granflow_model``, ``granflow_params`` (the
        fixed parameters, JSON), ``granflow_fit_parameter``,
        ``granflow_fit_nfev`` (model runs), ``granflow_version``, ``history``
        and the scene.

    Raises
    ------
    SchemaError
        Not a field dataset, no scene attributes, or ``z`` not a row of the data.
    FitError
        A requested row has no flow, or the model declares no fit parameter.
    ModelNotFoundError, ParameterError
        Unknown model, or bad fixed parameters or bounds.
    """

    t0 = time.perf_counter()
    require_kind(ds, "field", "fit_b()")
    scene = require_scene(ds, "fit_b()")
    if "v" not in ds.data_vars:
        msg = f"fit_b() needs the variable 'v' in the field dataset (variables: {list(ds.data_vars)})"
        raise SchemaError(msg)
    backend = _backend(model)
    spec = _fit_parameter(backend, model, fixed_params)
    lo, hi = _bounds(spec, scene, bounds)
    checked = backend.check_params({**fixed_params, spec.name: 0.5 * (lo + hi)})
    fixed = dict(fixed_params)
    idx = match_heights(ds, z, scene, "fit_b()")
    heights = np.asarray(ds["z"].values, dtype=float)[idx]
    v, other, coords = _samples(ds, "v")
    sigma = _sigma(ds)
    xd = np.asarray(ds["x"].values, dtype=float)
    ev = _Model(model, scene, spec.name, fixed, xd)
    search = _Search(ev, heights, lo, hi)
    row_sets = [np.arange(heights.size)] if joint else [np.array([i]) for i in range(heights.size)]
    groups: list[list[_Group]] = []
    for s in range(v.shape[0]):
        vs = v[s][idx]
        ss = None if sigma is None else sigma[s][idx]
        groups.append([])
        for rows in row_sets:
            guess = _start(vs[rows], xd, heights[rows], scene, lo, hi)
            groups[-1].append(_Group(rows, vs[rows], None if ss is None else ss[rows],
                                     search.to_p(guess)))
    search.fit([g for gs in groups for g in gs])
    results = [[g.result for g in gs] for gs in groups]
    shape_other = tuple(ds.sizes[dim] for dim in other)
    lead = () if joint else ("z",)
    units = spec.units or "1"
    meta = {
        "b": (units, f"fitted {spec.name} of model {model}"),
        "b_stderr": (units, f"standard error of the fitted {spec.name}"),
        "rmse": ("m s-1", "rms residual of v"),
        "chi2_reduced": ("1", "weighted residual sum of squares per degree of freedom"),
        "converged": ("1", "1 when the fit converged inside the bounds"),
        "n_cells": ("1", "cells in the fit"),
    }
    out_vars = {}
    for key, (u, long_name) in meta.items():
        arr = np.array([[r[key] for r in rs] for rs in results], dtype=float)
        arr = arr.reshape(shape_other + arr.shape[1:])  # (other..., rows)
        arr = np.moveaxis(arr, -1, 0)
        if joint:
            arr = arr[0]
        if key == "converged":
            arr = arr.astype(np.int8)
        elif key == "n_cells":
            arr = arr.astype(np.int64)
        out_vars[key] = (lead + tuple(other), arr, {"units": u, "long_name": long_name})
    out_coords: dict[str, Any] = dict(coords)
    if not joint:
        out_coords["z"] = ("z", heights, dict(COORDS["z"]))
    out = xr.Dataset(out_vars, coords=out_coords)
    fixed_json = {k: v for k, v in checked.items() if k != spec.name}
    history = append_history(ds.attrs, (
        f"fit_b(model={model!r}, parameter={spec.name!r}, "
        f"joint={bool(joint)}, heights={np.round(heights, 6).tolist()})"))
    out.attrs = {k: val for k, val in ds.attrs.items() if k.startswith("scene_")}
    out.attrs.update(
        {
            "Conventions": "CF-1.10",
            "granflow_result": "fit_b",
            "granflow_model": model,
            "granflow_params": params_to_json(fixed_json),
            "granflow_fit_parameter": spec.name,
            "granflow_fit_units": units,
            "granflow_fit_method": "bounded Gauss-Newton on a polynomial surrogate"
            + (" in log(parameter)" if lo > 0 else "") + ", model runs shared across heights",
            "granflow_fit_nfev": len(search.runs),
            "granflow_fit_bounds": np.asarray([lo, hi], dtype=float),
            "granflow_fit_weighted": int(sigma is not None),
            "granflow_fit_joint": int(bool(joint)),
            "granflow_fit_heights": heights,
            "granflow_version": __version__,
            "granflow_wall_time_s": time.perf_counter() - t0,
            "history": history,
        }
    )
    return out


def predict(
    ds: xr.Dataset,
    z_from: float | Sequence[float],
    z_to: float | Sequence[float],
    *,
    model: str = "kinematic",
    bounds: Sequence[float] | None = None,
    fit: xr.Dataset | None = None,
    **fixed_params: Any,
) -> xr.Dataset:
    """The model's profile at ``z_to`` with its parameter fitted at ``z_from``.

    The paper's narrow curves: fit ``b`` at ``z1`` and see whether it predicts
    the profile at ``z2``. With several ``z_from`` one value is fitted
    jointly across them.

    Parameters
    ----------
    ds : Dataset
        Field dataset with its scene attributes.
    z_from : float or sequence of float
        Height(s) where the parameter is fitted (m), rows of ``ds``.
    z_to : float or sequence of float
        Height(s) to predict (m), anywhere in the container.
    model, bounds, **fixed_params
        As for :func:`fit_b`.
    fit : Dataset, optional
        A :func:`fit_b` result to use instead of fitting again (its ``b`` at
        ``z_from``; its ``granflow_model`` replaces ``model``).

    Returns
    -------
    Dataset
        The model's field at ``z_to`` (on the model's own grid, a
        ``run`` dim when the data has runs), with attributes
        ``granflow_fit_from_z``, ``granflow_fit_parameter``,
        ``granflow_fit_value`` and ``granflow_fit_stderr``.
    """
    require_kind(ds, "field", "predict()")
    scene = require_scene(ds, "predict()")
    zf = np.atleast_1d(np.asarray(z_from, dtype=float))
    zt = np.sort(np.atleast_1d(np.asarray(z_to, dtype=float)))
    if fit is None:
        joint = zf.size > 1
        fit = fit_b(ds, zf if joint else float(zf[0]), model=model, joint=joint, bounds=bounds,
                    **fixed_params)
    else:
        model = str(fit.attrs.get("granflow_model", model))
    pname = str(fit.attrs.get("granflow_fit_parameter", "b"))
    b = fit["b"]
    b_err = fit["b_stderr"]
    if "z" in b.dims:
        k = int(np.argmin(np.abs(b["z"].values - zf[0])))
        if abs(float(b["z"][k]) - zf[0]) > _Z_ATOL_D * scene.grain_diameter:
            msg = (
                f"predict(): the fit given has no height z_from={float(zf[0])!r} m; "
                f"its heights (m): {np.round(b['z'].values, 6).tolist()}"
            )
            raise SchemaError(msg)
        b, b_err = b.isel(z=k), b_err.isel(z=k)
    target = scene.replace(heights=tuple(float(h) for h in zt), observables=("velocity",))
    extra = list(b.dims)
    if len(extra) > 1:
        msg = f"predict supports one extra dimension (run), got {extra}"
        raise SchemaError(msg)
    if not extra:
        out = solve(target, model=model, **{pname: float(b)}, **fixed_params)
    else:
        parts = [solve(target, model=model, **{pname: float(val)}, **fixed_params)
                 for val in b.values]
        out = xr.concat(parts, dim=b[extra[0]], combine_attrs="override")
        out = out.transpose(extra[0], ...)
    out.attrs["history"] = append_history(out.attrs, (
        f"predict(model={model!r}, z_from={np.round(zf, 6).tolist()}, "
        f"z_to={np.round(zt, 6).tolist()})"))
    out.attrs.update(
        {
            "granflow_fit_from_z": zf,
            "granflow_fit_parameter": pname,
            "granflow_fit_value": np.atleast_1d(np.asarray(b.values, dtype=float)),
            "granflow_fit_stderr": np.atleast_1d(np.asarray(b_err.values, dtype=float)),
        }
    )
    return out
