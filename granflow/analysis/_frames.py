"""The frames and lags of a diffusion measurement: the checks of ``granflow.tracks.diffusion``.

:func:`check_tracks` checks the arguments of :func:`granflow.tracks.diffusion`
(the tracks, the window, the bootstrap count) and returns the measurement's
:class:`Frames`: the window, the uniform frame times, the frame interval and
the lags. :func:`uniform_frames` judges the frame spacing against the
precision of the time values (float32 times are fine). Re-exported by
:mod:`granflow.analysis.diffusion`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import xarray as xr

from granflow.analysis.checks import require_kind
from granflow.core.scene import Scene
from granflow.exceptions import SchemaError

__all__ = ["Frames", "check_tracks", "uniform_frames"]


def _lags(n_time: int, max_lag: int | None, lags: Sequence[int] | None) -> np.ndarray:
    if lags is not None:
        out = np.unique(np.asarray(lags, dtype=np.int64))
        if out.size == 0 or out[0] < 1 or out[-1] >= n_time:
            msg = f"lags must be whole frames in [1, {n_time - 1}], got {list(lags)!r}"
            raise SchemaError(msg)
        return out
    m = n_time // 2 if max_lag is None else int(max_lag)
    if not 1 <= m <= n_time - 1:
        msg = f"max_lag must be a whole number of frames in [1, {n_time - 1}], got {max_lag!r}"
        raise SchemaError(msg)
    return np.unique(np.round(np.geomspace(1, m, 48)).astype(np.int64))


def _no_segment_window(
    tracks: xr.Dataset, window: tuple[float, float, float, float] | None
) -> tuple[float, ...] | None:
    """The window when no particle is seen inside it in two consecutive frames, else None.

    Used only to explain why invalid tracks (e.g. all NaN, or far outside the
    container) cannot give a diffusion curve; any doubt answers None.
    """
    if tracks.attrs.get("granflow_kind") != "tracks":
        return None
    try:
        win = Scene.from_attrs(tracks.attrs).window_or_container if window is None else tuple(
            float(w) for w in window)
        x = np.asarray(tracks["x"].transpose(..., "time").values, dtype=float)
        z = np.asarray(tracks["z"].transpose(..., "time").values, dtype=float)
        with np.errstate(invalid="ignore"):
            seen = np.isfinite(x) & np.isfinite(z)
            inwin = seen & (x >= win[0]) & (x <= win[1]) & (z >= win[2]) & (z <= win[3])
        if bool((inwin[..., :-1] & seen[..., 1:]).any()):
            return None
        return tuple(float(w) for w in win)
    except Exception:  # noqa: BLE001 - only an explanation; the schema error is raised anyway
        return None


class Frames(NamedTuple):
    """The checked geometry of a diffusion measurement (from :func:`check_tracks`)."""

    #: ``(x_min, x_max, z_min, z_max)`` (m), where segments start.
    window: tuple[float, ...]
    #: Frame times (s), uniformly spaced.
    time: np.ndarray
    #: Frame interval (s).
    dt: float
    #: Lags in frames, ascending.
    lags: np.ndarray


def check_tracks(
    tracks: xr.Dataset,
    *,
    window: tuple[float, float, float, float] | None = None,
    max_lag: int | None = None,
    lags: Sequence[int] | None = None,
    n_boot: int = 200,
) -> Frames:
    """Check the arguments of :func:`granflow.tracks.diffusion`; the window, frames and lags.

    Raises
    ------
    SchemaError
        Not a tracks dataset (naming the window when no particle is seen in
        it), ``n_boot < 2``, a bad window, fewer than 3 or unevenly spaced
        frames, or lags outside the record.
    """
    try:
        require_kind(tracks, "tracks", "diffusion()")
    except SchemaError as exc:
        win0 = _no_segment_window(tracks, window)
        if win0 is None:
            raise
        msg = f"no particle segment starts inside the window {win0!r} (m); {exc}"
        raise SchemaError(msg) from None
    if isinstance(n_boot, bool) or not isinstance(n_boot, int | np.integer) or n_boot < 2:
        msg = f"n_boot must be a whole number of bootstrap resamples >= 2, got {n_boot!r}"
        raise SchemaError(msg)
    scene = Scene.from_attrs(tracks.attrs)
    win = scene.window_or_container if window is None else tuple(float(w) for w in window)
    if len(win) != 4 or not (win[0] < win[1] and win[2] < win[3]):
        msg = f"window must be (x_min, x_max, z_min, z_max) in m with min < max, got {window!r}"
        raise SchemaError(msg)
    t_raw = np.asarray(tracks["time"].values)
    t = t_raw.astype(float)
    if t.size < 3:
        msg = f"diffusion needs at least 3 frames, the tracks have {t.size}"
        raise SchemaError(msg)
    dt, resid, tol = uniform_frames(t_raw)
    if resid > 1e-6 * dt and tol > 0.1 * dt:
        msg = (
            "the time values cannot resolve the frames: they are not uniformly spaced to "
            f"their own precision, and single-precision round-off at |t| up to "
            f"{float(np.max(np.abs(t))):.6g} s ({tol:.3g} s) is more than a tenth of the frame "
            f"interval {dt:.3g} s; give times from the start of the record (t - t[0]) or from "
            "the frame indices (time = frame / frame_rate)"
        )
        raise SchemaError(msg)
    if resid > tol:
        msg = (
            "diffusion needs uniformly spaced frames: the time coordinate departs from "
            f"t0 + k dt (dt = {dt:.6g} s) by up to {resid:.3g} s = {resid / dt:.3g} of a step "
            f"at frame {int(np.argmax(np.abs(t - t[0] - dt * np.arange(t.size))))}, more than "
            f"the round-off of its values ({tol:.3g} s); a missing frame? Give every frame "
            "(NaN positions where a particle is unseen), or rebuild the times from the frame "
            "indices (time = frame / frame_rate)"
        )
        raise SchemaError(msg)
    uniform = t[0] + dt * np.arange(t.size)
    return Frames(tuple(win), uniform, dt, _lags(t.size, max_lag, lags))


def uniform_frames(time: np.ndarray) -> tuple[float, float, float]:
    """The frame interval of ``time`` and how far the frames are from uniform.

    The interval ``dt`` (s) is the least-squares slope of the times against
    the frame index (the spacing recovered from the frame indices). The
    largest departure from that line is to be judged against the precision
    of the values: ``4 eps |t|max`` (a value rounded to ``eps`` relative
    precision is within ``eps |t| / 2`` of its true time), with ``eps`` of
    the dtype, and where the times are not uniform to that, of single
    precision: times are often recorded in single precision (camera or
    simulation output) and converted to seconds afterwards, which keeps
    their round-off. At least ``1e-6 dt``; integer times are exact.

    Returns
    -------
    (dt, departure, tolerance) : tuple of float
        All in seconds.
    """
    t = np.asarray(time, dtype=float)
    k = np.arange(t.size, dtype=float)
    kc = k - k.mean()
    dt = float(np.dot(kc, t - t.mean()) / np.dot(kc, kc))
    resid = float(np.max(np.abs(t - t.mean() - dt * kc)))
    dtype = np.asarray(time).dtype
    floating = np.issubdtype(dtype, np.floating)
    eps = float(np.finfo(dtype).eps) if floating else 0.0
    tmax = float(np.max(np.abs(t)))
    tol = max(4.0 * eps * tmax, 1e-6 * abs(dt))
    if resid > tol and floating:  # not uniform to the dtype's precision: to single precision?
        tol = max(4.0 * max(eps, float(np.finfo(np.float32).eps)) * tmax, 1e-6 * abs(dt))
    return dt, resid, tol
