"""Built-in granflow plugin ``kinematic``: the Kinematic Model (one parameter, b).

Registered through the ``granflow`` entry-point group exactly like a
third-party plugin; the backend and its numba kernels are imported only when
the hook runs (and the kernels only when a PDE solve needs them).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from granflow import hookimpl

if TYPE_CHECKING:
    from granflow import ModelRegistry


@hookimpl
def granflow_register_models(registry: ModelRegistry) -> None:
    """Register :class:`granflow_kinematic.model.KinematicModel`."""
    from granflow_kinematic.model import KinematicModel

    registry.add(KinematicModel)
