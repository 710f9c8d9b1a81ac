"""Running the study's simulations: the tasks, their worker processes, thinned tracks.

Each :class:`_Task` is one ``solve`` call (several runs of one geometry and
backend); :func:`_run_tasks` runs them in :attr:`StudyConfig.workers` worker
processes, longest first, and :func:`_solve_task` bins each one's field and,
for the silo runs, keeps the tracks (thinned to every k-th particle when
large) and the plug-region diffusion. :class:`_StageLog` writes the study's
stage lines and makes the live reporter (:class:`~granflow.core.progress.Progress`)
of each long stage.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import xarray as xr

from granflow.core.progress import Progress, format_seconds
from granflow.exceptions import GranflowError
from granflow.workflows.study.config import StudyConfig

__all__: list[str] = []


# ----------------------------------------------------------------- progress
class _StageLog:
    """The study's stage lines on stderr, and the live reporter of each long stage.

    Called with a message, it writes one line ``granflow study [  12.3 s] message``
    (nothing when disabled). :meth:`stage` opens a
    :class:`~granflow.core.progress.Progress` for a long stage: a live line
    on a terminal, silent otherwise (logs keep exactly the stage lines) and
    when disabled; a stage line written meanwhile first clears the live line.
    """

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self._live: Progress | None = None

    def __call__(self, message: str) -> None:
        if not self.enabled:
            return
        line = f"granflow study [{time.perf_counter() - self.t0:6.1f} s] {message}"
        if self._live is not None:
            self._live.write(line)  # above the live line of the running stage
        else:
            sys.stderr.write(line + "\n")
            sys.stderr.flush()

    @contextlib.contextmanager
    def stage(self, label: str, total: float, unit: str = "",
              done: str = "done") -> Iterator[Progress]:
        """The reporter of one long stage (``granflow study <label>:  42.0% ...``).

        Closed when the stage ends, with the line ``granflow study <label>: <done> in 12.3 s``
        (on a terminal only, like the live line).
        """
        bar = Progress(f"granflow study {label}", total, unit=unit,
                       enabled=None if self.enabled else False)
        self._live = bar
        bar.update(0.0)
        try:
            yield bar
        except BaseException:
            self._live = None
            bar.close()
            raise
        self._live = None
        bar.close(f"{done} in {format_seconds(bar.elapsed)}")


# -------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class _Task:
    key: str
    kind: str  # "silo" | "hopper"
    orifice: float | None
    angle: float
    model: str
    params: dict[str, Any]
    keep_tracks: bool
    cost: float


def _plug_window(d: float) -> tuple[float, float, float, float]:
    """The plug region where particle diffusion is measured (m)."""
    return (-15.0 * d, 15.0 * d, 100.0 * d, 160.0 * d)


def _scene(kind: str, orifice: float | None, angle: float) -> Any:
    from granflow.core.presets import choi2005

    return choi2005(kind, orifice=orifice, angle=angle, observables=("tracks",))


def _thin(tracks: xr.Dataset, max_elements: int) -> xr.Dataset:
    """Every k-th particle so that ``run x particle x time <= max_elements``."""
    n = int(np.prod([tracks.sizes[d] for d in tracks["x"].dims]))
    k = max(1, math.ceil(n / max(max_elements, 1)))
    out = tracks.isel(particle=slice(None, None, k)) if k > 1 else tracks
    out = out.copy()
    out.attrs["granflow_thinned_every"] = int(k)
    out.attrs["granflow_thinned_note"] = (
        f"every {k}-th particle of the simulated tracks is stored (archive size); "
        "fields and diffusion results were computed from all of them"
    )
    return out


def _solve_task(task: _Task, max_elements: int) -> dict[str, Any]:
    """Simulate one task, bin its field; keep (thinned) tracks and diffusion if asked."""
    from granflow.analysis import tracks as gt
    from granflow.plugin.solve import solve

    scene = _scene(task.kind, task.orifice, task.angle)
    t0 = time.perf_counter()
    tr = solve(scene, model=task.model, **task.params)
    t_solve = time.perf_counter() - t0
    fld = gt.to_field(tr)
    out: dict[str, Any] = {"key": task.key, "field": fld, "solve_s": t_solve,
                           "attrs": dict(tr.attrs), "tracks": None, "diffusion": None}
    if task.keep_tracks:
        d = scene.grain_diameter
        runs = int(tr.sizes.get("run", 1))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                # the mean flow held out from each step's own block (no self-bias;
                # the tracks' own field biased Pe_x about 9 % high)
                out["diffusion"] = gt.diffusion(
                    tr, window=_plug_window(d),
                    **({"resample": "run"} if runs >= 3 else {}))
        except GranflowError as exc:
            out["diffusion_error"] = str(exc)
        out["tracks"] = _thin(tr, max_elements)
    out["total_s"] = time.perf_counter() - t0
    return out


def _tasks(cfg: StudyConfig, seed: int) -> list[_Task]:
    from granflow.core.presets import CHOI2005, beverloo_flow_rate

    d = CHOI2005["grain_diameter"]
    common = {"frame_rate": cfg.frame_rate, "warmup": cfg.warmup}
    q16 = beverloo_flow_rate(CHOI2005["silo_orifice"], d)
    tasks = [
        _Task("silo_W16", "silo", None, 0.0, "spot",
              {**common, "duration": cfg.duration, "runs": cfg.runs}, True,
              cfg.runs * (cfg.duration + cfg.warmup) * 36.0),
    ]
    for angle in cfg.angles:
        q = beverloo_flow_rate(CHOI2005["hopper_orifice"], d, angle)
        tasks.append(_Task(f"hopper{angle:g}", "hopper", None, float(angle), "spot",
                           {**common, "duration": cfg.duration, "runs": cfg.runs}, False,
                           cfg.runs * (cfg.duration + cfg.warmup) * 36.0 * 1.6 * q / q16))
    for W in cfg.flow_orifices:
        if abs(W - CHOI2005["silo_orifice"]) < 1e-9:
            continue
        q = beverloo_flow_rate(W, d)
        tasks.append(_Task(f"silo_W{W * 1e3:g}", "silo", float(W), 0.0, "spot",
                           {**common, "duration": cfg.flow_duration, "runs": cfg.flow_runs},
                           False,
                           cfg.flow_runs * (cfg.flow_duration + cfg.warmup) * 36.0 * q / q16))
    tasks.append(_Task("void_silo_W16", "silo", None, 0.0, "void",
                       {"variant": "offlattice", "frame_rate": cfg.frame_rate,
                        "duration": cfg.void_duration, "warmup": cfg.void_warmup, "runs": 1},
                       True, 2.0 * (cfg.void_duration + cfg.void_warmup)))
    ss = np.random.SeedSequence(seed)
    seeds = [int(s.generate_state(1, dtype=np.uint32)[0]) for s in ss.spawn(len(tasks))]
    tasks = [replace(t, params={**t.params, "seed": s}) for t, s in zip(tasks, seeds, strict=True)]
    return sorted(tasks, key=lambda t: -t.cost)  # longest first: balances the workers


def _run_tasks(tasks: list[_Task], cfg: StudyConfig, say: Callable[[str], None],
               bar: Progress | None = None) -> dict[str, dict[str, Any]]:
    """Run ``tasks`` (one stage line each); ``bar`` advances by each finished task's cost."""
    def describe(res: dict[str, Any], task: _Task) -> str:
        p = task.params
        return (f"{task.model} {task.key}: {p['runs']} run(s) x {p['duration']:g} s recorded "
                f"(+{p['warmup']:g} s warm-up) simulated in {res['solve_s']:.1f} s wall")

    done: dict[str, dict[str, Any]] = {}
    by_key = {t.key: t for t in tasks}
    if cfg.workers <= 1:
        for task in tasks:
            res = _solve_task(task, cfg.max_track_elements)
            done[task.key] = res
            say(describe(res, task))
            if bar is not None:
                bar.advance(task.cost)
        return done
    import multiprocessing as mp

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    # fork where the platform has it: the workers only simulate, and a script
    # calling run_study need not guard itself with ``if __name__ == "__main__"``
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    # a multiprocessing pool rather than concurrent.futures: on Ctrl-C (or any
    # error) terminate() stops the running simulations at once, where an
    # executor's shutdown would wait for every queued task to finish
    pool = mp.get_context(method).Pool(processes=min(cfg.workers, len(tasks)))
    try:
        jobs = [(t, cfg.max_track_elements) for t in tasks]
        for res in pool.imap_unordered(_solve_job, jobs):
            done[res["key"]] = res
            say(describe(res, by_key[res["key"]]))
            if bar is not None:
                bar.advance(by_key[res["key"]].cost)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return done


def _solve_job(job: tuple[_Task, int]) -> dict[str, Any]:
    """:func:`_solve_task` on one ``(task, max_elements)`` pair (a pool worker's call)."""
    return _solve_task(*job)

