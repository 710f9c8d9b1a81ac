"""The ``.granflow`` dataset accessor: thin wrappers over granflow's functions."""

from __future__ import annotations

import os
from pathlib import Path

import xarray as xr

__all__ = ["GranflowAccessor"]


@xr.register_dataset_accessor("granflow")
class GranflowAccessor:
    """granflow methods on a field or tracks dataset (``ds.granflow``)."""

    def __init__(self, ds: xr.Dataset) -> None:
        self._ds = ds

    @property
    def kind(self) -> str | None:
        """``"field"``, ``"tracks"`` or ``None`` for a non-granflow dataset."""
        return self._ds.attrs.get("granflow_kind")

    def validate(self) -> xr.Dataset:
        """Check the data model (:func:`granflow.validate`); returns the dataset."""
        from granflow.schema import validate

        return validate(self._ds)

    def scene(self):  # type: ignore[no-untyped-def]
        """The :class:`granflow.Scene` stored in the attributes."""
        from granflow.scene import Scene

        return Scene.from_attrs(self._ds.attrs)

    def to_netcdf(self, path: str | os.PathLike[str]) -> Path:
        """Write a CF netCDF archive atomically (:func:`granflow.io.to_netcdf`)."""
        from granflow.io import to_netcdf

        return to_netcdf(self._ds, path)

    def flux(self) -> xr.DataArray:
        """``integral v dx`` per height (:func:`granflow.metrics.flux`)."""
        from granflow.metrics import flux

        return flux(self._ds)

    def variance(self) -> xr.DataArray:
        """``<x^2>_v(z)`` (:func:`granflow.metrics.variance`)."""
        from granflow.metrics import variance

        return variance(self._ds)
