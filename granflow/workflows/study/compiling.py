"""Each numba kernel set of the study compiled in one process only (a fresh install).

With an empty numba cache every worker process would compile the same
kernels on its first task: the deposition (a few seconds of CPU), the spot
kernels (about 14 s) and the kinematic fits (about 12 s), each on both cores.
Instead the first process that needs a set claims it and compiles it on a
small problem (so numba writes its cache); the others wait, and then load
the cache (about 1 s), while the claimant's core compiles and the other
core simulates or compiles something else. The study's parent process claims
the kinematic fits before its workers start (it compiles them while they
simulate; :func:`warm_and_open`). With a warm cache every set is loaded at
once and nobody waits. In one process (``workers = 1``) nothing is gated.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["WARM", "compile_once", "install_gates", "warm_and_open"]


def _warm_fits() -> None:
    """Compile the kernels of the study's kinematic fits (a hopper PDE and a silo series)."""
    from granflow.core.presets import choi2005
    from granflow.plugin.solve import solve

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        solve(choi2005("hopper", angle=45.0), model="kinematic")
        solve(choi2005("silo"), model="kinematic")


def _warm_packing() -> None:
    """Compile the deposition kernel (a packing of a few hundred grains)."""
    from granflow.core.geometry import Silo
    from granflow.core.scene import Scene
    from granflow.numerics import packing

    d = 3e-3
    c = packing.Container.from_scene(Scene(Silo(20 * d, 5 * d, 30 * d), d, 1e-3,
                                           observables=("tracks",)))
    packing.random_packing(c, d, 10 * d, np.random.default_rng(0), polydispersity=0.2)


def _warm_spot() -> None:
    """Compile the spot kernels: a few frames of a small silo."""
    from granflow.core.geometry import Silo
    from granflow.core.scene import Scene
    from granflow.plugin.solve import solve

    d = 3e-3
    scene = Scene(Silo(20 * d, 5.33 * d, 40 * d), d, 3e-3, observables=("tracks",))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        solve(scene, model="spot", duration=0.02, warmup=0.0, seed=0)


#: What a worker compiles before its first task of each kind (:func:`compile_once`).
WARM: dict[str, Callable[[], None]] = {
    "packing": _warm_packing, "spot": _warm_spot, "kinematic": _warm_fits,
}
#: In a worker process: ``name -> (claim lock, ready event)`` (:func:`install_gates`).
_GATES: dict[str, tuple[Any, Any]] = {}
#: Longest wait (s) for another process's compilation before compiling anyway.
_GATE_TIMEOUT_S = 900.0


def _warm(name: str) -> None:
    """``WARM[name]()``; an error is left to the task itself (this is only a head start)."""
    with contextlib.suppress(Exception):
        WARM[name]()


def compile_once(name: str) -> None:
    """Compile (or load from numba's cache) the kernels ``name`` in one process only.

    In a worker: the first worker to need them claims them and compiles them
    (``WARM[name]``, a small problem, so that numba writes its cache); the
    others wait until that is done and then load the cache (about 1 s) instead
    of compiling the same kernels again on the other core (a fresh install:
    the spot kernels are about 14 s of CPU, the kinematic fits' about 12 s; the
    parent claims those). Outside the workers (one process), nothing.
    """
    gate = _GATES.get(name)
    if gate is None:
        return
    claim, ready = gate
    if ready.is_set():
        return
    if claim.acquire(block=False):  # never released: claimed for the whole study
        try:
            _warm(name)
        finally:
            ready.set()
    else:
        ready.wait(timeout=_GATE_TIMEOUT_S)


def warm_and_open(ready: Any) -> None:
    """The parent's share (the kinematic fits), then let the workers' fits load the cache."""
    try:
        _warm("kinematic")
    finally:
        ready.set()


def install_gates(gates: dict[str, tuple[Any, Any]]) -> None:
    """In a worker process: the study's ``name -> (claim lock, ready event)`` gates."""
    _GATES.clear()
    _GATES.update(gates)
