"""The study from start to end: :func:`run_study`.

The stages, each timed in :attr:`StudyResult.timings` and announced by a line
on stderr: the simulations (:mod:`~granflow.workflows.study.running`), the
fits of each geometry, the flow rate against ``W`` and angle, diffusion and
Peclet numbers (:mod:`~granflow.workflows.study.analysis`), the optional DEM
section (:mod:`~granflow.workflows.study.dem`), then the summary table, the
archives and the report (:mod:`~granflow.workflows.study.summary`,
:mod:`~granflow.workflows.study.archive`, :mod:`~granflow.workflows.study.report`).
"""

from __future__ import annotations

import contextlib
import os
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from granflow.exceptions import GranflowWarning, ModelNotFoundError
from granflow.workflows.study.analysis import _fit_geometries, _flow_rate_series, _peclet_numbers
from granflow.workflows.study.archive import _write_archives
from granflow.workflows.study.config import FULL, QUICK, StudyConfig, StudyResult
from granflow.workflows.study.dem import _dem_rows, run_dem
from granflow.workflows.study.figures import _start_figures
from granflow.workflows.study.report import write_report
from granflow.workflows.study.running import _run_tasks, _StageLog, _tasks
from granflow.workflows.study.summary import _summary

__all__ = ["run_study"]


def run_study(
    outdir: str | os.PathLike[str] = "granflow-out",
    *,
    quick: bool = False,
    seed: int = 2005,
    progress: bool = True,
    config: StudyConfig | None = None,
    dem: bool = False,
) -> StudyResult:
    """Run the paper's study on a synthetic (spot-model) experiment.

    Parameters
    ----------
    outdir : path
        Output folder (created): the netCDF archives, ``results/``,
        ``figures/``, ``report.md``, ``summary.csv``.
    quick : bool
        Use :data:`QUICK` (one run per geometry, short records; under a
        minute on 2 cores) instead of :data:`FULL` (about 8 minutes).
    seed : int
        Seed of the study; each simulation gets an independent stream
        (``numpy.random.SeedSequence(seed).spawn``).
    progress : bool
        One line per stage on stderr; on a terminal, also a live line with
        the percentage done and the time left during the long stages (the
        simulations, the fits, the DEM runs).
    config : StudyConfig, optional
        Overrides ``quick`` (for instance :data:`TINY` in tests).
    dem : bool
        Add the DEM section (:func:`run_dem`; the ``dem`` backend, LAMMPS):
        ground truth from contact mechanics for b(z), local b and Phi, and the
        flow rate against W and angle. Several minutes (:data:`DEM_SETTINGS`);
        skipped with a note when the backend is not installed.

    Returns
    -------
    StudyResult
        Datasets, derived results, the summary table, file paths and timings.

    Raises
    ------
    ModelNotFoundError
        If the ``spot``, ``void`` or ``kinematic`` backend is not installed.
    """
    from granflow.core.presets import BEVERLOO_C, BEVERLOO_K
    from granflow.plugin.catalog import models

    cfg = config if config is not None else (QUICK if quick else FULL)
    t_start = time.perf_counter()
    say = _StageLog(progress)
    missing = [m for m in ("spot", "void", "kinematic") if m not in models()]
    if missing:
        msg = (f"the study needs the backends spot, void and kinematic; not installed: "
               f"{', '.join(missing)} (registered: {', '.join(models()) or 'none'})")
        raise ModelNotFoundError(msg)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    res = StudyResult(outdir=out, config=cfg, seed=int(seed))
    spot = models()["spot"]

    def default(backend: Any, pname: str) -> Any:
        return backend.parameter(pname).default

    res.inputs = {
        "beverloo_C": BEVERLOO_C, "beverloo_k": BEVERLOO_K, "beverloo_n": 1.5,
        "hopper_gain_60": 0.33,
        "spot_b_d": 1.3, "spot_w": float(default(spot, "w")), "spot_r_s_d": 2.5,
        "void_b_d": 1.3, "frame_rate": cfg.frame_rate,
    }
    say(f"study '{cfg.name}': spot on the silo (W = 16 mm) and hoppers "
        f"{', '.join(f'{a:g}' for a in cfg.angles)} deg (W = 18 mm), {cfg.runs} run(s) each, "
        f"{cfg.duration:g} s recorded; {cfg.workers} worker process(es)")

    # 1. simulations --------------------------------------------------------
    t0, c0 = time.perf_counter(), time.process_time()
    tasks = _tasks(cfg, seed)
    with say.stage("simulations and fits", sum(t.cost for t in tasks),
                   done=f"{len(tasks)} tasks") as bar:
        done = _run_tasks(tasks, cfg, say, bar)
    res.warnings = {k: v["warnings"] for k, v in done.items() if v["warnings"]}
    res.timings["simulations"] = time.perf_counter() - t0
    res.cpu["simulations"] = (sum(v["total_cpu_s"] for v in done.values())
                              + time.process_time() - c0)
    for part in ("solve", "fit", "diffusion"):  # each task's parts, in its worker
        res.timings.update({f"{part} {k}": v[f"{part}_s"] for k, v in done.items()
                            if v[f"{part}_s"] > 0})
        res.cpu.update({f"{part} {k}": v[f"{part}_cpu_s"] for k, v in done.items()
                        if v[f"{part}_s"] > 0})

    # 2.-4. are recorded like the workers' warnings: stage lines and the report
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GranflowWarning)
        # 2. fields, fits, variance, local b, flow rate (computed in the workers)
        n_fits = len(cfg.angles) + 2
        with _timed(res, "fits"), say.stage("fits", n_fits, "geometries",
                                            done=f"{n_fits} geometries") as bar:
            _fit_geometries(res, cfg, done, say, bar)
        # 3. flow rate against W and angle
        with _timed(res, "flow rate"):
            bev_free, bev_k1, Q18 = _flow_rate_series(res, cfg, done, say)
        # 4. diffusion: spots and voids
        with _timed(res, "diffusion"):
            _peclet_numbers(res, done, say)
    analysis_warnings = list(dict.fromkeys(f"{w.category.__name__}: {w.message}"
                                           for w in caught))
    if analysis_warnings:
        res.warnings["analysis"] = analysis_warnings
        for w in analysis_warnings:
            say(f"  analysis: {w}")

    # 4b. discrete-element ground truth (opt-in) ------------------------------
    if dem:
        with _timed(res, "dem"):
            run_dem(res, seed, say, stage=say.stage)

    # 5. summary, archives, report -------------------------------------------
    res.summary = _summary(res, cfg, bev_free, bev_k1, Q18)
    if dem:
        res.summary += _dem_rows(res)
    n_files = len(res.datasets) + len(res.results) + 1
    # the figures are drawn on the worker count's forked processes while this one
    # writes the archives ("figures" is the wait for them afterwards)
    figures = _start_figures(res, cfg.workers)
    try:
        with _timed(res, "archives"), say.stage("archives", n_files, "files",
                                                done=f"{n_files} files") as bar:
            _write_archives(res, bar)
        say(f"wrote {len(res.paths)} archive files to {out}")
        with _timed(res, "figures"):
            res.paths.update({f"figures/{k}": p for k, p in figures.result().items()})
    except BaseException:
        figures.cancel()
        raise

    with _timed(res, "report"):
        res.timings["total"] = time.perf_counter() - t_start
        write_report(res, figures=False)
    res.timings["total"] = time.perf_counter() - t_start
    res.cpu["total"] = sum(v for k, v in res.cpu.items() if " " not in k or k == "flow rate")
    write_report(res, figures=False)  # rewrite the text with the final timings
    failed = len(res.failed_checks)
    say(f"checks: {len(res.checks) - failed} of {len(res.checks)} pass, {failed} failed")
    say(f"report: {res.paths['report']} ({res.timings['total']:.1f} s in all)")
    return res


@contextlib.contextmanager
def _timed(res: StudyResult, name: str) -> Iterator[None]:
    """Record the wall and CPU time of a stage in ``res.timings`` and ``res.cpu``."""
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        yield
    finally:
        res.timings[name] = time.perf_counter() - t0
        res.cpu[name] = time.process_time() - c0
