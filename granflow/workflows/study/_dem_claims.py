"""The paper's claims against the DEM: one :class:`Claim` per claim, with its verdict.

:func:`claims` turns the numbers that :func:`granflow.workflows.study.dem.run_dem`
measured (``res.dem``) into one :class:`Claim` per claim of the paper; every
verdict comes from a stated test on those numbers
(:mod:`granflow.workflows.study._dem_verdicts`), never from fixed text.
Re-exported by :mod:`granflow.workflows.study.dem_report`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from granflow.workflows.study._dem_verdicts import (
    B_RESOLUTION,
    BEVERLOO_N,
    BEVERLOO_N_RESOLVED,
    NOT_RESOLVED,
    PAPER_ANGLE_GAIN,
    PAPER_B_SLOPE,
    SIGMAS,
    W_FAR_BELOW,
    _finite,
    dem_b_trend,
    fmt,
    verdict_agree,
    verdict_below,
    verdict_better,
    verdict_effect,
    verdict_exponent,
)

__all__ = ["Claim", "claims"]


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
