"""The ``spot`` backend: the Spot Model of Bazant (2006) and Rycroft et al. (2006), in 2-D.

Free volume rises from the orifice in extended spots. A spot is born at a
uniformly random point of the orifice and steps ``dz_s`` up and ``dx_s``
sideways, ``dx_s ~ N(0, 2 b dz_s)`` (so ``b = Var(dx_s) / (2 dz_s)``, the
Kinematic Model's diffusion length), the step truncated so that the spot
centre keeps a buffer of one grain diameter from the walls (below that
height it may be anywhere over the orifice, corners included: the
Kinematic Model's source is the whole orifice). Each step moves
every grain within ``r_s`` of the step's midpoint by ``-w (dx_s, dz_s)`` as a
block; with ``relax = k > 0`` every ``k``-th step is followed by a
relaxation of the region the spot disturbed since the last one (grains within
``r_s + d + l/2`` of the midpoint of the spot's path since then, ``l`` its
length, movable): a sweep pushes overlapping pairs apart by ``alpha`` times the
overlap, half each when both are movable and all on the movable one against a
fixed grain, walls likewise, all displacements applied at once; then, until
no pair in the region overlaps by more than ``relax_tol`` (default 1 %) of its
contact distance, repair sweeps in which only the pairs above ``relax_tol``
push (at most 400 sweeps; ``relax_tol = 0``: one sweep), or, after 100
sweeps, until 20 sweeps cut the worst overlap by less than 10 % (a region
squeezed by the fixed grains around it; counted in ``spot_relax_stalls``:
0.011 % of the relaxations in the paper's silo). A leaving spot relaxes its last steps too, so no
recorded frame of an unjammed flow holds a larger overlap. A packing that jams
(relaxation gives back nearly all of the block moves, as in a silo 3 d wide)
raises a ConvergenceError rather than running on. Walls are hard: no move
takes a grain centre closer than its radius to a wall. A spot is deleted when
its centre is ``r_s`` above the highest grain.

The initial packing is random (:func:`granflow.numerics.particles.random_packing`:
grains deposited one by one, as a silo is filled; area fraction about 0.80,
bond order ``|psi_6|`` about 0.55). A jittered triangular lattice, used
before, stayed crystalline in the plug for seconds of flow, so short
warm-ups measured its break-up. Relaxation compacts the random start to
about 0.82 within about 1 s of flow, then the packing is steady.

Grains are polydisperse by default: ``polydispersity = p`` draws each diameter
uniformly in ``d (1 +- p)``, default ``p = 0.2`` (``p = 0``: all of diameter
``d``). Monodisperse 2-D disks crystallise under relaxation (PHYSICS.md's DEM
uses 0.9-1.1 d for the same reason). Re-inserted grains are deposited with
each pair's own contact distance (:func:`granflow.numerics.particles.deposit` with
``radii``; depositing them as if all were of the largest size left gaps, so
the free surface climbed and reached the lid of a 75 d silo). Every dataset
holds each grain's ``diameter`` (m) along ``(run?, particle)``: judge an
overlap against the pair's mean diameter.

Measured with the defaults (see ``tests/particles/test_spot.py``). Mean flow
at z = 20 d in a 30 d silo against the Kinematic Model with the same ``b``
(relative L2, runs of 1.5 s): two runs 0.066, 0.067, 0.062 (seeds 2005, 1,
2), three runs 0.066; block moves alone (``relax=0``, ``p = 0``) 0.049;
relaxed monodisperse disks 0.129 (flatter: they crystallise in the fast
centre, where relaxation gives back more of each block move). Stronger
relaxation flattens the profile. Particle diffusion ``b_p / (w b)``
(:func:`granflow.tracks.diffusion` and :func:`~granflow.tracks.peclet` in the
plug of a 20 d silo, 3-7 d of fall, the Kinematic Model's mean flow removed):
0.702, per-run standard deviation 0.101 (12 runs); about 0.52 over one frame,
rising to its plateau after about 3 d of fall. With the former lattice start
and one sweep per relaxation, ``p = 0.1`` gave 0.37 and ``p = 0`` 0.53 in a
shorter protocol that measured the lattice's break-up (not re-measured since).

Near the orifice the field is not the Kinematic Model's with the same ``b``
(the paper's silo, W = 5.3 d, runs of 0.1 s warm-up + 0.7 s, 2026-12-21): a
spot centre is held over the opening until it is one wall buffer up, so it
diffuses freely only from z = 0.9 d, and a spot moves every grain within
``r_s`` (adding a disk's ``r_s^2/4`` to the profile's variance); block moves
alone (``relax=0``, 8 runs) give a fitted b of 1.274 +- 0.007 d at 9.1 d and
1.308 +- 0.006 d at 29.1 d, and 1.307 +- 0.006 d from the slope of ``<x^2>_v``
(z <= 30 d), as that geometry predicts (1.28, 1.29, 1.30 d:
``granflow.workflows.study.summary.block_b``). The default relaxation widens
the field, the more the higher: 1.32, 1.39 and 1.42 d (5 runs, standard
deviations 0.03, 0.03, 0.013 d). It gives back a share of each block move that
grows with the packing's resistance (single straight spots: 25 % at 3-8 d,
40 % at 8-20 d, 66 % at 20-40 d above the orifice).

Spots are simulated one after the other (their transit through the packing
is instantaneous on the 8 ms frame scale). Independent runs can be simulated
on ``workers`` threads; the result does not depend on ``workers``. Only the
grains inside the scene's window are recorded, frame by frame, in fixed-size
chunks (:class:`granflow.numerics.particles.FrameRecorder`), so memory grows with the
tracks returned, not with the container. Grains leaving through the
orifice are re-inserted over the lowest column of the free surface by
steepest-descent deposition (:func:`granflow.numerics.particles.deposit`), which keeps
the surface level, so the flow is steady.

Time: the scene's bulk flux ``Q`` means a grain flux
``J = Q phi / (pi d^2/4)`` (``phi`` the area fraction of the simulated
packing, :func:`granflow.numerics.particles.particle_rate`). The simulation
clock is driven by the measured grain flux through the band ``0 <= z <= z_c``
above the orifice (``z_c = 20 d``, less in a shallower fill): time advances by
the summed downward displacement of the grains in the band (block moves and
relaxation) divided by ``z_c`` and by ``J``, with ``phi`` the bulk packing
fraction below ``z_m`` (4 d + r_s under the fill height; wall layers left out:
the plug's, whose ``integral v dx`` is the bulk flux), re-measured at every
frame (and every 0.02 s of warm-up) as the packing compacts
(``spot_initial_packing_fraction`` at the start, ``spot_packing_fraction`` the
record's mean). So the discharge through
the orifice is ``Q`` over any record: the exits counted while recording
(``spot_flux_check``) are ``J t`` within their Poisson noise, also while the
packing still compacts. The band's displacement is far less noisy than
counting exits. Until 2026-12-21 the band was the whole column below
``4 d + r_s`` under the fill height: while the random start compacts
(0.80 -> 0.82, about 15 d of plug fall) a column carries more flux the higher
it is, by its compaction, so that clock let the discharge lag ``Q``
(measured: by 8 % over the first 0.6 s of a 70 d column with W = 4 d of
L = 67 d, by 5-12 % over 0.8 s of the paper's 180 d column; the study's 0.7 s
records read Q/Q_imposed = 0.91-0.94). The compaction remains: before the plug
has fallen about 15 d (``spot_steady_state``), the flux ``integral v dx`` of
the rows above the converging flow exceeds ``Q`` (in the paper's silo after
0.1 s of warm-up it rises from 0.97-1.01 of ``Q`` below 50 d to 1.18 at
116-167 d), while the rows of the converging flow carry ``Q``.

Bookkeeping (issue #20): the packing fraction that sets ``J`` is the flowing
bulk's, the 1.5 d wall layers left out (``spot_packing_fraction``; with the
whole container's, ``integral v dx`` was 0.97-0.98 of ``Q``, then 0.984-0.990 at
10 d and 20 d in a 30 d silo, with the former whole-column clock; with this clock
0.992 and 0.996, seed 2005; with the repair sweeps of the 1 % relaxation
0.993, 0.995, and 0.988, 0.990 with seed 1).
``spot_relaxation_giveback`` is the share of the block moves' downward
displacement in the clock's band that relaxation gives back (0.16 with the
defaults in a 30 d silo after 0.1 s + 1.5 s; 0.15 in the paper's silo after 0.5
s + 1.5 s, where the packing has compacted); :meth:`SpotModel.estimate` counts
it. ``spot_exits`` and ``spot_reinserted`` count the grains that left during the
recording and their re-insertions; ``spot_relaxations`` counts relaxations,
``spot_sweeps`` their sweeps and ``spot_checks`` the relaxations that ended at a
passing check (one each; a relaxation with repair sweeps makes two checks, and
failed checks are not counted); ``spot_seconds_per_spot`` is the simulated time
per spot (s). ``spot_steady_state`` is 1 once the warm-up has let the plug fall
``15 d`` (``spot_warmup_fall``, in d; measured: a 20 d silo after 1 s of
warm-up, a 16.7 d fall, has a flux check of 0.993, after 0.05 s 0.95), else 0
with a :class:`granflow.GranflowWarning`: the default warm-up (0.02 s) is too
short for that in the scenes of the tests.

Defaults are the 2-D values of PHYSICS.md: ``b = 1.3 d``, ``w = 0.0024``,
``r_s = 2.5 d`` (spot diameter 5 d), ``dz_s = 0.1 d``; ``None`` means "that
many grain diameters of the scene". The container is filled only up to
``10 d + r_s`` above the window top (the free surface, where grains are
re-inserted, stays out of the window), and at most to ``H - 5 d``; a grain
that would come to rest above the lid ``H - d/2`` is dropped again elsewhere
(up to 16 times at random, then across the whole surface every d/4, the lowest
kept); a grain is never re-inserted outside the container.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import xarray as xr

import granflow
from granflow import Estimate, GranflowWarning, ModelBackend, ParameterError, ParameterSpec
from granflow.numerics import particles as gp
from granflow_spot._simulate import STEADY_FALL_IN_D, simulate

if TYPE_CHECKING:
    from granflow import Scene

__all__ = ["SpotModel"]

_B_IN_D = 1.3
_RS_IN_D = 2.5
_DZS_IN_D = 0.1
_BUFFER_IN_D = 1.0
_MARGIN_IN_D = 10.0
#: Measured cost on one core of the development machine (s), for :meth:`estimate`: whole
#: runs of the paper's silo (cell rows near z = 29 d; ``benchmarks/particles.py
#: --experiment-only --one-sweep-too``, 2026-12-21, idle), everything included: 2.73 us per
#: move with the default relaxation (every 10th move, until no overlap above 1 %: one sweep,
#: a check, and repair sweeps where it fails), 1.97 us with one sweep per relaxation
#: (relax_tol = 0); so about 1.0 us per move, 17 us per relaxation and 10 us per sweep.
_SECONDS_PER_MOVE = 1.0e-6
_SECONDS_PER_RELAX = 17e-6
_SECONDS_PER_SWEEP = 10e-6
#: Share of the block moves' downward displacement that relaxation gives back
#: (``spot_relaxation_giveback``), measured with relax=10 in a 30 d silo (80 d tall, window
#: to 25 d, 0.1 s warm-up), 2 runs of 1.5 s, 2026-12-21: 0.162, 0.158 (seeds 2005, 1) with
#: relax_tol=0.01, 0.162, 0.167 with relax_tol=0.
_GIVEBACK = 0.16
_GIVEBACK_ONE_SWEEP = 0.16


class SpotModel(ModelBackend):
    """Spot Model: grains move as blocks when free-volume spots pass (tracks)."""

    name: ClassVar[str] = "spot"
    description: ClassVar[str] = (
        "Spot Model (Bazant 2006): diffusing free-volume spots move blocks of grains, "
        "optional relaxation; 2-D particle tracks"
    )
    observables: ClassVar[frozenset[str]] = frozenset({"tracks", "diffusion"})
    geometries: ClassVar[frozenset[str]] = frozenset({"silo", "hopper"})
    requires: ClassVar[tuple[str, ...]] = ("numba",)
    install_hint: ClassVar[str] = "pip install numba"
    stochastic: ClassVar[bool] = True
    parameters: ClassVar[tuple[ParameterSpec, ...]] = (
        ParameterSpec(name="b", units="m", default=None, positive=True,
                      description=f"spot diffusion length Var(dx_s)/(2 dz_s); default "
                                  f"{_B_IN_D} d"),
        ParameterSpec(name="w", units="1", default=0.0024, positive=True, bounds=(None, 1.0),
                      description="grain displacement / spot displacement (2-D value 0.0024)"),
        ParameterSpec(name="r_s", units="m", default=None, positive=True,
                      description=f"spot radius, >= d/2; default {_RS_IN_D} d"),
        ParameterSpec(name="dz_s", units="m", default=None, positive=True,
                      description=f"vertical spot step, <= r_s; default {_DZS_IN_D} d"),
        ParameterSpec(name="relax", type=int, units="1", default=10, bounds=(0, None),
                      description="relaxation after every relax-th spot step and when a spot "
                                  "leaves (0: none, block moves only)"),
        ParameterSpec(name="alpha", units="1", default=0.8, positive=True, bounds=(None, 1.0),
                      description="fraction of each overlap removed by a relaxation sweep"),
        ParameterSpec(name="relax_tol", units="1", default=0.01, bounds=(0.0, 1.0),
                      description="each relaxation sweeps once, then repairs until no "
                                  "pair in its region overlaps by more than relax_tol "
                                  "times its contact distance (at most 400 sweeps); 0: "
                                  "exactly one sweep"),
        ParameterSpec(name="polydispersity", units="1", default=0.2, bounds=(0.0, 0.2),
                      description="grain diameters uniform in d (1 +- polydispersity); 0: all "
                                  "d. Default 0.2: monodisperse 2-D disks crystallise under "
                                  "relaxation (PHYSICS.md's DEM uses 0.9-1.1 d for the same "
                                  "reason); 0.2 is the measured default (see the backend "
                                  "docstring)"),
        *gp.recording_parameters(duration=0.1, warmup=0.02),
        gp.workers_parameter(),
    )

    # -- parameters ----------------------------------------------------------
    def _config(self, scene: Scene, params: dict[str, Any]) -> dict[str, Any]:
        d = scene.grain_diameter
        cfg = dict(params)
        cfg["b"] = _B_IN_D * d if params["b"] is None else float(params["b"])
        cfg["r_s"] = _RS_IN_D * d if params["r_s"] is None else float(params["r_s"])
        cfg["dz_s"] = _DZS_IN_D * d if params["dz_s"] is None else float(params["dz_s"])
        if cfg["r_s"] < 0.5 * d:
            msg = (f"parameter 'r_s' of model 'spot' must be >= d/2 = {0.5 * d!r} m "
                   f"(a spot at least one grain wide), got {cfg['r_s']!r}")
            raise ParameterError(msg)
        if cfg["dz_s"] > cfg["r_s"]:
            msg = (f"parameter 'dz_s' of model 'spot' must be <= r_s = {cfg['r_s']!r} m "
                   f"(a step within the spot), got {cfg['dz_s']!r}")
            raise ParameterError(msg)
        if cfg["b"] > 1000.0 * d:
            msg = (f"parameter 'b' of model 'spot' must be <= 1000 d = {1000 * d!r} m, "
                   f"got {cfg['b']!r}")
            raise ParameterError(msg)
        gp.check_run_params("spot", frame_rate=cfg["frame_rate"], duration=cfg["duration"],
                            warmup=cfg["warmup"], runs=cfg["runs"], seed=cfg["seed"])
        cfg["buffer"] = _BUFFER_IN_D * d
        width = scene.geometry.width
        if width <= 2.0 * cfg["buffer"]:
            # spot centres keep the wall buffer from both side walls: a container no wider
            # than two buffers leaves no room for a spot (and holds at most one grain column)
            msg = (f"model 'spot': the container is too narrow for a spot: its width "
                   f"L = {width!r} m must be > 2 * wall buffer = {_BUFFER_IN_D * 2:g} d = "
                   f"{2.0 * cfg['buffer']!r} m (a spot centre keeps {_BUFFER_IN_D:g} d from "
                   f"each side wall)")
            raise ParameterError(msg)
        # leave 5 d of headroom under the container top for the rough free surface
        # (with 2 d, block moves alone kept the surface at the lid of a 75 d silo filled
        # to its top, and re-insertion failed within 3 s)
        H = scene.geometry.height
        top = gp.fill_height(scene, _MARGIN_IN_D * d + cfg["r_s"])
        cfg["top"] = top if top <= H - 5.0 * d else max(H - 5.0 * d, 0.5 * H)
        cfg["n_frames"] = gp.frame_count(cfg["duration"], cfg["frame_rate"])
        return cfg

    # -- the backend contract ---------------------------------------------------
    def solve(
        self, scene: Scene, /, *, b: float | None = None, w: float = 0.0024,
        r_s: float | None = None, dz_s: float | None = None, relax: int = 10,
        alpha: float = 0.8, relax_tol: float = 0.01, polydispersity: float = 0.2,
        frame_rate: float = 125.0,
        duration: float = 0.1, warmup: float = 0.02, runs: int = 1, seed: int | None = None,
        workers: int = 1,
    ) -> xr.Dataset:
        """Simulate the Spot Model in ``scene``'s container; return tracks in its window.

        Parameters
        ----------
        scene : Scene
            Container, grain diameter ``d`` (m), bulk flow rate ``Q`` (m^2 s-1), window.
        b : float, optional
            Spot diffusion length (m); default ``1.3 d``.
        w : float
            Grain displacement per unit spot displacement (1); default 0.0024.
        r_s : float, optional
            Spot radius (m), ``>= d/2``; default ``2.5 d``.
        dz_s : float, optional
            Vertical spot step (m), ``<= r_s``; default ``0.1 d``.
        relax : int
            Relaxation after every ``relax``-th step (and when a spot leaves).
            Default 10; 0 for block moves only (the simple spot model, whose
            grains overlap freely).
        alpha : float
            Fraction of an overlap removed per sweep, in ``(0, 1]``; default 0.8.
        relax_tol : float
            Each relaxation sweeps once and then, until a check finds no pair in
            its region overlapping by more than ``relax_tol`` times its contact
            distance, makes repair sweeps in which only such pairs push (at
            most 400 sweeps); default 0.01, so recorded frames hold no overlap above
            1 %; 0 for exactly one sweep (overlaps then reach about 1.5 % with
            ``relax=10``).
        polydispersity : float
            Diameters uniform in ``d (1 +- polydispersity)``, in ``[0, 0.2]``;
            default 0.2. Monodisperse disks (0) crystallise under relaxation and
            flatten the mean flow (PHYSICS.md's DEM uses 0.9-1.1 d for the same
            reason; module docstring).
        frame_rate : float
            Frames per second (s-1); default 125 (the paper's camera).
        duration : float
            Recorded physical time (s) after the warm-up; the default 0.1 s keeps a
            default run of the paper's silo to seconds (with its camera window,
            filled to 179 d, a run costs about 30 s of CPU time per simulated
            second; a window of the cell rows near z = 29 d, filled to 44 d, about
            8 s; see ``benchmarks/particles.py``).
        warmup : float
            Physical time (s) simulated before the first frame (default 0.02 s).
            With relaxation the random start compacts from an area fraction of
            about 0.80 to 0.82 over about 15 d of plug fall; the discharge is
            ``Q`` throughout (the clock follows the flux above the orifice), but
            until then the rows above the converging flow carry more
            (``spot_steady_state``).
        runs : int
            Independent runs along the ``run`` dimension (present when ``runs > 1``).
        seed : int, optional
            Seed of ``numpy.random.SeedSequence``; same seed, same result, bit for bit.
        workers : int
            Threads simulating the runs in parallel (default 1); the result does not
            depend on it.

        Returns
        -------
        xarray.Dataset
            Tracks (``x``, ``z`` in m; NaN outside the window) on dims
            ``(run?, particle, time)``; ``time`` counts from the first frame (s);
            ``diameter`` (m) of each grain on ``(run?, particle)`` (NaN for an
            identifier a run never had).
            Attributes: ``granflow_method``, ``granflow_error_estimate``
            (:func:`granflow.numerics.particles.velocity_error_estimate`), ``granflow_seed``
            and the resolved ``spot_*`` parameters and diagnostics.
        """
        params = self.check_params({
            "b": b, "w": w, "r_s": r_s, "dz_s": dz_s, "relax": relax, "alpha": alpha,
            "relax_tol": relax_tol, "polydispersity": polydispersity, "frame_rate": frame_rate,
            "duration": duration,
            "warmup": warmup, "runs": runs,
            "seed": seed, "workers": workers,
        })
        cfg = self._config(scene, params)
        from granflow_spot import _kernels as K  # noqa: N812 - lazy numba import

        container = gp.Container.from_scene(scene)
        used_seed, rngs = gp.spawn_generators(cfg["seed"], cfg["runs"])
        progress = gp.Progress("spot", cfg["runs"] * (cfg["warmup"] + cfg["duration"]),
                               unit="s simulated")
        t0 = time.perf_counter()
        window = scene.window_or_container
        results = gp.run_parallel(
            lambda r: simulate(K, scene, container, cfg, rngs[r], progress, r, window),
            cfg["runs"], cfg["workers"])
        progress.close()
        diags = [res[1] for res in results]
        x, z, ids = gp.assemble_recorded([res[0] for res in results], cfg["n_frames"])
        if ids.size == 0:
            msg = (f"model 'spot': no grain entered the window {window!r} (m) in any frame; "
                   f"the window must overlap the packing (filled to {cfg['top']!r} m, width "
                   f"L = {scene.geometry.width!r} m)")
            raise ParameterError(msg)
        times = np.arange(cfg["n_frames"]) / cfg["frame_rate"]
        if cfg["runs"] == 1:
            ds = granflow.tracks_dataset(x[0], z[0], times, particle=ids, scene=scene)
        else:
            ds = granflow.tracks_dataset(x, z, times, particle=ids, run=np.arange(cfg["runs"]),
                                         scene=scene)
        # grain diameters along (run?, particle): NaN for an id that run never had
        diam = np.full((cfg["runs"], ids.size), np.nan)
        for r, g in enumerate(diags):
            known = ids < g["diameter"].size
            diam[r, known] = g["diameter"][ids[known]]
        diam_dims = ("particle",) if cfg["runs"] == 1 else ("run", "particle")
        ds["diameter"] = xr.DataArray(
            diam[0] if cfg["runs"] == 1 else diam, dims=diam_dims,
            attrs={"units": "m", "long_name": "grain diameter"})
        d = scene.grain_diameter
        error = gp.velocity_error_estimate(x, z, window, d)
        method = (f"spot, relaxation every {cfg['relax']} steps" if cfg["relax"] > 0
                  else "spot, block moves only (no relaxation)")
        ds.attrs.update({
            "granflow_method": method,
            "granflow_error_estimate": error,
            "granflow_seed": used_seed,
            "granflow_compute_s": time.perf_counter() - t0,
            "spot_b": cfg["b"], "spot_w": cfg["w"], "spot_r_s": cfg["r_s"],
            "spot_dz_s": cfg["dz_s"], "spot_relax": cfg["relax"], "spot_alpha": cfg["alpha"],
            "spot_relax_tol": cfg["relax_tol"],
            "spot_polydispersity": cfg["polydispersity"],
            "spot_wall_buffer": cfg["buffer"],
            "spot_fill_height": cfg["top"],
            "spot_packing_fraction": float(np.mean([g["phi"] for g in diags])),
            "spot_initial_packing_fraction": float(np.mean([g["phi_initial"] for g in diags])),
            "spot_grain_rate": float(np.mean([g["J"] for g in diags])),
            "spot_seconds_per_spot": float(np.mean([g["seconds_per_spot"] for g in diags])),
            "spot_moves": float(np.sum([g["moves"] for g in diags])),
            "spot_relaxations": float(np.sum([g["relaxations"] for g in diags])),
            "spot_sweeps": float(np.sum([g["sweeps"] for g in diags])),
            "spot_checks": float(np.sum([g["checks"] for g in diags])),
            "spot_relax_stalls": float(np.sum([g["stalls"] for g in diags])),
            "spot_relaxation_giveback": float(np.mean([g["giveback"] for g in diags])),
            "spot_exits": float(np.sum([g["exits"] for g in diags])),
            "spot_reinserted": float(np.sum([g["reinserted"] for g in diags])),
            "spot_flux_check": float(np.mean([g["flux_check"] for g in diags])),
            "spot_max_overlap": float(np.max([g["max_overlap"] for g in diags])),
            "spot_warmup_fall": float(diags[0]["warmup_fall"]),
            "spot_steady_state": int(diags[0]["warmup_fall"] >= STEADY_FALL_IN_D),
        })
        if not ds.attrs["spot_steady_state"]:
            warnings.warn(
                f"model 'spot': the warm-up ({cfg['warmup']!r} s) lets the plug fall "
                f"{diags[0]['warmup_fall']:.3g} d, less than the {STEADY_FALL_IN_D:g} d after "
                "which the packing has compacted from its random start and the flow is steady "
                "(spot_steady_state = 0); use warmup >= "
                f"{STEADY_FALL_IN_D * d * scene.geometry.width / scene.flow_rate:.3g} s",
                GranflowWarning, stacklevel=2)
        return ds

    def estimate(self, scene: Scene, /, **params: Any) -> Estimate:
        """Predicted wall time (s) from the measured kernel cost, and the statistical error."""
        full = self.check_params(params)
        cfg = self._config(scene, full)
        d = scene.grain_diameter
        container = gp.Container.from_scene(scene)
        phi = gp.PACKING_FRACTION
        J = gp.particle_rate(scene.flow_rate, phi, d)
        per_spot = cfg["w"] * math.pi * cfg["r_s"] ** 2 * phi / (0.25 * math.pi * d * d)
        # relaxation gives back part of the block moves, so more spots carry the flux
        if cfg["relax"] > 0:
            per_spot *= 1.0 - (_GIVEBACK if cfg["relax_tol"] > 0 else _GIVEBACK_ONE_SWEEP)
        spots = J / per_spot * (cfg["warmup"] + cfg["duration"]) * cfg["runs"]
        steps = spots * (cfg["top"] + cfg["r_s"]) / cfg["dz_s"]
        relax_per = 0.0 if cfg["relax"] == 0 else 1.0 / cfg["relax"]
        per_relax = _SECONDS_PER_RELAX if cfg["relax_tol"] > 0 else _SECONDS_PER_SWEEP
        seconds = steps * (_SECONDS_PER_MOVE + relax_per * per_relax) + 0.05
        seconds /= min(cfg["workers"], cfg["runs"])
        x0, x1, z0, z1 = scene.window_or_container
        cells = max((x1 - x0) * (z1 - z0) / (1.6 * d) ** 2, 1.0)
        n_in = phi * container.area(min(z1, cfg["top"])) / (0.25 * math.pi * d * d)
        samples = n_in * (cfg["n_frames"] - 1) * cfg["runs"] / cells
        error = 1.0 / math.sqrt(max(samples, 1e-300))
        return Estimate(seconds=seconds, error=error, method="spot",
                        reason=f"{steps:.3g} spot steps; 1/sqrt(samples per 1.6 d cell)")
