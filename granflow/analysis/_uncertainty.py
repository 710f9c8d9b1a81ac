"""Honest standard errors for :func:`granflow.analysis.fitting.fit_b`.

What a fit's stated error accounts for, and how (summarised in
:func:`~granflow.analysis.fitting.fit_b`; calibrated in
``tests/analysis/test_fit_coverage.py``):

* **The cells' own errors** ``s = v_std / sqrt(count)`` (:func:`cell_sigma`),
  made safe by :func:`regularise`: per row, a cell with zero or missing
  spread (``v_std`` 0 or NaN, ``count`` 0) gets the row's median standard
  error, and no cell gets less than :data:`SIGMA_FLOOR` times that median,
  so no cell carries more than ``1 / SIGMA_FLOOR**2`` = 25 times a typical
  cell's weight. Negative ``v_std`` or ``count`` is refused.
* **Misfit**: the Birge ratio; a weighted fit's variance is multiplied by
  its reduced chi-squared when that exceeds 1.
* **Residuals correlated along x** (a smooth misfit, smoothed data): the
  leading lags whose pooled autocorrelation is significant (each above
  ``2 / sqrt(pairs)``, :func:`window`; white residuals pass in about 98 %
  of fits) are kept, and the noise's correlation at those lags is solved
  from the residuals' lag sums with the bias of the fitted directions
  removed (:func:`residual_correlation`). The variance of a linear estimate
  ``h . y`` is then inflated by ``h K h / h h`` (:func:`inflation`), and
  its number of degrees of freedom is Satterthwaite's for that quadratic
  form of the residuals (:func:`satterthwaite`): the error is itself
  uncertain, and ``b +- t(dof) b_stderr`` has the stated probability.
* **Samples correlated in time** (``average="time"``): the frames' pooled
  autocorrelation gives the integrated time ``tau = 1 + 2 sum rho_k``
  (:func:`frame_tau`, same window); the mean of ``N`` frames has the error
  of ``N / tau`` independent ones, taken from the spread of the frames'
  own projections (:func:`series_variance`), scaled by the chi-squared only
  where that exceeds 1 by more than twice its noise. Runs are independent:
  averaged over ``run``, the runs are the blocks.
* **The flux check** uses the data alone (:func:`scatter`: second
  differences), so a mismatch absorbed into the fit cannot hide itself.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from granflow.exceptions import SchemaError

__all__ = [
    "FLUX_NSIGMA",
    "FLUX_RTOL",
    "MIN_FRAMES",
    "SIGMA_FLOOR",
    "cell_sigma",
    "frame_tau",
    "inflation",
    "lag_system",
    "pooled_rho",
    "regularise",
    "residual_correlation",
    "satterthwaite",
    "scatter",
    "series_variance",
    "smooth_along_x",
    "window",
]

#: Smallest standard error a cell may have, as a fraction of its row's median.
SIGMA_FLOOR = 0.2
#: A row's flux differs from the model's when by more than this many standard errors ...
FLUX_NSIGMA = 4.0
#: ... and by more than this fraction (the accuracy of models and of interpolation).
FLUX_RTOL = 1e-3
#: Fewest frames or runs ``average=`` accepts.
MIN_FRAMES = 4
#: A lag's correlation counts when above ``SIGNIFICANCE / sqrt(pairs)``.
SIGNIFICANCE = 2.0


def cell_sigma(std: np.ndarray, cnt: np.ndarray, what: str) -> np.ndarray:
    """Standard errors ``std / sqrt(cnt)``: NaN where missing (NaN, ``count`` 0), 0 where zero.

    Raises
    ------
    SchemaError
        Negative ``v_std`` or ``count`` somewhere.
    """
    with np.errstate(invalid="ignore"):
        bad_std = np.isfinite(std) & (std < 0)
        bad_cnt = np.isfinite(cnt) & (cnt < 0)
    for name, bad, arr in (("v_std", bad_std, std), ("count", bad_cnt, cnt)):
        if bad.any():
            msg = (f"{what}: {name} is negative in {int(bad.sum())} cell(s) (smallest "
                   f"{float(np.min(arr[bad]))!r}); a standard deviation and a sample count are "
                   ">= 0")
            raise SchemaError(msg)
    with np.errstate(divide="ignore", invalid="ignore"):
        sig = np.where(np.isfinite(cnt) & (cnt > 0), std / np.sqrt(cnt), np.nan)
    return np.where(np.isfinite(sig), sig, np.nan)


def regularise(sig: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Safe standard errors, per row (last axis x): see the module docstring.

    ``sig`` and ``v`` have shape ``(..., z, x)``. A row without any positive
    finite error where ``v`` is finite is NaN throughout (no usable error).
    """
    ok = np.isfinite(sig) & (sig > 0) & np.isfinite(v)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rows without any: NaN
        typical = np.nanmedian(np.where(ok, sig, np.nan), axis=-1, keepdims=True)
    out = np.where(ok, np.maximum(sig, SIGMA_FLOOR * typical), typical)
    return np.where(np.isfinite(v), out, np.nan)


def pooled_rho(e: np.ndarray, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Autocorrelation of ``e`` along its last axis, pooled over the others.

    NaN marks a missing value; a pair counts when both are present. Returns
    ``rho[j - 1]`` and the number of pairs for the lags ``j = 1 .. max_lag``.
    """
    valid = np.isfinite(e)
    e0 = np.where(valid, e, 0.0)
    n0 = int(valid.sum())
    c0 = float((e0 * e0).sum()) / max(n0, 1)
    lags = max(0, min(int(max_lag), e.shape[-1] - 1))
    rho, pairs = np.zeros(lags), np.zeros(lags)
    if c0 <= 0:
        return rho, pairs
    for j in range(1, lags + 1):
        both = valid[..., :-j] & valid[..., j:]
        npairs = int(both.sum())
        pairs[j - 1] = npairs
        if npairs:
            rho[j - 1] = float((e0[..., :-j] * e0[..., j:]).sum()) / npairs / c0
    return rho, pairs


def window(rho: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, bool]:
    """The leading lags whose correlation is significant; and whether none stopped it."""
    for j, (r, n) in enumerate(zip(rho, pairs, strict=True)):
        if n <= 0 or r <= SIGNIFICANCE / np.sqrt(n):
            return rho[:j], False
    return rho, rho.size > 0


def _shift_sum(grid: np.ndarray, lag: int) -> np.ndarray:
    """``(K_lag g)``: the sum of the neighbours ``lag`` cells left and right (0 beyond)."""
    if lag == 0:
        return grid
    out = np.zeros_like(grid)
    out[..., :-lag] += grid[..., lag:]
    out[..., lag:] += grid[..., :-lag]
    return out


def lag_system(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
               lags: int) -> tuple[np.ndarray, np.ndarray]:
    """``A`` and ``c`` of :func:`residual_correlation` (``A theta = c``)."""
    A = np.zeros((lags + 1, lags + 1))
    c = np.zeros(lags + 1)
    for e, mask, U in parts:
        m = mask.astype(float)
        eg = np.zeros(mask.shape)
        eg[mask] = e
        ug = np.zeros((U.shape[1],) + mask.shape)
        ug[:, mask] = U.T
        ku = [(_shift_sum(ug, j) * m)[:, mask] for j in range(lags + 1)]  # (P, n) each
        uku = [U.T @ k.T for k in ku]  # (P, P)
        for j in range(lags + 1):
            c[j] += float((eg * _shift_sum(eg, j) * m).sum())
            A[j, j] += float((m * _shift_sum(m, j)).sum())
            for k in range(lags + 1):
                A[j, k] += -2.0 * float((ku[j] * ku[k]).sum()) + float((uku[j] * uku[k].T).sum())
    return A, c


def residual_correlation(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                         lags: int) -> tuple[float, np.ndarray, np.ndarray]:
    """Correlations of the noise behind fitted residuals (exact in expectation).

    ``parts`` holds per group ``(e, mask, U)``: the standardised residuals
    ``e`` on the cells ``mask`` (``rows, x``) and an orthonormal basis
    ``U`` (``n, P``) of the fitted directions (weighted Jacobian columns,
    amplitudes). For noise of variance ``s2`` and correlation ``rho_l``
    along x (zero beyond ``lags``) the residuals are ``Q e0``,
    ``Q = I - U U^T``, so the lag sums ``c_j = e^T K_j e`` have expectation
    ``s2 sum_l rho_l tr(K_j Q K_l Q)``: linear in ``theta = (s2, s2 rho_1..)``,
    solved here. Returns the ratio of ``s2`` to the plain estimate
    ``sum e^2 / (n - P)`` (1 with ``lags = 0``: the factor by which
    correlated residuals understate their variance), ``rho`` and ``theta``.
    """
    A, c = lag_system(parts, lags)
    try:
        theta = np.linalg.solve(A, c)
    except np.linalg.LinAlgError:
        theta = np.full(lags + 1, np.nan)
    plain = float(c[0] / A[0, 0]) if A[0, 0] > 0 else math.nan
    if not (np.all(np.isfinite(theta)) and theta[0] > 0 and plain > 0):
        return 1.0, np.zeros(0), np.array([plain])  # fall back on the plain estimate
    return float(theta[0]) / plain, theta[1:] / theta[0], theta


def _lag_operator(mask: np.ndarray, coef: np.ndarray) -> Any:
    """``sum_k coef[k] K_k`` on the cells of ``mask`` (``rows, x``), block-diagonal by row."""
    ri, xi = np.nonzero(mask)
    n = ri.size
    pos = np.full(mask.shape, -1)
    pos[ri, xi] = np.arange(n)
    rows, cols, vals = [np.arange(n)], [np.arange(n)], [np.full(n, coef[0])]
    for k in range(1, coef.size):
        ok = xi + k < mask.shape[1]
        a = np.flatnonzero(ok)
        b = pos[ri[a], xi[a] + k]
        a, b = a[b >= 0], b[b >= 0]
        rows += [a, b]
        cols += [b, a]
        vals += [np.full(a.size, coef[k])] * 2
    from scipy import sparse  # lazy: import granflow stays free of scipy

    return sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                     np.concatenate(cols))), shape=(n, n))


def satterthwaite(mask: np.ndarray, A: np.ndarray, h: np.ndarray, theta: np.ndarray) -> float:
    """Degrees of freedom of the variance ``sum_j P_j theta_j`` estimated from residuals.

    ``P_j = h^T K_j h`` for the estimate's influence ``h`` (grid, 0 off
    ``mask``), ``theta = A^-1 c`` from the group's own lag sums; the
    estimate is the quadratic form ``e^T W e``, ``W = sum_k u_k K_k`` with
    ``u = A^-T P``, and for residuals of covariance ``C = sum_l theta_l
    K_l`` its Satterthwaite number ``tr(W C)^2 / tr(W C W C)``.
    """
    m = mask.astype(float)
    P = np.array([float((h * _shift_sum(h, j) * m).sum()) for j in range(theta.size)])
    try:
        u = np.linalg.solve(A.T, P)
    except np.linalg.LinAlgError:
        return math.nan
    WC = _lag_operator(mask, u) @ _lag_operator(mask, theta)
    num = float(WC.diagonal().sum())
    den = float(WC.multiply(WC.T).sum())
    return num * num / den if den > 0 else math.nan


def smooth_along_x(var: np.ndarray, half: int = 2) -> np.ndarray:
    """Running mean of ``var`` (``..., x``) over ``2 half + 1`` cells, NaN-aware."""
    ok = np.isfinite(var)
    a = np.where(ok, var, 0.0)
    k = np.ones(2 * half + 1)
    num = np.apply_along_axis(lambda r: np.convolve(r, k, mode="same"), -1, a)
    den = np.apply_along_axis(lambda r: np.convolve(r, k, mode="same"), -1, ok.astype(float))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, num / den, np.nan)


def inflation(h: np.ndarray, rho: np.ndarray) -> float:
    """``h K h / h h`` for ``h`` on a grid ``(..., x)`` (0 off the fitted cells)."""
    hh = float((h * h).sum())
    if hh <= 0 or rho.size == 0:
        return 1.0
    total = hh
    for j, r in enumerate(rho, start=1):
        if j >= h.shape[-1]:
            break
        total += 2.0 * float(r) * float((h[..., :-j] * h[..., j:]).sum())
    return total / hh


def frame_tau(frames: np.ndarray) -> tuple[float, bool]:
    """Integrated correlation time (in frames) of ``frames`` (``N, ..., x``), at least 1.

    Pooled over every cell: each cell's deviations from its mean over the
    frames, in units of its spread. Returns ``tau`` and whether the
    correlation was still significant at the longest lag tried (``N // 3``).
    """
    n = frames.shape[0]
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # cells without frames: NaN
        mean = np.nanmean(frames, axis=0)
        std = np.nanstd(frames, axis=0)
    dev = (frames - mean) / np.where(std > 0, std, np.nan)
    series = np.moveaxis(dev, 0, -1)  # (..., N)
    rho, pairs = pooled_rho(series, max(1, n // 3))
    used, capped = window(rho, pairs)
    return max(1.0, 1.0 + 2.0 * float(used.sum())), capped


def series_variance(beta: np.ndarray, tau: float) -> float:
    """Variance of the mean of the series ``beta`` with correlation time ``tau``.

    ``sum (beta - mean)^2 / (N - tau) * tau / N``: the sample variance
    corrected for the ``tau`` samples the mean absorbs, over ``N / tau``
    independent samples.
    """
    n = beta.size
    dev = beta - beta.mean()
    return float((dev @ dev) / max(n - tau, 1.0) * tau / n)


def scatter(y: np.ndarray, sig: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Cell errors of the rows ``y`` (``rows, x``, NaN off the fitted cells) from the data alone.

    From second differences ``y[i-1] - 2 y[i] + y[i+1]`` (variance ``6 s^2``
    for white noise on a locally linear profile; curvature only adds to it):
    without ``sig``, per row ``s = rms(d2) / sqrt(6)`` on every cell and a
    scale of 1; with ``sig``, the cells keep ``sig`` and the scale per row is
    ``max(1, mean(d2^2 / (s[i-1]^2 + 4 s[i]^2 + s[i+1]^2)))``, the factor by
    which the scatter exceeds the stated errors. A row with fewer than three
    neighbouring cells keeps ``sig`` (scale 1) or gets NaN.
    """
    d2 = y[:, :-2] - 2.0 * y[:, 1:-1] + y[:, 2:]
    ok = np.isfinite(d2)
    n = ok.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        if sig is None:
            s = np.sqrt(np.where(ok, d2 * d2, 0.0).sum(axis=1) / (6.0 * n))
            return np.broadcast_to(s[:, None], y.shape).copy(), np.ones(y.shape[0])
        den = sig[:, :-2] ** 2 + 4.0 * sig[:, 1:-1] ** 2 + sig[:, 2:] ** 2
        chi2 = np.where(ok, d2 * d2 / den, 0.0).sum(axis=1) / n
    return sig, np.where(n > 0, np.maximum(1.0, chi2), 1.0)
