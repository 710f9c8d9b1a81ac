"""The study's opt-in DEM section (``granflow study --dem``): the paper's claims against DEM.

:func:`run_dem` simulates, with the ``dem`` backend (LAMMPS) and nothing about
the flow imposed, a silo at least 40 d wide and tall enough for the plug
region, a 60 degree hopper of the same width and orifice, and silos of
several orifice widths; it measures what the paper's claims are about (b(z)
near the orifice, b from ``<x^2>_v``, particle diffusion in the plug, the
flow rate against angle and orifice, joint fits of a constant b and of the
nonlinear model with Phi measured from local b) and checks that the discharge
was steady: each run's drift, when its flux history reached the recorded level
(:func:`steady_after`), and in the silo the grains crossing every height per
second against those leaving (:func:`row_number_flux`; the grain flux is
conserved at every height, while ``integral v dx`` at the bulk packing is not
where the packing dilates near the orifice, PHYSICS.md). The numbers go to
``res.dem``; the verdicts and the markdown are
:mod:`granflow.workflows.study.dem_report`.
:func:`_dem_rows` gives the summary table's rows; :func:`dem_b_trend` the
weighted line through b(z).

Cost: LAMMPS takes about 1e-7 s per particle-step on one free core (PHYSICS.md's
56-91 ns measured; about 2e-7 s of CPU with five jobs on two cores); the
``full`` settings are about 2,700 + 2,200 + 4 x 1,300 disks for 1.3, 0.8 and
0.6 s of simulated time (plus about 8 tau of settling each) at dt = 2e-4 tau,
run on ``res.config.workers`` processes. The steady state is reached within
about 0.1 s of the opening because the pile starts as deposited grain by grain
(the re-inserted grains' packing), not from a settled lattice.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import xarray as xr

from granflow.core.progress import Progress
from granflow.exceptions import GranflowError, GranflowWarning
from granflow.workflows.study.config import StudyResult
from granflow.workflows.study.dem_report import claims, dem_b_trend

__all__ = ["DEM_SETTINGS", "dem_b_trend", "row_number_flux", "run_dem", "steady_after"]

_BASE: dict[str, Any] = {
    # the silo (and the hopper): width, orifice, height; window top (all in d)
    "L": 40.0, "W": 8.0, "H": 70.0, "top": 56.0,
    # recorded and warm-up time of the silo and of the hopper (s)
    "duration": 1.0, "warmup": 0.3, "hopper_duration": 0.5, "angles": (60.0,),
    # the flow-rate series: orifice widths, container (width, height) and
    # window top (d), recorded and warm-up time (s)
    "widths": (6.0, 8.0, 10.0, 12.0), "series": (40.0, 40.0), "series_top": 20.0,
    "flow_duration": 0.4, "flow_warmup": 0.2,
    # rows "near the orifice" for b(z) (d), the plug window for diffusion (d),
    # time blocks for the noise of the flux, and for the noise of the joint fits'
    # misfits (each block refits both models: the nonlinear fit is the costly part)
    "near": (2.0, 20.0), "plug": (36.0, 56.0), "blocks": 8, "fit_blocks": 4,
    # the time step (tau): the contact law of PHYSICS.md (k_n = 2e5 m g/d) with
    # dt = 2e-4 tau, 1/22 of the shortest contact time (0.0045 tau; the backend
    # allows up to 1/10; Silbert et al. 2001 used 1e-4)
    "dt": 2e-4,
}

#: Relative tolerance of the model solves in the fits to the DEM field.
FIT_TOL = 1e-2

#: Settings of the DEM section by study configuration name (see ``_BASE``'s comments).
DEM_SETTINGS: dict[str, dict[str, Any]] = {
    "full": dict(_BASE),
    "quick": {**_BASE, "H": 60.0, "top": 46.0, "duration": 0.4, "warmup": 0.2,
              "hopper_duration": 0.2, "flow_duration": 0.2, "flow_warmup": 0.15,
              "widths": (6.0, 8.0, 10.0), "series": (30.0, 28.0), "series_top": 14.0,
              "plug": (30.0, 46.0), "blocks": 6, "fit_blocks": 3},
    "tiny": {**_BASE, "L": 16.0, "W": 6.0, "H": 26.0, "top": 16.0, "duration": 0.06,
             "warmup": 0.04, "hopper_duration": 0.03, "widths": (6.0, 8.0),
             "series": (16.0, 18.0), "series_top": 6.0, "flow_duration": 0.03,
             "flow_warmup": 0.03, "near": (1.0, 12.0), "plug": (8.0, 16.0), "blocks": 3,
             "fit_blocks": 3},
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
    imports the backend). Every number is measured. ``say(message)`` receives
    one line per simulation; ``stage(label, total, unit, done)``, when given,
    is a context manager yielding the :class:`~granflow.core.progress.Progress`
    that the runs advance by their simulated time.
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
    tasks = _tasks(st, seed)
    total = sum(t["warmup"] + t["duration"] for t in tasks)
    t0 = time.perf_counter()
    with (stage or _silent)("DEM", total, "s simulated", f"{len(tasks)} runs") as bar:
        out = _run(tasks, int(getattr(res.config, "workers", 1)), say, bar)
    if "error" in out["silo"]:
        res.dem = {"skipped": f"the DEM silo run failed: {out['silo']['error']}"}
        say(f"DEM section skipped: {res.dem['skipped']}")
        return
    g: dict[str, Any] = {"settings": dict(st), "wall_s": time.perf_counter() - t0,
                         "warnings": [w for o in out.values() for w in o["warnings"]]}
    _analyse(res, st, out, g)
    res.dem = g


@contextlib.contextmanager
def _silent(label: str, total: float, unit: str = "", done: str = "") -> Iterator[Progress]:
    yield Progress(label, total, unit=unit, enabled=False)


def _tasks(st: dict[str, Any], seed: int) -> list[dict[str, Any]]:
    """The simulations: the silo, the hoppers, the flow-rate series (scenes in m)."""
    from granflow.core.geometry import Hopper, Silo
    from granflow.core.presets import CHOI2005
    from granflow.core.scene import Scene

    d = CHOI2005["grain_diameter"]
    L, W, H, top = st["L"] * d, st["W"] * d, st["H"] * d, st["top"] * d
    win = (-0.5 * L, 0.5 * L, 0.0, top)
    seeds = [int(s) % 2**31 for s in np.random.SeedSequence([int(seed), 11]).generate_state(16)]
    tasks = [{"key": "silo", "scene": Scene(Silo(L, W, H), d, 1e-3, window=win,
                                            observables=("tracks",)),
              "duration": st["duration"], "warmup": st["warmup"], "tracks": True}]
    for th in st["angles"]:
        tasks.append({"key": f"hopper{th:g}", "angle": th,
                      "scene": Scene(Hopper(L, W, float(th), H), d, 1e-3, window=win,
                                     observables=("tracks",)),
                      "duration": st["hopper_duration"], "warmup": st["warmup"],
                      "tracks": False})
    Ls, Hs = st["series"][0] * d, st["series"][1] * d
    for w in st["widths"]:
        tasks.append({"key": f"W{w:g}", "width": w * d,
                      "scene": Scene(Silo(Ls, w * d, Hs), d, 1e-3,
                                     window=(-0.5 * Ls, 0.5 * Ls, 0.0, st["series_top"] * d),
                                     observables=("tracks",)),
                      "duration": st["flow_duration"], "warmup": st["flow_warmup"],
                      "tracks": False})
    for k, t in enumerate(tasks):
        t["seed"] = seeds[k]
        t["params"] = {"dt": st["dt"]}
    return tasks


def _simulate(task: dict[str, Any]) -> dict[str, Any]:
    """One DEM run (a pool worker's call): tracks or only the attributes, and its warnings."""
    from granflow.plugin.solve import solve

    t0 = time.perf_counter()
    c0 = time.process_time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GranflowWarning)
        try:
            ds = solve(task["scene"], model="dem", seed=task["seed"], warmup=task["warmup"],
                       duration=task["duration"], **task["params"])
        except GranflowError as exc:
            # one failed run (a clog filling the container, LAMMPS lost atoms) is a
            # missing value in the section, stated, not the end of the study
            return {"key": task["key"], "tracks": None, "attrs": _FAILED, "error": str(exc),
                    "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                    "warnings": [f"{task['key']} failed: {exc}"]}
    return {"key": task["key"], "tracks": ds if task["tracks"] else None,
            "attrs": dict(ds.attrs), "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0,
            "warnings": [f"{task['key']}: {w.message}" for w in caught]}


#: The attributes of a run that failed: no flow measured.
_FAILED: dict[str, Any] = {"dem_grains": 0, "dem_flow_rate": math.nan,
                           "dem_flow_rate_err": math.nan, "dem_clogged": 1,
                           "dem_flux_drift": math.nan, "dem_flux_drift_err": math.nan,
                           "dem_steady": 0}


def _run(tasks: list[dict[str, Any]], workers: int, say: Callable[[str], None],
         bar: Progress) -> dict[str, dict[str, Any]]:
    """Run the simulations in order (largest first) on ``workers`` processes (Ctrl-C stops all).

    Workers see a stderr that is not a terminal: the backend's own progress
    line stays off, the study's stage line is the only live one.
    """
    out: dict[str, dict[str, Any]] = {}
    by_key = {t["key"]: t for t in tasks}

    def done(r: dict[str, Any]) -> None:
        t, a = by_key[r["key"]], r["attrs"]
        out[r["key"]] = r
        say(f"dem {r['key']}: {a['dem_grains']} disks, Q = {a['dem_flow_rate']:.4g} +- "
            f"{a['dem_flow_rate_err']:.2g} m2/s, {t['warmup']:g} + {t['duration']:g} s "
            f"simulated in {r['wall_s']:.0f} s wall ({r['cpu_s']:.0f} s CPU)")
        bar.advance(t["warmup"] + t["duration"])

    from granflow.workflows.study.running import _NoTerminal, _quiet_worker

    if workers <= 1 or len(tasks) == 1:
        for t in tasks:
            real = sys.stderr
            sys.stderr = _NoTerminal(real)
            try:
                r = _simulate(t)
            finally:
                sys.stderr = real
            done(r)
        return out
    import multiprocessing as mp

    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    pool = mp.get_context(method).Pool(processes=min(workers, len(tasks)),
                                       initializer=_quiet_worker)
    try:
        for r in pool.imap_unordered(_simulate, tasks):
            done(r)
        pool.close()
    except BaseException:
        pool.terminate()  # Ctrl-C or an error: stop every running simulation at once
        raise
    finally:
        pool.join()
    return out


def _block_edges(frames: int, n: int) -> np.ndarray:
    """Frame indices bounding ``n`` consecutive time blocks (sharing their edge frames)."""
    return np.linspace(0, frames - 1, n + 1).round().astype(int)


def _blocks(tracks: xr.Dataset, n: int, cell: float) -> list[xr.Dataset]:
    """Fields of ``n`` consecutive time blocks of the record (sharing their edge frames)."""
    from granflow.analysis import tracks as gt

    edges = _block_edges(tracks.sizes["time"], n)
    return [gt.to_field(tracks.isel(time=slice(a, b + 1)), cell=cell)
            for a, b in zip(edges[:-1], edges[1:], strict=True)]


def row_number_flux(field: xr.Dataset, intervals: int, cell: float) -> np.ndarray:
    """Grains per second crossing each row of a tracks field, downward (s-1).

    ``sum over x of count v / (intervals cell)``: every frame-to-frame step of
    a grain in the row moves it ``v dt`` down, so the row's summed steps over
    its height, per recorded time ``intervals dt``, are the number of grains
    crossing a level in the row per unit time. Unlike ``integral v dx`` it
    needs no packing fraction, so in a steady discharge it equals the
    number of grains leaving through the orifice per second at every height,
    also where the packing dilates near the orifice. (Rows at the window's
    edges lose the steps that cross the edge.)
    """
    flow = (field["count"] * field["v"].fillna(0.0)).sum("x").values
    return np.asarray(flow, dtype=float) / (int(intervals) * cell)


def _analyse(res: StudyResult, st: dict[str, Any], out: dict[str, dict[str, Any]],
             g: dict[str, Any]) -> None:
    """Measure the silo, hoppers and series; numbers into ``g`` (SI unless named ``_d``)."""
    from granflow.analysis import metrics
    from granflow.analysis import tracks as gt
    from granflow.analysis.fitting import fit_b
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    cell = 1.6 * d
    silo = out["silo"]
    tracks, a = silo["tracks"], silo["attrs"]
    Q, Q_err = float(a["dem_flow_rate"]), float(a["dem_flow_rate_err"])
    # the models are fitted to the DEM's field, whose noise is several per cent:
    # they are solved to 1 % (tol), not the scene default 0.1 %
    scene = _tasks(st, 0)[0]["scene"].replace(flow_rate=Q, tol=FIT_TOL)
    fld = gt.to_field(tracks, cell=cell)
    fld.attrs.update(scene.to_attrs())
    z = fld["z"].values
    near = [float(v) for v in z[(z >= st["near"][0] * d) & (z <= st["near"][1] * d)]]
    every = [float(v) for v in z[(z >= st["near"][0] * d) & (z <= st["top"] * d - cell)]][::2]
    g.update({"silo_attrs": a, "field": fld, "Q": Q, "Q_err": Q_err, "d": d,
              "L": st["L"] * d, "W_silo": st["W"] * d, "v_star": Q / (st["L"] * d),
              "rows": np.array(near), "all_rows": np.array(every), "flux_used": "rows"})
    kin = fit_b(fld, near, model="kinematic", flow_rate="rows")
    g["b"], g["b_err"] = kin["b"].values, kin["b_stderr"].values
    res.results["dem_silo_fit_b"] = kin
    res.datasets["dem_silo_tracks"] = tracks
    res.datasets["dem_silo_field"] = fld
    # the steady state at every height: the grains crossing each row per second, in
    # each time block, against the grains leaving through the orifice per second
    blocks = _blocks(tracks, st["blocks"], cell)
    for b in blocks:
        b.attrs.update(scene.to_attrs())
    edges = _block_edges(tracks.sizes["time"], st["blocks"])
    check = (z >= st["near"][0] * d) & (z <= st["top"] * d - cell)
    jz = np.array([row_number_flux(b, int(e1 - e0), cell)
                   for b, e0, e1 in zip(blocks, edges[:-1], edges[1:], strict=True)])
    J, J_err = float(a["dem_number_flux"]), float(a["dem_number_flux_err"])
    g["flux_kind"] = "number"
    g["flux_z"] = z[check]
    g["flux_mean"] = row_number_flux(fld, tracks.sizes["time"] - 1, cell)[check]
    g["flux_err"] = jz[:, check].std(axis=0, ddof=1) / math.sqrt(jz.shape[0])
    g["flux_ref"], g["flux_ref_err"] = J, J_err
    g["n_blocks"] = len(blocks)
    rel = g["flux_mean"] / J
    far = rel[g["flux_z"] >= 10 * d]
    g["flux_near"] = float(rel[0]) if rel.size else math.nan
    g["flux_far"] = (float(far.min()), float(far.max())) if far.size else (math.nan,) * 2
    # integral v dx at the bulk packing, for comparison: it differs from Q where the
    # packing is not the bulk's (dilated near the orifice)
    vdx = metrics.flux(fld).values[check] / Q
    g["vdx_range"] = (float(np.nanmin(vdx)), float(np.nanmax(vdx))) if vdx.size else (
        math.nan,) * 2
    # how well the record resolves the 1.6 d cells: the block standard error of v in
    # the cells of the row at the paper's z2, relative to the row's peak
    z2 = CHOI2005["z2"]
    vz2 = np.array([b["v"].sel(z=z2, method="nearest").values for b in blocks])
    peak = float(np.nanmax(fld["v"].sel(z=z2, method="nearest").values))
    g["cell_rel_err_z2"] = float(np.nanmedian(vz2.std(axis=0, ddof=1))
                                 / math.sqrt(len(blocks)) / peak)
    # the plug: v at the walls' cells over v at the centre, at the plug window's bottom
    row = fld["v"].sel(z=st["plug"][0] * d, method="nearest").values
    g["plug_ratio"] = float(0.5 * (row[0] + row[-1]) / np.nanmax(row))
    _variance_and_diffusion(g, fld, tracks, st, d)
    fit_blocks = (blocks if st["fit_blocks"] == st["blocks"]
                  else _blocks(tracks, st["fit_blocks"], cell))
    for b in fit_blocks:
        b.attrs.update(scene.to_attrs())
    _joint_fits(res, g, fld, fit_blocks, every)
    _flow_rates(res, st, out, g, d)


def _variance_and_diffusion(g: dict[str, Any], fld: xr.Dataset, tracks: xr.Dataset,
                            st: dict[str, Any], d: float) -> None:
    from granflow.analysis import metrics
    from granflow.analysis import tracks as gt
    from granflow.workflows.study.analysis import _local_b_cells

    try:
        bv = metrics.b_from_variance(fld, 12 * d)
        g["b_var"], g["b_var_err"] = float(bv["b"]), float(bv["b_stderr"])
    except GranflowError as exc:
        g["b_var"] = g["b_var_err"] = math.nan
        g["b_var_error"] = str(exc)
    rows, b, be = g["rows"], g["b"], g["b_err"]
    sel = (rows <= 12 * d) & np.isfinite(b) & (be > 0)
    w = 1.0 / be[sel] ** 2
    g["b_near"] = float(np.sum(w * b[sel]) / np.sum(w)) if sel.any() else math.nan
    g["b_near_err"] = float(1.0 / math.sqrt(np.sum(w))) if sel.any() else math.nan
    g["local_b_cells"] = _local_b_cells(fld)
    half = 0.5 * st["L"] * d - 5.0 * d
    window = (-half, half, st["plug"][0] * d, st["plug"][1] * d)
    g["plug_window"] = window
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GranflowWarning)
        try:
            diff = gt.diffusion(tracks, window=window)
            pe = gt.peclet(diff, b=g["b_near"])
            g["peclet"] = {k: float(pe[k]) for k in ("Pe_x", "Pe_x_err", "w_x", "w_x_err",
                                                      "diffusive_x")}
            g["peclet"]["bound"] = str(pe["Pe_x"].attrs.get("bound", ""))
        except GranflowError as exc:
            g["peclet_error"] = str(exc)
    g["peclet_warnings"] = [str(w.message) for w in caught]


def _joint_fits(res: StudyResult, g: dict[str, Any], fld: xr.Dataset,
                blocks: list[xr.Dataset], every: list[float]) -> None:
    """One constant b against the nonlinear model with Phi from local b, on all rows."""
    from granflow.analysis import metrics
    from granflow.analysis.fitting import fit_b
    from granflow.core import closures

    try:
        table = metrics.phi_estimate(fld, bins=5)
        phi = closures.table(table)
    except GranflowError as exc:
        g["phi_table"] = None
        g["phi_error"] = str(exc)
        return
    res.results["dem_silo_local_b"] = table
    g["phi_table"] = table

    def one(f: xr.Dataset, model: str, **kw: Any) -> tuple[float, float]:
        # a fit that fails (a solver tolerance, no flow in a block) is a missing value
        try:
            r = fit_b(f, every, model=model, joint=True, flow_rate="rows", **kw)
        except GranflowError as exc:
            g.setdefault("fit_errors", []).append(f"{model}: {exc}")
            return math.nan, math.nan
        return float(r["b"]), float(r["rmse"])

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GranflowWarning)
        fits = [(*one(f, "kinematic"), *one(f, "nonlinear", phi=phi)) for f in (fld, *blocks)]
    g["b_const"], g["rmse_const"], g["b_star"], g["rmse_nonlinear"] = fits[0]
    g["rmse_diff_blocks"] = np.array([c - n for _, c, _, n in fits[1:]])


def _flow_rates(res: StudyResult, st: dict[str, Any], out: dict[str, dict[str, Any]],
                g: dict[str, Any], d: float) -> None:
    from granflow.analysis import metrics

    ws = [w for w in st["widths"]]
    attrs = [out[f"W{w:g}"]["attrs"] for w in ws]
    Wa = np.array(ws) * d
    Qa = np.array([float(x["dem_flow_rate"]) for x in attrs])
    Qe = np.array([float(x["dem_flow_rate_err"]) for x in attrs])
    ok = np.array([bool(x["dem_flow_rate"] > 0 and not x["dem_clogged"]) for x in attrs])
    g["failed"] = {k: o["error"] for k, o in out.items() if "error" in o}
    res.results["dem_flow_rate_vs_width"] = xr.Dataset(
        {"Q": ("W", Qa, {"units": "m2 s-1", "long_name": "DEM bulk flux (grain area flux / phi)"}),
         "Q_err": ("W", Qe, {"units": "m2 s-1", "long_name": "block-average standard error"}),
         "flowing": ("W", ok.astype(np.int8), {"units": "1", "long_name": "1 unless clogged"})},
        coords={"W": ("W", Wa, {"units": "m", "long_name": "orifice width"})},
        attrs={"Conventions": "CF-1.10", "granflow_result": "dem_flow_rate_vs_width"})
    g.update({"W": Wa, "Q_W": Qa, "Q_W_err": Qe, "flowing": ok,
              "series_L": st["series"][0] * d})
    bev = bev_k1 = None
    sigma = np.where(Qe[ok] > 0, Qe[ok], Qa[ok])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GranflowWarning)
        for k, need in ((None, 4), (1.0, 2)):
            if ok.sum() < need:
                continue
            try:
                fit = metrics.beverloo_fit(Qa[ok], Wa[ok], d, k=k, Q_err=sigma)
            except GranflowError as exc:
                g["beverloo_error"] = str(exc)
                continue
            if k is None:
                bev = fit
                res.results["dem_beverloo_fit"] = fit
            else:
                bev_k1 = fit
                res.results["dem_beverloo_fit_k1"] = fit
    g["beverloo"], g["beverloo_k1"] = bev, bev_k1
    # flow rate against the hopper angle; angle 0: the flat silo of the same width
    angles = np.r_[0.0, np.array(st["angles"], dtype=float)]
    src = [g["silo_attrs"], *(out[f"hopper{th:g}"]["attrs"] for th in st["angles"])]
    Qang = np.array([float(x["dem_flow_rate"]) for x in src])
    Qang_err = np.array([float(x["dem_flow_rate_err"]) for x in src])
    res.results["dem_flow_rate_vs_angle"] = xr.Dataset(
        {"Q": ("angle", Qang, {"units": "m2 s-1", "long_name": "DEM bulk flux"}),
         "Q_err": ("angle", Qang_err, {"units": "m2 s-1", "long_name": "standard error"})},
        coords={"angle": ("angle", angles, {"units": "degree",
                                            "long_name": "hopper angle (0: flat silo)"})},
        attrs={"Conventions": "CF-1.10", "granflow_result": "dem_flow_rate_vs_angle"})
    g.update({"angles": angles, "Q_angle": Qang, "Q_angle_err": Qang_err,
              "steady": {k: (float(o["attrs"]["dem_flux_drift"]),
                             float(o["attrs"]["dem_flux_drift_err"]),
                             int(o["attrs"]["dem_steady"]), int(o["attrs"]["dem_clogged"]))
                         for k, o in out.items()},
              "steady_after": {k: steady_after(o["attrs"], _by_key(st, k)[0])
                               for k, o in out.items()},
              "walls_s": {k: float(o["wall_s"]) for k, o in out.items()},
              "cpu_s": {k: float(o["cpu_s"]) for k, o in out.items()},
              "grains": {k: int(o["attrs"]["dem_grains"]) for k, o in out.items()}})


def _by_key(st: dict[str, Any], key: str) -> tuple[float, float]:
    """Warm-up and recorded time (s) of the run ``key``."""
    if key == "silo":
        return st["warmup"], st["duration"]
    if key.startswith("hopper"):
        return st["warmup"], st["hopper_duration"]
    return st["flow_warmup"], st["flow_duration"]


#: Family-wise false-alarm probability of :func:`steady_after` over a run's bins.
STEADY_ALPHA = 0.05


def steady_after(attrs: dict[str, Any], warmup: float) -> float:
    """When the discharge reached its steady level (s since the orifice opened).

    From the run's flux history (``dem_flux_time``, ``dem_flux_history``: bins
    of one recording block): the end of the last bin whose flux differs from
    the recording's level, 0 when none does. Each bin is set against the mean
    ``m`` and standard deviation ``s`` of the recording's other blocks: its
    pull ``(rate - m) / (s sqrt(1 + 1/n))`` (``n`` blocks in ``m``) against the
    Student quantile for ``n - 1`` degrees of freedom at the Bonferroni level
    :data:`STEADY_ALPHA` ``/ (2 bins)``; leaving the bin out keeps an outlying
    block of the recording from hiding itself. A value beyond ``warmup`` means
    the warm-up was too short. NaN without a history of at least 3 blocks.
    """
    from scipy import stats

    t = np.asarray(attrs.get("dem_flux_time", []), dtype=float)
    r = np.asarray(attrs.get("dem_flux_history", []), dtype=float)
    rec = np.flatnonzero(t > warmup)
    if t.size < 2 or rec.size < 3:
        return math.nan
    thr = float(stats.t.ppf(1.0 - STEADY_ALPHA / (2 * t.size), rec.size - 2))
    off = []
    for i in range(t.size):
        others = r[rec[rec != i]]
        m, sd = float(others.mean()), float(others.std(ddof=1))
        gap = abs(r[i] - m)
        if (gap > thr * sd * math.sqrt(1.0 + 1.0 / others.size)) if sd > 0 else gap > 0:
            off.append(i)
    return float(t[max(off)] + 0.5 * (t[1] - t[0])) if off else 0.0


def _dem_rows(res: StudyResult) -> list[dict[str, str]]:
    """Summary rows of the DEM section: one per claim of the paper, with its verdict."""
    from granflow.workflows.study.summary import _row

    g = res.dem
    if "skipped" in g:
        return [_row("DEM (granflow study --dem)", "-", f"skipped: {g['skipped']}", "n/a")]
    return [_row(f"DEM: {c.claim}", c.paper, f"{c.measured} -> {c.verdict}", "measured",
                 c.test) for c in claims(g)]
