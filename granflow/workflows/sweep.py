"""Ensembles and parameter sweeps on dask: ``granflow.sweep``.

A sweep is the product of *scenes* and *parameter grids*, times ``runs``; every
point of it is one task, one :func:`granflow.solve` call, whose result is
written atomically to its own netCDF file in a *store* directory. The combined
result is opened lazily with one dimension per swept field or parameter and
``run``.

The scenes
----------
``scenes`` takes one of three forms:

* a :class:`~granflow.Scene`: no scene dimension;
* a sequence of scenes: dimension ``scene`` (``0, 1, ...``), with a numeric
  coordinate for every scalar field that differs between them;
* a grid ``{"base": scene, FIELD: [v0, v1, ...], FIELD: value, ...}`` over
  the scalar fields of the scene (``grain_diameter``, ``flow_rate``, ``tol``)
  and its geometry (``width``, ``orifice``, ``height``, ``depth``,
  ``orifice_center`` for a silo, ``angle`` for a hopper). A list (tuple,
  array) sweeps the field along a dimension of that name; a scalar replaces
  it everywhere. Nothing else changes: sweeping ``orifice`` keeps the base
  ``flow_rate`` (pass a list of scenes to vary both together).

``params`` follows the grid rule: ``{"b": [0.003, 0.004], "method": "auto"}``
sweeps ``b`` and fixes ``method``. Dimensions come in the order given (scene
fields, then parameters, then ``run``); coordinates are in ascending order.
Task indices run over that product in C order (``run`` fastest).

Seeds and runs
--------------
The task seeds are the children ``SeedSequence(seed).spawn(n_tasks)``, one
per task index; the 53-bit integer ``child.generate_state(1, uint64) >> 11``
(mapped into the bounds of the backend's ``seed`` parameter) is passed as ``seed``
to backends that declare a ``seed`` :class:`~granflow.ParameterSpec`, so a
result does not depend on scheduling. It is recorded as ``granflow_seed`` in
the file and as the ``seed`` coordinate of the combined dataset. Changing
the grid changes task indices and therefore seeds. A deterministic backend
(no ``seed`` parameter and ``stochastic = False``) rejects ``runs > 1``: the
runs would be identical.

The store
---------
``STORE/task-<hash>.nc`` holds one result; ``<hash>`` is the first 20 hex
digits of the SHA-256 of the model, the scene, the checked parameters
(defaults filled, seed included) and the run index. ``STORE/manifest.json``
(rewritten atomically while the sweep runs) records the sweep, and for every
task its coordinates, scene, parameters, seed, file, status (``pending``,
``done``, ``failed``), the number of solves it has cost in this store
(``solves``) and the last error. A rerun skips a task whose file opens with
:func:`granflow.open_dataset` and records the same model, scene and
parameters (a damaged or mismatched file is recomputed), so an interrupted
or partly failed sweep resumes with only the missing tasks.

Scheduling
----------
With a ``distributed.Client`` the tasks are submitted to it with
``retries=retries`` (a task whose worker dies is run again). Without one,
``scheduler`` picks dask's local ``"threads"`` (default; shares the
process, so test-only backends work), ``"processes"``, ``"sync"``, or
``"distributed"`` (a temporary ``LocalCluster`` of ``workers`` single-thread
processes, closed afterwards). An exception raised by a backend is never
retried: it is recorded and, after all other tasks have finished, raised as
one :class:`SweepError` listing every failed task.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from granflow._version import __version__
from granflow.core._files import atomic_write_bytes
from granflow.core.geometry import geometry_from_dict
from granflow.core.scene import Scene
from granflow.exceptions import (
    GranflowError,
    ModelNotFoundError,
    ParameterError,
    SceneError,
    SweepError,
)
from granflow.plugin.manager import get_model_registry
from granflow.plugin.solve import params_to_json

__all__ = [
    "MANIFEST", "SCENE_FIELDS", "SCHEDULERS", "SweepError", "open_task", "read_sweep_toml",
    "run_task", "sweep", "sweep_from_toml", "task_seeds",
]

#: Name of the manifest file in a store.
MANIFEST = "manifest.json"
#: Local schedulers accepted by :func:`sweep` (when no client is given).
SCHEDULERS: tuple[str, ...] = ("threads", "processes", "sync", "distributed")
#: Scalar scene/geometry fields a grid may sweep, with their units.
SCENE_FIELDS: dict[str, str] = {
    "grain_diameter": "m", "flow_rate": "m2 s-1", "tol": "1", "width": "m", "orifice": "m",
    "height": "m", "depth": "m", "orifice_center": "m", "angle": "degree",
}
_GEOMETRY_FIELDS = {"width", "orifice", "height", "depth", "orifice_center", "angle"}
_RESERVED = {"run", "seed", "scene", "base"}
#: Largest task seed: 2**53 - 1, exact as a float64 (ParameterSpec's int check, JSON readers).
_SEED_MAX = 2**53 - 1
_MANIFEST_VERSION = 1
#: netCDF-C/HDF5 are not thread-safe (xarray leaves attribute reads unlocked):
#: one process-wide lock serialises a task's file checks and writes.
_IO_LOCK = threading.Lock()

ProgressArg = bool | Callable[[int, int], None] | None


# ------------------------------------------------------------------ the grid
def _is_sweep_value(value: Any) -> bool:
    return isinstance(value, list | tuple | np.ndarray)


def _axis(name: str, values: Any, where: str) -> list[Any]:
    """Validated list of the values swept along ``name``."""
    items = [v.item() if isinstance(v, np.generic) else v for v in
             (values.tolist() if isinstance(values, np.ndarray) else values)]
    if not items:
        raise SweepError(f"{where} {name!r} sweeps no values (an empty list)")
    for v in items:
        if isinstance(v, float) and not math.isfinite(v):
            raise SweepError(f"{where} {name!r} has a non-finite value {v!r}")
        if not isinstance(v, bool | int | float | str):
            raise SweepError(
                f"{where} {name!r} values must be numbers, strings or booleans, got {v!r}"
            )
    if len(set(items)) != len(items):
        raise SweepError(f"{where} {name!r} has repeated values {items!r}")
    kinds = {type(v) is str for v in items}
    if len(kinds) > 1:
        raise SweepError(f"{where} {name!r} mixes strings and numbers: {items!r}")
    return items


_Dims = list[tuple[str, list[Any]]]
_Points = list[tuple[tuple[Any, ...], Scene]]


def _scene_axes(scenes: Any) -> tuple[_Dims, _Points, dict[str, list[Any]]]:
    """``(dims, [(coords, scene) in C order], extra coords along 'scene')``."""
    if isinstance(scenes, Scene):
        return [], [((), scenes)], {}
    if isinstance(scenes, Mapping):
        return _grid(scenes)
    if isinstance(scenes, Sequence) and not isinstance(scenes, str | bytes):
        items = list(scenes)
        if not items:
            raise SweepError("scenes is an empty list; give at least one granflow.Scene")
        for i, s in enumerate(items):
            if not isinstance(s, Scene):
                raise SceneError(f"scenes[{i}] must be a granflow.Scene, got {type(s).__name__}")
            for j in range(i):
                if items[j] == s:
                    raise SweepError(f"scenes[{i}] is the same scene as scenes[{j}]")
        extra: dict[str, list[Any]] = {}
        for name in SCENE_FIELDS:
            vals = [_field(s, name) for s in items]
            if all(v is not None for v in vals) and len(set(vals)) > 1:
                extra[name] = vals
        points = [((i,), s) for i, s in enumerate(items)]
        return [("scene", list(range(len(items))))], points, extra
    msg = ("scenes must be a granflow.Scene, a list of scenes, or a grid "
           "{'base': scene, 'orifice': [...], ...}, got " + type(scenes).__name__)
    raise SceneError(msg)


def _field(scene: Scene, name: str) -> Any:
    if name in _GEOMETRY_FIELDS:
        if name == "angle" and scene.geometry.kind != "hopper":
            return None
        return getattr(scene.geometry, name)
    return getattr(scene, name)


def _grid(spec: Mapping[str, Any]) -> tuple[_Dims, _Points, dict[str, list[Any]]]:
    if "base" not in spec or not isinstance(spec["base"], Scene):
        raise SceneError("a scene grid needs 'base': a granflow.Scene, for instance "
                         "{'base': granflow.scenes.choi2005(), 'orifice': [0.012, 0.016]}")
    base: Scene = spec["base"]
    fixed: dict[str, Any] = {}
    dims: list[tuple[str, list[Any]]] = []
    for name, value in spec.items():
        if name == "base":
            continue
        if name not in SCENE_FIELDS:
            allowed = ", ".join(map(repr, SCENE_FIELDS))
            raise SceneError(f"unknown scene grid key {name!r}; allowed: 'base', {allowed}")
        if _is_sweep_value(value):
            dims.append((name, _axis(name, value, "scene field")))
        else:
            fixed[name] = value
    points = []
    for combo in itertools.product(*(vals for _, vals in dims)):
        changes = {**fixed, **{n: v for (n, _), v in zip(dims, combo, strict=True)}}
        try:
            scene = _apply(base, changes)
        except SceneError as exc:
            at = ", ".join(f"{k}={v!r}" for k, v in changes.items())
            raise SceneError(f"scene grid point ({at}): {exc}") from None
        points.append((combo, scene))
    return dims, points, {}


def _apply(base: Scene, changes: Mapping[str, Any]) -> Scene:
    geom = {k: v for k, v in changes.items() if k in _GEOMETRY_FIELDS}
    rest = {k: v for k, v in changes.items() if k not in _GEOMETRY_FIELDS}
    if geom:
        rest["geometry"] = geometry_from_dict({**base.geometry.to_dict(), **geom})
    return base.replace(**rest) if rest else base


def task_seeds(
    seed: int, n: int, bounds: tuple[int | None, int | None] = (0, _SEED_MAX)
) -> list[int]:
    """The integer seeds of tasks ``0 .. n-1`` of a sweep with root ``seed``.

    ``SeedSequence(seed).spawn(n)[i].generate_state(1, uint64)[0] >> 11`` (53
    bits, exact as a float64), mapped into the inclusive ``bounds`` of the
    backend's ``seed`` parameter (capped at ``2**53 - 1``).
    """
    lo = 0 if bounds[0] is None else int(bounds[0])
    hi = _SEED_MAX if bounds[1] is None else min(int(bounds[1]), _SEED_MAX)
    children = np.random.SeedSequence(seed).spawn(n)
    states = [int(c.generate_state(1, dtype=np.uint64)[0]) >> 11 for c in children]
    return [lo + s % (hi - lo + 1) for s in states]


def _plan(scenes: Any, model: str, params: Mapping[str, Any] | None, runs: int,
          seed: int, store: Path) -> dict[str, Any]:
    """Every task of the sweep, validated before anything runs."""
    registry = get_model_registry()
    if not isinstance(model, str) or model not in registry:
        names = ", ".join(registry.names()) or "(none)"
        raise ModelNotFoundError(f"no model called {model!r}; registered: {names}")
    backend = registry.get(model)
    reason = backend.unavailable_reason()
    if reason is not None:
        raise ModelNotFoundError(reason)
    specs = {p.name: p for p in backend.parameters}
    seeded = "seed" in specs
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise SweepError(f"runs must be an integer >= 1, got {runs!r}")
    if runs > 1 and not (seeded or backend.stochastic):
        raise SweepError(f"model {model!r} is deterministic (no 'seed' parameter): "
                         f"runs={runs} would repeat identical solves; use runs=1")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise SweepError("seed must be an integer >= 0 (the root of numpy.random.SeedSequence), "
                         f"got {seed!r}")
    params = dict(params or {})
    if "seed" in params:
        raise SweepError("the sweep sets each task's 'seed' (from sweep(seed=...)); "
                         "do not give it in params")
    if "runs" in specs and params.get("runs", 1) != 1:
        raise SweepError(f"model {model!r}'s own 'runs' parameter would clash with the sweep's "
                         "'run' dimension; use sweep(runs=...) instead")
    scene_dims, points, extra = _scene_axes(scenes)
    fixed: dict[str, Any] = {}
    param_dims: list[tuple[str, list[Any]]] = []
    for name, value in params.items():
        if name not in specs:
            backend.check_params({name: value})  # ParameterError listing the parameters
        if name in SCENE_FIELDS or name in _RESERVED:
            raise SweepError(f"parameter {name!r} of model {model!r} clashes with a sweep "
                             "dimension name")
        if _is_sweep_value(value):
            param_dims.append((name, _axis(name, value, "parameter")))
        else:
            fixed[name] = value
    dims = [*scene_dims, *param_dims, ("run", list(range(runs)))]
    n_tasks = len(points) * math.prod(len(v) for _, v in param_dims) * runs
    seeds = task_seeds(int(seed), n_tasks, specs["seed"].bounds if seeded else (0, _SEED_MAX))
    tasks = []
    index = 0
    for scene_coords, scene in points:
        for pcombo in itertools.product(*(v for _, v in param_dims)):
            given = {**fixed, **{n: v for (n, _), v in zip(param_dims, pcombo, strict=True)}}
            for run in range(runs):
                call = dict(given)
                if seeded:
                    call["seed"] = seeds[index]
                values = [*scene_coords, *pcombo, run]
                coords = dict(zip([d for d, _ in dims], values, strict=True))
                try:
                    checked = backend.check_params(call)
                except ParameterError as exc:
                    at = ", ".join(f"{k}={v!r}" for k, v in coords.items())
                    raise ParameterError(f"sweep task {index} ({at}): {exc}") from None
                key = json.dumps({"model": model, "scene": scene.to_dict(),
                                  "params": json.loads(params_to_json(checked)), "run": run},
                                 sort_keys=True)
                digest = hashlib.sha256(key.encode()).hexdigest()[:20]
                tasks.append({
                    "index": index, "coords": coords, "scene": scene, "model": model,
                    "params": checked, "seed": call.get("seed"), "file": f"task-{digest}.nc",
                    "path": str(store / f"task-{digest}.nc"),
                })
                index += 1
    units = {name: SCENE_FIELDS.get(name, "") for name, _ in scene_dims}
    units.update({name: specs[name].units for name, _ in param_dims})
    return {"model": model, "dims": dims, "tasks": tasks, "seeded": seeded, "extra": extra,
            "units": units, "fixed": fixed, "scene_dims": [d for d, _ in scene_dims],
            "param_dims": [d for d, _ in param_dims]}


# --------------------------------------------------------------- one task
def _matches(path: Path, task: dict[str, Any]) -> str | None:
    """``None`` when ``path`` holds this task's result, otherwise why not."""
    from granflow.core.io import open_dataset

    try:
        ds = open_dataset(path)
    except GranflowError as exc:
        return str(exc)
    attrs = ds.attrs
    if attrs.get("granflow_model") != task["model"]:
        return f"it was made by model {attrs.get('granflow_model')!r}"
    try:
        recorded = json.loads(str(attrs.get("granflow_params", "")))
    except ValueError:
        return "its granflow_params attribute is not JSON"
    if recorded != json.loads(params_to_json(task["params"])):
        return f"its parameters {recorded} differ"
    try:
        scene = Scene.from_attrs(attrs)
    except SceneError as exc:
        return str(exc)
    if scene != task["scene"]:
        return "its scene differs"
    return None


def _local_locks() -> Any:
    """Make xarray use process-local locks for one file write.

    Inside a distributed worker (or with a default client) xarray would take
    a cluster-wide ``distributed.Lock`` per netCDF call, a scheduler round
    trip each (~0.1 s per file); each task writes its own file, so local
    locks (plus :data:`_IO_LOCK`) suffice.
    """
    import dask

    return dask.config.set(scheduler="synchronous")


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Run one sweep task (in a worker): skip it if done, else solve and write it.

    Returns a small record ``{"index", "status", ...}``; status ``"skipped"``,
    ``"solved"`` or ``"failed"`` (with ``error_type``, ``error``,
    ``traceback``). Backend exceptions are caught so they are not retried.
    """
    from granflow.core.io import to_netcdf
    from granflow.plugin.solve import solve

    path = Path(task["path"])
    out: dict[str, Any] = {"index": task["index"], "replaced": None}
    if path.exists():
        with _IO_LOCK, _local_locks():
            why = _matches(path, task)
        if why is None:
            return {**out, "status": "skipped"}
        out["replaced"] = why
    t0 = time.perf_counter()
    try:
        result = solve(task["scene"], model=task["model"], **task["params"])
        with _IO_LOCK, _local_locks():
            to_netcdf(result, path)
    except Exception as exc:
        return {**out, "status": "failed", "error_type": type(exc).__name__, "error": str(exc),
                "traceback": traceback.format_exc(limit=8)}
    return {**out, "status": "solved", "wall_time_s": time.perf_counter() - t0}


# ---------------------------------------------------------------- the manifest
class _Manifest:
    """The store's ``manifest.json``, updated as tasks finish (throttled)."""

    def __init__(self, store: Path, plan: dict[str, Any], header: dict[str, Any]) -> None:
        self.path = store / MANIFEST
        old: dict[str, dict[str, Any]] = {}
        if self.path.exists():
            try:
                old = {t["file"]: t for t in json.loads(self.path.read_text())["tasks"]}
            except (OSError, ValueError, KeyError, TypeError):
                old = {}
        self.data = {**header, "tasks": []}
        for t in plan["tasks"]:
            prev = old.get(t["file"], {})
            status = prev.get("status", "pending") if (store / t["file"]).exists() else "pending"
            self.data["tasks"].append({
                "index": t["index"], "file": t["file"], "coords": t["coords"],
                "scene": t["scene"].to_dict(), "params": json.loads(params_to_json(t["params"])),
                "seed": t["seed"], "status": status,
                "solves": int(prev.get("solves", 0)), "error": prev.get("error"),
            })
        self._last = 0.0

    def record(self, rec: dict[str, Any]) -> None:
        entry = self.data["tasks"][rec["index"]]
        status = rec["status"]
        entry["status"] = "failed" if status == "failed" else "done"
        entry["error"] = f"{rec['error_type']}: {rec['error']}" if status == "failed" else None
        if rec.get("replaced"):
            entry["replaced"] = f"the file was recomputed: {rec['replaced']}"
        if status == "solved":
            entry["solves"] += 1
            entry["solved_at"] = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
            entry["wall_time_s"] = rec.get("wall_time_s")
        self.save()

    def save(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last > 0.5:
            self._last = now
            text = json.dumps(self.data, indent=1, sort_keys=False, default=str)
            atomic_write_bytes(self.path, text.encode())


class _Counter:
    """A one-line task counter on stderr, or a ``callback(done, total)``."""

    def __init__(self, total: int, progress: ProgressArg) -> None:
        self.total, self.done = total, 0
        self.counts = {"solved": 0, "skipped": 0, "failed": 0}
        self.callback = progress if callable(progress) else None
        self.show = sys.stderr.isatty() if progress is None else progress is True
        self._last = 0.0

    def update(self, status: str) -> None:
        self.done += 1
        self.counts[status] += 1
        if self.callback is not None:
            self.callback(self.done, self.total)
        now = time.monotonic()
        if self.show and (now - self._last > 0.2 or self.done == self.total):
            self._last = now
            c = self.counts
            sys.stderr.write(f"\rgranflow sweep: {self.done}/{self.total} tasks ({c['solved']} "
                             f"solved, {c['skipped']} already done, {c['failed']} failed)")
            sys.stderr.flush()

    def close(self) -> None:
        if self.show and self.done:
            sys.stderr.write("\n")
            sys.stderr.flush()


# ---------------------------------------------------------------- execution
def _run_distributed(client: Any, tasks: list[dict[str, Any]], retries: int,
                     on_done: Callable[[dict[str, Any]], None]) -> None:
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    keys = [f"granflow-sweep-{token}-{t['index']}" for t in tasks]
    futures = client.map(run_task, tasks, key=keys, pure=False, retries=retries)
    by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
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
    graph = [dask.delayed(run_task, pure=False)(t, dask_key_name=f"granflow-sweep-{token}-{i}")
             for i, t in enumerate(tasks)]
    kwargs: dict[str, Any] = {"scheduler": scheduler}
    if workers is not None and scheduler != "sync":
        kwargs["num_workers"] = workers
    with _Posttask():
        dask.compute(*graph, **kwargs)


# ---------------------------------------------------------------- combining
def _combine(plan: dict[str, Any], store: Path) -> xr.Dataset:
    from granflow.core.io import _decode

    dims = [d for d, _ in plan["dims"]]
    by_file = {t["file"]: t for t in plan["tasks"]}
    ones = (1,) * len(dims)

    def preprocess(ds: xr.Dataset) -> xr.Dataset:
        source = Path(ds.encoding["source"])
        task = by_file[source.name]
        ds = _decode(ds, source)
        if "run" in ds.dims:
            raise SweepError(f"{source}: the result already has a 'run' dimension; "
                             "use sweep(runs=...) rather than the backend's own runs")
        ds = ds.expand_dims({d: [task["coords"][d]] for d in dims})
        if plan["seeded"]:
            ds = ds.assign_coords(seed=(dims, np.full(ones, task["seed"], dtype=np.int64),
                                        {"long_name": "seed passed to the backend", "units": "1"}))
        for name, vals in plan["extra"].items():
            ds = ds.assign_coords({name: ("scene", [vals[task["coords"]["scene"]]],
                                          {"units": SCENE_FIELDS[name]})})
        for d in dims:
            ds[d].attrs.update(_coord_attrs(d, plan["units"].get(d, "")))
        return ds

    paths = [store / t["file"] for t in plan["tasks"]]
    with _local_locks():
        combined = xr.open_mfdataset(
            paths, engine="netcdf4", combine="by_coords", preprocess=preprocess, chunks={},
            decode_times=False, decode_timedelta=False, data_vars="all", coords="different",
            compat="no_conflicts", join="outer", combine_attrs="drop_conflicts", parallel=False,
        )
    return combined


def _coord_attrs(dim: str, units: str) -> dict[str, str]:
    if dim == "run":
        return {"long_name": "ensemble member", "units": "1"}
    if dim == "scene":
        return {"long_name": "index into the list of scenes", "units": "1"}
    out = {"long_name": f"swept {dim.replace('_', ' ')}"}
    if units:
        out["units"] = units
    return out


# ---------------------------------------------------------------- the API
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
        replace). See the module docstring.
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
        Directory for the result files and ``manifest.json`` (created).
    progress : bool or callable, optional
        ``None``: a counter on stderr when it is a terminal; ``True``/``False``
        force it on/off; a callable is called as ``progress(done, total)``.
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
    plan = _plan(scenes, model, params, runs, seed, store_path)
    tasks = plan["tasks"]
    store_path.mkdir(parents=True, exist_ok=True)
    header = {
        "granflow_sweep_version": _MANIFEST_VERSION, "granflow_version": __version__,
        "model": model, "runs": runs, "seed": int(seed), "seeded": plan["seeded"],
        "dims": dict(plan["dims"]),
        "fixed_params": json.loads(params_to_json(plan["fixed"])),
        "started": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    manifest = _Manifest(store_path, plan, header)
    manifest.save(force=True)
    counter = _Counter(len(tasks), progress)
    records: dict[int, dict[str, Any]] = {}

    def on_done(rec: dict[str, Any]) -> None:
        records[rec["index"]] = rec
        manifest.record(rec)
        counter.update(rec["status"])

    try:
        if client is not None:
            _run_distributed(client, tasks, retries, on_done)
        elif scheduler == "distributed":
            from distributed import Client, LocalCluster

            n = workers or os.cpu_count() or 1
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                              dashboard_address=":0") as cluster, Client(cluster) as own:
                _run_distributed(own, tasks, retries, on_done)
        else:
            _run_local(scheduler, workers, tasks, on_done)
    except Exception as exc:  # the scheduler itself failed (a crashed process pool ...)
        lost = f"not run: the scheduler failed ({type(exc).__name__}: {exc})"
    else:
        lost = "not run: the scheduler returned no result"
    finally:
        counter.close()
        manifest.data["finished"] = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        manifest.save(force=True)
    counts = counter.counts
    failed = [records[i] for i in sorted(records) if records[i]["status"] == "failed"]
    missing = [t["index"] for t in tasks if t["index"] not in records]
    if failed or missing:
        raise _failure(plan, failed, missing, store_path, counts, lost)
    combined = _combine(plan, store_path)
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


def open_task(store: str | os.PathLike[str], **coords: Any) -> xr.Dataset:
    """One task's result, with its full scene and provenance (validated, in memory).

    The combined dataset of :func:`sweep` keeps only the attributes all
    results share; this opens the file of the task at ``coords``
    (for instance ``open_task(store, orifice=0.012, b=0.003, run=0)``; ``run``
    defaults to 0) listed in the store's manifest.

    Raises
    ------
    SweepError
        If the store has no manifest, or no task or several tasks match.
    """
    from granflow.core.io import open_dataset

    path = Path(store) / MANIFEST
    try:
        tasks = json.loads(path.read_text())["tasks"]
    except (OSError, ValueError, KeyError) as exc:
        raise SweepError(f"cannot read the sweep manifest {str(path)!r}: {exc}") from None
    want = {"run": 0, **coords}

    def same(a: Any, b: Any) -> bool:
        if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool):
            return math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)
        return a == b

    hits = [t for t in tasks if set(t["coords"]) == set(want)
            and all(same(t["coords"][k], v) for k, v in want.items())]
    if len(hits) != 1:
        dims = sorted(tasks[0]["coords"]) if tasks else []
        raise SweepError(f"{len(hits)} tasks of the sweep in {str(store)!r} match {want}; "
                         f"give one value for each of its dimensions {dims}")
    return open_dataset(Path(store) / hits[0]["file"])


# ---------------------------------------------------------------- TOML
_TOML_KEYS = {
    "model": "backend name (granflow models)",
    "runs": "ensemble members per point",
    "seed": "root seed",
    "store": "result directory, relative to the TOML file",
    "scheduler": f"one of {', '.join(SCHEDULERS)}",
    "workers": "local worker count",
    "retries": "resubmissions after a worker died",
    "address": "a distributed scheduler address (tcp://...)",
}
_TOML_SCENE_KEYS = ("grain_diameter", "flow_rate", "heights", "window", "observables", "tol")
_TOML_TABLES = ("geometry", "params", "sweep")


def read_sweep_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a sweep definition; return keyword arguments of :func:`sweep`.

    The file has the top-level keys ``model`` (required), ``store``
    (required; relative paths are relative to the file), ``runs``, ``seed``,
    ``scheduler``, ``workers``, ``retries`` and ``address`` (a distributed
    scheduler to connect to); the base scene exactly as
    :meth:`Scene.to_toml` writes it (top-level ``grain_diameter``,
    ``flow_rate``, ``heights``, ``window``, ``observables``, ``tol`` and a
    ``[geometry]`` table); a ``[params]`` table (list values are swept); and
    a ``[sweep]`` table of scene/geometry fields to vary (lists). Example::

        model = "kinematic"
        store = "sweep-out"
        grain_diameter = 0.003
        flow_rate = 0.0047
        heights = [0.0273, 0.0873]

        [geometry]
        kind = "silo"
        width = 0.2
        orifice = 0.016
        height = 0.9

        [params]
        b = [0.003, 0.004]

        [sweep]
        orifice = [0.012, 0.016]

    The returned dict has an extra ``"address"`` key (``None`` unless set).

    Raises
    ------
    SweepError
        For an unreadable file, invalid TOML, a missing required key or an
        unknown key (naming it, its line and the allowed keys).
    SceneError
        For an invalid base scene (naming the key and line).
    """
    import tomllib

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SweepError(f"cannot read sweep file {str(path)!r}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: invalid TOML: {exc}") from None

    def where(key: str) -> str:
        import re

        for lineno, line in enumerate(text.splitlines(), start=1):
            if re.match(rf"\s*(\[\s*)?{re.escape(key)}\s*(=|\])", line):
                return f"{path}, line {lineno}"
        return str(path)

    allowed = [*_TOML_KEYS, *_TOML_SCENE_KEYS, *(f"[{t}]" for t in _TOML_TABLES)]
    for key in data:
        if key not in _TOML_KEYS and key not in _TOML_SCENE_KEYS and key not in _TOML_TABLES:
            raise SweepError(f"{where(key)}: unknown key {key!r}; allowed: {', '.join(allowed)}")
    for key in ("params", "sweep"):
        if key in data and not isinstance(data[key], dict):
            raise SweepError(f"{where(key)}: {key!r} must be a table [{key}]")
    for key in ("model", "store"):
        if key not in data:
            raise SweepError(f"{path}: missing required key {key!r} ({_TOML_KEYS[key]})")
    grid = dict(data.get("sweep", {}))
    for key, value in grid.items():
        if key not in SCENE_FIELDS:
            raise SweepError(f"{where(key)}: unknown key {key!r} in [sweep]; "
                             f"allowed: {', '.join(SCENE_FIELDS)}")
        if not isinstance(value, list):
            raise SweepError(f"{where(key)}: [sweep] {key} must be a list of values, "
                             f"got {value!r}")
    scene_data = {k: data[k] for k in (*_TOML_SCENE_KEYS, "geometry") if k in data}
    try:
        base = Scene.from_dict(scene_data)
    except SceneError as exc:
        from granflow.core.scene import _locate

        raise SceneError(_locate(str(exc), text, path)) from None
    store = Path(str(data["store"]))
    if not store.is_absolute():
        store = path.parent / store
    kwargs: dict[str, Any] = {
        "scenes": {"base": base, **grid} if grid else base,
        "model": data["model"],
        "params": dict(data.get("params", {})),
        "store": store,
        "address": data.get("address"),
    }
    for key in ("runs", "seed", "scheduler", "workers", "retries"):
        if key in data:
            kwargs[key] = data[key]
    return kwargs


def sweep_from_toml(path: str | os.PathLike[str], *, client: Any = None,
                    progress: ProgressArg = None, **overrides: Any) -> xr.Dataset:
    """Run the sweep defined in a TOML file (see :func:`read_sweep_toml`).

    ``client`` and ``overrides`` (for instance ``scheduler="processes"``)
    take precedence over the file; an ``address`` in the file connects a
    ``distributed.Client`` for the duration of the sweep.
    """
    kwargs = read_sweep_toml(path)
    address = kwargs.pop("address")
    kwargs.update({k: v for k, v in overrides.items() if v is not None})
    if client is None and address:
        from distributed import Client

        with Client(address) as own:
            return sweep(**kwargs, client=own, progress=progress)
    return sweep(**kwargs, client=client, progress=progress)
