"""Sweeps defined in TOML files: :func:`read_sweep_toml` and :func:`sweep_from_toml`."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import xarray as xr

from granflow.core.scene import Scene, locate_toml_error
from granflow.exceptions import SceneError, SweepError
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
        raise SceneError(locate_toml_error(str(exc), text, path)) from None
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
