"""Running a sweep: :func:`sweep`, its schedulers and its progress line.

The tasks of :func:`~granflow.workflows.sweep.grid.plan_tasks` run through
:func:`~granflow.workflows.sweep.store.run_task`, on a ``distributed.Client``
(with ``retries``), a temporary ``LocalCluster`` (``"distributed"``) or
dask's local ``"threads"``, ``"processes"`` or ``"sync"`` scheduler. Each
finished task is entered in the manifest as it arrives; failures are
collected and raised together as one :class:`~granflow.exceptions.SweepError`
after every other task has finished.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import uuid
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import xarray as xr

from granflow._version import __version__
from granflow.core.interrupt import WorkerGroup
from granflow.core.progress import Progress
from granflow.core.scene import Scene
from granflow.exceptions import SweepError
from granflow.plugin.solve import params_to_json
from granflow.workflows.sweep.grid import plan_tasks
from granflow.workflows.sweep.store import (
    MANIFEST,
    MANIFEST_VERSION,
    Manifest,
    adopt_store,
    combine,
    run_task,
)

__all__ = ["SCHEDULERS", "ProgressArg", "sweep"]

#: Local schedulers accepted by :func:`sweep` (when no client is given).
SCHEDULERS: tuple[str, ...] = ("threads", "processes", "sync", "distributed")

ProgressArg = bool | Callable[[int, int], None] | None


class _TaskProgress(Progress):
    """The sweep's progress line: tasks done, with how many were solved, skipped, failed.

    ``progress`` is :func:`sweep`'s argument: ``None`` shows the line when
    stderr is a terminal, ``True``/``False`` force it on/off, and a callable
    is called as ``progress(done, total)`` (integers) instead of a line.
    """

    def __init__(self, total: int, progress: ProgressArg) -> None:
        report: Callable[[float, float], None] | None = None
        if callable(progress):
            user = progress

            def report(done: float, total: float) -> None:
                user(int(done), int(total))

        super().__init__("granflow sweep", total, unit="tasks", callback=report,
                         enabled=None if progress is None else progress is True)
        self.counts = {"solved": 0, "skipped": 0, "failed": 0}

    def finished(self, status: str) -> None:
        """Count one finished task (``"solved"``, ``"skipped"`` or ``"failed"``)."""
        self.counts[status] += 1
        self.advance()

    def line(self) -> str:
        """The progress line, with the counts by outcome."""
        c = self.counts
        return (f"{super().line()} ({c['solved']} solved, {c['skipped']} already done, "
                f"{c['failed']} failed)")


def _run_distributed(client: Any, tasks: list[dict[str, Any]], retries: int,
                     on_done: Callable[[dict[str, Any]], None]) -> None:
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    keys = [f"granflow-sweep-{token}-{t['index']}" for t in tasks]
    futures = client.map(run_task, tasks, key=keys, pure=False, retries=retries)
    by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
    try:
        _collect(futures, by_key, retries, on_done, as_completed)
    except KeyboardInterrupt:  # the queued tasks must not run on after Ctrl-C
        with contextlib.suppress(Exception):
            client.cancel(futures)
        raise


def _collect(futures: list[Any], by_key: dict[Any, dict[str, Any]], retries: int,
             on_done: Callable[[dict[str, Any]], None], as_completed: Any) -> None:
    for fut, result in as_completed(futures, with_results=True, raise_errors=False):
        task = by_key[fut.key]
        if isinstance(result, dict):
            on_done(result)
        else:  # the worker died retries + 1 times (KilledWorker), or the task was lost
            on_done({"index": task["index"], "status": "failed",
                     "error_type": type(result).__name__,
                     "error": f"{result} (after {retries} retries)", "traceback": "",
                     "replaced": None})
        fut.release()


def _run_local(scheduler: str, workers: int | None, tasks: list[dict[str, Any]],
               on_done: Callable[[dict[str, Any]], None]) -> None:
    import dask
    from dask.callbacks import Callback

    class _Posttask(Callback):
        def _posttask(self, key: Any, result: Any, dsk: Any, state: Any, worker_id: Any) -> None:
            if isinstance(result, dict) and "status" in result:
                on_done(result)

    token = uuid.uuid4().hex[:8]
    # On threads, a Ctrl-C reaches only this thread: the group tells the tasks in
    # flight to stop at their next progress update and waits for them.
    group = WorkerGroup()
    func = group.wrap(run_task) if scheduler == "threads" else run_task
    graph = [dask.delayed(func, pure=False)(t, dask_key_name=f"granflow-sweep-{token}-{i}")
             for i, t in enumerate(tasks)]
    kwargs: dict[str, Any] = {"scheduler": scheduler}
    if workers is not None and scheduler != "sync":
        kwargs["num_workers"] = workers
    if scheduler != "processes":
        with _Posttask(), group.waiting():
            dask.compute(*graph, **kwargs)
        return
    # Our own pool, so that one Ctrl-C ends its processes: dask's default executor
    # would leave a worker running its queued tasks on after this process is gone.
    import multiprocessing

    n = workers or os.cpu_count() or 1
    pool = multiprocessing.get_context("spawn").Pool(n, initializer=_ignore_sigint)
    try:
        with _Posttask():
            # one task per submission: sweep tasks are long, and dask's default batch of
            # six would run them one after another in a single worker
            dask.compute(*graph, scheduler="processes", pool=pool, chunksize=1)
    except BaseException:
        pool.terminate()  # SIGTERM: the workers stop now, mid-task
        raise
    else:
        pool.close()
    finally:
        pool.join()


def _ignore_sigint() -> None:
    """Pool-worker initializer: Ctrl-C is the parent's to handle (it terminates the pool)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def sweep(
    scenes: Scene | Sequence[Scene] | Mapping[str, Any],
    model: str,
    *,
    params: Mapping[str, Any] | None = None,
    runs: int = 1,
    seed: int = 0,
    client: Any = None,
    store: str | os.PathLike[str],
    progress: ProgressArg = None,
    scheduler: str = "threads",
    workers: int | None = None,
    retries: int = 2,
) -> xr.Dataset:
    """Run a model over the product of scenes, parameter grids and runs, on dask.

    Parameters
    ----------
    scenes : Scene, list of Scene, or dict
        One scene; a list (dimension ``scene``); or a grid
        ``{"base": scene, "orifice": [0.012, 0.016], "angle": [30, 45]}``
        over :data:`SCENE_FIELDS` (m, m2 s-1, degrees; lists sweep, scalars
        replace). See :mod:`granflow.workflows.sweep`.
    model : str
        A registered backend (:func:`granflow.models`).
    params : dict, optional
        Backend parameters; list values are swept (one dimension each),
        others fixed. Units as the backend declares (``granflow models``).
    runs : int
        Ensemble members per point (dimension ``run``); ``> 1`` only for a
        backend with a ``seed`` parameter.
    seed : int
        Root of ``numpy.random.SeedSequence``; task ``i`` gets child ``i``.
    client : distributed.Client, optional
        Run on this cluster (tasks retried ``retries`` times if a worker dies).
    store : path
        Directory for the result files and ``manifest.json``: created if
        missing; an existing one must be empty or a granflow sweep store
        (an unrelated directory or ``manifest.json`` is never written into).
    progress : bool or callable, optional
        ``None``: a progress line on stderr (tasks done, solved, skipped,
        failed) when it is a terminal; ``True``/``False`` force it on/off; a
        callable is called as ``progress(done, total)`` instead.
    scheduler : {"threads", "processes", "sync", "distributed"}
        Local scheduler when ``client`` is None.
    workers : int, optional
        Local worker count (default: dask's, the number of cores).
    retries : int
        Resubmissions of a task whose worker died (distributed only).

    Returns
    -------
    xarray.Dataset
        Lazy (dask-backed, files kept open; ``.load()`` or ``.close()``)
        dataset with dims ``(*swept fields, *swept parameters, run,
        *result dims)``; a ``seed`` coordinate for seeded backends; global
        attributes common to all results plus ``granflow_sweep_*``
        (``store``, ``model``, ``seed``, ``tasks``, ``solved``, ``skipped``).
        :func:`open_task` gives one point with its full scene and provenance.

    Raises
    ------
    SceneError, ParameterError, ModelNotFoundError, SweepError
        Before anything runs, for an invalid grid point, parameter, model,
        ``runs`` or ``seed`` (naming the task or key).
    SweepError
        After all tasks have finished, if any failed; ``.failures`` lists
        them with scene, parameters and error; the others stay in ``store``.
    """
    store_path = Path(store)
    if client is None and scheduler not in SCHEDULERS:
        allowed = ", ".join(map(repr, SCHEDULERS))
        raise SweepError(f"scheduler must be one of {allowed}, got {scheduler!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise SweepError(f"retries must be an integer >= 0, got {retries!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise SweepError(f"workers must be an integer >= 1 (or None: one per core), "
                         f"got {workers!r}")
    plan = plan_tasks(scenes, model, params, runs, seed, store_path)
    tasks = plan["tasks"]
    adopt_store(store_path)
    header = {
        "granflow_sweep_version": MANIFEST_VERSION, "granflow_version": __version__,
        "model": model, "runs": runs, "seed": int(seed), "seeded": plan["seeded"],
        "dims": dict(plan["dims"]),
        "fixed_params": json.loads(params_to_json(plan["fixed"])),
        "started": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    manifest = Manifest(store_path, plan, header)
    manifest.save(force=True)
    tally = _TaskProgress(len(tasks), progress)
    records: dict[int, dict[str, Any]] = {}

    def on_done(rec: dict[str, Any]) -> None:
        records[rec["index"]] = rec
        manifest.record(rec)
        tally.finished(rec["status"])

    try:
        if client is not None:
            _run_distributed(client, tasks, retries, on_done)
        elif scheduler == "distributed":
            from distributed import Client, LocalCluster

            n = workers or os.cpu_count() or 1
            before = set(multiprocessing.active_children())
            # on this machine only: no dashboard, the scheduler on the loopback interface
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                              host="127.0.0.1", dashboard_address=None) as cluster, \
                    Client(cluster) as own:
                try:
                    _run_distributed(own, tasks, retries, on_done)
                except KeyboardInterrupt:
                    # a worker busy in compiled code answers its nanny's close only after
                    # seconds: end the worker processes this cluster started, now
                    for proc in set(multiprocessing.active_children()) - before:
                        proc.terminate()
                    raise
        else:
            _run_local(scheduler, workers, tasks, on_done)
    except Exception as exc:  # the scheduler itself failed (a crashed process pool ...)
        lost = f"not run: the scheduler failed ({type(exc).__name__}: {exc})"
    else:
        lost = "not run: the scheduler returned no result"
    finally:
        tally.close()
        manifest.data["finished"] = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        manifest.save(force=True)
    counts = tally.counts
    failed = [records[i] for i in sorted(records) if records[i]["status"] == "failed"]
    missing = [t["index"] for t in tasks if t["index"] not in records]
    if failed or missing:
        raise _failure(plan, failed, missing, store_path, counts, lost)
    combined = combine(plan, store_path)
    combined.attrs.update({
        "granflow_sweep_store": str(store_path), "granflow_sweep_model": model,
        "granflow_sweep_seed": int(seed), "granflow_sweep_tasks": len(tasks),
        "granflow_sweep_solved": counts["solved"], "granflow_sweep_skipped": counts["skipped"],
    })
    return combined


def _failure(plan: dict[str, Any], failed: list[dict[str, Any]], missing: list[int],
             store: Path, counts: dict[str, int], lost: str) -> SweepError:
    tasks = plan["tasks"]
    failures = []
    for rec in failed:
        t = tasks[rec["index"]]
        failures.append({"index": t["index"], "coords": t["coords"], "scene": t["scene"].to_dict(),
                         "params": json.loads(params_to_json(t["params"])),
                         "error_type": rec["error_type"], "error": rec["error"],
                         "traceback": rec.get("traceback", "")})
    for i in missing:
        t = tasks[i]
        failures.append({"index": i, "coords": t["coords"], "scene": t["scene"].to_dict(),
                         "params": json.loads(params_to_json(t["params"])),
                         "error_type": "NotRun", "error": lost, "traceback": ""})
    shown = []
    for f in failures[:5]:
        at = ", ".join(f"{k}={v!r}" for k, v in f["coords"].items())
        shown.append(f"task {f['index']} ({at}): {f['error_type']}: {f['error']}")
    more = f"; and {len(failures) - 5} more (see {store / MANIFEST})" if len(failures) > 5 else ""
    ok = counts["solved"] + counts["skipped"]
    msg = (f"{len(failures)} of {len(tasks)} sweep tasks failed; the other {ok} results are in "
           f"{str(store)!r} (rerun to do only the failed and missing ones): "
           + "; ".join(shown) + more)
    return SweepError(msg, failures, store, counts["solved"], counts["skipped"])
