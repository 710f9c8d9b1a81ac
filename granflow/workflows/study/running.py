"""Running the study's simulations: the tasks, their worker processes, thinned tracks.

Each :class:`_Task` is one ``solve`` call (several runs of one geometry and
backend); :func:`_run_tasks` runs them in :attr:`StudyConfig.workers` worker
processes, longest first, and :func:`_solve_task` bins each one's field and,
for the silo runs, keeps the tracks (thinned to every k-th particle when
large) and the plug-region diffusion. :class:`_StageLog` writes the study's
stage lines and makes the live reporter (:class:`~granflow.core.progress.Progress`)
of each long stage. On a fresh install each numba kernel set (the packing,
the spot kernels, the kinematic fits) is compiled by one process only while the
others wait for numba's cache (:mod:`~granflow.workflows.study.compiling`).
The tasks' estimated costs (their order) are in
:mod:`~granflow.workflows.study.costs`, their scenes and recorded windows in
:mod:`~granflow.workflows.study.windows`.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import xarray as xr

from granflow.core.progress import Progress, format_seconds
from granflow.exceptions import GranflowError
from granflow.workflows.study.compiling import WARM, compile_once, install_gates, warm_and_open
from granflow.workflows.study.config import StudyConfig
from granflow.workflows.study.costs import _VOID_S_PER_SIM_S, _task_cost
from granflow.workflows.study.windows import _plug_window, _scene, _silo_top, _window_top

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
    """One ``solve`` call and what the worker computes from it.

    ``top`` is the height of the recorded window (m; ``None``: the paper's
    50 cm camera window); ``analyse`` is ``"geometry"`` (fits, variance,
    local b, Q: :func:`~granflow.workflows.study.analysis._analyse_geometry`)
    or ``"flow"`` (Q only); ``cost`` the estimated CPU seconds
    (:func:`~granflow.workflows.study.costs._task_cost`).
    """

    key: str
    kind: str  # "silo" | "hopper"
    orifice: float | None
    angle: float
    model: str
    params: dict[str, Any]
    keep_tracks: bool
    cost: float
    top: float | None = None
    analyse: str = "geometry"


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
    """Simulate one task, bin and analyse its field; keep tracks and diffusion if asked.

    Warnings raised meanwhile are recorded (``out["warnings"]``, for the
    report and the stage lines) rather than printed from the worker.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = _solve_task_quietly(task, max_elements)
    out["warnings"] = list(dict.fromkeys(f"{w.category.__name__}: {w.message}"
                                         for w in caught
                                         if not issubclass(w.category, DeprecationWarning)))
    return out


def _solve_task_quietly(task: _Task, max_elements: int) -> dict[str, Any]:
    from granflow.analysis import tracks as gt
    from granflow.core.presets import CHOI2005
    from granflow.plugin.solve import solve
    from granflow.workflows.study.analysis import _analyse_flow, _analyse_geometry

    scene = _scene(task.kind, task.orifice, task.angle, task.top)
    t0, c0 = time.perf_counter(), time.process_time()
    compile_once("packing")  # every particle backend starts from a random packing
    if task.model == "spot":
        compile_once("spot")
    tr = solve(scene, model=task.model, **task.params)
    t_solve, c_solve = time.perf_counter() - t0, time.process_time() - c0
    compile_once("kinematic")  # the fits' kernels: compiled by the parent (_run_tasks)
    t1, c1 = time.perf_counter(), time.process_time()
    fld = gt.to_field(tr)  # the field and its analysis count as the task's "fit" part
    out: dict[str, Any] = {"key": task.key, "field": fld, "solve_s": t_solve,
                           "solve_cpu_s": c_solve, "attrs": dict(tr.attrs), "tracks": None,
                           "diffusion": None}
    if task.analyse == "geometry":
        out["analysis"] = _analyse_geometry(task.key, fld, scene.grain_diameter,
                                            CHOI2005["z1"], CHOI2005["z2"])
    else:
        out["analysis"] = _analyse_flow(task.key, fld)
    out["fit_s"], out["fit_cpu_s"] = time.perf_counter() - t1, time.process_time() - c1
    out["diffusion_s"] = out["diffusion_cpu_s"] = 0.0
    if task.keep_tracks:
        t2, c2 = time.perf_counter(), time.process_time()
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
        out["diffusion_s"] = time.perf_counter() - t2
        out["diffusion_cpu_s"] = time.process_time() - c2
    out["total_s"] = time.perf_counter() - t0
    out["total_cpu_s"] = time.process_time() - c0
    return out


def _tasks(cfg: StudyConfig, seed: int) -> list[_Task]:
    """The study's simulations, longest first (balances the workers)."""
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    H = CHOI2005["window_height"]
    common = {"frame_rate": cfg.frame_rate, "warmup": cfg.warmup}
    main = {**common, "duration": cfg.duration, "runs": cfg.runs}
    t_main = cfg.duration + cfg.warmup
    silo_top = _silo_top(d) if cfg.short_windows else None
    tasks = [_Task("silo_W16", "silo", None, 0.0, "spot", main, True,
                   _task_cost("silo_W16", "silo", CHOI2005["silo_orifice"], 0.0,
                              silo_top or H, cfg.runs, t_main, cfg.short_windows), silo_top)]
    for angle in cfg.angles:
        top = _window_top("hopper", angle, d) if cfg.short_windows else None
        key = f"hopper{angle:g}"
        tasks.append(_Task(key, "hopper", None, float(angle), "spot", main,
                           False, _task_cost(key, "hopper", CHOI2005["hopper_orifice"], angle,
                                             top or H, cfg.runs, t_main, cfg.short_windows),
                           top))
    for W in cfg.flow_orifices:
        if abs(W - CHOI2005["silo_orifice"]) < 1e-9:
            continue
        top = _window_top("silo", 0.0, d, "flow") if cfg.short_windows else None
        key = f"silo_W{W * 1e3:g}"
        tasks.append(_Task(key, "silo", float(W), 0.0, "spot",
                           {**common, "duration": cfg.flow_duration, "runs": cfg.flow_runs},
                           False, _task_cost(key, "silo", W, 0.0, top or H, cfg.flow_runs,
                                             cfg.flow_duration + cfg.warmup, cfg.short_windows),
                           top, "flow"))
    tasks.append(_Task("void_silo_W16", "silo", None, 0.0, "void",
                       {"variant": "offlattice", "frame_rate": cfg.frame_rate,
                        "duration": cfg.void_duration, "warmup": cfg.void_warmup, "runs": 1},
                       True, _VOID_S_PER_SIM_S * (cfg.void_duration + cfg.void_warmup)))
    ss = np.random.SeedSequence(seed)
    seeds = [int(s.generate_state(1, dtype=np.uint32)[0]) for s in ss.spawn(len(tasks))]
    tasks = [replace(t, params={**t.params, "seed": s}) for t, s in zip(tasks, seeds, strict=True)]
    return sorted(tasks, key=lambda t: -t.cost)  # longest first: balances the workers


def _run_tasks(tasks: list[_Task], cfg: StudyConfig, say: Callable[[str], None],
               bar: Progress | None = None) -> dict[str, dict[str, Any]]:
    """Run ``tasks`` (one stage line each) and keep ``bar`` live meanwhile.

    ``bar`` counts the tasks' costs: a finished task adds its cost, a running
    one the share its elapsed time suggests (from the wall time per unit of
    cost of the tasks finished so far, at most 95 %), and its label names the
    tasks running, so the line moves while a long simulation runs.
    """
    def describe(res: dict[str, Any], task: _Task) -> str:
        p = task.params
        return (f"{task.model} {task.key}: {p['runs']} run(s) x {p['duration']:g} s recorded "
                f"(+{p['warmup']:g} s warm-up) simulated in {res['solve_s']:.1f} s wall "
                f"({res['solve_cpu_s']:.1f} s CPU), field and fits {res['fit_s']:.1f} s"
                + (f", diffusion {res['diffusion_s']:.1f} s" if res["diffusion_s"] else ""))

    done: dict[str, dict[str, Any]] = {}
    by_key = {t.key: t for t in tasks}
    label = bar.label if bar is not None else ""
    if cfg.workers <= 1:
        for task in tasks:
            if bar is not None:
                bar.label = f"{label} ({task.key} running)"
                bar.update(bar.done)
            real = sys.stderr
            sys.stderr = _NoTerminal(real)  # type: ignore[assignment]
            try:
                res = _solve_task(task, cfg.max_track_elements)
            finally:
                sys.stderr = real
            done[task.key] = res
            say(describe(res, task))
            for w in res["warnings"]:
                say(f"  {task.key}: {w}")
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
    n_proc = min(cfg.workers, len(tasks))
    if method == "fork":
        # every task runs numba kernels: imported once here, the forked workers inherit
        # it instead of each importing it (about 1 s of CPU apiece)
        import numba  # noqa: F401
    ctx = mp.get_context(method)
    gates = {name: (ctx.Lock(), ctx.Event()) for name in WARM}
    # while the workers simulate, this process compiles (or loads) the kinematic model's
    # kernels that every worker's fits need next; the workers wait for it (their fits
    # then load numba's cache) instead of each compiling its own
    gates["kinematic"][0].acquire()
    pool = ctx.Pool(processes=n_proc, initializer=_init_worker, initargs=(gates,))
    warm = threading.Thread(target=warm_and_open, args=(gates["kinematic"][1],), daemon=True)
    warm.start()
    started = {t.key: math.nan for t in tasks}
    t_all = time.perf_counter()
    finished_cost = 0.0
    wall_per_cost = math.nan
    try:
        it = pool.imap_unordered(_solve_job, [(t, cfg.max_track_elements) for t in tasks])
        while len(done) < len(tasks):
            # tasks start in order as workers free up: the first n_proc not done run now
            running = [t for t in tasks if t.key not in done][:n_proc]
            now = time.perf_counter()
            for t in running:
                if math.isnan(started[t.key]):
                    started[t.key] = now
            try:
                res = it.next(timeout=1.0)
            except mp.TimeoutError:
                if bar is not None:
                    partial = sum(min((now - started[t.key]) / (wall_per_cost * t.cost), 0.95)
                                  * t.cost for t in running) if wall_per_cost > 0 else 0.0
                    bar.label = f"{label} ({', '.join(t.key for t in running)} running)"
                    bar.update(finished_cost + partial)
                continue
            task = by_key[res["key"]]
            done[task.key] = res
            finished_cost += task.cost
            spent = sum(v["total_s"] for v in done.values())
            wall_per_cost = spent / sum(by_key[k].cost for k in done)
            say(describe(res, task))
            for w in res["warnings"]:
                say(f"  {task.key}: {w}")
            if bar is not None:
                bar.update(finished_cost)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
        if bar is not None:
            bar.label = label
    say(f"simulations: {sum(v['total_cpu_s'] for v in done.values()):.0f} s of CPU in "
        f"{time.perf_counter() - t_all:.0f} s wall on {n_proc} worker processes")
    return done


class _NoTerminal:
    """A worker's stderr: the parent's, but never a terminal.

    A backend's own live progress line (on when stderr is a terminal) would
    overwrite the study's live line from another process; warnings and
    errors still reach the parent's stderr.
    """

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def isatty(self) -> bool:
        return False

    def write(self, text: str) -> int:
        return int(self._stream.write(text) or 0)

    def flush(self) -> None:
        self._stream.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _quiet_worker() -> None:
    """Pool initializer: stderr is not a terminal in the workers (see :class:`_NoTerminal`)."""
    sys.stderr = _NoTerminal(sys.stderr)  # type: ignore[assignment]


def _init_worker(gates: dict[str, tuple[Any, Any]]) -> None:
    """Pool initializer of the study's workers: :func:`_quiet_worker` and the compile gates."""
    _quiet_worker()
    install_gates(gates)


def _solve_job(job: tuple[_Task, int]) -> dict[str, Any]:
    """:func:`_solve_task` on one ``(task, max_elements)`` pair (a pool worker's call)."""
    return _solve_task(*job)
