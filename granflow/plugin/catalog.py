"""What is registered and what can answer a scene.

The catalogue the planner and ``solve`` share.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from granflow.core.scene import Scene
from granflow.exceptions import PluginError
from granflow.plugin.backend import ModelBackend
from granflow.plugin.manager import get_model_registry

__all__ = ["backend_call", "capable_models", "incapable", "models"]

T = TypeVar("T")


def backend_call(model: str, what: str, func: Callable[..., T], /, *args: Any,
                 **kwargs: Any) -> T:
    """Call a backend's ``what`` (``"solve"``, ``"estimate"``): it may raise, never end the host.

    Exceptions pass through unchanged (a backend's :class:`ParameterError` is
    the user's answer) and so does ``KeyboardInterrupt`` (Ctrl-C stops). A
    ``SystemExit`` (a plugin calling ``sys.exit``), ``GeneratorExit`` or a
    plugin's own ``BaseException`` becomes a :class:`PluginError` naming the
    model and its provider, so a sweep records one failed task and goes on.
    """
    try:
        return func(*args, **kwargs)
    except (Exception, KeyboardInterrupt):
        raise
    except BaseException as exc:  # noqa: BLE001 - SystemExit and the like from plugin code
        provider = get_model_registry().provider(model)
        msg = (f"model {model!r} ({provider}) raised {type(exc).__name__}({exc!s}) in {what}(); "
               "a backend must raise an exception, never end the program")
        raise PluginError(msg) from exc


def models() -> dict[str, ModelBackend]:
    """Every registered model backend, ``{name: backend}``."""
    registry = get_model_registry()
    return {name: registry.get(name) for name in registry.names()}


def capable_models(scene: Scene) -> list[str]:
    """Names of the available backends that can answer ``scene``."""
    out = []
    for name, backend in models().items():
        if incapable(backend, scene) is None and backend.unavailable_reason() is None:
            out.append(name)
    return out


def incapable(backend: ModelBackend, scene: Scene) -> str | None:
    """Why ``backend`` cannot answer ``scene`` (geometry, observables), or ``None`` if it can."""
    kind = scene.geometry.kind
    if kind not in backend.geometries:
        return (
            f"it does not support the {kind} geometry "
            f"(supports: {', '.join(sorted(backend.geometries))})"
        )
    missing = [o for o in scene.observables if o not in backend.observables]
    if missing:
        return (
            f"it cannot produce {', '.join(missing)} "
            f"(produces: {', '.join(sorted(backend.observables))})"
        )
    return None
