"""Peclet numbers of a diffusion result, with the diffusive regime checked.

:func:`peclet_numbers` is the numerics of :func:`granflow.tracks.peclet`:
``Pe = 2 V d lag / <dx^2>`` averaged over the long lags of a
:func:`granflow.tracks.diffusion` result, ``b_p = d / Pe`` and
``w = b_p / b``, bootstrap errors, and the check that the motion over the
lags used is diffusive (the exponent of the MSD against lag within a band
around 1); :func:`local_exponent` and :func:`crossover` are the exponent and
the crossover used by :mod:`granflow.analysis.diffusion` as well.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import xarray as xr

from granflow.core._validate import check_positive, check_real
from granflow.core.provenance import append_history
from granflow.exceptions import FitError, GranflowWarning, ParameterError, SchemaError

__all__ = ["crossover", "local_exponent", "peclet_numbers", "regime_exponent"]


def crossover(fallen_d: np.ndarray, alpha: np.ndarray, threshold: float) -> float:
    """Distance fallen (d) where the local exponent first falls to ``threshold``.

    0 when it is at or below the threshold from the first lag; NaN if it never falls.
    """
    ok = np.isfinite(alpha) & (fallen_d > 0)
    f, a = fallen_d[ok], alpha[ok]
    if a.size == 0:
        return math.nan
    if a[0] <= threshold:
        return 0.0
    below = np.flatnonzero(a <= threshold)
    if below.size == 0:
        return math.nan
    i = below[0]
    s = (a[i - 1] - threshold) / (a[i - 1] - a[i])
    return float(math.exp(math.log(f[i - 1]) + s * (math.log(f[i]) - math.log(f[i - 1]))))


def local_exponent(lag: np.ndarray, msd: np.ndarray) -> np.ndarray:
    """``d log msd / d log lag`` along the last axis (NaN with fewer than two lags)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        if lag.size < 2:
            return np.full(msd.shape, np.nan)
        return np.gradient(np.log(msd), np.log(lag), axis=-1)


def regime_exponent(lag_all: np.ndarray, msd: np.ndarray, regime: np.ndarray) -> np.ndarray:
    """Exponent of ``msd`` against lag over the lags ``regime`` (along the last axis).

    The least-squares slope of ``log msd`` against ``log lag`` over two or
    more lags; over a single lag, the local exponent there (:func:`local_exponent`,
    from its neighbours). NaN where the MSD is not positive.
    """
    if regime.sum() < 2:
        return local_exponent(lag_all, msd)[..., np.flatnonzero(regime)[0]]
    with np.errstate(divide="ignore", invalid="ignore"):
        xl = np.log(lag_all[regime])
        yl = np.log(msd[..., regime])
        xc = xl - xl.mean()
        return np.sum(xc * (yl - yl.mean(axis=-1, keepdims=True)), axis=-1) / np.dot(xc, xc)


def _check_band(alpha_band: Any) -> float:
    allowed = "a number in (0, 1) (default 0.1)"
    band = check_real("alpha_band", alpha_band, error=ParameterError, coerce=True,
                      allowed=allowed)
    if not 0.0 < band < 1.0:
        msg = f"alpha_band must be {allowed}, got {alpha_band!r}"
        raise ParameterError(msg)
    return band


def _check_b(b: Any) -> float | None:
    if b is None:
        return None
    return check_positive("b", b, error=SchemaError, coerce=True,
                          allowed="a diffusion length > 0 m")


def _regime(diff: xr.Dataset, fallen_min: float | None) -> tuple[np.ndarray, float]:
    """The lags of the diffusive regime and its start (d); warns when no crossover is resolved."""
    fd = diff["fallen_d"].values
    if fallen_min is None:
        cs = [float(diff["crossover_x"]), float(diff["crossover_z"])]
        cmax = max((c for c in cs if math.isfinite(c)), default=math.nan)
        if math.isfinite(cmax):
            fallen_min = 3.0 * cmax
            regime = fd >= fallen_min
        else:
            warnings.warn(
                "no diffusive regime resolved (the local exponent never fell to "
                f"{diff.attrs.get('granflow_alpha_threshold')}); Pe uses the longest quarter of "
                "lags and is only a bound: pass a longer max_lag or fallen_min",
                GranflowWarning, stacklevel=4)
            regime = np.arange(fd.size) >= (3 * fd.size) // 4
            fallen_min = float(fd[regime][0])
    else:
        regime = fd >= float(fallen_min)
    if not regime.any():
        msg = (
            f"no lag with distance fallen >= fallen_min = {fallen_min!r} d "
            f"(longest is {float(fd[-1]):.3g} d); lower fallen_min or raise max_lag"
        )
        raise FitError(msg)
    return regime, float(fallen_min)


def peclet_numbers(
    diff: xr.Dataset,
    *,
    b: float | None = None,
    fallen_min: float | None = None,
    alpha_band: float = 0.1,
) -> xr.Dataset:
    """Peclet numbers of a diffusion result (:func:`granflow.tracks.peclet`, see there).

    Per axis, ``Pe`` is the mean over the regime lags of ``2 V d lag / msd``,
    its error the standard deviation of the same estimate over the bootstrap
    replicates of the diffusion result. The regime is checked with the
    exponent of the MSD against lag over those lags (:func:`regime_exponent`,
    with its bootstrap error): outside ``1 +- alpha_band`` the value is a
    bound (``diffusive_x = 0``, ``attrs["bound"]``), its error includes half
    the spread of the per-lag values, and a
    :class:`~granflow.exceptions.GranflowWarning` names the exponent, the
    lags and the per-lag range. Meant to be called by
    :func:`granflow.tracks.peclet` (the warnings name its caller).

    Raises
    ------
    SchemaError
        ``diff`` is not a diffusion result, or ``b`` is not a length > 0.
    ParameterError
        ``alpha_band`` outside (0, 1).
    FitError
        No lag reaches ``fallen_min``.
    """
    if diff.attrs.get("granflow_result") != "diffusion":
        msg = (
            "peclet() needs the output of granflow.tracks.diffusion(tracks) "
            f"(attrs granflow_result='diffusion'), got attrs {sorted(diff.attrs)[:6]}..."
        )
        raise SchemaError(msg)
    band = _check_band(alpha_band)
    bb = _check_b(b)
    d = float(diff.attrs["scene_grain_diameter"])
    regime, fallen_min = _regime(diff, fallen_min)
    lag_all = diff["lag"].values
    lag = lag_all[regime]
    fd = diff["fallen_d"].values[regime]
    V = np.asarray(diff["V"].values)
    Vb = np.asarray(diff["V_boot"].values)
    out: dict[str, Any] = {}

    def put(name: str, value: Any, units: str, long_name: str, dims: Any = (),
            **attrs: Any) -> None:
        out[name] = (dims, value, {"units": units, "long_name": long_name, **attrs})

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # NaN lags are reported by diffusion()
        for ax in ("x", "z"):
            msd, msd_b = diff[f"msd_{ax}"].values, diff[f"msd_{ax}_boot"].values
            per_lag = 2.0 * V * d * lag / msd[regime]
            pe = float(np.nanmean(per_lag))
            pe_b = np.nanmean(2.0 * Vb[:, None] * d * lag / msd_b[:, regime], axis=-1)
            ddof = 1 if pe_b.size > 1 else 0
            pe_err = float(np.nanstd(pe_b, ddof=ddof))
            bp_err = float(np.nanstd(d / pe_b, ddof=ddof))
            alpha = float(regime_exponent(lag_all, msd, regime))
            alpha_err = float(np.nanstd(regime_exponent(lag_all, msd_b, regime), ddof=ddof))
            diffusive = bool(abs(alpha - 1.0) <= band)
            bound: dict[str, str] = {}
            if not diffusive:
                lo, hi = float(np.nanmin(per_lag)), float(np.nanmax(per_lag))
                pe_err = math.hypot(pe_err, 0.5 * (hi - lo))
                bp_err = math.hypot(bp_err, 0.5 * (d / lo - d / hi))
                kind = "lower" if alpha < 1.0 else "upper"  # NaN exponent: not resolved
                if not math.isfinite(alpha):
                    kind = "unresolved"
                bound = {"bound": kind}
                warnings.warn(
                    f"peclet(): over the lags used (distance fallen {fd[0]:.3g}-{fd[-1]:.3g} d, "
                    f"{int(regime.sum())} lags) the exponent of <d{ax}^2> against lag is "
                    f"{alpha:.3g} +- {alpha_err:.2g}, outside 1 +- {band:g}: the motion is not "
                    f"diffusive there, so Pe_{ax} = {pe:.4g} is only a {kind} bound (per lag "
                    f"it runs from {lo:.4g} to {hi:.4g}; diffusive_{ax} = 0); record longer "
                    "tracks, raise max_lag or pass fallen_min",
                    GranflowWarning, stacklevel=3)
            bp = d / pe
            inverse = {"lower": "upper", "upper": "lower"}.get(bound.get("bound", ""), "")
            bp_bound = {"bound": inverse or bound["bound"]} if bound else {}
            put(f"Pe_{ax}", pe, "1", f"Peclet number 2 V d lag / <d{ax}^2>", **bound)
            put(f"Pe_{ax}_err", pe_err, "1", f"uncertainty of Pe_{ax}")
            put(f"b_p_{ax}", bp, "m", f"particle diffusion length d / Pe_{ax}", **bp_bound)
            put(f"b_p_{ax}_err", bp_err, "m", f"uncertainty of b_p_{ax}")
            put(f"b_p_{ax}_d", bp / d, "1", f"b_p_{ax} in grain diameters", **bp_bound)
            put(f"b_p_{ax}_d_err", bp_err / d, "1", f"uncertainty of b_p_{ax}_d")
            if bb is not None:
                put(f"w_{ax}", bp / bb, "1", f"b_p_{ax} / b", **bp_bound)
                put(f"w_{ax}_err", bp_err / bb, "1", f"uncertainty of w_{ax}")
            put(f"alpha_{ax}", alpha, "1", f"exponent of <d{ax}^2> against lag over the lags used")
            put(f"alpha_{ax}_err", alpha_err, "1", f"bootstrap error of alpha_{ax}")
            put(f"diffusive_{ax}", np.int8(diffusive), "1",
                f"1 if alpha_{ax} is within 1 +- {band:g} (Pe_{ax} a measurement), 0 (a bound)")
            put(f"Pe_{ax}_lag", per_lag, "1", f"Pe_{ax} at each lag used", dims="lag")
    res = xr.Dataset(out, coords={"lag": ("lag", lag, {"units": "s", "long_name": "lags used"})})
    res.attrs.update({k: v for k, v in diff.attrs.items() if k.startswith("scene_")})
    res.attrs.update({
        "Conventions": "CF-1.10",
        "granflow_result": "peclet",
        "granflow_fallen_min_d": fallen_min,
        "granflow_regime_lags": int(regime.sum()),
        "granflow_alpha_band": band,
        "history": append_history(
            diff.attrs, f"granflow.tracks.peclet(b={b!r}, fallen_min={fallen_min!r}, "
                        f"alpha_band={alpha_band!r})"),
    })
    return res
