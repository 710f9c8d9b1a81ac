"""Fitting a model's parameter to a measured field: :func:`fit_b` and :func:`predict`.

The paper's procedure: run the model in the same geometry as the data (the
scene stored in the dataset's attributes), at exactly the heights being
fitted, and choose the parameter (the kinematic ``b``, the nonlinear
``b_star``, or a third-party model's fit parameter) that minimises the
least-squares misfit of ``v(x)``, weighted by the standard error
``v_std / sqrt(count)`` when the dataset carries both. The model is always
called through :func:`granflow.solve` (the registry), evaluated on its own
``x`` grid and interpolated linearly onto the data's ``x``; data cells
outside the model's walls are left out. Heights between cell rows are
interpolated linearly in ``z`` (:mod:`granflow.analysis._rows`).

The search is bounded and shares model runs: each run evaluates the model
at one parameter value at every fitted height (one :func:`granflow.solve`
call), and every height and every sample of the data uses every model run
(:class:`granflow.analysis._search.Search`, a Gauss-Newton iteration on a
polynomial surrogate of the model's rows in ``log(parameter)``). A
two-height fit on the paper's silo takes about four model runs. The start
is the variance of the data (``b ~ (<x^2>_v - W^2/12) / (2 z)``). How the
flow rate enters and how errors are stated: see :func:`fit_b`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import xarray as xr

from granflow._version import __version__
from granflow.analysis import _fitdata as fd
from granflow.analysis._fitdata import Model, start_value
from granflow.analysis._rows import Z_ATOL_D, check_plan, match_heights, nearest_rows, plan_rows
from granflow.analysis._search import FLOW_RATES, Group, Search
from granflow.analysis._uncertainty import SIGMA_FLOOR
from granflow.analysis.checks import require_kind, require_scene
from granflow.core.provenance import append_history, params_to_json
from granflow.core.scene import Scene
from granflow.exceptions import FitError, ParameterError, SchemaError
from granflow.plugin.solve import solve

__all__ = ["fit_b", "match_heights", "predict"]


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


def _options(ds: xr.Dataset, flow_rate: Any, average: Any) -> tuple[str, tuple[str, ...]]:
    if not isinstance(flow_rate, str) or flow_rate not in FLOW_RATES:
        msg = f"flow_rate must be one of {', '.join(map(repr, FLOW_RATES))}, got {flow_rate!r}"
        raise ParameterError(msg)
    other = [dim for dim in ds["v"].dims if dim not in ("z", "x")]
    if average is None:
        return flow_rate, ()
    names = (average,) if isinstance(average, str) else tuple(average) \
        if isinstance(average, (list, tuple)) else None
    if not names or any(n not in other for n in names):
        msg = (f"average must name dims of v to average over, among {other or '(none)'}, "
               f"got {average!r}")
        raise ParameterError(msg)
    return flow_rate, tuple(dict.fromkeys(names))


def fit_b(
    ds: xr.Dataset,
    z: float | Sequence[float] | None = None,
    *,
    model: str = "kinematic",
    joint: bool = False,
    bounds: Sequence[float] | None = None,
    flow_rate: str = "scene",
    average: str | Sequence[str] | None = None,
    **fixed_params: Any,
) -> xr.Dataset:
    """Fit a model's parameter to ``v(x)`` of a field at each height.

    Parameters
    ----------
    ds : Dataset
        Field dataset with its scene attributes; ``run`` (and ``time``) dims
        are fitted separately unless averaged (``average``). ``v_std`` with
        ``count`` weight the fit by the standard error ``v_std / sqrt(count)``.
    z : float or sequence of float, optional
        Heights to fit (m); default every row above ``z = 0`` with flow. A
        height between two cell rows is interpolated linearly in ``z``
        between them (standard errors propagated); ``z_row_distance`` reports
        how far each height is from a row. Heights outside the rows are refused.
    model : str
        A registered backend that declares a fit parameter
        (``backend.fit_parameters()``, e.g. ``b`` of ``kinematic``).
    joint : bool
        Fit one value across all heights instead of one per height.
    bounds : (low, high), optional
        Search interval in the parameter's units (m for ``b``); default the
        parameter's declared bounds, else ``(0.01 d, 100 d)``.
    flow_rate : {"scene", "rows", "free"}
        How the flow rate enters. ``"scene"`` (default, the paper's
        procedure): the model runs with the scene's Q, so ``b`` shapes *and*
        scales the profile, and a flux mismatch between data and scene is
        absorbed into ``b``. It is therefore checked: where the data's flux
        over the fitted cells and the model's over the same cells differ by
        more than three of the row's standard errors (and more than 0.1 %),
        ``flux_mismatch`` is 1 and a GranflowWarning says so. ``"rows"``:
        each model row is scaled to the row's measured flux ``integral v dx``
        (trapezoid over the fitted cells), so ``b`` fits the shape alone.
        ``"free"``: an amplitude per row is fitted with ``b`` (least squares).
        Both assume the model is linear in Q (true of ``kinematic`` and
        ``nonlinear``, whose ``v* = Q / L``); each costs one degree of freedom
        per row, and its error enters ``b_stderr``.
    average : str or sequence of str, optional
        ``"time"``, ``"run"`` or both: fit the mean over these dims, weighted
        and with errors from the frames' own scatter (``v_std``/``count`` are
        not used). Frames in time are correlated: their pooled autocorrelation
        gives a correlation time ``tau`` and the error of ``n_eff = N / tau``
        independent frames (block averaging). Runs are independent blocks.
    **fixed_params
        Other parameters of the model, held fixed (e.g. ``method``, ``nx``).

    Returns
    -------
    Dataset
        Per fitted value, on ``(z, run?, time?)`` (no ``z`` when ``joint``):
        ``b`` (the fitted value, in the parameter's units), ``b_stderr``,
        ``rmse`` (m s-1, unweighted), ``chi2_reduced`` (weighted fits; NaN
        when unweighted, with a ``comment``), ``converged`` and ``at_bound``
        (int8 flags; a fit at a bound or not converged warns),
        ``stderr_scale`` (the stated error over the plain Jacobian error),
        ``stderr_dof`` (the error's own degrees of freedom: ``b +- t b_stderr``
        with the Student quantile ``t`` for them has the stated probability;
        inf for a known error), ``n_cells`` and, with ``average``, ``n_eff``. Per row, on
        ``(z, ...)``: ``flux`` (the data's trapezoid ``integral v dx`` over
        the fitted cells, m2 s-1), ``flux_ratio`` (over the model's on the
        same cells) and ``flux_ratio_stderr``, ``flux_mismatch`` (int8),
        ``amplitude`` (1, the flux ratio, or the fitted amplitude) and
        ``amplitude_stderr``; ``z_row_distance`` (m). Provenance attributes
        ``granflow_model``, ``granflow_params`` (fixed parameters, JSON),
        ``granflow_fit_parameter``, ``granflow_fit_flow_rate``,
        ``granflow_fit_nfev`` (model runs), ``granflow_version``, ``history``
        and the scene.

    Notes
    -----
    Stated errors (calibrated in ``tests/analysis/test_fit_coverage.py``:
    white noise, frames sharing noise, smooth and systematic misfit): the
    Jacobian error at the optimum, absolute when weighted, from the residual
    scatter otherwise; multiplied by ``sqrt(chi2_reduced)`` when that exceeds
    1 (misfit) and by the variance inflation of residuals correlated along
    ``x`` (significant lags only); with ``average="time"`` the random part
    comes from the frames' correlated scatter instead, and the chi-squared
    scales it only beyond its own noise. Cells with zero or missing spread
    get their row's median standard error, no cell less than 0.2 of it
    (``granflow.analysis._uncertainty``). The flux check's error comes
    from the data alone (second differences), never from the fit it checks.
    A ``count`` of correlated samples (particle steps in consecutive frames)
    understates errors; the chi-squared scaling absorbs it when the field
    has enough cells, or give frames and ``average="time"``.

    Raises
    ------
    SchemaError
        Not a field dataset, no scene attributes, a height outside the rows
        (the message names the nearest), or negative ``v_std``/``count``.
    FitError
        A requested row has no flow, or the model declares no fit parameter.
    ModelNotFoundError, ParameterError
        Unknown model, or bad fixed parameters, bounds, ``flow_rate`` or ``average``.

    Examples
    --------
    >>> import granflow
    >>> scene = granflow.scenes.choi2005("silo")
    >>> d = scene.grain_diameter
    >>> field = granflow.solve(scene, model="kinematic", b=1.3 * d)
    >>> fit = granflow.fit_b(field)
    >>> [round(float(b / d), 2) for b in fit["b"]]
    [1.3, 1.3]
    """
    t0 = time.perf_counter()
    what = "fit_b()"
    require_kind(ds, "field", what)
    scene = require_scene(ds, what)
    if "v" not in ds.data_vars:
        msg = ("fit_b() needs the variable 'v' in the field dataset "
               f"(variables: {list(ds.data_vars)})")
        raise SchemaError(msg)
    flow, avg = _options(ds, flow_rate, average)
    backend = _backend(model)
    spec = _fit_parameter(backend, model, fixed_params)
    lo, hi = _bounds(spec, scene, bounds)
    checked = backend.check_params({**fixed_params, spec.name: 0.5 * (lo + hi)})
    fixed = dict(fixed_params)
    d = scene.grain_diameter
    zd = np.asarray(ds["z"].values, dtype=float)
    if z is None:
        want = zd[match_heights(ds, None, scene, what)]
    else:
        want = plan_rows(zd, z, d, what).z
        want = np.unique(want)
        want = want[np.concatenate([[True], np.diff(want) > Z_ATOL_D * d])]
    plan = plan_rows(zd, want, d, what)
    v5, other = fd.samples(ds, "v", avg)
    vrows = plan.values(v5)  # (sample, run, time, heights, x)
    check_plan(plan, vrows, d, what)
    heights = plan.z
    framed: list[tuple[np.ndarray, float]] | None = None
    sigma: np.ndarray | None
    if avg:
        vmean, sigma, framed = fd.average(plan, vrows, avg, what)
    else:
        vmean, sigma = vrows[:, 0, 0], fd.weights(ds, plan, vrows, what)
    xd = np.asarray(ds["x"].values, dtype=float)
    search = Search(Model(model, scene, spec.name, fixed, xd), heights, lo, hi, flow=flow)
    row_sets = [np.arange(heights.size)] if joint else [np.array([i]) for i in range(heights.size)]
    groups: list[list[Group]] = []
    for s in range(vmean.shape[0]):
        groups.append([])
        for rows in row_sets:
            guess = start_value(vmean[s][rows], xd, heights[rows], scene, lo, hi)
            frames, tau = (framed[s][0][:, rows], framed[s][1]) if framed else (None, 1.0)
            groups[-1].append(Group(rows, vmean[s][rows],
                                    None if sigma is None else sigma[s][rows],
                                    search.to_p(guess), frames=frames, tau=tau, sample=s))
    search.fit([g for gs in groups for g in gs])
    out = fd.assemble(ds, groups, other, heights, plan.distance, joint, spec, model, avg)
    fd.report(out, heights, d, flow, sigma is not None, (lo, hi), spec.name)
    fixed_json = {k: v for k, v in checked.items() if k != spec.name}
    history = append_history(ds.attrs, (
        f"fit_b(model={model!r}, parameter={spec.name!r}, joint={bool(joint)}, "
        f"flow_rate={flow!r}, average={list(avg) or None!r}, "
        f"heights={np.round(heights, 6).tolist()})"))
    out.attrs = {k: val for k, val in ds.attrs.items() if k.startswith("scene_")}
    out.attrs.update(
        {
            "Conventions": "CF-1.10",
            "granflow_result": "fit_b",
            "granflow_model": model,
            "granflow_params": params_to_json(fixed_json),
            "granflow_fit_parameter": spec.name,
            "granflow_fit_units": spec.units or "1",
            "granflow_fit_method": "bounded Gauss-Newton on a polynomial surrogate"
            + (" in log(parameter)" if lo > 0 else "") + ", model runs shared across heights",
            "granflow_fit_flow_rate": flow,
            "granflow_fit_average": ",".join(avg),
            "granflow_fit_errors": (
                "Jacobian error x sqrt(max(1, chi2_reduced)) x correlation inflation along x"
                if not avg else "error of the mean of the frames' projections over N / tau "
                "independent frames x sqrt(max(1, chi2_reduced))"),
            "granflow_fit_sigma_floor": SIGMA_FLOOR,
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
    flow_rate: str = "scene",
    average: str | Sequence[str] | None = None,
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
        Height(s) where the parameter is fitted (m); between cell rows they
        are interpolated as in :func:`fit_b`.
    z_to : float or sequence of float
        Height(s) to predict (m), anywhere in the container.
    model, bounds, flow_rate, average, **fixed_params
        As for :func:`fit_b`. The predicted profile carries the scene's Q
        whatever ``flow_rate`` the fit used.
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
        fit = fit_b(ds, zf.tolist() if joint else float(zf[0]), model=model, joint=joint,
                    bounds=bounds, flow_rate=flow_rate, average=average, **fixed_params)
    else:
        model = str(fit.attrs.get("granflow_model", model))
    pname = str(fit.attrs.get("granflow_fit_parameter", "b"))
    b = fit["b"]
    b_err = fit["b_stderr"]
    if "z" in b.dims:
        zfit = np.asarray(b["z"].values, dtype=float)
        k = int(np.argmin(np.abs(zfit - zf[0])))
        d = scene.grain_diameter
        if abs(float(zfit[k]) - zf[0]) > Z_ATOL_D * d:
            msg = (f"predict(): the fit given has no height z_from={float(zf[0])!r} m; "
                   f"{nearest_rows(zfit, float(zf[0]), d)} of the fit")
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
