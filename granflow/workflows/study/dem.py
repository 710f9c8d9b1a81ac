"""The study's opt-in DEM section (``granflow study --dem``): the paper's claims against DEM.

:func:`run_dem` simulates, with the ``dem`` backend (LAMMPS) and nothing about
the flow imposed, a silo at least 40 d wide and tall enough for the plug
region, a 60 degree hopper of the same width and orifice, and silos of
several orifice widths; it measures what the paper's claims are about (b(z)
near the orifice, b from ``<x^2>_v``, particle diffusion in the plug, the
flow rate against angle and orifice, joint fits of a constant b and of the
nonlinear model with Phi measured from local b) and checks that the discharge
was steady: each run's drift, when its flux history reached the recorded level
(:func:`steady_after`), and in the silo the grains crossing every height per
second against those leaving (:func:`row_number_flux`; the grain flux is
conserved at every height, while ``integral v dx`` at the bulk packing is not
where the packing dilates near the orifice, PHYSICS.md). The numbers go to
``res.dem``; the verdicts and the markdown are
:mod:`granflow.workflows.study.dem_report`.
:func:`_dem_rows` gives the summary table's rows; :func:`dem_b_trend` the
weighted line through b(z).

Cost: LAMMPS takes about 1e-7 s per particle-step on one free core (PHYSICS.md's
56-91 ns measured; about 2e-7 s of CPU with five jobs on two cores); the
``full`` settings are about 2,700 + 2,200 + 4 x 1,300 disks for 1.3, 0.8 and
0.6 s of simulated time (plus about 8 tau of settling each) at dt = 2e-4 tau,
run on ``res.config.workers`` processes. The steady state is reached within
about 0.1 s of the opening because the pile starts as deposited grain by grain
(the re-inserted grains' packing), not from a settled lattice.

The parts: the settings and scenes (:mod:`~granflow.workflows.study._dem_settings`),
the runs (:mod:`~granflow.workflows.study._dem_runs`), the silo's measurements
(:mod:`~granflow.workflows.study._dem_silo`), the flow rates and each run's steady
state (:mod:`~granflow.workflows.study._dem_rates`); their public names stay
importable from here.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any

from granflow.core.progress import Progress
from granflow.workflows.study._dem_claims import claims
from granflow.workflows.study._dem_rates import STEADY_ALPHA, steady_after
from granflow.workflows.study._dem_runs import _run, _silent
from granflow.workflows.study._dem_settings import DEM_SETTINGS, FIT_TOL, _tasks
from granflow.workflows.study._dem_silo import _analyse, row_number_flux
from granflow.workflows.study._dem_verdicts import dem_b_trend
from granflow.workflows.study.config import StudyResult

__all__ = ["DEM_SETTINGS", "FIT_TOL", "STEADY_ALPHA", "dem_b_trend", "row_number_flux", "run_dem",
           "steady_after"]


def run_dem(
    res: StudyResult,
    seed: int,
    say: Callable[[str], None],
    *,
    stage: Callable[..., contextlib.AbstractContextManager[Progress]] | None = None,
) -> None:
    """The DEM section: fill ``res.dem``, ``res.datasets`` and ``res.results``.

    Through ``granflow.solve(model="dem")`` (like any user; the core never
    imports the backend). Every number is measured. ``say(message)`` receives
    one line per simulation; ``stage(label, total, unit, done)``, when given,
    is a context manager yielding the :class:`~granflow.core.progress.Progress`
    that the runs advance by their simulated time.
    """
    from granflow.plugin.catalog import models as installed

    st = DEM_SETTINGS.get(res.config.name, DEM_SETTINGS["quick"])
    models = installed()
    why = ("the 'dem' backend is not installed (pip install granflow[dem])" if "dem" not in models
           else models["dem"].unavailable_reason())
    if why is not None:
        res.dem = {"skipped": why}
        say(f"DEM section skipped: {why}")
        return
    tasks = _tasks(st, seed)
    total = sum(t["warmup"] + t["duration"] for t in tasks)
    t0 = time.perf_counter()
    with (stage or _silent)("DEM", total, "s simulated", f"{len(tasks)} runs") as bar:
        out = _run(tasks, int(getattr(res.config, "workers", 1)), say, bar)
    if "error" in out["silo"]:
        res.dem = {"skipped": f"the DEM silo run failed: {out['silo']['error']}"}
        say(f"DEM section skipped: {res.dem['skipped']}")
        return
    g: dict[str, Any] = {"settings": dict(st), "wall_s": time.perf_counter() - t0,
                         "warnings": [w for o in out.values() for w in o["warnings"]]}
    _analyse(res, st, out, g)
    res.dem = g


def _dem_rows(res: StudyResult) -> list[dict[str, str]]:
    """Summary rows of the DEM section: one per claim of the paper, with its verdict."""
    from granflow.workflows.study.summary import _row

    g = res.dem
    if "skipped" in g:
        return [_row("DEM (granflow study --dem)", "-", f"skipped: {g['skipped']}", "n/a")]
    return [_row(f"DEM: {c.claim}", c.paper, f"{c.measured} -> {c.verdict}", "measured",
                 c.test) for c in claims(g)]
