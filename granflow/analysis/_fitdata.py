"""Inputs and outputs of :func:`granflow.analysis.fitting.fit_b`.

:class:`Model` evaluates a backend at the fitted heights on the data's
``x``; :func:`start_value` is the start from the data's variance (the
no-wall Kinematic Model). :func:`samples` arranges a variable as
``(sample, run, time, z, x)``; :func:`weights` turns ``v_std``/``count``
into safe cell standard errors (``granflow.analysis._uncertainty``), or
says why the fit is unweighted;
:func:`average` builds the mean rows, their errors and the frames for
``average=``; :func:`assemble` builds the result dataset and :func:`report`
issues its warnings (bounds, convergence, flux mismatch, NaN chi-squared).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import xarray as xr

from granflow.analysis._rows import Z_ATOL_D, nearest_rows
from granflow.analysis._uncertainty import (
    FLUX_NSIGMA,
    FLUX_RTOL,
    MIN_FRAMES,
    cell_sigma,
    frame_tau,
    regularise,
    smooth_along_x,
)
from granflow.core.scene import Scene
from granflow.core.schema import COORDS
from granflow.exceptions import FitError, GranflowWarning, ParameterError
from granflow.plugin.solve import solve

__all__ = ["Model", "assemble", "average", "report", "samples", "start_value",
           "trapezoid_weights", "warn", "weights", "where"]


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
        off = np.abs(zm[pick] - heights)
        d = self.scene.grain_diameter
        if float(off.max()) > Z_ATOL_D * d:
            k = int(np.argmax(off))
            msg = (
                f"fit_b: model {self.model!r} did not return the requested height "
                f"z={float(heights[k])!r} m ({nearest_rows(zm, float(heights[k]), d)} of its "
                "output)"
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


def trapezoid_weights(x: np.ndarray) -> np.ndarray:
    """Weights ``w`` with ``sum w f`` the trapezoid integral over ``x`` (m)."""
    w = np.zeros(x.size)
    if x.size == 1:
        return np.ones(1)
    dx = np.diff(x)
    w[:-1] += 0.5 * dx
    w[1:] += 0.5 * dx
    return w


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


def samples(ds: xr.Dataset, name: str, avg: tuple[str, ...]) -> tuple[np.ndarray, list[str]]:
    """``ds[name]`` as ``(sample, run, time, z, x)``: kept dims, then the averaged ones."""
    da = ds[name]
    kept = [str(dim) for dim in da.dims if dim not in ("z", "x") and dim not in avg]
    order = kept + [dim for dim in ("run", "time") if dim in avg]
    arr = np.asarray(da.transpose(*order, "z", "x").values, dtype=float)
    r = da.sizes["run"] if "run" in avg else 1
    t = da.sizes["time"] if "time" in avg else 1
    return arr.reshape((-1, r, t, da.sizes["z"], da.sizes["x"])), kept


def warn(msg: str) -> None:
    warnings.warn(msg, GranflowWarning, stacklevel=4)  # caller of fit_b


def where(heights: np.ndarray, rows: np.ndarray, d: float) -> str:
    zs = sorted({round(float(heights[k]) / d, 2) for k in rows})
    more = f" and {len(zs) - 4} more" if len(zs) > 4 else ""
    return "z = " + ", ".join(f"{z:g} d" for z in zs[:4]) + more


def weights(ds: xr.Dataset, plan: Any, vrows: np.ndarray, what: str) -> np.ndarray | None:
    """Safe cell standard errors at the planned rows, or None (unweighted, said so)."""
    has_std, has_cnt = "v_std" in ds.data_vars, "count" in ds.data_vars
    if has_std != has_cnt:
        warn(f"{what}: the field has {'v_std' if has_std else 'count'} without "
              f"{'count' if has_std else 'v_std'}; the standard error v_std / sqrt(count) needs "
              "both, so the fit is unweighted (errors from the residual scatter)")
    if not (has_std and has_cnt):
        return None
    std, _ = samples(ds, "v_std", ())
    cnt, _ = samples(ds, "count", ())
    raw = cell_sigma(std[:, 0, 0], cnt[:, 0, 0], what)
    sig = regularise(plan.sigmas(raw), vrows[:, 0, 0])
    if (np.isfinite(vrows[:, 0, 0]) & ~np.isfinite(sig)).any():
        warn(f"{what}: v_std / sqrt(count) gives no usable standard error (v_std zero or NaN, "
              "or count 0, in every cell) in some fitted row; the fit is unweighted "
              "(chi2_reduced is NaN, errors from the residual scatter)")
        return None
    return sig


def average(plan: Any, vrows: np.ndarray, avg: tuple[str, ...], what: str,
             ) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, float]]]:
    """Mean rows, their standard errors and per sample (frames, tau) for ``average=``."""
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        frames = np.nanmean(vrows, axis=2) if "run" in avg else vrows[:, 0]
        n = frames.shape[1]
        if n < MIN_FRAMES:
            msg = (f"{what}: average={list(avg)!r} needs at least {MIN_FRAMES} "
                   f"{'runs' if 'run' in avg else 'frames'}, got {n}")
            raise ParameterError(msg)
        mean = np.nanmean(frames, axis=1)
        spread = np.nanstd(frames, axis=1, ddof=1)
        count = np.isfinite(frames).sum(axis=1)
    out, sig = [], np.empty_like(mean)
    for s in range(frames.shape[0]):
        tau, capped = frame_tau(frames[s]) if "run" not in avg else (1.0, False)
        if capped or n / tau < MIN_FRAMES:
            warn(f"{what}: the frames are correlated over {tau:.1f} frames of {n} (still "
                  f"significant at lag {n // 3}: {capped}); fewer than {MIN_FRAMES} "
                  "independent frames, so the stated errors are lower bounds")
        with np.errstate(invalid="ignore", divide="ignore"):
            # variances smoothed over 5 cells: weights from a few effective frames per
            # cell would correlate with the cells' own noise
            var = smooth_along_x(spread[s] ** 2) * tau / np.where(count[s] > 0, count[s], np.nan)
            sig[s] = np.sqrt(var)
        out.append((frames[s], tau))
    return mean, regularise(sig, mean), out


_GROUP_META = {
    "b": ("", "fitted {p} of model {m}"),
    "b_stderr": ("", "standard error of the fitted {p} (misfit and correlation included)"),
    "rmse": ("m s-1", "rms residual of v"),
    "chi2_reduced": ("1", "weighted residual sum of squares per degree of freedom"),
    "converged": ("1", "1 when the fit converged inside the bounds"),
    "at_bound": ("1", "1 when the fitted value is at a bound of the search"),
    "stderr_scale": ("1", "stated standard error over the plain Jacobian error"),
    "stderr_dof": ("1", "effective degrees of freedom of b_stderr (inf: a known error); "
                   "interval b +- t(stderr_dof) b_stderr"),
    "n_cells": ("1", "cells in the fit"),
    "n_eff": ("1", "effective number of independent frames (N / tau)"),
}
_ROW_META = {
    "flux": ("m2 s-1", "data's integral of v dx over the fitted cells (trapezoid)"),
    "flux_ratio": ("1", "data's flux over the model's on the same cells"),
    "flux_ratio_stderr": ("1", "standard error of flux_ratio"),
    "amplitude": ("1", "factor on the model's v (1: the scene's Q)"),
    "amplitude_stderr": ("1", "standard error of amplitude"),
}


def assemble(ds: xr.Dataset, groups: list[list[Any]], other: list[str], heights: np.ndarray,
              distance: np.ndarray, joint: bool, spec: Any, model: str,
              avg: tuple[str, ...]) -> xr.Dataset:
    shape_other = tuple(ds.sizes[dim] for dim in other)
    lead = () if joint else ("z",)
    units = spec.units or "1"
    out_vars: dict[str, Any] = {}
    for key, (u, long_name) in _GROUP_META.items():
        if key == "n_eff" and not avg:
            continue
        arr = np.array([[g.result[key] for g in gs] for gs in groups], dtype=float)
        arr = np.moveaxis(arr.reshape(shape_other + arr.shape[1:]), -1, 0)
        if joint:
            arr = arr[0]
        if key in ("converged", "at_bound"):
            arr = arr.astype(np.int8)
        elif key == "n_cells":
            arr = arr.astype(np.int64)
        attrs = {"units": u or units, "long_name": long_name.format(p=spec.name, m=model)}
        out_vars[key] = (lead + tuple(other), arr, attrs)
    for key, (u, long_name) in _ROW_META.items():
        arr = np.array([np.concatenate([g.row_result[key] for g in gs]) for gs in groups])
        arr = np.moveaxis(arr.reshape(shape_other + arr.shape[1:]), -1, 0)
        out_vars[key] = (("z", *other), arr, {"units": u, "long_name": long_name})
    ratio, err = out_vars["flux_ratio"][1], out_vars["flux_ratio_stderr"][1]
    with np.errstate(invalid="ignore"):
        off = np.abs(ratio - 1.0) > np.maximum(FLUX_NSIGMA * err, FLUX_RTOL)
    out_vars["flux_mismatch"] = (("z", *other), off.astype(np.int8), {
        "units": "1", "long_name": f"1 where flux_ratio differs from 1 by more than "
        f"{FLUX_NSIGMA:g} standard errors and {FLUX_RTOL:g}"})
    out_vars["z_row_distance"] = ("z", distance, {
        "units": "m", "long_name": "distance to the nearest cell row (0: on a row; else "
        "interpolated linearly between the two neighbouring rows)"})
    coords: dict[str, Any] = {dim: ds[dim] for dim in other}
    coords["z"] = ("z", heights, dict(COORDS["z"]))
    out = xr.Dataset(out_vars, coords=coords)
    if not bool(np.isfinite(out["chi2_reduced"]).any()):
        out["chi2_reduced"].attrs["comment"] = (
            "NaN: an unweighted fit (no usable v_std and count) has no chi-squared; "
            "b_stderr comes from the residual scatter")
    return out


def report(out: xr.Dataset, heights: np.ndarray, d: float, flow: str, weighted: bool,
            bounds: tuple[float, float], pname: str) -> None:
    """The warnings: bounds, convergence, flux mismatch, NaN chi-squared."""
    def rows_of(flag: xr.DataArray) -> np.ndarray:
        if "z" not in flag.dims:
            return np.arange(heights.size) if bool(flag.any()) else np.array([], dtype=int)
        return np.flatnonzero(flag.any([dim for dim in flag.dims if dim != "z"]).values)

    n = int(out["b"].size)
    at = out["at_bound"].astype(bool)
    if bool(at.any()):
        warn(f"fit_b(): {pname} stopped at a bound of ({bounds[0] / d:.3g} d, "
              f"{bounds[1] / d:.3g} d) in {int(at.sum())} of {n} fits "
              f"({where(heights, rows_of(at), d)}): that value is a bound, not a fit, and its "
              "stderr no confidence interval; widen bounds= or check the data (flagged in "
              "at_bound)")
    stuck = (out["converged"] == 0) & ~at
    if bool(stuck.any()):
        warn(f"fit_b(): the search did not converge in {int(stuck.sum())} of {n} fits "
              f"({where(heights, rows_of(stuck), d)}) within its model-run budget; flagged in "
              "converged")
    bad = out["flux_mismatch"].astype(bool)
    if flow == "scene" and bool(bad.any()):
        r = out["flux_ratio"].where(bad)
        warn(f"fit_b(): the data's flux differs from the model's with the scene's Q at "
              f"{where(heights, rows_of(bad), d)} (flux_ratio {float(r.min()):.4g} to "
              f"{float(r.max()):.4g}, beyond {FLUX_NSIGMA:g} standard errors); with "
              "flow_rate='scene' the fit puts this mismatch into the fitted value. Use "
              "flow_rate='rows' (each row's own flux) or 'free', or correct the scene's "
              "flow_rate; flagged in flux_mismatch")
    if weighted and bool(out["chi2_reduced"].isnull().any()):
        warn("fit_b(): chi2_reduced is NaN in some fits of a weighted fit: fewer cells than "
              "parameters plus one there")
