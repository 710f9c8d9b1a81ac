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

Protocol of one run: a disordered pile deposited grain by grain with the
orifice closed, as a silo is filled (:func:`granflow_dem._fill.deposited_fill`,
the steepest-descent deposition that also re-inserts grains; reproducible from
the seed), fills the container to the fill height (the window top plus 10 d,
at most ``H - 4 d``); it settles under gravity with the orifice closed
(until the mean kinetic energy per grain is below ``1e-5 m g d``, at most
``settle`` seconds; about 8 tau for a pile 66 d tall); grains still above the
fill height (a pile deposited looser than assumed) are deleted from the running
simulation (``dem_trimmed``; every other grain keeps its velocity, spin and
tangential contact history); the orifice opens; every
``0.1 tau`` a grain that has fallen ``1.5 d`` below the orifice plane is
re-inserted at rest on top of the pile by steepest-descent deposition
(:func:`granflow.numerics.particles.deposit` with the largest diameter as the
contact distance, hence without overlap), keeping the flow steady; after
``warmup`` seconds, ``duration`` seconds are recorded at ``frame_rate``.
A re-inserted grain starts a new trajectory. Only trajectories seen in the
scene's window are returned (:func:`granflow.numerics.particles.assemble_tracks`).

Measured discharge (result attributes, each with a ``_err`` standard error
from block averages: the recording is cut into 8 blocks per run and the
spread of the block means gives the error): ``dem_number_flux`` (grains per
second leaving through the orifice, s-1), ``dem_area_flux`` (grain area per
second, m2 s-1), ``dem_packing_fraction`` (area fraction in the bulk, the
middle of the pile away from walls and orifice) and ``dem_flow_rate``, the
bulk flux ``Q = area flux / packing fraction`` (m2 s-1, PHYSICS.md). The
scene's ``flow_rate`` is *not* used: in a DEM the flow rate is a result.
The steady state is shown, not assumed: ``dem_flux_time`` (s since the orifice
opened) and ``dem_flux_history`` (grains s-1) give the flux against time over
the warm-up and the recording, ``dem_flux_drift`` (``_err``) the relative
change of the flux across the recording from a straight line through its
blocks, and ``dem_steady`` is 1 when that drift is within 3 standard errors
of zero; ``dem_clogged`` is 1 when a run's last block has no exit (an arch).
Either failure gives a :class:`granflow.GranflowWarning`. Its magnitude agrees
with 2-D Beverloo, ``Q = C sqrt(g) (W - k d)^(3/2)`` with ``C`` and ``k`` in
their published ranges (``tests/dem/test_dem_discharge.py``).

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

``executable`` and ``mpi_ranks`` name a program to run and how: they are
:attr:`DemModel.trusted_parameters`, which a sweep file may not set (only the
Python API, the command line, or a sweep file run with ``--allow-executable``).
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
from granflow_dem._fill import _PHI_DEPOSITED, _PHI_LATTICE, _reduced_container
from granflow_dem._measure import discharge
from granflow_dem._simulate import _simulate

if TYPE_CHECKING:
    from granflow import Scene

__all__ = ["G", "DemModel"]

#: Gravitational acceleration used to convert reduced units to SI (m s-2).
G = 9.81
#: Fill margin above the window top (d), and headroom under the container top (d).
_MARGIN_IN_D = 10.0
_HEADROOM_IN_D = 4.0
#: Default longest settling time (tau).
_SETTLE_TAU = 40.0
#: Settling time of a deposited pile for the estimate (tau; 7.5 tau measured for a
#: 40 d x 66 d silo of 2,662 disks).
_SETTLE_EST_TAU = 8.0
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
    #: Parameters that run a program (and set its process count): only from the Python
    #: API or the command line, never from a sweep file (see granflow.workflows.sweep).
    trusted_parameters: ClassVar[frozenset[str]] = frozenset({"executable", "mpi_ranks"})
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
            ``Q``), each with ``_err``; the steady-state diagnostics ``dem_flux_time``,
            ``dem_flux_history``, ``dem_flux_drift`` (``_err``), ``dem_steady``,
            ``dem_clogged``; and the resolved ``dem_*`` parameters.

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
        progress = gp.Progress("dem", cfg["runs"] * per_run, unit="steps")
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
        _warn_unsteady(flux, cfg)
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
        n = _PHI_DEPOSITED * container.area(cfg["top"]) / mean_area
        settle = min(cfg["steps_settle"], round(_SETTLE_EST_TAU / cfg["dt"]))
        steps = (settle + cfg["steps_warm"]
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


def _warn_unsteady(flux: dict[str, Any], cfg: dict[str, Any]) -> None:
    """A :class:`granflow.GranflowWarning` when the discharge clogged or drifted."""
    import warnings

    if flux["dem_clogged"]:
        warnings.warn("model 'dem': the orifice clogged (a run's last block has no exit); "
                      "dem_flow_rate includes the arrest: use a wider orifice",
                      granflow.GranflowWarning, stacklevel=3)
    elif not flux["dem_steady"]:
        warnings.warn(f"model 'dem': the discharge was not steady: the flux changed by "
                      f"{100 * flux['dem_flux_drift']:+.0f} +- "
                      f"{100 * flux['dem_flux_drift_err']:.0f} % over the recording "
                      f"(dem_flux_history); use a longer warmup than {cfg['warmup']!r} s",
                      granflow.GranflowWarning, stacklevel=3)


def _finite_max(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return max(finite) if finite else math.nan
