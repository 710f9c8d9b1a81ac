"""granflow-toy: a minimal third-party granflow plugin.

It registers one backend, ``toy`` (:class:`granflow_toy.model.ToyModel`),
through the ``granflow`` entry-point group of its distribution::

    [project.entry-points.granflow]
    toy = "granflow_toy"

The hook imports the model lazily, so discovering plugins stays cheap.

Like granflow's own backends, a plugin imports only :mod:`granflow` (its
root names: ``granflow.ModelBackend``, ``granflow.ModelRegistry``, ...), its
public namespaces (``granflow.scenes``, ``granflow.closures``, ...), the
backend toolkit :mod:`granflow.numerics` and :mod:`granflow.testing`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import granflow

if TYPE_CHECKING:
    from granflow import ModelRegistry

__all__ = ["granflow_register_models"]
__version__ = "0.1.0"


@granflow.hookimpl
def granflow_register_models(registry: ModelRegistry) -> None:
    """Add :class:`~granflow_toy.model.ToyModel` to granflow's model registry."""
    from granflow_toy.model import ToyModel  # lazy: nothing heavy at discovery time

    registry.add(ToyModel)
