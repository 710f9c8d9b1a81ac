"""Ensembles and parameter sweeps on dask: :func:`granflow.sweep`.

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
or partly failed sweep resumes with only the missing tasks. An existing
directory becomes a store only if it is empty or already one (its
``manifest.json`` has ``granflow_sweep_version``): an unrelated directory or
``manifest.json`` is refused, never written into.

Scheduling
----------
With a ``distributed.Client`` the tasks are submitted to it with
``retries=retries`` (a task whose worker dies is run again). Without one,
``scheduler`` picks dask's local ``"threads"`` (default; shares the
process, so test-only backends work), ``"processes"``, ``"sync"``, or
``"distributed"`` (a temporary ``LocalCluster`` of ``workers`` single-thread
processes on the loopback interface, without a dashboard, closed
afterwards). An exception raised by a backend is never retried: it is
recorded and, after all other tasks have finished, raised as one
:class:`SweepError` listing every failed task.

Modules
-------
* :mod:`~granflow.workflows.sweep.grid`: the axes, the task seeds, the
  validated task list;
* :mod:`~granflow.workflows.sweep.store`: one task (:func:`run_task`), the
  manifest, the combined dataset, :func:`open_task`;
* :mod:`~granflow.workflows.sweep.execution`: :func:`sweep`, the schedulers
  and the progress line;
* :mod:`~granflow.workflows.sweep.toml_file`: sweeps defined in TOML files
  (data only: no program, scheduler address or store outside the file's
  directory; those come from the Python API or the command line).
"""

from __future__ import annotations

from granflow.exceptions import SweepError
from granflow.workflows.sweep.execution import SCHEDULERS, sweep
from granflow.workflows.sweep.grid import SCENE_FIELDS, task_seeds
from granflow.workflows.sweep.store import MANIFEST, open_task, run_task
from granflow.workflows.sweep.toml_file import read_sweep_toml, sweep_from_toml

__all__ = [
    "MANIFEST", "SCENE_FIELDS", "SCHEDULERS", "SweepError", "open_task", "read_sweep_toml",
    "run_task", "sweep", "sweep_from_toml", "task_seeds",
]
