"""Work-precision benchmark of the Kinematic Model backend.

Usage::

    python benchmarks/kinematic.py [--quick] [--out DIR]

Scenes (paper numbers, d = 3 mm): the flat silo L = 0.2 m, W = 16 mm,
b = 1.3d, and hoppers W = 18 mm at 30, 45 and 60 degrees; heights 9.1d and
29.1d; 201 output abscissae across the silo; Q = 1e-4 m^2/s.

For each scene and tolerance the table gives the granflow method, the true
error (max over the two heights of max|v - v_ref| / max v_ref; reference: the
exact series for the silo, a much finer Richardson-extrapolated PDE run for
the hoppers), granflow's own estimate, the best-of-N compute time on one core
after JIT warm-up, and the time ratio to the cheapest peer run reaching the
requested accuracy (error <= max(true error, tol)) and, in brackets, the
accuracy granflow delivered (error <= true error).  Peers, on the same
problems: a textbook Crank-Nicolson (uniform grid and steps, no Rannacher
start-up, scipy.linalg.solve_banded; mapped coordinates for hoppers) and
py-pde (silo only; skipped with a message if not importable).  A
work-precision PNG (wall time vs true error) is written to DIR.  Only
``granflow_kinematic.solver`` (and its private modules) are imported from
granflow.
"""
from __future__ import annotations

import argparse
import math
import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "plugins"))

from granflow_kinematic.solver import solve_kinematic  # noqa: E402

D = 3e-3
L = 0.2
B = 1.3 * D
Q = 1e-4
Z = np.array([9.1 * D, 29.1 * D])
X = np.linspace(-L / 2, L / 2, 201)
SCENES = [("silo", 0.0, 0.016), ("hopper30", 30.0, 0.018), ("hopper45", 45.0, 0.018),
          ("hopper60", 60.0, 0.018)]


def best_time(f, reps: int, min_total: float = 0.05) -> float:
    """Best wall time of f() over reps calls (at least min_total seconds)."""
    f()
    best = math.inf
    t_start = time.perf_counter()
    n = 0
    while n < reps or time.perf_counter() - t_start < min_total:
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
        n += 1
        if n > 50 * reps:
            break
    return best


def rel_err(v, ref) -> float:
    return float(np.max(np.nanmax(np.abs(v - ref), axis=1) / np.nanmax(ref, axis=1)))


def geometry(angle: float, W: float):
    from granflow_kinematic._pde import Geometry

    if angle == 0:
        return Geometry(0, L, W, 0.0, B, Q)
    th = math.radians(angle)
    cot = math.cos(th) / math.sin(th)
    return Geometry(1, L, W, 0.0, B, Q, cot, 0.5 * (L - W) / cot)


def reference(angle: float, W: float, quick: bool) -> np.ndarray:
    if angle == 0:
        from granflow_kinematic._series import silo_exact

        return silo_exact(X, Z, Q, B, L, W, 0.0, eps=1e-15)[1]
    from granflow_kinematic._pde import solve_level

    g = geometry(angle, W)
    lo, hi = (128, 256) if quick else (256, 512)
    a = solve_level(g, Z, X, lo).v
    c = solve_level(g, Z, X, hi).v
    return c + (c - a) / 3.0


# ------------------------------------------------------------------ peers
def textbook_cn(angle: float, W: float, nx: int, nsteps: int):
    """Plain CN on a uniform grid (full channel), uniform steps per segment,
    scipy.linalg.solve_banded, no Rannacher; mapped coordinates for hoppers.
    Returns v at (Z, X)."""
    from scipy.linalg import solve_banded

    eta = np.linspace(-0.5, 0.5, nx + 1)
    h = eta[1] - eta[0]
    if angle == 0:
        phi = np.clip(Q * eta * L / W, -Q / 2, Q / 2)
        cot, zt = 0.0, math.inf
    else:
        phi = Q * eta.copy()
        th = math.radians(angle)
        cot = math.cos(th) / math.sin(th)
        zt = 0.5 * (L - W) / cot

    def width(z):
        return L if angle == 0 else min(L, W + 2 * z * cot)

    def dwidth(z):
        return 0.0 if (angle == 0 or z >= zt) else 2 * cot

    brk = sorted(set([0.0] + list(Z) + ([zt] if zt < Z[-1] else [])))
    dz0 = Z[-1] / nsteps
    out = []
    e = eta[1:-1]
    for za, zb in zip(brk[:-1], brk[1:]):
        m = max(1, int(round((zb - za) / dz0)))
        dz = (zb - za) / m
        for k in range(m):
            zm = za + (k + 0.5) * dz
            Lz, dL = width(zm), dwidth(zm)
            Dd = B / (Lz * Lz) / (h * h)
            Ga = e * dL / Lz / (2 * h)
            lo = Dd - Ga
            up = Dd + Ga
            dg = -2 * Dd * np.ones_like(e)
            rhs = phi[1:-1] + 0.5 * dz * (lo * phi[:-2] + dg * phi[1:-1] + up * phi[2:])
            rhs[0] += 0.5 * dz * lo[0] * phi[0]
            rhs[-1] += 0.5 * dz * up[-1] * phi[-1]
            ab = np.zeros((3, e.size))
            ab[0, 1:] = -0.5 * dz * up[:-1]
            ab[1] = 1 - 0.5 * dz * dg
            ab[2, :-1] = -0.5 * dz * lo[1:]
            phi[1:-1] = solve_banded((1, 1), ab, rhs)
        if zb in Z:
            Lz = width(zb)
            xn = eta * Lz
            vn = np.gradient(phi, xn)
            v = np.interp(X, xn, vn, left=np.nan, right=np.nan)
            out.append(v)
    return np.array(out)


def pypde_silo(W: float, nx: int, safety: float = 0.4):
    """py-pde peer: psi_z = b psi_xx on its cell-centred grid with Dirichlet
    walls, its compiled explicit Euler stepper (the implicit and CN steppers
    of py-pde use a fixed-point iteration that does not converge at useful
    steps here; its scipy stepper is far slower).  The steppers are built
    once (outside the timing); returns a function computing v at (Z, X)."""
    import warnings

    import pde

    grid = pde.CartesianGrid([[-L / 2, L / 2]], [nx])
    xc = grid.axes_coords[0]
    field = pde.ScalarField(grid, np.clip(Q * xc / W, -Q / 2, Q / 2))
    eq = pde.DiffusionPDE(diffusivity=B, bc=[{"value": -Q / 2}, {"value": Q / 2}])
    h = L / nx
    dt0 = safety * h * h / B
    seg = np.diff(np.concatenate([[0.0], Z]))
    steppers = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for dz in seg:
            dt = dz / math.ceil(dz / dt0)
            solver = pde.ExplicitSolver(eq, backend="numba", adaptive=False)
            steppers.append(solver.make_stepper(field, dt=dt))
    xn = np.concatenate([[-L / 2], xc, [L / 2]])

    def run():
        st = field.copy()
        t0 = 0.0
        out = []
        for stp, dz in zip(steppers, seg):
            stp(st, t0, t0 + dz)
            t0 += dz
            pn = np.concatenate([[-Q / 2], st.data, [Q / 2]])
            out.append(np.interp(X, xn, np.gradient(pn, xn)))
        return np.array(out)

    return run


# ------------------------------------------------------------------ main
def compile_times() -> dict:
    """JIT compile time in a fresh process with an empty numba cache."""
    plugins = os.path.join(HERE, "..", "plugins")
    code = (
        f"import time,numpy as np,sys;sys.path.insert(0,{plugins!r});t=time.perf_counter();"
        "from granflow_kinematic.solver import solve_kinematic as s;"
        "x=np.linspace(-0.1,0.1,51);z=np.array([0.03]);"
        "s(L=0.2,W=0.016,Q=1e-4,b=0.0039,z=z,x=x);t1=time.perf_counter();"
        "s(L=0.2,W=0.018,angle=45,Q=1e-4,b=0.0039,z=z,x=x);t2=time.perf_counter();"
        "print(t1-t,t2-t1)")
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        for label in ("cold (compile)", "warm (cache load)"):
            r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                               text=True, timeout=600)
            try:
                a, b = map(float, r.stdout.split())
                out[label] = (a, b)
            except ValueError:
                out[label] = (math.nan, math.nan)
    return out


def tridiag_timing() -> list:
    """Per-call time of one tridiagonal solve: numba Thomas vs solve_banded."""
    from scipy.linalg import solve_banded

    from granflow_kinematic import _kernels as K

    out = []
    rng = np.random.default_rng(0)
    for n in (32, 128, 512, 2048, 8192):
        lo, up = rng.random(n), rng.random(n)
        di = 3.0 + lo + up
        rhs = rng.random(n)
        cp, x = np.empty(n), np.empty(n)
        ab = np.vstack([np.r_[0, up[:-1]], di, np.r_[lo[1:], 0]])
        t_nb = best_time(lambda lo=lo, di=di, up=up, rhs=rhs, cp=cp, x=x:
                         K.thomas(lo, di, up, rhs, cp, x), 200)
        t_sb = best_time(lambda ab=ab, rhs=rhs: solve_banded((1, 1), ab, rhs), 200)
        out.append((n, t_nb, t_sb))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer tolerances and peer runs")
    ap.add_argument("--out", default=os.path.join(HERE, "out"), help="output directory")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    tols = [1e-2, 1e-4, 1e-6] if args.quick else [1e-2, 1e-3, 1e-4, 1e-5, 1e-6]
    reps = 5 if args.quick else 20

    print(f"machine: {os.cpu_count()} cores; one thread (BLAS/numba pinned); "
          f"numpy {np.__version__}")
    ct = compile_times()
    for k, (a, b) in ct.items():
        print(f"JIT {k}: first silo call {a:.2f} s, first hopper call {b:.2f} s")

    print("one tridiagonal solve:   n    numba Thomas   scipy solve_banded   ratio")
    for n, a, c in tridiag_timing():
        print(f"{n:26d}   {a * 1e6:9.2f} us   {c * 1e6:12.2f} us   {c / a:6.1f}x")
    try:
        import pde  # noqa: F401

        have_pypde = True
    except Exception as exc:  # pragma: no cover - optional peer
        have_pypde = False
        print(f"py-pde not importable ({exc}); skipping that peer")

    rows = []
    curves: dict = {}
    for name, angle, W in SCENES:
        ref = reference(angle, W, args.quick)
        methods = ["auto", "pde"] if angle == 0 else ["auto"]
        # peers
        peer_pts = {"textbook CN": []}
        ns = [50, 100, 200, 400] if args.quick else [50, 100, 200, 400, 800, 1600]
        for n in ns:
            for ratio in (0.5, 2.0):
                nsteps = max(4, int(ratio * n))
                t = best_time(lambda angle=angle, W=W, n=n, nsteps=nsteps:
                              textbook_cn(angle, W, n, nsteps), 2 if n > 400 else 3, 0.0)
                e = rel_err(textbook_cn(angle, W, n, nsteps), ref)
                peer_pts["textbook CN"].append((e, t))
        if have_pypde and angle == 0:
            peer_pts["py-pde"] = []
            for n in ([50, 100, 200, 400] if args.quick else [50, 100, 200, 400, 800, 1600]):
                try:
                    run = pypde_silo(W, n)
                    t = best_time(run, 2 if n > 400 else 3, 0.0)
                    e = rel_err(run(), ref)
                    peer_pts["py-pde"].append((e, t))
                except Exception as exc:  # pragma: no cover
                    print(f"py-pde run failed ({exc}); skipping")
                    break
        for pk, pts in peer_pts.items():
            curves[(name, pk)] = sorted(pts)
        for meth in methods:
            pts = []
            for tol in tols:
                kw = dict(L=L, W=W, angle=angle, Q=Q, b=B, z=Z, x=X, tol=tol, method=meth)
                sol = solve_kinematic(**kw)
                t = best_time(lambda kw=kw: solve_kinematic(**kw), reps)
                e = rel_err(sol.v, ref)
                pts.append((e, t))
                ratios = []
                for pk, ppts in peer_pts.items():
                    # at the requested tol (error <= max(true, tol)), and at
                    # granflow's delivered error (error <= true)
                    ok = [tp for ep, tp in ppts if ep <= max(e, tol)]
                    same = [tp for ep, tp in ppts if ep <= e]
                    at_e = f"{min(same) / t:.0f}x" if same else "not reached"
                    ratios.append(f"{pk}: {min(ok) / t:.0f}x ({at_e})" if ok
                                  else f"{pk}: not reached")
                rows.append((name, sol.method, tol, e, sol.error_estimate, t, "; ".join(ratios)))
            curves[(name, f"granflow {meth if meth != 'auto' else 'auto'}")] = pts

    hdr = (f"{'scene':9s} {'method':6s} {'tol':>7s} {'true err':>9s} {'estimate':>9s} "
           f"{'time':>10s}  peers: time of the cheapest peer run with error <= max(true, tol) "
           "(in brackets: with error <= true) over granflow's")
    print(hdr)
    print("-" * len(hdr))
    for name, m, tol, e, est, t, rat in rows:
        print(f"{name:9s} {m:6s} {tol:7.0e} {e:9.2e} {est:9.2e} {t * 1e3:8.3f}ms  {rat}")
    with open(os.path.join(args.out, "kinematic_table.txt"), "w") as fh:
        fh.write(hdr + "\n")
        for name, m, tol, e, est, t, rat in rows:
            fh.write(f"{name:9s} {m:6s} {tol:7.0e} {e:9.2e} {est:9.2e} {t * 1e3:8.3f}ms  {rat}\n")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception as exc:  # pragma: no cover
        print(f"matplotlib not available ({exc}); no PNG")
        return 0
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), sharey=False)
    for ax, (name, _, _) in zip(axes.ravel(), SCENES):
        for (sc, lab), pts in curves.items():
            if sc != name or not pts:
                continue
            e, t = np.array(pts).T
            if lab.startswith("granflow"):
                ax.loglog(np.maximum(e, 1e-16), t * 1e3, "o-", label=lab)
            else:
                ax.loglog(np.maximum(e, 1e-16), t * 1e3, "s", mfc="none", label=lab)
        ax.set_title(f"{name} (L=67d, heights 9.1d, 29.1d)")
        ax.set_xlabel("true max error of v / max v")
        ax.set_ylabel("wall time per solve (ms), 1 core")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"granflow Kinematic Model work-precision ({os.cpu_count()}-core machine, "
                 "1 thread)")
    fig.tight_layout()
    path = os.path.join(args.out, "kinematic_work_precision.png")
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
