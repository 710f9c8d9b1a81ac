"""The tests behind the DEM section's verdicts: each a stated rule on measured numbers.

The ``verdict_*`` functions give ``"supported"``, ``"not supported"`` or
``"not resolved"`` (:data:`VERDICTS`) from a value, its standard error and
what the paper says; :func:`steady_heights` is the steady-state check (the
flux at every height within its noise); :func:`dem_b_trend` the weighted
line through b(z); :func:`fmt` writes ``value +- err``. Used by
:mod:`granflow.workflows.study._dem_claims` and re-exported by
:mod:`granflow.workflows.study.dem_report`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "B_RESOLUTION",
    "BEVERLOO_N",
    "BEVERLOO_N_RESOLVED",
    "FLUX_ALPHA",
    "NOT_RESOLVED",
    "NOT_SUPPORTED",
    "PAPER_ANGLE_GAIN",
    "PAPER_B_SLOPE",
    "SIGMAS",
    "SUPPORTED",
    "VERDICTS",
    "W_FAR_BELOW",
    "dem_b_trend",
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


def _flux_ref(g: dict[str, Any]) -> tuple[float, float]:
    """What the flux at every height is checked against: J (number flux) or Q."""
    if g.get("flux_kind") == "number":
        return float(g["flux_ref"]), float(g["flux_ref_err"])
    return float(g["Q"]), float(g["Q_err"])
