"""The discharge measured from a field: :func:`flow_rate` (``granflow.metrics.flow_rate``).

:func:`flow_rate` finds the *steady region* of a field from the data: the
longest run of neighbouring rows above the funnel whose flux
``integral v dx`` is flat within its noise (``steady_rows``), which
leaves out a free surface at the top and the dilated or accelerating rows
near the orifice.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import xarray as xr

from granflow.analysis.checks import require_field, require_rows
from granflow.exceptions import FitError, GranflowWarning, ParameterError, SchemaError

__all__ = ["FLOW_RTOL", "cell_noise", "flow_rate", "row_flux", "steady_rows"]

#: Relative accuracy below which a flux counts as flat whatever its noise (model tolerances).
FLOW_RTOL = 1e-3
#: Family-wise rate at which a row of a truly steady region is wrongly left out.
_FAMILY_RATE = 0.05


def cell_noise(ds: xr.Dataset) -> xr.DataArray | None:
    """Standard error of each cell's ``v`` (m s-1): ``v_sem``, else ``v_std / sqrt(count)``."""
    if "v_sem" in ds:
        return ds["v_sem"]
    if "v_std" in ds and "count" in ds:
        cnt = ds["count"].astype(float)
        return ds["v_std"] / np.sqrt(cnt.where(cnt > 0))
    return None


def row_flux(ds: xr.Dataset, width: float) -> tuple[xr.DataArray, xr.DataArray, str]:
    """Flux ``integral v dx`` of every row (m2 s-1), its standard error and the method.

    When the field's columns reach the walls (the outer centres within one
    spacing of ``x = -+ width / 2``), the flux is the trapezoid rule between
    centres plus the outer values held out to the walls (the midpoint rule
    for cell-centred data, the trapezoid rule for a grid on the walls), NaN
    cells counting as empty (no flow). Otherwise the row's mean speed over
    its observed span times ``width`` (a plug is assumed). The error
    propagates the cells' standard errors (:func:`cell_noise`) as independent
    (0 without them).
    """
    x = np.asarray(ds["x"].values, dtype=float)
    xl, xr_ = -0.5 * width, 0.5 * width
    h = float(np.median(np.diff(x))) if x.size > 1 else width
    w = np.zeros(x.size)
    if x.size > 1:
        gaps = np.diff(x)
        w[:-1] += 0.5 * gaps
        w[1:] += 0.5 * gaps
    reach = (x[0] - xl) <= h * (1 + 1e-6) and (xr_ - x[-1]) <= h * (1 + 1e-6)
    v = ds["v"]
    sig = cell_noise(ds)
    if reach:
        w[0] += max(x[0] - xl, 0.0)
        w[-1] += max(xr_ - x[-1], 0.0)
        wd = xr.DataArray(w, dims="x")
        flux = (v.fillna(0.0) * wd).sum("x")
        err = (((sig.fillna(0.0) * wd) ** 2).sum("x") ** 0.5 if sig is not None
               else 0.0 * flux)
        method = "integral of v over the container width (empty cells count as no flow)"
    else:
        finite = v.notnull()
        xs = v["x"].where(finite)
        span = (xs.max("x") - xs.min("x"))
        scale = width / span.where(span > 0)
        flux = v.fillna(0.0).integrate("x") * scale
        wd = xr.DataArray(w, dims="x")
        err = (((sig.fillna(0.0) * wd) ** 2).sum("x") ** 0.5 * scale if sig is not None
               else 0.0 * flux)
        method = ("mean v over each row's observed span times the width (the field does not "
                  "reach the walls: a plug is assumed)")
    flux = flux.where(v.notnull().any("x"))
    return flux, err.where(flux.notnull()), method


def _longest_run(ok: np.ndarray) -> tuple[int, int]:
    """``(start, stop)`` of the first longest run of True in ``ok`` (``(0, 0)`` if none)."""
    d = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    if starts.size == 0:
        return 0, 0
    i = int(np.argmax(stops - starts))
    return int(starts[i]), int(stops[i])


def steady_rows(flux: np.ndarray, sigma: np.ndarray) -> tuple[int, int, float]:
    """The steady region: the longest run of rows whose flux is flat within its noise.

    Every row of the run lies within ``k sigma`` of the run's weighted mean,
    with ``k`` chosen so that a truly steady region of ``n`` rows loses a
    row with probability 5 % (``k = Phi^-1(1 - 0.025 / n)``, at least 2).
    Each row's value is tried as the reference, then the best run is
    refined about its own mean until it no longer changes.

    Returns
    -------
    (start, stop, k)
        Row slice of the region (``stop - start`` rows, 0 if none) and ``k``.
    """
    from scipy.special import ndtri

    finite = np.isfinite(flux)
    n = max(int(finite.sum()), 1)
    k = max(2.0, float(-ndtri(_FAMILY_RATE / (2.0 * n))))
    f = np.where(finite, flux, np.nan)

    def run_about(ref: float) -> tuple[int, int]:
        with np.errstate(invalid="ignore"):
            return _longest_run(np.abs(f - ref) <= k * sigma)

    best = (0, 0)
    for ref in np.unique(f[finite]):
        a, b = run_about(float(ref))
        if b - a > best[1] - best[0]:
            best = (a, b)
    for _ in range(20):
        a, b = best
        if b <= a:
            break
        wts = 1.0 / sigma[a:b] ** 2
        again = run_about(float(np.sum(wts * f[a:b]) / np.sum(wts)))
        if again == best:
            break
        best = again
    return best[0], best[1], k


def _check_rows(rows: Any) -> int | None:
    if rows is None:
        return None
    try:
        if isinstance(rows, bool):
            raise TypeError
        r = int(rows)
        if r != rows:
            raise TypeError
    except (TypeError, ValueError):
        msg = f"rows must be None (the whole steady region) or a whole number >= 1, got {rows!r}"
        raise ParameterError(msg) from None
    return r


def flow_rate(ds: xr.Dataset, rows: int | None = None, *, rtol: float = FLOW_RTOL) -> xr.Dataset:
    """Flow rate ``Q`` and plug speed ``v* = Q / L`` measured from a field's steady region.

    Each row above the funnel (``z >= z_t`` in a hopper) gets its flux
    ``integral v dx`` (``row_flux``: over the container width when the
    field reaches the walls, empty cells counting as no flow; else the mean
    over the observed span times ``L``) with a noise level: the largest of
    the propagated cell errors (``v_sem``, or ``v_std / sqrt(count)``), the
    scatter between runs (or other extra dims), the robust row-to-row
    scatter of the flux (``1.4826 MAD / sqrt 6`` of its second differences,
    blind to a steady trend) and ``rtol`` times the median flux. The steady
    region is the longest run of neighbouring rows flat within that noise
    (``steady_rows``): a free surface (partly filled or faster rows at
    the top) and the rows near the orifice where the bulk flux changes are
    left out. ``Q`` is the mean flux
    of the rows used. Where no two neighbouring rows agree, a
    :class:`~granflow.exceptions.GranflowWarning` says so and ``steady = 0``.

    Parameters
    ----------
    ds : Dataset
        Field dataset.
    rows : int, optional
        Use only the ``rows`` highest rows of the steady region (default:
        all of it).
    rtol : float
        Relative flux difference always counted as flat (default 1e-3).

    Returns
    -------
    Dataset
        ``Q`` (m2 s-1) with ``Q_err`` (the rms per-row noise over the rows
        used, without the ``rtol`` floor; not reduced by averaging rows,
        which one grain crosses after another), ``v_star`` (m s-1, ``Q / L``),
        ``flatness`` (largest ``(max v - min v) / mean v`` of the rows used),
        ``flux_flatness`` (``(max - min) / mean`` of their fluxes), keeping
        dims such as ``run``; ``steady`` (1 if a steady region of at least
        two rows was found), ``n_rows``; on the candidate rows ``z``:
        ``flux`` (per run), ``flux_noise`` (the noise used) and
        ``steady_row`` (1 for the rows used). Attributes ``z_rows`` (heights
        used, m), ``granflow_flow_rate_method`` and ``granflow_flux_nsigma``.
    """
    scene = require_field(ds, "flow_rate()")
    nrows = _check_rows(rows)
    require_rows(ds, "flow_rate()")
    try:
        rt = float(rtol)
    except (TypeError, ValueError):
        rt = math.nan
    if not (math.isfinite(rt) and 0.0 <= rt < 1.0):
        msg = f"rtol must be a relative tolerance in [0, 1) (default {FLOW_RTOL}), got {rtol!r}"
        raise ParameterError(msg)
    g = scene.geometry
    z = np.asarray(ds["z"].values, dtype=float)
    z_t = getattr(g, "kink_height", 0.0)
    candidates = np.flatnonzero(z >= z_t * (1.0 - 1e-9))
    if candidates.size == 0 or (nrows is not None and nrows < 1):
        msg = (
            f"flow_rate needs rows above the funnel (z >= z_t = {z_t!r} m) and rows >= 1; "
            f"the field's rows reach z = {float(z.max())!r} m with rows={rows!r}"
        )
        raise FitError(msg)
    sub = ds.isel(z=candidates)
    if not bool(np.isfinite(np.asarray(sub["v"].values, dtype=float)).any()):
        msg = (f"flow_rate(): no finite v in the rows above the funnel z = "
               f"{np.round(z[candidates], 6).tolist()} m (every value is NaN: no flow observed "
               "there); give a field with flow in its plug rows")
        raise SchemaError(msg)
    flux, err, method = row_flux(sub, g.width)
    extra = [dim for dim in flux.dims if dim != "z"]
    F = np.asarray(flux.transpose(*extra, "z").values, dtype=float).reshape(-1, candidates.size)
    E = np.asarray(err.transpose(*extra, "z").values, dtype=float).reshape(-1, candidates.size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        n_rep = np.sum(np.isfinite(F), axis=0)
        Fm = np.nanmean(F, axis=0)
        s_stat = np.sqrt(np.nansum(E**2, axis=0)) / np.maximum(n_rep, 1)
        s_rep = (np.nanstd(F, axis=0, ddof=1) / np.sqrt(n_rep) if F.shape[0] > 1
                 else np.zeros(Fm.shape))
        d2 = np.diff(Fm[np.isfinite(Fm)], 2)  # blind to a linear trend; var = 6 sigma^2
        s_row = 1.4826 * float(np.median(np.abs(d2))) / math.sqrt(6.0) if d2.size >= 3 else 0.0
        floor = rt * abs(float(np.nanmedian(Fm)))
    sigma = np.fmax(np.fmax(np.nan_to_num(s_stat), np.nan_to_num(s_rep)), max(s_row, floor))
    sigma = np.where(sigma > 0, sigma, np.finfo(float).tiny)
    a, b, k = steady_rows(Fm, sigma)
    steady = b - a >= 2
    if b <= a:  # no finite flux at all cannot happen (checked above); keep one row
        a, b = int(np.nanargmax(np.isfinite(Fm))), int(np.nanargmax(np.isfinite(Fm))) + 1
    if nrows is not None:
        a = max(a, b - nrows)
    use = np.arange(a, b)
    zd = z[candidates] / scene.grain_diameter
    if not steady:
        shown = ", ".join(f"{zz:.3g} d: {ff:.4g}" for zz, ff in zip(zd, Fm, strict=True))
        warnings.warn(
            "flow_rate(): no steady region: the flux integral v dx of no two neighbouring rows "
            f"above the funnel agrees within {k:.2g} times its noise (rows and flux in m2 s-1: "
            f"{shown}); Q = {float(np.nanmean(Fm[use])):.4g} m2 s-1 from z = "
            f"{zd[use].round(3).tolist()} d is not the discharge of a steady flow",
            GranflowWarning, stacklevel=2)
    used = flux.isel(z=use)
    Q = used.mean("z")
    per_row = err.isel(z=use).clip(min=s_row)
    Q_err = ((per_row**2).mean("z")) ** 0.5
    v = sub["v"].isel(z=use)
    mean_row = used / g.width
    flat = ((v.max("x") - v.min("x")) / mean_row.where(mean_row > 0)).max("z")
    fflat = (used.max("z") - used.min("z")) / Q.where(Q > 0)
    steady_row = np.zeros(candidates.size, dtype=np.int8)
    steady_row[use] = 1
    zc = xr.DataArray(z[candidates], dims="z", attrs=dict(ds["z"].attrs))

    def named(da: Any, units: str, long_name: str) -> xr.DataArray:
        out = da if isinstance(da, xr.DataArray) else xr.DataArray(da)
        return out.drop_vars([c for c in out.coords if c not in out.dims]).assign_attrs(
            units=units, long_name=long_name)

    out = xr.Dataset(
        {
            "Q": named(Q, "m2 s-1", "bulk flow rate per unit depth (steady rows)"),
            "Q_err": named(Q_err, "m2 s-1", "rms flux noise of the rows used"),
            "v_star": named(Q / g.width, "m s-1", "plug speed Q / L"),
            "flatness": named(flat, "1", "(max v - min v) / mean v in the rows used"),
            "flux_flatness": named(fflat, "1", "(max - min) / mean flux of the rows used"),
            "steady": named(np.int8(steady), "1", "1 if a steady region was found"),
            "n_rows": named(np.int64(use.size), "1", "rows used"),
            "flux": named(flux.assign_coords(z=zc), "m2 s-1", "integral v dx of each row"),
            "flux_noise": named(xr.DataArray(sigma, dims="z", coords={"z": zc}), "m2 s-1",
                                "noise level of the flux used to judge flatness"),
            "steady_row": named(xr.DataArray(steady_row, dims="z", coords={"z": zc}), "1",
                                "1 for the rows used"),
        }
    )
    out.attrs = {"z_rows": np.asarray(z[candidates][use], dtype=float), "z_rows_units": "m",
                 "granflow_flow_rate_method": method, "granflow_flux_nsigma": k}
    return out
