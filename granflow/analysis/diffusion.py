"""Random displacements of particle tracks (the numerics of ``granflow.tracks.diffusion``).

The public functions are :func:`granflow.tracks.diffusion` and
:func:`granflow.tracks.peclet` (:mod:`granflow.analysis.tracks`), which
check their arguments (:func:`check_tracks`, with :func:`uniform_frames`
judging the frame spacing against the precision of the time values; both
in :mod:`granflow.analysis._frames`), take the mean flow from a field or
from the tracks themselves (:mod:`granflow.analysis._meanflow`) and call
:func:`random_displacements`, here: the mean squared random displacement
after removing the mean flow along each path (compiled lag sums over chunks
of particles; the mean of a product of two random displacements when a
held-out mean flow is given), its local exponent, the crossover to
diffusive motion and bootstrap errors over particles or runs. The
stationarity check (the MSDs of the segments starting in each third of the
record, their contrast against its bootstrap error, a warning beyond
:data:`STATIONARITY_Z`) is in :mod:`granflow.analysis._stationarity`, the
Peclet numbers in :mod:`granflow.analysis._peclet`; the names this module
has always offered (``check_tracks``, ``Frames``, ``STATIONARITY_Z``, ...)
are importable from it.

This module does not bin: the mean flow comes in as a function
``mean_flow(x, z) -> (u, v)``. Heavy imports (numba) happen on first use.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import xarray as xr

from granflow.analysis._frames import Frames, check_tracks, uniform_frames
from granflow.analysis._meanflow import block_edges
from granflow.analysis._peclet import crossover, local_exponent
from granflow.analysis._stationarity import (
    STATIONARITY_Z,
    block_contrast,
    stationarity_lag,
    warn_not_stationary,
)
from granflow.core.scene import Scene
from granflow.exceptions import GranflowWarning, ParameterError, SchemaError

__all__ = ["STATIONARITY_Z", "Frames", "HeldOut", "MeanFlow", "check_tracks", "crossover",
           "local_exponent", "random_displacements", "uniform_frames"]

#: ``mean_flow(x, z) -> (u, v)``: mean velocities (m s-1) at positions (m).
MeanFlow = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
#: ``held_out(x, z, step, row, u, v) -> ((u1, v1), (u2, v2))``: two independent mean flows
#: at step midpoints ``(x, z)``, given also each step's index, its track (row) and velocity.
HeldOut = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                   tuple[tuple[np.ndarray, np.ndarray], ...]]

_KERNELS: dict[str, Any] = {}


def _lag_sums_py(rx, rz, qx, qz, cum, inwin, lags, blk, sx, sz, nn):  # type: ignore[no-untyped-def]
    """Per-row, per-time-block sums of products of random displacements at each lag (numba body).

    ``rx``, ``rz`` and ``qx``, ``qz``: two cumulative random displacements
    (rows, T) of the same paths (about two mean flows; the same arrays for
    squares); ``cum``: cumulative count of seen steps; a segment (t, t + k)
    counts when all its k steps are seen and it starts inside the window; it
    is summed into ``sx[r, blk[t], j]`` (``blk``: the time block of each
    start frame), likewise ``sz`` and the count ``nn``.
    """
    n_r, n_t = rx.shape
    for r in range(n_r):
        for j in range(lags.size):
            k = lags[j]
            for t in range(n_t - k):
                if not inwin[r, t] or cum[r, t + k] - cum[r, t] != k:
                    continue
                b = blk[t]
                sx[r, b, j] += (rx[r, t + k] - rx[r, t]) * (qx[r, t + k] - qx[r, t])
                sz[r, b, j] += (rz[r, t + k] - rz[r, t]) * (qz[r, t + k] - qz[r, t])
                nn[r, b, j] += 1


def _lag_kernel() -> Any:
    if "lags" not in _KERNELS:
        import numba

        _KERNELS["lags"] = numba.njit(cache=True, nogil=True)(_lag_sums_py)
    return _KERNELS["lags"]


def _cumulative(sx: np.ndarray, sz: np.ndarray, ok: np.ndarray, um: np.ndarray, vm: np.ndarray,
                dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative random displacements (rows, T) of steps ``sx``, ``sz`` about ``(um, vm)``."""
    rx = np.zeros(sx.shape)
    rz = np.zeros(sz.shape)
    rx[ok] = sx[ok] - um * dt
    rz[ok] = sz[ok] + vm * dt
    zero = np.zeros((sx.shape[0], 1))
    return (np.concatenate([zero, np.cumsum(rx, axis=1)], axis=1),
            np.concatenate([zero, np.cumsum(rz, axis=1)], axis=1))


def _groups(tracks: xr.Dataset, n_units: int, resample: str) -> np.ndarray:
    """Bootstrap unit of each ``(run, particle)`` row: itself, or its run (``resample="run"``)."""
    if resample != "run":
        return np.arange(n_units)
    n_runs = tracks.sizes.get("run", 1)
    if n_runs < 3:
        msg = (f"resample='run' needs at least 3 runs to bootstrap over, the tracks have "
               f"{n_runs}; use resample='particle'")
        raise ParameterError(msg)
    return np.repeat(np.arange(n_runs), n_units // n_runs)


def _by_group(a: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Sum the rows of ``a`` over each bootstrap unit (rows ordered by ``group``)."""
    _, first = np.unique(group, return_index=True)
    return np.add.reduceat(a, np.sort(first), axis=0)


def random_displacements(
    tracks: xr.Dataset,
    frames: Frames,
    mean_flow: MeanFlow,
    *,
    held_out: HeldOut | None = None,
    n_boot: int,
    seed: int,
    alpha_threshold: float,
    chunk_elements: int,
    resample: str = "particle",
) -> xr.Dataset:
    """Mean squared random displacements of ``tracks`` about ``mean_flow``.

    Parameters
    ----------
    tracks : xarray.Dataset
        A granflow tracks dataset, checked by :func:`check_tracks`.
    frames : Frames
        Its window, frames and lags (:func:`check_tracks`).
    mean_flow : callable
        ``mean_flow(x, z) -> (u, v)``: the mean velocities (m s-1, ``v``
        downward) at step midpoints (m).
    held_out : callable, optional
        ``held_out(x, z, step, row, u, v) -> ((u1, v1), (u2, v2))``: two
        mean flows at the step midpoints independent of the step's track
        and of each other, given also the index of each step, its track and
        its velocity (all the steps of the tracks of a chunk at once); the
        MSD is then the mean of the product of the random displacements
        about the two (see :func:`granflow.tracks.diffusion`) and
        ``mean_flow`` is not used; else the mean square about ``mean_flow``.
    n_boot, seed, alpha_threshold, resample
        As for :func:`granflow.tracks.diffusion`.
    chunk_elements : int
        Positions per chunk of particles (bounds temporary memory).

    Returns
    -------
    xarray.Dataset
        The result of :func:`granflow.tracks.diffusion` (see there), without
        its provenance attributes.
    """
    scene = Scene.from_attrs(tracks.attrs)
    d = scene.grain_diameter
    win, t, dt, lag_f = frames
    K = lag_f.size
    order = [dim for dim in ("run", "particle", "time") if dim in tracks["x"].dims]
    xs_all = tracks["x"].transpose(*order).values.reshape(-1, t.size)
    zs_all = tracks["z"].transpose(*order).values.reshape(-1, t.size)
    n_units = xs_all.shape[0]
    Sx = np.zeros((n_units, K))
    Sz = np.zeros((n_units, K))
    N = np.zeros((n_units, K))
    SV = np.zeros(n_units)
    NV = np.zeros(n_units)
    rows = max(1, chunk_elements // (8 * t.size))
    lag_kernel = _lag_kernel()
    blk = np.clip(np.searchsorted(block_edges(t.size - 1, 3), np.arange(t.size), side="right")
                  - 1, 0, 2).astype(np.int64)
    jt = stationarity_lag(lag_f, t.size)
    SB = np.zeros((3, 3, K))  # (x, z, count) sums per (block, lag)
    ST = np.zeros((n_units, 3, 3))  # per unit, (x, z, count) per block at the test lag
    for a in range(0, n_units, rows):
        xs = np.asarray(xs_all[a:a + rows], dtype=float)
        zs = np.asarray(zs_all[a:a + rows], dtype=float)
        sx = np.diff(xs, axis=1)
        sz = np.diff(zs, axis=1)
        ok = np.isfinite(sx) & np.isfinite(sz)
        xm = (xs[:, 1:] + xs[:, :-1])[ok] * 0.5
        zm = (zs[:, 1:] + zs[:, :-1])[ok] * 0.5
        if held_out is None:
            Rx, Rz = _cumulative(sx, sz, ok, *mean_flow(xm, zm), dt)
            Qx, Qz = Rx, Rz
        else:
            row, step = np.nonzero(ok)
            one, two = held_out(xm, zm, step, a + row, sx[ok] / dt, -sz[ok] / dt)
            Rx, Rz = _cumulative(sx, sz, ok, *one, dt)
            Qx, Qz = _cumulative(sx, sz, ok, *two, dt)
        C = np.concatenate([np.zeros((xs.shape[0], 1), dtype=np.int64),
                            np.cumsum(ok, axis=1, dtype=np.int64)], axis=1)
        with np.errstate(invalid="ignore"):
            inwin = (xs >= win[0]) & (xs <= win[1]) & (zs >= win[2]) & (zs <= win[3])
        stepwin = ok & inwin[:, :-1]
        SV[a:a + rows] = np.where(stepwin, -sz, 0.0).sum(axis=1) / dt
        NV[a:a + rows] = stepwin.sum(axis=1)
        part = np.zeros((3, xs.shape[0], 3, K))
        lag_kernel(Rx, Rz, Qx, Qz, C, inwin, lag_f, blk, part[0], part[1], part[2])
        Sx[a:a + rows], Sz[a:a + rows], N[a:a + rows] = part.sum(axis=2)
        SB += part.sum(axis=1)
        ST[a:a + rows] = part[:, :, :, jt].transpose(1, 0, 2)
    used = N.sum(axis=1) > 0
    if not used.any():
        msg = f"no particle segment starts inside the window {win!r} (m); widen window or max_lag"
        raise SchemaError(msg)
    group = _groups(tracks, n_units, resample)
    Sx, Sz, N, SV, NV, ST = (_by_group(a[used], group[used]) for a in (Sx, Sz, N, SV, NV, ST))
    n_used = N.shape[0]
    if resample == "run" and n_used < 3:
        msg = (f"resample='run' needs at least 3 runs with segments in the window, got {n_used}; "
               "use resample='particle'")
        raise ParameterError(msg)
    # bootstrap standard deviations over few whole runs are scaled by sqrt(R / (R - 1))
    inflate = math.sqrt(n_used / (n_used - 1)) if resample == "run" else 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        msd_x = Sx.sum(0) / N.sum(0)
        msd_z = Sz.sum(0) / N.sum(0)
        V = SV.sum() / NV.sum()
        rng = np.random.default_rng(seed)
        W = rng.multinomial(n_used, np.full(n_used, 1.0 / n_used), size=n_boot).astype(float)
        WN = W @ N
        bx = (W @ Sx) / WN
        bz = (W @ Sz) / WN
        bV = (W @ SV) / (W @ NV)
    contrast, contrast_err = block_contrast(ST, W, inflate)
    if inflate != 1.0:  # spread the replicates about their mean, so every use sees the scale
        bx = bx.mean(0) + inflate * (bx - bx.mean(0))
        bz = bz.mean(0) + inflate * (bz - bz.mean(0))
        bV = bV.mean() + inflate * (bV - bV.mean())
    for name, m in (("msd_x", msd_x), ("msd_z", msd_z)):
        bad = ~(m > 0)
        if bad.any():
            warnings.warn(
                f"diffusion(): {name} is not positive at {int(bad.sum())} of {m.size} lags "
                f"(first at lag {int(lag_f[np.argmax(bad)])} frames): too few segments for the "
                "cross-fitted estimate there; those lags are NaN", GranflowWarning, stacklevel=3)
            m[bad] = np.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        msd_block = SB[:2] / SB[2]
    if np.all(np.isfinite(contrast_err)) and np.all(contrast_err > 0):
        stationary = int(warn_not_stationary(contrast, contrast_err, int(lag_f[jt]),
                                              msd_block[:, :, jt]))
    else:
        stationary = -1
    lag_s = lag_f * dt
    fallen = V * lag_s
    ax, az = local_exponent(lag_s, msd_x), local_exponent(lag_s, msd_z)
    bax, baz = local_exponent(lag_s, bx), local_exponent(lag_s, bz)
    cx = crossover(fallen / d, ax, alpha_threshold)
    cz = crossover(fallen / d, az, alpha_threshold)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cx_b = [crossover(bV[i] * lag_s / d, bax[i], alpha_threshold) for i in range(n_boot)]
        cz_b = [crossover(bV[i] * lag_s / d, baz[i], alpha_threshold) for i in range(n_boot)]
        cx_err = float(np.nanstd(cx_b, ddof=1)) if np.isfinite(cx) and n_boot > 1 else math.nan
        cz_err = float(np.nanstd(cz_b, ddof=1)) if np.isfinite(cz) and n_boot > 1 else math.nan
        ddof = 1 if n_boot > 1 else 0
        ex, ez, eV = bx.std(0, ddof=ddof), bz.std(0, ddof=ddof), float(np.std(bV, ddof=ddof))
    def var(dims: Any, values: Any, units: str, long_name: str) -> tuple[Any, Any, dict[str, str]]:
        return (dims, values, {"units": units, "long_name": long_name})

    coords = {
        "lag": var("lag", lag_s, "s", "time lag"),
        "lag_frames": var("lag", lag_f, "1", "time lag in frames"),
        "fallen": var("lag", fallen, "m", "distance fallen V * lag"),
        "fallen_d": var("lag", fallen / d, "1", "distance fallen in grain diameters"),
        "block": var("block", np.arange(3), "1", "third of the record where segments start"),
    }
    data = {
        "msd_x": var("lag", msd_x, "m2", "mean squared random displacement <dx^2>"),
        "msd_z": var("lag", msd_z, "m2", "mean squared random displacement <dz^2>"),
        "msd_x_err": var("lag", ex, "m2", "bootstrap standard error of msd_x"),
        "msd_z_err": var("lag", ez, "m2", "bootstrap standard error of msd_z"),
        "alpha_x": var("lag", ax, "1", "local exponent d log msd_x / d log lag"),
        "alpha_z": var("lag", az, "1", "local exponent d log msd_z / d log lag"),
        "n_samples": var("lag", N.sum(0).astype(np.int64), "1", "segments averaged"),
        "n_particles": var("lag", (N > 0).sum(0).astype(np.int64), "1", "particles contributing"),
        "V": var((), V, "m s-1", "mean downward speed in the window"),
        "V_err": var((), eV, "m s-1", "bootstrap standard error of V"),
        "crossover_x": var((), cx, "1", "distance fallen (d) where alpha_x falls to threshold"),
        "crossover_z": var((), cz, "1", "distance fallen (d) where alpha_z falls to threshold"),
        "crossover_x_err": var((), cx_err, "1", "bootstrap error of crossover_x"),
        "crossover_z_err": var((), cz_err, "1", "bootstrap error of crossover_z"),
        "msd_x_boot": var(("boot", "lag"), bx, "m2", "bootstrap replicates of msd_x"),
        "msd_z_boot": var(("boot", "lag"), bz, "m2", "bootstrap replicates of msd_z"),
        "V_boot": var(("boot",), bV, "m s-1", "bootstrap replicates of V"),
        "msd_x_block": var(("block", "lag"), msd_block[0], "m2",
                           "msd_x of the segments starting in each third of the record"),
        "msd_z_block": var(("block", "lag"), msd_block[1], "m2",
                           "msd_z of the segments starting in each third of the record"),
    }
    for i, ax in enumerate("xz"):
        data[f"block_contrast_{ax}"] = var(
            (), contrast[i], "1", f"((M_0 + M_2) / 2 - M_1) / M of msd_{ax} per third at the "
            "stationarity lag (0 in a stationary record)")
        data[f"block_contrast_{ax}_err"] = var((), contrast_err[i], "1",
                                               f"bootstrap error of block_contrast_{ax}")
    out = xr.Dataset(data, coords=coords)
    out.attrs.update({k: v for k, v in tracks.attrs.items() if k.startswith("scene_")})
    out.attrs.update({
        "Conventions": "CF-1.10",
        "granflow_result": "diffusion",
        "granflow_window": np.asarray(win, dtype=float),
        "granflow_alpha_threshold": float(alpha_threshold),
        "granflow_frame_interval": dt,
        "granflow_stationarity_lag_frames": int(lag_f[jt]),
        "granflow_stationary": stationary,
    })
    return out
