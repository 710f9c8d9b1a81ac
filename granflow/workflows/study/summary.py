"""The study's summary table: the paper's value beside granflow's, with a status per row.

Each row (:func:`_row`) has ``quantity``, ``paper``, ``granflow``, ``status``
(a value of :data:`~granflow.workflows.study.config.STATUS`: imposed, a
pipeline check, or measured) and ``note``; :func:`_summary` builds the rows of
the spot and void study and :func:`_write_summary_csv` writes ``summary.csv``.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import xarray as xr

from granflow.workflows.study.analysis import _f, _local_b_cells
from granflow.workflows.study.config import STATUS, StudyConfig, StudyResult

__all__: list[str] = []


def _fmt(value: float, err: float | None = None, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    text = f"{value:.{digits}f}"
    if err is not None and math.isfinite(err) and err > 0:
        text += f" +- {err:.{digits}f}"
    return text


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
             f"20 x 50 cm, {cfg.frame_rate:g} frames/s, {n_frames} frames ({cfg.duration:g} s) "
             "per run", "input",
             "much shorter records: the spot simulation costs ~40-90 s of CPU per simulated s"),
        _row("orifices", "silo W = 12, 16, 20 mm; hoppers W = 18 mm at 30/45/60 deg; 3 runs each",
             f"silo W = {', '.join(f'{w * 1e3:g}' for w in cfg.flow_orifices)} mm "
             f"(16 mm: {cfg.runs} runs, others {cfg.flow_runs}); hoppers W = 18 mm at "
             f"{'/'.join(f'{a:g}' for a in cfg.angles)} deg, {cfg.runs} run(s)", "input"),
        _row("averaging cells", "1.6d x 1.6d; mean of 3 runs",
             f"1.6d x 1.6d; mean of {cfg.runs} run(s)", "input",
             "profiles at z1, z2 interpolated between the cell rows at 8.8d/10.4d and "
             "28.0d/29.6d"),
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
        text = (f"cells 10-90 %: {np.nanpercentile(lb, 10):.2f}d .. "
                f"{np.nanpercentile(lb, 90):.2f}d; "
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
                     "check",
                     "imposed: Q = sqrt(g) (W - 0.94 d)^1.5 (granflow.scenes.beverloo_flow_rate)"))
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
            "Pe_x -> 320, Pe_z -> 150" if key == "silo_W16"
            else "(void model predicts Pe ~ d/b ~ 1)",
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


def _write_summary_csv(res: StudyResult) -> None:
    """``summary.csv``: the summary table, one row per quantity."""
    path = res.outdir / "summary.csv"
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(res.summary[0]))
        writer.writeheader()
        writer.writerows(res.summary)
    res.paths["summary.csv"] = path
