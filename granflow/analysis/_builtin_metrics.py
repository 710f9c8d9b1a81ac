"""granflow's own metrics, registered through the same hook as a plugin's.

The table :data:`BUILTIN` lists them; :func:`granflow_register_metrics` is the
hook implementation. The plugin manager (a lower layer) does not import this
module: the analysis package hands it to
:func:`granflow.plugin.manager.register_core_plugin` when it is imported.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import xarray as xr

from granflow.analysis.metrics import (
    b_from_variance,
    beverloo_fit,
    flow_rate,
    flux,
    local_b,
    phi_estimate,
    shocks,
    variance,
)
from granflow.plugin._hooks import hookimpl

if TYPE_CHECKING:
    from granflow.plugin.registry import MetricRegistry

__all__ = ["BUILTIN", "granflow_register_metrics"]


def _fit_b(ds: xr.Dataset, *args: Any, **kwargs: Any) -> xr.Dataset:
    """Fit a model's parameter to the field (:func:`granflow.fitting.fit_b`)."""
    from granflow.analysis.fitting import fit_b

    return fit_b(ds, *args, **kwargs)


def _compare(a: xr.Dataset, b: xr.Dataset, **kwargs: Any) -> xr.Dataset:
    """Errors between two fields per height (:func:`granflow.compare.compare`)."""
    from granflow.analysis.compare import compare

    return compare(a, b, **kwargs)


#: Built-in metrics: (name, function, description, dataset kinds).
BUILTIN: tuple[tuple[str, Callable[..., Any], str, tuple[str, ...]], ...] = (
    ("flux", flux, "bulk flux integral of v dx per height (m2 s-1)", ("field",)),
    ("variance", variance, "speed-weighted variance <x^2>_v per height (m2)", ("field",)),
    ("b_from_variance", b_from_variance,
     "diffusion length from half the slope of <x^2>_v near the orifice (m)", ("field",)),
    ("local_b", local_b, "local diffusion length u / (dv/dx) per cell (m)", ("field",)),
    ("phi_estimate", phi_estimate, "binned local b / b_star against v/v* (table)", ("field",)),
    ("flow_rate", flow_rate, "plug speed v* (m s-1) and flow rate Q = v* L (m2 s-1)", ("field",)),
    ("beverloo_fit", beverloo_fit, "fit Q = C (W/d - k)^n to flow rates (on arrays)", ()),
    ("shocks", shocks, "largest relative jump of v between neighbouring cells (1)", ("field",)),
    ("fit_b", _fit_b, "least-squares fit of a model's parameter per height (m)", ("field",)),
    ("compare", _compare, "L2, max, relative and chi-squared errors between two fields",
     ("field",)),
)


@hookimpl
def granflow_register_metrics(registry: MetricRegistry) -> None:
    """Register the core comparison metrics."""
    for name, func, description, kinds in BUILTIN:
        registry.add(name, func, description=description, kinds=kinds)
