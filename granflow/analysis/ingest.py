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
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any, Literal, overload

import numpy as np
import numpy.typing as npt
import pandas as pd
import xarray as xr

from granflow.analysis.checks import require_kind
from granflow.core.provenance import history_line
from granflow.core.scene import Scene
from granflow.core.schema import tracks_dataset
from granflow.core.units import apply_units, record_units
from granflow.exceptions import ParameterError, SchemaError

__all__ = [
    "REQUIRED_COLUMNS",
    "tracks_from_arrays",
    "tracks_from_dataframe",
    "tracks_to_dataframe",
]

#: Columns a trackpy-shaped DataFrame must have (``run`` is optional).
REQUIRED_COLUMNS = ("x", "y", "frame", "particle")

#: Attributes recording the pixel calibration (used by :func:`tracks_to_dataframe`).
_CAL_ATTRS = ("granflow_pixel_size", "granflow_frame_rate", "granflow_orifice_px")

_MAX_SHOWN = 5
#: Longest dense time axis (frames from the first to the last) a DataFrame may span.
MAX_FRAMES = 10_000_000


def _positive(name: str, value: Any, units: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        msg = f"{name} must be a positive number in {units}, got {value!r}"
        raise SchemaError(msg) from None
    if isinstance(value, bool) or not math.isfinite(out) or out <= 0.0:
        msg = f"{name} must be a finite number > 0 {units}, got {value!r}"
        raise SchemaError(msg)
    return out


def _tolerance(tolerance: Any, d: float) -> float:
    """The distance (m) a position may lie outside the container; default ``d / 2``."""
    if tolerance is None:
        return 0.5 * d
    try:
        tol = float(tolerance)
    except (TypeError, ValueError):
        tol = math.nan
    if not math.isfinite(tol) or tol < 0.0:
        msg = (f"tolerance must be a finite number >= 0 m (the distance a position may lie "
               f"outside the container; default d/2 = {0.5 * d!r} m), got {tolerance!r}")
        raise ParameterError(msg)
    return tol


def _float_array(name: str, values: Any) -> np.ndarray:
    """``values`` as a new float array, or a :class:`SchemaError` naming the array."""
    try:
        return np.array(values, dtype=float)
    except (TypeError, ValueError):
        shown = repr(values) if len(repr(values)) <= 60 else repr(values)[:57] + "..."
        units = "s" if name == "time" else "m"
        msg = f"{name} must be an array of numbers ({units}), got {shown}"
        raise SchemaError(msg) from None


def _as_scene(scene: Scene | Mapping[str, Any]) -> Scene:
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Mapping):
        return Scene.from_attrs(scene)
    msg = f"scene must be a granflow.Scene, got {type(scene).__name__}"
    raise SchemaError(msg)


def _outside(scene: Scene, x: np.ndarray, z: np.ndarray, tol: float) -> np.ndarray:
    """True where ``(x, z)`` is outside the container by more than ``tol`` (m)."""
    g = scene.geometry
    with np.errstate(invalid="ignore"):
        zc = np.clip(np.nan_to_num(z), 0.0, g.height)
        left, right = g.walls(zc)
        inside = (z >= -tol) & (z <= g.height + tol) & (x >= left - tol) & (x <= right + tol)
    return ~inside


def _shown(values: np.ndarray) -> str:
    vals = np.asarray(values)[:_MAX_SHOWN].tolist()
    more = f" (and {values.size - _MAX_SHOWN} more)" if values.size > _MAX_SHOWN else ""
    return f"{vals}{more}"


class _Checker:
    """Collects invalid rows per reason; raises or records them."""

    def __init__(self, n: int, drop: bool, index: pd.Index | None = None) -> None:
        self.rows = index is not None
        self.bad = np.zeros(n, dtype=bool)
        self.reasons = np.full(n, "", dtype=object)
        self.counts: dict[str, int] = {}
        self.drop = drop
        self.index = index if index is not None else pd.RangeIndex(n)

    def flag(self, mask: np.ndarray, reason: str, describe: str) -> None:
        mask = np.asarray(mask, dtype=bool) & ~self.bad
        if not mask.any():
            return
        if not self.drop:
            rows = np.asarray(self.index)[mask]
            where = f"{int(mask.sum())} row(s) {_shown(rows)}" if self.rows else (
                f"{int(mask.sum())} entr{'y' if mask.sum() == 1 else 'ies'}")
            msg = (
                f"{where}: {describe}; "
                "fix the input or pass drop_invalid=True to drop them"
            )
            raise SchemaError(msg)
        self.bad |= mask
        self.reasons[mask] = reason
        self.counts[reason] = self.counts.get(reason, 0) + int(mask.sum())


def _integral(values: pd.Series) -> np.ndarray:
    """True where ``values`` is a finite whole number."""
    arr = pd.to_numeric(values, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    with np.errstate(invalid="ignore"):
        return np.isfinite(arr) & (arr == np.round(arr))


@overload
def tracks_from_dataframe(
    df: pd.DataFrame, *, pixel_size: float, frame_rate: float,
    orifice_px: tuple[float, float], scene: Scene | Mapping[str, Any],
    drop_invalid: Literal[False] = ..., tolerance: float | None = ...,
) -> xr.Dataset: ...
@overload
def tracks_from_dataframe(
    df: pd.DataFrame, *, pixel_size: float, frame_rate: float,
    orifice_px: tuple[float, float], scene: Scene | Mapping[str, Any],
    drop_invalid: Literal[True], tolerance: float | None = ...,
) -> tuple[xr.Dataset, pd.DataFrame]: ...


def tracks_from_dataframe(
    df: pd.DataFrame,
    *,
    pixel_size: float,
    frame_rate: float,
    orifice_px: tuple[float, float],
    scene: Scene | Mapping[str, Any],
    drop_invalid: bool = False,
    tolerance: float | None = None,
) -> xr.Dataset | tuple[xr.Dataset, pd.DataFrame]:
    """Convert a trackpy-shaped DataFrame (pixels, ``y`` down) to a tracks dataset.

    Parameters
    ----------
    df : pandas.DataFrame
        One row per detection with columns ``x``, ``y`` (pixels, image ``y``
        pointing down), ``frame`` (integer frame number) and ``particle``
        (integer track id); optionally ``run`` (integer run label, which adds
        the ``run`` dimension). Other columns are ignored.
    pixel_size : float
        Size of one pixel (m px-1); the paper's is ``3 mm / 7.7 px``.
    frame_rate : float
        Camera frame rate (s-1); ``time = frame / frame_rate``.
    orifice_px : (float, float)
        Image position ``(x_px, y_px)`` of the orifice centre (pixels).
    scene : Scene or mapping
        The scene the tracks belong to (its container bounds the positions).
    drop_invalid : bool
        If False (default) invalid rows raise :class:`SchemaError`; if True
        they are dropped and ``(tracks, report)`` is returned.
    tolerance : float, optional
        How far outside the container a position may lie (m); default half a
        grain diameter ``d / 2`` (detections of wall grains sit ``d/2`` off the wall).

    Returns
    -------
    xarray.Dataset or (xarray.Dataset, pandas.DataFrame)
        The tracks dataset (dims ``(run?, particle, time)``; time covers every
        frame from the first to the last, NaN where a particle is not seen;
        the calibration is kept in ``granflow_pixel_size``,
        ``granflow_frame_rate`` and ``granflow_orifice_px``). With
        ``drop_invalid=True`` also the report of dropped rows: the original
        columns plus ``reason``.

    Raises
    ------
    SchemaError
        Missing columns, non-integer ``frame``/``particle``/``run``, duplicate
        ``(run, particle, frame)`` rows, NaN or infinite ``x``/``y``,
        positions outside the container, or bad calibration values.
    """
    if not isinstance(df, pd.DataFrame):
        msg = (f"df must be a pandas.DataFrame with columns {list(REQUIRED_COLUMNS)}, "
               f"got {type(df).__name__}")
        raise SchemaError(msg)
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        msg = (
            f"DataFrame is missing column(s) {missing}; trackpy-shaped input needs "
            f"{list(REQUIRED_COLUMNS)} (optional 'run'), got columns {list(df.columns)}"
        )
        raise SchemaError(msg)
    scene = _as_scene(scene)
    px = _positive("pixel_size", pixel_size, "m per pixel")
    fps = _positive("frame_rate", frame_rate, "frames per second")
    try:
        x0_px, y0_px = (float(v) for v in orifice_px)
    except (TypeError, ValueError):
        msg = (f"orifice_px must be (x_px, y_px) of the orifice centre in pixels, "
               f"got {orifice_px!r}")
        raise SchemaError(msg) from None
    if not (math.isfinite(x0_px) and math.isfinite(y0_px)):
        msg = f"orifice_px must be finite pixel coordinates, got {orifice_px!r}"
        raise SchemaError(msg)
    tol = _tolerance(tolerance, scene.grain_diameter)
    has_run = "run" in df.columns
    chk = _Checker(len(df), drop_invalid, df.index)

    id_cols = (["run"] if has_run else []) + ["frame", "particle"]
    for col in id_cols:
        ok = _integral(df[col])
        vals = df[col].to_numpy()[~ok]
        chk.flag(~ok, f"non-integer {col}",
                 f"column {col!r} must hold whole numbers; got {_shown(vals)}")
    for col in ("x", "y"):
        arr = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=float, na_value=np.nan)
        bad = ~np.isfinite(arr)
        chk.flag(bad, f"non-finite {col}",
                 f"column {col!r} must be finite pixel positions; "
                 f"got {_shown(df[col].to_numpy()[bad])}")
    xs = pd.to_numeric(df["x"], errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    ys = pd.to_numeric(df["y"], errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    xm = scene.geometry.orifice_center + (xs - x0_px) * px
    zm = (y0_px - ys) * px
    out = _outside(scene, xm, zm, tol) & np.isfinite(xm) & np.isfinite(zm)
    if out.any():
        pairs = ", ".join(f"({a:.4g}, {b:.4g})" for a, b in
                          zip(xm[out][:_MAX_SHOWN], zm[out][:_MAX_SHOWN], strict=True))
        chk.flag(out, "outside container",
                 f"positions (x, z) = {pairs} m lie outside the {scene.geometry.kind} "
                 f"(walls from geometry.walls, 0 <= z <= H = {scene.geometry.height}) by more "
                 f"than the tolerance {tol:.3g} m; check orifice_px and pixel_size")
    # duplicates among rows that are otherwise fine
    keys = df[id_cols].copy()
    dup = keys.duplicated(keep=False).to_numpy() & ~chk.bad
    if dup.any():
        first = df.loc[dup, id_cols].drop_duplicates().head(_MAX_SHOWN).to_dict("records")
        chk.flag(dup, "duplicate (particle, frame)",
                 f"each (particle, frame{', run' if has_run else ''}) must appear once; "
                 f"duplicated keys {first}")
    good = ~chk.bad
    if not good.any():
        msg = "no valid rows left in the DataFrame (all were invalid or it is empty)"
        raise SchemaError(msg)
    frame = np.round(df["frame"].to_numpy(dtype=float)[good]).astype(np.int64)
    pid = np.round(df["particle"].to_numpy(dtype=float)[good]).astype(np.int64)
    runs = np.round(df["run"].to_numpy(dtype=float)[good]).astype(np.int64) if has_run else None
    f_lo, f_hi = int(frame.min()), int(frame.max())
    if f_hi - f_lo + 1 > MAX_FRAMES:
        msg = (f"column 'frame' spans frames {f_lo} to {f_hi} ({f_hi - f_lo + 1} frames), more "
               f"than the {MAX_FRAMES} frames a dense time axis may hold; check the frame "
               "numbers (or split the recording)")
        raise SchemaError(msg)
    ds = _assemble(xm[good], zm[good], frame, pid, runs, fps, scene)
    ds.attrs["granflow_pixel_size"] = px
    ds.attrs["granflow_frame_rate"] = fps
    ds.attrs["granflow_orifice_px"] = np.array([x0_px, y0_px])
    ds.attrs["history"] = history_line(
        f"granflow.ingest.tracks_from_dataframe(pixel_size={px!r}, frame_rate={fps!r}, "
        f"orifice_px=({x0_px!r}, {y0_px!r})): {int(good.sum())} rows"
    )
    if not drop_invalid:
        return ds
    ds.attrs["granflow_dropped"] = json.dumps(chk.counts)
    report = df.loc[chk.bad].copy()
    report["reason"] = chk.reasons[chk.bad]
    return ds, report


def _assemble(
    x: np.ndarray, z: np.ndarray, frame: np.ndarray, pid: np.ndarray,
    runs: np.ndarray | None, fps: float, scene: Scene,
) -> xr.Dataset:
    """Scatter validated rows onto a ``(run?, particle, time)`` grid of frames."""
    f0, f1 = int(frame.min()), int(frame.max())
    frames = np.arange(f0, f1 + 1)
    particles, p_idx = np.unique(pid, return_inverse=True)
    t_idx = frame - f0
    if runs is None:
        shape: tuple[int, ...] = (particles.size, frames.size)
        index: tuple[np.ndarray, ...] = (p_idx, t_idx)
        run_labels = None
    else:
        run_labels, r_idx = np.unique(runs, return_inverse=True)
        shape = (run_labels.size, particles.size, frames.size)
        index = (r_idx, p_idx, t_idx)
    xa = np.full(shape, np.nan)
    za = np.full(shape, np.nan)
    xa[index] = x
    za[index] = z
    return tracks_dataset(xa, za, frames / fps, particle=particles, run=run_labels, scene=scene)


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
    scene = _as_scene(scene)
    converted, original, cal = apply_units(
        {"x": x, "z": z, "time": time}, {"x": "m", "z": "m", "time": "s"}, units,
        grain_diameter=scene.grain_diameter)
    x, z, time = converted["x"], converted["z"], converted["time"]
    xa = _float_array("x", x)
    za = _float_array("z", z)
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
    t = _float_array("time", time)
    if t.ndim != 1 or t.size != xa.shape[-1]:
        msg = (f"time must be 1-D with {xa.shape[-1]} values (the last axis of x), "
               f"got shape {t.shape}")
        raise SchemaError(msg)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        msg = "time must be finite and strictly increasing (s)"
        raise SchemaError(msg)
    tol = _tolerance(tolerance, scene.grain_diameter)
    flat_x, flat_z = xa.reshape(-1), za.reshape(-1)
    n = flat_x.size
    chk = _Checker(n, drop_invalid)
    idx = np.indices(xa.shape).reshape(xa.ndim, -1)

    def where(mask: np.ndarray) -> str:
        hits = np.flatnonzero(mask)[:_MAX_SHOWN]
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
    out = _outside(scene, flat_x, flat_z, tol) & fin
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


def tracks_to_dataframe(
    ds: xr.Dataset,
    *,
    pixel_size: float | None = None,
    frame_rate: float | None = None,
    orifice_px: tuple[float, float] | None = None,
) -> pd.DataFrame:
    """A tracks dataset back in trackpy form (pixels, image ``y`` down).

    Parameters
    ----------
    ds : xarray.Dataset
        A granflow tracks dataset.
    pixel_size, frame_rate, orifice_px : optional
        Calibration (m px-1, s-1, pixels); default the values stored by
        :func:`tracks_from_dataframe` in the attributes. Without them the
        frame rate defaults to ``1 / (time[1] - time[0])`` and positions stay
        in metres relative to the orifice (``pixel_size = 1``, ``y = -z``).

    Returns
    -------
    pandas.DataFrame
        Columns ``x``, ``y``, ``frame``, ``particle`` (and ``run``), one row
        per seen position, sorted by (run,) frame and particle.
    """
    require_kind(ds, "tracks", "tracks_to_dataframe()")
    a = ds.attrs
    px = float(pixel_size if pixel_size is not None else a.get("granflow_pixel_size", 1.0))
    if frame_rate is None and "granflow_frame_rate" in a:
        frame_rate = float(a["granflow_frame_rate"])
    t = ds["time"].values
    if frame_rate is None:
        frame_rate = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else 1.0
    fps = _positive("frame_rate", frame_rate, "frames per second")
    o = orifice_px if orifice_px is not None else a.get("granflow_orifice_px", (0.0, 0.0))
    x0_px, y0_px = (float(v) for v in np.asarray(o).reshape(-1)[:2])
    xc = float(a.get("scene_orifice_center", 0.0))
    order = [d for d in ("run", "particle", "time") if d in ds["x"].dims]
    xs = ds["x"].transpose(*order).values
    zs = ds["z"].transpose(*order).values
    seen = np.isfinite(xs) & np.isfinite(zs)
    idx = np.nonzero(seen)
    out: dict[str, Any] = {}
    out["x"] = (xs[idx] - xc) / px + x0_px
    out["y"] = y0_px - zs[idx] / px
    out["frame"] = np.round(t[idx[-1]] * fps).astype(np.int64)
    out["particle"] = ds["particle"].values[idx[-2]]
    if "run" in order:
        out["run"] = ds["run"].values[idx[0]]
    df = pd.DataFrame(out)
    keys = (["run"] if "run" in order else []) + ["frame", "particle"]
    return df.sort_values(keys, kind="stable").reset_index(drop=True)
