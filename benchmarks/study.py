"""Benchmark: where the time of ``granflow study`` goes, stage by stage.

Run::

    python benchmarks/study.py [--quick] [--task KEY] [--fresh-jit] [--out DIR]

Without ``--task`` the whole study runs (``--quick``: the quick
configuration) in a temporary folder, and every stage is timed: each
simulation task in its worker process (the simulation, then its field and
fits, then the silo's diffusion), the merge of the fits, the flow rate,
diffusion and Peclet numbers, the archives and the report. With ``--task
KEY`` (``silo_W16``, ``hopper45``, ``silo_W20``, ``void_silo_W16``, ...) only
that task of the configuration runs, in this process: one geometry of the
full study without running it all.

Both wall and CPU times are printed, with the load average at the start and
the end: the machine may be shared, and the CPU time is what does not depend
on the other work. From the tasks' CPU times the table also gives the wall
time the study would take on an idle machine with its worker processes
(longest task first onto the first free worker, the study's own order) plus
the CPU time of the stages that run in the calling process. ``--fresh-jit``
points ``NUMBA_CACHE_DIR`` at an empty folder first, so the numba
compilation of a fresh install is included. Writes ``study_stages.png``
(CPU and wall time per stage) into ``--out`` (default ``benchmarks/out``).
"""

from __future__ import annotations

import os
import sys
import tempfile

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
if "--fresh-jit" in sys.argv:  # before numba is imported anywhere
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="granflow-jit-")

import argparse  # noqa: E402
import heapq  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

from granflow.workflows.study import FULL, QUICK, run_study  # noqa: E402
from granflow.workflows.study.running import _solve_task, _tasks  # noqa: E402


def idle_wall(task_cpu: list[float], workers: int) -> float:
    """Wall time of ``task_cpu`` (longest first) on ``workers`` idle cores."""
    free = [0.0] * max(workers, 1)
    for c in sorted(task_cpu, reverse=True):
        t = heapq.heappop(free)
        heapq.heappush(free, t + c)
    return max(free)


def z2_noise(ens) -> float:
    """Median standard error over runs of v in the two 1.6 d cell rows around z2, over v*."""
    import numpy as np

    from granflow.core.presets import CHOI2005

    z = ens["z"].values
    rows = np.argsort(np.abs(z - CHOI2005["z2"]))[:2]
    sem = ens["v_sem"].isel(z=rows).values
    vstar = float(ens.attrs["scene_flow_rate"]) / float(ens.attrs["scene_width"])
    return float(np.nanmedian(sem)) / vstar


def whole(cfg, seed: int) -> tuple[list[tuple[str, float, float]], float, float]:
    """Run the study; rows (stage, wall, CPU), the idle estimate and the total wall."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = run_study(tmp, config=cfg, seed=seed, progress=True)
        wall = time.perf_counter() - t0
    rows = []
    tasks = sorted({k.split(" ", 1)[1] for k in res.cpu if k.startswith("solve ")})
    task_cpu = []
    for key in tasks:
        for part in ("solve", "fit", "diffusion"):
            name = f"{part} {key}"
            if name in res.cpu:
                rows.append((f"{key}: {part}", res.timings[name], res.cpu[name]))
        task_cpu.append(sum(res.cpu.get(f"{p} {key}", 0.0) for p in ("solve", "fit",
                                                                        "diffusion")))
    serial = 0.0
    for stage in ("simulations", "fits", "flow rate", "diffusion", "archives", "report"):
        if stage in res.timings:
            cpu = res.cpu.get(stage, float("nan"))
            rows.append((f"stage: {stage}", res.timings[stage], cpu))
            if stage != "simulations":
                serial += cpu
    rows.append(("total", res.timings["total"], float("nan")))
    for key, g in res.geometries.items():
        if "v_sem" in g["ens"]:
            print(f"noise at z2, {key}: median v_sem / v* = {z2_noise(g['ens']):.4f}")
    return rows, idle_wall(task_cpu, cfg.workers) + serial, wall


def one_task(cfg, key: str, seed: int) -> list[tuple[str, float, float]]:
    """Run one task of ``cfg`` in this process; rows (part, wall, CPU)."""
    tasks = {t.key: t for t in _tasks(cfg, seed)}
    if key not in tasks:
        raise SystemExit(f"no task {key!r}; the configuration has {', '.join(tasks)}")
    out = _solve_task(tasks[key], cfg.max_track_elements)
    ens = out["analysis"].get("ens")
    if ens is not None and "v_sem" in ens:
        print(f"noise at z2, {key}: median v_sem / v* = {z2_noise(ens):.4f}; b(z1) = "
              f"{out['analysis']['b_z1'] / 3e-3:.3f} +- {out['analysis']['b_z1_err'] / 3e-3:.3f} d"
              f", b(z2) = {out['analysis']['b_z2'] / 3e-3:.3f} +- "
              f"{out['analysis']['b_z2_err'] / 3e-3:.3f} d, Q = {out['analysis']['Q']:.4g}")
    return [(f"{key}: {p}", out[f"{p}_s"], out[f"{p}_cpu_s"])
            for p in ("solve", "fit", "diffusion") if out[f"{p}_s"] > 0] + [
        (f"{key}: total", out["total_s"], out["total_cpu_s"])]


def plot(rows: list[tuple[str, float, float]], path: Path, title: str) -> None:
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover
        print(f"matplotlib not available ({exc}); no PNG")
        return
    import numpy as np

    shown = [r for r in rows if r[0] != "total"]
    fig = Figure(figsize=(8.0, 0.3 * len(shown) + 1.5), layout="constrained")
    ax = fig.add_subplot()
    y = np.arange(len(shown))
    ax.barh(y - 0.2, [r[2] for r in shown], 0.4, label="CPU")
    ax.barh(y + 0.2, [r[1] for r in shown], 0.4, label="wall")
    ax.set_yticks(y, [r[0] for r in shown], fontsize="small")
    ax.invert_yaxis()
    ax.set_xlabel("time [s]")
    ax.set_title(title, fontsize="small")
    ax.legend()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the quick configuration")
    ap.add_argument("--task", default=None, metavar="KEY",
                    help="run only this task of the configuration (e.g. hopper45)")
    ap.add_argument("--fresh-jit", action="store_true",
                    help="an empty numba cache: include the compilation of a fresh install")
    ap.add_argument("--full-windows", action="store_true",
                    help="every scene records the paper's 50 cm window (short_windows=False)")
    ap.add_argument("--seed", type=int, default=2005)
    ap.add_argument("--out", default=str(Path(__file__).parent / "out"), help="figure folder")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    if args.full_windows:
        cfg = replace(cfg, short_windows=False)
    load0 = os.getloadavg()
    if args.task:
        rows = one_task(cfg, args.task, args.seed)
        estimate = wall = float("nan")
    else:
        rows, estimate, wall = whole(cfg, args.seed)
    load1 = os.getloadavg()
    width = max(len(r[0]) for r in rows)
    print(f"{'stage':<{width}} {'wall s':>9} {'CPU s':>9}")
    print("-" * (width + 20))
    for name, w, c in rows:
        print(f"{name:<{width}} {w:>9.1f} {c:>9.1f}")
    jit = ("fresh numba cache" if args.fresh_jit else "numba cache as found") + (
        ", every window 50 cm" if args.full_windows else "")
    print(f"\nconfiguration '{cfg.name}' ({cfg.workers} worker processes), {jit}; "
          f"{os.cpu_count()} cores; load average (1, 5, 15 min) at the start "
          f"{', '.join(f'{v:.1f}' for v in load0)}, at the end "
          f"{', '.join(f'{v:.1f}' for v in load1)}; python {sys.version.split()[0]}")
    if not args.task:
        print(f"measured wall {wall:.1f} s; on an idle machine (the tasks' CPU times, longest "
              f"first on {cfg.workers} workers, plus the stages in the calling process): "
              f"about {estimate:.0f} s")
    name = (f"study_{cfg.name}" + (f"_{args.task}" if args.task else "")
            + ("_full_windows" if args.full_windows else ""))
    plot(rows, Path(args.out) / f"{name}.png",
         f"granflow study '{cfg.name}'{' ' + args.task if args.task else ''}: {jit}, load "
         f"{load0[0]:.1f}-{load1[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
