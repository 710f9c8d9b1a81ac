"""Flow rate against orifice width from spot-model tracks, with the Beverloo fit.
==============================================================================

Simulates the paper's silo at several orifice widths with the ``spot``
backend, bins each record on 1.6 d cells, measures the plug speed ``v*`` and
``Q = v* L`` (:func:`granflow.metrics.flow_rate`) and fits
``Q = C (W/d - k)^n`` (:func:`granflow.metrics.beverloo_fit`).

The synthetic experiment's flow rate is an input
(:func:`granflow.scenes.beverloo_flow_rate`: ``k = 0.94``, ``n = 1.5``), so
recovering it checks the measurement pipeline; it predicts nothing.

Usage::

    python examples/flow_rate.py [--quick]

Not executed when the documentation is built: even ``--quick`` simulates
four silos of about 11,000 grains (about 80 CPU seconds, most of it the
random packings). Output of ``--quick`` on the 2-core development machine
(2026-12-21)::

     W [mm]  Q measured  Q imposed  ratio
         12    0.002873   0.002755  1.043
         16    0.004817   0.004739  1.016
         20     0.00716   0.007053  1.015
         24    0.009831   0.009654  1.018
    Beverloo, k fitted: k = 0.35 +- 0.07, n = 1.66 +- 0.02 (imposed 0.94, 1.5)
    Beverloo, k = 1:    n = 1.45 (the paper: 1.48)

(``--quick`` records 0.03 s without a warm-up, so the fitted ``k`` and
``n`` are biased; the full run records 0.3 s after 0.05 s.)
"""

from __future__ import annotations

import argparse

import numpy as np

import granflow
from granflow import metrics
from granflow.analysis.tracks import to_field
from granflow.core.presets import beverloo_flow_rate, choi2005

D = 3.0e-3


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="very short records")
    args = parser.parse_args()
    duration, warmup = (0.03, 0.0) if args.quick else (0.3, 0.05)
    widths = np.array([0.012, 0.016, 0.020, 0.024])
    rates = []
    print(f"{'W [mm]':>7} {'Q measured':>11} {'Q imposed':>10} {'ratio':>6}")
    for i, W in enumerate(widths):
        scene = choi2005("silo", orifice=float(W), observables=("tracks",))
        tracks = granflow.solve(scene, model="spot", duration=duration, warmup=warmup,
                                seed=100 + i)
        field = to_field(tracks)
        plug = field.sel(z=slice(None, 160 * D))  # stay below the sparsely sampled top row
        Q = float(metrics.flow_rate(plug, rows=20)["Q"])
        Qin = beverloo_flow_rate(float(W), D)
        rates.append(Q)
        print(f"{W * 1e3:>7.0f} {Q:>11.4g} {Qin:>10.4g} {Q / Qin:>6.3f}")
    fit = metrics.beverloo_fit(np.array(rates), widths, D)
    fit1 = metrics.beverloo_fit(np.array(rates), widths, D, k=1.0)
    print(f"Beverloo, k fitted: k = {float(fit['k']):.2f} +- {float(fit['k_stderr']):.2f}, "
          f"n = {float(fit['n']):.2f} +- {float(fit['n_stderr']):.2f} (imposed 0.94, 1.5)")
    print(f"Beverloo, k = 1:    n = {float(fit1['n']):.2f} (the paper: 1.48)")


if __name__ == "__main__":
    main()
