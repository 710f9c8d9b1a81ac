"""Benchmark of the particle backends (run on demand, not a test).

    python benchmarks/particles.py [--quick] [--experiment-only | --no-experiment]
                                   [--window band|paper] [--duration S] [--warmup S]
                                   [--one-sweep-too] [--baseline DIR]

Prints, on one core (numba kernels are single-threaded; each kernel timing is
the CPU time of the thread, best of several repeats, since the machine may be
shared and wall time then counts the other jobs too):

* compile (or cache-load) time of the kernels, separately;
* spot moves per second and grain updates per second, without relaxation
  and with a relaxation sweep after every move (and with the default
  relaxation: every 10th move, repeated until no overlap above 1 %, side by side
  with one sweep per relaxation, alternating, best of the repeats of each: their
  ratio is issue #20's item 6, target at most 1.5), in the paper's 2-D silo
  (L = 67 d, W = 5.33 d, filled to 179 d: about 12,000 disks), against the
  published cost of the original 3-D C++ code (Rycroft et al.: 7.15 us per
  spot move, 115 us per relaxation) and the 2-D targets (0.7 us, 10 us);
* with ``--baseline DIR`` (another checkout, e.g. ``git worktree add DIR HEAD``),
  the per-move costs (move only, one sweep every 10th move, the 1 % guarantee,
  and its ratio) of this code and of DIR side by side: each measured in its own
  process (``PYTHONPATH=DIR:DIR/plugins`` for the baseline), alternating, best
  of the rounds of each, so both see the same load;
* the void model's steps per second (both variants);
* the synthetic paper-silo experiment of issue #5: the Spot Model (default
  parameters, relax=10) in the paper's silo, 3 runs simulated in parallel
  on 2 threads (``workers=2``; the kernels release the GIL), mean-flow
  fields on the paper's 1.6 d cells, and their statistical noise in the
  flowing region of the cell row containing z = 29.1 d; target: at most 3 %
  relative noise within 3 minutes of wall time on the 2-core machine.

Warm-up 0.5 s: under relaxation the packing at z = 29 d compacts from its
initial area fraction 0.79 to about 0.88 within 0.5 s, then stays (measured
over 3 s in 0.25 s blocks: block means of the flowing cells within +-2.5 %,
no trend). The experiment simulates only what the measurement needs: its
window is the full width and the three 1.6 d cell rows around z = 29.1 d (27.2-32.0 d), so
the packing is filled to 44 d instead of the camera window's 179 d (the flow
below a height does not depend on the grains above it in the Spot Model; the
free surface stays 12.5 d above the window). ``--window paper`` uses the
camera window (20 x 50 cm) instead: four times the work (measured: 173 CPU s
for the 3 runs, so at least about 115 s of wall time on two free cores, the
third run alone on one; 207-268 s while other jobs shared the cores).

Noise estimate (stated, not tuned): batch means. Each run's record is cut
into ``--blocks`` equal time blocks; the mean downward speed of a cell is
the mean of its ``3 x blocks`` block means, and its standard error is their
standard deviation (ddof=1) over ``sqrt(3 x blocks)``. Spot passages are
independent events, so blocks of 0.3 s (500-1,000 spot passages over each
flowing cell) are independent to a good approximation; the run-to-run standard error (2
degrees of freedom only) is printed alongside as a check. The flowing region
is the cells of that row whose mean speed is at least the plug speed
``v* = Q / L``. The criterion is on the largest relative noise there.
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
from granflow.numerics import particles as gp

PUBLISHED_MOVE_US = 7.15
PUBLISHED_RELAX_US = 115.0
TARGET_MOVE_US = 0.7
TARGET_RELAX_US = 10.0


def _setup(K, scene: granflow.Scene, seed: int = 1):  # type: ignore[no-untyped-def]
    d = scene.grain_diameter
    container = gp.Container.from_scene(scene)
    top = gp.fill_height(scene, 10 * d + 2.5 * d)
    rng = np.random.default_rng(seed)
    px, pz, rad = gp.random_packing(container, d, top, rng)
    n = px.size
    from granflow_spot._simulate import cell_lists

    g = K.Grains(px, pz, rad, np.ones(n, dtype=np.bool_))
    return {"g": g, "c": cell_lists(K, g, container.array, d, top), "geo": container.array,
            "d": d, "top": top, "rng": rng, "work": K.work_arrays(n),
            "pairs": K.pair_arrays(n)}


def _run(K, s, n_spots: int, relax: int, repeat: int = 1,
         relax_tol: float = 0.0) -> tuple[float, ...]:
    """Best of ``repeat`` timings (the machine may be shared).

    ``(s, moves, sweeps, relaxations, checks, pair-list rebuilds)``.
    """
    best = None
    for _ in range(repeat):
        out = _run_once(K, s, n_spots, relax, relax_tol)
        if best is None or out[0] / max(out[1], 1) < best[0] / max(best[1], 1):
            best = out
    assert best is not None
    return best


def _run_once(K, s, n_spots: int, relax: int, relax_tol: float = 0.0) -> tuple[float, ...]:
    d = s["d"]
    st = s["work"].stats
    st[:] = 0.0
    p = K.SpotParams(d, 1.3 * d, 0.0024, 2.5 * d, 0.1 * d, d, relax, 0.8, relax_tol,
                     s["top"] - 6.5 * d)
    t0 = time.thread_time()  # the kernel runs on this thread: its CPU time, whatever the load
    K.run_spots(s["g"], s["c"], s["geo"], s["work"], s["pairs"], p, s["top"], n_spots, np.inf,
                s["rng"], 0)
    dt = time.thread_time() - t0
    return (dt, float(st[K.ST_MOVES]), float(st[K.ST_SWEEPS]), float(st[K.ST_RELAXATIONS]),
            float(st[K.ST_CHECKS]), float(st[K.ST_REBUILDS]))


def _kernel_costs(K, s, n_spots: int, repeat: int) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Per-move CPU costs (s): move only, one sweep every 10th move, the 1 % guarantee.

    The last two alternate (best of ``repeat`` of each), so both see the same
    load; also the sweeps, checks and list builds per relaxation of the guarantee.
    """
    dt0, moves0, *_ = _run(K, s, n_spots, 0, repeat)
    best10 = bestd = None
    for _ in range(repeat):
        a10 = _run(K, s, n_spots, 10, 1)
        ad = _run(K, s, n_spots, 10, 1, relax_tol=0.01)
        best10 = a10 if best10 is None or a10[0] / a10[1] < best10[0] / best10[1] else best10
        bestd = ad if bestd is None or ad[0] / ad[1] < bestd[0] / bestd[1] else bestd
    assert best10 is not None and bestd is not None
    dtd, movesd, sweepsd, relaxd, checksd, rebuildsd = bestd
    return {"move": dt0 / moves0, "sweep10": best10[0] / best10[1], "guarantee": dtd / movesd,
            "sweeps_per_relax": sweepsd / max(relaxd, 1),
            "checks_per_relax": checksd / max(relaxd, 1), "rebuilds": rebuildsd,
            "load": os.getloadavg()[0]}


def _kernel_json(args: argparse.Namespace) -> int:
    """``--kernel-json``: :func:`_kernel_costs` of the code on ``sys.path``, as one JSON line."""
    import json

    from granflow_spot import _kernels as K

    scene = granflow.scenes.choi2005("silo", observables=("tracks",))
    s = _setup(K, scene)
    _run(K, s, 1, 0)
    _run(K, s, 1, 10)
    _run(K, s, 1, 10, relax_tol=0.01)
    print(json.dumps(_kernel_costs(K, s, 20 if args.quick else 50, 3 if args.quick else 5)))
    return 0


def _baseline(args: argparse.Namespace) -> None:
    """This code against ``--baseline DIR``, per move, each in its own process, alternating."""
    import json
    import subprocess

    base = os.path.abspath(args.baseline)
    cmd = [sys.executable, os.path.abspath(__file__), "--kernel-json"] + (
        ["--quick"] if args.quick else [])
    # numba's cache is keyed on each kernel's source path: the two checkouts do not collide
    env_b = dict(os.environ, PYTHONPATH=os.pathsep.join([base, os.path.join(base, "plugins")]))
    best: dict[str, dict[str, float]] = {"this": {}, "baseline": {}}
    for _ in range(args.rounds):
        for name, env in (("this", None), ("baseline", env_b)):
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            got = json.loads(out.stdout.strip().splitlines()[-1])
            if not best[name] or got["guarantee"] < best[name]["guarantee"]:
                best[name] = got
    a, b = best["this"], best["baseline"]
    print(f"per move (CPU us, best of {args.rounds} alternating rounds), this code against "
          f"{base}:")
    print(f"{'':34s} {'this':>8s} {'baseline':>9s} {'speed-up':>9s}")
    for key, label in (("move", "spot move (no relaxation)"),
                       ("sweep10", "move + one sweep every 10th"),
                       ("guarantee", "move + 1 % guarantee (default)")):
        print(f"{label:34s} {a[key] * 1e6:8.3f} {b[key] * 1e6:9.3f} {b[key] / a[key]:8.2f}x")
    ra = a["guarantee"] / a["sweep10"]
    rb = b["guarantee"] / b["sweep10"]
    print(f"{'guarantee / one sweep (target 1.5)':34s} {ra:8.2f} {rb:9.2f}")
    print(f"{'sweeps per relaxation':34s} {a['sweeps_per_relax']:8.2f} "
          f"{b['sweeps_per_relax']:9.2f}")
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores)")


def _grain_updates(K, s, n_moves: int) -> float:  # type: ignore[no-untyped-def]
    """Mean number of grains inside a spot (one move updates that many)."""
    d = s["d"]
    rs = 2.5 * d
    g = s["g"]
    inside = ((g.px[:, None] - 0.0) ** 2 + (g.pz[:, None] - 40 * d) ** 2 < rs * rs).sum()
    return float(inside)


def _experiment(scene: granflow.Scene, args: argparse.Namespace) -> bool:
    """The 3-run paper-silo synthetic experiment; prints its figures, returns pass/fail.

    With ``--one-sweep-too`` the same experiment follows with one sweep per
    relaxation (``relax_tol=0``), and the ratio of their wall times is printed.
    """
    ok, wall = _experiment_once(scene, args, None)
    if args.one_sweep_too:
        _, wall0 = _experiment_once(scene, args, 0.0)
        print(f"1 % guarantee / one sweep per relaxation, whole experiment, side by side: "
              f"{wall / wall0:.2f}x wall; load average {os.getloadavg()[0]:.2f}")
    return ok


def _experiment_once(scene: granflow.Scene, args: argparse.Namespace,
                     relax_tol: float | None) -> tuple[bool, float]:
    """One experiment (``relax_tol`` None: the default); (pass, wall time in s)."""
    from granflow.analysis.tracks import to_field

    d = scene.grain_diameter
    L = scene.geometry.width
    if args.window == "band":
        scene = scene.replace(window=(-0.5 * L, 0.5 * L, 17 * 1.6 * d, 20 * 1.6 * d))
    params = {"duration": args.duration, "warmup": args.warmup, "relax": args.relax}
    if relax_tol is not None:
        params["relax_tol"] = relax_tol
    if args.polydispersity is not None:
        params["polydispersity"] = args.polydispersity
    # compile (or load from the cache) outside the timing
    granflow.solve(scene, model="spot", duration=0.008, warmup=0.0, seed=1)
    t = time.perf_counter()
    cpu0 = os.times()
    ds = granflow.solve(scene, model="spot", runs=args.runs, workers=args.workers, seed=2005,
                        **params)
    wall = time.perf_counter() - t
    cpu1 = os.times()
    cpu = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    sim = args.runs * (args.duration + args.warmup)
    a = ds.attrs
    print(f"paper silo, spot, {args.runs} runs on {args.workers} threads, window "
          f"{args.window} (filled to {a['spot_fill_height'] / d:.0f} d), {params}:")
    print(f"  wall {wall:.1f} s (target 180 s), CPU {cpu:.1f} s (CPU / wall = {cpu / wall:.2f} "
          f"cores busy); {cpu / sim:.3g} CPU s per simulated second of one run; "
          f"{a['spot_moves']:.3g} moves, {a['spot_relaxations']:.3g} relaxations "
          f"({cpu / a['spot_moves'] * 1e6:.2f} CPU us per move, everything included); "
          f"{ds.sizes['particle']} trajectories x {ds.sizes['time']} frames; "
          f"flux check {a['spot_flux_check']:.3f}")
    # the fields of the three cell rows 27.2-32.0 d only (positions outside masked):
    # the same cells in either window, and no stagnant cells elsewhere
    band = (ds["z"] >= 17 * 1.6 * d) & (ds["z"] <= 20 * 1.6 * d)
    ds = ds.assign(x=ds["x"].where(band), z=ds["z"].where(band))
    field = to_field(ds)
    row = int(np.argmin(np.abs(field["z"].values - 29.1 * d)))
    zr = float(field["z"].values[row])
    n_t = ds.sizes["time"]
    edges = np.linspace(0, n_t - 1, args.blocks + 1).round().astype(int)
    blocks = []
    for k in range(args.blocks):
        part = to_field(ds.isel(time=slice(int(edges[k]), int(edges[k + 1]) + 1)))
        blocks.append(np.atleast_2d(part["v"].values[..., row, :]))
    bv = np.concatenate(blocks, axis=0)  # (runs x blocks, x)
    n_b = bv.shape[0]
    v = np.nanmean(bv, axis=0)
    se = np.nanstd(bv, axis=0, ddof=1) / np.sqrt(n_b)
    v_star = scene.flow_rate / L
    flowing = v >= v_star
    rel = se[flowing] / v[flowing]
    runs_sem = field["v_sem"].values[row][flowing] / field["v_mean"].values[row][flowing]
    half = n_b // 2  # stationarity: first against second half of the blocks
    first = np.nanmean(bv[: n_b // 2], axis=0)[flowing]
    second = np.nanmean(bv[half:], axis=0)[flowing]
    drift = float(np.sum(second - first) / np.sum(v[flowing]))
    ok = bool(rel.size and np.max(rel) <= 0.03)
    print(f"  row z = {zr / d:.1f} d (contains 29.1 d), 1.6 d cells: {flowing.sum()} flowing "
          f"cells (v >= v* = Q/L), |x| <= {np.max(np.abs(field['x'].values[flowing])) / d:.1f} d")
    print(f"  relative noise (batch means, {n_b} blocks): max {np.max(rel):.4f}, rms "
          f"{np.sqrt(np.mean(rel ** 2)):.4f}; run-to-run rms {np.sqrt(np.mean(runs_sem ** 2)):.4f}"
          f"; drift second-first half {drift:+.3f} of v")
    print(f"  criterion (max <= 3 %, wall <= 180 s): "
          f"{'met' if ok and wall <= 180.0 else 'NOT met'}; load average "
          f"{os.getloadavg()[0]:.2f}")
    return ok and wall <= 180.0, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer spots in the kernel timings")
    ap.add_argument("--experiment-only", action="store_true",
                    help="skip the kernel and void timings")
    ap.add_argument("--no-experiment", action="store_true",
                    help="only the kernel and void timings")
    ap.add_argument("--window", choices=("band", "paper"), default="band",
                    help="experiment window: the cell rows at 29.1 d, or the camera window")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=1.5, help="recorded s per run")
    ap.add_argument("--warmup", type=float, default=0.5, help="warm-up s per run")
    ap.add_argument("--polydispersity", type=float, default=None,
                    help="grain size spread p (default: the backend's default)")
    ap.add_argument("--relax", type=int, default=10)
    ap.add_argument("--blocks", type=int, default=5, help="time blocks per run (noise)")
    ap.add_argument("--one-sweep-too", action="store_true",
                    help="repeat the experiment with one sweep per relaxation (relax_tol=0)")
    ap.add_argument("--baseline", metavar="DIR", default=None,
                    help="also time the per-move costs of the checkout DIR, side by side")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds for --baseline")
    ap.add_argument("--kernel-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.kernel_json:
        return _kernel_json(args)
    scene = granflow.scenes.choi2005("silo", observables=("tracks",))
    if args.experiment_only:
        return 0 if _experiment(scene, args) else 1
    t0 = time.perf_counter()
    from granflow_spot import _kernels as K

    s = _setup(K, scene)
    _run(K, s, 1, 0)
    _run(K, s, 1, 1)
    _run(K, s, 1, 10, relax_tol=0.01)
    compile_s = time.perf_counter() - t0
    print(f"spot kernels: import + compile/cache-load {compile_s:.2f} s; {s['g'].px.size} disks, "
          f"filled to {s['top'] / scene.grain_diameter:.0f} d; load average "
          f"{os.getloadavg()[0]:.2f} (2 cores)")
    n_spots = 20 if args.quick else 50
    repeat = 3 if args.quick else 7
    rows = []
    dt1, moves1, sweeps1, *_ = _run(K, s, n_spots, 1, repeat)
    # item 6 of issue #20, side by side: one sweep per relaxation against the 1 % guarantee
    cost = _kernel_costs(K, s, n_spots, repeat)
    per_move = cost["move"]
    per_relax = (dt1 - moves1 * per_move) / sweeps1
    builds = float(s["work"].stats[K.ST_LIST_BUILDS]) if hasattr(K, "ST_LIST_BUILDS") else 0.0
    g = _grain_updates(K, s, 1)
    rows.append(("spot move (no relaxation)", per_move * 1e6, PUBLISHED_MOVE_US, TARGET_MOVE_US,
                 1.0 / per_move, g / per_move))
    rows.append(("relaxation sweep (relax=1)", per_relax * 1e6, PUBLISHED_RELAX_US,
                 TARGET_RELAX_US, sweeps1 / dt1, float("nan")))
    rows.append(("move + one sweep every 10th", cost["sweep10"] * 1e6, float("nan"),
                 float("nan"), 1.0 / cost["sweep10"], g / cost["sweep10"]))
    rows.append(("move + 1 % guarantee (default)", cost["guarantee"] * 1e6, float("nan"),
                 float("nan"), 1.0 / cost["guarantee"], g / cost["guarantee"]))
    print()
    print(f"{'operation':32s} {'us each':>9s} {'C++ 3-D':>9s} {'target':>8s} {'per s':>12s} "
          f"{'grain upd/s':>12s}")
    for name, us, pub, tgt, rate, gu in rows:
        pub_s = f"{pub:9.2f}" if math.isfinite(pub) else f"{'-':>9s}"
        tgt_s = f"{tgt:8.2f}" if math.isfinite(tgt) else f"{'-':>8s}"
        ok = "" if not math.isfinite(tgt) else ("  ok" if us < tgt else "  MISSED")
        gu_s = f"{gu:12.3g}" if math.isfinite(gu) else f"{'-':>12s}"
        print(f"{name:32s} {us:9.3f} {pub_s} {tgt_s} {rate:12.3g} {gu_s}{ok}")
    ratio = cost["guarantee"] / cost["sweep10"]
    print(f"(a spot holds about {g:.0f} grains; grain updates/s = grains moved per second; "
          f"the 1 % guarantee made {cost['sweeps_per_relax']:.2f} sweeps and "
          f"{cost['checks_per_relax']:.2f} checks per relaxation over the neighbour lists, "
          f"made again {cost['rebuilds']:.0f} times between the sweeps of a relaxation, "
          f"{builds:.0f} times in all)")
    print(f"1 % guarantee / one sweep per relaxation, per move, side by side: {ratio:.2f}x "
          f"(target <= 1.5x): {'met' if ratio <= 1.5 else 'NOT met'}; load average "
          f"{os.getloadavg()[0]:.2f}")
    if args.baseline:
        print()
        _baseline(args)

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
    if args.no_experiment:
        return 0
    print()
    return 0 if _experiment(scene, args) else 1


if __name__ == "__main__":
    sys.exit(main())
