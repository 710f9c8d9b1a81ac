"""Benchmark of the ``dem`` backend (LAMMPS) against the published figure and the spot model.

    python benchmarks/dem.py [--quick]

A 2-D silo of about 4,000 disks (L = 40 d, W = 6 d, d = 3 mm, filled to
100 d; the default contact law of PHYSICS.md), on one core:

1. the raw engine: LAMMPS through its Python module, ``run`` of a block of
   time steps of the settling pile, 2 tau after the fill (no Python work in between), in
   nanoseconds per particle-step, beside the published LAMMPS figure for
   granular flow on one core quoted in issue #11 (about 86 ns per
   particle-step);
2. the whole backend, ``granflow.solve(model="dem")`` (settling, then the
   flowing silo with re-insertion every 0.1 tau and frames at 125 s-1):
   particle-steps per second over its engine time, and wall seconds per
   simulated second;
3. the spot backend in the same scene (its ``flow_rate`` set to the flux the
   DEM measured, its default relaxation every 10 steps): wall seconds per
   simulated second.

Prints a table and writes ``benchmarks/out/dem_cost.png`` (``--out DIR``: there).
Without LAMMPS it prints why and exits 0. Each timing is the
best of ``--repeat`` (the machine may be shared: state the load).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

import granflow

#: Published LAMMPS cost of a granular (chute) benchmark on one core (ns per particle-step).
PUBLISHED_NS = 86.0
D = 3e-3


def scene() -> granflow.Scene:
    """The benchmark silo: L = 40 d, W = 6 d, window to 90 d (filled to 100 d)."""
    return granflow.Scene(granflow.Silo(40 * D, 6 * D, 140 * D), D, 1e-3,
                          window=(-20 * D, 20 * D, 0.0, 90 * D), observables=("tracks",))


def raw_engine(steps: int, repeat: int) -> tuple[int, float, float]:
    """Grains and best seconds per particle-step of bare LAMMPS runs of ``steps``.

    Twice: as one LAMMPS ``run`` call, and as the backend runs it, in calls of
    at most ``PARTICLE_STEPS_PER_CALL`` particle-steps (so that Ctrl-C is seen
    between calls); the second number is the cost of that interruptibility.
    """
    from granflow_dem._fill import _reduced_container, initial_fill
    from granflow_dem._lammps import PythonEngine
    from granflow_dem.model import DemModel

    backend = DemModel()
    sc = scene()
    cfg = backend._config(sc, backend.check_params({"seed": 1}))
    lay = backend._layout(sc, cfg)
    c = _reduced_container(sc)
    x, z, dia = initial_fill(c, cfg["top"], cfg["d_range"], np.random.default_rng(1))
    engine = PythonEngine(lay, x, z, dia)
    try:
        engine.run(20000)  # 2 tau: the lattice has collapsed into a contact network
        best = math.inf
        best_calls = math.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            engine._run_call(steps)
            best = min(best, (time.perf_counter() - t0) / (steps * x.size))
            t0 = time.perf_counter()
            engine.run(steps)
            best_calls = min(best_calls, (time.perf_counter() - t0) / (steps * x.size))
    finally:
        engine.close()
    return x.size, best, best_calls


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the table; write the PNG."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (noisier timings)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "out"),
                    help="folder of the PNG (default benchmarks/out)")
    args = ap.parse_args(argv)
    reason = granflow.models()["dem"].unavailable_reason()
    if reason is not None:
        print(f"skipped: {reason}")
        return 0
    steps = 2000 if args.quick else 10000
    duration = 0.024 if args.quick else 0.08
    sc = scene()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {os.cpu_count()} cores, load average {load:.2f} at start")

    n, per_step, per_step_calls = raw_engine(steps, args.repeat)
    t0 = time.perf_counter()
    ds = granflow.solve(sc, model="dem", seed=1, settle=0.1, warmup=0.0,
                        duration=duration)
    wall_dem = time.perf_counter() - t0
    a = ds.attrs
    flow_steps = a["dem_particle_steps"]
    dem_rate = flow_steps / a["dem_engine_s"]
    lammps_rate = flow_steps / a["dem_lammps_s"]
    tau = a["dem_tau"]
    t_sim = a["dem_settle_time"] + duration  # simulated time of the whole run (s)
    dem_s_per_s = a["dem_engine_s"] / t_sim
    Q = a["dem_flow_rate"]
    if not Q > 0:
        Q = granflow.scenes.beverloo_flow_rate(6 * D, D)
    spot_scene = sc.replace(flow_rate=Q)
    best_spot = math.inf
    for _ in range(max(args.repeat - 1, 1)):
        t0 = time.perf_counter()
        granflow.solve(spot_scene, model="spot", seed=1, warmup=0.0, duration=duration)
        best_spot = min(best_spot, time.perf_counter() - t0)
    spot_s_per_s = best_spot / duration

    rows = [
        ("LAMMPS raw run (collapsing fill, 2-3 tau)", f"{per_step * 1e9:8.1f} ns",
         f"{1 / per_step:10.3g}"),
        ("  the same in interruptible calls (Ctrl-C)", f"{per_step_calls * 1e9:8.1f} ns",
         f"{1 / per_step_calls:10.3g}"),
        ("LAMMPS runs inside the backend (settle + flow)", f"{1e9 / lammps_rate:8.1f} ns",
         f"{lammps_rate:10.3g}"),
        ("dem backend in all (with Python re-insertion, frames)", f"{1e9 / dem_rate:8.1f} ns",
         f"{dem_rate:10.3g}"),
        ("published LAMMPS granular, one core", f"{PUBLISHED_NS:8.1f} ns",
         f"{1e9 / PUBLISHED_NS:10.3g}"),
    ]
    print(f"\nsilo L = 40 d, W = 6 d, {n} disks, dt = 1e-4 tau (tau = {tau * 1e3:.2f} ms)")
    print(f"{'':54s} {'per particle-step':>18s} {'particle-steps/s':>17s}")
    for name, ns, rate in rows:
        print(f"{name:54s} {ns:>18s} {rate:>17s}")
    print(f"\ncost per simulated second of flow (same scene, Q = {Q:.3g} m2/s measured by DEM):")
    print(f"  dem : {dem_s_per_s:10.1f} s/s  ({1 / (tau * 1e-4):.3g} steps per second "
          f"of physical time)")
    print(f"  spot: {spot_s_per_s:10.1f} s/s  (relax=10)")
    print(f"  ratio dem / spot: {dem_s_per_s / spot_s_per_s:.3g}")
    print(f"  measured discharge: J = {a['dem_number_flux']:.4g} +- "
          f"{a['dem_number_flux_err']:.2g} grains/s, Q = {Q:.4g} +- "
          f"{a['dem_flow_rate_err']:.2g} m2/s, phi = {a['dem_packing_fraction']:.3f}")
    print(f"  (dem wall time of the solve: {wall_dem:.1f} s)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.6))
    labels = ["LAMMPS raw\n(fill)", "LAMMPS in\nbackend", "dem backend\nin all", "published"]
    vals = [per_step * 1e9, 1e9 / lammps_rate, 1e9 / dem_rate, PUBLISHED_NS]
    ax1.bar(labels, vals, color=["C0", "C9", "C1", "C7"])
    ax1.set_ylabel("ns per particle-step")
    ax1.set_title(f"2-D silo, {n} disks, one core")
    ax2.bar(["dem", "spot"], [dem_s_per_s, spot_s_per_s], color=["C1", "C2"])
    ax2.set_yscale("log")
    ax2.set_ylabel("wall s per simulated s")
    ax2.set_title("same scene")
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "dem_cost.png", dpi=120)
    print(f"\nwrote {out / 'dem_cost.png'}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"load average {load:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
