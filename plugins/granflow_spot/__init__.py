"""Built-in granflow plugin ``spot``: the Spot Model (Bazant 2006), 2-D particle tracks.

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
    """Register :class:`granflow_spot.model.SpotModel`."""
    from granflow_spot.model import SpotModel

    registry.add(SpotModel)
