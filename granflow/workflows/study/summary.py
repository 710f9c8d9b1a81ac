"""The study's summary table and its pipeline checks, computed from this run's numbers.

Each row (:func:`_row`) has ``quantity``, ``paper``, ``granflow``, ``status``
(a value of :data:`~granflow.workflows.study.config.STATUS`: imposed, a
pipeline check, or measured), ``criterion``, ``verdict`` and ``note``. A
check row's verdict is ``PASS`` when every
:class:`~granflow.workflows.study.verdicts.Check` behind it passes;
:func:`_checks` builds those checks (stored in :attr:`StudyResult.checks`),
:func:`_summary` the rows of the spot and void study, and
:func:`_write_summary_csv` writes ``summary.csv``.

The checks and their criteria (``k = 3`` standard errors everywhere):

* ``b`` fitted at ``z1``, ``z2`` and from the slope of ``<x^2>_v`` in the silo
  against what the spot model gives
  (:func:`~granflow.workflows.study.spot_field.spot_b_expected`): the block
  moves' field (:func:`~granflow.workflows.study.spot_field.block_b`; a spot
  diffuses freely only above the wall buffer, and moves every grain within
  ``r_s``, which adds a disk's ``r_s^2 / 4``) plus the measured shift of the
  default relaxation
  (:data:`~granflow.workflows.study.spot_field.SPOT_RELAX_SHIFT`, its standard
  error times ``k`` as the band);
* each measured Q against the imposed Q, with a 3 % band: the spot clock holds
  the discharge to Q (the flux above the orifice), and the rows' flux
  ``integral v dx`` differs from it by their packing fraction and, before the
  plug has fallen 15 d, by the compaction of the column above (measured below);
* the Beverloo fit with ``k`` free against the imposed ``k = 0.94``, ``n = 1.5``;
* the hopper gain ``Q(theta) / Q(silo, 18 mm)`` against ``1 + 0.33 min(theta, 60)/60``;
* the spot ``Pe_x = d / b_p`` against ``d / (c w b)`` with the spot backend's
  calibration ``c = b_p / (w b) = 0.70 +- 0.03`` (its docstring) as the band.
"""

from __future__ import annotations

import csv
import math
from typing import Any

import numpy as np
import xarray as xr

from granflow.workflows.study.analysis import _f, _local_b_cells
from granflow.workflows.study.config import STATUS, StudyConfig, StudyResult
from granflow.workflows.study.spot_field import spot_b_expected
from granflow.workflows.study.verdicts import Check, check_value, fmt_pm, fmt_sig

__all__: list[str] = []

#: The paper's best-fit b (in d) at z1 and z2 (captions of its figures 2-5; the text
#: adds that in the hoppers b "increases from 2.1d to 2.8d for z1, and from 2.6d to
#: 4.5d for z2 as the angle is increased").
PAPER_B: dict[str, tuple[str, str]] = {
    "silo_W16": ("1.3d", "2.3d"),
    "hopper30": ("2.1d", "2.6d"),
    "hopper45": ("2.1d", "2.6d"),
    "hopper60": ("2.6d (text: up to 2.8d)", "3.2d (text: up to 4.5d)"),
}
#: The spot backend's calibration b_p / (w b) and its standard error (its docstring:
#: 0.702, per-run standard deviation 0.101 over 12 runs).
SPOT_BP_RATIO = (0.70, 0.03)
#: Relative band of the flow-rate checks, and its reason. The spot clock holds the
#: discharge (the grain flux of the 20 d above the orifice) to Q at any record length;
#: the rows' bulk flux integral v dx differs from it by the rows' packing fraction
#: against the plug's that sets the grain rate, and by the compaction of the column
#: above the converging flow until the plug has fallen about 15 d. Measured (W = 12 mm,
#: 0.3 s warm-up + 0.6 s, seed 5): 0.98-1.02 of Q over the rows 4-47 d; the paper's
#: silo (W = 16 mm, 0.1 s + 0.7 s, seed 2005): 0.97-1.01 below 50 d, rising to 1.18 at
#: 116-167 d (the compacting plug: read the main silo's Q below it).
Q_BAND = (0.03, "the clock holds the discharge to Q; the rows' integral v dx differs by "
                "their packing fraction and, before 15 d of plug fall, the compaction above "
                "(measured 0.97-1.02 below 50 d)")

def _window_cm(geometry: dict[str, Any]) -> str:
    """The height of a geometry's recorded window (cm, from its field's scene)."""
    top = float(np.ravel(geometry["ens"].attrs["scene_window"])[3])
    return f"{100.0 * top:.3g}"


def _row(quantity: str, paper: str, granflow: str, status: str, note: str = "",
         checks: list[Check] | None = None) -> dict[str, str]:
    crit = verdict = ""
    if checks:
        crit = "; ".join(dict.fromkeys(c.criterion for c in checks))
        failed = sum(not c.passed for c in checks)
        verdict = "PASS" if failed == 0 else (
            "FAIL" if len(checks) == 1 else f"FAIL ({failed} of {len(checks)})")
    return {"quantity": quantity, "paper": paper, "granflow": granflow,
            "status": STATUS[status], "criterion": crit, "verdict": verdict, "note": note}


def _checks(res: StudyResult, cfg: StudyConfig, bev_free: xr.Dataset | None,
            Q18: float) -> dict[str, list[Check]]:
    """Every pipeline check of the synthetic experiment, by summary row."""
    from granflow.core.presets import BEVERLOO_K, CHOI2005

    d = CHOI2005["grain_diameter"]
    G = res.geometries
    i = res.inputs
    b_in, rs = i["spot_b_d"], i["spot_r_s_d"]
    silo = G["silo_W16"]
    out: dict[str, list[Check]] = {}
    W_d = CHOI2005["silo_orifice"] / d
    reason = ("from the block moves' field to it plus the default relaxation's shift "
              "after 0.8 s of flow, and 3 of that shift's standard errors")
    out["b_fit"] = []
    for zname, z in (("z1", CHOI2005["z1"]), ("z2", CHOI2005["z2"])):
        target, band = spot_b_expected(zname, b_in, rs, W_d, z / d)
        out["b_fit"].append(check_value(
            f"silo b at {zname}", silo[f"b_{zname}"] / d, silo[f"b_{zname}_err"] / d, target,
            band=band, reason=reason, unit="d"))
    target, band = spot_b_expected("var", b_in, rs, W_d)
    out["b_var"] = [check_value("silo b from <x^2>_v", silo["b_var"] / d,
                                silo["b_var_err"] / d, target, band=band, reason=reason,
                                unit="d")]
    W = res.results["flow_rate_vs_width"]
    qerr = W["Q_err"].values if "Q_err" in W else np.full(W.sizes["W"], math.nan)
    q_checks = []
    for w, q, qi, e in zip(W["W"].values, W["Q"].values, W["Q_input"].values, qerr,
                           strict=True):
        q_checks.append(check_value(f"Q/Q_imposed, silo W = {w * 1e3:g} mm", q / qi, e / qi,
                                    1.0, band=Q_BAND[0], reason=Q_BAND[1]))
    for a in cfg.angles:
        g = G[f"hopper{a:g}"]
        q_checks.append(check_value(f"Q/Q_imposed, hopper {a:g} deg", g["Q"] / g["Q_input"],
                                    g["Q_err"] / g["Q_input"], 1.0, band=Q_BAND[0],
                                    reason=Q_BAND[1]))
    out["Q"] = q_checks
    if bev_free is not None:
        out["beverloo"] = [
            check_value("Beverloo k (k free)", _f(bev_free, "k"), _f(bev_free, "k_stderr"),
                        BEVERLOO_K),
            check_value("Beverloo n (k free)", _f(bev_free, "n"), _f(bev_free, "n_stderr"),
                        i["beverloo_n"]),
        ]
    A = res.results["flow_rate_vs_angle"]
    gains = []
    for a, q in zip(A["angle"].values[1:], A["Q"].values[1:], strict=True):
        g = G[f"hopper{a:g}"]
        gains.append(check_value(
            f"Q(hopper {a:g} deg) / Q(silo, 18 mm; its error not propagated)", q / Q18,
            g["Q_err"] / Q18,
            1.0 + i["hopper_gain_60"] * min(float(a), 60.0) / 60.0,
            band=Q_BAND[0] * (q / Q18), reason=Q_BAND[1]))
    out["gain"] = gains
    pe = silo.get("peclet")
    if pe is not None:
        c, c_err = SPOT_BP_RATIO
        target = 1.0 / (c * i["spot_w"] * b_in)
        out["peclet"] = [check_value(
            "spot Pe_x", _f(pe, "Pe_x"), _f(pe, "Pe_x_err"), target,
            band=target * c_err / c,
            reason=f"the spot backend's calibration b_p/(w b) = {c:g} +- {c_err:g}")]
    return out


def _summary(res: StudyResult, cfg: StudyConfig, bev_free: xr.Dataset | None,
             bev_k1: xr.Dataset, Q18: float) -> list[dict[str, str]]:
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    G = res.geometries
    silo = G["silo_W16"]
    checks = _checks(res, cfg, bev_free, Q18)
    res.checks = [c for group in checks.values() for c in group]
    n_frames = int(round(cfg.duration * cfg.frame_rate))
    rows = [
        _row("grain", "glass beads d = 3.0 +- 0.1 mm",
             "d = 3.0 mm nominal (2-D disks, diameters 0.8-1.2 d)", "input"),
        _row("silo", "L = 67d, H = 300d, D = 8.3d", "L = 66.7d, H = 300d, D = 8.3d", "input",
             "the simulation is 2-D; D only enters the scene attributes"),
        _row("window", "20 x 50 cm, 125 frames/s, 2048 frames (16.4 s)",
             f"20 x {_window_cm(silo)} cm (spot silo), {cfg.frame_rate:g} frames/s, "
             f"{n_frames} frames "
             f"({cfg.duration:g} s) per run", "input",
             "much shorter records; the hopper and flow-rate scenes record only the rows the "
             "study reads (see the configuration)"),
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
    for key, (p1, p2) in PAPER_B.items():
        if key not in G:
            continue
        g = G[key]
        label = "silo W=16mm" if key == "silo_W16" else f"hopper {g['angle']:g} deg"
        measured = (f"{fmt_pm(g['b_z1'] / d, g['b_z1_err'] / d, 'd')} at z1, "
                    f"{fmt_pm(g['b_z2'] / d, g['b_z2_err'] / d, 'd')} at z2")
        if key == "silo_W16":
            rows.append(_row(f"best-fit b, {label}", f"{p1} at z1, {p2} at z2", measured,
                             "check", "the spot model's b is an input; expected: from its block "
                             "moves' field to it plus the relaxation's shift after 0.8 s",
                             checks["b_fit"]))
        else:
            rows.append(_row(f"best-fit b, {label}", f"{p1} at z1, {p2} at z2", measured,
                             "measured", "spot b imposed; the funnel walls shape the fit"))
    rows.append(_row("b from the slope of <x^2>_v near the orifice (z <= 30d), silo",
                     "about 1.9d (silo), nearly independent of angle",
                     fmt_pm(silo["b_var"] / d, silo["b_var_err"] / d, "d"), "check",
                     "spot b is an input; expected: from b to b plus the relaxation's shift "
                     "after 0.8 s", checks["b_var"]))
    hop = [f"hopper{a:g}" for a in cfg.angles if f"hopper{a:g}" in G]
    if hop:
        rows.append(_row("b from the slope of <x^2>_v, hoppers", "nearly independent of angle",
                         ", ".join(f"{G[k]['angle']:g} deg "
                                   f"{fmt_pm(G[k]['b_var'] / d, G[k]['b_var_err'] / d, 'd')}"
                                   for k in hop), "measured"))
    rows.append(_local_b_row(res, silo, d))
    W = res.results["flow_rate_vs_width"]
    ratio = W["Q"].values / W["Q_input"].values
    bev_text = ""
    if bev_free is not None:
        bev_text = (f"k fitted: k = {fmt_pm(_f(bev_free, 'k'), _f(bev_free, 'k_stderr'))}, "
                    f"n = {fmt_pm(_f(bev_free, 'n'), _f(bev_free, 'n_stderr'))}; ")
    rows.append(_row("flow rate vs orifice (silo)",
                     "Q ~ (W/d - k)^1.48 with k = 1; k = 0.94 gives 1.5",
                     bev_text + f"k = 1: n = {fmt_pm(_f(bev_k1, 'n'), _f(bev_k1, 'n_stderr'))}; "
                     f"measured/imposed Q = {ratio.min():.3f} .. {ratio.max():.3f}",
                     "check",
                     "imposed: Q = sqrt(g) (W - 0.94 d)^1.5 (granflow.scenes.beverloo_flow_rate)",
                     checks.get("beverloo", []) + checks["Q"]))
    A = res.results["flow_rate_vs_angle"]
    rel = A["Q"].values / Q18 - 1.0
    rows.append(_row("flow rate vs angle (W = 18 mm, silo from the Beverloo fit)",
                     "rises with theta; 60 deg about 33% above the flat silo",
                     ", ".join(f"{a:g} deg {100 * r:+.0f}%" for a, r in
                               zip(A["angle"].values[1:], rel[1:], strict=True)),
                     "check", "imposed: +33% x min(theta, 60)/60", checks["gain"]))
    rows += _diffusion_rows(res, checks.get("peclet", []), d)
    return rows


def _local_b_row(res: StudyResult, silo: dict[str, Any], d: float) -> dict[str, str]:
    from granflow.workflows.study.verdicts import shape

    tab = silo["local_b"]
    if tab is not None:
        bl = tab["b_local"].values / d
        be = tab["phi_stderr"].values * tab.attrs["b_star"] / d
        lb = _local_b_cells(silo["ens"]) / d
        word, crit = shape(tab["s"].values, bl, be)
        text = (f"cells 10-90 %: {np.nanpercentile(lb, 10):.2f}d .. "
                f"{np.nanpercentile(lb, 90):.2f}d; bin means {np.nanmin(bl):.2f}d .. "
                f"{np.nanmax(bl):.2f}d: against v/v* it {word} ({crit})")
    else:
        text = "n/a (no cell passed the threshold)"
    return _row("local b = u / (dv/dx), cells with dv/dx > 5% of v*/d (silo)",
                "scattered d .. 3d; peaks near 3.4d, falls at high v/v*", text, "measured",
                "the spot model's b is one constant")


def _diffusion_rows(res: StudyResult, pe_checks: list[Check], d: float) -> list[dict[str, str]]:
    G = res.geometries
    rows = []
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
            f"over fallen {fmt_sig(fallen[0])}d .. {fmt_sig(fallen[-1])}d; crossover x "
            f"{fmt_sig(float(diff['crossover_x']))}d, z {fmt_sig(float(diff['crossover_z']))}d",
            "measured"))
        if pe is None:
            continue
        pe_text = (f"Pe_x = {fmt_pm(_f(pe, 'Pe_x'), _f(pe, 'Pe_x_err'))}, "
                   f"Pe_z = {fmt_pm(_f(pe, 'Pe_z'), _f(pe, 'Pe_z_err'))}")
        if key == "silo_W16":
            rows.append(_row(f"Peclet numbers ({label})", "Pe_x -> 320, Pe_z -> 150", pe_text,
                             "check", "Pe_x = d/b_p follows from the inputs w, b and the "
                             "backend's calibration", pe_checks))
        else:
            rows.append(_row(f"Peclet numbers ({label})", "(void model predicts Pe ~ d/b ~ 1)",
                             pe_text, "measured", "void b = 1.3d imposed"))
        bp_imposed = _f(pe, "b_p_x_d") / res.inputs["spot_b_d"]
        rows.append(_row(
            f"w = b_p / b ({label})",
            "about 1/600 (x) and 1/300 (z), with b ~ 2d" if key == "silo_W16"
            else "void model: b_p / b = O(1) (rejected by the data)",
            f"w_x = {_wfmt(_f(pe, 'w_x'))}, w_z = {_wfmt(_f(pe, 'w_z'))} "
            f"(b = {pe.attrs['b_used'] / d:.2f}d, the mean fitted b at z1, z2)",
            "measured",
            f"spot w = {res.inputs['spot_w']:g} = 1/{1 / res.inputs['spot_w']:.0f} imposed; "
            f"with the imposed spot b = 1.3d instead of the fitted b: w_x = {_wfmt(bp_imposed)}"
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


# ----------------------------------------------------------------- findings
#: The paper's direction of each finding the report sets against it.
PAPER_FINDINGS: dict[str, str] = {
    "b_height": "larger than",      # b(z2) > b(z1) in every geometry
    "b_angle": "rises",             # hopper b rises with angle at z1 and z2
    "local_b": "rises then falls",  # local b against v/v*: peaks near 3.4d, falls
    "b_var_angle": "shows no significant trend",  # b from <x^2>_v nearly independent of angle
    "Q_angle": "rises",             # flow rate rises with the hopper angle
}


def _as_paper(word: str, key: str) -> str:
    return "as in the paper" if word == PAPER_FINDINGS[key] else \
        f"unlike the paper ({PAPER_FINDINGS[key]})"


def _findings(res: StudyResult) -> dict[str, str]:
    """Every sentence of the report that states a result, computed with its criterion."""
    from granflow.core.presets import CHOI2005
    from granflow.workflows.study.verdicts import compare, shape, trend

    d = CHOI2005["grain_diameter"]
    G = res.geometries
    out: dict[str, str] = {}
    parts = []
    for key, g in G.items():
        if key.startswith("void"):
            continue
        c = compare(g["b_z2"] / d, g["b_z2_err"] / d, g["b_z1"] / d, g["b_z1_err"] / d)
        parts.append(f"{key}: b(z2) = {fmt_pm(c.a, c.a_err, 'd')} {c.phrase} b(z1) = "
                     f"{fmt_pm(c.b, c.b_err, 'd')} ({c.criterion}; "
                     f"{_as_paper(c.word, 'b_height')})")
    out["b_height"] = "; ".join(parts) + "."
    hop = sorted(((g["angle"], g) for k, g in G.items() if k.startswith("hopper")),
                 key=lambda t: t[0])
    if len(hop) >= 2:
        ang = [a for a, _ in hop]
        texts = []
        for zname in ("z1", "z2"):
            t = trend(ang, [g[f"b_{zname}"] / d for _, g in hop],
                      [g[f"b_{zname}_err"] / d for _, g in hop])
            texts.append(f"at {zname} it {t.word} ({t.criterion}, d per degree; "
                         f"{_as_paper(t.word, 'b_angle')})")
        out["b_angle"] = "Hopper b against angle: " + "; ".join(texts) + "."
        t = trend(ang, [g["b_var"] / d for _, g in hop], [g["b_var_err"] / d for _, g in hop])
        out["b_var_angle"] = (f"b from <x^2>_v in the hoppers {t.word} with angle "
                              f"({t.criterion}; {_as_paper(t.word, 'b_var_angle')}).")
    tab = G["silo_W16"]["local_b"]
    if tab is not None:
        bl = tab["b_local"].values / d
        be = tab["phi_stderr"].values * tab.attrs["b_star"] / d
        word, crit = shape(tab["s"].values, bl, be)
        out["local_b"] = (f"Local b in the silo against v/v* {word}: bin means "
                          f"{fmt_sig(bl[0])}d at v/v* = {fmt_sig(float(tab['s'][0]))} to "
                          f"{fmt_sig(bl[-1])}d at {fmt_sig(float(tab['s'][-1]))}, highest "
                          f"{fmt_sig(np.nanmax(bl))}d ({crit}; {_as_paper(word, 'local_b')}).")
    else:
        out["local_b"] = "Local b: not resolved (no cell passed the threshold)."
    A = res.results["flow_rate_vs_angle"]
    q0 = float(A["Q"].values[0])
    errs = [math.nan] + [G[f"hopper{a:g}"]["Q_err"] / q0 for a in A["angle"].values[1:]]
    t = trend(A["angle"].values[1:], A["Q"].values[1:] / q0, errs[1:])
    out["Q_angle"] = (f"Across the hoppers the flow rate {t.word} with angle ({t.criterion}, "
                      f"Q/Q(silo) per degree; {_as_paper(t.word, 'Q_angle')}).")
    out["flux"] = _flux_sentence(res)
    out["diffusion"] = _diffusion_sentence(res)
    n_fail = len(res.failed_checks)
    out["checks"] = (f"{len(res.checks) - n_fail} of {len(res.checks)} pipeline checks pass"
                     + (": failed " + "; ".join(c.sentence() for c in res.failed_checks)
                        if n_fail else "") + ".")
    return out


def _flux_sentence(res: StudyResult) -> str:
    """Whether the silo's flux integral v dx is the same at every height, within its noise."""
    fr = res.results.get("silo_W16_flow_rate")
    if fr is None or "flux" not in fr:
        return "Flux at every height: not resolved."
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    flux = fr["flux"]
    if "run" in flux.dims:
        flux = flux.mean("run")
    z = fr["z"].values
    sel = (z >= 10 * d) & (z <= 160 * d)
    f = np.asarray(flux.values, dtype=float)[sel]
    e = np.asarray(fr["flux_noise"].values, dtype=float)[sel]
    ok = np.isfinite(f) & np.isfinite(e) & (e > 0)
    f, e = f[ok], e[ok]
    if f.size < 3:
        return "Flux at every height: not resolved (fewer than 3 rows with a noise level)."
    w = 1.0 / e**2
    mean = float(np.sum(w * f) / np.sum(w))
    chi2 = float(np.sum(w * (f - mean) ** 2) / (f.size - 1))
    limit = 1.0 + 3.0 * math.sqrt(2.0 / (f.size - 1))
    q_in = float(res.geometries["silo_W16"]["Q_input"])
    verdict = ("the same at every height within its noise" if chi2 <= limit else
               "not the same at every height: it varies beyond its noise")
    return (f"The silo's flux integral v dx between z = 10d and 160d ({f.size} rows) ranges over "
            f"{f.min() / q_in:.3f} .. {f.max() / q_in:.3f} of the imposed Q and is {verdict} "
            f"(reduced chi-square {chi2:.2f} about its weighted mean, with the noise of "
            f"granflow.metrics.flow_rate; constant when <= 1 + 3 sqrt(2/(n-1)) = {limit:.2f}).")


def _diffusion_sentence(res: StudyResult) -> str:
    from granflow.workflows.study.verdicts import compare

    G = res.geometries
    spe, vpe = G["silo_W16"].get("peclet"), G.get("void_silo_W16", {}).get("peclet")
    if spe is None:
        return "Diffusion: not measured in this run (records too short)."
    regime = []
    for axis in ("x", "z"):
        a, ae = _f(spe, f"alpha_{axis}"), _f(spe, f"alpha_{axis}_err")
        diffusive = bool(_f(spe, f"diffusive_{axis}"))
        regime.append(f"{axis}: exponent {fmt_pm(a, ae)}, "
                      + ("diffusive" if diffusive else
                         f"not diffusive, so Pe_{axis} is a "
                         f"{spe[f'Pe_{axis}'].attrs.get('bound', '')} bound"))
    text = ("Spot model, plug region, over the lags used (diffusive when the exponent of <dx^2> "
            "against lag is within 1 +- 0.1, granflow.tracks.peclet): " + "; ".join(regime) + ".")
    if vpe is not None:
        c = compare(_f(spe, "Pe_x"), _f(spe, "Pe_x_err"), _f(vpe, "Pe_x"), _f(vpe, "Pe_x_err"))
        ratio = _f(spe, "Pe_x") / _f(vpe, "Pe_x")
        text += (f" The spot Pe_x = {fmt_pm(c.a, c.a_err)} {c.phrase} the void model's "
                 f"{fmt_pm(c.b, c.b_err)} (ratio {fmt_sig(ratio)}; {c.criterion}): "
                 + ("grains move much less than the free volume that carries them, the paper's "
                    "argument against the Void Model" if c.word == "larger than" else
                    "the contrast the paper draws against the Void Model is not resolved here")
                 + ".")
    return text
