"""granflow's own metrics, registered through the same hook as a plugin's."""

from __future__ import annotations

from typing import TYPE_CHECKING

from granflow._hooks import hookimpl

if TYPE_CHECKING:
    from granflow.registry import MetricRegistry


@hookimpl
def granflow_register_metrics(registry: MetricRegistry) -> None:
    """Register the core comparison metrics."""
    from granflow import metrics

    for name, func, description, kinds in metrics.BUILTIN:
        registry.add(name, func, description=description, kinds=kinds)
