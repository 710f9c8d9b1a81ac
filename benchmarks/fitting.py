"""Benchmark: fit_b on the paper's scenes (two heights), and where the time goes.

Run: ``python benchmarks/fitting.py`` (pins BLAS threads to one). Prints one
table: per case the model runs used, the median and best wall time of a
``fit_b`` call over repeats (after a warm-up), and the target; then the cost
of one ``granflow.solve`` call split into the backend's own compute
(``granflow_compute_s``), the backend's dataset assembly and granflow's
validation and provenance stamp.

Synthetic data like the paper's: the Kinematic Model with ``b = 1.3 d`` at
``z1 = 9.1 d`` and ``2.3 d`` at ``z2 = 29.1 d`` (silo), ``2.1 d`` / ``2.6 d``
(hoppers), sampled on 1.6 d cells with 2 % noise and ``v_std``/``count``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import granflow  # noqa: E402
from granflow.analysis.fitting import fit_b  # noqa: E402

D = granflow.scenes.CHOI2005["grain_diameter"]


def paper_data(scene: granflow.Scene, b_rows: tuple[float, float], seed: int = 1) -> object:
    """Kinematic fields at the scene's two heights (b per row) on 1.6 d cells, with noise."""
    rows = []
    for z, b in zip(scene.heights, b_rows, strict=True):
        one = granflow.solve(scene.replace(heights=(z,)), model="kinematic", b=b, nx=1601)
        rows.append(one)
    half = 0.5 * scene.geometry.width
    xc = np.arange(-half + 0.8 * D, half, 1.6 * D)
    v = np.vstack([np.interp(xc, r.x.values, r.v.isel(z=0).values, left=np.nan, right=np.nan)
                   for r in rows])
    left, right = scene.geometry.walls(np.asarray(scene.heights))
    inside = (xc[None, :] >= left[:, None]) & (xc[None, :] <= right[:, None])
    v = np.where(inside, np.nan_to_num(v), np.nan)
    sig = 0.02 * scene.plug_speed
    rng = np.random.default_rng(seed)
    v = np.where(inside, v + sig * np.clip(rng.standard_normal(v.shape), -2.9, 2.9), np.nan)
    return granflow.field_dataset(
        xc, np.asarray(scene.heights), v, np.zeros_like(v), scene=scene,
        v_std=np.where(inside, 4 * sig, np.nan), count=np.where(inside, 16, 0),
    )


def timed(func, repeats: int) -> tuple[float, float, object]:  # type: ignore[no-untyped-def]
    func()  # warm-up (JIT, caches)
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = func()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), out


def main(repeats: int = 15) -> int:
    silo = granflow.scenes.choi2005("silo")
    cases = [("silo W=16mm", silo, (1.3 * D, 2.3 * D), 0.020, {})]
    for angle in (30, 45, 60):
        cases.append((f"hopper {angle} deg", granflow.scenes.choi2005("hopper", angle=angle),
                      (2.1 * D, 2.6 * D), 0.200, {}))
    cases.append(("silo, joint", silo, (1.3 * D, 2.3 * D), 0.020, {"joint": True}))
    header = (f"{'case':<16} {'b fitted / d':<16} {'runs':>4} {'median ms':>10} {'best ms':>8} "
              f"{'target ms':>9}  ok")
    print(header)
    print("-" * len(header))
    ok_all = True
    for name, scene, b_rows, target, kw in cases:
        ds = paper_data(scene, b_rows)
        med, best, res = timed(lambda ds=ds, kw=kw: fit_b(ds, **kw), repeats)
        b = np.atleast_1d(res["b"].values) / D
        ok = med <= target
        ok_all &= ok
        fitted = " ".join(f"{x:.3f}" for x in b)
        print(f"{name:<16} {fitted:<16} {res.attrs['granflow_fit_nfev']:>4} "
              f"{med * 1e3:>10.1f} {best * 1e3:>8.1f} {target * 1e3:>9.0f}  "
              f"{'yes' if ok else 'NO'}")
    print()
    print("one granflow.solve call (two heights, nx default):")
    print(f"{'scene':<16} {'total ms':>9} {'compute ms':>11} {'backend ds ms':>14} "
          f"{'stamp+validate ms':>18}")
    hopper = granflow.scenes.choi2005("hopper", angle=45)
    for name, scene in (("silo", silo), ("hopper 45", hopper)):
        granflow.solve(scene, model="kinematic", b=1.3 * D)
        total, compute, backend = [], [], []
        for i in range(repeats):
            t0 = time.perf_counter()
            out = granflow.solve(scene, model="kinematic", b=(1.3 + 1e-3 * i) * D)
            total.append(time.perf_counter() - t0)
            compute.append(float(out.attrs.get("granflow_compute_s", float("nan"))))
            backend.append(float(out.attrs["granflow_wall_time_s"]))
        t, c, b = (statistics.median(a) * 1e3 for a in (total, compute, backend))
        print(f"{name:<16} {t:>9.2f} {c:>11.2f} {b - c:>14.2f} {t - b:>18.2f}")
    print(f"\nmachine: {os.cpu_count()} cores; python {sys.version.split()[0]}; "
          f"granflow {granflow.__version__}")
    return 0 if ok_all else 1


if __name__ == "__main__":
    raise SystemExit(main())
