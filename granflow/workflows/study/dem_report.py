"""The DEM section of the study report: each claim of the paper against the DEM, with a verdict.

:func:`claims` turns the numbers that :func:`granflow.workflows.study.dem.run_dem`
measured (``res.dem``) into one :class:`Claim` per claim of the paper; every
verdict -- ``"supported"``, ``"not supported"`` or ``"not resolved"`` -- comes
from a stated test on those numbers (the ``verdict_*`` functions), never from
fixed text. :func:`steady_heights` is the steady-state check (the flux at
every height within its noise). :func:`dem_section` writes the section's
markdown (without its ``##`` heading, which the report adds) and its figure
``figures/dem_claims.png``.

The paper's numbers the tests measure against (PHYSICS.md, "What the paper
reports"): kinematic b from 1.3 d at z1 = 9.1 d to 2.3 d at z2 = 29.1 d;
b from ``<x^2>_v`` about 1.9 d; Pe_x about 320 (w = b_p / b about 1/600,
against w = 1 for the void model); the 60 degree hopper about 33 % above the
flat silo; Beverloo exponent 1.48 with k = 1 (2-D Beverloo: 3/2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "SIGMAS",
    "VERDICTS",
    "Claim",
    "claims",
    "dem_b_trend",
    "dem_section",
    "fmt",
    "steady_heights",
    "verdict_agree",
    "verdict_below",
    "verdict_better",
    "verdict_effect",
    "verdict_exponent",
]

#: The three verdicts.
VERDICTS = ("supported", "not supported", "not resolved")
SUPPORTED, NOT_SUPPORTED, NOT_RESOLVED = VERDICTS
#: Standard errors a difference must exceed to count (about 95 % two-sided).
SIGMAS = 2.0
#: The paper's rise of b with height (d per d): 1.3 d at 9.1 d to 2.3 d at 29.1 d.
PAPER_B_SLOPE = (2.3 - 1.3) / (29.1 - 9.1)
#: The paper's 60 degree hopper: about 33 % above the flat silo.
PAPER_ANGLE_GAIN = 0.33
#: Diffusion "far below the void model's": w = b_p / b below this (void: w = 1).
W_FAR_BELOW = 0.1
#: 2-D Beverloo exponent, and the largest error that still resolves it.
BEVERLOO_N, BEVERLOO_N_RESOLVED = 1.5, 0.25
#: Two estimates of b "agree" only when the test can tell a difference this large (relative).
B_RESOLUTION = 0.25
#: Family-wise false-alarm probability of the flux check over all heights.
FLUX_ALPHA = 0.05


def _finite(*values: float) -> bool:
    return all(v is not None and math.isfinite(float(v)) for v in values)


def fmt(value: float, err: float, scale: float = 1.0) -> str:
    """``value +- err`` (both divided by ``scale``), the error to two significant digits."""
    v, e = value / scale, err / scale
    if not _finite(v):
        return "n/a"
    if not _finite(e) or e <= 0:
        return f"{v:.3g} (no error)"
    digits = max(1 - math.floor(math.log10(e)), 0)
    return f"{v:.{digits}f} +- {e:.{digits}f}"


# -- the tests ----------------------------------------------------------------------
def verdict_effect(value: float, err: float, expected: float) -> str:
    """A positive effect (a rise, a gain) of the paper's size ``expected > 0``.

    Supported when ``value > SIGMAS err`` (significantly positive); not
    supported when ``value + SIGMAS err < expected / 2`` (the data exclude half
    the paper's effect); otherwise not resolved.
    """
    if not _finite(value, err) or err <= 0:
        return NOT_RESOLVED
    if value > SIGMAS * err:
        return SUPPORTED
    if value + SIGMAS * err < 0.5 * expected:
        return NOT_SUPPORTED
    return NOT_RESOLVED


def verdict_agree(a: float, a_err: float, b: float, b_err: float,
                  resolution: float = B_RESOLUTION) -> str:
    """Two estimates of one quantity agree.

    Not supported when ``|a - b| > SIGMAS sigma`` (``sigma`` their errors in
    quadrature); supported when they agree and ``SIGMAS sigma`` is at most
    ``resolution |b|`` (the test could have seen a difference that large);
    otherwise not resolved.
    """
    if not _finite(a, a_err, b, b_err) or a_err <= 0 or b_err <= 0:
        return NOT_RESOLVED
    sigma = math.hypot(a_err, b_err)
    if abs(a - b) > SIGMAS * sigma:
        return NOT_SUPPORTED
    return SUPPORTED if SIGMAS * sigma <= resolution * abs(b) else NOT_RESOLVED


def verdict_below(value: float, err: float, limit: float, bound: str = "") -> str:
    """``value`` lies below ``limit``.

    Supported when ``value + SIGMAS err < limit``, not supported when
    ``value - SIGMAS err > limit``, otherwise not resolved. ``bound`` says the
    value is only a bound: ``"upper"`` (the truth is lower: only "supported"
    can follow) or ``"lower"`` (only "not supported").
    """
    if not _finite(value, err) or err < 0:
        return NOT_RESOLVED
    if value + SIGMAS * err < limit and bound != "lower":
        return SUPPORTED
    if value - SIGMAS * err > limit and bound != "upper":
        return NOT_SUPPORTED
    return NOT_RESOLVED


def verdict_exponent(n: float, err: float, target: float = BEVERLOO_N,
                     resolved: float = BEVERLOO_N_RESOLVED) -> str:
    """An exponent equals ``target``.

    Not supported when ``|n - target| > SIGMAS err``; supported when it agrees
    and ``err <= resolved``; otherwise not resolved.
    """
    if not _finite(n, err) or err <= 0:
        return NOT_RESOLVED
    if abs(n - target) > SIGMAS * err:
        return NOT_SUPPORTED
    return SUPPORTED if err <= resolved else NOT_RESOLVED


def _t_quantile(p: float, dof: int) -> float:
    from scipy import stats

    return float(stats.t.ppf(p, dof))


def verdict_better(diffs: Sequence[float]) -> tuple[str, float, float, float]:
    """Model A misfits more than model B: ``diffs`` are ``rmse_A - rmse_B`` of independent blocks.

    With the blocks' mean ``m``, standard error ``s`` and the two-sided 95 %
    Student quantile ``t`` for ``n - 1`` degrees of freedom: supported when
    ``m - t s > 0`` (B fits better beyond the noise), not supported when
    ``m + t s < 0`` (A fits better), otherwise not resolved (the difference is
    within the noise). Returns ``(verdict, m, s, t)``.
    """
    x = np.asarray(diffs, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return NOT_RESOLVED, math.nan, math.nan, math.nan
    m = float(x.mean())
    s = float(x.std(ddof=1) / math.sqrt(x.size))
    t = _t_quantile(0.975, x.size - 1)
    if m - t * s > 0:
        return SUPPORTED, m, s, t
    if m + t * s < 0:
        return NOT_SUPPORTED, m, s, t
    return NOT_RESOLVED, m, s, t


def steady_heights(flux: np.ndarray, flux_err: np.ndarray, Q: float, Q_err: float,
                   n_blocks: int, alpha: float = FLUX_ALPHA) -> dict[str, Any]:
    """Whether a flux measured at every height equals its reference within the noise.

    The study passes the grains crossing each height per second against the
    grains leaving per second (``flux_kind = "number"``); any flux and its
    reference in one unit work (``integral v dx`` against Q, say). The pull
    of each row, ``(flux - Q) / sqrt(flux_err^2 + Q_err^2)``, against
    the Student quantile for ``n_blocks - 1`` degrees of freedom at the
    Bonferroni level ``alpha / (2 rows)`` (a ``alpha`` chance that a steady
    flow fails somewhere). Returns the rows used, the largest ``|pull|``, the
    threshold, and ``passed``.
    """
    f, e = np.asarray(flux, dtype=float), np.asarray(flux_err, dtype=float)
    ok = np.isfinite(f) & np.isfinite(e) & (e > 0)
    n = int(ok.sum())
    if n == 0 or n_blocks < 2 or not _finite(Q, Q_err):
        return {"rows": n, "max_pull": math.nan, "threshold": math.nan, "passed": False,
                "pull": np.full(f.shape, math.nan)}
    pull = np.full(f.shape, math.nan)
    pull[ok] = (f[ok] - Q) / np.hypot(e[ok], Q_err)
    thr = _t_quantile(1.0 - alpha / (2 * n), n_blocks - 1)
    worst = float(np.nanmax(np.abs(pull)))
    return {"rows": n, "max_pull": worst, "threshold": thr, "passed": worst <= thr,
            "pull": pull}


def dem_b_trend(z: np.ndarray, b: np.ndarray, b_err: np.ndarray) -> tuple[float, float, float]:
    """Weighted straight line through ``b(z)``.

    Returns the slope, its standard error, and the reduced chi-square of a
    constant ``b`` (how far the rows are from one b; 1 = within errors).
    """
    z, b, b_err = (np.asarray(v, dtype=float) for v in (z, b, b_err))
    ok = np.isfinite(b) & np.isfinite(b_err) & (b_err > 0)
    z, b, b_err = z[ok], b[ok], b_err[ok]
    if b.size == 0:
        return math.nan, math.nan, math.nan
    w = 1.0 / b_err**2
    mean = float(np.sum(w * b) / np.sum(w))
    chi2 = float(np.sum(w * (b - mean) ** 2) / max(b.size - 1, 1))
    if b.size < 3:
        return math.nan, math.nan, chi2
    coef, cov = np.polyfit(z, b, 1, w=np.sqrt(w), cov="unscaled")
    return float(coef[0]), float(math.sqrt(cov[0, 0])), chi2


# -- the claims ---------------------------------------------------------------------
@dataclass(frozen=True)
class Claim:
    """A claim of the paper: what the paper says, what the DEM measured, the test, the verdict."""

    claim: str
    paper: str
    measured: str
    test: str
    verdict: str


def claims(g: dict[str, Any]) -> list[Claim]:
    """The paper's claims against the DEM numbers ``g`` (``res.dem``)."""
    d = g["d"]
    out = []
    # 1. b(z) rises with height near the orifice
    slope, slope_err, chi2 = dem_b_trend(g["rows"] / d, g["b"] / d, g["b_err"] / d)
    slope_err *= math.sqrt(max(chi2, 1.0)) if _finite(chi2) else math.nan
    rows = g["rows"] / d
    out.append(Claim(
        "b(z) rises with height near the orifice", "1.3d at z = 9.1d to 2.3d at 29.1d "
        "(+0.5d per 10d)",
        f"slope {fmt(10 * slope, 10 * slope_err)} d per 10d over z = {rows.min():.1f}d .. "
        f"{rows.max():.1f}d (kinematic b per row, each row's own flux)",
        f"weighted line through b(z) (error scaled by sqrt of its reduced chi-square "
        f"{chi2:.2g} when above 1): supported if slope > {SIGMAS:g} SE; not supported if "
        f"slope + {SIGMAS:g} SE < half the paper's rise",
        verdict_effect(slope, slope_err, PAPER_B_SLOPE)))
    # 2. b from <x^2>_v
    out.append(Claim(
        "b from the slope of <x^2>_v agrees with the fitted b near the orifice",
        "about 1.9d", f"{fmt(g['b_var'], g['b_var_err'], d)}d against the kinematic fits' "
        f"weighted mean {fmt(g['b_near'], g['b_near_err'], d)}d (rows z <= 12d)",
        f"not supported if they differ by more than {SIGMAS:g} combined SE; supported if "
        f"they agree and {SIGMAS:g} SE <= {100 * B_RESOLUTION:.0f} % of b",
        verdict_agree(g["b_var"], g["b_var_err"], g["b_near"], g["b_near_err"])))
    # 3. particle diffusion far below the void model's
    pe = g.get("peclet")
    if pe is not None:
        bound = {"lower": "upper", "upper": "lower"}.get(pe.get("bound", ""), "")
        measured = (f"Pe_x = {fmt(pe['Pe_x'], pe['Pe_x_err'])}, w_x = b_p/b = "
                    f"{fmt(pe['w_x'], pe['w_x_err'])}"
                    + (f" (Pe_x only an {pe['bound']} bound: not diffusive over the lags)"
                       if pe.get("bound") else ""))
        verdict = verdict_below(pe["w_x"], pe["w_x_err"], W_FAR_BELOW, bound)
    else:
        measured = f"not measured: {g.get('peclet_error', 'no diffusion estimate')}"
        verdict = NOT_RESOLVED
    out.append(Claim(
        "particle diffusion far below the void model's (Pe >> 1)",
        "Pe_x about 320, w = 1/600 (void model: w = 1)", measured,
        f"supported if w_x + {SIGMAS:g} SE < {W_FAR_BELOW:g}; not supported if "
        f"w_x - {SIGMAS:g} SE > {W_FAR_BELOW:g}", verdict))
    # 4. discharge rises with the hopper angle
    q0, q0e = g["Q_angle"][0], g["Q_angle_err"][0]
    q1, q1e = g["Q_angle"][-1], g["Q_angle_err"][-1]
    gain = q1 / q0 - 1.0
    gain_err = (q1 / q0) * math.hypot(q1e / q1, q0e / q0) if q0 > 0 and q1 > 0 else math.nan
    out.append(Claim(
        "discharge rises with the hopper angle", "60 deg about +33 % over the flat silo",
        f"{g['angles'][-1]:g} deg: {fmt(100 * gain, 100 * gain_err)} % over the flat silo",
        f"supported if the gain > {SIGMAS:g} SE; not supported if gain + {SIGMAS:g} SE < "
        f"half the paper's +33 %", verdict_effect(gain, gain_err, PAPER_ANGLE_GAIN)))
    # 5. Beverloo exponent
    bev = g.get("beverloo_k1")
    n, ne = (float(bev["n"]), float(bev["n_stderr"])) if bev is not None else (math.nan,) * 2
    widths = ", ".join(f"{w / d:g}" for w, ok in zip(g["W"], g["flowing"], strict=True) if ok)
    out.append(Claim(
        "Beverloo exponent (2-D: 3/2)", "1.48 with k = 1",
        f"n = {fmt(n, ne)} with k = 1 (flowing orifices W = {widths or 'none'} d)",
        f"not supported if abs(n - {BEVERLOO_N:g}) > {SIGMAS:g} SE; supported if it agrees and "
        f"SE <= {BEVERLOO_N_RESOLVED:g}", verdict_exponent(n, ne)))
    # 6. the conjecture: nonlinear with Phi from local b fits all heights better
    if g.get("phi_table") is not None:
        verdict, m, s, t = verdict_better(g["rmse_diff_blocks"])
        vs = g["v_star"]
        measured = (f"rms misfit over {len(g['all_rows'])} rows: constant b = "
                    f"{g['b_const'] / d:.2f}d {g['rmse_const'] / vs:.3f} v*, nonlinear "
                    f"(b* = {g['b_star'] / d:.2f}d) {g['rmse_nonlinear'] / vs:.3f} v*; "
                    f"difference per time block {fmt(m / vs, s / vs)} v*")
        test = (f"{len(g['rmse_diff_blocks'])} time blocks: supported if the mean difference "
                f"(constant minus nonlinear) > t SE (t = {t:.2f}, 95 %); not supported if "
                f"< -t SE; else within the noise")
    else:
        verdict = NOT_RESOLVED
        measured = f"Phi not estimated: {g.get('phi_error', '')}"
        test = "needs Phi from local b"
    out.append(Claim("nonlinear model with Phi from local b fits all heights better than one "
                     "constant b", "proposed (conjecture)", measured, test, verdict))
    return out


# -- the markdown and the figure ------------------------------------------------------
def _table(rows: list[dict[str, str]]) -> str:
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(r[c].replace("|", "/") for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def dem_section(res: Any) -> str:
    """Markdown of the DEM section (the caller adds the ``##`` heading); writes its figure.

    Every statement of a finding is computed from ``res.dem``: the steady
    state (each run's drift, the flux at every height), the plug, and one row
    per claim of the paper with its test and verdict (:func:`claims`).
    """
    g = res.dem
    if not g:
        return ""
    if "skipped" in g:
        return f"Skipped: {g['skipped']}.\n"
    d = g["d"]
    a = g["silo_attrs"]
    st = g["settings"]
    text = [
        f"The `dem` backend (LAMMPS `gran/hooke/history`, 2-D disks of 0.9-1.1 d, friction "
        f"{a['dem_friction']:g}, k_n = {a['dem_k_n']:.3g} mg/d, dt = {a['dem_dt']:g} tau) in a "
        f"silo L = {g['L'] / d:g}d wide with a W = {g['W_silo'] / d:g}d orifice "
        f"({a['dem_grains']} disks, filled to {a['dem_fill_height'] / d:.0f}d, window up to "
        f"{st['top']:g}d), a {', '.join(f'{t:g}' for t in st['angles'])} degree hopper of the "
        f"same width and orifice, and silos {g['series_L'] / d:g}d wide with orifices "
        f"{', '.join(f'{w / d:g}' for w in g['W'])} d. Warm-up {st['warmup']:g} s, recorded "
        f"{st['duration']:g} s (silo), {st['hopper_duration']:g} s (hopper), "
        f"{st['flow_duration']:g} s (series); {g['wall_s']:.0f} s of wall time"
        f"{_cpu_text(g)}. Nothing about "
        f"the flow is imposed: Q = {fmt(g['Q'], g['Q_err'], 1e-4)} cm2/s is measured (grain "
        f"area flux over the bulk packing {a['dem_packing_fraction']:.3f}). Fields on 1.6d "
        f"cells; fits use each row's own flux (`flow_rate=\"{g['flux_used']}\"`).\n",
    ]
    text.append("**Steady state.** " + _steady_text(g) + "\n")
    text.append(_table([{"claim of the paper": c.claim, "paper": c.paper, "DEM": c.measured,
                         "test": c.test, "verdict": f"**{c.verdict}**"} for c in claims(g)])
                + "\n")
    counts = {v: sum(c.verdict == v for c in claims(g)) for v in VERDICTS}
    text.append(", ".join(f"{n} {v}" for v, n in counts.items()) + ".\n")
    bev = g.get("beverloo_k1")
    if bev is not None:
        unit = math.sqrt(9.81 * d**3)
        text.append(f"Magnitude: with k = 1 the Beverloo prefactor is "
                    f"{fmt(float(bev['C']) / unit, float(bev['C_stderr']) / unit)} in units "
                    f"of sqrt(g d^3) (Q = C sqrt(g) (W - kd)^n); 2-D literature: C about "
                    f"0.5-1.2 (tests/dem/test_dem_discharge.py).\n")
    if g.get("warnings"):
        text.append("Backend warnings: " + "; ".join(g["warnings"]) + "\n")
    path = _figure(g, Path(res.outdir) / "figures" / "dem_claims.png")
    if path is not None:
        text.append(f"Figure: `figures/{path.name}` (b(z) near the orifice; the flux at every "
                    "height over its reference; Q against W; the silo's flux against time).\n")
    return "\n".join(text)


def _steady_text(g: dict[str, Any]) -> str:
    parts = []
    for key, (dr, de, ok, clog) in g["steady"].items():
        state = "clogged" if clog else ("steady" if ok else "NOT steady")
        parts.append(f"{key} {fmt(100 * dr, 100 * de)} % ({state})")
    ref, ref_err = _flux_ref(g)
    chk = steady_heights(g["flux_mean"], g["flux_err"], ref, ref_err, g["n_blocks"])
    z = np.asarray(g["flux_z"], dtype=float) / g["d"]
    span = f"{z.min():.1f}d to {z.max():.1f}d" if z.size else "none"
    if g.get("flux_kind") == "number":
        what, unit = ("the grains crossing each height per second (from the grains' "
                      "frame-to-frame steps)", "J")
        against = "J, the grains leaving through the orifice per second,"
    else:
        what, unit, against = "the flux integral v dx", "Q", "Q"
    flux = (f"{what} equal {against} within their noise at every one of {chk['rows']} "
            f"heights ({span})" if chk["passed"] else
            f"{what} differ from {against} beyond their noise at some of {chk['rows']} "
            f"heights ({span})")
    vdx = g.get("vdx_range")
    extra = (f" (integral v dx at the bulk packing, for comparison: {vdx[0]:.2f} .. "
             f"{vdx[1]:.2f} Q; it differs where the packing is not the bulk's)"
             if vdx is not None and g.get("flux_kind") == "number" else "")
    after = {k: v for k, v in g.get("steady_after", {}).items() if _finite(v)}
    warm = _warmups(g)
    late = [k for k, v in after.items() if v > warm.get(k, math.inf)]
    reached = ("" if not after else
               "Each run's flux against time reached its recorded level (every later bin "
               "within the noise of the recording's other blocks: Student t, Bonferroni 5 % "
               "per run) after " + ", ".join(f"{k} {v:.2f} s" for k, v in after.items())
               + " from the opening, against warm-ups of "
               + ", ".join(f"{v:g} s ({k})" for k, v in _warmup_names(g).items()) + ": "
               + (f"later than the warm-up in {', '.join(late)} (one outlying recorded "
                  "block is enough). " if late else "all within the warm-up. "))
    return (f"Flux drift over each recording (a line through its blocks; steady if within 3 SE "
            f"of 0): {', '.join(parts)}. {reached}In the silo {flux}: largest |pull| "
            f"{chk['max_pull']:.2f} against the threshold {chk['threshold']:.2f} (Student t "
            f"over {g['n_blocks']} time blocks, Bonferroni {100 * FLUX_ALPHA:g} % "
            f"family-wise); {g['flux_near']:.2f} {unit} in the lowest row checked, "
            f"{g['flux_far'][0]:.2f} .. {g['flux_far'][1]:.2f} {unit} above 10d{extra}. "
            f"The 1.6d cells "
            f"at z2 = 29.1d: v to {100 * g.get('cell_rel_err_z2', math.nan):.1f} % of the "
            f"row's peak (median block SE). Plug: at "
            f"z = {g['settings']['plug'][0]:g}d the wall cells move at "
            f"{g['plug_ratio']:.2f} of the fastest.")


def _warmups(g: dict[str, Any]) -> dict[str, float]:
    """The warm-up (s) of each run of the section."""
    st = g["settings"]
    return {k: float(st["warmup"] if k == "silo" or k.startswith("hopper")
                     else st.get("flow_warmup", st["warmup"])) for k in g["steady"]}


def _warmup_names(g: dict[str, Any]) -> dict[str, float]:
    st = g["settings"]
    return {"silo and hopper": float(st["warmup"]),
            "series": float(st.get("flow_warmup", st["warmup"]))}


def _cpu_text(g: dict[str, Any]) -> str:
    cpu = g.get("cpu_s")
    if not cpu:
        return ""
    worst = max(cpu, key=cpu.get)
    return (f", {sum(cpu.values()):.0f} s of CPU in the runs (the longest, {worst}: "
            f"{cpu[worst]:.0f} s)")


def _flux_ref(g: dict[str, Any]) -> tuple[float, float]:
    """What the flux at every height is checked against: J (number flux) or Q."""
    if g.get("flux_kind") == "number":
        return float(g["flux_ref"]), float(g["flux_ref_err"])
    return float(g["Q"]), float(g["Q_err"])


def _figure(g: dict[str, Any], path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from granflow.core._files import atomic_path

    d = g["d"]
    fig, ax = plt.subplots(2, 2, figsize=(10.0, 7.5), layout="constrained")
    a, b, c, e = ax.ravel()
    a.errorbar(g["rows"] / d, g["b"] / d, g["b_err"] / d, fmt="o")
    a.set(xlabel="z / d", ylabel="kinematic b / d", title="b(z) near the orifice")
    z = g["flux_z"] / d
    ref, _ = _flux_ref(g)
    unit = "J" if g.get("flux_kind") == "number" else "Q"
    b.fill_between(z, (g["flux_mean"] - 2 * g["flux_err"]) / ref,
                   (g["flux_mean"] + 2 * g["flux_err"]) / ref, alpha=0.3, label="+- 2 SE")
    b.plot(z, g["flux_mean"] / ref, "-",
           label="grains crossing / J" if unit == "J" else "integral v dx / Q")
    b.axhline(1.0, color="0.4", ls="--")
    b.set(xlabel="z / d", ylabel=f"flux / {unit}", title="steady at every height?")
    b.legend(fontsize="small")
    ok = np.asarray(g["flowing"], dtype=bool)
    c.errorbar(g["W"][ok] / d, g["Q_W"][ok], g["Q_W_err"][ok], fmt="o", label="DEM")
    bev = g.get("beverloo_k1")
    if bev is not None and ok.any():
        ww = np.linspace(g["W"][ok].min() / d, g["W"][ok].max() / d, 50)
        n = float(bev["n"])
        c.plot(ww, float(bev["C"]) * np.clip(ww - 1.0, 1e-9, None) ** n, "-",
               label=f"k = 1, n = {n:.2f}")
    c.set(xlabel="W / d", ylabel="Q [m$^2$ s$^{-1}$]", title="flow rate against orifice")
    c.legend(fontsize="small")
    a_s = g["silo_attrs"]
    t = np.asarray(a_s.get("dem_flux_time", []), dtype=float)
    if t.size:
        e.plot(t, np.asarray(a_s["dem_flux_history"]), "o-")
        e.axvline(float(a_s["dem_flux_time"][-1]) - float(g["settings"]["duration"])
                  + 0.5 * (t[1] - t[0]) if t.size > 1 else 0.0, color="0.5", ls=":",
                  label="recording starts")
        e.legend(fontsize="small")
    e.set(xlabel="time since the orifice opened [s]", ylabel="grains per s",
          title="silo discharge against time")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
