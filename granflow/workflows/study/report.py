"""The study report: ``report.md`` (:func:`write_report`) and :func:`markdown_table`.

:func:`write_report` renders a :class:`~granflow.workflows.study.StudyResult`
as markdown with the figures of :mod:`granflow.workflows.study.figures`
(``figures/*.png``): the summary table, the inputs and measurements, one
section per measurement (velocity profiles, flow rate, local ``b``, the
variance of the profile, particle diffusion), where the synthetic experiment
differs from the paper, the DEM section with ``granflow study --dem``, the files
written, and the configuration with the timings.

Lengths are in grain diameters ``d`` in every table.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from granflow.workflows.study.config import STATUS, StudyResult, config_dict
from granflow.workflows.study.dem import dem_b_trend
from granflow.workflows.study.figures import _LABELS, _figures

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
    "Where the synthetic experiment differs from the paper",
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
    d = 3.0e-3
    cfg = res.config
    G = res.geometries
    text: list[str] = []
    add = text.append
    add("# granflow study: Choi, Kudrolli & Bazant (2005) on a synthetic experiment\n")
    add(f"Configuration `{cfg.name}`, seed {res.seed}. The \"experiment\" is simulated with "
        "granflow's `spot` backend (the Spot Model, 2-D), measured with the same pipeline "
        "a camera experiment would use (tracks -> 1.6d cells -> run mean -> fits). "
        "Lengths in grain diameters d = 3 mm.\n")
    add(f"## {SECTIONS[0]}\n")
    add("`paper` is the published value, `granflow` what this run measured; `status` says "
        "whether the quantity was imposed on the synthetic experiment, measured and compared "
        "with an imposed value (a check of the measurement pipeline, not a prediction), or "
        "measured without being imposed.\n")
    add(markdown_table(res.summary) + "\n")
    add(f"## {SECTIONS[1]}\n")
    i = res.inputs
    add("Imposed (inputs of the synthetic experiment):\n")
    add(f"* the flow rate and its dependence on W and angle: "
        f"`granflow.scenes.beverloo_flow_rate`, Q = {i['beverloo_C']:g} sqrt(g) "
        f"(W - {i['beverloo_k']:g} d)^{i['beverloo_n']:g} x (1 + {i['hopper_gain_60']:g} "
        "min(theta, 60)/60). The spot backend's clock is calibrated so that the grain flux "
        "matches this Q: measuring Q back checks the field and flow-rate pipeline;")
    add(f"* the spot model: b = {i['spot_b_d']:g}d, w = {i['spot_w']:g} "
        f"(1/{1 / i['spot_w']:.0f}), r_s = {i['spot_r_s_d']:g}d, dz_s = 0.1d, relaxation "
        "every 10 steps; so Pe_x = d / (w b) = "
        f"{1 / (i['spot_w'] * i['spot_b_d']):.0f} is implied by the inputs;")
    add(f"* the void model (off-lattice): b = {i['void_b_d']:g}d, grains displaced by the "
        "void's own steps (w = 1);")
    add(f"* the apparatus: the paper's cell (L = 20 cm, H = 90 cm), orifices, window, "
        f"{i['frame_rate']:g} frames/s, 1.6d cells.\n")
    add("Measured: every fitted b, b from <x^2>_v, local b, the flow rates, MSD curves, "
        "Peclet numbers and w. Where an imposed value exists the row is labelled a check.\n")
    add(f"## {SECTIONS[2]}\n")
    add("Counterparts of the paper's figures 2-5: (a) the run-averaged field v (contours, "
        "bottom 60d), (b) v(x) at z1 = 9.1d and z2 = 29.1d with the Kinematic Model fitted "
        "at each height (solid) and the z2 profile predicted from the z1 fit (dashed).\n")
    rows = []
    for key, g in G.items():
        if key.startswith("void"):
            continue
        add(f"![{_LABELS.get(key, key)}](figures/profiles_{key}.png)\n")
        rows.append({"geometry": _LABELS.get(key, key),
                     "b(z1) [d]": f"{g['b_z1'] / d:.2f} +- {g['b_z1_err'] / d:.2f}",
                     "b(z2) [d]": f"{g['b_z2'] / d:.2f} +- {g['b_z2_err'] / d:.2f}",
                     "b(z2) / b(z1)": f"{g['b_z2'] / g['b_z1']:.2f}",
                     "z2 predicted with b [d]": f"{g['b_pred_value'] / d:.2f}",
                     "fit rmse z1, z2 [m/s]": ", ".join(f"{r:.2g}"
                                                        for r in g["fit"]["rmse"].values),
                     "Q measured / imposed": f"{g['Q'] / g['Q_input']:.3f}"})
    add(markdown_table(rows) + "\n")
    add(f"## {SECTIONS[3]}\n")
    add("Counterpart of figure 6: (a) Q = v* L from the plug rows of each field against "
        "W/d - 1 with the Beverloo fits (k fitted, and k = 1 as in the paper); (b) the "
        "hoppers' Q against angle, relative to the flat silo at W = 18 mm from the fitted law. "
        "Both dependences are imposed, so these plots check that the measured flow rates "
        "recover them.\n")
    add("![flow rate](figures/flow_rate.png)\n")
    W = res.results["flow_rate_vs_width"]
    add(markdown_table([{"W [mm]": f"{w * 1e3:g}", "W/d": f"{w / d:.2f}",
                         "Q measured [m2/s]": f"{q:.4g}", "Q imposed [m2/s]": f"{qi:.4g}",
                         "ratio": f"{q / qi:.3f}"}
                        for w, q, qi in zip(W["W"].values, W["Q"].values, W["Q_input"].values,
                                            strict=True)]) + "\n")
    add(f"## {SECTIONS[4]}\n")
    add("Counterpart of figure 8: local b = u / (dv/dx) in every cell where |dv/dx| > 0.05 "
        "v*/d, against v/v*, with bin means. The spot model's b is one constant (dotted); "
        "the paper's rise to ~3.4d with v/v* and fall near the orifice is a property of the "
        "real material that this synthetic experiment does not contain.\n")
    add("![local b](figures/local_b.png)\n")
    add(f"## {SECTIONS[5]}\n")
    add("Counterpart of figure 9: <x^2>_v against z, and the b implied by the slope of its "
        "linear regime (z <= 30d).\n")
    add("![variance](figures/variance.png)\n")
    add(f"## {SECTIONS[6]}\n")
    add("Counterpart of figure 7: mean squared random displacement (local mean flow removed) "
        "against distance fallen, in the plug region x in [-15d, 15d], z in [100d, 160d] of "
        "the silo, for the spot model (left) and the void model (right). Peclet numbers use "
        "the long-lag (diffusive) part; w = b_p / b with b the mean of the b fitted at z1 and "
        "z2 for that model's field.\n")
    add("![msd](figures/msd.png)\n")
    prow = []
    for key, label in (("silo_W16", "spot"), ("void_silo_W16", "void")):
        pe = G.get(key, {}).get("peclet")
        if pe is None:
            continue
        prow.append({"model": label, "Pe_x": f"{float(pe['Pe_x']):.3g}",
                     "Pe_z": f"{float(pe['Pe_z']):.3g}",
                     "b_p,x [d]": f"{float(pe['b_p_x_d']):.3g}",
                     "b_p,z [d]": f"{float(pe['b_p_z_d']):.3g}",
                     "w_x = b_p,x/b": f"{float(pe['w_x']):.3g}",
                     "w_z = b_p,z/b": f"{float(pe['w_z']):.3g}"})
        for w in G[key].get("peclet_warnings", []):
            add(f"* note ({label}): {w}")
    add("\n" + markdown_table(prow) + "\n")
    add("The contrast is the paper's argument against the Void Model: voids displace grains "
        "by their own steps, so b_p / b is of order one, whereas spots move grains by a small "
        "fraction w of their steps.\n")
    add(f"## {SECTIONS[7]}\n")
    silo = G["silo_W16"]
    add(f"* **b does not rise with height.** The paper fits 1.3d at z1 and 2.3d at z2 in the "
        f"silo; here b(z2)/b(z1) = {silo['b_z2'] / silo['b_z1']:.2f}. The spot model has one "
        "constant b (an input), so a height dependence is not expected; it is not tuned away "
        "or in.")
    add(f"* **Fitted b against the imposed spot b = 1.3d.** Silo: {silo['b_z1'] / d:.2f}d at "
        f"z1, {silo['b_z2'] / d:.2f}d at z2, {silo['b_var'] / d:.2f}d from <x^2>_v. The spot b "
        "is the variance rate of the spots' random walk; the grains' mean velocity is the "
        "spot density smoothed over a spot (5d wide), shaped by the wall buffer and the "
        "relaxation, so the kinematic b of the grain field is close to, not equal to, the "
        "spot b. The difference is reported, not calibrated away.")
    hop = [k for k in G if k.startswith("hopper")]
    if hop:
        add("* **Hopper b.** Fitted b in the hoppers: " + ", ".join(
            f"{G[k]['angle']:g} deg {G[k]['b_z1'] / d:.2f}d / {G[k]['b_z2'] / d:.2f}d"
            for k in hop)
            + " (z1 / z2), against the paper's 2.1-2.6d at z1 and 2.6-3.2d at z2, rising with "
            "angle. The synthetic values come from one constant spot b and the spot model's "
            "wall treatment (a spot keeps 1d from the wedge), not from the material.")
    add("* **Local b** has no systematic dependence on v/v* here (constant-b model), unlike "
        "the paper's rise and fall.")
    spe = silo.get("peclet")
    sdiff = silo.get("diffusion")
    if spe is not None and sdiff is not None:
        ax_ = sdiff["alpha_x"].values
        w_in, b_in = res.inputs["spot_w"], res.inputs["spot_b_d"]
        bpx = float(spe["b_p_x_d"])
        regime = ("diffusive (exponent near 1) at the longest lags" if abs(ax_[-1] - 1) < 0.15
                  else f"{'sub' if ax_[-1] < 1 else 'super'}-diffusive at the longest lags, "
                  "so the long-lag diffusive regime is not reached within the record and Pe is "
                  "not the diffusive Peclet number")
        add(f"* **Diffusion.** Spot model, plug region: Pe_x = {float(spe['Pe_x']):.0f}, "
            f"Pe_z = {float(spe['Pe_z']):.0f} (the paper: 320, 150); d/(w b) = "
            f"{1 / (w_in * b_in):.0f} is implied by the inputs. So b_p,x = {bpx:.4f}d against "
            f"w b = {w_in * b_in:.4f}d imposed (ratio {bpx / (w_in * b_in):.2f}); w_x = b_p,x/b "
            f"is 1/{1 / (bpx / b_in):.0f} with the imposed spot b = {b_in:g}d and "
            f"1/{1 / float(spe['w_x']):.0f} with the fitted b (the paper's procedure). The "
            f"local exponent of <dx^2> goes from {ax_[0]:.2f} to {ax_[-1]:.2f} over distances "
            f"fallen {float(sdiff['fallen_d'].values[0]):.2f}d .. "
            f"{float(sdiff['fallen_d'].values[-1]):.2f}d: {regime}. The paper's beads are "
            "super-diffusive at short times (exponents 1.5/1.6) with a crossover after about "
            "d; the spot model has no such short-time regime at the frame rate used. Records "
            f"are {cfg.duration:g} s long (the paper's 16.4 s).")
    else:
        add("* **Diffusion.** Not measured in this run (records too short).")
    add("* **Statistics.** The paper averages 2048 frames x 3 runs per geometry; this run "
        f"uses {int(round(cfg.duration * cfg.frame_rate))} frames x {cfg.runs} run(s), so "
        "profiles and especially local b are noisier. The packing starts from a fresh random "
        "fill and is warmed up only briefly (a fully steady packing needs about H/v* ~ 20 s "
        "of flow).")
    ens = silo["ens"]
    from granflow.analysis import metrics as _m

    fl = (_m.flux(ens) / silo["Q_input"]).sel(z=slice(10 * d, 160 * d)).values
    add(f"* **Flow rate.** The bulk flux integral v dx of the silo field ranges over "
        f"{np.nanmin(fl):.3f} .. {np.nanmax(fl):.3f} of the imposed Q between z = 10d and "
        "160d: in steady flow it is the same at every height. The packing has not reached a "
        "steady state within the short warm-up (one needs about H/v* ~ 20 s of flow), and "
        "the spot backend's clock matches the grain flux averaged over heights, so Q measured "
        "in the plug rows (as the paper does) is off the imposed value by the ratios in the "
        "flow-rate table; the recovered Beverloo k and n inherit this. These rows are checks "
        "of an imposed law, not predictions.\n")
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
    add(markdown_table([{"stage": k, "wall time [s]": f"{v:.1f}"}
                        for k, v in res.timings.items()]) + "\n")
    for key, g in G.items():
        a = g["solve_attrs"]
        extra = ""
        if "spot_flux_check" in a:
            extra = (f", flux check {float(a['spot_flux_check']):.2f}, max overlap "
                     f"{float(a['spot_max_overlap']):.3f}d")
        add(f"* {key}: model {a.get('granflow_model')}, seed {a.get('granflow_seed')}, "
            f"method '{a.get('granflow_method')}'{extra}")
    add("\nReproduce: `granflow study" + ("" if cfg.name == "full" else " --quick")
        + f" -o {res.outdir}` (status labels: {', '.join(STATUS.values())}).\n")
    path = res.outdir / "report.md"
    path.write_text("\n".join(text), encoding="utf-8")
    res.paths["report"] = path
    return path


def _dem_section(res: StudyResult, add: Any) -> None:
    """The DEM section: ground truth from contact mechanics, and where each model fails."""
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    g = res.dem
    add(f"## {DEM_SECTION}\n")
    if "skipped" in g:
        add(f"Skipped: {g['skipped']}.\n")
        return
    a = g["silo_attrs"]
    add("The `dem` backend (LAMMPS, `gran/hooke/history`; 2-D disks of 0.9-1.1 d, friction "
        "0.5, k_n = 2e5 mg/d, dt = 1e-4 tau) simulates narrower containers than the paper's "
        f"(L = 30d): the silo has {a['dem_grains']} disks. Nothing is imposed: the flow rate, "
        "b and Phi are results. Before fitting, the field's scene flow rate is set to the "
        f"DEM's measured bulk flux Q = {g['Q']:.4g} +- {a['dem_flow_rate_err']:.2g} m2/s "
        f"(grain-area flux {a['dem_area_flux']:.4g} m2/s over the bulk packing fraction "
        f"{a['dem_packing_fraction']:.3f}; block averages). Figure: `figures/dem.png`.\n")
    rows = [{"z [d]": f"{z / d:.1f}", "b [d]": f"{b / d:.2f} +- {e / d:.2f}"}
            for z, b, e in zip(g["rows"], g["b"], g["b_err"], strict=True)]
    add(markdown_table(rows) + "\n")
    lb = g["local_b_cells"] / d
    if lb.size:
        add(f"* local b = u/(dv/dx) in {lb.size} cells: 10-90 % range "
            f"{np.percentile(lb, 10):.2f}d .. {np.percentile(lb, 90):.2f}d; b from the slope "
            f"of <x^2>_v below 12d: {g['b_var'] / d:.2f}d.")
    if g.get("phi_table") is not None:
        t = g["phi_table"]
        add("* Phi(v/v*) from local b: " + ", ".join(
            f"{s:.2f}: {p:.2f} +- {e:.2f}" for s, p, e in
            zip(t["s"].values, t["phi"].values, t["phi_stderr"].values, strict=True)) + ".")
        add(f"* Joint fits to all rows: a constant b = {g['b_const'] / d:.2f}d misfits by "
            f"{g['rmse_const'] / g['v_star']:.3f} v* rms; the nonlinear model with the measured "
            f"Phi (b* = {g['b_star'] / d:.2f}d) by {g['rmse_nonlinear'] / g['v_star']:.3f} v*.")
    elif "phi_error" in g:
        add(f"* Phi could not be estimated from this record: {g['phi_error']}")
    add("\nWhere each model fails:\n")
    slope, slope_err, chi2 = dem_b_trend(g["rows"] / d, g["b"] / d, g["b_err"] / d)
    if chi2 > 3.0:
        trend = (f"it rises by {10 * slope:.2f} +- {10 * slope_err:.2f} d per 10 d of height"
                 if slope > 2 * slope_err else
                 f"it falls by {-10 * slope:.2f} +- {10 * slope_err:.2f} d per 10 d"
                 if slope < -2 * slope_err else "without a clear trend")
        add(f"* **Kinematic, constant b:** the fitted b varies with height far beyond its "
            f"errors (reduced chi-square {chi2:.1f} against one b); {trend}. No single b "
            "describes every height.")
    else:
        add(f"* **Kinematic, constant b:** b(z) is constant within its errors in this record "
            f"(reduced chi-square {chi2:.1f}).")
    if g.get("phi_table") is not None:
        ratio = g["rmse_nonlinear"] / g["rmse_const"]
        verdict = ("fits better than a constant b" if ratio < 0.9 else
                   "fits about as well as a constant b (within 10 %)" if ratio <= 1.1 else
                   "fits worse than a constant b")
        add(f"* **Nonlinear with the measured Phi:** {verdict} (misfit ratio {ratio:.2f}); "
            "Phi binned from noisy local b carries large errors.")
    lo, hi = g["flux_far"]
    add("* **Both kinematic models** take Q as an input and assume incompressible flow "
        f"(integral v dx = Q at every height); in the DEM it is {g['flux_near']:.2f} Q in the "
        f"lowest cell row and {lo:.2f} .. {hi:.2f} Q between 10d and 26d.")
    for label, bev in (("k fitted", g["beverloo"]), ("k = 1", g["beverloo_k1"])):
        if bev is None:
            continue
        n, ne = float(bev["n"]), float(bev["n_stderr"])
        if not 0 < ne <= 0.5:
            verdict = ("not constrained by these widths (k and n are strongly correlated; an "
                       "error of 0 means the fit ran into a bound)")
        else:
            verdict = ("consistent with" if abs(n - 1.5) <= 2 * ne else "unlike") + \
                " the 2-D value 1.5"
        add(f"* **Beverloo ({label}):** DEM exponent n = {n:.2f} +- {ne:.2f} "
            f"(k = {float(bev['k']):.2f}): {verdict}.")
    rel = g["Q_angle"][1:] / g["Q_angle"][0]
    add("* **Hopper angle:** Q / Q(flat silo) = " + ", ".join(
        f"{th:g} deg {r:.2f}" for th, r in zip(g["angles"][1:], rel, strict=True))
        + " (paper: rises, about 1.33 at 60 deg); no kinematic model predicts Q.\n")
