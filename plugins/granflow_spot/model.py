"""The ``spot`` backend: the Spot Model of Bazant (2006) and Rycroft et al. (2006), in 2-D.

Free volume rises from the orifice in extended spots. A spot is born at a
uniformly random point of the orifice and steps ``dz_s`` up and ``dx_s``
sideways, ``dx_s ~ N(0, 2 b dz_s)`` (so ``b = Var(dx_s) / (2 dz_s)``, the
Kinematic Model's diffusion length), the step truncated so that the spot
centre keeps a buffer of one grain diameter from the walls. Each step moves
every grain within ``r_s`` of the step's midpoint by ``-w (dx_s, dz_s)`` as a
block; with ``relax = k > 0`` every ``k``-th step is followed by a
relaxation of the region the spot disturbed since the last one (grains within
``r_s + d + l/2`` of the midpoint of the spot's path since then, ``l`` its
length, movable): sweeps push overlapping pairs apart by ``alpha`` times the
overlap, half each when both are movable and all on the movable one against a
fixed grain, walls likewise, all displacements applied at once, and repeat
until no pair in the region overlaps by more than ``relax_tol`` (default 1 %)
of its contact distance (at most 400 sweeps; ``relax_tol = 0``: one sweep), or,
after 100 sweeps, until 20 sweeps cut the worst overlap by less than 10 % (a
region jammed between walls and the fixed grains around it; counted in
``spot_relax_stalls``). A leaving spot relaxes its last steps too, so no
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
packing, :func:`granflow.numerics.particles.particle_rate`; measured on the initial
packing for the warm-up, then again at the end of the warm-up below ``z_m``,
since under relaxation the packing compacts from its initial 0.80 to about
0.82 within about 1 s; both are reported,
``spot_initial_packing_fraction`` and ``spot_packing_fraction``). The
simulation clock is
driven by the measured grain flux: time advances by the grain flux each spot
carries (the summed downward displacement of the grains below a measurement
height ``z_m`` -- 4 d + r_s under the fill height -- divided by ``z_m``,
which averages the flux over all heights and is much less noisy than counting
exits) divided by ``J``. In steady state this equals the exit flux; the
exits counted while recording are reported as ``spot_flux_check`` (ideally
1; lower while the packing still compacts from its initial state, so use a
warm-up).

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
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import xarray as xr

import granflow
from granflow import Estimate, ModelBackend, ParameterError, ParameterSpec
from granflow.numerics import particles as gp
from granflow.numerics.packing import GEO_L2

if TYPE_CHECKING:
    from granflow import Scene

__all__ = ["SpotModel"]

_B_IN_D = 1.3
_RS_IN_D = 2.5
_DZS_IN_D = 0.1
_BUFFER_IN_D = 1.0
_MARGIN_IN_D = 10.0
_CELL_IN_D = 1.25
#: Measured cost on one core of the development machine (s), for :meth:`estimate`: whole
#: runs of the paper's silo (cell rows near z = 29 d), everything included: 3.56 us per move
#: with the default relaxation (every 10th move, until no overlap above 1 %; 1.4 sweeps and
#: one check per relaxation on average), so about 1.0 us per move and 26 us per relaxation.
#: One sweep per relaxation (relax_tol = 0) costs about a fifth of that (benchmark kernels:
#: 3.8 us per sweep of a relax=1 region; a relax=10 region is about 2.6 times larger).
_SECONDS_PER_MOVE = 1.0e-6
_SECONDS_PER_RELAX = 26e-6
_SECONDS_PER_SWEEP = 5e-6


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
                      description="each relaxation sweeps until no pair in its region "
                                  "overlaps by more than relax_tol times its contact "
                                  "distance (at most 400 sweeps); 0: exactly one sweep"),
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
            Each relaxation sweeps until a check finds no pair in its region
            overlapping by more than ``relax_tol`` times its contact distance (at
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
            about 0.80 to 0.82 within about 1 s of flow: use ``warmup >= 1`` when
            the clock must match the exit flux to better than about 3 %.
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
            lambda r: _simulate(K, scene, container, cfg, rngs[r], progress, r, window),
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
            "spot_seconds_per_spot": float(np.mean([g["tau"] for g in diags])),
            "spot_moves": float(np.sum([g["moves"] for g in diags])),
            "spot_relaxations": float(np.sum([g["relaxations"] for g in diags])),
            "spot_relax_stalls": float(np.sum([g["stalls"] for g in diags])),
            "spot_flux_check": float(np.mean([g["flux_check"] for g in diags])),
            "spot_max_overlap": float(np.max([g["max_overlap"] for g in diags])),
        })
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


def _lowest_column(
    px: np.ndarray, pz: np.ndarray, alive: np.ndarray, container: gp.Container, d: float,
    rng: np.random.Generator,
) -> float:
    """A drop point over the lowest column (``d`` wide) of the free surface (m)."""
    zmax = float(np.max(pz[alive])) if np.any(alive) else 0.0
    lo, hi = container.x_bounds(np.array(zmax), 0.5 * d)
    lo, hi = float(lo), float(hi)
    if hi <= lo:
        return 0.5 * (lo + hi)
    n_col = max(int((hi - lo) / d), 1)
    width = (hi - lo) / n_col
    near = alive & (pz > zmax - 30.0 * d)
    col = np.clip(((px[near] - lo) / width).astype(np.int64), 0, n_col - 1)
    surface = np.full(n_col, -np.inf)
    np.maximum.at(surface, col, pz[near])
    low = np.flatnonzero(surface <= surface.min() + 1e-9 * d)
    k = int(low[rng.integers(low.size)]) if low.size > 1 else int(low[0])
    return lo + (k + rng.random()) * width


def _reinsert(
    px: np.ndarray, pz: np.ndarray, alive: np.ndarray, container: gp.Container, d: float,
    rng: np.random.Generator, lid: float, rad: np.ndarray | None = None, r0: float = 0.0,
) -> tuple[float, float]:
    """Where a grain that left through the orifice is re-inserted: at rest under the lid.

    A grain is dropped over the lowest column of the free surface (columns ``d``
    wide; ties broken at random; the drop point uniform in the column) and comes
    to rest there by steepest descent (:func:`granflow.numerics.particles.deposit`). Filling
    the lowest column first keeps the surface level: the flow drains the centre
    far faster than the sides, and grains dropped at random ``x`` would let a
    crater grow down into the window (in the paper's silo filled to 44 d it
    reached z = 29 d after about 1.7 s). One that would come to rest above the lid
    ``H - d/2`` (outside the container) is dropped again elsewhere, up to 16 times,
    the lowest kept. If all of those rest above the lid (a rough surface of a narrow
    container, e.g. grains stacked against a wall up to the top), the whole surface
    is scanned (drops every d/4, the lowest kept). A grain is never placed outside
    the container: if no drop comes to rest under the lid, the container is full and
    a :class:`granflow.ConvergenceError` is raised.

    With ``rad`` (polydisperse grains) the grain, of radius ``r0``, is deposited with
    each pair's own contact distance (:func:`granflow.numerics.particles.deposit` with ``radii``);
    without, every grain is a disk of diameter ``d``.
    """
    if rad is None:
        def drop(x0: float | None = None) -> tuple[float, float]:
            return gp.deposit(px, pz, alive, container, d, rng, x0=x0)
    else:
        def drop(x0: float | None = None) -> tuple[float, float]:
            return gp.deposit(px, pz, alive, container, d, rng, x0=x0, radii=rad, radius=r0)
    x_new, z_new = drop(_lowest_column(px, pz, alive, container, d, rng))
    for _ in range(16):  # under the lid: drop again elsewhere, keep the lowest
        if z_new <= lid:
            return x_new, z_new
        x_try, z_try = drop()
        if z_try < z_new:
            x_new, z_new = x_try, z_try
    if z_new <= lid:
        return x_new, z_new
    # every random drop came to rest above the lid: scan the surface (deterministic,
    # so same seed, same result)
    zmax = float(np.max(pz[alive])) if np.any(alive) else 0.0
    lo, hi = container.x_bounds(np.array(zmax), 0.5 * d)
    lo, hi = float(lo), float(hi)
    n_drop = max(int(math.ceil((hi - lo) / (0.25 * d))), 1) + 1
    for x0 in np.linspace(lo, hi, n_drop):
        x_try, z_try = drop(float(x0))
        if z_try < z_new:
            x_new, z_new = x_try, z_try
            if z_new <= lid:
                break
    if z_new > lid:
        msg = (f"model 'spot': no room to re-insert a grain under the container top: the "
               f"packing reached the lid H - d/2 = {lid!r} m everywhere (lowest rest "
               f"{z_new!r} m); use a taller container or a lower window")
        raise granflow.ConvergenceError(msg)
    return x_new, z_new


def cell_lists(K, px: np.ndarray, pz: np.ndarray, alive: np.ndarray, geo: np.ndarray,
               d: float, top: float) -> tuple[np.ndarray, ...]:
    """The cell lists of the grains: ``(grid, head, nxt, prv, pcell)``.

    Square cells of side 1.25 d (>= the largest contact distance, 1.2 d at
    polydispersity 0.2, so a 3x3 block holds every contact; a little above d is
    also measurably faster for the spot queries), covering the container from
    below the floor to 12 d above the fill height ``top`` (m).
    """
    h = _CELL_IN_D * d
    L2 = geo[GEO_L2]
    ncx = int(math.ceil((2 * L2 + 2 * d) / h)) + 1
    ncz = int(math.ceil((top + 12 * d) / h)) + 1
    grid = np.array([-L2 - d, -d, h, ncx, ncz], dtype=np.float64)
    head = np.full(ncx * ncz, -1, dtype=np.int64)
    n = px.size
    nxt = np.full(n, -1, dtype=np.int64)
    prv = np.full(n, -1, dtype=np.int64)
    pcell = np.full(n, -1, dtype=np.int64)
    K.build_cells(px, pz, alive, grid, head, nxt, prv, pcell)
    return grid, head, nxt, prv, pcell


def _simulate(
    K: Any, scene: Scene, container: gp.Container, cfg: dict[str, Any],
    rng: np.random.Generator, progress: gp.Progress, part: int,
    window: tuple[float, float, float, float],
) -> tuple[gp.FrameRecorder, dict[str, float]]:
    """One run: pack, warm up, record the window. Returns the recording and diagnostics."""
    d = scene.grain_diameter
    top = cfg["top"]
    poly = cfg["polydispersity"]
    # a disordered start, deposited grain by grain (granflow.numerics.particles.random_packing):
    # a jittered lattice keeps its order (|psi_6| ~ 1) in the plug for seconds of flow
    lid = scene.geometry.height - 0.5 * d * (1.0 + poly)  # the largest grain stays inside
    px, pz, rad = gp.random_packing(container, d, top, rng, polydispersity=poly, lid=lid)
    n = px.size
    if n == 0:
        msg = (f"model 'spot': no grain of diameter d = {d!r} m fits in the container "
               f"(width L = {scene.geometry.width!r} m, filled to {top!r} m); the container "
               "must be wider and taller than a few grain diameters")
        raise ParameterError(msg)
    alive = np.ones(n, dtype=np.bool_)
    tid = np.arange(n, dtype=np.int64)
    next_id = n
    # diameter of every trajectory id (a re-inserted grain keeps its size, gets a new id)
    diam_of_id = [2.0 * rad]
    # polydisperse grains are re-inserted with each pair's own contact distance
    # (granflow.numerics.particles.deposit with radii)
    sized = rad if poly > 0.0 else None
    geo = container.array
    grid, head, nxt, prv, pcell = cell_lists(K, px, pz, alive, geo, d, top)
    exitq = np.zeros(n, dtype=np.int64)
    buf_idx = np.zeros(n, dtype=np.int64)
    buf_dx = np.zeros(n)
    buf_dz = np.zeros(n)
    mark = np.zeros(n, dtype=np.bool_)
    stats = np.zeros(7)
    phi = float(np.sum(np.pi * rad * rad)) / container.area(top)
    d_eff = 2.0 * math.sqrt(float(np.mean(rad * rad)))  # mean grain area pi d_eff^2 / 4
    J = gp.particle_rate(scene.flow_rate, phi, d_eff)
    z_meas = max(top - cfg["r_s"] - 4.0 * d, 0.5 * top)
    # The clock: t = (grain flux carried so far) / J, the grain flux measured as the
    # summed downward displacement of grains below z_meas divided by z_meas. J is
    # re-measured after the warm-up from the packing's area fraction then (below
    # z_meas), so that the bulk flux integral v dx is Q for the packing recorded.
    clock = {"t0": 0.0, "disp0": 0.0, "rate": J * z_meas}

    # downward grain displacement (m) that one spot's block moves carry below z_meas
    spot_disp = cfg["w"] * phi * cfg["r_s"] ** 2 / (0.25 * d * d) * z_meas
    jam = {"spots": 0.0, "disp": 0.0, "stalls": 0.0}

    def advance(t_target: float) -> None:
        nonlocal next_id
        target = clock["disp0"] + (t_target - clock["t0"]) * clock["rate"]
        while stats[2] < target:
            z_delete = float(np.max(pz[alive])) + cfg["r_s"]
            n_exit = K.run_spots(px, pz, rad, alive, grid, head, nxt, prv, pcell, geo, d, cfg["b"],
                                 cfg["w"], cfg["r_s"], cfg["dz_s"], cfg["buffer"], cfg["relax"],
                                 cfg["alpha"], cfg["relax_tol"], z_delete, z_meas, 256, target,
                                 rng, exitq, 0,
                                 stats, buf_idx, buf_dx, buf_dz, mark)
            if n_exit:
                for i in exitq[:n_exit]:
                    x_new, z_new = _reinsert(px, pz, alive, container, d, rng, lid,
                                             sized, float(rad[i]))
                    px[i] = x_new
                    pz[i] = z_new
                    alive[i] = True
                    tid[i] = next_id
                    next_id += 1
                diam_of_id.append(2.0 * rad[exitq[:n_exit]])
                K.build_cells(px, pz, alive, grid, head, nxt, prv, pcell)
            if stats[4] > 64 and stats[2] <= 0.0:
                msg = "model 'spot': no grain moved (is the orifice blocked?)"
                raise granflow.ConvergenceError(msg)
            # a jammed packing: relaxation gives back (nearly) all of the spots' block
            # moves, so the clock stops; block moves alone carry spot_disp per spot
            window_spots = stats[4] - jam["spots"]
            if window_spots >= 2048:
                if stats[2] - jam["disp"] < 0.02 * window_spots * spot_disp:
                    share = (stats[2] - jam["disp"]) / (window_spots * spot_disp)
                    msg = (f"model 'spot': the packing jams: over {window_spots:.0f} spots the "
                           f"grains moved {share:.1%}"
                           f" of what the block moves carry (relaxation gives it back: "
                           f"{stats[6] - jam['stalls']:.0f} relaxations stalled, relax_tol = "
                           f"{cfg['relax_tol']!r}); a container this narrow (L = "
                           f"{scene.geometry.width / d:.3g} d) needs relax_tol=0 or relax=0")
                    raise granflow.ConvergenceError(msg)
                jam.update(spots=stats[4], disp=stats[2], stalls=stats[6])

    t_warm = cfg["warmup"]
    t = 0.0
    while t < t_warm:
        t = min(t + 0.02, t_warm)
        advance(t)
        progress.update_part(part, t)
    phi_initial = phi
    if t_warm > 0.0:
        below = alive & (pz < z_meas)
        phi = float(np.sum(np.pi * rad[below] ** 2)) / container.area(z_meas)
        J = gp.particle_rate(scene.flow_rate, phi, d_eff)
        clock.update(t0=t_warm, disp0=clock["disp0"] + t_warm * clock["rate"], rate=J * z_meas)
    spots_warm = stats[4]
    # recording: only the grains inside the window, in chunks
    n_frames = cfg["n_frames"]
    rec = gp.FrameRecorder(window)
    exits_before = stats[3]
    for k in range(n_frames):
        advance(t_warm + k / cfg["frame_rate"])
        rec.add(px, pz, tid, alive)
        progress.update_part(part, t_warm + k / cfg["frame_rate"])
    t_rec = (n_frames - 1) / cfg["frame_rate"]
    spots_rec = stats[4] - spots_warm
    tau = t_rec / spots_rec if spots_rec > 0 else float("nan")
    exits = stats[3] - exits_before
    flux_check = exits / (J * t_rec) if t_rec > 0 else float("nan")
    over = float(K.max_overlap(px, pz, rad, alive, grid, head, nxt))
    diag = {"phi": phi, "phi_initial": phi_initial, "J": J, "tau": tau, "moves": stats[0],
            "relaxations": stats[1], "stalls": stats[6], "flux_check": flux_check,
            "max_overlap": max(over, 0.0) / d, "diameter": np.concatenate(diam_of_id)}
    return rec, diag
