"""Particle tracks binned into mean-flow fields: ``granflow.tracks.to_field`` and ``mean_flow_at``.

:func:`to_field` bins frame-to-frame velocities (``u = dx/dt``,
``v = -dz/dt`` at the midpoint of each step) on square cells whose edges
start at the container's left wall and at ``z = 0``; :func:`mean_flow_at`
reads a field's mean velocities at any positions (bilinear between cell
centres). The compiled binning kernel and the interpolation are in
:mod:`granflow.analysis._meanflow`. Also the helpers every track analysis
shares: the scene of a dataset, the cell check and the provenance
attributes. Public through :mod:`granflow.analysis.tracks` (``granflow.tracks``).
"""

from __future__ import annotations

import json
import math
import time as _time
from typing import Any

import numpy as np
import xarray as xr

from granflow._version import __version__
from granflow.analysis._meanflow import (
    bin_kernel,
    ensemble_mean,
    grid,
    interpolate,
    reference_velocity,
)
from granflow.analysis.checks import require_kind
from granflow.core._validate import check_positive
from granflow.core.provenance import append_history
from granflow.core.scene import Scene
from granflow.core.schema import field_dataset
from granflow.exceptions import ParameterError, SchemaError

__all__ = ["CHUNK_ELEMENTS", "MAX_GRID_CELLS", "MIN_CELL_D", "check_cell", "mean_flow_at",
           "provenance_attrs", "scene_of", "to_field"]

#: Elements (particles x frames) processed per chunk: bounds temporary memory.
CHUNK_ELEMENTS = 1 << 22
#: Smallest cell of :func:`to_field`, in grain diameters (far below any averaging cell).
MIN_CELL_D = 0.05
#: Largest grid of :func:`to_field` (cells x runs): bounds the per-cell sums' memory.
MAX_GRID_CELLS = 10**8


def scene_of(ds: xr.Dataset) -> Scene:
    return Scene.from_attrs(ds.attrs)


def provenance_attrs(
    src: xr.Dataset, method: str, params: dict[str, Any], wall: float
) -> dict[str, Any]:
    call = f"granflow.{method}({', '.join(f'{k}={v!r}' for k, v in params.items())})"
    return {
        "granflow_model": src.attrs.get("granflow_model", "tracks"),
        "granflow_method": f"granflow.{method}",
        "granflow_params": json.dumps(params),
        "granflow_version": __version__,
        "granflow_wall_time_s": float(wall),
        "history": append_history(src.attrs, call),
    }


def check_cell(cell: float | None, d: float) -> float:
    """The cell size (m) of a binned field; default ``1.6 d``, else a finite number > 0."""
    if cell is None:
        return 1.6 * d
    return check_positive("cell", cell, error=SchemaError, coerce=True,
                          allowed=f"a cell size > 0 m (default 1.6 d = {1.6 * d!r} m)")


def to_field(tracks: xr.Dataset, cell: float | None = None) -> xr.Dataset:
    """Bin frame-to-frame particle velocities into a mean-flow field.

    Each step of a particle between consecutive frames ``k``, ``k + 1`` (both
    seen) gives ``u = dx / dt`` and ``v = -dz / dt`` (``v`` downward speed,
    m s-1) at the step's midpoint. Steps are binned on square cells whose
    edges start at the container's left wall ``x = -L/2`` and at ``z = 0``,
    covering the scene window.

    Parameters
    ----------
    tracks : xarray.Dataset
        A granflow tracks dataset (dims ``(run?, particle, time)``).
    cell : float, optional
        Cell size (m); default ``1.6 d`` (the paper's averaging cell).

    Returns
    -------
    xarray.Dataset
        A granflow field dataset with ``v``, ``u`` (cell means), ``v_std``,
        ``u_std`` (sample standard deviations; NaN in empty cells, the
        run's pooled deviation in single-sample cells) and ``count``
        (steps per cell). Empty cells have NaN ``v``/``u`` and ``count = 0``.
        With a ``run`` dimension these are per run, and the field also
        holds ``v_mean``, ``u_mean`` (mean of the run values, dims
        ``(z, x)``) and ``v_sem``, ``u_sem`` (their standard error over
        runs); see :func:`ensemble_mean`.
        The scene attributes are copied; ``history`` gains a line.

    Notes
    -----
    One compiled pass over the positions, in chunks of time of at most
    ``CHUNK_ELEMENTS`` positions, so memory stays bounded for lazily
    loaded archives. Sums are taken about a reference velocity to keep the
    standard deviations accurate when the spread is small.
    """
    require_kind(tracks, "tracks", "to_field()")
    t_start = _time.perf_counter()
    scene = scene_of(tracks)
    c = check_cell(cell, scene.grain_diameter)
    d = scene.grain_diameter
    if c < MIN_CELL_D * d:
        msg = (f"cell must be at least {MIN_CELL_D} d = {MIN_CELL_D * d:.3g} m (default 1.6 d = "
               f"{1.6 * d:.3g} m), got {cell!r}")
        raise ParameterError(msg)
    has_run = "run" in tracks.dims
    runs = tracks["run"].values if has_run else np.array([0])
    wx0, wx1, wz0, wz1 = scene.window_or_container
    n_grid = (math.ceil((wx1 - wx0) / c) + 1) * (math.ceil((wz1 - wz0) / c) + 1) * runs.size
    if n_grid > MAX_GRID_CELLS:
        msg = (f"cell={cell!r} m gives a grid of about {n_grid:.3g} cells over the scene window "
               f"and {runs.size} run(s), more than the cap {MAX_GRID_CELLS:.0e}; use a larger "
               f"cell (default 1.6 d = {1.6 * d:.3g} m)")
        raise ParameterError(msg)
    xc, zc, x0, z0 = grid(scene, c)
    nx, nz = xc.size, zc.size
    t = np.asarray(tracks["time"].values, dtype=float)
    kernel = bin_kernel()
    n_p = tracks.sizes["particle"]
    step = max(2, CHUNK_ELEMENTS // max(n_p, 1))
    shape = (runs.size, nz * nx)
    cnt = np.zeros(shape, dtype=np.int64)
    sums = [np.zeros(shape) for _ in range(4)]
    uref = vref = math.nan
    for r in range(runs.size):
        sel = tracks.isel(run=r) if has_run else tracks
        xs_all = sel["x"].transpose("particle", "time")
        zs_all = sel["z"].transpose("particle", "time")
        for a in range(0, max(t.size - 1, 1), step - 1):
            b = min(a + step, t.size)
            xs = np.asarray(xs_all[:, a:b].values, dtype=float)  # a view when in memory
            zs = np.asarray(zs_all[:, a:b].values, dtype=float)
            if math.isnan(vref):  # reference velocity from a sample of the first chunk
                uref, vref = reference_velocity(xs, zs, t[a:b])
            kernel(xs, zs, t[a:b], x0, z0, c, nx, nz, uref, vref, cnt[r], *(s[r] for s in sums))
    if not cnt.any():
        wx0, wx1, wz0, wz1 = scene.window_or_container
        msg = (
            f"to_field(): no frame-to-frame displacement falls inside the scene window "
            f"x in [{wx0!r}, {wx1!r}] m, z in [{wz0!r}, {wz1!r}] m: no particle is seen in two "
            "consecutive frames there (0 samples binned); check the positions, their units and "
            "the scene window"
        )
        raise SchemaError(msg)
    su, sv, suu, svv = sums
    n = cnt.astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        mu = su / n
        mv = sv / n
        var_u = np.maximum(suu - n * mu**2, 0.0) / (n - 1.0)
        var_v = np.maximum(svv - n * mv**2, 0.0) / (n - 1.0)
    empty = cnt == 0
    u = np.where(empty, np.nan, mu + uref)
    v = np.where(empty, np.nan, mv + vref)
    # a single-sample cell has no spread of its own: give it the pooled spread of
    # the run (so the schema's 3-standard-error sign check has a scale to use)
    dof = np.maximum(n - 1.0, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        pool_u = np.nansum(np.where(cnt > 1, var_u * dof, 0.0), axis=1) / dof.sum(axis=1)
        pool_v = np.nansum(np.where(cnt > 1, var_v * dof, 0.0), axis=1) / dof.sum(axis=1)
    u_std = np.where(cnt > 1, np.sqrt(var_u), np.where(cnt == 1, np.sqrt(pool_u)[:, None], np.nan))
    v_std = np.where(cnt > 1, np.sqrt(var_v), np.where(cnt == 1, np.sqrt(pool_v)[:, None], np.nan))
    out_shape = (runs.size, nz, nx) if has_run else (nz, nx)
    f = field_dataset(
        xc, zc, v.reshape(out_shape), u.reshape(out_shape),
        run=runs if has_run else None, scene=tracks.attrs,
        v_std=v_std.reshape(out_shape), u_std=u_std.reshape(out_shape),
        count=cnt.reshape(out_shape),
    )
    if has_run:
        ens = ensemble_mean(f)
        for name in ("v", "u", "v_sem", "u_sem"):
            target = f"{name}_mean" if name in ("v", "u") else name
            f[target] = ens[name]
    f.attrs.update(provenance_attrs(tracks, "tracks.to_field", {"cell": c},
                               _time.perf_counter() - t_start))
    f.attrs["granflow_cell"] = c
    return f


def mean_flow_at(field: xr.Dataset, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean velocities ``(u, v)`` (m s-1) of ``field`` at positions ``(x, z)`` (m).

    Bilinear interpolation between cell centres, ignoring empty (NaN) cells
    (where all the weight falls on empty cells, the mean of the non-empty
    ones among the four neighbours); positions beyond the outer centres take
    the edge values; 0 where none of the four neighbouring cells has data.
    A ``run`` (or ``time``) dimension is averaged.
    """
    require_kind(field, "field", "mean_flow_at()")
    f = ensemble_mean(field) if "run" in field.dims else field
    if "time" in f.dims:
        f = f.mean("time", keep_attrs=True)
    arrays = [np.asarray(f[name].transpose("z", "x").values, dtype=float) if name in f else None
              for name in ("u", "v")]
    u, v = interpolate(np.asarray(f["x"].values, dtype=float),
                       np.asarray(f["z"].values, dtype=float), arrays, x, z)
    return u, v
