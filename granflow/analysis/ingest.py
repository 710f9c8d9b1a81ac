"""Ingest particle tracks: trackpy DataFrames and SI arrays to tracks datasets.

trackpy (and most particle-tracking codes) report positions in image pixels
with the image ``y`` axis pointing **down**, one row per ``(particle, frame)``
with columns ``x``, ``y``, ``frame``, ``particle``. granflow stores positions
in metres with ``x`` horizontal (``x = orifice_center`` on the orifice centre
line) and ``z`` **up** from the orifice plane, and time in seconds:

``x = orifice_center + (x_px - x0_px) * pixel_size``,
``z = (y0_px - y_px) * pixel_size``, ``time = frame / frame_rate``,

where ``(x0_px, y0_px) = orifice_px`` is the orifice centre in the image.

Validation happens here, at the boundary. Bad rows (non-integer frames or
particle ids, duplicate ``(particle, frame)`` rows, NaN or infinite values,
positions outside the container by more than half a grain diameter) raise
:class:`~granflow.exceptions.SchemaError` naming the column, the offending
rows and values and what is allowed. With ``drop_invalid=True`` they are
dropped instead and the functions return ``(tracks, report)``: ``report`` is a
:class:`pandas.DataFrame` of the dropped rows (or entries) with a ``reason``
column, and ``tracks.attrs["granflow_dropped"]`` records the counts per
reason as JSON.

This module is the public namespace ``granflow.ingest`` and defines
:func:`tracks_from_arrays`; the DataFrame conversions
(:func:`tracks_from_dataframe`, :func:`tracks_to_dataframe`) are in
``granflow.analysis._trackpy``, the shared row and position checks in
``granflow.analysis._ingest_checks``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any, Literal, overload

import numpy as np
import numpy.typing as npt
import pandas as pd
import xarray as xr

from granflow.analysis._ingest_checks import (
    MAX_SHOWN,
    Checker,
    as_scene,
    check_tolerance,
    float_array,
    outside,
)
from granflow.analysis._trackpy import (  # noqa: F401 (MAX_FRAMES: kept importable here)
    MAX_FRAMES,
    REQUIRED_COLUMNS,
    tracks_from_dataframe,
    tracks_to_dataframe,
)
from granflow.core.scene import Scene
from granflow.core.schema import tracks_dataset
from granflow.core.units import apply_units, record_units
from granflow.exceptions import SchemaError

__all__ = [
    "REQUIRED_COLUMNS",
    "tracks_from_arrays",
    "tracks_from_dataframe",
    "tracks_to_dataframe",
]


@overload
def tracks_from_arrays(
    x: npt.ArrayLike, z: npt.ArrayLike, time: npt.ArrayLike, *,
    particle: npt.ArrayLike | None = ..., run: npt.ArrayLike | None = ...,
    scene: Scene | Mapping[str, Any], drop_invalid: Literal[False] = ...,
    tolerance: float | None = ..., units: Mapping[str, Any] | None = ...,
) -> xr.Dataset: ...
@overload
def tracks_from_arrays(
    x: npt.ArrayLike, z: npt.ArrayLike, time: npt.ArrayLike, *,
    particle: npt.ArrayLike | None = ..., run: npt.ArrayLike | None = ...,
    scene: Scene | Mapping[str, Any], drop_invalid: Literal[True],
    tolerance: float | None = ..., units: Mapping[str, Any] | None = ...,
) -> tuple[xr.Dataset, pd.DataFrame]: ...


def tracks_from_arrays(
    x: npt.ArrayLike,
    z: npt.ArrayLike,
    time: npt.ArrayLike,
    *,
    particle: npt.ArrayLike | None = None,
    run: npt.ArrayLike | None = None,
    scene: Scene | Mapping[str, Any],
    drop_invalid: bool = False,
    tolerance: float | None = None,
    units: Mapping[str, Any] | None = None,
) -> xr.Dataset | tuple[xr.Dataset, pd.DataFrame]:
    """Build a validated tracks dataset from arrays (SI, or converted with ``units``).

    Parameters
    ----------
    x, z : array_like
        Positions (m, or as ``units`` says), shape ``(run?, particle, time)``,
        ``z`` up from the orifice plane; NaN (in both) where a particle is not
        seen. Any numeric dtype; stored as float64 (integer and float32
        inputs are promoted, exactly).
    time : array_like
        Frame times (s, or as ``units`` says), finite and strictly increasing;
        stored as float64.
    particle : array_like of int, optional
        Particle ids, unique (default ``0 .. n-1``).
    run : array_like of int, optional
        Run labels (adds the leading ``run`` dimension).
    scene : Scene or mapping
        The scene; positions must lie in its container within ``tolerance``.
    drop_invalid : bool
        If True, invalid entries (infinite values, NaN in only one of ``x``
        and ``z``, positions outside the container) are set to NaN and
        ``(tracks, report)`` is returned; the report lists them as rows
        ``(run?, particle, time, x, z, reason)``.
    tolerance : float, optional
        Allowed distance outside the container (m); default ``d / 2``.
    units : mapping, optional
        The units of ``x``, ``z`` and ``time`` when not SI, e.g.
        ``{"length": "d", "time": "tau"}`` (grain diameters of the scene,
        ``tau = sqrt(d / g)``), ``{"length": "mm", "time": "frame",
        "frame_rate": 125.0}`` or ``{"length": "px", "pixel_size": 3e-3 / 7.7,
        "time": "s"}`` (scale only: positions must already be measured from
        the orifice centre, ``z`` up). Converted to SI before any check;
        the original units are kept as ``granflow_original_units`` and the
        calibration as ``granflow_unit_calibration``
        (:func:`granflow.to_si`).

    Returns
    -------
    xarray.Dataset or (xarray.Dataset, pandas.DataFrame)
        The report's ``x``, ``z`` and ``time`` are in SI.

    Raises
    ------
    SchemaError
        Naming the array, the offending entries and what is allowed.
    """
    scene = as_scene(scene)
    converted, original, cal = apply_units(
        {"x": x, "z": z, "time": time}, {"x": "m", "z": "m", "time": "s"}, units,
        grain_diameter=scene.grain_diameter)
    x, z, time = converted["x"], converted["z"], converted["time"]
    xa = float_array("x", x)
    za = float_array("z", z)
    if xa.shape != za.shape:
        msg = (f"x and z must have the same shape (run?, particle, time); "
               f"got {xa.shape} and {za.shape}")
        raise SchemaError(msg)
    want = 3 if run is not None else 2
    if xa.ndim != want:
        msg = (
            f"x must be {want}-D with dims {('run',) * (want == 3) + ('particle', 'time')}, "
            f"got shape {xa.shape}"
        )
        raise SchemaError(msg)
    t = float_array("time", time)
    if t.ndim != 1 or t.size != xa.shape[-1]:
        msg = (f"time must be 1-D with {xa.shape[-1]} values (the last axis of x), "
               f"got shape {t.shape}")
        raise SchemaError(msg)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        msg = "time must be finite and strictly increasing (s)"
        raise SchemaError(msg)
    tol = check_tolerance(tolerance, scene.grain_diameter)
    flat_x, flat_z = xa.reshape(-1), za.reshape(-1)
    n = flat_x.size
    chk = Checker(n, drop_invalid)
    idx = np.indices(xa.shape).reshape(xa.ndim, -1)

    def where(mask: np.ndarray) -> str:
        hits = np.flatnonzero(mask)[:MAX_SHOWN]
        names = (("run",) if want == 3 else ()) + ("particle", "time")
        return ", ".join(
            "(" + ", ".join(f"{nm}={idx[k, h]}" for k, nm in enumerate(names)) + ")" for h in hits
        )

    for name, arr in (("x", flat_x), ("z", flat_z)):
        bad = np.isinf(arr)
        if bad.any():
            chk.flag(bad, f"infinite {name}", f"array {name!r} must be finite or NaN (unseen); "
                     f"infinite at index {where(bad)}")
    half = np.isnan(flat_x) != np.isnan(flat_z)
    if half.any():
        chk.flag(half, "NaN in only one of x, z",
                 f"x and z must be NaN together (unseen); mismatched at index {where(half)}")
    fin = np.isfinite(flat_x) & np.isfinite(flat_z)
    out = outside(scene, flat_x, flat_z, tol) & fin
    if out.any():
        chk.flag(out, "outside container",
                 f"positions lie outside the {scene.geometry.kind} by more than {tol:.3g} m "
                 f"at index {where(out)}")
    if chk.bad.any():
        flat_x[chk.bad] = np.nan
        flat_z[chk.bad] = np.nan
    ds = tracks_dataset(xa, za, t, particle=particle, run=run, scene=scene)
    record_units(ds, original, cal)
    if not drop_invalid:
        return ds
    ds.attrs["granflow_dropped"] = json.dumps(chk.counts)
    rows: dict[str, Any] = {}
    sel = chk.bad
    if want == 3:
        rows["run"] = ds["run"].values[idx[0, sel]]
    rows["particle"] = ds["particle"].values[idx[-2, sel]]
    rows["time"] = t[idx[-1, sel]]
    rows["x"] = np.asarray(x, dtype=float).reshape(-1)[sel]
    rows["z"] = np.asarray(z, dtype=float).reshape(-1)[sel]
    rows["reason"] = chk.reasons[sel]
    return ds, pd.DataFrame(rows)
