"""The study report: ``report.md`` (:func:`write_report`) and :func:`markdown_table`.

:func:`write_report` renders a :class:`~granflow.workflows.study.StudyResult`
as markdown with the figures of :mod:`granflow.workflows.study.figures`
(``figures/*.png``): the summary table (with each check's criterion and
verdict), the checks, the inputs and measurements, one section per
measurement (velocity profiles, flow rate, local ``b``, the variance of the
profile, particle diffusion), the findings set against the paper, the DEM
section with ``granflow study --dem``, the files written, and the
configuration with the timings.

No sentence that states a result is fixed text: each comes from
:func:`~granflow.workflows.study.summary._findings` or a
``verdicts.Check``, with its criterion.
Lengths are in grain diameters ``d`` in every table.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from granflow.workflows.study.config import STATUS, StudyResult, config_dict
from granflow.workflows.study.dem_report import dem_section
from granflow.workflows.study.figures import _LABELS, _figures
from granflow.workflows.study.summary import PAPER_B, _findings
from granflow.workflows.study.verdicts import fmt_pm, fmt_sig

__all__ = ["DEM_SECTION", "SECTIONS", "markdown_table", "write_report"]

#: Section titles of ``report.md`` (in order).
SECTIONS: tuple[str, ...] = (
    "Summary",
    "Inputs and measurements",
    "Velocity profiles",
    "Flow rate",
    "Local b",
    "Variance of the velocity profile",
    "Particle diffusion",
    "Findings against the paper",
    "Files",
    "Configuration and timings",
)

#: Title of the optional DEM section (``granflow study --dem``), placed before "Files".
DEM_SECTION = "Discrete-element simulation (DEM)"


def markdown_table(rows: list[dict[str, str]], columns: list[str] | None = None) -> str:
    """A list of dicts as a GitHub markdown table."""
    if not rows:
        return ""
    cols = columns or list(rows[0])
    esc = [[str(r.get(c, "")).replace("|", "\\|") for c in cols] for r in rows]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in esc]
    return "\n".join(lines)


def _size(path: Path) -> str:
    n = path.stat().st_size if path.exists() else 0
    return f"{n / 1e6:.2f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def _flux_used(g: dict[str, Any]) -> str:
    """Which flux the kinematic fit of a geometry used, with the flux ratios."""
    fit = g["fit"]
    how = fit.attrs.get("granflow_fit_flow_rate", "scene")
    ratio = ", ".join(fmt_pm(float(r), float(e)) for r, e in
                      zip(np.ravel(fit["flux_ratio"].values),
                          np.ravel(fit["flux_ratio_stderr"].values), strict=True))
    words = {"rows": "each row's own measured flux integral v dx",
             "scene": "the scene's Q", "free": "a fitted amplitude per row"}
    return f"{words.get(how, how)} (flow_rate='{how}'); data/model flux {ratio}"


def _head(res: StudyResult, add: Any, F: dict[str, str]) -> None:
    """Title, the summary table and the checks."""
    cfg = res.config
    add("# granflow study: Choi, Kudrolli & Bazant (2005) on a synthetic experiment\n")
    add(f"Configuration `{cfg.name}`, seed {res.seed}. The \"experiment\" is simulated with "
        "granflow's `spot` backend (the Spot Model, 2-D), measured with the same pipeline "
        "a camera experiment would use (tracks -> 1.6d cells -> run mean -> fits). "
        "Lengths in grain diameters d = 3 mm.\n")
    add(f"## {SECTIONS[0]}\n")
    add("`paper` is the published value, `granflow` what this run measured; `status` says "
        "whether the quantity was imposed on the synthetic experiment, measured and compared "
        "with an imposed value (a pipeline check, not a prediction: its `criterion` and "
        "`verdict` say whether the value was recovered), or measured without being imposed. "
        f"{F['checks']}\n")
    add(markdown_table(res.summary) + "\n")
    add("### Checks\n")
    add("Every check behind the summary's check rows: the measured value with its standard "
        "error, the value it should recover, the largest distance allowed and why.\n")
    add(markdown_table([{"check": c.name, "measured": fmt_pm(c.value, c.error, c.unit),
                         "target": f"{fmt_sig(c.target, 3)}{c.unit}",
                         "off by": f"{fmt_sig(c.deviation)}{c.unit}",
                         "allowed": f"{fmt_sig(c.allowed)}{c.unit}",
                         "criterion": c.criterion, "verdict": c.verdict}
                        for c in res.checks]) + "\n")


def _inputs(res: StudyResult, add: Any) -> None:
    i = res.inputs
    add(f"## {SECTIONS[1]}\n")
    add("Imposed (inputs of the synthetic experiment):\n")
    add(f"* the flow rate and its dependence on W and angle: "
        f"`granflow.scenes.beverloo_flow_rate`, Q = {i['beverloo_C']:g} sqrt(g) "
        f"(W - {i['beverloo_k']:g} d)^{i['beverloo_n']:g} x (1 + {i['hopper_gain_60']:g} "
        "min(theta, 60)/60). The spot backend's clock is calibrated so that the grain flux "
        "matches this Q: measuring Q back checks the field and flow-rate pipeline;")
    add(f"* the spot model: b = {i['spot_b_d']:g}d, w = {i['spot_w']:g} "
        f"(1/{1 / i['spot_w']:.0f}), r_s = {i['spot_r_s_d']:g}d, dz_s = 0.1d, relaxation "
        "every 10 steps; so Pe_x = d / (w b) = "
        f"{1 / (i['spot_w'] * i['spot_b_d']):.0f} is implied by the inputs, "
        "d / (0.70 w b) with the backend's calibrated particle diffusion;")
    add(f"* the void model (off-lattice): b = {i['void_b_d']:g}d, grains displaced by the "
        "void's own steps (w = 1);")
    add(f"* the apparatus: the paper's cell (L = 20 cm, H = 90 cm), orifices, window, "
        f"{i['frame_rate']:g} frames/s, 1.6d cells.\n")
    add("Measured: every fitted b, b from <x^2>_v, local b, the flow rates, MSD curves, "
        "Peclet numbers and w. Where an imposed value exists the row is labelled a check.\n")


def _measurements(res: StudyResult, add: Any, F: dict[str, str]) -> None:
    d = 3.0e-3
    G = res.geometries
    add(f"## {SECTIONS[2]}\n")
    add("Counterparts of the paper's figures 2-5: (a) the run-averaged field v (bottom 60d), "
        "(b) v(x) at z1 = 9.1d and z2 = 29.1d with the Kinematic Model fitted at each height "
        "(solid) and the z2 profile predicted from the z1 fit (dashed). The paper's b are "
        "from its figure captions.\n")
    rows = []
    for key, g in G.items():
        if key.startswith("void"):
            continue
        add(f"![{_LABELS.get(key, key)}](figures/profiles_{key}.png)\n")
        p1, p2 = PAPER_B.get(key, ("", ""))
        r = g["b_z2"] / g["b_z1"]
        r_err = r * float(np.hypot(g["b_z1_err"] / g["b_z1"], g["b_z2_err"] / g["b_z2"]))
        rows.append({"geometry": _LABELS.get(key, key),
                     "paper b(z1)": p1, "b(z1) [d]": fmt_pm(g["b_z1"] / d, g["b_z1_err"] / d),
                     "paper b(z2)": p2, "b(z2) [d]": fmt_pm(g["b_z2"] / d, g["b_z2_err"] / d),
                     "b(z2) / b(z1)": fmt_pm(r, r_err),
                     "z2 predicted with b [d]": fmt_sig(g["b_pred_value"] / d, 3),
                     "fit rmse z1, z2 [m/s]": ", ".join(fmt_sig(float(v))
                                                        for v in g["fit"]["rmse"].values),
                     "flux used by the fit": _flux_used(g)})
    add(markdown_table(rows) + "\n")
    add(F["b_height"] + "\n")
    if "b_angle" in F:
        add(F["b_angle"] + "\n")
    add(f"## {SECTIONS[3]}\n")
    add("Counterpart of figure 6: (a) Q = v* L from the steady rows of each field "
        "(granflow.metrics.flow_rate) against W/d - 1 with the Beverloo fits (k fitted, and "
        "k = 1 as in the paper); (b) the hoppers' Q against angle, relative to the flat silo "
        "at W = 18 mm from the fitted law. Both dependences are imposed: the checks say "
        "whether the measured flow rates recover them.\n")
    add("![flow rate](figures/flow_rate.png)\n")
    W = res.results["flow_rate_vs_width"]
    add(markdown_table([{"W [mm]": f"{w * 1e3:g}", "W/d": f"{w / d:.2f}",
                         "Q measured [m2/s]": fmt_pm(q, e), "Q imposed [m2/s]": f"{qi:.4g}",
                         "ratio": fmt_pm(q / qi, e / qi)}
                        for w, q, e, qi in zip(W["W"].values, W["Q"].values, W["Q_err"].values,
                                               W["Q_input"].values, strict=True)]) + "\n")
    add(F["Q_angle"] + "\n")
    add(f"## {SECTIONS[4]}\n")
    add("Counterpart of figure 8: local b = u / (dv/dx) in every cell where |dv/dx| > 0.05 "
        "v*/d, against v/v*, with bin means (errors: the bins' standard errors). The spot "
        "model's b is one constant (dotted).\n")
    add("![local b](figures/local_b.png)\n")
    add(F["local_b"] + "\n")
    add(f"## {SECTIONS[5]}\n")
    add("Counterpart of figure 9: <x^2>_v against z, and the b implied by the slope of its "
        "linear regime (z <= 30d).\n")
    add("![variance](figures/variance.png)\n")
    if "b_var_angle" in F:
        add(F["b_var_angle"] + "\n")
    add(f"## {SECTIONS[6]}\n")
    add("Counterpart of figure 7: mean squared random displacement (local mean flow removed) "
        "against distance fallen, in the plug region x in [-15d, 15d], z in [100d, 160d] of "
        "the silo, for the spot model (left) and the void model (right). Peclet numbers use "
        "the long-lag part; w = b_p / b with b the mean of the b fitted at z1 and z2 for "
        "that model's field.\n")
    add("![msd](figures/msd.png)\n")
    prow = []
    for key, label in (("silo_W16", "spot"), ("void_silo_W16", "void")):
        pe = G.get(key, {}).get("peclet")
        if pe is None:
            continue
        prow.append({"model": label} | {
            name: fmt_pm(float(pe[var]), float(pe[f"{var}_err"]) if f"{var}_err" in pe
                         else float("nan"))
            for name, var in (("Pe_x", "Pe_x"), ("Pe_z", "Pe_z"), ("b_p,x [d]", "b_p_x_d"),
                              ("b_p,z [d]", "b_p_z_d"), ("w_x = b_p,x/b", "w_x"),
                              ("w_z = b_p,z/b", "w_z"))})
        for w in G[key].get("peclet_warnings", []):
            add(f"* note ({label}): {w}")
    add("\n" + markdown_table(prow) + "\n")
    add(F["diffusion"] + "\n")


def _paper(res: StudyResult, add: Any, F: dict[str, str]) -> None:
    cfg = res.config
    add(f"## {SECTIONS[7]}\n")
    add("Each finding below is computed from this run with the criterion in brackets and "
        "set against the paper's. The spot model has one constant b (an input), so a "
        "dependence of b on height, angle or v/v* is not built in: where one is measured it "
        "comes from the geometry, the spot size and the relaxation.\n")
    for key in ("b_height", "b_angle", "b_var_angle", "local_b", "Q_angle", "flux",
                "diffusion", "checks"):
        if key in F:
            add(f"* {F[key]}")
    add(f"* Statistics: the paper averages 2048 frames x 3 runs per geometry; this run uses "
        f"{int(round(cfg.duration * cfg.frame_rate))} frames x {cfg.runs} run(s) "
        f"(warm-up {cfg.warmup:g} s).\n")


def write_report(res: StudyResult, *, figures: bool = True) -> Path:
    """Write ``report.md`` (and, with ``figures``, the PNGs) into ``res.outdir``.

    Returns
    -------
    pathlib.Path
        The report; ``res.paths`` gains ``report`` and ``figures/<name>``.
    """
    if figures:
        for name, p in _figures(res).items():
            res.paths[f"figures/{name}"] = p
    cfg = res.config
    G = res.geometries
    text: list[str] = []
    add = text.append
    F = _findings(res)
    _head(res, add, F)
    _inputs(res, add)
    _measurements(res, add, F)
    _paper(res, add, F)
    if res.dem:
        _dem_section(res, add)
    add(f"## {SECTIONS[8]}\n")
    add("Granflow archives (CF-1.10 netCDF written with `granflow.to_netcdf`; read with "
        "`granflow.open_dataset`):\n")
    files = []
    for name, p in sorted(res.paths.items()):
        if name.startswith(("results/", "figures/")) or name in ("report", "summary.csv"):
            continue
        ds = res.datasets.get(name)
        what = ""
        if ds is not None:
            kind = ds.attrs.get("granflow_kind")
            what = f"{kind}, dims " + ", ".join(f"{k}={v}" for k, v in ds.sizes.items())
            if "granflow_thinned_every" in ds.attrs and ds.attrs["granflow_thinned_every"] > 1:
                what += f" (every {ds.attrs['granflow_thinned_every']}-th particle)"
        files.append({"file": f"`{p.name}`", "size": _size(p), "contents": what})
    add(markdown_table(files) + "\n")
    add("Naming: `<geometry>_field.nc` per-run fields on 1.6d cells with the run mean "
        "(`v_mean`, `u_mean`, `v_sem`, `u_sem`); `<geometry>_profiles.nc` the run-mean rows "
        "at z1, z2 that were fitted; `<geometry>_prediction.nc` the Kinematic Model at z2 with "
        "b fitted at z1; `*_tracks.nc` the silo tracks of the spot and void runs (hopper and "
        "flow-rate tracks are not stored; tracks are thinned to every k-th particle when "
        "large, see the file's `granflow_thinned_every`).\n")
    add("Derived results (`results/*.nc`, plain CF netCDF read with `xarray.open_dataset`: "
        "they are neither fields nor tracks): `*_fit_b` (fit_b), `*_b_from_variance` "
        "(with `x2_v(z)`), `*_local_b` (phi_estimate table), `*_flow_rate`, "
        "`flow_rate_vs_width`, `flow_rate_vs_angle`, `beverloo_fit_*`, `*_diffusion`, "
        "`*_peclet`. `summary.csv` is the summary table.\n")
    add(f"## {SECTIONS[9]}\n")
    cfgd = config_dict(cfg)
    add(markdown_table([{"setting": k, "value": str(v)} for k, v in cfgd.items()]) + "\n")
    add(markdown_table([{"stage": k, "wall time [s]": f"{v:.1f}",
                         "CPU time [s]": f"{res.cpu[k]:.1f}" if k in res.cpu else ""}
                        for k, v in res.timings.items()]) + "\n")
    for key, g in G.items():
        a = g["solve_attrs"]
        extra = ""
        if "spot_flux_check" in a:
            extra = (f", flux check {float(a['spot_flux_check']):.2f}, max overlap "
                     f"{float(a['spot_max_overlap']):.3f}d")
        add(f"* {key}: model {a.get('granflow_model')}, seed {a.get('granflow_seed')}, "
            f"method '{a.get('granflow_method')}'{extra}")
    if res.warnings:
        add("\nWarnings raised by the simulations and their analysis (recorded in the worker "
            "processes):\n")
        for key, msgs in res.warnings.items():
            for m in msgs:
                add(f"* {key}: {m}")
    add("\nReproduce: `granflow study" + ("" if cfg.name == "full" else " --quick")
        + f" -o {res.outdir}` (status labels: {', '.join(STATUS.values())}).\n")
    path = res.outdir / "report.md"
    path.write_text("\n".join(text), encoding="utf-8")
    res.paths["report"] = path
    return path


def _dem_section(res: StudyResult, add: Any) -> None:
    """The DEM section: the paper's claims against contact mechanics (``dem_report``)."""
    add(f"## {DEM_SECTION}\n")
    add(dem_section(res))
