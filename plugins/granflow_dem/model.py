"""The ``dem`` backend: discrete-element simulation of a 2-D silo or hopper through LAMMPS.

Physics (PHYSICS.md, "Discrete-element simulation"; Silbert et al. 2001):
disks of mean diameter ``d``, diameters uniform in ``[(1 - p) d, (1 + p) d]``
(``p = polydispersity``, default 0.1, against crystallisation), mass
proportional to area (``m = (d_i/d)^2 m``); Hookean normal and tangential
springs with tangential history (``pair_style gran/hooke/history``) with
``k_n = 2e5 m g / d``, ``k_t = 2/7 k_n``, ``gamma_n = 50 / tau``,
``gamma_t = gamma_n / 2``, Coulomb friction 0.5 between grains and against
walls; time step ``dt = 1e-4 tau`` with ``tau = sqrt(d / g)``. Walls are
frictional LAMMPS granular walls: the vertical side walls ``fix wall/gran``,
the bottom plate (1 d thick, with the slit orifice) and the hopper's funnel
wedges ``fix wall/gran/region``. Every parameter is a :class:`granflow.ParameterSpec`.

Units: internally LAMMPS ``units lj`` with ``d = m = g = 1``; results are
converted to SI with the scene's ``d`` and ``g = 9.81 m s-2`` (so one reduced
time unit is ``tau = sqrt(d / g)`` seconds). The granflow height ``z`` is the
LAMMPS ``y`` axis.

Protocol of one run: a dilute random lattice of grains (reproducible from the
seed) fills the container so that, once settled, the pile reaches the fill
height (the window top plus 10 d, at most ``H - 4 d``); it falls and settles
with the orifice closed (until the mean kinetic energy per grain is below
``1e-5 m g d``, at most ``settle`` seconds); grains still above the fill
height (a pile jammed looser than assumed) are removed (``dem_trimmed``); the
orifice opens; every
``0.1 tau`` a grain that has fallen ``1.5 d`` below the orifice plane is
re-inserted at rest on top of the pile by steepest-descent deposition
(:func:`granflow.particles.deposit` with the largest diameter as the
contact distance, hence without overlap), keeping the flow steady; after
``warmup`` seconds, ``duration`` seconds are recorded at ``frame_rate``.
A re-inserted grain starts a new trajectory. Only trajectories seen in the
scene's window are returned (:func:`granflow.particles.assemble_tracks`).

Measured discharge (result attributes, each with a ``_err`` standard error
from block averages: the recording is cut into 8 blocks per run and the
spread of the block means gives the error): ``dem_number_flux`` (grains per
second leaving through the orifice, s-1), ``dem_area_flux`` (grain area per
second, m2 s-1), ``dem_packing_fraction`` (area fraction in the bulk, the
middle of the pile away from walls and orifice) and ``dem_flow_rate``, the
bulk flux ``Q = area flux / packing fraction`` (m2 s-1, PHYSICS.md). The
scene's ``flow_rate`` is *not* used: in a DEM the flow rate is a result.

Engines: by default the ``lammps`` Python module (``pip install
granflow[dem]``, one process). With ``executable="/path/to/lmp"`` the same
simulation runs as a generated input script in an external LAMMPS (built with
the GRANULAR package), under ``mpirun -np <mpi_ranks>`` when ``mpi_ranks > 1``;
there LAMMPS itself re-inserts leaving grains (``create_atoms random ...
overlap``, at random in a band above the pile) and writes dump files that are
read back. granflow runs, in a temporary folder::

    mpirun -np <mpi_ranks> <executable> -in dem.in -log dem.log -screen none -nocite

(``mpiexec`` when there is no ``mpirun`` on PATH; the executable alone when
``mpi_ranks == 1``). On a cluster, call ``solve`` from a batch job that
allocates the ranks, e.g. with Slurm::

    #!/bin/bash
    #SBATCH --ntasks=64
    module load lammps          # any LAMMPS built with the GRANULAR package
    python my_study.py          # granflow.solve(scene, model="dem",
                                #                executable="lmp", mpi_ranks=64)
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

if TYPE_CHECKING:
    from granflow import Scene

__all__ = ["G", "DemModel"]

#: Gravitational acceleration used to convert reduced units to SI (m s-2).
G = 9.81
#: Settled packing fraction assumed to size the initial fill (2-D polydisperse disks).
_PHI_SETTLED = 0.83
#: Area fraction of the initial lattice of largest-size disks.
_PHI_LATTICE = 0.80
#: Fill margin above the window top (d), and headroom under the container top (d).
_MARGIN_IN_D = 10.0
_HEADROOM_IN_D = 4.0
#: Settling stops once the mean kinetic energy per grain is below this (m g d).
_KE_SETTLED = 1e-5
#: Default longest settling time (tau).
_SETTLE_TAU = 40.0
#: Re-insertion check interval (tau).
_CHUNK_TAU = 0.1
#: Blocks per run for the block-average errors.
BLOCKS = 8
#: Measured cost of the Python-module engine on one core of the development
#: machine (s per particle-step), for :meth:`DemModel.estimate`.
_SECONDS_PER_PARTICLE_STEP = 1.0e-7


def _tau(d: float) -> float:
    return math.sqrt(d / G)


class DemModel(ModelBackend):
    """Discrete-element simulation of 2-D disks (LAMMPS, Hookean contacts with history)."""

    name: ClassVar[str] = "dem"
    description: ClassVar[str] = (
        "discrete-element simulation of 2-D frictional disks through LAMMPS "
        "(gran/hooke/history); measures the flow rate; particle tracks"
    )
    observables: ClassVar[frozenset[str]] = frozenset({"tracks", "diffusion"})
    geometries: ClassVar[frozenset[str]] = frozenset({"silo", "hopper"})
    requires: ClassVar[tuple[str, ...]] = ("lammps",)
    install_hint: ClassVar[str] = "pip install granflow[dem]"
    stochastic: ClassVar[bool] = True
    parameters: ClassVar[tuple[ParameterSpec, ...]] = (
        ParameterSpec(name="polydispersity", units="1", default=0.1, bounds=(0.0, 0.5),
                      description="diameters uniform in [(1-p) d, (1+p) d]"),
        ParameterSpec(name="k_n", units="1", default=2e5, positive=True, bounds=(None, 1e9),
                      description="normal spring constant, in m g / d"),
        ParameterSpec(name="k_t", units="1", default=None, bounds=(0.0, 1e9),
                      description="tangential spring constant, in m g / d; default 2/7 k_n"),
        ParameterSpec(name="gamma_n", units="1", default=50.0, bounds=(0.0, 1e6),
                      description="normal damping rate, in 1 / tau"),
        ParameterSpec(name="gamma_t", units="1", default=None, bounds=(0.0, 1e6),
                      description="tangential damping rate, in 1 / tau; default gamma_n / 2"),
        ParameterSpec(name="friction", units="1", default=0.5, bounds=(0.0, 10.0),
                      description="Coulomb friction coefficient between grains"),
        ParameterSpec(name="wall_friction", units="1", default=0.5, bounds=(0.0, 10.0),
                      description="Coulomb friction coefficient between grains and walls"),
        ParameterSpec(name="dt", units="1", default=1e-4, positive=True, bounds=(None, 0.01),
                      description="time step, in tau = sqrt(d / g)"),
        ParameterSpec(name="settle", units="s", default=None, positive=True,
                      description=f"longest settling time with the orifice closed; default "
                                  f"{_SETTLE_TAU:g} tau"),
        *gp.recording_parameters(duration=0.1, warmup=0.1),
        ParameterSpec(name="executable", type=str, units="", default=None,
                      description="path of an external LAMMPS 'lmp' (default: the Python module)"),
        ParameterSpec(name="mpi_ranks", type=int, units="1", default=1, bounds=(1, 1_000_000),
                      description="MPI ranks for the external executable (mpirun -np)"),
    )

    @classmethod
    def unavailable_reason(cls) -> str | None:
        """``None`` when LAMMPS and its MPI library are installed, otherwise why not."""
        reason = super().unavailable_reason()
        if reason is not None:
            return reason
        from granflow_dem._lammps import MPI_SONAME, mpi_library

        if mpi_library() is None:
            return (f"model 'dem' needs {MPI_SONAME} (MPICH) for lammps, which is not "
                    f"installed; install it with: {cls.install_hint}")
        return None

    # -- parameters ----------------------------------------------------------
    def _config(self, scene: Scene, params: dict[str, Any]) -> dict[str, Any]:
        d = scene.grain_diameter
        cfg = dict(params)
        gp.check_run_params("dem", frame_rate=cfg["frame_rate"], duration=cfg["duration"],
                            warmup=cfg["warmup"], runs=cfg["runs"], seed=cfg["seed"])
        cfg["k_t"] = 2.0 / 7.0 * cfg["k_n"] if params["k_t"] is None else float(params["k_t"])
        cfg["gamma_t"] = (0.5 * cfg["gamma_n"] if params["gamma_t"] is None
                          else float(params["gamma_t"]))
        tau = _tau(d)
        cfg["tau"] = tau
        p = cfg["polydispersity"]
        d_min, d_max = 1.0 - p, 1.0 + p
        cfg["d_range"] = (d_min, d_max)
        # the shortest contact: two smallest grains, reduced mass m_min / 2
        m_eff = 0.5 * d_min**2
        omega2 = cfg["k_n"] / m_eff - 0.25 * cfg["gamma_n"] ** 2
        t_contact = math.pi / math.sqrt(omega2) if omega2 > 0 else math.pi * math.sqrt(
            m_eff / cfg["k_n"])
        cfg["t_contact"] = t_contact
        if cfg["dt"] > t_contact / 10.0:
            msg = (f"parameter 'dt' of model 'dem' must be <= 1/10 of the contact time "
                   f"{t_contact:.4g} tau (k_n = {cfg['k_n']!r}, smallest grain {d_min:g} d), "
                   f"i.e. <= {t_contact / 10.0:.4g} tau, got {cfg['dt']!r}")
            raise ParameterError(msg)
        ratio = 1.0 / (cfg["frame_rate"] * tau * cfg["dt"])
        steps_frame = round(ratio)
        if ratio < 1.0 - 1e-9:
            msg = (f"parameter 'frame_rate' of model 'dem' must be <= 1 / (dt tau) = "
                   f"{1.0 / (tau * cfg['dt']):.6g} s-1 (one frame per time step at most), "
                   f"got {cfg['frame_rate']!r}")
            raise ParameterError(msg)
        cfg["steps_frame"] = int(steps_frame)
        cfg["steps_warm"] = round(cfg["warmup"] / (tau * cfg["dt"]))
        settle = _SETTLE_TAU * tau if params["settle"] is None else float(params["settle"])
        cfg["settle"] = settle
        cfg["steps_settle"] = max(round(settle / (tau * cfg["dt"])), 1)
        cfg["n_frames"] = gp.frame_count(cfg["duration"], cfg["frame_rate"])
        if params["executable"] is None and cfg["mpi_ranks"] > 1:
            msg = (f"parameter 'mpi_ranks' of model 'dem' must be 1 without an external "
                   f"LAMMPS (the Python module runs one process), got {cfg['mpi_ranks']!r}; "
                   f"pass executable='lmp' to run under mpirun")
            raise ParameterError(msg)
        g = scene.geometry
        width = g.orifice if (g.kind == "hopper" and g.angle >= 90.0) else g.width
        if width < 2.0 * d_max * d:
            msg = (f"model 'dem': the container (width {width!r} m) must be at least two of "
                   f"the largest grains ({d_max:g} d = {d_max * d!r} m) wide")
            raise ParameterError(msg)
        H = g.height
        top = gp.fill_height(scene, _MARGIN_IN_D * d)
        top = min(top, H - _HEADROOM_IN_D * d)
        if top < 3.0 * d:
            msg = (f"model 'dem': the container height H = {H!r} m leaves no room to fill: "
                   f"it must exceed {(_HEADROOM_IN_D + 3.0) * d!r} m (7 d)")
            raise ParameterError(msg)
        cfg["top"] = top / d
        cfg["top_lid"] = H / d - 0.5 * d_max
        return cfg

    def _layout(self, scene: Scene, cfg: dict[str, Any]) -> Any:
        from granflow_dem._lammps import EXIT_DEPTH, Layout

        d = scene.grain_diameter
        g = scene.geometry
        hopper = g.kind == "hopper"
        half = 0.5 * g.width / d
        w2 = 0.5 * g.orifice / d
        cot = 0.0
        z_t = 0.0
        if hopper and g.angle < 90.0:
            cot = 1.0 / math.tan(math.radians(g.angle))
            z_t = (half - w2) / cot
        side = w2 if hopper and cot == 0.0 else half
        top_box = max(cfg["top"] / _PHI_LATTICE * 1.5, g.height / d) + 20.0
        return Layout(
            half=half, w2=w2, xc=g.orifice_center / d, hopper=hopper, cot=cot, z_t=z_t,
            box=(-side - 2.0, side + 2.0, -EXIT_DEPTH - 40.0, top_box),
            k_n=cfg["k_n"], k_t=cfg["k_t"], gamma_n=cfg["gamma_n"], gamma_t=cfg["gamma_t"],
            friction=cfg["friction"], wall_friction=cfg["wall_friction"], dt=cfg["dt"],
            d_max=cfg["d_range"][1],
        )

    # -- the backend contract ---------------------------------------------------
    def solve(
        self, scene: Scene, /, *, polydispersity: float = 0.1, k_n: float = 2e5,
        k_t: float | None = None, gamma_n: float = 50.0, gamma_t: float | None = None,
        friction: float = 0.5, wall_friction: float = 0.5, dt: float = 1e-4,
        settle: float | None = None, frame_rate: float = 125.0, duration: float = 0.1,
        warmup: float = 0.1, runs: int = 1, seed: int | None = None,
        executable: str | None = None, mpi_ranks: int = 1,
    ) -> xr.Dataset:
        """Simulate the scene's container by DEM; return tracks in its window.

        Parameters
        ----------
        scene : Scene
            Container, mean grain diameter ``d`` (m), window. Its ``flow_rate`` is
            not used: the discharge is measured.
        polydispersity : float
            ``p``: diameters uniform in ``[(1-p) d, (1+p) d]``, ``0 <= p <= 0.5``.
        k_n, k_t : float
            Normal and tangential spring constants (units of ``m g / d``);
            defaults ``2e5`` and ``2/7 k_n``.
        gamma_n, gamma_t : float
            Normal and tangential damping rates (units of ``1 / tau``); defaults
            50 and ``gamma_n / 2``.
        friction, wall_friction : float
            Coulomb friction between grains and against walls; default 0.5.
        dt : float
            Time step (units of ``tau``), at most 1/10 of the contact time; default 1e-4.
        settle : float, optional
            Longest settling time with the orifice closed (s); default 40 tau.
        frame_rate, duration, warmup, runs, seed
            As for the other particle backends (s-1, s, s, 1, 1). ``duration`` and
            ``warmup`` default to 0.1 s (about 6 tau for 3 mm grains).
        executable : str, optional
            Path of an external ``lmp`` (default: the ``lammps`` Python module).
        mpi_ranks : int
            MPI ranks for ``executable`` (``mpirun -np``); 1 without it.

        Returns
        -------
        xarray.Dataset
            Tracks (m) on ``(run?, particle, time)``; attributes ``dem_number_flux``,
            ``dem_area_flux``, ``dem_packing_fraction``, ``dem_flow_rate`` (bulk
            ``Q``), each with ``_err``, and the resolved ``dem_*`` parameters.

        Raises
        ------
        ParameterError
            For a bad parameter (named, with the allowed range).
        DemError
            When LAMMPS fails (one line; e.g. lost atoms when ``dt`` is too large).
        """
        params = self.check_params({
            "polydispersity": polydispersity, "k_n": k_n, "k_t": k_t, "gamma_n": gamma_n,
            "gamma_t": gamma_t, "friction": friction, "wall_friction": wall_friction, "dt": dt,
            "settle": settle, "frame_rate": frame_rate, "duration": duration,
            "warmup": warmup, "runs": runs, "seed": seed, "executable": executable,
            "mpi_ranks": mpi_ranks,
        })
        cfg = self._config(scene, params)
        lay = self._layout(scene, cfg)
        container = _reduced_container(scene)
        used_seed, rngs = gp.spawn_generators(cfg["seed"], cfg["runs"])
        per_run = cfg["steps_settle"] + cfg["steps_warm"] + (cfg["n_frames"] - 1) * cfg[
            "steps_frame"]
        progress = gp.Progress("dem", cfg["runs"] * per_run)
        t0 = time.perf_counter()
        records = []
        diags = []
        try:
            for r, rng in enumerate(rngs):
                if cfg["executable"] is None:
                    rec, diag = _simulate(lay, container, cfg, rng, progress, r * per_run)
                else:
                    from granflow_dem._external import simulate_external

                    rec, diag = simulate_external(lay, container, cfg, rng, progress,
                                                  r * per_run)
                records.append(rec)
                diags.append(diag)
        finally:
            progress.close()
        d = scene.grain_diameter
        window = scene.window_or_container
        x, z, ids = gp.assemble_tracks([rr[0] * d for rr in records],
                                       [rr[1] * d for rr in records],
                                       [rr[2] for rr in records], [rr[3] for rr in records],
                                       window)
        if ids.size == 0:
            msg = (f"model 'dem': no grain entered the window {window!r} (m) in any frame; "
                   f"the window must overlap the pile (filled to {cfg['top'] * d!r} m)")
            raise ParameterError(msg)
        dt_frame = cfg["steps_frame"] * cfg["dt"] * cfg["tau"]
        times = np.arange(cfg["n_frames"]) * dt_frame
        if cfg["runs"] == 1:
            ds = granflow.tracks_dataset(x[0], z[0], times, particle=ids, scene=scene)
        else:
            ds = granflow.tracks_dataset(x, z, times, particle=ids, run=np.arange(cfg["runs"]),
                                         scene=scene)
        flux = discharge(diags, cfg, d)
        engine = ("LAMMPS Python module" if cfg["executable"] is None
                  else f"external LAMMPS {cfg['executable']} on {cfg['mpi_ranks']} MPI rank(s)")
        ds.attrs.update({
            "granflow_method": f"dem, gran/hooke/history, {engine}",
            "granflow_error_estimate": gp.velocity_error_estimate(x, z, window, d),
            "granflow_seed": used_seed,
            "granflow_compute_s": time.perf_counter() - t0,
            "dem_gravity": G,
            "dem_tau": cfg["tau"],
            "dem_polydispersity": cfg["polydispersity"],
            "dem_k_n": cfg["k_n"], "dem_k_t": cfg["k_t"],
            "dem_gamma_n": cfg["gamma_n"], "dem_gamma_t": cfg["gamma_t"],
            "dem_friction": cfg["friction"], "dem_wall_friction": cfg["wall_friction"],
            "dem_dt": cfg["dt"],
            "dem_frame_interval": dt_frame,
            "dem_fill_height": cfg["top"] * d,
            "dem_grains": int(np.mean([g["n"] for g in diags])),
            "dem_settle_time": float(np.max([g["settle_time"] for g in diags])) * cfg["tau"],
            "dem_settled_kinetic_energy": float(np.max([g["ke"] for g in diags])),
            "dem_reinserted": int(np.sum([g["reinserted"] for g in diags])),
            "dem_insert_overlap_max": _finite_max([g["insert_overlap"] for g in diags]),
            "dem_particle_steps": float(np.sum([g["particle_steps"] for g in diags])),
            "dem_engine_s": float(np.sum([g["engine_s"] for g in diags])),
            "dem_lammps_s": float(np.sum([g["lammps_s"] for g in diags])),
            "dem_outside": int(np.sum([g["outside"] for g in diags])),
            "dem_trimmed": int(np.sum([g["trimmed"] for g in diags])),
            **flux,
        })
        return ds

    def estimate(self, scene: Scene, /, **params: Any) -> Estimate:
        """Predicted wall time (s) from the measured engine cost; statistical error as spot's."""
        full = self.check_params(params)
        cfg = self._config(scene, full)
        d = scene.grain_diameter
        container = _reduced_container(scene)
        p = cfg["polydispersity"]
        mean_area = 0.25 * math.pi * (1.0 + p * p / 3.0)
        n = _PHI_SETTLED * container.area(cfg["top"]) / mean_area
        steps = (0.5 * cfg["steps_settle"] + cfg["steps_warm"]
                 + (cfg["n_frames"] - 1) * cfg["steps_frame"]) * cfg["runs"]
        seconds = n * steps * _SECONDS_PER_PARTICLE_STEP / cfg["mpi_ranks"] + 1.0
        x0, x1, z0, z1 = scene.window_or_container
        cells = max((x1 - x0) * (z1 - z0) / (1.6 * d) ** 2, 1.0)
        full_c = gp.Container.from_scene(scene)
        n_in = (gp.PACKING_FRACTION * full_c.area(min(z1, cfg["top"] * d))
                / (0.25 * math.pi * d * d))
        samples = n_in * (cfg["n_frames"] - 1) * cfg["runs"] / cells
        error = 1.0 / math.sqrt(max(samples, 1e-300))
        return Estimate(seconds=seconds, error=error, method="dem",
                        reason=f"{n:.0f} grains x {steps:.3g} steps of LAMMPS; 1/sqrt(samples "
                               "per 1.6 d cell)")


def _finite_max(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return max(finite) if finite else math.nan


def _reduced_container(scene: Scene) -> gp.Container:
    """The scene's container with lengths in grain diameters."""
    arr = gp.Container.from_scene(scene).array.copy()
    arr[[gp.GEO_L2, gp.GEO_W2, gp.GEO_XC]] /= scene.grain_diameter
    return gp.Container(arr)


def initial_fill(
    container: gp.Container, top: float, d_range: tuple[float, float], rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grains (reduced units) that, once settled, fill the container to about ``top``.

    A jittered triangular lattice of the largest diameter (area fraction 0.80 of
    largest disks, :func:`granflow.particles.jittered_lattice`, overlap-free for
    every diameter), the ``n`` lowest sites kept, ``n`` the count that fills the
    container to ``top`` at a settled area fraction of 0.83; diameters uniform
    in ``d_range``.

    Returns
    -------
    x, z, diameter : numpy.ndarray
    """
    d_min, d_max = d_range
    mean_area = 0.25 * math.pi * (d_min**2 + d_min * d_max + d_max**2) / 3.0
    n = max(int(round(_PHI_SETTLED * container.area(top) / mean_area)), 1)
    h = top * _PHI_SETTLED / (_PHI_LATTICE * mean_area / (0.25 * math.pi * d_max**2))
    for _ in range(20):
        x, z = gp.jittered_lattice(container, d_max, h, rng, fraction=_PHI_LATTICE)
        if x.size >= n:
            break
        h *= 1.25
    order = np.argsort(z, kind="stable")[:n]
    x, z = x[order], z[order]
    diameter = rng.uniform(d_min, d_max, x.size)
    return x, z, diameter


def reinsert(
    x: np.ndarray, z: np.ndarray, diameter: np.ndarray, alive: np.ndarray, slots: np.ndarray,
    container: gp.Container, lid: float, rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, float]:
    """New resting places on top of the pile for the grains ``slots`` (reduced units).

    Each grain in turn is dropped at a random ``x`` and deposited by steepest
    descent (:func:`granflow.particles.deposit`) with the largest diameter as
    the contact distance, so it overlaps no grain whatever the diameters; a
    grain that would rest above ``lid`` is dropped again (16 tries, lowest kept).

    Returns
    -------
    x_new, z_new : numpy.ndarray
        The new centres of ``slots``.
    overlap : float
        The largest overlap ``(d_i + d_j)/2 - r_ij`` of a re-inserted grain with
        any other grain (d); negative when none touches.

    Raises
    ------
    DemError
        When the pile has reached the lid: no room to re-insert.
    """
    from granflow_dem._lammps import DemError

    alive = alive.copy()
    d_max = float(np.max(diameter))
    radii = 0.5 * np.asarray(diameter, dtype=float)
    x_new = np.empty(slots.size)
    z_new = np.empty(slots.size)
    worst = -math.inf
    for k, i in enumerate(slots):
        alive[i] = False
        best = (math.nan, math.inf)
        for _ in range(16):
            # each pair at its own contact distance (the nominal d_max only
            # sets the neighbourhood searched)
            xi, zi = gp.deposit(x, z, alive, container, d_max, rng, radii=radii,
                                radius=float(radii[i]))
            if zi < best[1]:
                best = (xi, zi)
            if zi <= lid:
                break
        if best[1] > lid:
            msg = (f"model 'dem': no room to re-insert a grain under the container top "
                   f"(the pile reached {best[1]:.4g} d, the lid is at {lid:.4g} d); use a "
                   "taller container or a lower window")
            raise DemError(msg)
        x[i], z[i] = best
        alive[i] = True
        x_new[k], z_new[k] = best
        others = alive.copy()
        others[i] = False
        r = np.hypot(x[others] - x[i], z[others] - z[i])
        if r.size:
            worst = max(worst, float(np.max(0.5 * (diameter[others] + diameter[i]) - r)))
    return x_new, z_new, worst


def _simulate(
    lay: Any, container: gp.Container, cfg: dict[str, Any], rng: np.random.Generator,
    progress: gp.Progress, offset: int,
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], dict[str, Any]]:
    """One run on the Python-module engine: fill, settle, open, warm up, record."""
    from granflow_dem._lammps import EXIT_DEPTH, DemError, PythonEngine, open_commands

    x0, z0, diameter = initial_fill(container, cfg["top"], cfg["d_range"], rng)
    n = x0.size
    mass = diameter**2
    t_engine = time.perf_counter()
    engine = PythonEngine(lay, x0, z0, diameter)
    done = 0
    particle_steps = 0.0
    try:
        # fill and settle with the orifice closed
        chunk_settle = max(round(0.5 / cfg["dt"]), 1)
        settled_steps = 0
        ke = math.inf
        while settled_steps < cfg["steps_settle"]:
            s = min(chunk_settle, cfg["steps_settle"] - settled_steps)
            engine.run(s)
            settled_steps += s
            _, _, vx, vz = engine.state()
            ke = float(0.5 * np.sum(mass * (vx * vx + vz * vz)) / n)
            progress.update(offset + settled_steps)
            if ke < _KE_SETTLED:
                break
        done = cfg["steps_settle"]
        particle_steps += n * settled_steps
        # a pile that jammed looser than assumed (friction, narrow channels) stands
        # above the fill height: remove the grains above it, so the free surface
        # starts at the fill height (a fresh engine; the removed grains' contacts
        # are at the surface, where tangential history is negligible)
        x, z, _, _ = engine.state()
        keep = z <= cfg["top"]
        if not keep.all():
            lammps_before = engine.run_seconds
            engine.close()
            x0, z0, diameter = x[keep], z[keep], diameter[keep]
            n = x0.size
            mass = diameter**2
            engine = PythonEngine(lay, x0, z0, diameter)
            engine.run_seconds += lammps_before
        trimmed = int(np.count_nonzero(~keep))
        engine.command_list(open_commands(lay))
        tid = np.arange(n, dtype=np.int64)
        state = {"next_id": n, "reinserted": 0, "overlap": -math.inf, "step": 0}
        lid = cfg["top_lid"]
        chunk = max(round(_CHUNK_TAU / cfg["dt"]), 1)
        exits_t: list[float] = []
        exits_a: list[float] = []

        def advance(steps: int, record: bool) -> None:
            left = steps
            while left > 0:
                s = min(chunk, left)
                engine.run(s)
                left -= s
                state["step"] += s
                x, z, _, _ = engine.state()
                if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
                    msg = (f"model 'dem': LAMMPS positions became NaN (unstable contacts; "
                           f"lower dt = {cfg['dt']!r} tau)")
                    raise DemError(msg)
                gone = np.flatnonzero(z < -EXIT_DEPTH)
                if gone.size:
                    if record:
                        exits_t.extend([state["step"] * cfg["dt"]] * gone.size)
                        exits_a.extend((0.25 * math.pi * diameter[gone] ** 2).tolist())
                    alive = z >= -EXIT_DEPTH
                    xn, zn, over = reinsert(x, z, diameter, alive, gone, container, lid, rng)
                    engine.place(gone, xn, zn)
                    tid[gone] = np.arange(state["next_id"], state["next_id"] + gone.size)
                    state["next_id"] += gone.size
                    state["reinserted"] += gone.size
                    state["overlap"] = max(state["overlap"], over)
                progress.update(offset + done + state["step"])

        advance(cfg["steps_warm"], record=False)
        warm_end = state["step"]
        n_frames = cfg["n_frames"]
        rec_x = np.empty((n_frames, n))
        rec_z = np.empty((n_frames, n))
        rec_id = np.empty((n_frames, n), dtype=np.int64)
        rec_alive = np.ones((n_frames, n), dtype=np.bool_)
        for k in range(n_frames):
            if k:
                advance(cfg["steps_frame"], record=True)
            x, z, _, _ = engine.state()
            rec_x[k], rec_z[k], rec_id[k] = x, z, tid
            rec_alive[k] = z >= -EXIT_DEPTH
        particle_steps += n * state["step"]
    finally:
        lammps_s = engine.run_seconds
        engine.close()
    outside = count_outside(rec_x, rec_z, diameter, container)
    t_rec = (state["step"] - warm_end) * cfg["dt"]
    diag = {
        "n": n, "settle_time": settled_steps * cfg["dt"], "ke": ke,
        "reinserted": state["reinserted"], "insert_overlap": state["overlap"],
        "exit_t": np.asarray(exits_t) - warm_end * cfg["dt"], "exit_area": np.asarray(exits_a),
        "t_rec": t_rec, "phi": bulk_packing(rec_x, rec_z, diameter, container, cfg["top"]),
        "particle_steps": particle_steps, "engine_s": time.perf_counter() - t_engine,
        "lammps_s": lammps_s, "outside": outside, "trimmed": trimmed,
    }
    return (rec_x, rec_z, rec_id, rec_alive), diag


def _segment_distance(
    px: np.ndarray, pz: np.ndarray, a: tuple[float, float], b: tuple[float, float],
) -> np.ndarray:
    """Distance from points to the segment ``a``-``b`` (reduced units)."""
    ex, ez = b[0] - a[0], b[1] - a[1]
    t = np.clip(((px - a[0]) * ex + (pz - a[1]) * ez) / (ex * ex + ez * ez), 0.0, 1.0)
    return np.hypot(px - a[0] - t * ex, pz - a[1] - t * ez)


def count_outside(
    fx: np.ndarray, fz: np.ndarray, diameter: np.ndarray, container: gp.Container,
    tol: float = 0.01, far: float = 1e6,
) -> int:
    """Recorded positions outside the container, other than grains leaving through the orifice.

    The container's walls as segments (reduced units): the side walls; for a
    silo the top of the bottom plate and the plate's faces in the slit
    (``-1 d <= z <= 0``); for a hopper the funnel walls from the orifice edges
    ``(+-W/2, 0)`` to the vertical walls, and the wedges' undersides. A centre
    is inside when it lies on the container's side of them (above the plate or
    funnel, or in the slit below the orifice) and keeps its radius, less ``tol``
    d of contact overlap, from every segment. Below the plate a leaving grain
    falls freely.
    """
    from granflow_dem._lammps import PLATE

    a = container.array
    half, w2, xc = float(a[gp.GEO_L2]), float(a[gp.GEO_W2]), float(a[gp.GEO_XC])
    r = np.broadcast_to(0.5 * diameter, fx.shape) - tol
    x = np.asarray(fx, dtype=float)
    z = np.asarray(fz, dtype=float)
    if container.hopper:
        cot = float(a[gp.GEO_COT])
        side = w2 if cot == 0.0 else half
        u = np.abs(x)  # mirror: both funnel walls alike
        dist = side - u
        if cot > 0.0:
            z_t = (half - w2) / cot
            dist = np.minimum(dist, _segment_distance(u, z, (w2, 0.0), (half, z_t)))
            dist = np.minimum(dist, _segment_distance(u, z, (w2, 0.0), (w2 + far, 0.0)))
            interior = np.where(z >= 0.0, u <= w2 + z * cot, u < w2)
        else:
            interior = u <= side
        below = z < -PLATE  # falling below the orifice plane (no wall there)
    else:
        u = np.abs(x - xc)
        dist = half - np.abs(x)
        for sign in (-1.0, 1.0):  # plate tops and the slit's faces
            edge = xc + sign * w2
            outer = sign * (half + far)
            dist = np.minimum(dist, _segment_distance(x, z, (edge, 0.0), (outer, 0.0)))
            dist = np.minimum(dist, _segment_distance(x, z, (edge, 0.0), (edge, -PLATE)))
        interior = np.where(z >= 0.0, np.abs(x) <= half, u < w2)
        below = z < -PLATE
    ok = below | (interior & (dist >= r))
    return int(np.count_nonzero(~ok))


def bulk_packing(
    fx: np.ndarray, fz: np.ndarray, diameter: np.ndarray, container: gp.Container, top: float,
) -> np.ndarray:
    """Area fraction per frame in the bulk: heights 0.3-0.8 of the fill, 1.5 d from the walls.

    Centres inside the box are counted with their whole area (unbiased for a
    homogeneous packing); reduced units.
    """
    z_a, z_b = 0.3 * top, 0.8 * top
    lo, hi = container.x_bounds(np.array(z_a), 1.5)
    lo, hi = float(lo), float(hi)
    if hi <= lo or z_b <= z_a:
        return np.full(fx.shape[0], np.nan)
    inside = (fx >= lo) & (fx <= hi) & (fz >= z_a) & (fz <= z_b)
    area = 0.25 * math.pi * diameter**2
    return (inside * area).sum(axis=1) / ((hi - lo) * (z_b - z_a))


def _blocks(values_t: np.ndarray, weights: np.ndarray, t_rec: float) -> np.ndarray:
    """Rates (sum of weights per unit time) in ``BLOCKS`` equal blocks of ``[0, t_rec]``."""
    edges = np.linspace(0.0, t_rec, BLOCKS + 1)
    sums, _ = np.histogram(values_t, bins=edges, weights=weights)
    return sums / (t_rec / BLOCKS)


def _mean_err(blocks: np.ndarray) -> tuple[float, float]:
    blocks = blocks[np.isfinite(blocks)]
    if blocks.size == 0:
        return math.nan, math.nan
    err = float(np.std(blocks, ddof=1) / math.sqrt(blocks.size)) if blocks.size > 1 else math.nan
    return float(np.mean(blocks)), err


def discharge(diags: list[dict[str, Any]], cfg: dict[str, Any], d: float) -> dict[str, float]:
    """Number, grain-area and bulk flux (SI) with block-average standard errors.

    Each run's recording is cut into :data:`BLOCKS` equal blocks; the rates of
    all blocks of all runs are treated as independent samples (mean, and the
    standard error ``std / sqrt(n_blocks)``). ``Q = area flux / phi`` with
    ``phi`` the bulk area fraction; its relative error adds those of the two
    in quadrature.
    """
    tau = cfg["tau"]
    nb, ab, pb = [], [], []
    for g in diags:
        t = g["exit_t"]
        nb.append(_blocks(t, np.ones(t.size), g["t_rec"]))
        ab.append(_blocks(t, g["exit_area"], g["t_rec"]))
        phi = g["phi"]
        k = phi.size // BLOCKS
        if k >= 1:
            pb.append(phi[: k * BLOCKS].reshape(BLOCKS, k).mean(axis=1))
        else:
            pb.append(phi)
    J, J_err = _mean_err(np.concatenate(nb))
    A, A_err = _mean_err(np.concatenate(ab))
    phi, phi_err = _mean_err(np.concatenate(pb))
    J, J_err = J / tau, J_err / tau
    A, A_err = A * d * d / tau, A_err * d * d / tau
    Q = A / phi if phi > 0 else math.nan
    rel = math.hypot(A_err / A, phi_err / phi) if A > 0 and phi > 0 else math.nan
    return {
        "dem_number_flux": J, "dem_number_flux_err": J_err,
        "dem_area_flux": A, "dem_area_flux_err": A_err,
        "dem_packing_fraction": phi, "dem_packing_fraction_err": phi_err,
        "dem_flow_rate": Q, "dem_flow_rate_err": Q * rel if A > 0 else math.nan,
        "dem_blocks": BLOCKS * len(diags),
        # an arch across the orifice stops a 2-D flow: no exit in a run's last block
        "dem_clogged": int(any(b[-1] == 0 for b in nb)),
        "dem_number_flux_blocks": np.concatenate(nb) / tau,
    }
