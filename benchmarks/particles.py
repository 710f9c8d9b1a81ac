"""Benchmark of the particle backends (run on demand, not a test).

    python benchmarks/particles.py [--quick]

Prints, on one core (numba kernels are single-threaded; each timing is the
best of several repeats, since the machine may be shared):

* compile (or cache-load) time of the kernels, separately;
* spot moves per second and grain updates per second, without relaxation
  and with a relaxation sweep after every move, in the paper's 2-D silo
  (L = 67 d, W = 5.33 d, filled to 177 d: about 12,000 disks), against the
  published cost of the original 3-D C++ code (Rycroft et al.: 7.15 us per
  spot move, 115 us per relaxation) and the 2-D targets (0.7 us, 10 us);
* the void model's steps per second (both variants);
* a synthetic paper-silo experiment: ``granflow.solve`` with 3 runs
  (spot with its defaults -- 0.1 s recorded after 0.02 s, relax=10 -- and
  with relax=1; void lattice over 2 s) -- wall time, and the wall time per
  simulated second.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

import granflow
from granflow import particles as gp

PUBLISHED_MOVE_US = 7.15
PUBLISHED_RELAX_US = 115.0
TARGET_MOVE_US = 0.7
TARGET_RELAX_US = 10.0


def _setup(K, scene: granflow.Scene, seed: int = 1):  # type: ignore[no-untyped-def]
    d = scene.grain_diameter
    container = gp.Container.from_scene(scene)
    top = gp.fill_height(scene, 10 * d + 2.5 * d)
    rng = np.random.default_rng(seed)
    px, pz = gp.initial_packing(container, d, top, rng)
    n = px.size
    alive = np.ones(n, dtype=np.bool_)
    h = 1.25 * d  # as granflow_spot.model
    L2 = container.array[gp.GEO_L2]
    ncx = int(math.ceil((2 * L2 + 2 * d) / h)) + 1
    ncz = int(math.ceil((top + 12 * d) / h)) + 1
    grid = np.array([-L2 - d, -d, h, ncx, ncz], dtype=np.float64)
    head = np.full(ncx * ncz, -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    prv = np.full(n, -1, dtype=np.int64)
    pcell = np.full(n, -1, dtype=np.int64)
    K.build_cells(px, pz, alive, grid, head, nxt, prv, pcell)
    return {
        "px": px, "pz": pz, "alive": alive, "grid": grid, "head": head, "nxt": nxt, "prv": prv,
        "pcell": pcell, "geo": container.array, "d": d, "top": top, "rng": rng,
        "exitq": np.zeros(n, np.int64), "buf_idx": np.zeros(n, np.int64),
        "buf_dx": np.zeros(n), "buf_dz": np.zeros(n), "mark": np.zeros(n, np.bool_),
        "stats": np.zeros(5),
    }


def _run(K, s, n_spots: int, relax: int, repeat: int = 1) -> tuple[float, float, float]:
    """Best of ``repeat`` timings (the machine may be shared): (seconds, moves, sweeps)."""
    best = None
    for _ in range(repeat):
        out = _run_once(K, s, n_spots, relax)
        if best is None or out[0] / max(out[1], 1) < best[0] / max(best[1], 1):
            best = out
    assert best is not None
    return best


def _run_once(K, s, n_spots: int, relax: int) -> tuple[float, float, float]:
    d = s["d"]
    s["stats"][:] = 0.0
    t0 = time.perf_counter()
    K.run_spots(s["px"], s["pz"], s["alive"], s["grid"], s["head"], s["nxt"], s["prv"],
                s["pcell"], s["geo"], d, 1.3 * d, 0.0024, 2.5 * d, 0.1 * d, d, relax, 0.8,
                s["top"], s["top"] - 6.5 * d, n_spots, np.inf, s["rng"], s["exitq"], 0,
                s["stats"], s["buf_idx"], s["buf_dx"], s["buf_dz"], s["mark"])
    dt = time.perf_counter() - t0
    return dt, float(s["stats"][0]), float(s["stats"][1])


def _grain_updates(K, s, n_moves: int) -> float:  # type: ignore[no-untyped-def]
    """Mean number of grains inside a spot (one move updates that many)."""
    d = s["d"]
    rs = 2.5 * d
    inside = ((s["px"][:, None] - 0.0) ** 2 + (s["pz"][:, None] - 40 * d) ** 2 < rs * rs).sum()
    return float(inside)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer spots, 1 run experiment")
    args = ap.parse_args(argv)
    scene = granflow.scenes.choi2005("silo", observables=("tracks",))
    t0 = time.perf_counter()
    from granflow_spot import _kernels as K

    s = _setup(K, scene)
    _run(K, s, 1, 0)
    _run(K, s, 1, 1)
    compile_s = time.perf_counter() - t0
    print(f"spot kernels: import + compile/cache-load {compile_s:.2f} s; {s['px'].size} disks, "
          f"filled to {s['top'] / scene.grain_diameter:.0f} d")
    n_spots = 20 if args.quick else 50
    repeat = 3 if args.quick else 7
    rows = []
    dt0, moves0, _ = _run(K, s, n_spots, 0, repeat)
    per_move = dt0 / moves0
    dt1, moves1, relax1 = _run(K, s, n_spots, 1, repeat)
    per_relax = (dt1 - moves1 * per_move) / relax1
    dt10, moves10, relax10 = _run(K, s, n_spots, 10, repeat)
    g = _grain_updates(K, s, 1)
    rows.append(("spot move (no relaxation)", per_move * 1e6, PUBLISHED_MOVE_US, TARGET_MOVE_US,
                 1.0 / per_move, g / per_move))
    rows.append(("relaxation sweep (relax=1)", per_relax * 1e6, PUBLISHED_RELAX_US,
                 TARGET_RELAX_US, relax1 / dt1, float("nan")))
    rows.append(("move + sweep every 10th", dt10 / moves10 * 1e6, float("nan"), float("nan"),
                 moves10 / dt10, g * moves10 / dt10))
    print()
    print(f"{'operation':32s} {'us each':>9s} {'C++ 3-D':>9s} {'target':>8s} {'per s':>12s} "
          f"{'grain upd/s':>12s}")
    for name, us, pub, tgt, rate, gu in rows:
        pub_s = f"{pub:9.2f}" if math.isfinite(pub) else f"{'-':>9s}"
        tgt_s = f"{tgt:8.2f}" if math.isfinite(tgt) else f"{'-':>8s}"
        ok = "" if not math.isfinite(tgt) else ("  ok" if us < tgt else "  MISSED")
        gu_s = f"{gu:12.3g}" if math.isfinite(gu) else f"{'-':>12s}"
        print(f"{name:32s} {us:9.3f} {pub_s} {tgt_s} {rate:12.3g} {gu_s}{ok}")
    print(f"(a spot holds about {g:.0f} grains; grain updates/s = grains moved per second)")

    # void kernels
    print()
    for variant in ("lattice", "offlattice"):
        kw = {"variant": variant, "duration": 0.02, "seed": 1}
        ds = granflow.solve(scene, model="void", warmup=0.0, **kw)
        t = time.perf_counter()
        ds = granflow.solve(scene, model="void", warmup=2.0, **kw)
        dt = time.perf_counter() - t
        voids = ds.attrs["void_count"]
        print(f"void {variant:10s}: {voids:.0f} voids in {dt:.3f} s "
              f"({voids / dt:.3g} voids/s, whole solve incl. packing and tracks)")

    # synthetic paper-silo experiment
    print()
    runs = 1 if args.quick else 3
    for model, params in (("spot", {"duration": 0.1, "warmup": 0.02, "relax": 10}),
                          ("spot", {"duration": 0.1, "warmup": 0.02, "relax": 1}),
                          ("void", {"duration": 2.0, "warmup": 0.2})):
        t = time.perf_counter()
        ds = granflow.solve(scene, model=model, runs=runs, seed=2005, **params)
        dt = time.perf_counter() - t
        sim = runs * (params["duration"] + params["warmup"])
        print(f"paper silo, {model}, {runs} runs, {params}: {dt:.2f} s wall "
              f"({dt / sim:.3g} s per simulated s), "
              f"{ds.sizes['particle']} trajectories x {ds.sizes['time']} frames, "
              f"error estimate {ds.attrs['granflow_error_estimate']:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
