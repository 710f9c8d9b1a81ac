"""The study's archives: granflow netCDF for fields and tracks, plain CF netCDF for results.

Every dataset of :attr:`StudyResult.datasets` is written with
:func:`granflow.core.io.to_netcdf` (``<name>.nc``, read back with
``granflow.open_dataset``); every derived result of
:attr:`StudyResult.results` as plain CF netCDF under ``results/`` (read with
``xarray.open_dataset``); then ``summary.csv``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from granflow.core.io import to_netcdf
from granflow.core.progress import Progress
from granflow.workflows.study.config import StudyResult
from granflow.workflows.study.summary import _write_summary_csv

__all__: list[str] = []


def _write_archives(res: StudyResult, bar: Progress | None = None) -> None:
    """Every dataset and result, then ``summary.csv``; ``bar`` advances by one per file."""
    out = res.outdir
    (out / "results").mkdir(exist_ok=True)
    for name, ds in res.datasets.items():
        if ds is not None:
            res.paths[name] = to_netcdf(ds, out / f"{name}.nc")
        if bar is not None:
            bar.advance()
    for name, ds in res.results.items():
        path = out / "results" / f"{name}.nc"
        _plain_netcdf(ds, path)
        res.paths[f"results/{name}"] = path
        if bar is not None:
            bar.advance()
    _write_summary_csv(res)
    if bar is not None:
        bar.advance()


def _plain_netcdf(ds: xr.Dataset, path: Path) -> None:
    """A derived result (not a field or tracks) as a plain CF netCDF file."""
    out = ds.copy()
    attrs: dict[str, Any] = {"Conventions": "CF-1.10"}
    for k, v in ds.attrs.items():
        if isinstance(v, bool | np.bool_):
            v = int(v)
        elif isinstance(v, Mapping | list | tuple) or v is None:
            v = repr(v)
        attrs[k] = v
    out.attrs = attrs
    for var in out.variables.values():
        var.attrs = {k: (repr(v) if isinstance(v, Mapping | list | tuple) or v is None else v)
                     for k, v in var.attrs.items()}
        var.encoding = {}
    tmp = path.with_suffix(".nc.tmp")
    out.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
    tmp.replace(path)

