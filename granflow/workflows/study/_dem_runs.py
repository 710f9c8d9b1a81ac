"""Running the DEM section's simulations: one ``granflow.solve(model="dem")`` per task.

:func:`_run` runs the tasks of :func:`granflow.workflows.study._dem_settings._tasks`
in order on ``workers`` processes (Ctrl-C stops all), one line per finished
run; :func:`_simulate` is one run (a pool worker's call): a run that fails is
recorded with its error and the attributes of :data:`_FAILED`, not raised.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from typing import Any

from granflow.core.progress import Progress
from granflow.exceptions import GranflowError, GranflowWarning

__all__: list[str] = []


@contextlib.contextmanager
def _silent(label: str, total: float, unit: str = "", done: str = "") -> Iterator[Progress]:
    yield Progress(label, total, unit=unit, enabled=False)


def _simulate(task: dict[str, Any]) -> dict[str, Any]:
    """One DEM run (a pool worker's call): tracks or only the attributes, and its warnings."""
    from granflow.plugin.solve import solve

    t0 = time.perf_counter()
    c0 = time.process_time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GranflowWarning)
        try:
            ds = solve(task["scene"], model="dem", seed=task["seed"], warmup=task["warmup"],
                       duration=task["duration"], **task["params"])
        except GranflowError as exc:
            # one failed run (a clog filling the container, LAMMPS lost atoms) is a
            # missing value in the section, stated, not the end of the study
            return {"key": task["key"], "tracks": None, "attrs": _FAILED, "error": str(exc),
                    "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                    "warnings": [f"{task['key']} failed: {exc}"]}
    return {"key": task["key"], "tracks": ds if task["tracks"] else None,
            "attrs": dict(ds.attrs), "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0,
            "warnings": [f"{task['key']}: {w.message}" for w in caught]}


#: The attributes of a run that failed: no flow measured.
_FAILED: dict[str, Any] = {"dem_grains": 0, "dem_flow_rate": math.nan,
                           "dem_flow_rate_err": math.nan, "dem_clogged": 1,
                           "dem_flux_drift": math.nan, "dem_flux_drift_err": math.nan,
                           "dem_steady": 0}


def _run(tasks: list[dict[str, Any]], workers: int, say: Callable[[str], None],
         bar: Progress) -> dict[str, dict[str, Any]]:
    """Run the simulations in order (largest first) on ``workers`` processes (Ctrl-C stops all).

    Workers see a stderr that is not a terminal: the backend's own progress
    line stays off, the study's stage line is the only live one.
    """
    out: dict[str, dict[str, Any]] = {}
    by_key = {t["key"]: t for t in tasks}

    def done(r: dict[str, Any]) -> None:
        t, a = by_key[r["key"]], r["attrs"]
        out[r["key"]] = r
        say(f"dem {r['key']}: {a['dem_grains']} disks, Q = {a['dem_flow_rate']:.4g} +- "
            f"{a['dem_flow_rate_err']:.2g} m2/s, {t['warmup']:g} + {t['duration']:g} s "
            f"simulated in {r['wall_s']:.0f} s wall ({r['cpu_s']:.0f} s CPU)")
        bar.advance(t["warmup"] + t["duration"])

    from granflow.workflows.study.running import _NoTerminal, _quiet_worker

    if workers <= 1 or len(tasks) == 1:
        for t in tasks:
            real = sys.stderr
            sys.stderr = _NoTerminal(real)
            try:
                r = _simulate(t)
            finally:
                sys.stderr = real
            done(r)
        return out
    import multiprocessing as mp

    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    pool = mp.get_context(method).Pool(processes=min(workers, len(tasks)),
                                       initializer=_quiet_worker)
    try:
        for r in pool.imap_unordered(_simulate, tasks):
            done(r)
        pool.close()
    except BaseException:
        pool.terminate()  # Ctrl-C or an error: stop every running simulation at once
        raise
    finally:
        pool.join()
    return out
