"""The sweep's grid: scene and parameter axes, task seeds, the validated task list.

:func:`plan_tasks` turns the arguments of :func:`~granflow.workflows.sweep.sweep`
into every task of the sweep (coordinates, scene, checked parameters, seed,
file name), raising before anything runs for an invalid grid point,
parameter, model, ``runs`` or ``seed``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from granflow.core.geometry import geometry_from_dict
from granflow.core.scene import Scene
from granflow.exceptions import ModelNotFoundError, ParameterError, SceneError, SweepError
from granflow.plugin.manager import get_model_registry
from granflow.plugin.solve import params_to_json

__all__ = ["SCENE_FIELDS", "plan_tasks", "task_seeds"]

#: Scalar scene/geometry fields a grid may sweep, with their units.
SCENE_FIELDS: dict[str, str] = {
    "grain_diameter": "m", "flow_rate": "m2 s-1", "tol": "1", "width": "m", "orifice": "m",
    "height": "m", "depth": "m", "orifice_center": "m", "angle": "degree",
}
_GEOMETRY_FIELDS = {"width", "orifice", "height", "depth", "orifice_center", "angle"}
_RESERVED = {"run", "seed", "scene", "base"}
#: Largest task seed: 2**53 - 1, exact as a float64 (ParameterSpec's int check, JSON readers).
_SEED_MAX = 2**53 - 1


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
    """The integer seeds of tasks ``0`` to ``n - 1`` of a sweep with root ``seed``.

    ``SeedSequence(seed).spawn(n)[i].generate_state(1, uint64)[0] >> 11`` (53
    bits, exact as a float64), mapped into the inclusive ``bounds`` of the
    backend's ``seed`` parameter (capped at ``2**53 - 1``).
    """
    lo = 0 if bounds[0] is None else int(bounds[0])
    hi = _SEED_MAX if bounds[1] is None else min(int(bounds[1]), _SEED_MAX)
    children = np.random.SeedSequence(seed).spawn(n)
    states = [int(c.generate_state(1, dtype=np.uint64)[0]) >> 11 for c in children]
    return [lo + s % (hi - lo + 1) for s in states]


def plan_tasks(scenes: Any, model: str, params: Mapping[str, Any] | None, runs: int,
               seed: int, store: Path) -> dict[str, Any]:
    """Every task of the sweep, validated before anything runs.

    Returns a dict with ``tasks`` (one dict per task in C order: ``index``,
    ``coords``, ``scene``, ``model``, checked ``params``, ``seed``, ``file``
    and ``path`` under ``store``), ``dims`` (``[(name, values)]``, ``run``
    last), ``units``, ``extra`` (per-scene coordinates of a list of scenes),
    ``fixed`` (the parameters not swept), ``seeded``, ``scene_dims`` and
    ``param_dims``.
    """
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
