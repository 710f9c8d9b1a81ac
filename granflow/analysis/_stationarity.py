"""The stationarity check of ``granflow.tracks.diffusion``: the MSD per third of the record.

The record is cut into three time blocks by the start frame of each
segment; at one lag (:func:`stationarity_lag`, the longest up to half a block) the
MSDs ``M_0, M_1, M_2`` of the segments starting in each block give the
contrast ``((M_0 + M_2) / 2 - M_1) / M`` (:func:`block_contrast`), 0 in
expectation for a steady record, with its bootstrap error; beyond
:data:`STATIONARITY_Z` errors on either axis :func:`warn_not_stationary`
warns. The physics and the calibration are in the Notes of
:func:`granflow.tracks.diffusion`. Re-exported by
:mod:`granflow.analysis.diffusion`.
"""

from __future__ import annotations

import warnings

import numpy as np

from granflow.exceptions import GranflowWarning

__all__ = ["STATIONARITY_Z", "block_contrast", "stationarity_lag", "warn_not_stationary"]

#: A block contrast beyond this many of its standard errors flags the record as not stationary
#: (two-sided; a false alarm in 0.27 % of stationary records per axis for a Gaussian contrast).
STATIONARITY_Z = 3.0


def stationarity_lag(lag_f: np.ndarray, n_time: int) -> int:
    """Index of the lag of the stationarity test: the longest up to half a time block."""
    ok = np.flatnonzero(lag_f <= max(1, (n_time - 1) // 6))
    return int(ok[-1]) if ok.size else 0


def block_contrast(st: np.ndarray, w: np.ndarray, inflate: float) -> tuple[np.ndarray, ...]:
    """Relative contrast ``((M_0 + M_2) / 2 - M_1) / M`` of the per-block MSDs, per axis.

    ``st`` (units, (x, z, count), block) holds each bootstrap unit's sums at
    the test lag, ``w`` (boot, units) the bootstrap weights. Returns the
    contrast and its bootstrap standard error (scaled by ``inflate``), each
    ``(2,)`` for x and z; NaN when a block has no segment.
    """
    def contrast(s: np.ndarray) -> np.ndarray:  # s (..., 3, 3) -> (..., 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            m = s[..., :2, :] / s[..., 2:3, :]
            pooled = s[..., :2, :].sum(-1) / s[..., 2:3, :].sum(-1)
            return (0.5 * (m[..., 0] + m[..., 2]) - m[..., 1]) / pooled

    c = contrast(st.sum(0))
    if not np.all(st[:, 2, :].sum(0) > 0):
        return np.full(2, np.nan), np.full(2, np.nan)
    boot = contrast((w @ st.reshape(st.shape[0], -1)).reshape(w.shape[0], 3, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        err = inflate * np.nanstd(boot, axis=0, ddof=1)
    return c, err


def warn_not_stationary(contrast: np.ndarray, err: np.ndarray, lag: int,
                         msd_block: np.ndarray) -> bool:
    """Warn (and return False) when a block contrast exceeds :data:`STATIONARITY_Z` errors."""
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.abs(contrast) / err
    bad = [ax for ax, zz in zip("xz", z) if zz > STATIONARITY_Z]
    if not bad:
        return True
    parts = "; ".join(
        f"<d{ax}^2> per third {', '.join(f'{v:.3g}' for v in msd_block[i])} m2: contrast "
        f"{contrast[i]:+.3g} +- {err[i]:.2g}" for i, ax in enumerate("xz") if ax in bad)
    warnings.warn(
        f"diffusion(): the record is not stationary: at lag {lag} frames the MSD of the "
        "segments starting in the middle third of the record is not the mean of those starting "
        f"in the first and last thirds (beyond {STATIONARITY_Z:g} standard errors; {parts}). "
        "A mean flow that changes during the record biases the MSD (high: the flow removed is "
        "not the flow of the moment), whichever field removes it; analyse a steady part of the "
        "record (tracks.isel(time=...)) or shorter records; attrs['granflow_stationary'] = 0",
        GranflowWarning, stacklevel=4)
    return False
