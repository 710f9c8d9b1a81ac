"""Field plots (matplotlib through xarray): lengths in grain diameters ``d``.

Every function draws on a new :class:`matplotlib.figure.Figure` (or on
``ax`` when given), returns the figure and never calls ``show``: no pyplot
state, so it runs headless (Agg) and in parallel tests.

:func:`plot_field`
    filled contours of ``v`` with the container walls;
:func:`plot_profiles`
    ``v(x)`` at chosen heights with the fitted model curves and the curve
    predicted at the higher heights from the fit at the lowest (the paper's
    figures 2-5(b));
:func:`plot_variance`
    ``<x^2>_v`` against ``z`` with the near-orifice line of
    :func:`granflow.metrics.b_from_variance`;
:func:`plot_local_b`
    local ``b`` against ``v/v*`` with the binned means of
    :func:`granflow.metrics.phi_estimate`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from granflow.analysis.checks import require_kind, require_scene
from granflow.exceptions import SchemaError

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["plot_field", "plot_local_b", "plot_profiles", "plot_variance"]


def _axes(ax: Axes | None) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.figure, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 4.5), layout="constrained")
    return fig, fig.add_subplot()


def _mean_runs(da: xr.DataArray) -> xr.DataArray:
    extra = [dim for dim in da.dims if dim not in ("z", "x")]
    return da.mean(extra, keep_attrs=True) if extra else da


def _in_d(da: xr.DataArray, d: float) -> xr.DataArray:
    """``da`` with its ``x`` and ``z`` coordinates in grain diameters."""
    coords = {}
    for dim, name in (("x", "x"), ("z", "z")):
        if dim in da.dims:
            coords[dim] = xr.DataArray(da[dim].values / d, dims=dim,
                                       attrs={"long_name": name, "units": "d"})
    return da.assign_coords(coords)


def _colour_scale(values: np.ndarray, levels: int | Sequence[float], var: str
                  ) -> tuple[Any, str, str]:
    """Contour levels, colour map and ``extend`` for a field map.

    A variable that is mostly positive (``v``: the downward speed) gets a
    sequential scale (viridis) from zero to its largest value; negative cells
    (noise, a recirculation) take the colour below the scale (``extend``).
    ``u`` and any variable with a substantial negative part (below -5 % of
    the largest magnitude) get a diverging scale symmetric about zero.
    """
    finite = values[np.isfinite(values)]
    if not isinstance(levels, int | np.integer):
        lv = np.asarray(levels, dtype=float)
        return lv, "viridis" if lv.min() >= 0 else "RdBu_r", "neither"
    n = max(int(levels), 2)
    top = float(np.max(np.abs(finite))) if finite.size else 1.0
    top = top if top > 0 else 1.0
    lo = float(finite.min()) if finite.size else 0.0
    if var == "u" or lo < -0.05 * top:
        return np.linspace(-top, top, n + 1), "RdBu_r", "neither"
    return np.linspace(0.0, top, n + 1), "viridis", "min" if lo < 0 else "neither"


def plot_field(ds: xr.Dataset, var: str = "v", *, ax: Axes | None = None,
               levels: int | Sequence[float] = 20, z_max: float | None = None) -> Figure:
    """Filled contours of ``var`` (default ``v``) in the ``x``-``z`` plane with the walls.

    Lengths in grain diameters, equal aspect; runs and times are averaged.
    ``v`` is drawn on a sequential colour scale starting at zero (negative
    cells below it), ``u`` on a diverging one symmetric about zero
    (``_colour_scale``); the colour bar is labelled with the variable and
    its units. ``z_max`` (m) draws only the rows ``z <= z_max`` (e.g. the
    bottom 60 d of a tall silo, so the map is not a thin strip), and the
    colour scale spans the rows drawn. The walls are black lines labelled
    ``"wall"`` (left, right and, for a silo, the bottom plate either side of
    the orifice).
    """
    require_kind(ds, "field", "plot_field()")
    scene = require_scene(ds, "plot_field()")
    if var not in ds.data_vars:
        msg = (f"plot_field() needs the variable {var!r} in the field dataset "
               f"(variables: {list(ds.data_vars)})")
        raise SchemaError(msg)
    if z_max is not None:
        if not (isinstance(z_max, int | float) and np.isfinite(z_max) and z_max > 0):
            msg = f"plot_field(): z_max must be a height > 0 in m (or None), got {z_max!r}"
            raise SchemaError(msg)
        ds = ds.sel(z=slice(None, float(z_max)))
    nz, nx = int(ds.sizes.get("z", 0)), int(ds.sizes.get("x", 0))
    if nz < 2 or nx < 2:
        what = "an empty field: no rows" if nz == 0 or nx == 0 else "too few rows"
        msg = (f"plot_field() got {what} (z has {nz} and x has {nx} points"
               + (f" at z <= z_max = {z_max!r} m" if z_max is not None else "")
               + "); filled contours need at least 2 of each")
        raise SchemaError(msg)
    d = scene.grain_diameter
    g = scene.geometry
    da = _in_d(_mean_runs(ds[var]), d)
    fig, ax = _axes(ax)
    lv, cmap, extend = _colour_scale(np.asarray(da.values, dtype=float), levels, var)
    units = ds[var].attrs.get("units", "")
    da.plot.contourf(ax=ax, x="x", y="z", levels=lv, cmap=cmap, extend=extend,
                     cbar_kwargs={"label": f"{var} [{units}]" if units else var})
    zmax = float(ds["z"].max())
    zz = np.linspace(0.0, max(zmax, 1e-12), 200)
    left, right = g.walls(zz)
    ax.plot(left / d, zz / d, color="k", lw=1.5, label="wall")
    ax.plot(right / d, zz / d, color="k", lw=1.5, label="wall")
    if g.kind == "silo":
        half = 0.5 * g.width / d
        lo = (g.orifice_center - 0.5 * g.orifice) / d
        hi = (g.orifice_center + 0.5 * g.orifice) / d
        ax.plot([-half, lo], [0.0, 0.0], color="k", lw=3.0, label="wall")
        ax.plot([hi, half], [0.0, 0.0], color="k", lw=3.0, label="wall")
    ax.set_ylim(0.0, zmax / d)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [d]")
    ax.set_ylabel("z [d]")
    ax.set_title(f"{var} ({g.kind}, W = {g.orifice / d:.2f} d)")
    return fig


def plot_profiles(
    ds: xr.Dataset,
    z: float | Sequence[float] | None = None,
    *,
    fit: bool | xr.Dataset = True,
    predict: bool = True,
    model: str = "kinematic",
    ax: Axes | None = None,
    **fixed_params: Any,
) -> Figure:
    """``v(x)`` at chosen heights, with fitted and predicted model curves.

    Parameters
    ----------
    ds : Dataset
        Field dataset (runs are averaged for the markers; error bars from
        ``v_std / sqrt(count)`` when present).
    z : float or sequence of float, optional
        Heights (m), rows of ``ds``; default the scene's ``heights`` when they
        are rows of ``ds``, else the lowest and highest rows with flow.
    fit : bool or Dataset
        Draw the model fitted at each height (solid lines, labelled
        ``"fit z = ..."``); a :func:`granflow.fit_b` result is used as given.
    predict : bool
        Also draw the curve at each higher height predicted from the fit at
        the lowest (dashed, ``"prediction z = ... from z = ..."``).
    model, **fixed_params
        The model and its fixed parameters, as for :func:`granflow.fit_b`.

    Returns
    -------
    Figure
        Lengths in ``d``, ``v`` in m s-1; data lines labelled ``"data z = ..."``.
    """
    from granflow.analysis.fitting import fit_b, match_heights
    from granflow.analysis.fitting import predict as predict_profile

    require_kind(ds, "field", "plot_profiles()")
    scene = require_scene(ds, "plot_profiles()")
    d = scene.grain_diameter
    if z is None:
        z = scene.heights
        try:
            idx = match_heights(ds, z, scene, "plot_profiles()") if z is not None else None
        except ValueError:
            idx = None
        if idx is None:
            idx = match_heights(ds, None, scene, "plot_profiles()")
            idx = np.unique([idx[0], idx[-1]])
    else:
        idx = match_heights(ds, z, scene, "plot_profiles()")
    heights = np.asarray(ds["z"].values, dtype=float)[idx]
    fig, ax = _axes(ax)
    v = _mean_runs(ds["v"])
    err = None
    if "v_std" in ds.data_vars and "count" in ds.data_vars:
        err = _mean_runs(ds["v_std"] / np.sqrt(ds["count"].where(ds["count"] > 0)))
    colors = [f"C{i}" for i in range(len(heights))]
    xd = ds["x"].values / d
    for h, c in zip(heights, colors, strict=True):
        row = v.sel(z=h).values
        label = f"data z = {h / d:.1f}d"
        if err is not None:
            ax.errorbar(xd, row, yerr=err.sel(z=h).values, fmt="o", ms=3, color=c, label=label)
        else:
            ax.plot(xd, row, "o", ms=3, color=c, label=label)
    if fit is not False:
        result = fit if isinstance(fit, xr.Dataset) else fit_b(ds, heights, model=model,
                                                              **fixed_params)
        pname = result.attrs.get("granflow_fit_parameter", "b")
        for h, c in zip(heights, colors, strict=True):
            curve = predict_profile(ds, h, h, model=model, fit=result, **fixed_params)
            value = float(np.mean(curve.attrs["granflow_fit_value"]))
            cv = _mean_runs(curve["v"]).isel(z=0)
            ax.plot(curve["x"].values / d, cv.values, "-", color=c,
                    label=f"fit z = {h / d:.1f}d ({pname} = {value / d:.2f}d)")
        if predict and heights.size > 1:
            for h, c in zip(heights[1:], colors[1:], strict=True):
                curve = predict_profile(ds, heights[0], h, model=model, fit=result, **fixed_params)
                value = float(np.mean(curve.attrs["granflow_fit_value"]))
                cv = _mean_runs(curve["v"]).isel(z=0)
                ax.plot(curve["x"].values / d, cv.values, "--", color=c,
                        label=f"prediction z = {h / d:.1f}d from z = {heights[0] / d:.1f}d "
                        f"({pname} = {value / d:.2f}d)")
    ax.set_xlabel("x [d]")
    ax.set_ylabel("v [m s$^{-1}$]")
    ax.legend(fontsize="small")
    return fig


def plot_variance(ds: xr.Dataset, *, z_max: float | None = None,
                  ax: Axes | None = None) -> Figure:
    """``<x^2>_v`` (in ``d^2``) against ``z`` (in ``d``).

    With ``z_max`` (m), the least-squares line of
    :func:`granflow.metrics.b_from_variance` over ``0 < z <= z_max`` is drawn
    (label ``"slope 2b, b = ..."``).
    """
    from granflow.analysis.metrics import b_from_variance, variance

    require_kind(ds, "field", "plot_variance()")
    scene = require_scene(ds, "plot_variance()")
    d = scene.grain_diameter
    x2 = _mean_runs(variance(ds))
    fig, ax = _axes(ax)
    ax.plot(ds["z"].values / d, x2.values / d**2, "o-", ms=3, label="<x^2>_v")
    if z_max is not None:
        fitres = b_from_variance(ds, z_max)
        b = float(fitres["b"].mean())
        c = float(fitres["intercept"].mean())
        zz = np.linspace(0.0, float(z_max), 50)
        ax.plot(zz / d, (c + 2.0 * b * zz) / d**2, "--", color="k",
                label=f"slope 2b, b = {b / d:.2f}d")
    ax.set_xlabel("z [d]")
    ax.set_ylabel("<x$^2$>$_v$ [d$^2$]")
    ax.legend(fontsize="small")
    return fig


def plot_local_b(ds: xr.Dataset, *, threshold: float = 0.05, bins: int | Sequence[float] = 10,
                 ax: Axes | None = None) -> Figure:
    """Local ``b`` (in ``d``) against ``v/v*``: every cell and the binned means.

    Cells are points (label ``"cells"``); the bins of
    :func:`granflow.metrics.phi_estimate` are error bars (label ``"bin mean"``).
    """
    from granflow.analysis.metrics import local_b, phi_estimate

    require_kind(ds, "field", "plot_local_b()")
    scene = require_scene(ds, "plot_local_b()")
    d = scene.grain_diameter
    b = local_b(ds, threshold).values.ravel()
    s = (ds["v"] / scene.plug_speed).values.ravel()
    ok = np.isfinite(b) & np.isfinite(s)
    fig, ax = _axes(ax)
    ax.plot(s[ok], b[ok] / d, ".", ms=2, alpha=0.5, label="cells")
    if ok.any():
        table = phi_estimate(ds, bins, threshold=threshold)
        ax.errorbar(table["s"].values, table["b_local"].values / d,
                    yerr=table["phi_stderr"].values * table.attrs["b_star"] / d,
                    fmt="s-", color="k", label="bin mean")
    ax.set_xlabel("v / v*")
    ax.set_ylabel("local b [d]")
    ax.legend(fontsize="small")
    return fig
