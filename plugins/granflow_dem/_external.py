"""The ``dem`` backend on an external LAMMPS executable, serial or under MPI.

:func:`input_files` writes a self-contained LAMMPS input (``dem.in``) and the
initial packing (``dem.data``); :func:`simulate_external` runs them with
``lmp`` (``mpirun -np N lmp`` when ``mpi_ranks > 1``) and reads the dump
files back. The script does in LAMMPS what the Python-module engine does
from Python, with one difference: a grain that leaves through the orifice
is deleted and a new one (new atom tag, hence a new trajectory; diameter
drawn again from the same distribution) is created at a random place without
overlap (``create_atoms random ... overlap d_max``) in a 3 d band just above
the fill height, from which it falls onto the pile (the pile's level stays at
the fill height in steady flow).

The command (in a temporary folder holding ``dem.in`` and ``dem.data``)::

    mpirun -np 64 lmp -in dem.in -log dem.log -screen none -nocite

:func:`input_files` writes the two files into any folder, for a run by hand.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from granflow import ParameterError
from granflow.numerics import particles as gp
from granflow_dem._fill import deposited_fill
from granflow_dem._lammps import EXIT_DEPTH, DemError, Layout, open_commands, setup_commands
from granflow_dem._measure import bulk_packing, count_outside

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["input_files", "read_dump", "simulate_external"]

#: Largest base seed of the script's random numbers (LAMMPS allows 900,000,000 in all).
_SEED_MAX = 400_000_000
#: 4/pi: disks of this areal density have mass d^2 (m = 1 for d = 1).
_DENSITY = 4.0 / math.pi


def _data_file(lay: Layout, x: np.ndarray, z: np.ndarray, diameter: np.ndarray) -> str:
    xlo, xhi, ylo, yhi = lay.box
    rows = "\n".join(
        f"{i + 1} 1 {diameter[i]:.17g} {_DENSITY:.17g} {x[i]:.17g} {z[i]:.17g} 0.0"
        for i in range(x.size)
    )
    return (
        "granflow dem initial packing (reduced units: d = m = g = 1)\n\n"
        f"{x.size} atoms\n1 atom types\n\n"
        f"{xlo!r} {xhi!r} xlo xhi\n{ylo!r} {yhi!r} ylo yhi\n-0.5 0.5 zlo zhi\n\n"
        f"Atoms # sphere\n\n{rows}\n"
    )


def _script(lay: Layout, cfg: dict[str, Any], band_x: tuple[float, float], seed: int) -> str:
    dt = cfg["dt"]
    chunk = max(round(0.1 / dt), 1)
    settle_chunk = max(round(0.5 / dt), 1)
    n_settle = max(math.ceil(cfg["steps_settle"] / settle_chunk), 1)
    n_warm = math.ceil(cfg["steps_warm"] / chunk)
    rec_steps = (cfg["n_frames"] - 1) * cfg["steps_frame"]
    n_rec = math.ceil(rec_steps / chunk)
    d_lo, d_hi = cfg["d_range"]
    setup = setup_commands(lay)
    at = next(i for i, c in enumerate(setup) if c.startswith("region box"))
    lines = [*setup[:at], "read_data dem.data", *setup[at + 2:]]
    lines += [
        f"set type 1 density/disc {_DENSITY!r}",
        "variable tagv atom id",
        "compute maxtag all reduce max v_tagv",
        f"variable area atom PI*radius*radius*(y<{-EXIT_DEPTH!r})",
        "compute outarea all reduce sum v_area",
        f"region below block EDGE EDGE EDGE {-EXIT_DEPTH!r} EDGE EDGE",
        "variable nout equal count(all,below)",
        "variable keper equal ke/atoms",
        f"variable newd atom {d_lo!r}+{d_hi - d_lo!r}*random(0,1,{seed})",
        "thermo_style custom step atoms ke c_maxtag c_outarea",
        "thermo_modify norm no lost error",
        f"thermo {chunk}",
        # settle with the orifice closed: blocks of 0.5 tau until KE/grain < 1e-5
        f"variable s loop {n_settle}",
        "label settle",
        f"run {settle_chunk}",
        'print "settle $(step) ${keper}" append dem.events screen no',
        'if "${keper} < 1e-5" then "jump SELF settled"',
        "next s",
        "jump SELF settle",
        "label settled",
        "variable s delete",
        f"region above block EDGE EDGE {cfg['top']!r} EDGE EDGE EDGE",
        'print "trim $(count(all,above))" append dem.events screen no',
        "delete_atoms region above compress no",
        *open_commands(lay),
        "reset_timestep 0",
    ]
    band_z = (cfg["top"] + 0.5, min(cfg["top"] + 3.5, cfg["top_lid"]))
    lines += _loop("warm", n_warm, chunk, band_x, band_z, lay.d_max, seed)
    lines += [
        "reset_timestep 0",
        f"dump frames all custom {cfg['steps_frame']} dem.dump id x y radius",
        "dump_modify frames sort id format float %.10g",
        'print "record" append dem.events screen no',
    ]
    lines += _loop("rec", n_rec, chunk, band_x, band_z, lay.d_max, seed + 1_000_003)
    # the dump fires at multiples of steps_frame: one more block reaches the last frame
    lines += ["undump frames", 'print "done $(step)" append dem.events screen no']
    return "\n".join(lines) + "\n"


def _loop(name: str, n: int, chunk: int, band_x: tuple[float, float],
          band_z: tuple[float, float], d_max: float, seed: int) -> list[str]:
    if n <= 0:
        return []
    lo, hi = band_x
    return [
        f"variable i{name} loop {n}",
        f"label {name}",
        f"run {chunk}",
        "variable n equal ${nout}",
        'print "exit $(step) ${n} $(c_outarea)" append dem.events screen no',
        f'if "${{n}} == 0" then "jump SELF {name}next"',
        "variable t0 equal $(c_maxtag)",
        "delete_atoms region below compress no",
        f"region band block {lo!r} {hi!r} {band_z[0]!r} {band_z[1]!r} -0.5 0.5",
        f"create_atoms 1 random ${{n}} $({seed}+7919*v_i{name}) band "
        f"overlap {d_max!r} maxtry 500",
        "group fresh id > ${t0}",
        "set group fresh diameter v_newd",
        f"set group fresh density/disc {_DENSITY!r}",
        "group fresh delete",
        "region band delete",
        f"label {name}next",
        f"next i{name}",
        f"jump SELF {name}",
    ]


def input_files(
    lay: Layout, cfg: dict[str, Any], x: np.ndarray, z: np.ndarray, diameter: np.ndarray,
    container: gp.Container, seed: int, work_dir: str | os.PathLike[str],
) -> Path:
    """Write ``dem.in`` and ``dem.data`` into ``work_dir``; return the script's path."""
    folder = Path(work_dir)
    folder.mkdir(parents=True, exist_ok=True)
    lo, hi = (float(b) for b in container.x_bounds(np.array(cfg["top"]), 0.5 * lay.d_max + 0.05))
    (folder / "dem.data").write_text(_data_file(lay, x, z, diameter))
    script = folder / "dem.in"
    script.write_text(_script(lay, cfg, (lo, hi), seed))
    return script


def read_dump(path: str | os.PathLike[str]) -> list[tuple[int, np.ndarray]]:
    """Frames of a LAMMPS text dump with columns ``id x y radius``: ``(step, array)``."""
    frames = []
    with open(path) as fh:
        lines = fh.read().splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("ITEM: TIMESTEP"):
            step = int(lines[i + 1])
            n = int(lines[i + 3])
            start = i + 9
            block = np.array([r.split() for r in lines[start:start + n]], dtype=float)
            frames.append((step, block.reshape(n, 4)))
            i = start + n
        else:
            i += 1
    return frames


def _command(executable: str, ranks: int) -> Sequence[str]:
    lmp = shutil.which(executable) or (executable if Path(executable).is_file() else None)
    if lmp is None:
        msg = (f"parameter 'executable' of model 'dem' must name a LAMMPS executable "
               f"(a path, or a command on PATH), got {executable!r}")
        raise ParameterError(msg)
    base = [lmp, "-in", "dem.in", "-log", "dem.log", "-screen", "none", "-nocite"]
    if ranks == 1:
        return base
    launcher = shutil.which("mpirun") or shutil.which("mpiexec")
    if launcher is None:
        msg = (f"model 'dem': mpi_ranks = {ranks} needs 'mpirun' or 'mpiexec' on PATH "
               "(install an MPI, e.g. pip install mpich)")
        raise DemError(msg)
    return [launcher, "-np", str(ranks), *base]


#: Seconds the LAMMPS process group gets to end after SIGINT before SIGKILL.
_STOP_GRACE = 0.3


def _run(cmd: Sequence[str], cwd: str) -> subprocess.CompletedProcess[str]:
    """Run ``cmd`` in its own process group; on any exception (Ctrl-C) stop the whole group.

    ``mpirun`` and its ranks share the group, so one ``killpg`` reaches every
    rank: SIGINT first, SIGKILL after :data:`_STOP_GRACE` s. The caller's
    temporary folder is removed as the exception unwinds.
    """
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate()
    except BaseException:
        _stop_group(proc)
        raise
    return subprocess.CompletedProcess(list(cmd), proc.returncode, out, err)


def _stop_group(proc: subprocess.Popen[str]) -> None:
    """SIGINT to ``proc``'s process group; SIGKILL to what is left after :data:`_STOP_GRACE` s."""
    pgid = proc.pid
    for sig, grace in ((signal.SIGINT, _STOP_GRACE), (signal.SIGKILL, 1.0)):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pgid, sig)
        end = time.monotonic() + grace
        while time.monotonic() < end:
            proc.poll()  # reap the leader as soon as it ends
            try:
                os.killpg(pgid, 0)
            except (ProcessLookupError, PermissionError):
                return
            time.sleep(0.005)
    proc.wait()


def simulate_external(
    lay: Layout, container: gp.Container, cfg: dict[str, Any], rng: np.random.Generator,
    progress: gp.Progress, offset: int,
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], dict[str, Any]]:
    """One run through an external ``lmp``: same protocol, LAMMPS-side re-insertion."""
    cmd = _command(cfg["executable"], cfg["mpi_ranks"])
    x0, z0, diameter = deposited_fill(container, cfg["top"], cfg["d_range"], rng,
                                      lid=cfg["top_lid"])
    # LAMMPS's Marsaglia generator takes seeds up to 900,000,000; the script adds up to
    # 1,000,003 + 7919 per re-insertion block to this one
    seed = int(rng.integers(1, _SEED_MAX))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="granflow-dem-") as tmp:
        input_files(lay, cfg, x0, z0, diameter, container, seed, tmp)
        proc = _run(cmd, tmp)
        log = Path(tmp, "dem.log")
        text = log.read_text(errors="replace") if log.exists() else ""
        errors = [ln for ln in (text + "\n" + proc.stdout + "\n" + proc.stderr).splitlines()
                  if "ERROR" in ln]
        if proc.returncode != 0 or errors:
            why = errors[0].strip() if errors else (proc.stderr.strip().splitlines() or
                                                     [f"exit status {proc.returncode}"])[-1]
            msg = f"model 'dem': external LAMMPS failed ({' '.join(cmd[:1])}): {why}"
            raise DemError(msg)
        frames = read_dump(Path(tmp, "dem.dump"))
        events = Path(tmp, "dem.events").read_text().splitlines()
    engine_s = time.perf_counter() - t0
    n_frames = cfg["n_frames"]
    want = [k * cfg["steps_frame"] for k in range(n_frames)]
    by_step = {s: a for s, a in frames}
    missing = [s for s in want if s not in by_step]
    if missing:
        msg = f"model 'dem': the external LAMMPS dump lacks frames at steps {missing[:3]}"
        raise DemError(msg)
    tags = np.unique(np.concatenate([by_step[s][:, 0] for s in want])).astype(np.int64)
    slots = tags.size
    rec_x = np.full((n_frames, slots), np.nan)
    rec_z = np.full((n_frames, slots), np.nan)
    rec_r = np.full(slots, np.nan)
    rec_alive = np.zeros((n_frames, slots), dtype=np.bool_)
    for k, s in enumerate(want):
        a = by_step[s]
        j = np.searchsorted(tags, a[:, 0].astype(np.int64))
        rec_x[k, j], rec_z[k, j], rec_alive[k, j] = a[:, 1], a[:, 2], True
        rec_r[j] = a[:, 3]
    rec_id = np.broadcast_to(tags, (n_frames, slots)).copy()
    dia = 2.0 * np.nan_to_num(rec_r, nan=1.0)
    settle = [ln.split() for ln in events if ln.startswith("settle")]
    mark = events.index("record") if "record" in events else len(events)
    exits = [ln.split() for ln in events if ln.startswith("exit")]
    rec_exits = [ln.split() for ln in events[mark:] if ln.startswith("exit")]
    rec_end = (n_frames - 1) * cfg["steps_frame"]
    t_e: list[float] = []
    a_e: list[float] = []
    for e in rec_exits:
        step, n_out, area = int(e[1]), int(e[2]), float(e[3])
        if n_out and step <= rec_end:
            t_e += [step * cfg["dt"]] * n_out
            a_e += [area / n_out] * n_out
    # the warm-up's exits, steps counted from the opening (its last chunk ends the warm-up)
    warm = [ln.split() for ln in events[:mark] if ln.startswith("exit")]
    t_warm = int(warm[-1][1]) * cfg["dt"] if warm else 0.0
    t_open = [int(e[1]) * cfg["dt"] for e in warm for _ in range(int(e[2]))]
    progress.update(offset + cfg["steps_settle"] + cfg["steps_warm"] + rec_end)
    seen_x = np.where(rec_alive, rec_x, np.inf)
    seen_z = np.where(rec_alive, rec_z, np.inf)
    r_all = np.broadcast_to(dia, rec_x.shape)
    trimmed = sum(int(float(ln.split()[1])) for ln in events if ln.startswith("trim"))
    diag = {
        "n": x0.size - trimmed, "settle_time": int(settle[-1][1]) * cfg["dt"] if settle else 0.0,
        "ke": float(settle[-1][2]) if settle else math.nan,
        "reinserted": int(sum(int(e[2]) for e in exits)),
        # create_atoms ... overlap d_max guarantees it; not measured here
        "insert_overlap": math.nan,
        "exit_t": np.asarray(t_e), "exit_area": np.asarray(a_e),
        "t_rec": rec_end * cfg["dt"], "t_warm": t_warm,
        "open_exit_t": np.r_[np.asarray(t_open, dtype=float), np.asarray(t_e) + t_warm],
        "phi": bulk_packing(seen_x, seen_z, dia, container, cfg["top"]),
        "particle_steps": float(x0.size - trimmed) * (cfg["steps_warm"] + rec_end),
        "engine_s": engine_s, "lammps_s": engine_s,
        "trimmed": trimmed,
        "outside": count_outside(rec_x[rec_alive], rec_z[rec_alive], r_all[rec_alive],
                                 container),
    }
    return (rec_x, rec_z, rec_id, rec_alive), diag
