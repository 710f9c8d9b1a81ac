"""Work-precision benchmark of the nonlinear Kinematic Model backend.

Usage::

    python benchmarks/nonlinear.py [--quick] [--only {barenblatt,ratio,hopper}] [--out DIR]

1. Against the Barenblatt solution (``Phi = s**n``, n = 0.5, 1, 2, 3): a wide
   silo (L = 0.4 m, walls far from the fronts), Q = 1e-4 m^2/s, b* = 1.3d
   (d = 3 mm), started from the exact profile at the height z0 where the
   front is at 0.02 L, heights where it is at 0.1 L and 0.3 L, 801 output
   abscissae plus abscissae 10^-2 .. 10^-13 relative on either side of each
   exact front (so the true error is the max-norm error over all x: near a
   front of order 1/n it sits within the front's own error of it).  For each
   requested tol: the true max-norm error of v (relative to max v per row),
   granflow's estimate, the compute time (best of N after JIT warm-up), the
   resolution, the coordinate used ("mass" there) and the computed fronts'
   relative error; "ToleranceError" where granflow reports that it cannot
   reach tol within its cap (the fronts' conditioning), with what it reached.
2. The cost ratio nonlinear / linear at equal tol on the paper's silo
   (L = 0.2 m, W = 16 mm, heights 9.1d and 29.1d, 201 abscissae): the
   nonlinear backend with several closures against the kinematic backend's
   PDE path (the same numerics, linear; timed alternately with each
   nonlinear case, so that a changing load affects both alike) and its
   default (the exact series).  For the degenerate closure s**0.5 the true
   max-norm error of v (relative to max v per row) against a tol = 1e-9 solve
   of its own (estimate about 3e-10) beside the estimate.  The JIT warm-up
   (compile or cache load) is reported apart and is not in any timing.

3. Hoppers with degenerate closures (``--only hopper``; not in the default
   run): the paper's hoppers (L = 0.2 m, W = 18 mm, 30/45/60 degrees,
   heights 9.1d and 29.1d, 201 abscissae) and the 5d-wide narrow hopper
   (W = 1.5d, 45 degrees, heights 1, 2, 5, 20 d), ``Phi = s**n`` for n = 0.5,
   1, 2, 3: per tol the estimate, the true max-norm error of v at the
   abscissae against the mass coordinate at fixed levels (4096 cells,
   Richardson with 8192: finer than the solver's cap; its change from 2048
   cells is printed as "ref err"), the time, the cells and the coordinate
   used; "ToleranceError" where granflow says it cannot reach tol.

Prints the tables and writes ``nonlinear_work_precision.png`` to DIR
(default ``benchmarks/out``; parts 1 and 2).  Only the plugins' solver modules
are imported.
"""
from __future__ import annotations

import argparse
import math
import os
import re

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "plugins"))

import granflow  # noqa: E402
from granflow import closures as C  # noqa: E402
from granflow_kinematic.solver import solve_kinematic  # noqa: E402
from granflow_nonlinear._exact import barenblatt, barenblatt_front  # noqa: E402
from granflow_nonlinear.solver import solve_nonlinear  # noqa: E402

D = 3e-3
Q = 1e-4
B = 1.3 * D


def best_time(f, reps: int, min_total: float = 0.3) -> float:
    """Best wall time (s) of f() over at least ``reps`` calls and ``min_total`` seconds."""
    f()
    best = math.inf
    t_start = time.perf_counter()
    n = 0
    while n < reps or time.perf_counter() - t_start < min_total:
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
        n += 1
        if time.perf_counter() - t_start > 20.0:
            break
    return best


def paired_best(f, g, reps: int, min_total: float = 0.3) -> tuple[float, float]:
    """Best wall times (s) of f() and g(), called alternately (side by side, so that a
    changing load on a shared machine affects both alike)."""
    f()
    g()
    bf = bg = math.inf
    t_start = time.perf_counter()
    n = 0
    while n < reps or time.perf_counter() - t_start < min_total:
        t = time.perf_counter()
        f()
        t1 = time.perf_counter()
        g()
        t2 = time.perf_counter()
        bf = min(bf, t1 - t)
        bg = min(bg, t2 - t1)
        n += 1
        if t2 - t_start > 20.0:
            break
    return bf, bg


def rel_rows(a: np.ndarray, r: np.ndarray) -> float:
    return float(np.max(np.nanmax(np.abs(a - r), axis=1) / np.nanmax(np.abs(r), axis=1)))


def near_front_abscissae(x: np.ndarray, fronts) -> np.ndarray:
    """``x`` with abscissae 10^-j (j = 2..13) relative on either side of each front.

    Near a front of order 1/n the max-norm error of v sits within the front's
    own error of it; sampled there, the max over these abscissae is the
    max-norm error of v over all x (not only over a uniform grid).
    """
    eps = 10.0 ** -np.arange(2, 14)
    extra = [sg * f * (1.0 + side * eps) for f in fronts for sg in (-1, 1) for side in (-1, 1)]
    return np.unique(np.concatenate([x, *extra]))


def barenblatt_case(n: float):
    from scipy.optimize import brentq

    L = 0.4
    vs = Q / L
    xf = lambda z: barenblatt_front(z, Q, B, vs, n)  # noqa: E731
    zf = lambda frac: brentq(lambda z: xf(z) - frac * L, 1e-14, 1e8)  # noqa: E731
    z0 = zf(0.02)
    Z = np.array([zf(0.1), zf(0.3)])
    X = near_front_abscissae(np.linspace(-L / 2, L / 2, 801), [xf(z) for z in Z])
    ref = np.array([barenblatt(X, z, Q, B, vs, n)[1] for z in Z])
    kw = dict(L=L, W=0.0, Q=Q, b_star=B, phi=C.power(n), z=Z, x=X,
              start=(z0, lambda x: barenblatt(x, z0, Q, B, vs, n)[0]))
    return kw, ref


def part1(quick: bool) -> list[tuple]:
    tols = ([1e-1, 1e-2, 1e-3, 1e-4] if quick
            else [1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6])
    rows = []
    print("Barenblatt (Phi = s**n, point source, wide silo): true max-norm error of v")
    print(f"{'n':>4} {'tol':>8} {'true err':>10} {'estimate':>10} {'time':>10} "
          f"{'cells':>7} {'steps':>6} {'it/step':>7} {'coord':>6} {'front err':>9}")
    print("-" * 90)
    for n in (0.5, 1.0, 2.0, 3.0):
        kw, ref = barenblatt_case(n)
        for tol in tols:
            try:
                sol = solve_nonlinear(tol=tol, **kw)
            except granflow.ToleranceError as exc:
                m = re.search(r"reached ([0-9.e+-]+)", str(exc))
                print(f"{n:>4} {tol:>8.0e}  ToleranceError (estimate reached "
                      f"{m.group(1) if m else '?'} at the cap)")
                rows.append((n, tol, math.nan, math.nan, math.nan))
                break
            err = rel_rows(sol.v, ref)
            t = best_time(lambda: solve_nonlinear(tol=tol, **kw), 2 if quick else 3)  # noqa: B023
            r = sol.resolution
            # Newton updates per step (all levels for the mass path, the last for x)
            it = r["newton_iterations"] / max(r.get("n_steps_total", r["n_steps"]), 1)
            xf = np.array([barenblatt_front(z, Q, B, Q / kw["L"], n) for z in kw["z"]])
            fe = (float(np.max(np.abs(np.array(r["fronts"])[:, 1] - xf) / xf))
                  if "fronts" in r else math.nan)
            print(f"{n:>4} {tol:>8.0e} {err:>10.2e} {sol.error_estimate:>10.2e} "
                  f"{t * 1e3:>8.2f}ms {r['n_cells']:>7} {r['n_steps']:>6} {it:>7.2f} "
                  f"{r.get('coordinate', 'x'):>6} {fe:>9.1e}")
            rows.append((n, tol, err, sol.error_estimate, t))
    return rows


def part2(quick: bool) -> list[tuple]:
    L, W = 0.2, 0.016
    Z = np.array([9.1 * D, 29.1 * D])
    X = np.linspace(-L / 2, L / 2, 201)
    closures = [
        ("constant, b*=1.3d", C.constant(), B),
        ("rise_fall, b*=d", C.rise_fall(), D),
        ("table (d..3.4d), b*=d", C.table([0, 1, 2, 4, 12], [1, 2.5, 3.4, 2.5, 1.5]), D),
        ("s**0.5 (degenerate)", C.power(0.5), B),
    ]
    tols = [1e-2, 1e-3, 1e-4] if quick else [1e-2, 1e-3, 1e-4, 1e-5]
    rows = []
    print()
    print("Paper's silo: cost ratio nonlinear / linear at equal tol (best-of times, one core;")
    print("each nonlinear time measured alternately with the kinematic PDE path's)")
    print(f"load average at the start: {os.getloadavg()[0]:.2f}")
    print(f"{'closure':<24} {'tol':>7} {'nl time':>10} {'kin pde':>10} {'ratio':>6} "
          f"{'kin auto':>10} {'ratio':>7} {'nl est':>9} {'true err':>9} {'nl cells':>8} "
          f"{'levels':>8}")
    print("-" * 119)
    # the degenerate closure's true error: against its own tol = 1e-9 solution (mass
    # coordinate, estimate about 3e-10); "-" for the others
    ref05 = solve_nonlinear(L=L, W=W, Q=Q, b_star=B, phi=C.power(0.5), z=Z, x=X, tol=1e-9)
    kin = {}
    for tol in tols:
        fa = lambda: solve_kinematic(L=L, W=W, Q=Q, b=B, z=Z, x=X, tol=tol)  # noqa: E731,B023
        kin[tol] = best_time(fa, 5)
    for name, phi, bs in closures:
        for tol in tols:
            def f(tol=tol, phi=phi, bs=bs):
                return solve_nonlinear(L=L, W=W, Q=Q, b_star=bs, phi=phi, z=Z, x=X, tol=tol)

            def fk(tol=tol):
                return solve_kinematic(L=L, W=W, Q=Q, b=B, z=Z, x=X, tol=tol, method="pde")

            try:
                sol = f()
            except granflow.ToleranceError:
                print(f"{name:<24} {tol:>7.0e}  ToleranceError")
                continue
            t, tk = paired_best(f, fk, 3 if quick else 5)
            ta = kin[tol]
            r = sol.resolution
            lv = f"{r['levels'][0]}..{r['levels'][-1]}"
            te = (f"{rel_rows(sol.v, ref05.v):>9.1e}" if name.startswith("s**0.5")
                  else f"{'-':>9}")
            print(f"{name:<24} {tol:>7.0e} {t * 1e3:>8.2f}ms {tk * 1e3:>8.2f}ms {t / tk:>6.1f} "
                  f"{ta * 1e3:>8.3f}ms {t / ta:>7.0f} {sol.error_estimate:>9.1e} {te} "
                  f"{r['n_cells']:>8} {lv:>8}")
            rows.append((name, tol, t, tk, ta))
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    return rows


def hopper_reference(Lw: float, W: float, angle: float, n: float, z: np.ndarray,
                     x: np.ndarray, level: int) -> np.ndarray:
    """v (m/s) of the mass coordinate in a hopper at the fixed levels level/2 and level
    (``32 level`` cells), Richardson-extrapolated, Newton to 1e-12 L (NaN outside)."""
    from granflow.numerics.grid import default_params
    from granflow_nonlinear import _mass as M
    from granflow_nonlinear import _problem as P
    from granflow_nonlinear._mass_solve import _mass_grading, _r0_orifice

    p = P._check(Lw, W, 0.0, angle, Q, B, C.power(n), z, x, 1e-6, 16384, None)
    g = P._geometry(p, P._b_eff(p))
    k = _mass_grading(p)
    zs, _ = default_params(g)
    Xs = []
    for s in (level // 2, level):
        zst, be, oa = M.hopper_steps(z, s, _r0_orifice(1e-6, n), zs, P._N_BE, g.zt)
        lev, status, _ = M.mass_level(s, 16, k, L=Lw, W=W, xc=0.0, Q=Q, b_star=B,
                                      v_star=Q / Lw, c=1.0, n=n, z0=0.0, psi0=None,
                                      zsteps=zst, be=be, out_at=oa, n_out=oa.max() + 1,
                                      eps=1e-12, maxit=60, max_split=64,
                                      walls=(Lw, W, g.cot))
        if status != 0:
            raise granflow.ConvergenceError(f"reference march failed (level {s})")
        Xs.append(lev.X)
    XR = M.richardson(Xs[1], Xs[0])
    half = 0.5 * np.minimum(Lw, W + 2.0 * z * g.cot)
    XR[:, 0] = np.maximum(XR[:, 0], -half)
    XR[:, -1] = np.minimum(XR[:, -1], half)
    Dr = M.slopes(XR, 2.0 / (XR.shape[1] - 1))
    v = M.speed(XR, Dr, k, Q, x)
    M.wall_fix(XR, k, Q, x, half, np.where(W + 2.0 * z * g.cot < Lw, g.cot, 0.0), v)
    v[np.abs(x)[None, :] > half[:, None] * (1 + 1e-12)] = np.nan
    return v


def part3(quick: bool) -> list[tuple]:
    scenes = [(f"{a:g} deg", 0.2, 0.018, a, np.array([9.1 * D, 29.1 * D]),
               np.linspace(-0.1, 0.1, 201)) for a in (30.0, 45.0, 60.0)]
    scenes.append(("narrow 5d", 5 * D, 1.5 * D, 45.0, np.array([1, 2, 5, 20]) * D,
                   np.linspace(-2.5 * D, 2.5 * D, 201)))
    tols = [1e-2, 1e-3, 1e-4] if quick else [1e-2, 1e-3, 1e-4, 1e-5]
    rows = []
    print()
    print("Hoppers, Phi = s**n: estimate and true error (max over the abscissae, relative to")
    print("max v per row) against the mass coordinate at 4096 cells; best-of times, one core")
    print(f"load average at the start: {os.getloadavg()[0]:.2f}")
    print(f"{'scene':<10} {'n':>4} {'ref err':>8} {'tol':>7} {'est':>9} {'true err':>9} "
          f"{'est/err':>7} {'time':>10} {'cells':>6} {'coord':>6}")
    print("-" * 86)
    for name, Lw, W, angle, z, x in scenes:
        for n in (0.5, 1.0, 2.0, 3.0):
            try:
                r1 = hopper_reference(Lw, W, angle, n, z, x, 128)
                ref = hopper_reference(Lw, W, angle, n, z, x, 256)
                rerr = f"{rel_rows(r1, ref):>8.1e}"
            except granflow.ConvergenceError:
                ref, rerr = None, f"{'fails':>8}"
            for tol in tols:
                def f(tol=tol, n=n, Lw=Lw, W=W, angle=angle, z=z, x=x):
                    return solve_nonlinear(L=Lw, W=W, angle=angle, Q=Q, b_star=B,
                                           phi=C.power(n), z=z, x=x, tol=tol)

                try:
                    sol = f()
                except granflow.ToleranceError:
                    print(f"{name:<10} {n:>4g} {rerr} {tol:>7.0e}  ToleranceError")
                    continue
                t = best_time(f, 3, 0.1)
                err = rel_rows(sol.v, ref) if ref is not None else math.nan
                r = sol.resolution
                print(f"{name:<10} {n:>4g} {rerr} {tol:>7.0e} {sol.error_estimate:>9.1e} "
                      f"{err:>9.1e} {sol.error_estimate / err:>7.1f} {t * 1e3:>8.2f}ms "
                      f"{r['n_cells']:>6} {r.get('coordinate', 'x'):>6}")
                rows.append((name, n, tol, err, sol.error_estimate, t))
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    return rows


def plot(rows1, rows2, out: str) -> str | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not importable: no PNG written")
        return None
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for n in sorted({r[0] for r in rows1}):
        pts = [(r[2], r[4]) for r in rows1 if r[0] == n and np.isfinite(r[2])]
        if pts:
            e, t = zip(*pts, strict=True)
            a1.loglog(e, np.array(t) * 1e3, "o-", label=f"n = {n:g}")
    a1.set_xlabel("true max-norm error of v / max v")
    a1.set_ylabel("compute time (ms)")
    a1.set_title("Barenblatt, Phi = s**n")
    a1.grid(True, which="both", alpha=0.3)
    if rows1:
        a1.legend()
    for name in dict.fromkeys(r[0] for r in rows2):
        pts = [(r[1], r[2] / r[3]) for r in rows2 if r[0] == name]
        tol, ratio = zip(*pts, strict=True)
        a2.semilogx(tol, ratio, "o-", label=name)
    a2.axhline(5.0, color="k", ls="--", lw=0.8)
    a2.set_yscale("log")
    a2.set_xlabel("tol")
    a2.set_ylabel("time nonlinear / kinematic pde")
    a2.set_title("paper's silo: cost ratio at equal tol")
    a2.invert_xaxis()
    a2.grid(True, which="both", alpha=0.3)
    if rows2:
        a2.legend(fontsize=8)
    fig.tight_layout()
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "nonlinear_work_precision.png")
    fig.savefig(path, dpi=120)
    return path


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer tolerances and repetitions")
    ap.add_argument("--out", default=os.path.join(HERE, "out"), help="directory of the PNG")
    ap.add_argument("--only", choices=("barenblatt", "ratio", "hopper"), default=None,
                    help="run only part 1 (Barenblatt), part 2 (cost ratio) or part 3 "
                         "(hoppers, degenerate closures)")
    args = ap.parse_args(argv)
    # compile time apart: every kernel of both backends once (numba caches them on
    # disk, cache=True: a later run only loads them); the timings below exclude it
    t = time.perf_counter()
    solve_nonlinear(L=0.2, W=0.016, Q=Q, b_star=B, phi="rise_fall", z=[0.03], x=[0.0])
    solve_nonlinear(L=0.2, W=0.018, angle=45, Q=Q, b_star=B, phi="linear", z=[0.03], x=[0.0],
                    tol=1e-1)
    solve_nonlinear(L=0.2, W=0.016, Q=Q, b_star=B, phi="linear", z=[0.03], x=[0.0], tol=1e-1)
    solve_kinematic(L=0.2, W=0.016, Q=Q, b=B, z=[0.03], x=[0.0], method="pde")
    solve_kinematic(L=0.2, W=0.016, Q=Q, b=B, z=[0.03], x=[0.0])
    print(f"JIT warm-up (cache load or compile, not in the timings): "
          f"{time.perf_counter() - t:.2f} s")
    if args.only == "hopper":
        part3(args.quick)
        return
    rows1 = part1(args.quick) if args.only != "ratio" else []
    rows2 = part2(args.quick) if args.only != "barenblatt" else []
    path = plot(rows1, rows2, args.out)
    if path:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
