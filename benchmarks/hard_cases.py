"""Hard-case report: every numerical hard case of PHYSICS.md against every backend.

Usage::

    python benchmarks/hard_cases.py [--quick] [--out DIR]

One row per (hard case, backend, method): the tolerance asked, the error
reached against an exact reference where one exists (the flat-silo cosine
series, ``method="series"`` at tol 1e-10, against ``method="pde"`` or
``"auto"``; for the nonlinear model with constant Phi, the same series) or a
finer run otherwise (tol / 100, else tol / 10 when that cannot be met), the
wall time, and the invariants (finite v, ``v >= -1e-12 Q/W``, ``integral v
dx = Q`` at every height from psi at the walls, psi monotone; for the
particle backends: every particle centre inside the walls, the particle
number conserved from frame to frame) -- or the clear granflow error the
backend raised (a ToleranceError saying the tolerance cannot be met is a
valid answer).

A row FAILs when an invariant does not hold, the error exceeds the tolerance
without an error being raised, the backend raised something that is not a
granflow error, or it did not answer within the row timeout (a hang). The
table is printed as markdown and written to ``DIR/hard_cases.md``; the exit
status is 1 if any row failed.

Lengths in the table are in grain diameters d = 3 mm; Q = 3e-3 m^2/s.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

import granflow  # noqa: E402

D = 3e-3
Q = 3e-3
NX = 257


class Hang(Exception):  # noqa: N818
    """The row did not answer within its timeout."""


@dataclass
class Row:
    case: str
    backend: str
    method: str = "-"
    tol: str = "-"
    error: str = "-"
    seconds: float = math.nan
    invariants: str = "-"
    status: str = "PASS"
    note: str = ""


@dataclass
class Field:
    """What the invariant checks need from a field answer (any source)."""

    x: np.ndarray
    z: np.ndarray
    v: np.ndarray
    psi: np.ndarray
    x_left: np.ndarray
    x_right: np.ndarray
    W: float
    method: str = "-"
    estimate: float = math.nan
    extra: dict[str, Any] = field(default_factory=dict)


def from_dataset(ds: Any, W: float) -> Field:
    return Field(ds["x"].values, ds["z"].values, ds["v"].values, ds["psi"].values,
                 ds["x_left"].values, ds["x_right"].values, W,
                 str(ds.attrs.get("granflow_method", "-")),
                 float(ds.attrs.get("granflow_error_estimate", math.nan)))


# ---------------------------------------------------------------- invariants
def field_invariants(f: Field, tol: float) -> list[str]:
    """Problems with a field answer (empty when every invariant holds)."""
    problems: list[str] = []
    scale = Q / max(f.W, float(np.max(np.diff(f.x))) if f.x.size > 1 else 1.0)
    for i, z in enumerate(f.z):
        left, right = f.x_left[i], f.x_right[i]
        inside = (f.x >= left) & (f.x <= right)
        v, psi, xs = f.v[i, inside], f.psi[i, inside], f.x[inside]
        tag = f"z={z / D:.4g}d"
        if v.size == 0:
            problems.append(f"{tag}: no output node between the walls")
            continue
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(psi))):
            problems.append(f"{tag}: non-finite v or psi")
            continue
        if v.min() < -1e-12 * scale:
            problems.append(f"{tag}: v = {v.min():.3g} < 0")
        if np.any(np.diff(psi) < -1e-12 * Q):
            problems.append(f"{tag}: psi not monotone")
        if psi.min() < -0.5 * Q * (1 + 1e-12) or psi.max() > 0.5 * Q * (1 + 1e-12):
            problems.append(f"{tag}: psi outside [-Q/2, Q/2]")
        gap = (xs[0] - left) + (right - xs[-1])
        deficit = Q - (psi[-1] - psi[0])
        slack = 10 * tol * Q + 1e-12 * Q
        if z > 0 and not -slack <= deficit <= gap * v.max() + slack:
            problems.append(f"{tag}: flux between the walls {Q - deficit:.6g} != Q")
    return problems


def rel_error(f: Field, ref: Field) -> float:
    worst = 0.0
    for i, z in enumerate(f.z):
        if z == 0:
            continue
        with np.errstate(invalid="ignore"):
            num = np.nanmax(np.abs(f.v[i] - ref.v[i]))
            den = np.nanmax(np.abs(ref.v[i]))
        if np.isfinite(num) and den > 0:
            worst = max(worst, float(num / den))
    return worst


# ---------------------------------------------------------------- running rows
def timed(limit: float, call: Callable[[], Any]) -> tuple[Any, float]:
    def fire(signum: int, frame: Any) -> None:
        raise Hang(f"no answer within {limit:g} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, limit)
    t0 = time.perf_counter()
    try:
        return call(), time.perf_counter() - t0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _short(exc: BaseException, n: int = 110) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:n]}" + ("..." if len(text) > n else "")


def field_row(case: str, backend: str, tol: float, run: Callable[[], Field],
              reference: Callable[[], Field] | list[Callable[[], Field]] | None, limit: float,
              ref_kind: str | list[str]) -> Row:
    row = Row(case, backend, tol=f"{tol:.0e}")
    try:
        f, row.seconds = timed(limit, run)
    except granflow.GranflowError as exc:
        row.status, row.invariants = "raised", "-"
        row.note = _short(exc)
        if not isinstance(exc, granflow.ToleranceError | granflow.ParameterError):
            row.status = "FAIL"
            row.note = "unexpected granflow error " + row.note
        return row
    except Hang as exc:
        row.status, row.note = "FAIL", f"hang: {exc}"
        return row
    except Exception as exc:  # noqa: BLE001 - a bare traceback is what this report hunts
        row.status, row.note = "FAIL", "not a granflow error: " + _short(exc)
        return row
    row.method = f.method
    problems = field_invariants(f, tol)
    row.invariants = "ok" if not problems else "; ".join(problems[:2])
    if problems:
        row.status = "FAIL"
    if math.isfinite(f.estimate) and f.estimate > tol * (1 + 1e-9):
        row.status = "FAIL"
        row.note += f"estimate {f.estimate:.2g} > tol; "
    if reference is None:
        return row
    refs = reference if isinstance(reference, list) else [reference]
    kinds = ref_kind if isinstance(ref_kind, list) else [ref_kind]
    why = ""
    for make, kind in zip(refs, kinds, strict=True):
        try:
            ref, _ = timed(limit * 4, make)
        except Exception as exc:  # noqa: BLE001 - try the next (coarser) reference
            why = _short(exc, 60)
            continue
        err = rel_error(f, ref)
        row.error = f"{err:.2e}"
        row.note += f"vs {kind}"
        if err == 0.0 and kind.startswith("finer"):
            row.note += " (identical: tol already met at the finer tolerance)"
        if err > tol:
            row.status = "FAIL"
            row.note += f": error {err:.2g} > tol {tol:.0e} with no error raised"
        return row
    row.note += f"no reference ({why})"
    return row


# ---------------------------------------------------------------- scenes
def scene(L: float, W: float, heights: list[float], tol: float, angle: float = 0.0,
          xc: float = 0.0) -> granflow.Scene:
    """A scene from sizes in grain diameters."""
    H = max(heights) + 1.0
    if angle == 0.0:
        geo: granflow.Geometry = granflow.Silo(L * D, W * D, H * D, orifice_center=xc * D)
    else:
        geo = granflow.Hopper(L * D, W * D, angle, H * D)
    return granflow.Scene(geo, D, Q, heights=tuple(h * D for h in heights), tol=tol)


def solver(model: str, sc: granflow.Scene, **params: Any) -> Callable[[], Field]:
    return lambda: from_dataset(granflow.solve(sc, model, nx=NX, **params), sc.geometry.orifice)


def kinematic_rows(quick: bool, limit: float) -> list[Row]:
    rows: list[Row] = []
    b0 = 1.3
    tall = [1, 10, 100, 300] if quick else [1, 10, 100, 300, 1000, 3000]
    silo_cases: list[tuple[str, dict[str, Any], float, float]] = [
        ("point orifice W = d (L = 67d)", {"L": 67, "W": 1, "heights": [0.5, 5, 50]}, b0, 1e-4),
        ("W -> L (W = 0.99 L)", {"L": 67, "W": 66.33, "heights": [0.5, 5, 50]}, b0, 1e-4),
        ("W = L (plug at once)", {"L": 67, "W": 67, "heights": [0.5, 5, 50]}, b0, 1e-4),
        ("b << dx (b = 0.01d, dx = d/4)", {"L": 67, "W": 5.33, "heights": [1, 10, 100]},
         0.01, 1e-4),
        ("b >> L (b = 100 L)", {"L": 67, "W": 5.33, "heights": [1, 10, 100]}, 6700.0, 1e-4),
        ("b >> L (b = 1e4 L)", {"L": 67, "W": 5.33, "heights": [1, 10, 100]}, 6.7e5, 1e-4),
        (f"tall: z up to {tall[-1]}d", {"L": 67, "W": 5.33, "heights": tall}, b0, 1e-4),
        ("off-centre orifice at the wall", {"L": 67, "W": 5.33, "heights": [1, 10, 100],
                                            "xc": (67 - 5.33) / 2}, b0, 1e-4),
        ("off-centre orifice xc = 0.3 L", {"L": 67, "W": 5.33, "heights": [1, 10, 100],
                                           "xc": 0.3 * 67}, b0, 1e-4),
        ("very narrow silo (5d)", {"L": 5, "W": 1.5, "heights": [1, 10, 300]}, b0, 1e-4),
        ("very wide silo (1000d)", {"L": 1000, "W": 10, "heights": [1, 10, 300]}, b0, 1e-4),
        ("tight tol 1e-6 (paper silo)", {"L": 67, "W": 5.33, "heights": [9.1, 29.1]}, b0, 1e-6),
    ]
    for case, geo, b, tol in silo_cases:
        sc = scene(geo["L"], geo["W"], geo["heights"], tol, xc=geo.get("xc", 0.0))
        ref = solver("kinematic", sc.replace(tol=1e-10), b=b * D, method="series")
        for method in ("auto", "pde"):
            rows.append(field_row(case, f"kinematic/{method}", tol,
                                  solver("kinematic", sc, b=b * D, method=method), ref, limit,
                                  "exact series"))
    # b far beyond any physical value (the image-sum loop of the series path)
    sc = scene(67, 5.33, [10], 1e-4)
    rows.append(field_row("b >> L (b = 1e20 m)", "kinematic/auto", 1e-4,
                          solver("kinematic", sc, b=1e20), None, min(limit, 10.0), "-"))
    # solver-level point orifice W = 0 (the step initial data)
    from granflow_kinematic.solver import solve_kinematic

    x = np.linspace(-33.5 * D, 33.5 * D, NX)
    z = np.array([0.5, 5.0, 50.0]) * D

    def point(method: str, tol: float) -> Callable[[], Field]:
        def run() -> Field:
            s = solve_kinematic(L=67 * D, W=0.0, Q=Q, b=b0 * D, z=z, x=x, tol=tol, method=method)
            return Field(x, z, s.v, s.psi, s.x_left, s.x_right, 0.0, s.method, s.error_estimate)
        return run

    for method in ("auto", "series", "pde"):
        rows.append(field_row("point orifice W = 0 (solver level)", f"solve_kinematic/{method}",
                              1e-4, point(method, 1e-4), point("series", 1e-10), limit,
                              "exact series"))
    # hoppers: a finer run is the reference
    zt45 = (67 - 6) * math.tan(math.radians(45)) / 2
    hopper_cases: list[tuple[str, dict[str, Any], float, float]] = [
        ("hopper 30 deg (paper)",
         {"L": 67, "W": 6, "angle": 30, "heights": [9.1, 29.1]}, b0, 1e-4),
        ("hopper near 90 deg (89.9)",
         {"L": 67, "W": 6, "angle": 89.9, "heights": [1, 10, 100]}, b0, 1e-4),
        ("hopper at 90 deg (channel)",
         {"L": 67, "W": 6, "angle": 90, "heights": [1, 10, 100]}, b0, 1e-4),
        ("hopper near 0 deg (1 deg)",
         {"L": 67, "W": 6, "angle": 1, "heights": [0.1, 0.5, 10]}, b0, 1e-4),
        ("hopper near 0 deg (0.5 deg)",
         {"L": 67, "W": 6, "angle": 0.5, "heights": [0.1, 0.2, 10]}, b0, 1e-4),
        ("kink at z_t (45 deg)",
         {"L": 67, "W": 6, "angle": 45,
          "heights": [zt45 * (1 - 1e-9), zt45, zt45 * (1 + 1e-9), zt45 + 1]}, b0, 1e-4),
        ("hopper W -> L (W = 0.99 L)",
         {"L": 67, "W": 66.33, "angle": 45, "heights": [0.1, 1, 10]}, b0, 1e-4),
        ("hopper b << dx (b = 0.01d)",
         {"L": 67, "W": 6, "angle": 45, "heights": [1, 10, 50]}, 0.01, 1e-4),
        ("hopper b >> L (b = 100 L)",
         {"L": 67, "W": 6, "angle": 45, "heights": [1, 10, 50]}, 6700.0, 1e-4),
        ("hopper tall (z up to 300d, 60 deg)",
         {"L": 67, "W": 6, "angle": 60, "heights": [10, 100, 300]}, b0, 1e-4),
        ("very narrow hopper (5d, 45 deg)",
         {"L": 5, "W": 1.5, "angle": 45, "heights": [0.5, 5, 50]}, b0, 1e-4),
        ("very wide hopper (1000d, 45 deg)",
         {"L": 1000, "W": 10, "angle": 45, "heights": [10, 300]}, b0, 1e-4),
    ]
    for case, geo, b, tol in hopper_cases:
        sc = scene(geo["L"], geo["W"], geo["heights"], tol, angle=geo["angle"])
        refs = [solver("kinematic", sc.replace(tol=tol / k), b=b * D) for k in (100, 10)]
        rows.append(field_row(case, "kinematic/auto", tol, solver("kinematic", sc, b=b * D), refs,
                              limit, ["finer run (tol/100)", "finer run (tol/10)"]))
    return rows


def nonlinear_rows(quick: bool, limit: float) -> list[Row]:
    if "nonlinear" not in granflow.models():
        return [Row("degenerate / strongly varying Phi", "nonlinear", status="skipped",
                    note="the nonlinear backend is not registered")]
    from granflow import closures

    rows: list[Row] = []
    tol = 1e-3
    silo = scene(67, 5.33, [1, 10, 100], tol)
    hopper = scene(67, 6, [1, 10, 50], tol, angle=45)
    exact = solver("kinematic", silo.replace(tol=1e-10), b=1.3 * D, method="series")
    rows.append(field_row("Phi = 1 (linear limit), silo", "nonlinear", tol,
                          solver("nonlinear", silo, b_star=1.3 * D, phi=closures.constant(1.0)),
                          exact, limit, "exact series"))
    phis: list[tuple[str, Any]] = [
        ("degenerate Phi = s (porous medium, n = 1)", closures.power(1.0)),
        ("degenerate Phi = s^2", closures.power(2.0)),
        ("strongly varying Phi (rise-fall 0.1 .. 10)", closures.rise_fall(low=0.1, peak=10.0)),
        ("strongly varying Phi (table, 100x contrast)",
         closures.table([0.0, 0.5, 1.0, 2.0, 5.0], [0.05, 5.0, 0.5, 5.0, 0.05])),
    ]
    if quick:
        phis = phis[:1] + phis[2:3]
    for label, phi in phis:
        for where, sc in (("silo", silo), ("hopper 45", hopper)):
            refs = [solver("nonlinear", sc.replace(tol=tol / k), b_star=1.3 * D, phi=phi)
                    for k in (100, 10)]
            rows.append(field_row(f"{label}, {where}", "nonlinear", tol,
                                  solver("nonlinear", sc, b_star=1.3 * D, phi=phi), refs, limit,
                                  ["finer run (tol/100)", "finer run (tol/10)"]))
    return rows


def particle_rows(quick: bool, limit: float) -> list[Row]:
    duration = 0.05 if quick else 0.3
    geometries = [
        ("narrow silo (4d, W = 2d)", granflow.Silo(4 * D, 2 * D, 20 * D)),
        ("narrow silo (3d, W = 1.2d)", granflow.Silo(3 * D, 1.2 * D, 20 * D)),
        ("off-centre orifice at the wall (10d)", granflow.Silo(10 * D, 2 * D, 20 * D,
                                                               orifice_center=4 * D)),
        ("hopper 30 deg (corners at orifice and z_t)",
         granflow.Hopper(20 * D, 4 * D, 30.0, 30 * D)),
        ("hopper near 90 deg (89)", granflow.Hopper(20 * D, 4 * D, 89.0, 30 * D)),
    ]
    backends: list[tuple[str, str, dict[str, Any]]] = [
        ("void", "lattice", {"variant": "lattice"}),
        ("void", "offlattice", {"variant": "offlattice"}),
        ("spot", "relax 10", {}),
        ("spot", "block moves", {"relax": 0}),
    ]
    rows: list[Row] = []
    for label, geo in geometries:
        sc = granflow.Scene(geo, D, 1e-3, observables=("tracks",))
        for model, variant, params in backends:
            if model not in granflow.models():
                rows.append(Row(label, model, status="skipped", note="not registered"))
                continue
            row = Row(f"{label}", f"{model}/{variant}", tol="stat.")
            try:
                ds, row.seconds = timed(limit, lambda sc=sc, model=model, params=params:
                                        granflow.solve(sc, model, duration=duration, warmup=0.01,
                                                       seed=7, **params))
            except granflow.GranflowError as exc:
                row.status, row.note = "raised", _short(exc)
                rows.append(row)
                continue
            except Hang as exc:
                row.status, row.note = "FAIL", f"hang: {exc}"
                rows.append(row)
                continue
            except Exception as exc:  # noqa: BLE001
                row.status, row.note = "FAIL", "not a granflow error: " + _short(exc)
                rows.append(row)
                continue
            row.method = str(ds.attrs.get("granflow_method", "-"))
            row.error = f"{float(ds.attrs.get('granflow_error_estimate', math.nan)):.2e}"
            problems = particle_invariants(ds, geo)
            row.invariants = "ok" if not problems else "; ".join(problems[:2])
            if problems:
                row.status = "FAIL"
            row.note = "error = the backend's statistical estimate"
            rows.append(row)
    return rows


def particle_invariants(ds: Any, geo: granflow.Geometry) -> list[str]:
    problems: list[str] = []
    x = ds["x"].values
    z = ds["z"].values
    if x.ndim == 2:
        x, z = x[None], z[None]
    seen = np.isfinite(x)
    if np.any(seen != np.isfinite(z)):
        problems.append("x and z not NaN together")
    left, right = geo.walls(np.clip(np.nan_to_num(z, nan=0.0), 0.0, geo.height))
    eps = 1e-9 * geo.width
    out = seen & ((x < left - eps) | (x > right + eps) | (z < -eps) | (z > geo.height + eps))
    if out.any():
        problems.append(f"{int(out.sum())} particle positions outside the walls")
    counts = seen.sum(axis=1)  # (run, time)
    if counts.size and np.any(counts != counts[:, :1]):
        problems.append("particle number not conserved "
                        f"({int(counts.min())}..{int(counts.max())})")
    if counts.size and counts.min() == 0:
        problems.append("no particle seen in some frame")
    return problems


# ---------------------------------------------------------------- report
def markdown(rows: list[Row]) -> str:
    head = ["case", "backend/method", "answered by", "tol", "error", "time (s)", "invariants",
            "status", "notes"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r.case, r.backend, r.method, r.tol, r.error,
                 "-" if not math.isfinite(r.seconds) else f"{r.seconds:.3g}", r.invariants,
                 f"**{r.status}**" if r.status == "FAIL" else r.status, r.note]
        lines.append("| " + " | ".join(str(c).replace("|", "/") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer and smaller cases")
    parser.add_argument("--out", default="benchmarks/out", help="output directory")
    args = parser.parse_args(argv)
    limit = 30.0 if args.quick else 300.0
    t0 = time.perf_counter()
    rows: list[Row] = []
    for group in (kinematic_rows, nonlinear_rows, particle_rows):
        try:
            rows += group(args.quick, limit)
        except Exception as exc:  # noqa: BLE001 - a broken group is itself a FAIL row
            traceback.print_exc()
            rows.append(Row(group.__name__, "-", status="FAIL", note=_short(exc)))
    table = markdown(rows)
    failed = [r for r in rows if r.status == "FAIL"]
    summary = (f"\n{len(rows)} rows, {len(failed)} FAIL, "
               f"{sum(r.status == 'raised' for r in rows)} answered with a clear error, "
               f"{sum(r.status == 'skipped' for r in rows)} skipped; "
               f"{time.perf_counter() - t0:.1f} s ({'quick' if args.quick else 'full'})\n")
    header = (f"# granflow hard cases\n\nd = {D * 1e3:g} mm, Q = {Q:g} m2 s-1, nx = {NX}; "
              "lengths in d. Status: PASS (invariants hold, error <= tol), raised (a clear "
              "ToleranceError/ParameterError), FAIL (see notes).\n\n")
    print(header + table + summary)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "hard_cases.md").write_text(header + table + summary)
    print(f"written {out / 'hard_cases.md'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
