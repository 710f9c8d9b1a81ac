"""Comparison metrics on field datasets (pure functions over xarray objects).

Each metric takes a field dataset and returns a DataArray or Dataset with
units; the accessor methods are thin wrappers. The built-in metrics are
registered through the ``granflow_register_metrics`` hook like a plugin's
(:mod:`granflow.analysis._builtin_metrics`).

Every dataset metric checks at entry that it was given a granflow field
dataset (:func:`require_kind`) carrying its scene (:func:`require_scene`),
and says what it needs and how to get it otherwise. Lengths are stored in
metres, speeds in m s-1; plots and tables convert to grain diameters ``d``.

Profile metrics
---------------
:func:`flux`, :func:`variance`, :func:`b_from_variance`, :func:`local_b`,
:func:`phi_estimate`, :func:`flow_rate`, :func:`shocks`; and, on plain
arrays, :func:`beverloo_fit`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import xarray as xr

from granflow.analysis.checks import require_field as _field
from granflow.analysis.checks import require_finite as _require_finite
from granflow.analysis.checks import require_kind, require_scene
from granflow.analysis.checks import require_rows as _require_rows
from granflow.exceptions import FitError, ParameterError, SchemaError

if TYPE_CHECKING:
    pass

__all__ = [
    "b_from_variance",
    "beverloo_fit",
    "flow_rate",
    "flux",
    "local_b",
    "phi_estimate",
    "require_kind",
    "require_scene",
    "shocks",
    "variance",
]


def flux(ds: xr.Dataset) -> xr.DataArray:
    """Bulk flux ``integral v dx`` at every height (m^2 s-1), trapezoid rule.

    NaN cells (outside a hopper's walls, or unobserved) count as zero.
    """
    _field(ds, "flux()")
    v = ds["v"].fillna(0.0)
    out = v.integrate("x")
    out.attrs = {"units": "m2 s-1", "long_name": "bulk flux integral of v dx"}
    return out.rename("flux")


def variance(ds: xr.Dataset) -> xr.DataArray:
    """Speed-weighted horizontal variance ``<x^2>_v(z)`` (m^2).

    ``<x^2>_v = integral x^2 v dx / integral v dx``, with ``x`` measured
    from the orifice centre; NaN where a row has no flow.
    """
    scene = _field(ds, "variance()")
    _require_rows(ds, "variance()")
    _require_finite(ds, "variance()")
    xc = float(scene.geometry.orifice_center)
    v = ds["v"].fillna(0.0)
    x2 = (ds["x"] - xc) ** 2
    num = (x2 * v).integrate("x")
    den = v.integrate("x")
    out = (num / den).where(den > 0)
    out.attrs = {"units": "m2", "long_name": "speed-weighted variance of x"}
    return out.rename("x2_v")


def b_from_variance(ds: xr.Dataset, z_max: float) -> xr.Dataset:
    """Diffusion length from the growth of ``<x^2>_v`` near the orifice.

    In the Kinematic Model without walls ``<x^2>_v = 2 b z + W^2/12``, so
    ``b`` is half the slope of :func:`variance` against ``z``. The slope is
    an ordinary least-squares line through the rows ``0 < z <= z_max`` with
    flow (the near-orifice regime, before the walls are felt).

    Parameters
    ----------
    ds : Dataset
        Field dataset (any extra dims such as ``run`` are kept).
    z_max : float
        Highest height of the linear regime (m); at least two rows must lie
        in ``(0, z_max]``.

    Returns
    -------
    Dataset
        ``b`` (m), ``b_stderr`` (m, from the residuals of the line; NaN with
        only two rows), ``intercept`` (m^2, ``<x^2>_v`` at ``z = 0``) and
        ``n_rows``.
    """
    _field(ds, "b_from_variance()")
    x2 = variance(ds)
    z_max = float(z_max)
    rows = x2.where((x2["z"] > 0.0) & (x2["z"] <= z_max))
    z = rows["z"]
    ok = rows.notnull()
    n = ok.sum("z")
    if int(n.min()) < 2:
        msg = (
            f"b_from_variance needs at least two rows with flow in 0 < z <= z_max, got "
            f"{int(n.min())} with z_max={z_max!r} m (rows: {np.round(ds['z'].values, 6).tolist()})"
        )
        raise FitError(msg)
    zz = z.where(ok)
    zbar = zz.sum("z") / n
    ybar = rows.sum("z") / n
    dz = (zz - zbar).fillna(0.0)
    dy = (rows - ybar).fillna(0.0)
    sxx = (dz * dz).sum("z")
    slope = (dz * dy).sum("z") / sxx
    intercept = ybar - slope * zbar
    resid = (rows - intercept - slope * zz).fillna(0.0)
    dof = n - 2
    s2 = (resid**2).sum("z") / dof.where(dof > 0)
    slope_err = np.sqrt(s2 / sxx)
    out = xr.Dataset(
        {
            "b": (0.5 * slope).assign_attrs(
                units="m", long_name="diffusion length from d<x^2>_v/dz / 2"
            ),
            "b_stderr": (0.5 * slope_err).assign_attrs(units="m", long_name="standard error of b"),
            "intercept": intercept.assign_attrs(
                units="m2", long_name="<x^2>_v extrapolated to z = 0"
            ),
            "n_rows": n.assign_attrs(units="1", long_name="rows in the linear fit"),
        }
    )
    out.attrs = {"z_max": z_max, "z_max_units": "m"}
    return out


def _centred_dvdx(v: xr.DataArray) -> xr.DataArray:
    """Second-order centred ``dv/dx`` on a possibly non-uniform ``x``; NaN at the ends."""
    x = np.asarray(v["x"].values, dtype=float)
    arr = np.moveaxis(np.asarray(v.values, dtype=float), v.get_axis_num("x"), -1)
    out = np.full(arr.shape, np.nan)
    if x.size >= 3:
        h1 = (x[1:-1] - x[:-2])
        h2 = (x[2:] - x[1:-1])
        out[..., 1:-1] = (
            h1**2 * arr[..., 2:] - h2**2 * arr[..., :-2] + (h2**2 - h1**2) * arr[..., 1:-1]
        ) / (h1 * h2 * (h1 + h2))
    out = np.moveaxis(out, -1, v.get_axis_num("x"))
    return v.copy(data=out)


def local_b(ds: xr.Dataset, threshold: float = 0.05) -> xr.DataArray:
    """Local diffusion length ``b = u / (dv/dx)`` in every cell (m).

    ``dv/dx`` is a centred difference along ``x`` (second order, also on a
    non-uniform grid; NaN in the first and last columns and next to NaN
    cells). Cells where ``|dv/dx| <= threshold * v*/d`` (``v* = Q/L`` and
    ``d`` from the scene), as in the paper, are NaN: there ``b`` is the
    ratio of two small, noisy numbers.

    Parameters
    ----------
    ds : Dataset
        Field dataset with ``v`` and ``u``.
    threshold : float
        Minimum ``|dv/dx|`` in units of ``v*/d`` (the paper: 0.05).

    Returns
    -------
    DataArray
        ``b_local`` on the field's dims (m).
    """
    scene = _field(ds, "local_b()", "u")
    given = threshold
    try:
        threshold = float(threshold)
    except (TypeError, ValueError):
        msg = f"threshold must be a real number >= 0 (in units of v*/d), got {given!r}"
        raise ParameterError(msg) from None
    if not threshold >= 0.0:
        msg = f"threshold must be >= 0 (in units of v*/d), got {threshold!r}"
        raise SchemaError(msg)
    grad = _centred_dvdx(ds["v"])
    cut = threshold * scene.plug_speed / scene.grain_diameter
    b = (ds["u"] / grad).where(np.abs(grad) > cut)
    b.attrs = {
        "units": "m",
        "long_name": "local diffusion length u / (dv/dx)",
        "threshold": threshold,
        "threshold_units": "v*/d",
    }
    return b.rename("b_local")


def phi_estimate(
    ds: xr.Dataset,
    bins: int | Sequence[float] = 10,
    *,
    b_star: float | None = None,
    threshold: float = 0.05,
    min_count: int = 2,
) -> xr.Dataset:
    """The nonlinear closure ``Phi(v/v*)`` measured from local ``b``.

    :func:`local_b` in every cell that passes ``threshold``, binned by
    ``s = v/v*`` (``v* = Q/L``): ``phi = mean(b_local) / b_star`` per bin,
    with the standard error of the mean.

    Parameters
    ----------
    ds : Dataset
        Field dataset with ``v`` and ``u``.
    bins : int or sequence of float
        Number of equal bins over the observed range of ``s``, or bin edges in
        units of ``v*``.
    b_star : float, optional
        Normalising length (m); default the mean local ``b`` over all cells used.
    threshold : float
        As for :func:`local_b`.
    min_count : int
        Bins with fewer cells are dropped.

    Returns
    -------
    Dataset
        A table on the dimension ``s`` (the mean ``v/v*`` of each non-empty
        bin, strictly increasing): ``phi`` (1), ``phi_stderr`` (1), ``count``,
        ``b_local`` (mean, m), ``s_lower`` and ``s_upper`` (bin edges), and
        the attribute ``b_star`` (m). ``table.s.values`` and
        ``table.phi.values`` are the arguments of a tabulated closure
        (``granflow.closures.table(s, phi)``: increasing ``s``, positive ``phi``,
        interpolated between points).
    """
    scene = _field(ds, "phi_estimate()", "u")
    vstar = scene.plug_speed
    b = local_b(ds, threshold).values.ravel()
    s = (ds["v"] / vstar).values.ravel()
    ok = np.isfinite(b) & np.isfinite(s)
    b, s = b[ok], s[ok]
    if b.size == 0:
        msg = (
            f"phi_estimate found no cell with |dv/dx| > threshold={threshold!r} v*/d; "
            "lower the threshold or use a field with shear"
        )
        raise FitError(msg)
    if isinstance(bins, int | np.integer):
        if bins < 1:
            msg = f"bins must be a positive number of bins or a sequence of edges, got {bins!r}"
            raise SchemaError(msg)
        lo, hi = float(s.min()), float(s.max())
        edges = np.linspace(lo, hi if hi > lo else lo + 1.0, int(bins) + 1)
    else:
        try:
            edges = np.asarray(bins, dtype=float)
        except (TypeError, ValueError):
            msg = (f"bins must be a positive number of bins or a sequence of strictly "
                   f"increasing finite edges (units of v*), got {bins!r}")
            raise ParameterError(msg) from None
        if edges.ndim == 1 and not np.all(np.isfinite(edges)):
            msg = f"bins must be finite, strictly increasing edges (units of v*), got {bins!r}"
            raise ParameterError(msg)
        if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
            msg = f"bins must be strictly increasing edges (units of v*), got {bins!r}"
            raise SchemaError(msg)
    which = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, edges.size - 2)
    inside = (s >= edges[0]) & (s <= edges[-1])
    bstar = float(np.mean(b)) if b_star is None else float(b_star)
    rows = []
    for k in range(edges.size - 1):
        sel = inside & (which == k)
        n = int(sel.sum())
        if n < max(int(min_count), 1):
            continue
        bk = b[sel]
        err = float(np.std(bk, ddof=1) / np.sqrt(n)) if n > 1 else np.nan
        rows.append((float(np.mean(s[sel])), float(np.mean(bk)), err, n, edges[k], edges[k + 1]))
    if not rows:
        msg = f"phi_estimate: no bin holds min_count={min_count} cells; use fewer bins"
        raise FitError(msg)
    sm, bm, be, cnt, lo_e, hi_e = (np.array(c) for c in zip(*rows, strict=True))
    s_attrs = {"units": "1", "long_name": "v / v* (bin mean)"}
    out = xr.Dataset(
        {
            "phi": ("s", bm / bstar, {"units": "1", "long_name": "local b / b_star"}),
            "phi_stderr": ("s", be / bstar, {"units": "1", "long_name": "standard error of phi"}),
            "count": ("s", cnt.astype(np.int64), {"units": "1", "long_name": "cells in the bin"}),
            "b_local": ("s", bm, {"units": "m", "long_name": "mean local b in the bin"}),
            "s_lower": ("s", lo_e, {"units": "1", "long_name": "lower bin edge of v/v*"}),
            "s_upper": ("s", hi_e, {"units": "1", "long_name": "upper bin edge of v/v*"}),
        },
        coords={"s": ("s", sm, s_attrs)},
    )
    out.attrs = {
        "b_star": bstar,
        "b_star_units": "m",
        "b_star_source": "mean local b" if b_star is None else "given",
        "v_star": vstar,
        "threshold": float(threshold),
        "granflow_table": "closure Phi(s), s = v/v*",
    }
    return out


def flow_rate(ds: xr.Dataset, rows: int = 3) -> xr.Dataset:
    """Plug speed ``v*`` and flow rate ``Q = v* L`` measured from a field.

    The plug region is taken as the ``rows`` highest rows of the field that
    lie where the walls are vertical (above the funnel's top ``z_t`` for a
    hopper). Each row's mean speed is ``integral v dx / (x_last - x_first)``
    over its finite cells (trapezoid rule: exact for a model grid spanning
    the walls, the mean over the observed span for cell-centred data);
    ``v*`` is the mean over those rows and ``Q = v* L``. The diagnostic
    ``flatness = (max v - min v) / mean v`` per row says how plug-like the
    rows are (0 for a perfect plug; the field need not be flat for ``Q``,
    because ``integral v dx`` is the same at every height).

    Parameters
    ----------
    ds : Dataset
        Field dataset.
    rows : int
        Number of top rows to average.

    Returns
    -------
    Dataset
        ``v_star`` (m s-1), ``Q`` (m2 s-1) and ``flatness`` (1, the largest of
        the rows used), keeping dims such as ``run``; attribute ``z_rows``.
    """
    scene = _field(ds, "flow_rate()")
    try:
        if isinstance(rows, bool):
            raise TypeError
        int(rows)
    except (TypeError, ValueError):
        msg = f"rows must be a whole number of top rows >= 1, got {rows!r}"
        raise ParameterError(msg) from None
    _require_rows(ds, "flow_rate()")
    g = scene.geometry
    z = ds["z"].values
    z_t = getattr(g, "kink_height", 0.0)
    candidates = np.flatnonzero(z >= z_t * (1.0 - 1e-9))
    if candidates.size == 0 or int(rows) < 1:
        msg = (
            f"flow_rate needs rows above the funnel (z >= z_t = {z_t!r} m) and rows >= 1; "
            f"the field's rows reach z = {float(z.max())!r} m with rows={rows!r}"
        )
        raise FitError(msg)
    use = candidates[-int(rows):]
    v = ds["v"].isel(z=use)
    if not bool(np.isfinite(np.asarray(v.values, dtype=float)).any()):
        msg = (f"flow_rate(): no finite v in the plug rows z = "
               f"{np.round(np.asarray(z[use], dtype=float), 6).tolist()} m (every value is NaN: "
               "no flow observed there); give a field with flow in its top rows")
        raise SchemaError(msg)
    finite = v.notnull()
    xs = v["x"].where(finite)
    span = xs.max("x") - xs.min("x")
    mean_row = v.fillna(0.0).integrate("x") / span.where(span > 0)
    vstar = mean_row.mean("z")
    flat = ((v.max("x") - v.min("x")) / mean_row).max("z")
    out = xr.Dataset(
        {
            "v_star": vstar.assign_attrs(units="m s-1", long_name="plug speed Q / L"),
            "Q": (vstar * g.width).assign_attrs(
                units="m2 s-1", long_name="bulk flow rate per unit depth"
            ),
            "flatness": flat.assign_attrs(
                units="1", long_name="(max v - min v) / mean v in the plug rows"
            ),
        }
    )
    out.attrs = {"z_rows": np.asarray(z[use], dtype=float), "z_rows_units": "m"}
    return out


def beverloo_fit(
    Q: npt.ArrayLike,
    W: npt.ArrayLike,
    d: float,
    dim: int = 2,
    *,
    k: float | None = None,
    Q_err: npt.ArrayLike | None = None,
) -> xr.Dataset:
    """Fit the Beverloo law ``Q = C (W/d - k)^n`` to flow rates.

    Parameters
    ----------
    Q : array_like
        Flow rates (any units; ``C`` takes them).
    W : array_like
        Orifice widths (m).
    d : float
        Grain diameter (m).
    dim : {2, 3}
        Dimension of the flow; sets the starting exponent ``dim - 1/2``.
    k : float, optional
        Hold ``k`` fixed (the paper: ``k = 1`` gives ``n = 1.48``); otherwise it
        is fitted (needs at least four widths).
    Q_err : array_like, optional
        Standard errors of ``Q`` (absolute); default weights ``Q`` relatively
        (errors proportional to ``Q``, scaled by the residuals).

    Returns
    -------
    Dataset
        Scalars ``n``, ``n_stderr``, ``k``, ``k_stderr`` (0 when fixed), ``C``,
        ``C_stderr`` (units of ``Q``), ``rmse`` (relative).
    """
    from scipy.optimize import curve_fit

    q = np.asarray(Q, dtype=float).ravel()
    w = np.asarray(W, dtype=float).ravel() / float(d)
    if q.shape != w.shape or q.size < 2 or not (np.all(np.isfinite(q)) and np.all(q > 0)):
        msg = (
            "Q and W must be equal-length arrays of positive flow rates and widths, "
            f"got Q={Q!r}, W={W!r}"
        )
        raise FitError(msg)
    if dim not in (2, 3):
        msg = f"dim must be 2 or 3, got {dim!r}"
        raise FitError(msg)
    need = 3 if k is None else 2
    if q.size < need + (1 if k is None else 0):
        msg = (
            f"beverloo_fit needs at least {need + (1 if k is None else 0)} widths to fit "
            f"{'C, k and n' if k is None else 'C and n'}, got {q.size}; pass k= to hold k fixed"
        )
        raise FitError(msg)
    sigma = None if Q_err is None else np.asarray(Q_err, dtype=float).ravel()
    absolute = sigma is not None
    if sigma is None:
        sigma = q.copy()
    n0 = dim - 0.5
    wmin = float(w.min())
    if k is None:
        def model(wd: np.ndarray, C: float, kk: float, n: float) -> np.ndarray:
            return C * np.clip(wd - kk, 1e-12, None) ** n

        k0 = min(1.0, 0.5 * wmin)
        C0 = float(np.exp(np.mean(np.log(q) - n0 * np.log(w - k0))))
        p0 = [C0, k0, n0]
        lower, upper = [0.0, -np.inf, 0.1], [np.inf, wmin * (1 - 1e-9), 10.0]
    else:
        kk = float(k)
        if kk >= wmin:
            msg = f"k must be below the smallest W/d = {wmin!r}, got {k!r}"
            raise FitError(msg)

        def model(wd: np.ndarray, C: float, n: float) -> np.ndarray:  # type: ignore[misc]
            return C * (wd - kk) ** n

        C0 = float(np.exp(np.mean(np.log(q) - n0 * np.log(w - kk))))
        p0, lower, upper = [C0, n0], [0.0, 0.1], [np.inf, 10.0]
    try:
        popt, pcov = curve_fit(model, w, q, p0=p0, sigma=sigma, absolute_sigma=absolute,
                               bounds=(lower, upper), maxfev=20000)
    except (RuntimeError, ValueError) as exc:
        msg = f"beverloo_fit did not converge: {exc}"
        raise FitError(msg) from None
    err = np.sqrt(np.clip(np.diag(pcov), 0.0, None))
    if k is None:
        C, kfit, n = popt
        Ce, ke, ne = err
    else:
        (C, n), (Ce, ne) = popt, err
        kfit, ke = float(k), 0.0
    rel = float(np.sqrt(np.mean((model(w, *popt) / q - 1.0) ** 2)))

    def scalar(value: float, units: str, name: str) -> xr.DataArray:
        return xr.DataArray(float(value), attrs={"units": units, "long_name": name})

    out = xr.Dataset(
        {
            "n": scalar(n, "1", "Beverloo exponent"),
            "n_stderr": scalar(ne, "1", "standard error of n"),
            "k": scalar(kfit, "1", "Beverloo k (grain diameters)"),
            "k_stderr": scalar(ke, "1", "standard error of k"),
            "C": scalar(C, "same as Q", "Beverloo prefactor"),
            "C_stderr": scalar(Ce, "same as Q", "standard error of C"),
            "rmse": scalar(rel, "1", "relative rms residual"),
        }
    )
    out.attrs = {"law": "Q = C (W/d - k)^n", "dim": int(dim), "k_fixed": int(k is not None)}
    return out


def shocks(ds: xr.Dataset) -> xr.Dataset:
    """Largest jump of ``v`` between neighbouring cells in each row.

    ``jump = max_x |v(x_{i+1}) - v(x_i)| / max_x v`` per row (1): a smooth
    field resolved by the grid gives a jump that shrinks with the spacing; a
    discontinuity (a rupture zone, a sharp stagnant-zone boundary) stays of
    order one. Pairs with a NaN cell (walls) are skipped.

    Returns
    -------
    Dataset
        ``jump`` (1) and ``x_jump`` (m, midpoint of the pair) per row, and the
        overall ``max_jump`` (1), keeping dims such as ``run``.
    """
    _field(ds, "shocks()")
    v = ds["v"]
    dv = np.abs(v.diff("x", label="lower"))
    scale = v.max("x")
    rel = (dv / scale.where(scale > 0)).fillna(-1.0)
    idx = rel.argmax("x")
    jump = rel.max("x").where(lambda a: a >= 0)
    xmid = 0.5 * (ds["x"].values[:-1] + ds["x"].values[1:])
    x_jump = xr.DataArray(xmid, dims="x").isel(x=idx).where(jump.notnull())
    x_jump = x_jump.drop_vars("x", errors="ignore")
    out = xr.Dataset(
        {
            "jump": jump.assign_attrs(
                units="1", long_name="largest |dv| between neighbours / max v"
            ),
            "x_jump": x_jump.assign_attrs(units="m", long_name="position of the largest jump"),
            "max_jump": jump.max("z").assign_attrs(
                units="1", long_name="largest jump over all rows"
            ),
        }
    )
    return out
