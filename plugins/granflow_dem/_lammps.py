"""LAMMPS plumbing of the ``dem`` backend: loading the library, the input commands, engines.

Everything here works in LAMMPS reduced (``units lj``) numbers with the mean
grain diameter ``d = 1``, grain mass ``m = 1`` and gravity ``g = 1``; the
granflow height ``z`` is the LAMMPS ``y`` axis (a 2-D LAMMPS simulation lies
in its x-y plane). :mod:`granflow_dem.model` converts to SI.

Two engines run the same commands:

* :class:`PythonEngine` -- the ``lammps`` Python module (one process), driven
  step block by step block from Python (re-insertion, frames);
* :mod:`granflow_dem._external` -- an external ``lmp`` executable (optionally
  under ``mpirun -np N``) running a generated input script that does the
  re-insertion itself and writes dump files.

``lammps`` is imported only by :func:`load_lammps`, i.e. only when a
simulation actually runs.
"""

from __future__ import annotations

import ctypes
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from granflow import GranflowError

__all__ = [
    "DemError",
    "Layout",
    "PythonEngine",
    "load_lammps",
    "mpi_library",
    "one_line",
    "setup_commands",
]

#: The MPI library the PyPI ``lammps`` wheel is linked against (MPICH ABI).
MPI_SONAME = "libmpi.so.12"
#: Depth below the orifice plane (d) at which a leaving grain is re-inserted.
EXIT_DEPTH = 1.5
#: Thickness of the bottom plate and of the orifice cover (d).
PLATE = 1.0
#: Particle-steps per LAMMPS ``run`` call (0.03-0.05 s on one free core at the
#: measured 56-91 ns per particle-step; 0.2-0.4 s with the core shared five ways).
#: Python sees a pending Ctrl-C only between calls into the library, so this
#: bounds how long SIGINT waits. The steps per call depend only on the grain
#: count (never on timing), so runs stay reproducible; each call costs one extra
#: force evaluation (LAMMPS ``run N pre no``), under 1 % for up to 5,000 grains.
PARTICLE_STEPS_PER_CALL = 500_000


class DemError(GranflowError, RuntimeError):
    """A LAMMPS run failed (lost atoms, bad setup, engine missing); the message is one line."""


def one_line(exc: BaseException | str) -> str:
    """The first meaningful line of a LAMMPS error message."""
    text = str(exc).strip()
    for line in text.splitlines():
        line = line.strip()
        if line:
            return line.removeprefix("ERROR: ")
    return type(exc).__name__ if isinstance(exc, BaseException) else "unknown error"


def mpi_library() -> str | None:
    """Where ``libmpi.so.12`` is (a file path or the bare name when the loader finds it).

    The PyPI wheel's ``liblammps.so`` needs it; ``pip install lammps[mpi]``
    puts MPICH's copy in ``<prefix>/lib``, which is not on the loader's path.
    """
    dirs = [Path(sys.prefix) / "lib"]
    dirs += [Path(p) for p in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]
    for folder in dirs:
        candidate = folder / MPI_SONAME
        if candidate.exists():
            return str(candidate)
    try:
        ctypes.CDLL(MPI_SONAME, mode=ctypes.RTLD_GLOBAL)
    except OSError:
        return None
    return MPI_SONAME


def load_lammps() -> Any:
    """The ``lammps.lammps`` class, with its MPI library preloaded.

    Raises
    ------
    DemError
        When the module or its MPI library cannot be loaded (one line, with the fix).
    """
    lib = mpi_library()
    if lib is None:
        msg = (f"model 'dem': the lammps library needs {MPI_SONAME} (MPICH), which was not "
               "found; install it with: pip install granflow[dem]")
        raise DemError(msg)
    try:
        ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)
        from lammps import lammps
    except (ImportError, OSError) as exc:
        msg = (f"model 'dem': cannot load the lammps module ({one_line(exc)}); install it "
               "with: pip install granflow[dem]")
        raise DemError(msg) from None
    return lammps


@dataclass(frozen=True)
class Layout:
    """The container and contact law in reduced units (d = m = g = 1).

    ``half`` is L/2, ``w2`` W/2, ``xc`` the orifice centre, ``cot`` the funnel's
    cot(theta) (0 for a silo or a vertical channel), ``hopper`` whether the
    container is a hopper, ``z_t`` the funnel top, ``box`` the LAMMPS box
    ``(xlo, xhi, ylo, yhi)``.
    """

    half: float
    w2: float
    xc: float
    hopper: bool
    cot: float
    z_t: float
    box: tuple[float, float, float, float]
    k_n: float
    k_t: float
    gamma_n: float
    gamma_t: float
    friction: float
    wall_friction: float
    dt: float
    d_max: float

    def contact(self, wall: bool) -> str:
        """The ``hooke/history`` coefficients of grain-grain or grain-wall contacts."""
        mu = self.wall_friction if wall else self.friction
        return f"{self.k_n!r} {self.k_t!r} {self.gamma_n!r} {self.gamma_t!r} {mu!r} 1"

    @property
    def side(self) -> float:
        """Half-width of the vertical part (a vertical channel: the orifice's)."""
        return self.w2 if self.hopper and self.cot == 0.0 else self.half


def setup_commands(lay: Layout) -> list[str]:
    """Box, contact law, integrator, gravity and the fixed walls (orifice closed)."""
    xlo, xhi, ylo, yhi = lay.box
    wall = lay.contact(wall=True)
    cmds = [
        "units lj",
        "dimension 2",
        "boundary f f p",
        "atom_style sphere",
        "atom_modify map array",
        f"region box block {xlo!r} {xhi!r} {ylo!r} {yhi!r} -0.5 0.5",
        "create_box 1 box",
        "comm_modify vel yes",
        f"pair_style gran/hooke/history {lay.contact(wall=False)}",
        "pair_coeff * *",
        f"neighbor {0.3 * lay.d_max!r} bin",
        "neigh_modify delay 0 every 1 check yes",
        f"timestep {lay.dt!r}",
        "fix grav all gravity 1.0 vector 0 -1 0",
        "fix integ all nve/sphere disc",
        "fix e2d all enforce2d",
        f"fix side all wall/gran hooke/history {wall} xplane {-lay.side!r} {lay.side!r}",
    ]
    if lay.hopper and lay.cot > 0.0:
        far = 2.0 * lay.half + 4.0
        tilt = lay.z_t * lay.cot
        cmds += [
            f"region wedgeR prism {lay.w2!r} {lay.w2 + far!r} 0 {lay.z_t!r} -0.5 0.5 "
            f"{tilt!r} 0 0 side out",
            f"region wedgeL prism {-lay.w2 - far!r} {-lay.w2!r} 0 {lay.z_t!r} -0.5 0.5 "
            f"{-tilt!r} 0 0 side out",
            f"fix wedgeR all wall/gran/region hooke/history {wall} region wedgeR",
            f"fix wedgeL all wall/gran/region hooke/history {wall} region wedgeL",
        ]
    cmds += close_commands(lay)
    return cmds


def close_commands(lay: Layout) -> list[str]:
    """The floor (silo) or orifice cover (hopper) that keeps the orifice closed."""
    wall = lay.contact(wall=True)
    if lay.hopper:
        lo, hi = -lay.w2 - 0.5, lay.w2 + 0.5
    else:
        lo, hi = -lay.half - 2.0, lay.half + 2.0
    return [
        f"region cover block {lo!r} {hi!r} {-PLATE!r} 0 EDGE EDGE side out",
        f"fix cover all wall/gran/region hooke/history {wall} region cover",
    ]


def open_commands(lay: Layout) -> list[str]:
    """Remove the cover; a silo gets its bottom plate with the slit orifice."""
    cmds = ["unfix cover"]
    if not lay.hopper:
        wall = lay.contact(wall=True)
        far = lay.half + 2.0
        cmds += [
            f"region plateL block {-far!r} {lay.xc - lay.w2!r} {-PLATE!r} 0 EDGE EDGE side out",
            f"region plateR block {lay.xc + lay.w2!r} {far!r} {-PLATE!r} 0 EDGE EDGE side out",
            f"fix plateL all wall/gran/region hooke/history {wall} region plateL",
            f"fix plateR all wall/gran/region hooke/history {wall} region plateR",
        ]
    return cmds


class PythonEngine:
    """One LAMMPS instance through its Python module (a single process).

    Positions are exchanged as arrays ordered by atom tag ``1..n`` (LAMMPS
    sorts its atoms internally; the tag is a grain's slot).
    """

    def __init__(self, lay: Layout, x: np.ndarray, z: np.ndarray, diameter: np.ndarray) -> None:
        lammps = load_lammps()
        try:
            self.lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        except Exception as exc:  # lammps raises plain Exception
            msg = f"model 'dem': LAMMPS failed to start: {one_line(exc)}"
            raise DemError(msg) from None
        self.lay = lay
        self.n = int(x.size)
        self._dirty = True
        #: Wall time spent inside LAMMPS ``run`` commands (s).
        self.run_seconds = 0.0
        self.command_list(setup_commands(lay))
        pos = np.column_stack([x, z, np.zeros(self.n)]).ravel()
        self.lmp.create_atoms(self.n, None, [1] * self.n, pos.tolist())
        if self.lmp.get_natoms() != self.n:
            msg = f"model 'dem': LAMMPS created {self.lmp.get_natoms()} of {self.n} grains"
            raise DemError(msg)
        radius = self.lmp.numpy.extract_atom("radius")
        rmass = self.lmp.numpy.extract_atom("rmass")
        # tags are 1..n in creation order before the first run
        radius[: self.n] = 0.5 * diameter
        rmass[: self.n] = diameter**2  # disks of one density: m = (d_i / d)^2 m

    def command_list(self, cmds: list[str]) -> None:
        """Run LAMMPS commands; a LAMMPS error becomes a one-line :class:`DemError`."""
        try:
            self.lmp.commands_list(cmds)
        except Exception as exc:
            msg = f"model 'dem': LAMMPS error: {one_line(exc)}"
            raise DemError(msg) from None
        self._dirty = True

    @property
    def call_steps(self) -> int:
        """Time steps per LAMMPS ``run`` call (:data:`PARTICLE_STEPS_PER_CALL` / grains)."""
        return max(int(PARTICLE_STEPS_PER_CALL // max(self.n, 1)), 1)

    def run(self, steps: int) -> None:
        """Advance ``steps`` time steps, in calls of at most :attr:`call_steps` steps.

        Between calls the interpreter runs, so a Ctrl-C (``KeyboardInterrupt``)
        stops the run within one call (about 0.05 s on a free core), not at the end of
        ``steps``.
        """
        left = int(steps)
        while left > 0:
            s = min(left, self.call_steps)
            self._run_call(s)
            left -= s

    def _run_call(self, steps: int) -> None:
        pre = "yes" if self._dirty else "no"
        t0 = time.perf_counter()
        try:
            self.lmp.command(f"run {int(steps)} pre {pre} post no")
        except Exception as exc:
            line = one_line(exc)
            hint = ""
            if "Lost atoms" in line or "Out of range atoms" in line:
                hint = (f" (grains left the simulation box, typically because the contacts "
                        f"are too stiff for the time step dt = {self.lay.dt!r} tau; lower dt "
                        f"or k_n)")
            msg = f"model 'dem': LAMMPS error: {line}{hint}"
            raise DemError(msg) from None
        finally:
            self.run_seconds += time.perf_counter() - t0
        self._dirty = False

    def _order(self) -> np.ndarray:
        tags = self.lmp.numpy.extract_atom("id")[: self.n]
        return np.argsort(tags)

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Copies of ``x``, ``z``, ``v_x``, ``v_z`` ordered by tag."""
        order = self._order()
        pos = self.lmp.numpy.extract_atom("x")[: self.n]
        vel = self.lmp.numpy.extract_atom("v")[: self.n]
        return (pos[order, 0].copy(), pos[order, 1].copy(), vel[order, 0].copy(),
                vel[order, 1].copy())

    def place(self, slots: np.ndarray, x: np.ndarray, z: np.ndarray) -> None:
        """Move the grains in ``slots`` (0-based tags) to ``(x, z)``, at rest."""
        if slots.size == 0:
            return
        order = self._order()
        idx = order[slots]
        pos = self.lmp.numpy.extract_atom("x")
        vel = self.lmp.numpy.extract_atom("v")
        omega = self.lmp.numpy.extract_atom("omega")
        pos[idx, 0] = x
        pos[idx, 1] = z
        vel[idx] = 0.0
        omega[idx] = 0.0
        self._dirty = True

    def delete(self, slots: np.ndarray) -> None:
        """Delete the grains in ``slots`` (0-based, in tag order) from the running simulation.

        The others keep their positions, velocities, spins and tangential
        contact histories (``delete_atoms ... compress no``: the remaining tags
        keep their values; slots are re-counted in tag order).
        """
        if slots.size == 0:
            return
        tags = np.sort(self.lmp.numpy.extract_atom("id")[: self.n])[np.asarray(slots)]
        ids = " ".join(str(int(t)) for t in tags)
        self.command_list([f"group trim id {ids}", "delete_atoms group trim compress no",
                           "group trim delete"])
        self.n = int(self.lmp.get_natoms())

    def close(self) -> None:
        """Free the LAMMPS instance."""
        lmp, self.lmp = self.lmp, None
        if lmp is not None:
            lmp.close()
