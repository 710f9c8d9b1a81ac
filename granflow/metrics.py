"""Comparison metrics on field datasets (pure functions over xarray objects).

Each metric takes a field dataset and returns a DataArray or Dataset with
units; the accessor methods are thin wrappers. The built-in metrics are
registered through the ``granflow_register_metrics`` hook like a plugin's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import xarray as xr

from granflow.exceptions import SchemaError

__all__ = ["BUILTIN", "flux", "require_kind", "variance"]


def require_kind(ds: xr.Dataset, kind: str, what: str) -> None:
    """Raise :class:`SchemaError` unless ``ds`` is a granflow dataset of ``kind``."""
    got = ds.attrs.get("granflow_kind") if isinstance(ds, xr.Dataset) else None
    if got == kind:
        return
    how = {
        "field": "build one with granflow.field_dataset(...), granflow.solve(scene, ...) or "
        "tracks.granflow.to_field()",
        "tracks": "build one with granflow.tracks_dataset(...) or a particle backend",
    }[kind]
    msg = f"{what} needs a granflow {kind} dataset, got granflow_kind={got!r}; {how}"
    raise SchemaError(msg)


def flux(ds: xr.Dataset) -> xr.DataArray:
    """Bulk flux ``integral v dx`` at every height (m^2 s-1), trapezoid rule.

    NaN cells (outside a hopper's walls, or unobserved) count as zero.
    """
    require_kind(ds, "field", "flux()")
    v = ds["v"].fillna(0.0)
    out = v.integrate("x")
    out.attrs = {"units": "m2 s-1", "long_name": "bulk flux integral of v dx"}
    return out.rename("flux")


def variance(ds: xr.Dataset) -> xr.DataArray:
    """Speed-weighted horizontal variance ``<x^2>_v(z)`` (m^2).

    ``<x^2>_v = integral x^2 v dx / integral v dx``, with ``x`` measured
    from the orifice centre; NaN where a row has no flow.
    """
    require_kind(ds, "field", "variance()")
    xc = float(ds.attrs.get("scene_orifice_center", 0.0))
    v = ds["v"].fillna(0.0)
    x2 = (ds["x"] - xc) ** 2
    num = (x2 * v).integrate("x")
    den = v.integrate("x")
    out = (num / den).where(den > 0)
    out.attrs = {"units": "m2", "long_name": "speed-weighted variance of x"}
    return out.rename("x2_v")


#: Built-in metrics: (name, function, description, dataset kinds).
BUILTIN: tuple[tuple[str, Callable[..., Any], str, tuple[str, ...]], ...] = (
    ("flux", flux, "bulk flux integral of v dx per height (m2 s-1)", ("field",)),
    ("variance", variance, "speed-weighted variance <x^2>_v per height (m2)", ("field",)),
)
