"""Built-in granflow plugin ``void``: the Void Model (Mullins; Caram & Hong), particle tracks.

Registered through the ``granflow`` entry-point group exactly like a
third-party plugin; the backend is imported when the hook runs and its numba
kernels only inside ``solve`` (importing this package does not import numba).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from granflow import hookimpl

if TYPE_CHECKING:
    from granflow import ModelRegistry


@hookimpl
def granflow_register_models(registry: ModelRegistry) -> None:
    """Register :class:`granflow_void.model.VoidModel`."""
    from granflow_void.model import VoidModel

    registry.add(VoidModel)
