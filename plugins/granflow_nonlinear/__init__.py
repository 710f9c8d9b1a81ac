"""Built-in granflow plugin ``nonlinear``: the nonlinear Kinematic Model.

``u = b dv/dx`` with ``b = b* Phi(v / v*)``, ``v* = Q / L``.  Registered
through the ``granflow`` entry-point group exactly like a third-party plugin;
the backend is imported only when the hook runs, and its numba kernels only
when a PDE solve needs them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from granflow import hookimpl

if TYPE_CHECKING:
    from granflow import ModelRegistry


@hookimpl
def granflow_register_models(registry: ModelRegistry) -> None:
    """Register :class:`granflow_nonlinear.model.NonlinearModel`."""
    from granflow_nonlinear.model import NonlinearModel

    registry.add(NonlinearModel)
