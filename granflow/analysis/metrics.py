"""Comparison metrics on field datasets (pure functions over xarray objects).

Each metric takes a field dataset and returns a DataArray or Dataset with
units; the accessor methods are thin wrappers. The built-in metrics are
registered through the ``granflow_register_metrics`` hook like a plugin's
(``granflow.analysis._builtin_metrics``).

Every dataset metric checks at entry that it was given a granflow field
dataset (:func:`require_kind`) carrying its scene (:func:`require_scene`),
and says what it needs and how to get it otherwise. Lengths are stored in
metres, speeds in m s-1; plots and tables convert to grain diameters ``d``.

Profile metrics
---------------
:func:`flux`, :func:`variance`, :func:`b_from_variance`, :func:`local_b`,
:func:`phi_estimate`, :func:`flow_rate`, :func:`shocks`; and, on plain
arrays, :func:`beverloo_fit`. :func:`flux` (integrated to the walls) is
here; :func:`variance` lives in ``granflow.analysis._profiles``,
:func:`flow_rate` (the steady region) in ``granflow.analysis._flow``, the
fits with honest errors (:func:`b_from_variance`, :func:`beverloo_fit`) in
``granflow.analysis._fits``; all are public here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from granflow.analysis._fits import b_from_variance, beverloo_fit
from granflow.analysis._flow import flow_rate
from granflow.analysis._profiles import require_columns, variance
from granflow.analysis.checks import require_field as _field
from granflow.analysis.checks import require_kind, require_scene
from granflow.exceptions import FitError, ParameterError, SchemaError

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


def _end_piece(v: np.ndarray, ok: np.ndarray, within: np.ndarray, x: np.ndarray, k: np.ndarray,
               step: int, wall: np.ndarray) -> np.ndarray:
    """``integral v dx`` from the outermost column with data ``k`` on to the wall (m2 s-1).

    ``step`` points into the field (+1 at the left end, -1 at the right).
    When the wall lies within one column spacing of ``k``: the exact
    integral of the straight line through column ``k`` and its neighbour
    ``k + step`` (``v`` held when that neighbour is empty). Otherwise, when
    the next column out is an empty cell inside the walls: ``v`` falling
    linearly to 0 there (the trapezoid rule with empty cells as no flow); else
    0 (the field does not reach the wall).
    """
    nx = x.size
    j = np.clip(k + step, 0, nx - 1)  # inwards
    o = np.clip(k - step, 0, nx - 1)  # outwards
    gap = np.abs(x[j] - x[k])
    reach = np.where(np.isfinite(wall), np.abs(np.where(np.isfinite(wall), wall, 0.0) - x[k]),
                     np.inf)

    def at(a: np.ndarray, i: np.ndarray) -> np.ndarray:
        return np.take_along_axis(a, i[..., None], -1)[..., 0]

    vk, vj = at(v, k), at(v, j)
    okj = at(ok, j) & (gap > 0)
    slope = np.where(okj, vk - vj, 0.0) / np.where(gap > 0, gap, 1.0)
    near = (reach <= gap * (1 + 1e-9)) & (gap > 0)
    line = np.where(near, reach, 0.0) * (vk + 0.5 * slope * np.where(near, reach, 0.0))
    hole = (o != k) & within[np.arange(within.shape[0]), o]  # rows (nz,) against (..., nz)
    return np.where(near, line, np.where(hole, 0.5 * np.abs(x[o] - x[k]) * vk, 0.0))


def _flux_rows(v: np.ndarray, x: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """:func:`flux` on arrays: ``v`` of shape ``(..., nz, nx)``, walls of shape ``(nz,)``."""
    nx = x.size
    slack = 1e-9 * float(x[-1] - x[0])  # a column on a wall, to round-off
    within = (x >= left[:, None] - slack) & (x <= right[:, None] + slack)
    ok = np.isfinite(v) & within
    f = np.where(ok, v, 0.0)
    i0 = np.argmax(ok, axis=-1)
    i1 = nx - 1 - np.argmax(ok[..., ::-1], axis=-1)
    col = np.arange(nx - 1)
    span = (col >= i0[..., None]) & (col < i1[..., None])
    inner = (0.5 * np.diff(x) * (f[..., :-1] + f[..., 1:]) * span).sum(axis=-1)
    ends = (_end_piece(f, ok, within, x, i0, 1, left)
            + _end_piece(f, ok, within, x, i1, -1, right))
    return np.where(ok.any(axis=-1), inner + ends, 0.0)


def flux(ds: xr.Dataset) -> xr.DataArray:
    """Bulk flux ``integral v dx`` at every height, from wall to wall (m^2 s-1).

    The walls at each row's height are the scene's
    (``scene.geometry.walls(z)``: ``+-L/2`` in a silo, the funnel
    ``+-L(z)/2`` in a hopper). Between the outermost columns with data inside
    the walls the trapezoid rule (empty cells between them count as no flow);
    from each of those columns on to its wall, when the wall lies within one
    column spacing of it, the exact integral of the straight line through it
    and its inner neighbour. A free-slip wall is a streamline, not a
    no-slip wall: ``v`` is not zero there (PHYSICS.md), and counting the
    cells beyond the wall as zero, as the plain trapezoid rule did, missed
    or added a strip of up to half a spacing at each wall. Columns outside
    the walls are not used. A field that stops more than a spacing short of
    a wall (a window) is integrated over its own span only; a row with no
    data has flux 0.

    For a smooth ``v`` the error is second order in the column spacing
    ``h``: at most ``h^2 (L(z)/12 + 5h/6) max|v''|`` (the trapezoid rule's
    ``L h^2 / 12``, and ``5 h^3 / 12`` at each end for the straight line).

    Raises
    ------
    SchemaError
        Fewer than two ``x`` points.

    Examples
    --------
    The paper's 60 degree hopper: the funnel walls fall between the columns.

    >>> import granflow
    >>> hopper = granflow.scenes.choi2005("hopper", angle=60.0)
    >>> field = granflow.solve(hopper, model="kinematic")
    >>> ratio = granflow.metrics.flux(field) / hopper.flow_rate
    >>> [round(float(r), 4) for r in ratio]
    [0.9999, 1.0]
    """
    scene = _field(ds, "flux()")
    require_columns(ds, "flux()")
    v = ds["v"]
    if np.any(np.diff(np.asarray(v["x"].values, dtype=float)) < 0):
        v = v.sortby("x")
    x = np.asarray(v["x"].values, dtype=float)
    z = np.asarray(v["z"].values, dtype=float)
    left, right = (np.asarray(w, dtype=float) for w in scene.geometry.walls(np.maximum(z, 0.0)))
    below = z < 0.0  # no walls below the orifice plane
    left, right = np.where(below, -np.inf, left), np.where(below, np.inf, right)
    out = xr.apply_ufunc(_flux_rows, v.astype(float), input_core_dims=[["z", "x"]],
                         output_core_dims=[["z"]], kwargs={"x": x, "left": left, "right": right})
    out = out.transpose(*(dim for dim in v.dims if dim != "x"))
    out.attrs = {"units": "m2 s-1", "long_name": "bulk flux integral of v dx, wall to wall"}
    return out.rename("flux")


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
    dv = abs(v.diff("x", label="lower"))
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
