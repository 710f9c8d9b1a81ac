"""``granflow bench``: run every backend's benchmark and combine the results.

The benchmarks live in the source checkout's ``benchmarks/`` folder (they are
scripts, not part of the installed package): ``kinematic.py``,
``fitting.py``, ``tracks.py``, ``particles.py``, ``sweep.py`` and
``nonlinear.py`` when present, plus any other ``benchmarks/*.py``. Each runs
in its own subprocess (with BLAS threads pinned to one), with ``--quick``
when the script supports it and ``run_bench(quick=True)`` was asked, and
with ``--out DIR`` when it writes figures. :func:`run_bench` writes
``bench.md``: one combined table (benchmark, status, wall time, command,
figures) followed by each benchmark's own printed table, and collects the
work-precision figures under ``figures/``.

Then :func:`work_precision` sets every continuum backend side by side (the
registered models with a ``velocity`` observable that are not stochastic:
``kinematic`` by its PDE method, ``nonlinear`` with a constant closure,
which is the same model; ``method="auto"`` picks one of these or the
series): the paper's silo at a ladder of tolerances, the true error
against the exact Fourier series (``kinematic``, ``method="series"`` at
``tol = 1e-12``), and the best-of-three compute time, in one table of
``bench.md`` and one figure, ``figures/work_precision.png``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from granflow.core.progress import Progress, format_seconds
from granflow.exceptions import GranflowError

__all__ = ["ORDER", "BenchResult", "benchmarks_dir", "run_bench", "work_precision"]

#: Benchmarks run first, in this order; other ``benchmarks/*.py`` follow alphabetically.
ORDER: tuple[str, ...] = ("kinematic", "nonlinear", "fitting", "tracks", "particles", "sweep",
                         "planner")

#: Extra arguments of a quick run for scripts without ``--quick``.
_QUICK_ARGS: dict[str, list[str]] = {"sweep": ["--runs", "2", "--tasks", "8", "--repeats", "1"]}
#: Scripts without a command line: the call made instead (full, quick).
_CALLS: dict[str, tuple[str, str]] = {"fitting": ("main()", "main(repeats=3)")}


@dataclass
class BenchResult:
    """What :func:`run_bench` ran and wrote.

    Attributes
    ----------
    rows : list of dict
        One per benchmark: ``benchmark``, ``status`` (``ok``, ``failed (exit N)``,
        ``timed out``), ``wall time [s]``, ``command``, ``figures``.
    outputs : dict of str to str
        Each benchmark's standard output (and standard error when it failed).
    table : str
        The combined markdown table.
    report : Path
        ``bench.md``.
    figures : list of Path
        The PNG figures the benchmarks wrote.
    """

    rows: list[dict[str, str]] = field(default_factory=list)
    outputs: dict[str, str] = field(default_factory=dict)
    table: str = ""
    report: Path = Path("bench.md")
    figures: list[Path] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        """Whether any benchmark failed or timed out."""
        return any(r["status"] != "ok" for r in self.rows)


def benchmarks_dir() -> Path:
    """The source checkout's ``benchmarks/`` folder.

    Raises
    ------
    GranflowError
        When granflow is not run from a source checkout (an installed wheel
        has no benchmarks).
    """
    path = Path(__file__).resolve().parents[2] / "benchmarks"
    if not path.is_dir():
        msg = (f"granflow bench needs the source checkout's benchmarks/ folder, not found at "
               f"{path}; clone the repository and install it with 'pip install -e .'")
        raise GranflowError(msg)
    return path


def _scripts(folder: Path, only: list[str] | None) -> list[Path]:
    found = {p.stem: p for p in sorted(folder.glob("*.py")) if not p.name.startswith("_")}
    names = [n for n in ORDER if n in found] + sorted(n for n in found if n not in ORDER)
    if only:
        unknown = [n for n in only if n not in found]
        if unknown:
            msg = (f"no benchmark called {', '.join(map(repr, unknown))}; available: "
                   f"{', '.join(names)}")
            raise GranflowError(msg)
        names = [n for n in names if n in only]
    return [found[n] for n in names]


def _command(script: Path, quick: bool, figdir: Path) -> list[str]:
    name = script.stem
    if name in _CALLS:
        call = _CALLS[name][1 if quick else 0]
        code = (f"import sys; sys.path.insert(0, {str(script.parent)!r}); "
                f"import {name}; raise SystemExit({name}.{call})")
        return [sys.executable, "-c", code]
    text = script.read_text(encoding="utf-8", errors="replace")
    cmd = [sys.executable, str(script)]
    if quick:
        if '"--quick"' in text or "'--quick'" in text:
            cmd.append("--quick")
        else:
            cmd += _QUICK_ARGS.get(name, [])
    if '"--out"' in text or "'--out'" in text:
        cmd += ["--out", str(figdir / name)]
    return cmd


def _run_one(script: Path, quick: bool, figdir: Path, out: Path, env: dict[str, str],
             limit: float, result: BenchResult) -> None:
    """Run one benchmark script; append its row, output and figures to ``result``."""
    name = script.stem
    cmd = _command(script, quick, figdir)
    before = set(figdir.rglob("*.png"))
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=out, env=env, capture_output=True, text=True,
                              timeout=limit, check=False)
        status = ("ok" if proc.returncode == 0
                  else f"exit {proc.returncode} (failed or missed its targets)")
        text = proc.stdout
        if proc.returncode != 0:
            text += "\n--- stderr ---\n" + proc.stderr[-4000:]
    except subprocess.TimeoutExpired as exc:
        status = f"timed out after {limit:g} s"
        text = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
    wall = time.perf_counter() - t0
    new = sorted(set(figdir.rglob("*.png")) - before)
    result.figures += new
    shown = " ".join(c if c != sys.executable else "python" for c in cmd)
    if "-c" in cmd:
        shown = f"python -c '... {name}.{_CALLS[name][1 if quick else 0]}'"
    result.rows.append({"benchmark": name, "status": status, "wall time [s]": f"{wall:.1f}",
                        "command": f"`{shown}`",
                        "figures": ", ".join(f"`{p.relative_to(out)}`" for p in new) or "-"})
    result.outputs[name] = text


def run_bench(
    outdir: str | os.PathLike[str] = "granflow-bench",
    *,
    quick: bool = False,
    only: list[str] | None = None,
    progress: bool = True,
    timeout: float | None = None,
) -> BenchResult:
    """Run the benchmarks; write ``bench.md`` and collect the figures.

    Parameters
    ----------
    outdir : path
        Output folder (created).
    quick : bool
        Short runs (``--quick`` where supported).
    only : list of str, optional
        Run only these benchmarks (names without ``.py``).
    progress : bool
        One line per benchmark on stderr; on a terminal, also a live line with
        the benchmarks done and the time left.
    timeout : float, optional
        Seconds allowed per benchmark (default 600 quick, 3600 full).

    Returns
    -------
    BenchResult
    """
    from granflow.workflows.study.report import markdown_table

    folder = benchmarks_dir()
    out = Path(outdir)
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    limit = timeout if timeout is not None else (600.0 if quick else 3600.0)
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    env.setdefault("MPLBACKEND", "Agg")
    result = BenchResult()
    t_all = time.perf_counter()
    named = [n for n in only if n != "work_precision"] if only else None
    scripts = _scripts(folder, named) if named or only is None else []
    bar = Progress("granflow bench", len(scripts), unit="benchmarks",
                   enabled=None if progress else False)
    bar.update(0)
    try:
        for script in scripts:
            _run_one(script, quick, figdir, out, env, limit, result)
            if progress:
                row = result.rows[-1]
                bar.write(f"granflow bench [{time.perf_counter() - t_all:6.1f} s] "
                          f"{row['benchmark']}: {row['status']} in {row['wall time [s]']} s")
            bar.advance()
    finally:
        bar.close(f"{len(result.rows)} benchmarks in {format_seconds(bar.elapsed)}")
    result.table = markdown_table(result.rows)
    lines = [
        "# granflow benchmarks\n",
        f"{'Quick' if quick else 'Full'} run on {os.cpu_count()} core(s), BLAS threads pinned "
        "to one; each benchmark in its own subprocess (wall times include start-up and JIT "
        "compilation where the benchmark does not warm up).\n",
        result.table + "\n",
    ]
    if only is None or "work_precision" in only:
        rows, fig = work_precision(figdir / "work_precision.png",
                                   tols=(1e-2, 1e-3, 1e-4) if quick else
                                   (1e-2, 1e-3, 1e-4, 1e-5, 1e-6))
        if fig is not None:
            result.figures.append(fig)
        lines += ["## Work precision of the continuum backends\n",
                  "The paper's silo (W = 16 mm, b = 1.3 d, rows at 9.1 d and 29.1 d) at each "
                  "tolerance: the true error is max |v - v_exact| / max v_exact over both "
                  "rows against the exact Fourier series (the kinematic backend's own "
                  "series at tol = 1e-12, the reference: not plotted); time is the best of "
                  "three calls "
                  "after a warm-up, on this machine "
                  f"(load average {os.getloadavg()[0]:.1f} at the end).\n",
                  markdown_table(rows) + "\n"]
    for p in result.figures:
        lines.append(f"![{p.stem}]({p.relative_to(out)})\n")
    for name, text in result.outputs.items():
        lines += [f"## {name}\n", "```", text.rstrip(), "```\n"]
    result.report = out / "bench.md"
    result.report.write_text("\n".join(lines), encoding="utf-8")
    return result


def _continuum_cases() -> list[tuple[str, str, dict[str, object]]]:
    """(label, model, parameters) of every continuum backend's ways of solving the silo."""
    from granflow.plugin.catalog import models

    cases: list[tuple[str, str, dict[str, object]]] = []
    for name, backend in sorted(models().items()):
        if backend.stochastic or "velocity" not in backend.observables:
            continue
        methods = ("auto",)
        try:
            spec = backend.parameter("method")
            # "auto" repeats one of the explicit methods; the series is the reference
            methods = tuple(m for m in (spec.choices or ()) if m not in ("auto", "erf",
                                                                         "series")) or methods
        except Exception:  # noqa: BLE001 - a backend without a method parameter
            pass
        for method in methods:
            params: dict[str, object] = {"method": method} if method != "auto" else {}
            cases.append((f"{name} ({method})", name, params))
    return cases


def work_precision(path: Path, *, tols: tuple[float, ...] = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6),
                   repeats: int = 3) -> tuple[list[dict[str, str]], Path | None]:
    """Time against true error of every continuum backend on the paper's silo.

    Parameters
    ----------
    path : Path
        The PNG to write (one line per backend and method, log-log).
    tols : tuple of float
        Scene tolerances (relative).
    repeats : int
        Calls timed per point (the best is kept), after one warm-up call.

    Returns
    -------
    (rows, figure path)
        One table row per case and tolerance (``backend``, ``tol``, ``true
        error``, ``estimate``, ``time [ms]``, or the error raised); the path
        is ``None`` when matplotlib is missing or nothing ran.
    """
    import numpy as np

    from granflow.core.presets import choi2005
    from granflow.plugin.solve import solve

    base = choi2005()
    ref = solve(base.replace(tol=1e-12), model="kinematic", method="series")
    v_ref = np.asarray(ref["v"].values, dtype=float)
    scale = float(np.nanmax(np.abs(v_ref)))
    rows: list[dict[str, str]] = []
    curves: dict[str, list[tuple[float, float]]] = {}
    for label, model, params in _continuum_cases():
        for tol in tols:
            scene = base.replace(tol=tol)
            try:
                solve(scene, model=model, **params)  # warm-up (JIT, caches)
                best = float("inf")
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    ds = solve(scene, model=model, **params)
                    best = min(best, time.perf_counter() - t0)
            except GranflowError as exc:
                rows.append({"backend": label, "tol": f"{tol:.0e}", "true error": "-",
                             "estimate": "-", "time [ms]": "-",
                             "note": type(exc).__name__})
                continue
            v = np.asarray(ds["v"].interp(x=ref["x"]).values, dtype=float)
            err = float(np.nanmax(np.abs(v - v_ref))) / scale
            est = ds.attrs.get("granflow_error_estimate", float("nan"))
            rows.append({"backend": label, "tol": f"{tol:.0e}", "true error": f"{err:.2e}",
                         "estimate": f"{float(est):.2e}", "time [ms]": f"{best * 1e3:.3g}",
                         "note": str(ds.attrs.get("granflow_method", ""))})
            curves.setdefault(label, []).append((max(err, 1e-16), best))
    if not curves:
        return rows, None
    try:
        from matplotlib.figure import Figure
    except ImportError:
        return rows, None
    fig = Figure(figsize=(6.5, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for label, pts in curves.items():
        e, t = zip(*pts, strict=True)
        ax.loglog(e, np.asarray(t) * 1e3, "o-", label=label)
    ax.set_xlabel("true error (max |v - v_exact| / max v_exact)")
    ax.set_ylabel("time per solve [ms]")
    ax.set_title("continuum backends on the paper's silo (W = 16 mm, b = 1.3 d)")
    ax.legend(fontsize="small")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return rows, path
