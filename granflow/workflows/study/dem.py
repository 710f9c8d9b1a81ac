"""The study's opt-in DEM section (``granflow study --dem``): ground truth from contact mechanics.

:func:`run_dem` simulates a silo, a flow-rate series against the orifice
width and hoppers with the ``dem`` backend (LAMMPS) and measures ``b(z)``,
``b`` from ``<x^2>_v``, local ``b`` and ``Phi``, joint fits, and the Beverloo
law; nothing about the flow is imposed. :func:`_dem_rows` adds its rows to
the summary table; :func:`dem_b_trend` is how the report judges ``b(z)``.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import xarray as xr

from granflow.core.progress import Progress
from granflow.exceptions import GranflowError
from granflow.workflows.study.analysis import _f, _local_b_cells
from granflow.workflows.study.config import StudyResult
from granflow.workflows.study.summary import _fmt, _row

__all__ = ["DEM_SETTINGS", "dem_b_trend", "run_dem"]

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


def run_dem(
    res: StudyResult,
    seed: int,
    say: Callable[[str], None],
    *,
    stage: Callable[..., contextlib.AbstractContextManager[Progress]] | None = None,
) -> None:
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

    ``say(message)`` receives one line per simulation. ``stage(label, total,
    unit, done)``, when given, is a context manager yielding the
    :class:`~granflow.core.progress.Progress` that the runs advance by their
    simulated time (:meth:`granflow.workflows.study.running._StageLog.stage`).
    """
    from granflow.plugin.catalog import models as installed

    st = DEM_SETTINGS.get(res.config.name, DEM_SETTINGS["quick"])
    models = installed()
    why = ("the 'dem' backend is not installed (pip install granflow[dem])" if "dem" not in models
           else models["dem"].unavailable_reason())
    if why is not None:
        res.dem = {"skipped": why}
        say(f"DEM section skipped: {why}")
        return
    seeds = [int(s) for s in np.random.SeedSequence([int(seed), 11]).generate_state(16)]
    n_flow = len(st["widths"]) + 1 + len(st["angles"])
    total = st["duration"] + st["warmup"] + n_flow * (st["flow_duration"] + st["warmup"])
    with (stage or _silent)("DEM", total, "s simulated", f"{1 + n_flow} runs") as bar:
        _dem_runs(res, st, seeds, say, bar)


@contextlib.contextmanager
def _silent(label: str, total: float, unit: str = "", done: str = "") -> Iterator[Progress]:
    yield Progress(label, total, unit=unit, enabled=False)


def _dem_runs(res: StudyResult, st: dict[str, Any], seeds: list[int],
              say: Callable[[str], None], bar: Progress) -> None:
    """The simulations and measurements of :func:`run_dem` (the backend is available)."""
    from granflow.analysis import metrics
    from granflow.analysis import tracks as gt
    from granflow.analysis.fitting import fit_b
    from granflow.core import closures
    from granflow.core.geometry import Hopper, Silo
    from granflow.core.presets import CHOI2005
    from granflow.core.scene import Scene
    from granflow.plugin.solve import solve

    d = CHOI2005["grain_diameter"]

    def simulate(scene: Any, k: int, duration: float) -> xr.Dataset:
        t0 = time.perf_counter()
        ds = solve(scene, model="dem", seed=seeds[k] % 2**31, warmup=st["warmup"],
                   duration=duration)
        a = ds.attrs
        say(f"dem {scene.geometry.kind} W = {scene.geometry.orifice / d:g} d"
            + (f", {scene.geometry.angle:g} deg" if scene.geometry.kind == "hopper" else "")
            + f": {a['dem_grains']} disks, Q = {a['dem_flow_rate']:.3g} +- "
            f"{a['dem_flow_rate_err']:.2g} m2/s ({time.perf_counter() - t0:.0f} s)")
        bar.advance(duration + st["warmup"])
        return ds

    silo = Scene(Silo(30 * d, 6 * d, 50 * d), d, 1e-3,
                 window=(-15 * d, 15 * d, 0.0, 30 * d), observables=("tracks",))
    tracks = simulate(silo, 0, st["duration"])
    Q = float(tracks.attrs["dem_flow_rate"])
    fld = gt.to_field(tracks, cell=1.6 * d)
    fld.attrs.update(silo.replace(flow_rate=Q).to_attrs())
    z = fld["z"].values
    rows = [float(v) for v in z[(z > 3 * d) & (z < 26 * d)][::2]]
    info: dict[str, Any] = {"silo_attrs": dict(tracks.attrs), "rows": np.array(rows),
                            "field": fld, "Q": Q, "v_star": Q / silo.geometry.width}
    flux = metrics.flux(fld) / Q
    far = flux.sel(z=slice(10 * d, 26 * d))
    info["flux_near"] = float(flux.isel(z=0))
    info["flux_far"] = (float(far.min()), float(far.max()))
    kin = fit_b(fld, rows, model="kinematic")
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
        const = fit_b(fld, rows, model="kinematic", joint=True)
        non = fit_b(fld, rows, model="nonlinear", joint=True, phi=closures.table(table))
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
        sc = Scene(Silo(30 * d, w * d, 30 * d), d, 1e-3,
                   window=(-15 * d, 15 * d, 0.0, 10 * d), observables=("tracks",))
        a = simulate(sc, 1 + i, st["flow_duration"]).attrs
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
        geom = (Silo(30 * d, 6 * d, 40 * d) if th == 0.0
                else Hopper(30 * d, 6 * d, float(th), 40 * d))
        sc = Scene(geom, d, 1e-3, window=(-15 * d, 15 * d, 0.0, 25 * d), observables=("tracks",))
        a = simulate(sc, 8 + i, st["flow_duration"]).attrs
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
    """Weighted straight line through ``b(z)``.

    Returns the slope, its standard error, and the reduced chi-square of a
    constant ``b`` (how far the rows are from one b; 1 = within errors).
    """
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
        return [_row("DEM (granflow study --dem)", "-", f"skipped: {g['skipped']}", "n/a")]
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


