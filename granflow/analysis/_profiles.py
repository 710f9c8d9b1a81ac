"""Row profiles of a field: the speed-weighted variance (``granflow.metrics``).

:func:`variance` is public in :mod:`granflow.analysis.metrics` (the flux,
integrated from wall to wall, lives there).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from granflow.analysis.checks import require_field as _field
from granflow.analysis.checks import require_finite as _require_finite
from granflow.analysis.checks import require_rows as _require_rows
from granflow.exceptions import SchemaError

__all__ = ["require_columns", "variance"]


def require_columns(ds: xr.Dataset, what: str) -> None:
    """Raise :class:`SchemaError` unless the field has at least two ``x`` points."""
    nx = int(ds.sizes.get("x", 0))
    if nx < 2:
        xs = np.round(np.asarray(ds["x"].values, dtype=float), 6).tolist() if nx else []
        msg = (f"{what} integrates v over x and needs at least two x points (columns), the "
               f"field has {nx} (x = {xs} m); give each row's profile across the width")
        raise SchemaError(msg)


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
