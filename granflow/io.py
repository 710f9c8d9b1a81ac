"""netCDF archive: CF-1.10 files written atomically, read back validated."""

from __future__ import annotations

import os
from pathlib import Path

import xarray as xr

from granflow._files import atomic_write
from granflow.exceptions import SchemaError
from granflow.schema import validate

__all__ = ["open_dataset", "to_netcdf"]


def to_netcdf(ds: xr.Dataset, path: str | os.PathLike[str]) -> Path:
    """Write a granflow dataset to ``path`` atomically (netCDF4, zlib)."""
    validate(ds)
    encoding = {name: {"zlib": True, "complevel": 4} for name in ds.data_vars}
    return atomic_write(Path(path), lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding))


def open_dataset(path: str | os.PathLike[str]) -> xr.Dataset:
    """Read and validate a granflow netCDF file (loaded into memory)."""
    path = Path(path)
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            out = ds.load()
    except (OSError, ValueError) as exc:
        msg = f"cannot read {str(path)!r} as a netCDF file: {exc}"
        raise SchemaError(msg) from None
    return validate(out)
