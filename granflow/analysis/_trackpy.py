"""trackpy DataFrames to tracks datasets and back (``granflow.ingest``'s DataFrame half).

:func:`tracks_from_dataframe` converts one row per ``(particle, frame)`` in
image pixels (``y`` down) to a validated tracks dataset in SI;
:func:`tracks_to_dataframe` goes back. The conventions are in
:mod:`granflow.analysis.ingest`, the public namespace ``granflow.ingest``,
which re-exports both.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any, Literal, overload

import numpy as np
import pandas as pd
import xarray as xr

from granflow.analysis._ingest_checks import (
    MAX_SHOWN,
    Checker,
    as_scene,
    check_tolerance,
    integral,
    outside,
    positive,
    show_values,
)
from granflow.analysis.checks import require_kind
from granflow.core.provenance import history_line
from granflow.core.scene import Scene
from granflow.core.schema import tracks_dataset
from granflow.exceptions import SchemaError

__all__ = ["MAX_FRAMES", "REQUIRED_COLUMNS", "tracks_from_dataframe", "tracks_to_dataframe"]

#: Columns a trackpy-shaped DataFrame must have (``run`` is optional).
REQUIRED_COLUMNS = ("x", "y", "frame", "particle")

#: Attributes recording the pixel calibration (used by :func:`tracks_to_dataframe`).
_CAL_ATTRS = ("granflow_pixel_size", "granflow_frame_rate", "granflow_orifice_px")

#: Longest dense time axis (frames from the first to the last) a DataFrame may span.
MAX_FRAMES = 10_000_000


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
    scene = as_scene(scene)
    px = positive("pixel_size", pixel_size, "m per pixel")
    fps = positive("frame_rate", frame_rate, "frames per second")
    try:
        x0_px, y0_px = (float(v) for v in orifice_px)
    except (TypeError, ValueError):
        msg = (f"orifice_px must be (x_px, y_px) of the orifice centre in pixels, "
               f"got {orifice_px!r}")
        raise SchemaError(msg) from None
    if not (math.isfinite(x0_px) and math.isfinite(y0_px)):
        msg = f"orifice_px must be finite pixel coordinates, got {orifice_px!r}"
        raise SchemaError(msg)
    tol = check_tolerance(tolerance, scene.grain_diameter)
    has_run = "run" in df.columns
    chk = Checker(len(df), drop_invalid, df.index)

    id_cols = (["run"] if has_run else []) + ["frame", "particle"]
    for col in id_cols:
        ok = integral(df[col])
        vals = df[col].to_numpy()[~ok]
        chk.flag(~ok, f"non-integer {col}",
                 f"column {col!r} must hold whole numbers; got {show_values(vals)}")
    for col in ("x", "y"):
        arr = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=float, na_value=np.nan)
        bad = ~np.isfinite(arr)
        chk.flag(bad, f"non-finite {col}",
                 f"column {col!r} must be finite pixel positions; "
                 f"got {show_values(df[col].to_numpy()[bad])}")
    xs = pd.to_numeric(df["x"], errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    ys = pd.to_numeric(df["y"], errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    xm = scene.geometry.orifice_center + (xs - x0_px) * px
    zm = (y0_px - ys) * px
    out = outside(scene, xm, zm, tol) & np.isfinite(xm) & np.isfinite(zm)
    if out.any():
        pairs = ", ".join(f"({a:.4g}, {b:.4g})" for a, b in
                          zip(xm[out][:MAX_SHOWN], zm[out][:MAX_SHOWN], strict=True))
        chk.flag(out, "outside container",
                 f"positions (x, z) = {pairs} m lie outside the {scene.geometry.kind} "
                 f"(walls from geometry.walls, 0 <= z <= H = {scene.geometry.height}) by more "
                 f"than the tolerance {tol:.3g} m; check orifice_px and pixel_size")
    # duplicates among rows that are otherwise fine
    keys = df[id_cols].copy()
    dup = keys.duplicated(keep=False).to_numpy() & ~chk.bad
    if dup.any():
        first = df.loc[dup, id_cols].drop_duplicates().head(MAX_SHOWN).to_dict("records")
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
    fps = positive("frame_rate", frame_rate, "frames per second")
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
