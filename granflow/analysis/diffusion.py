"""Random displacements and Peclet numbers of particle tracks (the numerics).

The public functions are :func:`granflow.tracks.diffusion` and
:func:`granflow.tracks.peclet` (:mod:`granflow.analysis.tracks`), which
check their arguments here (:func:`check_tracks`), take the mean flow from
the binned field (:func:`granflow.tracks.to_field`,
:func:`~granflow.tracks.mean_flow_at`) and call:

* :func:`random_displacements`: the mean squared random displacement after
  removing a given mean flow along each path (compiled lag sums over chunks
  of particles), its local exponent, the crossover to diffusive motion and
  bootstrap errors over particles;
* :func:`peclet_numbers`: ``Pe``, ``b_p = d / Pe`` and ``w = b_p / b`` from
  the long-lag (diffusive) part of a :func:`random_displacements` result.

This module does not bin: the mean flow comes in as a function
``mean_flow(x, z) -> (u, v)``, so it sits below the binning module.
Heavy imports (numba) happen on first use.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
import xarray as xr

from granflow.analysis.checks import require_kind
from granflow.core.provenance import append_history
from granflow.core.scene import Scene
from granflow.exceptions import FitError, GranflowWarning, SchemaError

__all__ = ["Frames", "check_tracks", "crossover", "local_exponent", "peclet_numbers",
           "random_displacements"]

#: ``mean_flow(x, z) -> (u, v)``: mean velocities (m s-1) at positions (m).
MeanFlow = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

_KERNELS: dict[str, Any] = {}


def _lag_sums_py(rx, rz, cum, inwin, lags, sx, sz, nn):  # type: ignore[no-untyped-def]
    """Per-row sums of squared random displacements at each lag (numba kernel body).

    ``rx``, ``rz``: cumulative random displacement (rows, T); ``cum``: cumulative
    count of seen steps; a segment (t, t + k) counts when all its k steps are
    seen and it starts inside the window.
    """
    n_r, n_t = rx.shape
    for r in range(n_r):
        for j in range(lags.size):
            k = lags[j]
            ax = 0.0
            az = 0.0
            cnt = 0
            for t in range(n_t - k):
                if not inwin[r, t] or cum[r, t + k] - cum[r, t] != k:
                    continue
                dx = rx[r, t + k] - rx[r, t]
                dz = rz[r, t + k] - rz[r, t]
                ax += dx * dx
                az += dz * dz
                cnt += 1
            sx[r, j] = ax
            sz[r, j] = az
            nn[r, j] = cnt


def _lag_kernel() -> Any:
    if "lags" not in _KERNELS:
        import numba

        _KERNELS["lags"] = numba.njit(cache=True, nogil=True)(_lag_sums_py)
    return _KERNELS["lags"]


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
    t = np.asarray(tracks["time"].values, dtype=float)
    if t.size < 3:
        msg = f"diffusion needs at least 3 frames, the tracks have {t.size}"
        raise SchemaError(msg)
    steps = np.diff(t)
    if np.ptp(steps) > 1e-6 * np.median(steps):
        msg = "diffusion needs uniformly spaced frames (time coordinate steps must be equal)"
        raise SchemaError(msg)
    return Frames(tuple(win), t, float(np.median(steps)), _lags(t.size, max_lag, lags))


def random_displacements(
    tracks: xr.Dataset,
    frames: Frames,
    mean_flow: MeanFlow,
    *,
    n_boot: int,
    seed: int,
    alpha_threshold: float,
    chunk_elements: int,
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
    n_boot, seed, alpha_threshold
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
    rows = max(1, chunk_elements // (4 * t.size))
    lag_kernel = _lag_kernel()
    for a in range(0, n_units, rows):
        xs = np.asarray(xs_all[a:a + rows], dtype=float)
        zs = np.asarray(zs_all[a:a + rows], dtype=float)
        sx = np.diff(xs, axis=1)
        sz = np.diff(zs, axis=1)
        ok = np.isfinite(sx) & np.isfinite(sz)
        um, vm = mean_flow((xs[:, 1:] + xs[:, :-1])[ok] * 0.5,
                              (zs[:, 1:] + zs[:, :-1])[ok] * 0.5)
        rx = np.zeros(sx.shape)
        rz = np.zeros(sz.shape)
        rx[ok] = sx[ok] - um * dt
        rz[ok] = sz[ok] + vm * dt
        zero = np.zeros((xs.shape[0], 1))
        Rx = np.concatenate([zero, np.cumsum(rx, axis=1)], axis=1)
        Rz = np.concatenate([zero, np.cumsum(rz, axis=1)], axis=1)
        C = np.concatenate([np.zeros((xs.shape[0], 1), dtype=np.int64),
                            np.cumsum(ok, axis=1, dtype=np.int64)], axis=1)
        with np.errstate(invalid="ignore"):
            inwin = (xs >= win[0]) & (xs <= win[1]) & (zs >= win[2]) & (zs <= win[3])
        stepwin = ok & inwin[:, :-1]
        SV[a:a + rows] = np.where(stepwin, -sz, 0.0).sum(axis=1) / dt
        NV[a:a + rows] = stepwin.sum(axis=1)
        lag_kernel(Rx, Rz, C, inwin, lag_f, Sx[a:a + rows], Sz[a:a + rows], N[a:a + rows])
    used = N.sum(axis=1) > 0
    if not used.any():
        msg = f"no particle segment starts inside the window {win!r} (m); widen window or max_lag"
        raise SchemaError(msg)
    Sx, Sz, N, SV, NV = Sx[used], Sz[used], N[used], SV[used], NV[used]
    n_used = int(used.sum())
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
    }
    out = xr.Dataset(data, coords=coords)
    out.attrs.update({k: v for k, v in tracks.attrs.items() if k.startswith("scene_")})
    out.attrs.update({
        "Conventions": "CF-1.10",
        "granflow_result": "diffusion",
        "granflow_window": np.asarray(win, dtype=float),
        "granflow_alpha_threshold": float(alpha_threshold),
        "granflow_frame_interval": dt,
    })
    return out


def peclet_numbers(
    diff: xr.Dataset,
    *,
    b: float | None = None,
    fallen_min: float | None = None,
) -> xr.Dataset:
    """Peclet numbers of a :func:`random_displacements` result (:func:`granflow.tracks.peclet`).

    Meant to be called by :func:`granflow.tracks.peclet`: the warning for an
    unresolved diffusive regime names the caller of that function.

    Raises
    ------
    SchemaError
        ``diff`` is not a diffusion result, or ``b`` is not a length > 0.
    FitError
        No lag reaches ``fallen_min``.
    """
    if diff.attrs.get("granflow_result") != "diffusion":
        msg = (
            "peclet() needs the output of granflow.tracks.diffusion(tracks) "
            f"(attrs granflow_result='diffusion'), got attrs {sorted(diff.attrs)[:6]}..."
        )
        raise SchemaError(msg)
    d = float(diff.attrs["scene_grain_diameter"])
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
                GranflowWarning, stacklevel=3)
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
    lag = diff["lag"].values[regime]

    def estimate(V: np.ndarray, msd: np.ndarray) -> np.ndarray:
        return np.nanmean(2.0 * V[..., None] * d * lag / msd[..., regime], axis=-1)

    out: dict[str, Any] = {}
    V = np.asarray(diff["V"].values)
    Vb = np.asarray(diff["V_boot"].values)
    for ax in ("x", "z"):
        pe = float(estimate(V, diff[f"msd_{ax}"].values))
        pe_b = estimate(Vb, diff[f"msd_{ax}_boot"].values)
        bp_b = d / pe_b
        ddof = 1 if pe_b.size > 1 else 0
        pe_err = float(np.nanstd(pe_b, ddof=ddof))
        bp, bp_err = d / pe, float(np.nanstd(bp_b, ddof=ddof))
        def put(name: str, value: float, units: str, long_name: str) -> None:
            out[name] = ((), value, {"units": units, "long_name": long_name})

        put(f"Pe_{ax}", pe, "1", f"Peclet number 2 V d lag / <d{ax}^2>")
        put(f"Pe_{ax}_err", pe_err, "1", f"uncertainty of Pe_{ax}")
        put(f"b_p_{ax}", bp, "m", f"particle diffusion length d / Pe_{ax}")
        put(f"b_p_{ax}_err", bp_err, "m", f"uncertainty of b_p_{ax}")
        put(f"b_p_{ax}_d", bp / d, "1", f"b_p_{ax} in grain diameters")
        put(f"b_p_{ax}_d_err", bp_err / d, "1", f"uncertainty of b_p_{ax}_d")
        if b is not None:
            bb = float(b)
            if not math.isfinite(bb) or bb <= 0:
                msg = f"b must be a diffusion length > 0 m, got {b!r}"
                raise SchemaError(msg)
            put(f"w_{ax}", bp / bb, "1", f"b_p_{ax} / b")
            put(f"w_{ax}_err", bp_err / bb, "1", f"uncertainty of w_{ax}")
    res = xr.Dataset(out)
    res.attrs.update({k: v for k, v in diff.attrs.items() if k.startswith("scene_")})
    res.attrs.update({
        "Conventions": "CF-1.10",
        "granflow_result": "peclet",
        "granflow_fallen_min_d": float(fallen_min),
        "granflow_regime_lags": int(regime.sum()),
        "history": append_history(diff.attrs,
                                  f"granflow.tracks.peclet(b={b!r}, fallen_min={fallen_min!r})"),
    })
    return res
