"""Benchmark: the planner's cost model against measured wall time, backend by backend.

Run::

    python benchmarks/planner.py [--quick] [--out DIR]

For each case, every backend's ``estimate(scene)`` (predicted seconds) is set
beside the best of ``repeats`` measured ``granflow.solve`` calls after a JIT
warm-up, as the ratio predicted / measured. The planner needs the ratio to be
within a factor of a few (it ranks backends whose costs differ by orders of
magnitude); the table marks ratios outside [0.2, 5]. The measured times
depend on the machine and its load, which is why this lives here and not in
the unit tests (the predicted *error* is checked there: it does not depend
on the CPU). Prints a table and writes ``planner_cost.png`` into ``--out``
(default ``benchmarks/out``).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import granflow  # noqa: E402

D = 3e-3
SMALL_SILO = granflow.Scene(granflow.Silo(30 * D, 6 * D, 60 * D), D, 2e-4, observables=("tracks",))

#: (label, model, scene, parameters)
CASES = [
    ("kinematic silo", "kinematic", granflow.scenes.choi2005(), {}),
    ("kinematic hopper 45, tol 1e-5", "kinematic",
     granflow.scenes.choi2005("hopper", angle=45, tol=1e-5), {}),
    ("nonlinear silo", "nonlinear", granflow.scenes.choi2005(), {}),
    ("spot small silo", "spot", SMALL_SILO, {"duration": 0.1, "warmup": 0.02, "seed": 1}),
    ("void small silo", "void", SMALL_SILO, {"duration": 0.5, "warmup": 0.1, "seed": 1}),
]
BAND = (0.2, 5.0)


def measure(model: str, scene: granflow.Scene, params: dict, repeats: int) -> tuple[float, float]:
    """(predicted s, best measured s) of ``granflow.solve(scene, model, **params)``."""
    backend = granflow.models()[model]
    granflow.solve(scene, model=model, **params)  # JIT warm-up, caches
    predicted = backend.estimate(scene, **backend.check_params(params)).seconds
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        granflow.solve(scene, model=model, **params)
        best = min(best, time.perf_counter() - t0)
    return float(predicted), float(best)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two repeats instead of five")
    ap.add_argument("--out", default=str(Path(__file__).parent / "out"), help="figure folder")
    args = ap.parse_args(argv)
    repeats = 2 if args.quick else 5
    header = f"{'case':<32} {'predicted s':>12} {'measured s':>11} {'ratio':>7}  in band"
    print(header)
    print("-" * len(header))
    rows = []
    for label, model, scene, params in CASES:
        pred, meas = measure(model, scene, params, repeats)
        ratio = pred / meas
        ok = BAND[0] <= ratio <= BAND[1]
        rows.append((label, ratio))
        print(f"{label:<32} {pred:>12.3g} {meas:>11.3g} {ratio:>7.2f}  {'yes' if ok else 'NO'}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nmachine: {os.cpu_count()} cores, load average {load:.1f}; best of {repeats} "
          f"after a warm-up; python {sys.version.split()[0]}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    ax.barh([r[0] for r in rows], [r[1] for r in rows], color="tab:blue")
    ax.axvspan(*BAND, color="tab:green", alpha=0.12, label="band the planner needs")
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("predicted / measured wall time")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "planner_cost.png", dpi=120)
    print(f"figure: {out / 'planner_cost.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
