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

__all__ = ["ORDER", "BenchResult", "benchmarks_dir", "run_bench"]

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
    scripts = _scripts(folder, only)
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
    for p in result.figures:
        lines.append(f"![{p.stem}]({p.relative_to(out)})\n")
    for name, text in result.outputs.items():
        lines += [f"## {name}\n", "```", text.rstrip(), "```\n"]
    result.report = out / "bench.md"
    result.report.write_text("\n".join(lines), encoding="utf-8")
    return result
