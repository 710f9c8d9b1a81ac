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
(:class:`granflow.analysis._search.Search`, a Gauss-Newton iteration on a
polynomial surrogate of the model's rows in ``log(parameter)``). A
two-height fit on the paper's silo takes about four model runs. The start
is the variance of the data (``b ~ (<x^2>_v - W^2/12) / (2 z)``). Standard
errors come from the Jacobian at the optimum: absolute when the fit is
weighted, scaled by the residuals otherwise.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import xarray as xr

from granflow._version import __version__
from granflow.analysis._search import Z_ATOL_D, Group, Model, Search, start_value
from granflow.analysis.checks import require_kind, require_scene
from granflow.core.provenance import append_history, params_to_json
from granflow.core.scene import Scene
from granflow.core.schema import COORDS
from granflow.exceptions import FitError, ParameterError, SchemaError
from granflow.plugin.solve import solve

__all__ = ["fit_b", "predict"]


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
            units = spec.units or "the parameter units"
            msg = f"bounds must be (low, high) in {units}, got {bounds!r}"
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
    atol = Z_ATOL_D * scene.grain_diameter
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
            msg = (f"{what}: the row z={float(zi)!r} m has no flow (v is 0 or NaN everywhere); "
                   "choose rows with flow")
            raise FitError(msg)
        if zd[k] <= 0.0:
            msg = (f"{what}: z={float(zi)!r} m is the orifice plane, where v does not depend on "
                   "the model parameter")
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
        msg = ("fit_b() needs the variable 'v' in the field dataset "
               f"(variables: {list(ds.data_vars)})")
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
    ev = Model(model, scene, spec.name, fixed, xd)
    search = Search(ev, heights, lo, hi)
    row_sets = [np.arange(heights.size)] if joint else [np.array([i]) for i in range(heights.size)]
    groups: list[list[Group]] = []
    for s in range(v.shape[0]):
        vs = v[s][idx]
        ss = None if sigma is None else sigma[s][idx]
        groups.append([])
        for rows in row_sets:
            guess = start_value(vs[rows], xd, heights[rows], scene, lo, hi)
            groups[-1].append(Group(rows, vs[rows], None if ss is None else ss[rows],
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
        if abs(float(b["z"][k]) - zf[0]) > Z_ATOL_D * scene.grain_diameter:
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
