"""Benchmark ``granflow.sweep``: ensemble speed-up on 2 workers, overhead per task.

Run on demand::

    python benchmarks/sweep.py [--runs 8] [--tasks 40]

1. An ensemble of a stochastic backend (``spot`` when registered, tracks of
   the paper's silo for a short record; otherwise a CPU-bound stand-in,
   said in the output) on a ``distributed.LocalCluster`` of 2 single-thread
   worker processes against 1. Workers are warmed up first (imports, numba
   caches) so the times measure the sweep, not the start-up; the runs
   alternate between the two clusters (best of ``--repeats``), and the CPU
   time the workers got per wall second is printed: on a shared machine a
   speed-up below 2 with "cores the workers got" near 1 means the second
   core was busy with other work, not that the sweep does not scale.
2. The overhead per task with the (fast, deterministic) ``kinematic``
   backend: sweep wall time / tasks, against a bare ``granflow.solve`` loop
   over the same grid (which writes nothing). The sweep's figure includes
   writing one netCDF file per task, the manifest and opening the combined
   dataset; the local ``processes`` figure also includes starting the
   process pool (each process imports granflow and loads the plugins).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

import granflow
from granflow import ModelBackend, ParameterSpec
from granflow.plugin.manager import get_model_registry
from granflow.workflows.sweep import sweep


class BurnModel(ModelBackend):
    """CPU-bound stand-in for a stochastic backend: a fixed amount of random draws.

    ``batches`` batches of 20 000 normal draws (a fixed amount of work, so a
    busy machine slows it down like a real backend); 3000 take about 0.7-1 s on
    one core of the development machine.
    """

    name: ClassVar[str] = "benchburn"
    observables = frozenset({"velocity", "tracks"})
    stochastic: ClassVar[bool] = True
    parameters = (
        ParameterSpec(name="batches", type=int, units="1", default=3000, bounds=(1, None)),
        ParameterSpec(name="seed", type=int, units="1", default=None, bounds=(0, 2**63 - 1)),
    )

    def solve(self, scene, /, *, batches=3000, seed=None):  # type: ignore[no-untyped-def]
        rng = np.random.default_rng(seed)
        total = 0.0
        for _ in range(batches):
            total += float(np.sum(rng.standard_normal(20_000) ** 2))
        g = scene.geometry
        x = np.linspace(-g.width / 2, g.width / 2, 9)
        z = np.asarray(scene.heights or (0.1,))
        v = np.full((len(z), len(x)), scene.plug_speed * (1.0 + 1e-9 * total))
        ds = granflow.field_dataset(x, z, v, 0.0 * v, scene=scene)
        ds.attrs.update(granflow_method="burn", granflow_error_estimate=1.0)
        return ds


def _register_burn() -> None:
    registry = get_model_registry()
    if BurnModel.name not in registry:
        registry.current_provider = "benchmarks/sweep.py"
        registry.add(BurnModel)
        registry.current_provider = "<unknown plugin>"


def _ensemble_case(stand_in: bool) -> tuple[str, Any, dict[str, Any], dict[str, Any], str]:
    """(model, scene, params, warm-up params, label)."""
    spot = granflow.models().get("spot")
    if not stand_in and spot is not None and spot.unavailable_reason() is None:
        scene = granflow.scenes.choi2005(observables=("tracks",))
        return ("spot", scene, {"duration": 0.04, "warmup": 0.02},
                {"duration": 0.04, "warmup": 0.02, "seed": 0},
                "spot (tracks, choi2005 silo, 0.02 s warm-up + 0.04 s record)")
    _register_burn()
    return ("benchburn", granflow.scenes.choi2005(), {"batches": 3000}, {"batches": 10, "seed": 0},
            "CPU-bound stand-in 'benchburn' "
            f"({'asked for' if stand_in else 'spot is not available'}), "
            "3000 x 20000 normal draws per run")


def _warm(model: str, scene: Any, params: dict[str, Any]) -> None:
    if model == "benchburn":
        _register_burn()
    granflow.solve(scene, model=model, **params)


def _cluster(n: int) -> Any:
    from distributed import LocalCluster

    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                        dashboard_address=":0", silence_logs=logging.CRITICAL)


def ensemble(runs: int, repeats: int, root: Path, stand_in: bool = False
             ) -> list[tuple[str, str, float]]:
    from distributed import Client

    model, scene, params, warm, label = _ensemble_case(stand_in)
    print(f"ensemble: {label}, runs = {runs}, best of {repeats}")
    times: dict[int, float] = {1: float("inf"), 2: float("inf")}
    # both clusters stay up (idle workers cost nothing) and the runs alternate,
    # so a change in the machine's load during the benchmark hits both alike
    with _cluster(1) as one, Client(one) as c1, _cluster(2) as two, Client(two) as c2:
        clients = {1: c1, 2: c2}
        for c in clients.values():
            c.run(_warm, model, scene, warm)
        cores: dict[int, float] = {}
        for rep in range(repeats):
            for n, client in clients.items():
                cpu0 = client.run(time.process_time)
                t0 = time.perf_counter()
                ds = sweep(scene, model, params=params, runs=runs, seed=1, client=client,
                           store=root / f"ensemble-{n}-{rep}", progress=False)
                wall = time.perf_counter() - t0
                ds.close()
                cpu1 = client.run(time.process_time)
                if wall < times[n]:
                    times[n] = wall
                    cores[n] = sum(cpu1[w] - cpu0[w] for w in cpu1) / wall
    return [
        ("ensemble, 1 worker", f"{runs} tasks", times[1]),
        ("ensemble, 2 workers", f"{runs} tasks", times[2]),
        ("speed-up 2 vs 1", "target >= 1.7", times[1] / times[2]),
        ("cores the workers got, 1 worker", "CPU s / wall s", cores[1]),
        ("cores the workers got, 2 workers", "CPU s / wall s", cores[2]),
    ]


def overhead(tasks: int, root: Path) -> list[tuple[str, str, float]]:
    from distributed import Client

    scene = granflow.scenes.choi2005()
    b = list(np.linspace(0.002, 0.006, tasks))
    granflow.solve(scene, model="kinematic", b=b[0])  # warm
    t0 = time.perf_counter()
    for value in b:
        granflow.solve(scene, model="kinematic", b=value)
    bare = (time.perf_counter() - t0) / tasks
    rows = [("kinematic bare solve loop", "per task", bare)]
    for scheduler in ("sync", "threads", "processes"):
        t0 = time.perf_counter()
        sweep(scene, "kinematic", params={"b": b}, store=root / f"k-{scheduler}",
              scheduler=scheduler, workers=2, progress=False).close()
        rows.append((f"kinematic sweep, {scheduler}", "per task",
                     (time.perf_counter() - t0) / tasks))
    with _cluster(2) as cluster, Client(cluster) as client:
        client.run(_warm, "kinematic", scene, {"b": 0.004})
        t0 = time.perf_counter()
        sweep(scene, "kinematic", params={"b": b}, store=root / "k-dist", client=client,
              progress=False).close()
        rows.append(("kinematic sweep, distributed 2 workers", "per task",
                     (time.perf_counter() - t0) / tasks))
        t0 = time.perf_counter()
        sweep(scene, "kinematic", params={"b": b}, store=root / "k-dist", client=client,
              progress=False).close()
        rows.append(("kinematic resume (all in store), distributed", "per task",
                     (time.perf_counter() - t0) / tasks))
    return rows


def _load() -> str:
    try:
        return ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=8, help="ensemble members (default 8)")
    parser.add_argument("--tasks", type=int, default=40, help="kinematic grid size (default 40)")
    parser.add_argument("--repeats", type=int, default=2, help="ensemble repeats (best taken)")
    parser.add_argument("--stand-in", action="store_true",
                        help="use the CPU-bound stand-in even when spot is available")
    args = parser.parse_args(argv)
    print(f"granflow {granflow.__version__}, {os.cpu_count()} cores, "
          f"python {sys.version.split()[0]}, load average {_load()} (other work skews timings)")
    with tempfile.TemporaryDirectory(prefix="granflow-bench-sweep-") as tmp:
        rows = ensemble(args.runs, args.repeats, Path(tmp), args.stand_in)
        rows += overhead(args.tasks, Path(tmp))
    print(f"load average after: {_load()}")
    width = max(len(r[0]) for r in rows)
    print(f"\n{'case':<{width}}  {'':<14}  value")
    for name, what, value in rows:
        if name.startswith("cores"):
            text = f"{value:.2f} cores"
        elif name.startswith("speed-up"):
            text = f"{value:.2f} x"
        else:
            text = f"{value * 1e3:.1f} ms" if value < 1 else f"{value:.2f} s"
        print(f"{name:<{width}}  {what:<14}  {text}")
    base = next(v for n, _, v in rows if n == "kinematic bare solve loop")
    for name, _, value in rows:
        if name.startswith("kinematic sweep"):
            print(f"overhead {name.removeprefix('kinematic sweep, ')}: "
                  f"{(value - base) * 1e3:.1f} ms per task over the bare solve")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
