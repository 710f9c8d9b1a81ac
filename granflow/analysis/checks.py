"""Entry checks shared by every analysis function: the dataset kind, its scene, its rows.

Each metric, fit and plot starts with one of these, so a wrong input gets one
message naming the function (``what``), what it needs and how to get it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import xarray as xr

from granflow.exceptions import SchemaError

if TYPE_CHECKING:
    from granflow.core.scene import Scene

__all__ = ["require_field", "require_finite", "require_kind", "require_rows", "require_scene"]


def require_kind(ds: xr.Dataset, kind: str, what: str) -> None:
    """Raise :class:`SchemaError` unless ``ds`` is a valid granflow dataset of ``kind``.

    The kind is checked first (so a wrong kind gets this message), then the
    data model (:func:`granflow.schema.validate`: units, dims, coordinates,
    scene). Finite negative ``v`` is not refused here: measured fields without
    ``v_std``/``count`` scatter below zero in stagnant cells and are still
    fine to analyse (the sign check guards the writers, e.g. ``to_netcdf``).
    """
    got = ds.attrs.get("granflow_kind") if isinstance(ds, xr.Dataset) else None
    if got == kind:
        from granflow.core.schema import validate

        try:
            validate(ds, check_sign=False)
        except SchemaError as exc:
            msg = f"{what}: {exc}"
            raise SchemaError(msg) from None
        return
    how = {
        "field": "build one with granflow.field_dataset(...), granflow.solve(scene, ...) or "
        "tracks.granflow.to_field()",
        "tracks": "build one with granflow.tracks_dataset(...), "
        "granflow.tracks_from_dataframe(...), "
        "granflow.link(...) or a particle backend (granflow.solve with observables=('tracks',))",
    }[kind]
    msg = f"{what} needs a granflow {kind} dataset, got granflow_kind={got!r}; {how}"
    raise SchemaError(msg)


def require_scene(ds: xr.Dataset, what: str) -> Scene:
    """The :class:`~granflow.Scene` stored in ``ds.attrs``, or a :class:`SchemaError`.

    The error names the metric (``what``), the missing ``scene_*`` attributes
    and how to attach a scene.
    """
    from granflow.core.scene import Scene

    try:
        return Scene.from_attrs(ds.attrs)
    except ValueError as exc:
        msg = f"{what} needs the scene attributes of the dataset (scene_*): {exc}"
        raise SchemaError(msg) from None


def require_rows(ds: xr.Dataset, what: str) -> None:
    """Raise :class:`SchemaError` when the field has no ``z`` or ``x`` rows (an empty field)."""
    nz, nx = int(ds.sizes.get("z", 0)), int(ds.sizes.get("x", 0))
    if nz == 0 or nx == 0:
        msg = (f"{what} got an empty field dataset: no rows (z has {nz} and x has {nx} "
               "points); select at least one row and column")
        raise SchemaError(msg)


def require_finite(ds: xr.Dataset, what: str, var: str = "v") -> None:
    """Raise :class:`SchemaError` when ``var`` has no finite value at all (an all-NaN field)."""
    if not bool(np.isfinite(np.asarray(ds[var].values, dtype=float)).any()):
        msg = (f"{what}: no finite {var} in the field dataset (every value is NaN: no flow "
               "observed); give a field with at least one finite cell")
        raise SchemaError(msg)


def require_field(ds: xr.Dataset, what: str, var: str = "v") -> Scene:
    """Check that ``ds`` is a field with its scene and the variable ``var``; return the scene."""
    require_kind(ds, "field", what)
    scene = require_scene(ds, what)
    if var not in ds.data_vars:
        msg = (
            f"{what} needs the variable {var!r} in the field dataset "
            f"(variables: {list(ds.data_vars)})"
        )
        raise SchemaError(msg)
    return scene
