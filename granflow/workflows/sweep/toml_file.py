"""Sweeps defined in TOML files: :func:`read_sweep_toml` and :func:`sweep_from_toml`.

A sweep file is data, not a program. It may set the model, the scenes, the
parameters, runs, seed, the local scheduler and worker count, and a store
*inside its own directory*. It may not name a program to run (a backend's
:attr:`trusted_parameters`, such as the ``dem`` backend's ``executable`` and
``mpi_ranks``), a scheduler to connect to (``address``: a dask scheduler can
run code on the client), or a store outside its directory (absolute, ``..``,
or through a symbolic link). Those come only from the Python API or the
command line: ``granflow sweep --address ADDR``, ``--store DIR``, or
``--allow-executable`` to trust the file's program parameters.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import xarray as xr

from granflow.core._files import read_input
from granflow.core.scene import Scene, locate_toml_error
from granflow.exceptions import SceneError, SweepError
from granflow.plugin.manager import get_model_registry
from granflow.workflows.sweep.execution import SCHEDULERS, ProgressArg, sweep
from granflow.workflows.sweep.grid import SCENE_FIELDS

__all__ = ["read_sweep_toml", "sweep_from_toml"]

_TOML_KEYS = {
    "model": "backend name (granflow models)",
    "runs": "ensemble members per point",
    "seed": "root seed",
    "store": "result directory, relative to the TOML file",
    "scheduler": f"one of {', '.join(SCHEDULERS)}",
    "workers": "local worker count",
    "retries": "resubmissions after a worker died",
}
#: Keys a sweep file may not set, and where they come from instead.
_REFUSED_KEYS = {
    "address": ("a scheduler address (a dask scheduler can run code on this machine)",
                "granflow sweep --address ADDR, or sweep_from_toml(path, client=...)"),
}
_TOML_SCENE_KEYS = ("grain_diameter", "flow_rate", "heights", "window", "observables", "tol")
_TOML_TABLES = ("geometry", "params", "sweep")


def read_sweep_toml(path: str | os.PathLike[str], *, allow_executable: bool = False,
                    store: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Read a sweep definition; return keyword arguments of :func:`sweep`.

    The file has the top-level keys ``model`` (required), ``store``
    (required unless ``store`` is given here; a directory inside the file's
    own, relative to it), ``runs``, ``seed``, ``scheduler``, ``workers`` and
    ``retries``; the base scene exactly as :meth:`Scene.to_toml` writes it
    (top-level ``grain_diameter``, ``flow_rate``, ``heights``, ``window``,
    ``observables``, ``tol`` and a ``[geometry]`` table); a ``[params]``
    table (list values are swept); and a ``[sweep]`` table of scene/geometry
    fields to vary (lists). Example::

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

    Parameters
    ----------
    path : path
        The sweep file (UTF-8, at most 1 MiB, a regular file).
    allow_executable : bool
        Trust the file's program parameters (the model's
        ``trusted_parameters``, e.g. ``executable`` and ``mpi_ranks`` of
        ``dem``); the command line's ``--allow-executable``.
    store : path, optional
        The store, from the caller (the command line's ``--store``): it may
        be anywhere, and the file's ``store`` key is then ignored.

    Raises
    ------
    SweepError
        For an unreadable file, invalid TOML, a missing required key or an
        unknown key (naming it, its line and the allowed keys); for a
        scheduler ``address``, a program parameter without
        ``allow_executable``, or a ``store`` outside the file's directory.
    SceneError
        For an invalid base scene (naming the key and line).
    """
    import tomllib

    path = Path(path)
    raw = read_input(path, "sweep file", SweepError)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise SweepError(f"{path}: not UTF-8 text (byte {exc.start})") from None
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
        if key in _REFUSED_KEYS:
            what, instead = _REFUSED_KEYS[key]
            raise SweepError(f"{where(key)}: a sweep file may not name {what}: {key} = "
                             f"{data[key]!r}; give it on the command line or the Python API "
                             f"({instead})")
        if key not in _TOML_KEYS and key not in _TOML_SCENE_KEYS and key not in _TOML_TABLES:
            raise SweepError(f"{where(key)}: unknown key {key!r}; allowed: {', '.join(allowed)}")
    for key in ("params", "sweep"):
        if key in data and not isinstance(data[key], dict):
            raise SweepError(f"{where(key)}: {key!r} must be a table [{key}]")
    required = ("model",) if store is not None else ("model", "store")
    for key in required:
        if key not in data:
            raise SweepError(f"{path}: missing required key {key!r} ({_TOML_KEYS[key]})")
    params = dict(data.get("params", {}))
    if not allow_executable:
        _refuse_programs(data["model"], params, where)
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
        raise SceneError(locate_toml_error(str(exc), text, path)) from None
    kwargs: dict[str, Any] = {
        "scenes": {"base": base, **grid} if grid else base,
        "model": data["model"],
        "params": params,
        "store": Path(store) if store is not None else _file_store(path, data["store"],
                                                                    where("store")),
    }
    for key in ("runs", "seed", "scheduler", "workers", "retries"):
        if key in data:
            kwargs[key] = data[key]
    return kwargs


def _file_store(path: Path, value: Any, at: str) -> Path:
    """The file's ``store``: a directory strictly inside the file's own directory."""
    if not isinstance(value, str) or not value.strip():
        raise SweepError(f"{at}: store must be a directory name (a string), got {value!r}")
    home = path.parent.resolve()
    given = Path(value)
    store = path.parent / given
    try:
        inside = store.resolve().relative_to(home)
    except ValueError:
        inside = None
    if given.is_absolute() or inside is None:
        raise SweepError(
            f"{at}: store = {value!r} is outside the sweep file's directory {str(home)!r}: a "
            "sweep file may only name a store inside it (give another store on the command "
            "line, granflow sweep --store DIR, or the Python API)")
    if inside == Path():
        raise SweepError(f"{at}: store = {value!r} is the sweep file's own directory: name a "
                         "sub-directory for the results, e.g. store = \"sweep-out\"")
    return store


def _refuse_programs(model: Any, params: dict[str, Any], where: Any) -> None:
    """A sweep file may not set a backend's trusted (program-running) parameters."""
    registry = get_model_registry()
    if not isinstance(model, str) or model not in registry:
        return  # an unknown model is refused (naming it) when the sweep is planned
    trusted = getattr(registry.get(model), "trusted_parameters", frozenset())
    for name in params:
        if name in trusted:
            raise SweepError(
                f"{where(name)}: a sweep file may not set parameter {name!r} of model "
                f"{model!r}: it names a program to run or how to run it; give it on the "
                "command line (granflow sweep --allow-executable trusts this file) or the "
                "Python API")


def sweep_from_toml(path: str | os.PathLike[str], *, client: Any = None,
                    progress: ProgressArg = None, allow_executable: bool = False,
                    **overrides: Any) -> xr.Dataset:
    """Run the sweep defined in a TOML file (see :func:`read_sweep_toml`).

    ``client`` (a ``distributed.Client``: the only way to run on a
    scheduler, never an address in the file) and ``overrides`` (for instance
    ``scheduler="processes"``, ``store=DIR``) take precedence over the file;
    a ``store`` given here may be anywhere. ``allow_executable=True`` trusts
    the file's program parameters (``--allow-executable``).
    """
    store = overrides.pop("store", None)
    kwargs = read_sweep_toml(path, allow_executable=allow_executable, store=store)
    kwargs.update({k: v for k, v in overrides.items() if v is not None})
    return sweep(**kwargs, client=client, progress=progress)
