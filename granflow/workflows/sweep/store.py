"""The sweep's store: one result file per task, ``manifest.json``, the combined dataset.

``STORE/task-<hash>.nc`` holds one result (written atomically by
:func:`granflow.core.io.to_netcdf`); :func:`run_task` skips a task whose file
opens and records the same model, scene and parameters, and recomputes a
damaged or mismatched one. :class:`Manifest` keeps ``STORE/manifest.json``
(rewritten atomically, throttled) in step with the finished tasks;
:func:`combine` opens every result lazily as one dataset and
:func:`open_task` one of them with its full provenance.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
import traceback
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from granflow.core._files import atomic_write_bytes, remove_stale_temps
from granflow.core.scene import Scene
from granflow.exceptions import GranflowError, SceneError, SweepError
from granflow.plugin.solve import params_to_json
from granflow.workflows.sweep.grid import SCENE_FIELDS

__all__ = ["MANIFEST", "MANIFEST_VERSION", "Manifest", "adopt_store", "combine", "open_task",
           "run_task"]

#: Name of the manifest file in a store.
MANIFEST = "manifest.json"
#: Version of the manifest's layout (``granflow_sweep_version``).
MANIFEST_VERSION = 1
#: netCDF-C/HDF5 are not thread-safe (xarray leaves attribute reads unlocked):
#: one process-wide lock serialises a task's file checks and writes.
_IO_LOCK = threading.Lock()


def _is_our_temp(name: str) -> bool:
    """A hidden temporary file of granflow's atomic writes (``.<name>.<...>.tmp``)."""
    return name.startswith(".") and name.endswith(".tmp")


def adopt_store(store: Path) -> Path:
    """Make ``store`` the sweep's directory: new, empty, or already a granflow store.

    A missing directory is created (with its parents). An existing one is
    adopted only if it holds a granflow sweep manifest (a ``manifest.json``
    with ``granflow_sweep_version``) or nothing but granflow's own temporary
    files: an unrelated directory, or one with somebody else's
    ``manifest.json``, is never written into.

    Raises
    ------
    SweepError
        Naming the directory and why it is refused.
    """
    manifest = store / MANIFEST
    if not store.exists():
        try:
            store.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SweepError(f"cannot create the sweep store {str(store)!r}: "
                             f"{exc.strerror or exc}") from None
        return store
    if not store.is_dir():
        raise SweepError(f"the sweep store {str(store)!r} exists and is not a directory")
    if manifest.exists() or manifest.is_symlink():
        if manifest.is_symlink() or not manifest.is_file():
            why = "is not a regular file"
        else:
            try:
                data = json.loads(manifest.read_bytes())
            except (OSError, ValueError):
                data = None
            if isinstance(data, dict) and "granflow_sweep_version" in data:
                remove_stale_temps(store)  # a resumed sweep: temps of killed task writers
                return store
            why = "is not a granflow sweep manifest"
        raise SweepError(f"the sweep store {str(store)!r} holds a {MANIFEST} that {why}: "
                         "refusing to overwrite it; choose a new or empty directory")
    try:
        others = sorted(e.name for e in os.scandir(store) if not _is_our_temp(e.name))
    except OSError as exc:
        raise SweepError(f"cannot list the sweep store {str(store)!r}: "
                         f"{exc.strerror or exc}") from None
    if others:
        shown = ", ".join(map(repr, others[:3])) + (", ..." if len(others) > 3 else "")
        raise SweepError(f"the sweep store {str(store)!r} is not empty ({shown}) and is not a "
                         f"granflow sweep store (no {MANIFEST}); choose a new or empty "
                         "directory")
    return store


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



class Manifest:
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
        """Enter one finished task's record (from :func:`run_task`) and save (throttled)."""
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
        """Rewrite the file atomically, at most every 0.5 s unless ``force``."""
        now = time.monotonic()
        if force or now - self._last > 0.5:
            self._last = now
            text = json.dumps(self.data, indent=1, sort_keys=False, default=str)
            atomic_write_bytes(self.path, text.encode())


def combine(plan: dict[str, Any], store: Path) -> xr.Dataset:
    """Every task's result in ``store`` as one lazy dataset over the sweep's dimensions."""
    from granflow.core.io import decode

    dims = [d for d, _ in plan["dims"]]
    by_file = {t["file"]: t for t in plan["tasks"]}
    ones = (1,) * len(dims)

    def preprocess(ds: xr.Dataset) -> xr.Dataset:
        source = Path(ds.encoding["source"])
        task = by_file[source.name]
        ds = decode(ds, source)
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
