"""A small 2-D granular LAMMPS silo written with LAMMPS's own ``write_dump`` (test helper).

The commands are copied from the ``dem`` backend's contact law and walls
(``plugins/granflow_dem/_lammps.py``: GRANULAR ``gran/hooke/history``, 2-D
disks, ``wall/gran`` side walls, a bottom plate with a slit orifice), but
softer (k_n = 1e4 m g/d, dt = 4e-4 tau) to keep the run short. Units lj with
d = m = g = 1: lengths in grain diameters, time in tau = sqrt(d/g). Grains
that fall through the orifice are deleted (never re-inserted), so every atom
id is one grain's whole track. Each frame is written by ``write_dump all
custom FILE id type x y modify append yes``, a LAMMPS custom dump.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Silo width, orifice width (d), fill columns and rows.
WIDTH, ORIFICE, COLUMNS, ROWS = 20.0, 6.0, 17, 36
#: Time step, settling time and frame interval (tau); recorded frames.
DT, SETTLE_TAU, FRAME_TAU, FRAMES = 4e-4, 15.0, 0.1, 300
#: Grains below this height (d) are deleted before each frame.
EXIT = -0.4


def run(path: Path, lammps: type, seed: int = 7) -> dict[str, float]:
    """Fill, settle, open and record ``FRAMES`` frames to ``path``; diagnostics out."""
    rng = np.random.default_rng(seed)
    half = WIDTH / 2
    k_n, gam = 1.0e4, 50.0
    law = f"{k_n!r} {2 / 7 * k_n!r} {gam!r} {gam / 2!r} 0.5 1"
    lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    lmp.commands_list([
        "units lj", "dimension 2", "boundary f f p", "atom_style sphere",
        "atom_modify map array",
        f"region box block {-half - 1!r} {half + 1!r} -8 {ROWS * 1.2 + 4!r} -0.5 0.5",
        "create_box 1 box", "comm_modify vel yes",
        f"pair_style gran/hooke/history {law}", "pair_coeff * *",
        "neighbor 0.33 bin", "neigh_modify delay 0 every 1 check yes",
        f"timestep {DT!r}", "fix grav all gravity 1.0 vector 0 -1 0",
        "fix integ all nve/sphere disc", "fix e2d all enforce2d",
        f"fix side all wall/gran hooke/history {law} xplane {-half!r} {half!r}",
        f"region cover block {-half - 2!r} {half + 2!r} -1 0 EDGE EDGE side out",
        f"fix cover all wall/gran/region hooke/history {law} region cover",
    ])
    pitch = (WIDTH - 1.2) / (COLUMNS - 0.5)
    cmds = []
    n = 0
    for j in range(ROWS):
        for i in range(COLUMNS):
            x = -half + 0.6 + (i + 0.5 * (j % 2)) * pitch
            y = 0.6 + 1.15 * j
            n += 1
            cmds += [f"create_atoms 1 single {x!r} {y!r} 0",
                     f"set atom {n} diameter {rng.uniform(0.9, 1.1)!r}"]
    cmds += ["set group all density 1.2732395447351628",  # m = (d_i/d)^2 for disks
             f"run {round(SETTLE_TAU / DT)}"]
    lmp.commands_list(cmds)
    lmp.commands_list([
        "unfix cover",
        f"region plateL block {-half - 2!r} {-ORIFICE / 2!r} -1 0 EDGE EDGE side out",
        f"region plateR block {ORIFICE / 2!r} {half + 2!r} -1 0 EDGE EDGE side out",
        f"fix plateL all wall/gran/region hooke/history {law} region plateL",
        f"fix plateR all wall/gran/region hooke/history {law} region plateR",
        f"region gone block EDGE EDGE EDGE {EXIT!r} EDGE EDGE",
        f"run {round(2.0 / DT)}",  # warm up: the flow starts
        "delete_atoms region gone compress no",
    ])
    steps = round(FRAME_TAU / DT)
    for k in range(FRAMES):
        if k:
            lmp.commands_list([f"run {steps} post no", "delete_atoms region gone compress no"])
        lmp.command(f"write_dump all custom {path} id type x y modify append yes")
    left = int(lmp.get_natoms())
    lmp.close()
    return {"n": float(n), "left": float(left)}
