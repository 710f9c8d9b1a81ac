"""From particle tracks to mean-flow fields, diffusion curves and Peclet numbers.

* :func:`to_field` bins frame-to-frame velocities (``u = dx/dt``,
  ``v = -dz/dt`` at the midpoint of each step) on square cells whose edges
  start at the container's left wall and at ``z = 0``.
* :func:`ensemble_mean` averages a per-run field over runs (mean and standard
  error of the run values).
* :func:`diffusion` measures the mean squared random displacement after
  removing the local mean flow, against lag and against distance fallen.
* :func:`peclet` turns the long-lag (diffusive) part into ``Pe``, the particle
  diffusion length ``b_p = d / Pe`` and ``w = b_p / b``.

This module is the public namespace ``granflow.tracks`` and does the
binning; the numerics of :func:`diffusion` and :func:`peclet` (lag sums,
bootstrap, crossovers) are in :mod:`granflow.analysis.diffusion`, which is
given the mean flow of the binned field and does not import this module.
Heavy imports (numba) happen on first use, so ``import granflow`` stays light.
"""

from __future__ import annotations

import json
import math
import time as _time
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import xarray as xr

from granflow._version import __version__
from granflow.analysis.checks import require_kind
from granflow.analysis.diffusion import (
    check_tracks,
    peclet_numbers,
    random_displacements,
)
from granflow.analysis.diffusion import crossover as _crossover  # noqa: F401 (tests use it)
from granflow.analysis.diffusion import local_exponent as _alpha  # noqa: F401 (tests use it)
from granflow.core.provenance import append_history
from granflow.core.scene import Scene
from granflow.core.schema import field_dataset
from granflow.exceptions import ParameterError, SchemaError

__all__ = ["diffusion", "ensemble_mean", "mean_flow_at", "peclet", "to_field"]

#: Elements (particles x frames) processed per chunk: bounds temporary memory.
CHUNK_ELEMENTS = 1 << 22
#: Smallest cell of :func:`to_field`, in grain diameters (far below any averaging cell).
MIN_CELL_D = 0.05
#: Largest grid of :func:`to_field` (cells x runs): bounds the per-cell sums' memory.
MAX_GRID_CELLS = 10**8

_KERNELS: dict[str, Any] = {}


def _bin_steps_py(  # type: ignore[no-untyped-def]
    x, z, t, x0, z0, cell, nx, nz, uref, vref, cnt, su, sv, suu, svv
):
    """Accumulate per-cell sums of one (particle, time) chunk (numba kernel body)."""
    n_p, n_t = x.shape
    inv_cell = 1.0 / cell
    for p in range(n_p):
        for k in range(n_t - 1):
            xa = x[p, k]
            xb = x[p, k + 1]
            za = z[p, k]
            zb = z[p, k + 1]
            if not (math.isfinite(xa) and math.isfinite(xb) and math.isfinite(za)
                    and math.isfinite(zb)):
                continue
            i = int(math.floor((0.5 * (xa + xb) - x0) * inv_cell))
            j = int(math.floor((0.5 * (za + zb) - z0) * inv_cell))
            if i < 0 or i >= nx or j < 0 or j >= nz:
                continue
            dt = t[k + 1] - t[k]
            u = (xb - xa) / dt - uref
            v = (za - zb) / dt - vref
            c = j * nx + i
            cnt[c] += 1
            su[c] += u
            sv[c] += v
            suu[c] += u * u
            svv[c] += v * v


def _kernel() -> Any:
    if "bin" not in _KERNELS:
        import numba

        _KERNELS["bin"] = numba.njit(cache=True, nogil=True)(_bin_steps_py)
    return _KERNELS["bin"]


def _scene(ds: xr.Dataset) -> Scene:
    return Scene.from_attrs(ds.attrs)


def _grid(scene: Scene, cell: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Cell centres (x, z) covering the window, edges on the left wall and z = 0."""
    wx0, wx1, wz0, wz1 = scene.window_or_container
    xl = -0.5 * scene.geometry.width
    eps = 1e-9
    i0 = math.floor((wx0 - xl) / cell + eps)
    i1 = math.ceil((wx1 - xl) / cell - eps)
    j0 = math.floor(wz0 / cell + eps)
    j1 = math.ceil(wz1 / cell - eps)
    x0 = xl + i0 * cell
    z0 = j0 * cell
    xc = x0 + (np.arange(i1 - i0) + 0.5) * cell
    zc = z0 + (np.arange(j1 - j0) + 0.5) * cell
    return xc, zc, x0, z0


def _provenance(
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


def _check_cell(cell: float | None, d: float) -> float:
    if cell is None:
        return 1.6 * d
    try:
        c = float(cell)
    except (TypeError, ValueError):
        c = math.nan
    if not math.isfinite(c) or c <= 0.0:
        msg = f"cell must be a cell size > 0 m (default 1.6 d = {1.6 * d!r} m), got {cell!r}"
        raise SchemaError(msg)
    return c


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
    :data:`CHUNK_ELEMENTS` positions, so memory stays bounded for lazily
    loaded archives. Sums are taken about a reference velocity to keep the
    standard deviations accurate when the spread is small.
    """
    require_kind(tracks, "tracks", "to_field()")
    t_start = _time.perf_counter()
    scene = _scene(tracks)
    c = _check_cell(cell, scene.grain_diameter)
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
    xc, zc, x0, z0 = _grid(scene, c)
    nx, nz = xc.size, zc.size
    t = np.asarray(tracks["time"].values, dtype=float)
    kernel = _kernel()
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
                with np.errstate(invalid="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    m = min(xs.shape[1], 65)
                    dt = np.diff(t[a:a + m])
                    uref = float(np.nan_to_num(np.nanmean(np.diff(xs[:, :m], axis=1) / dt)))
                    vref = float(np.nan_to_num(np.nanmean(-np.diff(zs[:, :m], axis=1) / dt)))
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
    f.attrs.update(_provenance(tracks, "tracks.to_field", {"cell": c},
                               _time.perf_counter() - t_start))
    f.attrs["granflow_cell"] = c
    return f


def ensemble_mean(field: xr.Dataset) -> xr.Dataset:
    """Average a per-run field over its ``run`` dimension.

    Returns
    -------
    xarray.Dataset
        A field without ``run``: ``v``, ``u`` the mean of the run values
        (runs with no samples in a cell are skipped), ``v_sem``, ``u_sem``
        their standard error ``std(ddof=1) / sqrt(n_runs)`` (NaN with one
        run), ``count`` the total samples, ``v_std``, ``u_std`` the pooled
        per-sample spread (when the runs have ``v_std`` and ``count``) and
        ``n_runs`` the runs with data.
        A field without ``run`` is returned unchanged.
    """
    require_kind(field, "field", "ensemble_mean()")
    if "run" not in field.dims:
        return field
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        n_runs = field["v"].notnull().sum("run")
        out: dict[str, Any] = {}
        for name in ("v", "u"):
            if name not in field:
                continue
            da = field[name]
            out[name] = da.mean("run", skipna=True)
            sem = da.std("run", ddof=1, skipna=True) / np.sqrt(n_runs.where(n_runs > 0))
            out[f"{name}_sem"] = sem.assign_attrs(
                units="m s-1", long_name=f"standard error over runs of {name}")
        if "count" in field:
            # pooled per-sample spread (weights: each run's degrees of freedom),
            # so that v_std / sqrt(count) is the standard error of the pooled
            # mean, as for a single run's field
            dof = (field["count"] - 1).clip(min=0)
            for name in ("v_std", "u_std"):
                if name in field:
                    var = (field[name] ** 2 * dof).sum("run", skipna=True) / dof.sum("run")
                    out[name] = np.sqrt(var).assign_attrs(field[name].attrs)
    extra = {k: out[k] for k in ("v_sem", "u_sem", "v_std", "u_std") if k in out}
    if "count" in field:
        extra["count"] = field["count"].sum("run").values
    extra["n_runs"] = n_runs.astype(np.int64).assign_attrs(units="1", long_name="runs with data")
    dims = [d for d in field["v"].dims if d != "run"]
    ens = field_dataset(
        field["x"].values, field["z"].values, out["v"].transpose(*dims).values,
        out["u"].transpose(*dims).values if "u" in out else None,
        time=field["time"].values if "time" in field.dims else None,
        scene=field.attrs, **extra,
    )
    for k, val in field.attrs.items():
        ens.attrs.setdefault(k, val)
    return ens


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
    xs = np.asarray(f["x"].values, dtype=float)
    zs = np.asarray(f["z"].values, dtype=float)
    x = np.asarray(x, dtype=float)
    z = np.asarray(z, dtype=float)

    def locate(grid: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if grid.size == 1:
            return np.zeros(q.shape, dtype=np.intp), np.zeros(q.shape)
        qc = np.clip(np.nan_to_num(q), grid[0], grid[-1])
        i = np.clip(np.searchsorted(grid, qc, side="right") - 1, 0, grid.size - 2)
        return i, (qc - grid[i]) / (grid[i + 1] - grid[i])

    ix, fx = locate(xs, x)
    iz, fz = locate(zs, z)
    ix1 = np.minimum(ix + 1, xs.size - 1)
    iz1 = np.minimum(iz + 1, zs.size - 1)
    res = []
    for name in ("u", "v"):
        if name not in f:
            res.append(np.zeros(x.shape))
            continue
        a = np.asarray(f[name].transpose("z", "x").values, dtype=float)
        ok = np.isfinite(a)
        a0 = np.where(ok, a, 0.0)
        w = ok.astype(float)
        num = den = num4 = den4 = 0.0
        for jj, wz in ((iz, 1.0 - fz), (iz1, fz)):
            for ii, wx in ((ix, 1.0 - fx), (ix1, fx)):
                num = num + wz * wx * a0[jj, ii]
                den = den + wz * wx * w[jj, ii]
                num4 = num4 + a0[jj, ii]
                den4 = den4 + w[jj, ii]
        with np.errstate(invalid="ignore", divide="ignore"):
            # all interpolation weight on empty cells: the mean of the others
            fallback = np.where(den4 > 0, num4 / np.where(den4 > 0, den4, 1.0), 0.0)
            res.append(np.where(den > 1e-12, num / np.where(den > 1e-12, den, 1.0), fallback))
    return res[0], res[1]


# -- diffusion (the numerics are in granflow.analysis.diffusion) -------------
def diffusion(
    tracks: xr.Dataset,
    *,
    window: tuple[float, float, float, float] | None = None,
    max_lag: int | None = None,
    field: xr.Dataset | None = None,
    lags: Sequence[int] | None = None,
    n_boot: int = 200,
    seed: int = 0,
    alpha_threshold: float = 1.1,
) -> xr.Dataset:
    """Mean squared random displacements against lag and distance fallen.

    The random displacement over a lag removes the local mean flow along the
    path: ``dx = dx' - sum u dt`` and ``dz = dz' + sum v dt`` (``z`` up, ``v``
    the downward mean speed), where the sums run over the frames of the
    segment with ``u``, ``v`` interpolated from ``field`` at each step's
    midpoint (:func:`mean_flow_at`); in a uniform flow this is exactly
    ``dx' - u dt``. Segments start at every frame at which the particle is
    inside ``window`` and must be seen at every frame of the lag.

    Parameters
    ----------
    tracks : xarray.Dataset
        A granflow tracks dataset with uniformly spaced frames.
    window : (x_min, x_max, z_min, z_max), optional
        Region (m) where segments start; default the scene window.
    max_lag : int, optional
        Longest lag in frames (default half the record); lags are about 48
        log-spaced whole frames from 1 to ``max_lag``.
    field : xarray.Dataset, optional
        Mean flow; default ``to_field(tracks)`` (its run mean if it has runs).
    lags : sequence of int, optional
        Explicit lags in frames (overrides ``max_lag``).
    n_boot : int
        Bootstrap resamples over particles (``(run, particle)`` units) for
        the uncertainties.
    seed : int
        Seed of the bootstrap generator.
    alpha_threshold : float
        Local exponent at which the motion counts as diffusive (crossover).

    Returns
    -------
    xarray.Dataset
        Dim ``lag`` with coordinates ``lag`` (s), ``lag_frames`` (frames),
        ``fallen`` (``V * lag``, m) and ``fallen_d`` (grain diameters);
        variables ``msd_x``, ``msd_z`` (m2) with bootstrap errors
        ``msd_x_err``, ``msd_z_err``, local exponents ``alpha_x``,
        ``alpha_z`` (d log MSD / d log lag), ``n_samples`` (segments),
        ``n_particles``; scalars ``V`` (mean downward speed of the steps
        starting in the window, m s-1) and ``V_err``, ``crossover_x``,
        ``crossover_z`` (distance fallen in d where the exponent first falls
        to ``alpha_threshold``; 0 if diffusive from the first lag, NaN if
        never) with ``*_err``; bootstrap replicates ``msd_x_boot``,
        ``msd_z_boot`` (dims ``boot, lag``) and ``V_boot`` for :func:`peclet`.
        ``attrs["granflow_result"] = "diffusion"`` and the scene attributes.

    Notes
    -----
    The bootstrap treats particles as independent; neighbouring grains in a
    dense flow are correlated, so real-data errors are lower bounds. When
    the mean flow comes from the same tracks, the sampling noise of the cell
    means biases the MSD by a relative amount of order ``m / N`` (``m`` the
    frames a grain takes to cross a cell, ``N`` the samples per cell): about
    0.5 % for the paper's data (2,048 frames, ~3 grains per cell), but
    several per cent for sparse synthetic sets; pass an independent ``field``
    (another run, a model) to avoid it. Grains that move together raise this
    bias by about the number moving as one: in the spot model (blocks of about
    20 grains) the tracks' own field lowered the plug's ``<dx^2>`` by 22 % with
    0.6 s records and by 12 % with 1 s (125 frames/s, 1.6 d cells), against
    the Kinematic Model's field.
    """
    frames = check_tracks(tracks, window=window, max_lag=max_lag, lags=lags, n_boot=n_boot)
    t_start = _time.perf_counter()
    mean = to_field(tracks) if field is None else field
    require_kind(mean, "field", "diffusion(field=...)")
    if "run" in mean.dims:
        mean = ensemble_mean(mean)

    def mean_flow(x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return mean_flow_at(mean, x, z)

    out = random_displacements(tracks, frames, mean_flow, n_boot=n_boot, seed=seed,
                               alpha_threshold=alpha_threshold, chunk_elements=CHUNK_ELEMENTS)
    params = {"window": list(frames.window), "max_lag": int(frames.lags[-1]), "n_boot": n_boot,
              "seed": seed}
    wall = _time.perf_counter() - t_start
    out.attrs.update(_provenance(tracks, "tracks.diffusion", params, wall))
    return out


def peclet(
    diff: xr.Dataset,
    *,
    b: float | None = None,
    fallen_min: float | None = None,
) -> xr.Dataset:
    """Peclet numbers and particle diffusion lengths in the diffusive regime.

    ``Pe_x = 2 V d lag / <dx^2>`` and ``Pe_z = 2 V d lag / <dz^2>``, averaged
    over the long-lag lags (distance fallen ``>= fallen_min``);
    ``b_p = d / Pe = <dx^2> / (2 V lag)`` (m; also in d as ``b_p_x_d``) and
    ``w = b_p / b`` when ``b`` is given.

    Parameters
    ----------
    diff : xarray.Dataset
        Output of :func:`diffusion` (a tracks dataset is passed through it first).
    b : float, optional
        The flow's diffusion length (m), e.g. from ``fit_b``; gives ``w_x``, ``w_z``.
    fallen_min : float, optional
        Start of the diffusive regime as a distance fallen (grain diameters);
        default three times the larger crossover (all lags if both are 0).
        If no crossover was resolved the longest quarter of lags is used and
        a :class:`~granflow.exceptions.GranflowWarning` says so.

    Returns
    -------
    xarray.Dataset
        Scalars ``Pe_x``, ``Pe_z``, ``b_p_x``, ``b_p_z`` (m), ``b_p_x_d``,
        ``b_p_z_d`` (d), optionally ``w_x``, ``w_z``, each with an ``*_err``
        standard uncertainty: the standard deviation of the same estimate
        over the bootstrap replicates (resampling particles).
    """
    if diff.attrs.get("granflow_kind") == "tracks":
        diff = diffusion(diff)
    return peclet_numbers(diff, b=b, fallen_min=fallen_min)
