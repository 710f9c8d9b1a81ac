"""Measuring the DEM silo: its field, b(z), the flux at every height, diffusion, joint fits.

:func:`_analyse` measures the silo run of the DEM section (the numbers into
``res.dem``, SI unless named ``_d``): the kinematic b per row near the orifice,
the grains crossing every height per second against those leaving
(:func:`row_number_flux`, in time blocks), b from ``<x^2>_v``, particle
diffusion in the plug (:func:`_variance_and_diffusion`), and the joint fits of
a constant b and of the nonlinear model with Phi from local b
(:func:`_joint_fits`); then the flow rates of the other runs
(:func:`granflow.workflows.study._dem_rates._flow_rates`).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import xarray as xr

from granflow.exceptions import GranflowError, GranflowWarning
from granflow.workflows.study._dem_rates import _flow_rates
from granflow.workflows.study._dem_settings import FIT_TOL, _tasks
from granflow.workflows.study.config import StudyResult

__all__ = ["row_number_flux"]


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
