"""Hook specifications: how a plugin adds model backends and metrics to granflow.

Writing a plugin
----------------
A plugin is an importable module (or package) registered in the ``granflow``
entry-point group of its distribution::

    [project.entry-points.granflow]
    toy = "granflow_toy"

The module implements one or both hooks below, marked with
:data:`granflow.hookimpl`, and imports its heavy dependencies (numba, scipy)
inside the hook body so that discovering plugins stays cheap::

    import granflow

    @granflow.hookimpl
    def granflow_register_models(registry):
        from granflow_toy.model import ToyModel
        registry.add(ToyModel)

A backend is a subclass of :class:`granflow.ModelBackend`; the registry
validates it when it is added, so a mistake is reported against the plugin
that made it. The four built-in backends (``plugins/granflow_*``) are
registered exactly this way and double as templates; a complete installable
example lives in ``examples/third_party_plugin``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from granflow.plugin._hooks import hookspec

if TYPE_CHECKING:
    from granflow.plugin.registry import MetricRegistry, ModelRegistry

__all__ = ["granflow_register_metrics", "granflow_register_models"]


@hookspec
def granflow_register_models(registry: ModelRegistry) -> None:
    """Register model backends by calling ``registry.add(BackendClass)``.

    :param registry: the model registry (:class:`granflow.ModelRegistry`).

    Example::

        @granflow.hookimpl
        def granflow_register_models(registry):
            from my_pkg.model import MyModel   # lazy: keep numba out of discovery
            registry.add(MyModel)
    """


@hookspec
def granflow_register_metrics(registry: MetricRegistry) -> None:
    """Register comparison metrics by calling ``registry.add(name, func, ...)``.

    :param registry: the metric registry (:class:`granflow.MetricRegistry`).

    Example::

        @granflow.hookimpl
        def granflow_register_metrics(registry):
            from my_pkg.metrics import skewness
            registry.add("skewness", skewness, description="third moment of v(x)")
    """
