"""One run of the ``dem`` backend on the ``lammps`` Python module (reduced units).

:func:`_simulate` fills the container (a pile deposited grain by grain,
:func:`granflow_dem._fill.deposited_fill`), settles it with the orifice
closed, trims what stands above the fill height, opens the orifice, warms up
and records the frames, re-inserting the grains that leave
(:func:`granflow_dem._fill.reinsert`); the protocol is described in
:mod:`granflow_dem.model`.  The external-executable engine is
:mod:`granflow_dem._external`.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from granflow.numerics import particles as gp
from granflow_dem._fill import deposited_fill, reinsert
from granflow_dem._measure import bulk_packing, count_outside

#: Settling stops once the mean kinetic energy per grain is below this (m g d).
_KE_SETTLED = 1e-5
#: Re-insertion check interval (tau).
_CHUNK_TAU = 0.1


def _simulate(
    lay: Any, container: gp.Container, cfg: dict[str, Any], rng: np.random.Generator,
    progress: gp.Progress, offset: int,
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], dict[str, Any]]:
    """One run on the Python-module engine: fill, settle, open, warm up, record."""
    from granflow_dem._lammps import EXIT_DEPTH, DemError, PythonEngine, open_commands

    x0, z0, diameter = deposited_fill(container, cfg["top"], cfg["d_range"], rng,
                                      lid=cfg["top_lid"])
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
        # above the fill height: delete the grains above it in the running engine,
        # so the free surface starts at the fill height while every other grain
        # keeps its velocity, spin and tangential contact history
        x, z, _, _ = engine.state()
        keep = z <= cfg["top"]
        if not keep.all():
            engine.delete(np.flatnonzero(~keep))
            diameter = diameter[keep]
            n = int(diameter.size)
            if engine.n != n:
                msg = f"model 'dem': trimming left {engine.n} grains in LAMMPS, expected {n}"
                raise DemError(msg)
        trimmed = int(np.count_nonzero(~keep))
        engine.command_list(open_commands(lay))
        tid = np.arange(n, dtype=np.int64)
        state = {"next_id": n, "reinserted": 0, "overlap": -math.inf, "step": 0}
        lid = cfg["top_lid"]
        chunk = max(round(_CHUNK_TAU / cfg["dt"]), 1)
        exits_t: list[float] = []
        exits_a: list[float] = []

        def advance(steps: int) -> None:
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
                    # every exit from the opening on (the warm-up's too: the flux
                    # against time shows whether the discharge became steady)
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

        advance(cfg["steps_warm"])
        warm_end = state["step"]
        n_frames = cfg["n_frames"]
        rec_x = np.empty((n_frames, n))
        rec_z = np.empty((n_frames, n))
        rec_id = np.empty((n_frames, n), dtype=np.int64)
        rec_alive = np.ones((n_frames, n), dtype=np.bool_)
        for k in range(n_frames):
            if k:
                advance(cfg["steps_frame"])
            x, z, _, _ = engine.state()
            rec_x[k], rec_z[k], rec_id[k] = x, z, tid
            rec_alive[k] = z >= -EXIT_DEPTH
        particle_steps += n * state["step"]
    finally:
        lammps_s = engine.run_seconds
        engine.close()
    outside = count_outside(rec_x, rec_z, diameter, container)
    t_rec = (state["step"] - warm_end) * cfg["dt"]
    t_all = np.asarray(exits_t)
    a_all = np.asarray(exits_a)
    rec = t_all > warm_end * cfg["dt"]
    diag = {
        "n": n, "settle_time": settled_steps * cfg["dt"], "ke": ke,
        "reinserted": state["reinserted"], "insert_overlap": state["overlap"],
        "exit_t": t_all[rec] - warm_end * cfg["dt"], "exit_area": a_all[rec],
        # exit times from the opening of the orifice, warm-up included (tau)
        "open_exit_t": t_all, "t_open": state["step"] * cfg["dt"],
        "t_warm": warm_end * cfg["dt"],
        "t_rec": t_rec, "phi": bulk_packing(rec_x, rec_z, diameter, container, cfg["top"]),
        "particle_steps": particle_steps, "engine_s": time.perf_counter() - t_engine,
        "lammps_s": lammps_s, "outside": outside, "trimmed": trimmed,
    }
    return (rec_x, rec_z, rec_id, rec_alive), diag
