"""A small 2-D silo run by the ``dem`` backend's LAMMPS engine, written by LAMMPS's ``dump``.

Test helper of ``test_end_to_end_lammps.py``. The simulation is the ``dem``
backend's own: its parameters and their conversion to time steps
(:class:`granflow_dem.model.DemModel`), its container, contact law and walls
(:class:`granflow_dem._lammps.Layout`, built by the backend from the scene),
its fill (:func:`granflow_dem._fill.deposited_fill`, a pile deposited grain
by grain with the orifice closed) and its engine
(:class:`granflow_dem._lammps.PythonEngine`, which issues the backend's
``setup_commands`` and, here, ``open_commands``). Only the recording is
different, as a user of the engine would write it: LAMMPS itself writes the
frames with ``dump ... custom ... id type x y`` (given to the engine as a
command), and grains that fall ``EXIT_DEPTH`` below the orifice are deleted
(:meth:`PythonEngine.delete`), never re-inserted, so the column drains and
every atom id is one grain's whole track (the backend re-inserts a leaving
grain by moving it, under the same LAMMPS tag, which in a dump would make
one id jump from the orifice to the top of the pile). The dump holds only
the grains above ``EXIT`` (``dump_modify thresh``), the part of the jet a
camera under the orifice plane would still see.

Units: LAMMPS ``units lj`` with ``d = m = g = 1``, as the backend runs:
lengths in grain diameters, time in ``tau = sqrt(d / g)``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

import granflow

#: Silo width, orifice width, container height (d); the fill height (d).
WIDTH, ORIFICE, HEIGHT, TOP = 20.0, 6.0, 45.0, 29.0
#: Frame interval, recorded frames, warm-up and longest settling time (tau).
FRAME_TAU, FRAMES, WARM_TAU, SETTLE_TAU = 0.1, 300, 2.0, 15.0
#: The dump holds the grains above this height (d).
EXIT = -0.4
#: Settling stops once the mean kinetic energy per grain is below this (m g d), as
#: in the backend; checked every ``SETTLE_CHUNK_TAU``.
KE_SETTLED, SETTLE_CHUNK_TAU = 1e-5, 0.5
#: The contact law and time step, as ``dem`` backend parameters: its law
#: (gran/hooke/history, k_t = 2/7 k_n, gamma_t = gamma_n / 2, friction 0.5)
#: with softer springs (k_n in m g / d, dt in tau) to keep the run short.
PARAMS: dict[str, Any] = {"k_n": 1e4, "dt": 4e-4}


def scene(d: float, flow_rate: float) -> granflow.Scene:
    """The silo in SI for grain diameter ``d`` (m) and a stated ``flow_rate`` (m2 s-1)."""
    return granflow.Scene(granflow.Silo(WIDTH * d, ORIFICE * d, HEIGHT * d), d, flow_rate,
                          observables=("tracks",))


def backend_config(silo: granflow.Scene, seed: int) -> tuple[Any, dict[str, Any], Any]:
    """The backend, its checked configuration (steps per frame, ...) and its ``Layout``."""
    from granflow_dem.model import DemModel, G

    tau = math.sqrt(silo.grain_diameter / G)
    backend = DemModel()
    params = backend.check_params({
        **PARAMS, "seed": seed, "frame_rate": 1.0 / (FRAME_TAU * tau),
        "duration": (FRAMES - 1) * FRAME_TAU * tau, "warmup": WARM_TAU * tau,
        "settle": SETTLE_TAU * tau,
    })
    cfg = backend._config(silo, params)
    return backend, cfg, backend._layout(silo, cfg)


def run(path: Path, silo: granflow.Scene, seed: int = 7) -> dict[str, float]:
    """Fill, settle, open, warm up and record ``FRAMES`` frames into the dump ``path``.

    Returns diagnostics: grains filled ``n``, grains ``left`` at the end,
    the settling time ``settle_tau``, and the timestep of the first frame
    ``first_step``.
    """
    from granflow_dem._fill import _reduced_container, deposited_fill
    from granflow_dem._lammps import EXIT_DEPTH, PythonEngine, open_commands

    _, cfg, lay = backend_config(silo, seed)
    if cfg["n_frames"] != FRAMES:
        msg = f"the backend makes {cfg['n_frames']} frames of the recording, expected {FRAMES}"
        raise AssertionError(msg)
    rng = np.random.default_rng(seed)
    x0, z0, diameter = deposited_fill(_reduced_container(silo), TOP, cfg["d_range"], rng,
                                      lid=cfg["top_lid"])
    engine = PythonEngine(lay, x0, z0, diameter)
    try:
        chunk = max(round(SETTLE_CHUNK_TAU / cfg["dt"]), 1)
        settled = 0
        while settled < cfg["steps_settle"]:
            engine.run(chunk)
            settled += chunk
            _, _, vx, vz = engine.state()
            if 0.5 * np.mean(diameter**2 * (vx**2 + vz**2)) < KE_SETTLED:
                break
        engine.command_list([*open_commands(lay), "reset_timestep 0"])
        steps = cfg["steps_frame"]

        def advance(n_steps: int) -> None:
            for _ in range(n_steps // steps):
                engine.run(steps)
                z = engine.state()[1]
                engine.delete(np.flatnonzero(z < -EXIT_DEPTH))

        warm = steps * round(cfg["steps_warm"] / steps)  # frames at multiples of ``steps``
        advance(warm)
        # LAMMPS writes a frame at the start of the next run and every ``steps`` steps
        engine.command_list([
            f"dump frames all custom {steps} {path} id type x y",
            f"dump_modify frames sort id thresh y > {EXIT!r}",
        ])
        advance((FRAMES - 1) * steps)
        engine.command_list(["undump frames"])
        left = engine.n
    finally:
        engine.close()
    return {"n": float(x0.size), "left": float(left), "settle_tau": settled * cfg["dt"],
            "first_step": float(warm)}
