"""Row profiles of a field: the flux and the speed-weighted variance (``granflow.metrics``).

:func:`flux` and :func:`variance` are public in :mod:`granflow.analysis.metrics`.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from granflow.analysis.checks import require_field as _field
from granflow.analysis.checks import require_finite as _require_finite
from granflow.analysis.checks import require_rows as _require_rows
from granflow.exceptions import SchemaError

__all__ = ["flux", "require_columns", "variance"]


def require_columns(ds: xr.Dataset, what: str) -> None:
    """Raise :class:`SchemaError` unless the field has at least two ``x`` points."""
    nx = int(ds.sizes.get("x", 0))
    if nx < 2:
        xs = np.round(np.asarray(ds["x"].values, dtype=float), 6).tolist() if nx else []
        msg = (f"{what} integrates v over x and needs at least two x points (columns), the "
               f"field has {nx} (x = {xs} m); give each row's profile across the width")
        raise SchemaError(msg)


def flux(ds: xr.Dataset) -> xr.DataArray:
    """Bulk flux ``integral v dx`` at every height (m^2 s-1), trapezoid rule.

    NaN cells (outside a hopper's walls, or unobserved) count as zero. The
    integral runs between the outer columns (for cell-centred data that
    stops half a cell short of each wall; :func:`flow_rate` extends it).

    Raises
    ------
    SchemaError
        Fewer than two ``x`` points.

    Examples
    --------
    >>> import granflow
    >>> scene = granflow.scenes.choi2005("silo")
    >>> field = granflow.solve(scene, model="kinematic")
    >>> q = granflow.metrics.flux(field)
    >>> q.attrs["units"], bool((abs(q / scene.flow_rate - 1) < 1e-6).all())
    ('m2 s-1', True)
    """
    _field(ds, "flux()")
    require_columns(ds, "flux()")
    v = ds["v"].fillna(0.0)
    out = v.integrate("x")
    out.attrs = {"units": "m2 s-1", "long_name": "bulk flux integral of v dx"}
    return out.rename("flux")


def variance(ds: xr.Dataset) -> xr.DataArray:
    """Speed-weighted horizontal variance ``<x^2>_v(z)`` (m^2).

    ``<x^2>_v = integral x^2 v dx / integral v dx`` (trapezoid rule), with
    ``x`` measured from the orifice centre; NaN where a row has no flow.

    Raises
    ------
    SchemaError
        An empty or all-NaN field, or fewer than two ``x`` points (a single
        point has no spread: the integrals would be 0 / 0).

    Examples
    --------
    >>> import granflow
    >>> scene = granflow.scenes.choi2005("silo")
    >>> d = scene.grain_diameter
    >>> field = granflow.solve(scene, model="kinematic", b=1.3 * d)
    >>> var = granflow.metrics.variance(field)
    >>> var.dims, var.attrs["units"]
    (('z',), 'm2')
    >>> bool(var.isel(z=1) > var.isel(z=0))       # the flow spreads with height
    True
    """
    scene = _field(ds, "variance()")
    _require_rows(ds, "variance()")
    _require_finite(ds, "variance()")
    require_columns(ds, "variance()")
    xc = float(scene.geometry.orifice_center)
    v = ds["v"].fillna(0.0)
    x2 = (ds["x"] - xc) ** 2
    num = (x2 * v).integrate("x")
    den = v.integrate("x")
    out = (num / den).where(den > 0)
    out.attrs = {"units": "m2", "long_name": "speed-weighted variance of x"}
    return out.rename("x2_v")
