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

This module is the public namespace ``granflow.tracks``; :func:`to_field`
and :func:`mean_flow_at` are defined in ``granflow.analysis._binning``, the
binning kernel, the interpolation and the held-out mean flows of
:func:`diffusion` in ``granflow.analysis._meanflow``, the lag sums, bootstrap
and crossovers in ``granflow.analysis.diffusion`` (its checks in
``granflow.analysis._frames``, the stationarity check in
``granflow.analysis._stationarity``), the Peclet numbers and the check of
the diffusive regime in ``granflow.analysis._peclet``. Heavy imports
(numba) happen on first use, so ``import granflow`` stays light.
"""

from __future__ import annotations

import time as _time
import warnings
from collections.abc import Sequence

import numpy as np
import xarray as xr

from granflow.analysis._binning import (  # noqa: F401 (MAX_GRID_CELLS, MIN_CELL_D: kept here)
    CHUNK_ELEMENTS,
    MAX_GRID_CELLS,
    MIN_CELL_D,
    check_cell,
    mean_flow_at,
    provenance_attrs,
    scene_of,
    to_field,
)
from granflow.analysis._meanflow import block_field, ensemble_mean
from granflow.analysis._peclet import peclet_numbers
from granflow.analysis.checks import require_kind
from granflow.analysis.diffusion import MeanFlow, check_tracks, random_displacements
from granflow.analysis.diffusion import crossover as _crossover  # noqa: F401 (tests use it)
from granflow.analysis.diffusion import local_exponent as _alpha  # noqa: F401 (tests use it)
from granflow.exceptions import GranflowWarning, ParameterError

__all__ = ["diffusion", "ensemble_mean", "mean_flow_at", "peclet", "to_field"]

#: Largest fraction of steps whose held-out mean flow may fall back to the pooled one.
MAX_FALLBACK = 0.10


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
    like the lag squared and biases the MSD high (Pe_z 5 % low for a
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
    steady part of the record (``tracks.isel(time=...)``). Limit: the check
    looks at one lag and at the MSD, not at the flow, and can miss a
    change. In the draining LAMMPS silo of
    ``tests/analysis/test_end_to_end_lammps.py`` (the ``dem`` backend's
    engine) the 4-20 d window, which the free surface crosses, is flagged
    at 8 errors, and a hand contrast with atoms held out instead of time
    blocks agrees (7 errors); but the same silo started from the backend's
    older lattice fill (``granflow_dem._fill.initial_fill``, seed 7), whose
    mean speed in that window is 12 % higher in the middle third of the
    record than in the outer ones (6 errors), stays within 2 errors while
    its ``<dx^2>`` at 40 frames is 23 % (4 errors) above that hand MSD.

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
    scene = scene_of(tracks)
    held = None
    if field is None:
        c = check_cell(cell, scene.grain_diameter)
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
    out.attrs.update(provenance_attrs(tracks, "tracks.diffusion", params, wall))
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
