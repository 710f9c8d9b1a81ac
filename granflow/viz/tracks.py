"""Plots of particle tracks and their diffusion (matplotlib, headless).

Figures are built with :class:`matplotlib.figure.Figure` directly (no pyplot
state, no GUI backend needed) and returned; nothing is shown. Lengths are
drawn in grain diameters ``d``, as in the paper.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import xarray as xr

from granflow.analysis.checks import require_kind
from granflow.core.scene import Scene
from granflow.exceptions import SchemaError

__all__ = ["plot_msd", "plot_trajectories"]


def _axes(ax: Any, figsize: tuple[float, float]) -> tuple[Any, Any]:
    if ax is not None:
        return ax.figure, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot()


def plot_msd(diff: xr.Dataset, *, ax: Any = None, errorbars: bool = True) -> Any:
    """Mean squared random displacement against distance fallen, log-log.

    Parameters
    ----------
    diff : xarray.Dataset
        Output of :func:`granflow.tracks.diffusion`.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on (default a new figure).
    errorbars : bool
        Shade the bootstrap standard errors.

    Returns
    -------
    matplotlib.figure.Figure
        Lines ``<dx^2>`` and ``<dz^2>`` (in ``d^2``) against ``v dt / d``,
        with dashed guides of slope 1 and 1.5 through the first point.
    """
    if diff.attrs.get("granflow_result") != "diffusion":
        msg = "plot_msd() needs the output of granflow.tracks.diffusion(tracks)"
        raise SchemaError(msg)
    d = float(diff.attrs["scene_grain_diameter"])
    fig, ax = _axes(ax, (5.0, 4.0))
    f = diff["fallen_d"].values
    ok = f > 0
    for name, label, color in (("msd_x", r"$\langle \delta x^2 \rangle$", "C0"),
                               ("msd_z", r"$\langle \delta z^2 \rangle$", "C1")):
        y = diff[name].values / d**2
        ax.loglog(f[ok], y[ok], "o-", ms=3, color=color, label=label)
        if errorbars and f"{name}_err" in diff:
            e = diff[f"{name}_err"].values / d**2
            lo = np.clip(y - e, y * 1e-3, None)
            ax.fill_between(f[ok], lo[ok], (y + e)[ok], color=color, alpha=0.25, lw=0)
    if ok.any():
        f0 = f[ok][0]
        y0 = float(np.nanmin([diff["msd_x"].values[ok][0], diff["msd_z"].values[ok][0]])) / d**2
        ff = np.geomspace(f0, f[ok][-1], 20)
        ax.loglog(ff, y0 * (ff / f0), "k--", lw=1, label="slope 1")
        ax.loglog(ff, y0 * (ff / f0) ** 1.5, "k:", lw=1, label="slope 1.5")
    ax.set_xlabel(r"distance fallen $v\,\delta t / d$")
    ax.set_ylabel(r"mean squared displacement / $d^2$")
    ax.set_title("particle diffusion")
    ax.legend(loc="upper left", fontsize="small")
    return fig


def plot_trajectories(
    tracks: xr.Dataset,
    *,
    ax: Any = None,
    max_particles: int = 200,
    run: int | None = None,
    seed: int = 0,
) -> Any:
    """Particle trajectories over the container outline (in grain diameters).

    Parameters
    ----------
    tracks : xarray.Dataset
        A granflow tracks dataset.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on (default a new figure).
    max_particles : int
        Draw at most this many trajectories (a random subset, fixed ``seed``).
    run : int, optional
        Run label to draw (default the first run when there is a ``run`` dim).

    Returns
    -------
    matplotlib.figure.Figure
        One line per trajectory and the walls (``scene.geometry.walls``) and
        the bottom with its orifice, labelled ``"walls"``.
    """
    require_kind(tracks, "tracks", "plot_trajectories()")
    scene = Scene.from_attrs(tracks.attrs)
    g = scene.geometry
    d = scene.grain_diameter
    if "run" in tracks.dims:
        tracks = tracks.sel(run=run) if run is not None else tracks.isel(run=0)
    fig, ax = _axes(ax, (4.0, 6.0))
    top = min(g.height, scene.window_or_container[3])
    z = np.linspace(0.0, top, 400)
    if g.kind == "hopper" and np.isfinite(getattr(g, "kink_height", np.inf)):
        z = np.unique(np.concatenate([z, [min(g.kink_height, top)]]))
    left, right = g.walls(z)
    xc, w = g.orifice_center, g.orifice
    ax.plot(left / d, z / d, "k-", lw=1.5, label="walls")
    ax.plot(right / d, z / d, "k-", lw=1.5)
    ax.plot([left[0] / d, (xc - w / 2) / d], [0, 0], "k-", lw=1.5)
    ax.plot([(xc + w / 2) / d, right[0] / d], [0, 0], "k-", lw=1.5)
    n = tracks.sizes["particle"]
    pick = np.arange(n)
    if n > max_particles:
        pick = np.sort(np.random.default_rng(seed).choice(n, max_particles, replace=False))
    xs = tracks["x"].transpose("particle", "time").values[pick] / d
    zs = tracks["z"].transpose("particle", "time").values[pick] / d
    for i in range(pick.size):
        ax.plot(xs[i], zs[i], "-", lw=0.6, alpha=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel(r"$x / d$")
    ax.set_ylabel(r"$z / d$")
    ax.set_title(f"{pick.size} of {n} trajectories")
    return fig
