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

This module is the public namespace ``granflow.tracks``; the binning kernel,
the interpolation and the held-out mean flows of :func:`diffusion` are in
``granflow.analysis._meanflow``, the lag sums, bootstrap and crossovers
in ``granflow.analysis.diffusion``, the Peclet numbers and the check of
the diffusive regime in ``granflow.analysis._peclet``. Heavy imports
(numba) happen on first use, so ``import granflow`` stays light.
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
from granflow.analysis._meanflow import (
    bin_kernel,
    block_field,
    ensemble_mean,
    grid,
    interpolate,
    reference_velocity,
)
from granflow.analysis._peclet import peclet_numbers
from granflow.analysis.checks import require_kind
from granflow.analysis.diffusion import MeanFlow, check_tracks, random_displacements
from granflow.analysis.diffusion import crossover as _crossover  # noqa: F401 (tests use it)
from granflow.analysis.diffusion import local_exponent as _alpha  # noqa: F401 (tests use it)
from granflow.core.provenance import append_history
from granflow.core.scene import Scene
from granflow.core.schema import field_dataset
from granflow.exceptions import GranflowWarning, ParameterError, SchemaError

__all__ = ["diffusion", "ensemble_mean", "mean_flow_at", "peclet", "to_field"]

#: Elements (particles x frames) processed per chunk: bounds temporary memory.
CHUNK_ELEMENTS = 1 << 22
#: Smallest cell of :func:`to_field`, in grain diameters (far below any averaging cell).
MIN_CELL_D = 0.05
#: Largest grid of :func:`to_field` (cells x runs): bounds the per-cell sums' memory.
MAX_GRID_CELLS = 10**8
#: Largest fraction of steps whose held-out mean flow may fall back to the pooled one.
MAX_FALLBACK = 0.10

def _scene(ds: xr.Dataset) -> Scene:
    return Scene.from_attrs(ds.attrs)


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
    ``CHUNK_ELEMENTS`` positions, so memory stays bounded for lazily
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
    f.attrs.update(_provenance(tracks, "tracks.to_field", {"cell": c},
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
    cell: float | None = None,
    resample: str = "particle",
) -> xr.Dataset:
    """Mean squared random displacements against lag and distance fallen.

    The random displacement over a lag removes the local mean flow along the
    path: ``dx = dx' - sum u dt`` and ``dz = dz' + sum v dt`` (``z`` up, ``v``
    the downward mean speed), where the sums run over the frames of the
    segment with ``u``, ``v`` taken at each step's midpoint; in a uniform
    flow this is exactly ``dx' - u dt``. Segments start at every frame at
    which the particle is inside ``window`` and must be seen at every frame
    of the lag.

    Parameters
    ----------
    tracks : xarray.Dataset
        A granflow tracks dataset with uniformly spaced frames (judged
        against the precision of the time values: float32 times are fine).
    window : (x_min, x_max, z_min, z_max), optional
        Region (m) where segments start; default the scene window.
    max_lag : int, optional
        Longest lag in frames (default half the record); lags are about 48
        log-spaced whole frames from 1 to ``max_lag``.
    field : xarray.Dataset, optional
        An *independent* mean flow (a model, another experiment), used as it
        is (bilinear between its cells; its run mean if it has runs). Default:
        the tracks' own mean flow without its self-bias (see Notes). A field
        binned from these same tracks is biased low: leave ``field`` out.
    lags : sequence of int, optional
        Explicit lags in frames (overrides ``max_lag``).
    n_boot : int
        Bootstrap resamples for the uncertainties.
    seed : int
        Seed of the bootstrap generator.
    alpha_threshold : float
        Local exponent at which the motion counts as diffusive (crossover).
    cell : float, optional
        Cell (m) of the tracks' own mean flow; default ``1.6 d``.
    resample : {"particle", "run"}
        Bootstrap units: ``(run, particle)`` pairs (default), or whole runs
        (needs at least 3 runs; grains that move together make the particle
        bootstrap too optimistic, runs are independent by construction).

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
        ``msd_z_boot`` (dims ``boot, lag``) and ``V_boot`` for :func:`peclet`;
        the stationarity check (see Notes): ``msd_x_block``, ``msd_z_block``
        (dims ``block, lag``: the MSD of the segments starting in each third
        of the record) and ``block_contrast_x``, ``block_contrast_z`` with
        ``*_err``. ``attrs["granflow_result"] = "diffusion"``,
        ``granflow_mean_flow`` (how the mean flow was removed),
        ``granflow_stationary`` (1 steady, 0 not: warned, -1 not testable),
        ``granflow_stationarity_lag_frames`` and the scene attributes.

    Notes
    -----
    *The tracks' own mean flow.* A cell mean contains the grain's own steps
    (and those of the neighbours that move with it), so removing it takes
    part of the random displacement away: with independent grains ``<dx^2>``
    comes out low by about ``m / N`` at long lags (``m`` the frames a grain
    takes to cross a cell, ``N`` the steps binned in it), with grains moving
    together by more (22 % in the spot model's plug with 0.6 s records).
    The default is free of that bias. The record is cut into three blocks
    of time; a step in one block is measured against each of the two others
    alone (bilinear between cells), without any step of its own track and
    without the part of a neighbouring block next to its own (the time to
    fall 3 cells at the mean speed, at most a third of a block:
    ``attrs["granflow_held_out_gap_frames"]``). The MSD is the mean of the
    product ``R_1 R_2`` of the random displacements about the two: both
    flows are independent of the grain, of its neighbours at the same time
    and of each other, so the noise of either cancels in the mean. Where no
    cell near a step has data in a block, the pooled field is used (a
    :class:`~granflow.exceptions.GranflowWarning` above 10 % of the steps;
    ``attrs["granflow_held_out_fallback"]``).

    Measured bias left, against the same tracks with the exact mean flow
    removed (20 records each, lag 100 frames): independent grains in a
    plug, ``m / N`` = 0.28: +1.4 +- 1.1 % (the own field: -20 %); ``m / N``
    = 0.07: -0.1 +- 0.2 % (-6 %). On the synthetic camera records of
    ``tests/analysis/test_diffusion_truth.py`` (plug and shear, tracks
    linked or given) Pe comes out within 2.1 % of the truth. Grains moving
    in blocks (the spot model's plug, 4 runs, lags to 50 frames) against
    the Kinematic Model's field (u = 0 there): b_p differs by -2.4 +- 2.2 %
    with 1.5 s records of 188 frames (the own field: -11 +- 2 %) and by
    -4 +- 4 % with 0.6 s records of 76 frames (-17 +- 4 %), where the gap
    is cut to a third of a block (20 and 8 frames of the 36 needed): grains
    that move together still bias short records a little; for those, and in
    stagnant zones, an independent ``field`` (in ``x``) is the safer
    reference. The price of the independence is variance: the two flows use
    a third of the record each, which adds scatter comparable to the MSD's
    own (at lag 100: 4.7 % against 3.5 % at ``m / N`` = 0.28, 0.8 % against
    1.0 % at 0.07); the bootstrap includes it.

    *Stationarity.* Every way of removing a mean flow measured over the
    record (the held-out time blocks, or a ``field`` of the whole record)
    assumes the flow does not change during it; in a draining column whose
    free surface crosses the window, or a discharge still speeding up, it
    does, and the flow removed is not the flow of the moment: a drift grows
    like the lag squared and biases the MSD high (12-17 % in
    ``tests/analysis/test_end_to_end_lammps.py``; Pe_z 5 % low for a
    synthetic plug slowing by 16 % over the record, 14 % for 32 %). The
    check: at the longest lag up to half a third of the record
    (``granflow_stationarity_lag_frames``), the MSDs ``M_0, M_1, M_2`` of
    the segments starting in each third give the contrast
    ``((M_0 + M_2) / 2 - M_1) / M``: 0 in expectation for a steady record,
    positive when the flow drifts (the middle third is measured against
    flows from both sides of it, whose drifts cancel in the product
    ``R_1 R_2``; the outer thirds against flows from one side). Its error is
    the bootstrap over the same units as the MSD. Beyond
    ``STATIONARITY_Z`` = 3 errors on
    either axis a :class:`~granflow.exceptions.GranflowWarning` says so and
    ``granflow_stationary = 0``. On steady synthetic records the contrast
    over its error is a standard normal deviate
    (``tests/analysis/test_peclet_truth.py``): a false alarm has
    probability 0.27 % per axis. Grains moving together make the particle
    bootstrap too optimistic for this check as for the MSD
    (``resample="run"``). A drifting flow is not corrected: analyse a
    steady part of the record (``tracks.isel(time=...)``).

    *Sheared flows.* Measured on the synthetic records of
    ``tests/analysis/test_peclet_truth.py`` (a Gaussian profile from 0.04 to
    0.005 m/s, sigma = 6 d): Pe_x within +0.2 +- 0.4 % and Pe_z within
    -1.0 +- 0.3 % (lattice packing) or -2.0 +- 0.6 % (grains at random
    positions) of the truth. In slow regions grains stay in the same cells
    for the whole record, so the two held-out flows are means over the same
    few neighbours and share their sampling error; the bias of ``<dz^2>``
    grows with the lag there.

    *Errors.* The bootstrap over particles treats them as independent;
    neighbouring grains in a dense flow are correlated, so with correlated
    motion prefer ``resample="run"`` (the bootstrap standard deviation over
    ``R`` runs is scaled by ``sqrt(R / (R - 1))``).
    """
    frames = check_tracks(tracks, window=window, max_lag=max_lag, lags=lags, n_boot=n_boot)
    if resample not in ("particle", "run"):
        msg = f"resample must be 'particle' or 'run', got {resample!r}"
        raise ParameterError(msg)
    t_start = _time.perf_counter()
    scene = _scene(tracks)
    held = None
    if field is None:
        c = _check_cell(cell, scene.grain_diameter)
        own = block_field(tracks, c, frames.time, CHUNK_ELEMENTS)
        mean_flow: MeanFlow = own.pooled
        held = own.held_out
        how = ("tracks' own, cross-fitted: mean of R_1 R_2, the random displacements about "
               "the mean flows of the two other thirds of the record without the particle's "
               f"own steps (cells of {c:.4g} m)")
    else:
        require_kind(field, "field", "diffusion(field=...)")
        mean = ensemble_mean(field) if "run" in field.dims else field

        def mean_flow(x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return mean_flow_at(mean, x, z)

        how = "given field (taken as independent of the tracks): mean of R_F^2"
    out = random_displacements(tracks, frames, mean_flow, held_out=held, n_boot=n_boot,
                               seed=seed, alpha_threshold=alpha_threshold,
                               chunk_elements=CHUNK_ELEMENTS, resample=resample)
    params = {"window": list(frames.window), "max_lag": int(frames.lags[-1]), "n_boot": n_boot,
              "seed": seed, "resample": resample}
    if field is None:
        params.update(cell=own.cell)
        out.attrs["granflow_held_out_gap_frames"] = own.gap
        frac = own.fallbacks / max(own.lookups, 1)
        out.attrs["granflow_held_out_fallback"] = frac
        if frac > MAX_FALLBACK:
            warnings.warn(
                f"diffusion(): the tracks are too sparse for their own mean flow: for "
                f"{100 * frac:.3g} % of the steps no cell near them holds data of another time "
                "block, so the mean flow there includes the particle itself and biases the MSD "
                f"low; pass an independent field=, a larger cell (now {own.cell:.3g} m) or "
                "more tracks", GranflowWarning, stacklevel=2)
    out.attrs["granflow_mean_flow"] = how
    wall = _time.perf_counter() - t_start
    out.attrs.update(_provenance(tracks, "tracks.diffusion", params, wall))
    return out


def peclet(
    diff: xr.Dataset,
    *,
    b: float | None = None,
    fallen_min: float | None = None,
    alpha_band: float = 0.1,
) -> xr.Dataset:
    """Peclet numbers and particle diffusion lengths in the diffusive regime.

    ``Pe_x = 2 V d lag / <dx^2>`` and ``Pe_z = 2 V d lag / <dz^2>``, averaged
    over the long-lag lags (distance fallen ``>= fallen_min``);
    ``b_p = d / Pe = <dx^2> / (2 V lag)`` (m; also in d as ``b_p_x_d``) and
    ``w = b_p / b`` when ``b`` is given. The regime is checked: the exponent
    of ``<dx^2>`` against lag over the lags used must lie within
    ``1 +- alpha_band``; outside, the motion is not diffusive there, the
    result is flagged as a bound and a :class:`~granflow.exceptions.GranflowWarning`
    says so (see ``granflow.analysis._peclet.peclet_numbers``).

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
    alpha_band : float
        Half-width of the band around 1 in which the exponent counts as
        diffusive (default 0.1).

    Returns
    -------
    xarray.Dataset
        Scalars ``Pe_x``, ``Pe_z``, ``b_p_x``, ``b_p_z`` (m), ``b_p_x_d``,
        ``b_p_z_d`` (d), optionally ``w_x``, ``w_z``, each with an ``*_err``
        standard uncertainty (the standard deviation of the same estimate
        over the bootstrap replicates; for a bound, combined with half the
        spread of the per-lag values); the regime check ``alpha_x``,
        ``alpha_z`` (exponent over the lags used) with ``*_err``,
        ``diffusive_x``, ``diffusive_z`` (1 within the band, else 0: then
        ``Pe_x`` carries ``attrs["bound"]``, ``"lower"`` when the exponent is
        below 1 (Pe still rising with lag) or ``"upper"``), and the per-lag
        values ``Pe_x_lag``, ``Pe_z_lag`` on the lags used.
    """
    if diff.attrs.get("granflow_kind") == "tracks":
        diff = diffusion(diff)
    return peclet_numbers(diff, b=b, fallen_min=fallen_min, alpha_band=alpha_band)
