"""The DEM section of the study report: each claim of the paper against the DEM, with a verdict.

:func:`dem_section` writes the section's markdown (without its ``##``
heading, which the report adds) and its figure ``figures/dem_claims.png``
(:mod:`granflow.workflows.study._dem_figure`): the steady state, then one row
per claim of the paper. :func:`claims` (:mod:`granflow.workflows.study._dem_claims`)
turns the numbers that :func:`granflow.workflows.study.dem.run_dem` measured
(``res.dem``) into one :class:`Claim` per claim of the paper; every verdict --
``"supported"``, ``"not supported"`` or ``"not resolved"`` -- comes from a
stated test on those numbers (the ``verdict_*`` functions of
:mod:`granflow.workflows.study._dem_verdicts`), never from fixed text.
:func:`steady_heights` is the steady-state check (the flux at every height
within its noise). All of these stay importable from here.

The paper's numbers the tests measure against (PHYSICS.md, "What the paper
reports"): kinematic b from 1.3 d at z1 = 9.1 d to 2.3 d at z2 = 29.1 d;
b from ``<x^2>_v`` about 1.9 d; Pe_x about 320 (w = b_p / b about 1/600,
against w = 1 for the void model); the 60 degree hopper about 33 % above the
flat silo; Beverloo exponent 1.48 with k = 1 (2-D Beverloo: 3/2).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from granflow.workflows.study._dem_claims import Claim, claims
from granflow.workflows.study._dem_figure import _figure
from granflow.workflows.study._dem_verdicts import (
    B_RESOLUTION,
    BEVERLOO_N,
    BEVERLOO_N_RESOLVED,
    FLUX_ALPHA,
    NOT_RESOLVED,
    NOT_SUPPORTED,
    PAPER_ANGLE_GAIN,
    PAPER_B_SLOPE,
    SIGMAS,
    SUPPORTED,
    VERDICTS,
    W_FAR_BELOW,
    _finite,
    _flux_ref,
    dem_b_trend,
    fmt,
    steady_heights,
    verdict_agree,
    verdict_below,
    verdict_better,
    verdict_effect,
    verdict_exponent,
)

# the tests, the claims and their constants live in _dem_verdicts and _dem_claims and stay
# importable from here
__all__ = [
    "BEVERLOO_N",
    "BEVERLOO_N_RESOLVED",
    "B_RESOLUTION",
    "FLUX_ALPHA",
    "NOT_RESOLVED",
    "NOT_SUPPORTED",
    "PAPER_ANGLE_GAIN",
    "PAPER_B_SLOPE",
    "SIGMAS",
    "SUPPORTED",
    "VERDICTS",
    "W_FAR_BELOW",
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
