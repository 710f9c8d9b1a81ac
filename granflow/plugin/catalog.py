"""What is registered and what can answer a scene.

The catalogue the planner and ``solve`` share.
"""

from __future__ import annotations

from granflow.core.scene import Scene
from granflow.plugin.backend import ModelBackend
from granflow.plugin.manager import get_model_registry

__all__ = ["capable_models", "incapable", "models"]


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
