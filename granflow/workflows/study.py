"""The paper study on a synthetic experiment: ``granflow run`` with no scene file.

:func:`run_study` repeats the measurements of Choi, Kudrolli & Bazant (2005)
on particle tracks simulated with the ``spot`` backend (the paper's silo,
``W = 16 mm``, and the three hoppers, ``W = 18 mm`` at 30, 45 and 60 degrees,
several runs each), plus silo runs at other orifice widths for the flow
rate, and the ``void`` backend on the silo for the diffusion contrast:

1. fields on ``1.6 d`` cells (:func:`granflow.tracks.to_field`), averaged
   over runs (:func:`granflow.tracks.ensemble_mean`);
2. the profiles ``v(x)`` at ``z1 = 9.1 d`` and ``z2 = 29.1 d`` (linear
   interpolation between the two neighbouring cell rows, since the cell
   rows of a grid starting at ``z = 0`` are at ``0.8 d + 1.6 d k``), ``b``
   fitted at each with the Kinematic Model (:func:`granflow.fit_b`) and
   ``z2`` predicted from the fit at ``z1`` (:func:`granflow.predict`);
3. ``<x^2>_v(z)`` and ``b`` from its slope (:func:`~granflow.metrics.b_from_variance`);
4. local ``b`` against ``v/v*`` (:func:`~granflow.metrics.phi_estimate`);
5. the flow rate against ``W`` with the Beverloo fit and against the hopper
   angle (:func:`~granflow.metrics.flow_rate`, :func:`~granflow.metrics.beverloo_fit`);
6. particle diffusion in the plug region, Peclet numbers and ``w = b_p / b``
   (:func:`granflow.tracks.diffusion`, :func:`granflow.tracks.peclet`), for
   spots and for voids.

What is an input and what is measured
-------------------------------------
The synthetic experiment's flow rate, and how it depends on ``W`` and on the
angle, is imposed (:func:`granflow.scenes.beverloo_flow_rate`), and so are
the spot model's ``b``, ``w`` and ``r_s`` (and the void model's ``b``).
Measuring them back is a check of the measurement pipeline, never a
prediction; the summary table marks every row accordingly
(:data:`STATUS`).

The simulations run in worker processes (:attr:`StudyConfig.workers`, two on
the 2-core development machine); everything else runs in the calling process.
:func:`granflow.report.write_report` turns the :class:`StudyResult` into
``report.md`` and PNG figures.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from granflow.exceptions import GranflowError, GranflowWarning, ModelNotFoundError

__all__ = [
    "FULL",
    "QUICK",
    "STATUS",
    "TINY",
    "DEM_SETTINGS",
    "run_dem",
    "StudyConfig",
    "StudyResult",
    "run_study",
]

#: Row status labels of the summary table.
STATUS: dict[str, str] = {
    "input": "input (imposed)",
    "check": "measured; recovers an input (pipeline check)",
    "measured": "measured",
    "n/a": "not applicable",
}

D_GRAIN = 3.0e-3  # the paper's grain diameter (m), as in granflow.scenes.CHOI2005


@dataclass(frozen=True)
class StudyConfig:
    """How much simulation the study runs (physical times in s, lengths in m).

    Parameters
    ----------
    name : str
        Label recorded in the report.
    runs : int
        Independent runs of each main geometry (silo and hoppers).
    duration, warmup : float
        Recorded and warm-up physical time per run of the main geometries (s).
    flow_orifices : tuple of float
        Silo orifice widths of the flow-rate series (m); the main silo width
        (16 mm) is reused from the main runs.
    flow_runs : int
        Runs per extra flow-rate width.
    flow_duration : float
        Recorded time per flow-rate run (s) (warm-up as ``warmup``).
    angles : tuple of float
        Hopper angles (degrees from the horizontal).
    void_duration, void_warmup : float
        Recorded and warm-up time of the void run (s).
    workers : int
        Simulation worker processes; 1 runs everything in this process.
    frame_rate : float
        Frames per second (the paper's camera: 125).
    max_track_elements : int
        Largest ``run x particle x time`` stored per tracks archive; larger
        tracks are thinned to every k-th particle (recorded in the file).
    """

    name: str = "full"
    runs: int = 3
    duration: float = 0.7
    warmup: float = 0.1
    flow_orifices: tuple[float, ...] = (0.012, 0.016, 0.020, 0.024)
    flow_runs: int = 1
    flow_duration: float = 0.5
    angles: tuple[float, ...] = (30.0, 45.0, 60.0)
    void_duration: float = 4.0
    void_warmup: float = 0.5
    workers: int = 2
    frame_rate: float = 125.0
    max_track_elements: int = 2_500_000


#: The default study (about 7-8 minutes on 2 cores).
FULL = StudyConfig()
#: ``--quick``: one run per geometry, short records (under a minute on 2 cores).
QUICK = StudyConfig(name="quick", runs=1, duration=0.1, warmup=0.02, flow_duration=0.05,
                    void_duration=1.0, void_warmup=0.1)
#: For the test suite: the shortest records that still exercise every stage.
TINY = StudyConfig(name="tiny", runs=1, duration=0.04, warmup=0.0, flow_duration=0.03,
                   void_duration=0.1, void_warmup=0.0, workers=1,
                   max_track_elements=200_000)


@dataclass
class StudyResult:
    """Everything :func:`run_study` produced.

    Attributes
    ----------
    outdir : Path
        The output folder.
    config : StudyConfig
        The configuration run.
    seed : int
        The study's seed (each simulation's own seed is in its dataset).
    datasets : dict of str to Dataset
        Granflow field and tracks datasets by name (archived with
        :func:`granflow.to_netcdf`).
    results : dict of str to Dataset
        Derived results (fits, variance fits, local-b tables, flow rates,
        Beverloo fits, diffusion and Peclet results), archived as plain CF
        netCDF under ``results/``.
    summary : list of dict
        The summary table: ``quantity``, ``paper``, ``granflow``, ``status``
        (a value of :data:`STATUS`), ``note``.
    paths : dict of str to Path
        Every file written, by name.
    timings : dict of str to float
        Wall time of each stage (s).
    inputs : dict of str to float
        The synthetic experiment's imposed parameters.
    """

    outdir: Path
    config: StudyConfig
    seed: int
    datasets: dict[str, xr.Dataset] = field(default_factory=dict)
    results: dict[str, xr.Dataset] = field(default_factory=dict)
    summary: list[dict[str, str]] = field(default_factory=list)
    paths: dict[str, Path] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    inputs: dict[str, Any] = field(default_factory=dict)
    geometries: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: The DEM section (``granflow run --dem``): measured numbers, or ``{"skipped": why}``.
    dem: dict[str, Any] = field(default_factory=dict)

    def summary_frame(self) -> Any:
        """The summary table as a :class:`pandas.DataFrame`."""
        import pandas as pd

        return pd.DataFrame(self.summary)


# ----------------------------------------------------------------- progress
class _Progress:
    """One line per stage on stderr (nothing when disabled)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def __call__(self, message: str) -> None:
        if self.enabled:
            sys.stderr.write(f"granflow run [{time.perf_counter() - self.t0:6.1f} s] {message}\n")
            sys.stderr.flush()


# -------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class _Task:
    key: str
    kind: str  # "silo" | "hopper"
    orifice: float | None
    angle: float
    model: str
    params: dict[str, Any]
    keep_tracks: bool
    cost: float


def _plug_window(d: float) -> tuple[float, float, float, float]:
    """The plug region where particle diffusion is measured (m)."""
    return (-15.0 * d, 15.0 * d, 100.0 * d, 160.0 * d)


def _scene(kind: str, orifice: float | None, angle: float) -> Any:
    from granflow.core.presets import choi2005

    return choi2005(kind, orifice=orifice, angle=angle, observables=("tracks",))


def _thin(tracks: xr.Dataset, max_elements: int) -> xr.Dataset:
    """Every k-th particle so that ``run x particle x time <= max_elements``."""
    n = int(np.prod([tracks.sizes[d] for d in tracks["x"].dims]))
    k = max(1, math.ceil(n / max(max_elements, 1)))
    out = tracks.isel(particle=slice(None, None, k)) if k > 1 else tracks
    out = out.copy()
    out.attrs["granflow_thinned_every"] = int(k)
    out.attrs["granflow_thinned_note"] = (
        f"every {k}-th particle of the simulated tracks is stored (archive size); "
        "fields and diffusion results were computed from all of them"
    )
    return out


def _solve_task(task: _Task, max_elements: int) -> dict[str, Any]:
    """Simulate one task, bin its field; keep (thinned) tracks and diffusion if asked."""
    import granflow
    from granflow.analysis import tracks as gt

    scene = _scene(task.kind, task.orifice, task.angle)
    t0 = time.perf_counter()
    tr = granflow.solve(scene, model=task.model, **task.params)
    t_solve = time.perf_counter() - t0
    fld = gt.to_field(tr)
    out: dict[str, Any] = {"key": task.key, "field": fld, "solve_s": t_solve,
                           "attrs": dict(tr.attrs), "tracks": None, "diffusion": None}
    if task.keep_tracks:
        ens = gt.ensemble_mean(fld)
        d = scene.grain_diameter
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                out["diffusion"] = gt.diffusion(tr, window=_plug_window(d), field=ens)
        except GranflowError as exc:
            out["diffusion_error"] = str(exc)
        out["tracks"] = _thin(tr, max_elements)
    out["total_s"] = time.perf_counter() - t0
    return out


def _tasks(cfg: StudyConfig, seed: int) -> list[_Task]:
    from granflow.core.presets import CHOI2005, beverloo_flow_rate

    d = CHOI2005["grain_diameter"]
    common = {"frame_rate": cfg.frame_rate, "warmup": cfg.warmup}
    q16 = beverloo_flow_rate(CHOI2005["silo_orifice"], d)
    tasks = [
        _Task("silo_W16", "silo", None, 0.0, "spot",
              {**common, "duration": cfg.duration, "runs": cfg.runs}, True,
              cfg.runs * (cfg.duration + cfg.warmup) * 36.0),
    ]
    for angle in cfg.angles:
        q = beverloo_flow_rate(CHOI2005["hopper_orifice"], d, angle)
        tasks.append(_Task(f"hopper{angle:g}", "hopper", None, float(angle), "spot",
                           {**common, "duration": cfg.duration, "runs": cfg.runs}, False,
                           cfg.runs * (cfg.duration + cfg.warmup) * 36.0 * 1.6 * q / q16))
    for W in cfg.flow_orifices:
        if abs(W - CHOI2005["silo_orifice"]) < 1e-9:
            continue
        q = beverloo_flow_rate(W, d)
        tasks.append(_Task(f"silo_W{W * 1e3:g}", "silo", float(W), 0.0, "spot",
                           {**common, "duration": cfg.flow_duration, "runs": cfg.flow_runs},
                           False, cfg.flow_runs * (cfg.flow_duration + cfg.warmup) * 36.0 * q / q16))
    tasks.append(_Task("void_silo_W16", "silo", None, 0.0, "void",
                       {"variant": "offlattice", "frame_rate": cfg.frame_rate,
                        "duration": cfg.void_duration, "warmup": cfg.void_warmup, "runs": 1},
                       True, 2.0 * (cfg.void_duration + cfg.void_warmup)))
    ss = np.random.SeedSequence(seed)
    seeds = [int(s.generate_state(1, dtype=np.uint32)[0]) for s in ss.spawn(len(tasks))]
    tasks = [replace(t, params={**t.params, "seed": s}) for t, s in zip(tasks, seeds, strict=True)]
    return sorted(tasks, key=lambda t: -t.cost)  # longest first: balances the workers


def _run_tasks(tasks: list[_Task], cfg: StudyConfig,
               say: Callable[[str], None]) -> dict[str, dict[str, Any]]:
    def describe(res: dict[str, Any], task: _Task) -> str:
        p = task.params
        return (f"{task.model} {task.key}: {p['runs']} run(s) x {p['duration']:g} s recorded "
                f"(+{p['warmup']:g} s warm-up) simulated in {res['solve_s']:.1f} s wall")

    done: dict[str, dict[str, Any]] = {}
    by_key = {t.key: t for t in tasks}
    if cfg.workers <= 1:
        for task in tasks:
            res = _solve_task(task, cfg.max_track_elements)
            done[task.key] = res
            say(describe(res, task))
        return done
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    # fork where the platform has it: the workers only simulate, and a script
    # calling run_study need not guard itself with ``if __name__ == "__main__"``
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(max_workers=min(cfg.workers, len(tasks)),
                             mp_context=mp.get_context(method)) as pool:
        futures = {pool.submit(_solve_task, t, cfg.max_track_elements): t.key for t in tasks}
        for fut in as_completed(futures):
            res = fut.result()
            done[res["key"]] = res
            say(describe(res, by_key[res["key"]]))
    return done


# ----------------------------------------------------------------- analysis
def _rows_at(ens: xr.Dataset, heights: tuple[float, ...]) -> xr.Dataset:
    """A field with the rows ``heights`` (m), linear in ``z`` between cell rows."""
    from granflow.core.schema import field_dataset

    z = np.asarray(heights, dtype=float)
    v = ens["v"].interp(z=z).transpose("z", "x").values
    u = ens["u"].interp(z=z).transpose("z", "x").values
    out = field_dataset(ens["x"].values, z, np.where(np.isfinite(v), np.maximum(v, 0.0), np.nan),
                        u, scene=ens.attrs)
    out.attrs["granflow_rows_note"] = (
        "rows interpolated linearly in z between the two neighbouring 1.6 d cell rows "
        "of the run-averaged field (negative interpolated v clipped to 0)"
    )
    return out


def _flow_rate(ens: xr.Dataset, d: float) -> xr.Dataset:
    """Flow rate from the plug rows ``z <= 160 d`` (the 20 highest of them).

    The window's top row straddles the window edge and is sparsely sampled,
    so the rows used stop a few d below it.
    """
    from granflow.analysis import metrics

    return metrics.flow_rate(ens.sel(z=slice(None, 160.0 * d)), rows=20)


def _f(ds: xr.Dataset, name: str) -> float:
    return float(np.asarray(ds[name].values).mean())


def _analyse_geometry(name: str, fld: xr.Dataset, d: float, z1: float, z2: float,
                      res: StudyResult) -> dict[str, Any]:
    import granflow
    from granflow.analysis import metrics
    from granflow.analysis import tracks as gt

    ens = gt.ensemble_mean(fld)
    prof = _rows_at(ens, (z1, z2))
    fit = granflow.fit_b(prof, [z1, z2], model="kinematic")
    pred = granflow.predict(prof, z1, z2, fit=fit)
    var_fit = metrics.b_from_variance(ens, 30.0 * d)
    x2 = metrics.variance(ens)
    try:
        table = metrics.phi_estimate(ens, bins=10)
    except GranflowError:
        table = None
    flow = _flow_rate(ens, d)
    res.datasets[f"{name}_field"] = fld
    res.datasets[f"{name}_profiles"] = prof
    res.datasets[f"{name}_prediction"] = pred
    res.results[f"{name}_fit_b"] = fit
    res.results[f"{name}_b_from_variance"] = var_fit.assign(x2_v=x2)
    if table is not None:
        res.results[f"{name}_local_b"] = table
    res.results[f"{name}_flow_rate"] = flow
    b = fit["b"].values
    return {
        "ens": ens, "profiles": prof, "fit": fit, "prediction": pred,
        "b_z1": float(b[0]), "b_z2": float(b[1]),
        "b_z1_err": float(fit["b_stderr"].values[0]), "b_z2_err": float(fit["b_stderr"].values[1]),
        "b_pred_value": float(np.mean(pred.attrs["granflow_fit_value"])),
        "b_var": _f(var_fit, "b"), "b_var_err": _f(var_fit, "b_stderr"),
        "local_b": table, "Q": _f(flow, "Q"), "v_star": _f(flow, "v_star"),
    }


def _fmt(value: float, err: float | None = None, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    text = f"{value:.{digits}f}"
    if err is not None and math.isfinite(err) and err > 0:
        text += f" +- {err:.{digits}f}"
    return text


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
        One line per stage on stderr.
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
    import granflow
    from granflow.analysis import metrics
    from granflow.analysis import tracks as gt
    from granflow.core.presets import BEVERLOO_C, BEVERLOO_K, CHOI2005, beverloo_flow_rate

    cfg = config if config is not None else (QUICK if quick else FULL)
    t_start = time.perf_counter()
    say = _Progress(progress)
    missing = [m for m in ("spot", "void", "kinematic") if m not in granflow.models()]
    if missing:
        msg = (f"the study needs the backends spot, void and kinematic; not installed: "
               f"{', '.join(missing)} (registered: {', '.join(granflow.models()) or 'none'})")
        raise ModelNotFoundError(msg)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    d = CHOI2005["grain_diameter"]
    z1, z2 = CHOI2005["z1"], CHOI2005["z2"]
    res = StudyResult(outdir=out, config=cfg, seed=int(seed))
    spot = granflow.models()["spot"]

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
    t0 = time.perf_counter()
    tasks = _tasks(cfg, seed)
    done = _run_tasks(tasks, cfg, say)
    res.timings["simulations"] = time.perf_counter() - t0
    res.timings.update({f"solve {k}": v["solve_s"] for k, v in done.items()})

    # 2. fields, fits, variance, local b, flow rate --------------------------
    t0 = time.perf_counter()
    main_keys = ["silo_W16"] + [f"hopper{a:g}" for a in cfg.angles]
    for key in main_keys + ["void_silo_W16"]:
        kind = "silo" if key.startswith(("silo", "void")) else "hopper"
        angle = 0.0 if kind == "silo" else float(key.removeprefix("hopper"))
        info = _analyse_geometry(key, done[key]["field"], d, z1, z2, res)
        info.update({"kind": kind, "angle": angle, "model": done[key]["attrs"]["granflow_model"],
                     "W": float(done[key]["attrs"]["scene_orifice"]),
                     "Q_input": float(done[key]["attrs"]["scene_flow_rate"]),
                     "solve_attrs": done[key]["attrs"]})
        res.geometries[key] = info
        say(f"{key}: b = {info['b_z1'] / d:.2f} d at z1, {info['b_z2'] / d:.2f} d at z2; "
            f"b from <x^2>_v = {info['b_var'] / d:.2f} d")
    res.timings["fits"] = time.perf_counter() - t0

    # 3. flow rate against W and angle ----------------------------------------
    t0 = time.perf_counter()
    widths, rates, inputs = [], [], []
    for W in cfg.flow_orifices:
        key = "silo_W16" if abs(W - CHOI2005["silo_orifice"]) < 1e-9 else f"silo_W{W * 1e3:g}"
        if key == "silo_W16":
            Q = res.geometries[key]["Q"]
        else:
            ens = gt.ensemble_mean(done[key]["field"])
            res.datasets[f"{key}_field"] = done[key]["field"]
            flow = _flow_rate(ens, d)
            res.results[f"{key}_flow_rate"] = flow
            Q = _f(flow, "Q")
        widths.append(W)
        rates.append(Q)
        inputs.append(beverloo_flow_rate(W, d))
    Wa, Qa, Qin = np.array(widths), np.array(rates), np.array(inputs)
    bev_free = metrics.beverloo_fit(Qa, Wa, d) if Wa.size >= 4 else None
    bev_k1 = metrics.beverloo_fit(Qa, Wa, d, k=1.0)
    flow_table = xr.Dataset(
        {"Q": ("W", Qa, {"units": "m2 s-1", "long_name": "measured bulk flow rate v* L"}),
         "Q_input": ("W", Qin, {"units": "m2 s-1",
                                "long_name": "imposed flow rate (granflow.scenes.beverloo_flow_rate)"})},
        coords={"W": ("W", Wa, {"units": "m", "long_name": "orifice width"})},
        attrs={"Conventions": "CF-1.10", "granflow_result": "flow_rate_vs_width"},
    )
    res.results["flow_rate_vs_width"] = flow_table
    if bev_free is not None:
        res.results["beverloo_fit_k_free"] = bev_free
    res.results["beverloo_fit_k1"] = bev_k1
    # the flat silo at W = 18 mm from the fitted law (the paper interpolates too)
    W18 = CHOI2005["hopper_orifice"]
    bev = bev_free if bev_free is not None else bev_k1
    Q18 = _f(bev, "C") * (W18 / d - _f(bev, "k")) ** _f(bev, "n")
    angles = np.array([0.0] + [float(a) for a in cfg.angles])
    Qang = np.array([Q18] + [res.geometries[f"hopper{a:g}"]["Q"] for a in cfg.angles])
    Qang_in = np.array([beverloo_flow_rate(W18, d, a) for a in angles])
    res.results["flow_rate_vs_angle"] = xr.Dataset(
        {"Q": ("angle", Qang, {"units": "m2 s-1",
                               "long_name": "measured flow rate (angle 0: Beverloo fit at 18 mm)"}),
         "Q_input": ("angle", Qang_in, {"units": "m2 s-1", "long_name": "imposed flow rate"})},
        coords={"angle": ("angle", angles, {"units": "degree",
                                            "long_name": "hopper angle from the horizontal"})},
        attrs={"Conventions": "CF-1.10", "granflow_result": "flow_rate_vs_angle",
               "W": W18, "W_units": "m"},
    )
    say(f"flow rate: Beverloo n = {_f(bev_k1, 'n'):.2f} with k = 1"
        + (f"; fitted k = {_f(bev_free, 'k'):.2f}, n = {_f(bev_free, 'n'):.2f}"
           if bev_free is not None else ""))
    res.timings["flow rate"] = time.perf_counter() - t0

    # 4. diffusion: spots and voids --------------------------------------------
    t0 = time.perf_counter()
    for key, label in (("silo_W16", "spot"), ("void_silo_W16", "void")):
        res.datasets[f"{key}_tracks"] = done[key]["tracks"]
        diff = done[key]["diffusion"]
        if diff is None:
            say(f"{label} diffusion: not measured ({done[key].get('diffusion_error')})")
            continue
        g = res.geometries[key]
        b_mean = 0.5 * (g["b_z1"] + g["b_z2"])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", GranflowWarning)
            try:
                pe = gt.peclet(diff, b=b_mean)
            except GranflowError as exc:
                pe = None
                g["peclet_error"] = str(exc)
        g["peclet_warnings"] = [str(w.message) for w in caught]
        res.results[f"{key}_diffusion"] = diff
        if pe is not None:
            pe.attrs["b_used"] = b_mean
            res.results[f"{key}_peclet"] = pe
            g["peclet"] = pe
            say(f"{label} diffusion: Pe_x = {_f(pe, 'Pe_x'):.3g}, Pe_z = {_f(pe, 'Pe_z'):.3g}, "
                f"w_x = b_p/b = {_f(pe, 'w_x'):.3g}")
        g["diffusion"] = diff
    res.timings["diffusion"] = time.perf_counter() - t0

    # 4b. discrete-element ground truth (opt-in) ------------------------------
    if dem:
        t0 = time.perf_counter()
        run_dem(res, seed, say)
        res.timings["dem"] = time.perf_counter() - t0

    # 5. summary, archives, report -------------------------------------------
    res.summary = _summary(res, cfg, bev_free, bev_k1, Q18)
    if dem:
        res.summary += _dem_rows(res)
    t0 = time.perf_counter()
    _write_archives(res)
    res.timings["archives"] = time.perf_counter() - t0
    say(f"wrote {len(res.paths)} archive files to {out}")
    from granflow.workflows.report import write_report

    t0 = time.perf_counter()
    res.timings["total"] = time.perf_counter() - t_start
    write_report(res)
    res.timings["report"] = time.perf_counter() - t0
    res.timings["total"] = time.perf_counter() - t_start
    write_report(res, figures=False)  # rewrite the text with the final timings
    say(f"report: {res.paths['report']} ({res.timings['total']:.1f} s in all)")
    return res


# -------------------------------------------------------------------- summary
def _row(quantity: str, paper: str, granflow: str, status: str, note: str = "") -> dict[str, str]:
    return {"quantity": quantity, "paper": paper, "granflow": granflow,
            "status": STATUS[status], "note": note}


def _summary(res: StudyResult, cfg: StudyConfig, bev_free: xr.Dataset | None,
             bev_k1: xr.Dataset, Q18: float) -> list[dict[str, str]]:
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    G = res.geometries
    silo = G["silo_W16"]
    n_frames = int(round(cfg.duration * cfg.frame_rate))
    rows = [
        _row("grain", "glass beads d = 3.0 +- 0.1 mm", "d = 3.0 mm (monodisperse disks)", "input"),
        _row("silo", "L = 67d, H = 300d, D = 8.3d", "L = 66.7d, H = 300d, D = 8.3d", "input",
             "the simulation is 2-D; D only enters the scene attributes"),
        _row("window", "20 x 50 cm, 125 frames/s, 2048 frames (16.4 s)",
             f"20 x 50 cm, {cfg.frame_rate:g} frames/s, {n_frames} frames ({cfg.duration:g} s) per run",
             "input", "much shorter records: the spot simulation costs ~40-90 s of CPU per simulated s"),
        _row("orifices", "silo W = 12, 16, 20 mm; hoppers W = 18 mm at 30/45/60 deg; 3 runs each",
             f"silo W = {', '.join(f'{w * 1e3:g}' for w in cfg.flow_orifices)} mm "
             f"(16 mm: {cfg.runs} runs, others {cfg.flow_runs}); hoppers W = 18 mm at "
             f"{'/'.join(f'{a:g}' for a in cfg.angles)} deg, {cfg.runs} run(s)", "input"),
        _row("averaging cells", "1.6d x 1.6d; mean of 3 runs",
             f"1.6d x 1.6d; mean of {cfg.runs} run(s)", "input",
             "profiles at z1, z2 interpolated between the cell rows at 8.8d/10.4d and 28.0d/29.6d"),
        _row("tracking", "link to the particle within 0.66d in the next frame",
             "not needed: simulated grains carry their identity", "n/a"),
    ]
    paper_b = {"silo_W16": ("1.3d", "2.3d"), "hopper30": ("2.1d", "2.6d"),
               "hopper45": ("2.1d", "2.6d"), "hopper60": ("2.6d", "3.2d (text: up to 2.8d, 4.5d)")}
    for key, (p1, p2) in paper_b.items():
        if key not in G:
            continue
        g = G[key]
        label = "silo W=16mm" if key == "silo_W16" else f"hopper {g['angle']:g} deg"
        rows.append(_row(
            f"best-fit b, {label}", f"{p1} at z1, {p2} at z2",
            f"{_fmt(g['b_z1'] / d, g['b_z1_err'] / d)}d at z1, "
            f"{_fmt(g['b_z2'] / d, g['b_z2_err'] / d)}d at z2",
            "check" if key == "silo_W16" else "measured",
            ("the spot model's b = 1.3d is an input; the paper's rise of b with height is not "
             "reproduced by a constant-b model" if key == "silo_W16" else
             "spot b = 1.3d imposed; the funnel walls change the fitted kinematic b")))
    bvar = ", ".join(f"{('silo' if k == 'silo_W16' else k.replace('hopper', '') + ' deg')} "
                     f"{_fmt(G[k]['b_var'] / d, G[k]['b_var_err'] / d)}d"
                     for k in ["silo_W16"] + [f"hopper{a:g}" for a in cfg.angles])
    rows.append(_row("b from the slope of <x^2>_v near the orifice (z <= 30d)",
                     "about 1.9d (silo), nearly independent of angle", bvar, "check",
                     "spot b = 1.3d is an input"))
    tab = silo["local_b"]
    if tab is not None:
        bl = res.results["silo_W16_local_b"]["b_local"].values / d
        lb = _local_b_cells(silo["ens"]) / d
        text = (f"cells 10-90 %: {np.nanpercentile(lb, 10):.2f}d .. {np.nanpercentile(lb, 90):.2f}d; "
                f"bin means {np.nanmin(bl):.2f}d .. {np.nanmax(bl):.2f}d, highest at v/v* = "
                f"{float(tab['s'].values[int(np.nanargmax(bl))]):.2f}")
    else:
        text = "n/a (no cell passed the threshold)"
    rows.append(_row("local b = u / (dv/dx), cells with dv/dx > 5% of v*/d (silo)",
                     "scattered d .. 3d; peaks near 3.4d, falls at high v/v*", text, "measured",
                     "a constant-b spot model gives no systematic trend with v/v*"))
    W = res.results["flow_rate_vs_width"]
    ratio = W["Q"].values / W["Q_input"].values
    if bev_free is not None:
        bev_text = (f"k fitted: k = {_fmt(_f(bev_free, 'k'), _f(bev_free, 'k_stderr'))}, "
                    f"n = {_fmt(_f(bev_free, 'n'), _f(bev_free, 'n_stderr'))}; ")
    else:
        bev_text = ""
    rows.append(_row("flow rate vs orifice (silo)",
                     "Q ~ (W/d - k)^1.48 with k = 1; k = 0.94 gives 1.5",
                     bev_text + f"k = 1: n = {_fmt(_f(bev_k1, 'n'), _f(bev_k1, 'n_stderr'))}; "
                     f"measured/imposed Q = {ratio.min():.3f} .. {ratio.max():.3f}",
                     "check", "imposed: Q = sqrt(g) (W - 0.94 d)^1.5 (granflow.scenes.beverloo_flow_rate)"))
    A = res.results["flow_rate_vs_angle"]
    rel = A["Q"].values / Q18 - 1.0
    rows.append(_row("flow rate vs angle (W = 18 mm, silo from the Beverloo fit)",
                     "rises with theta; 60 deg about 33% above the flat silo",
                     ", ".join(f"{a:g} deg {100 * r:+.0f}%" for a, r in
                               zip(A["angle"].values[1:], rel[1:], strict=True)),
                     "check", "imposed: +33% x min(theta, 60)/60"))
    for key, label in (("silo_W16", "spots"), ("void_silo_W16", "voids")):
        g = G.get(key, {})
        diff, pe = g.get("diffusion"), g.get("peclet")
        if diff is None:
            continue
        ax, az = diff["alpha_x"].values, diff["alpha_z"].values
        fallen = diff["fallen_d"].values
        rows.append(_row(
            f"particle diffusion, plug region ({label})",
            "MSD ~ dt^1.5 (x), dt^1.6 (z) at short times, ~dt at long times; crossover after ~d"
            if key == "silo_W16" else "(void model: not in the paper's data)",
            f"local exponents x {ax[0]:.2f} -> {ax[-1]:.2f}, z {az[0]:.2f} -> {az[-1]:.2f} "
            f"over fallen {fallen[0]:.3f}d .. {fallen[-1]:.2f}d; crossover x "
            f"{_fmt(float(diff['crossover_x']))}d, z {_fmt(float(diff['crossover_z']))}d",
            "measured"))
        if pe is None:
            continue
        rows.append(_row(
            f"Peclet numbers ({label})",
            "Pe_x -> 320, Pe_z -> 150" if key == "silo_W16" else "(void model predicts Pe ~ d/b ~ 1)",
            f"Pe_x = {_fmt(_f(pe, 'Pe_x'), _f(pe, 'Pe_x_err'), 1)}, "
            f"Pe_z = {_fmt(_f(pe, 'Pe_z'), _f(pe, 'Pe_z_err'), 1)}",
            "check" if key == "silo_W16" else "measured",
            "spot: Pe_x = d/(w b) = 321 follows from the inputs w, b" if key == "silo_W16"
            else "void b = 1.3d imposed"))
        rows.append(_row(
            f"w = b_p / b ({label})",
            "about 1/600 (x) and 1/300 (z), with b ~ 2d" if key == "silo_W16"
            else "void model: b_p / b = O(1) (rejected by the data)",
            f"w_x = {_wfmt(_f(pe, 'w_x'))}, w_z = {_wfmt(_f(pe, 'w_z'))} "
            f"(b = {pe.attrs['b_used'] / d:.2f}d, the mean fitted b at z1, z2)",
            "check" if key == "silo_W16" else "measured",
            f"spot w = {res.inputs['spot_w']:g} = 1/{1 / res.inputs['spot_w']:.0f} imposed; "
            f"with the imposed spot b = 1.3d instead of the fitted b: w_x = "
            f"{_wfmt(_f(pe, 'b_p_x_d') / 1.3)}"
            if key == "silo_W16" else "voids move grains by their own steps"))
    return rows


def _wfmt(w: float) -> str:
    """``w`` as ``1/N`` when small, else as a decimal."""
    if not math.isfinite(w) or w <= 0:
        return "n/a"
    return f"1/{1 / w:.0f}" if w < 0.1 else f"{w:.2f}"


def _local_b_cells(ens: xr.Dataset) -> np.ndarray:
    from granflow.analysis import metrics

    b = metrics.local_b(ens).values.ravel()
    return b[np.isfinite(b)]


# ------------------------------------------------------------------ DEM (opt-in)
#: Settings of the DEM section by study configuration name: recorded time of the
#: silo run and of each flow-rate run (s), warm-up (s), orifice widths (d) of the
#: flow-rate series and hopper angles (degrees). Scenes are 2-D and narrower than
#: the paper's (L = 30 d instead of 67 d): DEM costs about 1e-7 s per particle-step.
DEM_SETTINGS: dict[str, dict[str, Any]] = {
    "full": {"duration": 0.5, "flow_duration": 0.3, "warmup": 0.1,
             "widths": (6.0, 7.0, 8.0, 10.0), "angles": (30.0, 45.0, 60.0)},
    "quick": {"duration": 0.1, "flow_duration": 0.1, "warmup": 0.05,
              "widths": (6.0, 7.0, 8.0, 10.0), "angles": (30.0, 45.0, 60.0)},
    "tiny": {"duration": 0.03, "flow_duration": 0.024, "warmup": 0.06,
             "widths": (6.0, 7.0, 8.0, 10.0), "angles": (60.0,)},
}


def run_dem(res: StudyResult, seed: int, say: Callable[[str], None]) -> None:
    """The DEM section: fill ``res.dem``, ``res.datasets`` and ``res.results``.

    Through ``granflow.solve(model="dem")`` (like any user; the core never
    imports the backend): a silo (L = 30 d, W = 6 d, window 30 d high) whose
    tracks give the field on 1.6 d cells, the kinematic ``b`` fitted row by row
    (with the scene's flow rate set to the DEM's measured bulk flux), ``b`` from
    ``<x^2>_v`` below 12 d, local ``b`` against ``v/v*``, ``Phi`` from it, and
    joint fits of a constant ``b`` and of the nonlinear model with that ``Phi``;
    then silos of widths :data:`DEM_SETTINGS` ``widths`` (filled to 20 d) with a
    Beverloo fit whose exponent is free, and hoppers (W = 6 d) at ``angles``
    beside a flat silo filled to the same 35 d.
    Nothing about the flow is imposed: every row is ``measured``.
    """
    import granflow
    from granflow.analysis import metrics
    from granflow.core import closures
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    st = DEM_SETTINGS.get(res.config.name, DEM_SETTINGS["quick"])
    models = granflow.models()
    why = ("the 'dem' backend is not installed (pip install granflow[dem])" if "dem" not in models
           else models["dem"].unavailable_reason())
    if why is not None:
        res.dem = {"skipped": why}
        say(f"DEM section skipped: {why}")
        return
    seeds = [int(s) for s in np.random.SeedSequence([int(seed), 11]).generate_state(16)]

    def solve(scene: Any, k: int, duration: float) -> xr.Dataset:
        t0 = time.perf_counter()
        ds = granflow.solve(scene, model="dem", seed=seeds[k] % 2**31, warmup=st["warmup"],
                            duration=duration)
        a = ds.attrs
        say(f"dem {scene.geometry.kind} W = {scene.geometry.orifice / d:g} d"
            + (f", {scene.geometry.angle:g} deg" if scene.geometry.kind == "hopper" else "")
            + f": {a['dem_grains']} disks, Q = {a['dem_flow_rate']:.3g} +- "
            f"{a['dem_flow_rate_err']:.2g} m2/s ({time.perf_counter() - t0:.0f} s)")
        return ds

    silo = granflow.Scene(granflow.Silo(30 * d, 6 * d, 50 * d), d, 1e-3,
                          window=(-15 * d, 15 * d, 0.0, 30 * d), observables=("tracks",))
    tracks = solve(silo, 0, st["duration"])
    Q = float(tracks.attrs["dem_flow_rate"])
    fld = tracks.granflow.to_field(cell=1.6 * d)
    fld.attrs.update(silo.replace(flow_rate=Q).to_attrs())
    z = fld["z"].values
    rows = [float(v) for v in z[(z > 3 * d) & (z < 26 * d)][::2]]
    info: dict[str, Any] = {"silo_attrs": dict(tracks.attrs), "rows": np.array(rows),
                            "field": fld, "Q": Q, "v_star": Q / silo.geometry.width}
    flux = metrics.flux(fld) / Q
    far = flux.sel(z=slice(10 * d, 26 * d))
    info["flux_near"] = float(flux.isel(z=0))
    info["flux_far"] = (float(far.min()), float(far.max()))
    kin = granflow.fit_b(fld, rows, model="kinematic")
    info["b"], info["b_err"] = kin["b"].values, kin["b_stderr"].values
    res.results["dem_silo_fit_b"] = kin
    try:
        bv = metrics.b_from_variance(fld, 12 * d)
        info["b_var"], info["b_var_err"] = _f(bv, "b"), _f(bv, "b_stderr")
        res.results["dem_silo_b_from_variance"] = bv
    except GranflowError as exc:
        info["b_var"] = info["b_var_err"] = math.nan
        info["b_var_error"] = str(exc)
    lb = _local_b_cells(fld)
    info["local_b_cells"] = lb
    try:
        table = metrics.phi_estimate(fld, bins=5)
        res.results["dem_silo_local_b"] = table
        info["phi_table"] = table
        const = granflow.fit_b(fld, rows, model="kinematic", joint=True)
        non = granflow.fit_b(fld, rows, model="nonlinear", joint=True,
                             phi=closures.table(table))
        info["b_const"], info["rmse_const"] = _f(const, "b"), _f(const, "rmse")
        info["b_star"], info["rmse_nonlinear"] = _f(non, "b"), _f(non, "rmse")
    except GranflowError as exc:
        info["phi_table"] = None
        info["phi_error"] = str(exc)
    res.datasets["dem_silo_tracks"] = tracks
    res.datasets["dem_silo_field"] = fld
    # flow rate against the orifice width
    Qw, Qw_err, flowing = [], [], []
    for i, w in enumerate(st["widths"]):
        sc = granflow.Scene(granflow.Silo(30 * d, w * d, 30 * d), d, 1e-3,
                            window=(-15 * d, 15 * d, 0.0, 10 * d), observables=("tracks",))
        a = solve(sc, 1 + i, st["flow_duration"]).attrs
        Qw.append(float(a["dem_flow_rate"]))
        Qw_err.append(float(a["dem_flow_rate_err"]))
        flowing.append(bool(a["dem_flow_rate"] > 0 and not a["dem_clogged"]))
    Wa = np.array(st["widths"]) * d
    Qa, Qe, ok = np.array(Qw), np.array(Qw_err), np.array(flowing)
    res.results["dem_flow_rate_vs_width"] = xr.Dataset(
        {"Q": ("W", Qa, {"units": "m2 s-1", "long_name": "DEM bulk flux (grain area flux / phi)"}),
         "Q_err": ("W", Qe, {"units": "m2 s-1", "long_name": "block-average standard error"}),
         "flowing": ("W", ok.astype(np.int8), {"units": "1", "long_name": "1 unless clogged"})},
        coords={"W": ("W", Wa, {"units": "m", "long_name": "orifice width"})},
        attrs={"Conventions": "CF-1.10", "granflow_result": "dem_flow_rate_vs_width"})
    info.update({"W": Wa, "Q_W": Qa, "Q_W_err": Qe, "flowing": ok})
    bev = bev_k1 = None
    weights = np.where(Qe[ok] > 0, Qe[ok], Qa[ok])
    if ok.sum() >= 4:
        try:
            bev = metrics.beverloo_fit(Qa[ok], Wa[ok], d, Q_err=weights)
            res.results["dem_beverloo_fit"] = bev
        except GranflowError as exc:
            info["beverloo_error"] = str(exc)
    if ok.sum() >= 2:
        try:
            bev_k1 = metrics.beverloo_fit(Qa[ok], Wa[ok], d, k=1.0, Q_err=weights)
            res.results["dem_beverloo_fit_k1"] = bev_k1
        except GranflowError as exc:
            info["beverloo_error"] = str(exc)
    info["beverloo"], info["beverloo_k1"] = bev, bev_k1
    # flow rate against the hopper angle; angle 0: the flat silo, filled alike
    Qt, Qt_err = [], []
    angles = np.r_[0.0, np.array(st["angles"], dtype=float)]
    for i, th in enumerate(angles):
        geom = (granflow.Silo(30 * d, 6 * d, 40 * d) if th == 0.0
                else granflow.Hopper(30 * d, 6 * d, float(th), 40 * d))
        sc = granflow.Scene(geom, d, 1e-3, window=(-15 * d, 15 * d, 0.0, 25 * d),
                            observables=("tracks",))
        a = solve(sc, 8 + i, st["flow_duration"]).attrs
        Qt.append(float(a["dem_flow_rate"]))
        Qt_err.append(float(a["dem_flow_rate_err"]))
    Qang, Qang_err = np.array(Qt), np.array(Qt_err)
    res.results["dem_flow_rate_vs_angle"] = xr.Dataset(
        {"Q": ("angle", Qang, {"units": "m2 s-1", "long_name": "DEM bulk flux, W = 6 d"}),
         "Q_err": ("angle", Qang_err, {"units": "m2 s-1", "long_name": "standard error"})},
        coords={"angle": ("angle", angles, {"units": "degree",
                                            "long_name": "hopper angle (0: flat silo)"})},
        attrs={"Conventions": "CF-1.10", "granflow_result": "dem_flow_rate_vs_angle"})
    info.update({"angles": angles, "Q_angle": Qang, "Q_angle_err": Qang_err})
    res.dem = info


def dem_b_trend(z: np.ndarray, b: np.ndarray, b_err: np.ndarray) -> tuple[float, float, float]:
    """Weighted straight line through ``b(z)``: slope, its standard error, and the reduced
    chi-square of a constant ``b`` (how far the rows are from one b; 1 = within errors)."""
    w = 1.0 / np.asarray(b_err, dtype=float) ** 2
    mean = float(np.sum(w * b) / np.sum(w))
    chi2 = float(np.sum(w * (b - mean) ** 2) / max(b.size - 1, 1))
    if b.size < 3:
        return math.nan, math.nan, chi2
    coef, cov = np.polyfit(z, b, 1, w=np.sqrt(w), cov="unscaled")
    return float(coef[0]), float(math.sqrt(cov[0, 0])), chi2


def _dem_rows(res: StudyResult) -> list[dict[str, str]]:
    """Summary rows of the DEM section (all measured: DEM imposes no flow)."""
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    g = res.dem
    if "skipped" in g:
        return [_row("DEM (granflow run --dem)", "-", f"skipped: {g['skipped']}", "n/a")]
    b, be = g["b"] / d, g["b_err"] / d
    rows = [_row("DEM silo (L = 30d, W = 6d): kinematic b(z)", "1.3d at z1, 2.3d at z2 (L = 67d)",
                 f"{_fmt(b[0], be[0])}d at z = {g['rows'][0] / d:.1f}d .. {_fmt(b[-1], be[-1])}d "
                 f"at z = {g['rows'][-1] / d:.1f}d", "measured",
                 "2-D frictional disks, Hookean contacts; b is a result, not an input")]
    rows.append(_row("DEM: b from the slope of <x^2>_v (z <= 12d)", "about 1.9d",
                     f"{_fmt(g['b_var'] / d, g['b_var_err'] / d)}d", "measured"))
    if g.get("phi_table") is not None:
        rows.append(_row("DEM: constant b vs nonlinear with the measured Phi (joint fits)",
                         "nonlinear proposed as the improvement",
                         f"rms misfit {g['rmse_const'] / g['v_star']:.3f} v* (b = "
                         f"{g['b_const'] / d:.2f}d) vs {g['rmse_nonlinear'] / g['v_star']:.3f} v* "
                         f"(b* = {g['b_star'] / d:.2f}d)", "measured"))
    bev, bev1 = g["beverloo"], g["beverloo_k1"]
    text = ((f"k fitted: n = {_fmt(_f(bev, 'n'), _f(bev, 'n_stderr'))}, k = "
             f"{_fmt(_f(bev, 'k'), _f(bev, 'k_stderr'))}; ") if bev is not None
            else "k fitted: no fit (fewer than 4 flowing orifices); ")
    if bev1 is not None:
        text += f"k = 1: n = {_fmt(_f(bev1, 'n'), _f(bev1, 'n_stderr'))}"
    rows.append(_row("DEM flow rate vs orifice (silo)", "Q ~ (W/d - k)^1.48, k = 1 (3-D beads)",
                     text, "measured", "the exponent is predicted by contact mechanics"))
    rel = g["Q_angle"][1:] / g["Q_angle"][0] - 1.0
    rows.append(_row("DEM flow rate vs angle (W = 6d)", "rises with theta; 60 deg about +33%",
                     ", ".join(f"{a:g} deg {100 * r:+.0f}%" for a, r in
                               zip(g["angles"][1:], rel, strict=True)), "measured"))
    return rows


# ------------------------------------------------------------------ archives
def _write_archives(res: StudyResult) -> None:
    import granflow

    out = res.outdir
    (out / "results").mkdir(exist_ok=True)
    for name, ds in res.datasets.items():
        if ds is None:
            continue
        res.paths[name] = granflow.to_netcdf(ds, out / f"{name}.nc")
    for name, ds in res.results.items():
        path = out / "results" / f"{name}.nc"
        _plain_netcdf(ds, path)
        res.paths[f"results/{name}"] = path
    import csv

    path = out / "summary.csv"
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(res.summary[0]))
        writer.writeheader()
        writer.writerows(res.summary)
    res.paths["summary.csv"] = path


def _plain_netcdf(ds: xr.Dataset, path: Path) -> None:
    """A derived result (not a field or tracks) as a plain CF netCDF file."""
    out = ds.copy()
    attrs: dict[str, Any] = {"Conventions": "CF-1.10"}
    for k, v in ds.attrs.items():
        if isinstance(v, bool | np.bool_):
            v = int(v)
        elif isinstance(v, Mapping | list | tuple) or v is None:
            v = repr(v)
        attrs[k] = v
    out.attrs = attrs
    for var in out.variables.values():
        var.attrs = {k: (repr(v) if isinstance(v, Mapping | list | tuple) or v is None else v)
                     for k, v in var.attrs.items()}
        var.encoding = {}
    tmp = path.with_suffix(".nc.tmp")
    out.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
    tmp.replace(path)


def config_dict(cfg: StudyConfig) -> dict[str, Any]:
    """``cfg`` as a plain dict (for the report)."""
    return asdict(cfg)
