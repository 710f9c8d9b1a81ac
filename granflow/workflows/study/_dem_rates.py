"""The DEM section's flow rates and steady state of each run.

:func:`_flow_rates` collects the flow rate against the orifice width (with the
Beverloo fits) and against the hopper angle, and each run's steady-state
diagnostics (drift, :func:`steady_after`, cost); :func:`steady_after` finds when
a run's flux history reached its recorded level.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import xarray as xr

from granflow.exceptions import GranflowError, GranflowWarning
from granflow.workflows.study._dem_settings import _by_key
from granflow.workflows.study.config import StudyResult

__all__ = ["STEADY_ALPHA", "steady_after"]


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
