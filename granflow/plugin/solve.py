"""``granflow.solve``: run a backend on a scene, validated and with provenance."""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import xarray as xr

from granflow._version import __version__
from granflow.core.provenance import append_history, params_to_json, to_json
from granflow.core.scene import Scene
from granflow.core.schema import validate
from granflow.exceptions import ModelNotFoundError, PluginError, SceneError
from granflow.plugin.catalog import backend_call, capable_models, incapable, models
from granflow.plugin.manager import get_model_registry

__all__ = ["capable_models", "models", "params_to_json", "solve", "to_json"]


def solve(scene: Scene, model: str | None = None, **params: Any) -> xr.Dataset:
    """Answer ``scene`` with a model backend.

    Parameters
    ----------
    scene : Scene
        What to model and what is asked.
    model : str, optional
        A registered backend name (see :func:`granflow.models`); ``None``
        lets the planner pick the cheapest backend that meets ``scene.tol``.
    **params
        The backend's parameters (``granflow models`` lists them with units).

    Returns
    -------
    xarray.Dataset
        A validated field or tracks dataset with provenance attributes:
        ``granflow_model``, ``granflow_params`` (JSON), ``granflow_version``,
        ``granflow_method``, ``granflow_error_estimate``,
        ``granflow_wall_time_s``, ``history``.

    Raises
    ------
    SceneError
        If ``scene`` is not a :class:`Scene`.
    ModelNotFoundError
        If no backend has that name, it is unavailable here, or it cannot
        produce the scene's observables for its geometry (the message lists
        the backends that can).
    ParameterError
        For an unknown, mistyped or out-of-bounds parameter.

    Examples
    --------
    >>> import granflow
    >>> scene = granflow.scenes.choi2005("silo")
    >>> field = granflow.solve(scene, model="kinematic", b=1.3 * scene.grain_diameter)
    >>> field.attrs["granflow_kind"], field.attrs["granflow_model"]
    ('field', 'kinematic')
    >>> sorted(field.data_vars)[:3]
    ['psi', 'u', 'v']
    """
    if not isinstance(scene, Scene):
        msg = f"scene must be a granflow.Scene, got {scene!r} of type {type(scene).__name__}"
        raise SceneError(msg)
    plan_note = ""
    if model is None:
        from granflow.plugin.planner import plan

        choice = plan(scene, **params)
        model, plan_note = choice.model, choice.explanation
    registry = get_model_registry()
    if not isinstance(model, str) or model not in registry:
        msg = (
            f"no model called {model!r}; registered: {', '.join(registry.names()) or '(none)'}"
        )
        raise ModelNotFoundError(msg)
    backend = registry.get(model)
    reason = backend.unavailable_reason()
    if reason is not None:
        raise ModelNotFoundError(reason)
    why_not = incapable(backend, scene)
    if why_not is not None:
        able = capable_models(scene)
        msg = (
            f"model {model!r} cannot answer this scene: {why_not}; models that can: "
            f"{', '.join(able) or '(none installed)'}"
        )
        raise ModelNotFoundError(msg)
    checked = backend.check_params(params)
    t0 = time.perf_counter()
    result = backend_call(model, "solve", backend.solve, scene, **checked)
    wall = time.perf_counter() - t0
    if not isinstance(result, xr.Dataset):
        msg = (
            f"model {model!r} ({registry.provider(model)}) returned {type(result).__name__}, "
            "not an xarray.Dataset"
        )
        raise PluginError(msg)
    return stamp(result, model=model, params=checked, wall_time=wall, plan=plan_note)


def stamp(
    result: xr.Dataset,
    *,
    model: str,
    params: Mapping[str, Any],
    wall_time: float,
    plan: str = "",
) -> xr.Dataset:
    """Validate a backend's result and add granflow's provenance attributes."""
    try:
        validate(result, check_sign=True)  # v >= 0 is an invariant of model output
    except ValueError as exc:
        msg = f"model {model!r} returned an invalid dataset: {exc}"
        raise PluginError(msg) from None
    attrs = result.attrs
    if "granflow_error_estimate" not in attrs:
        msg = (
            f"model {model!r} did not record 'granflow_error_estimate' "
            "in its result's attributes"
        )
        raise PluginError(msg)
    raw = attrs["granflow_error_estimate"]
    if isinstance(raw, bool | np.bool_) or not isinstance(raw, numbers.Real | np.number):
        msg = (f"model {model!r} recorded 'granflow_error_estimate' = {raw!r} "
               f"({type(raw).__name__}); it must be a real number >= 0 (the estimated "
               "relative error)")
        raise PluginError(msg)
    error = float(raw)
    if math.isnan(error):
        msg = f"model {model!r} recorded a NaN 'granflow_error_estimate'"
        raise PluginError(msg)
    out = result.copy()
    out.attrs.update(
        {
            "granflow_model": model,
            "granflow_params": params_to_json(params),
            "granflow_version": __version__,
            "granflow_method": str(attrs.get("granflow_method", "default")),
            "granflow_error_estimate": error,
            "granflow_wall_time_s": float(wall_time),
            "history": append_history(attrs, f"solve(model={model!r})"),
        }
    )
    if "seed" in params and params["seed"] is not None:
        out.attrs["granflow_seed"] = int(params["seed"])
    if plan:
        out.attrs["granflow_plan"] = plan
    return out

