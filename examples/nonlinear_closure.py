"""The nonlinear closure b = b* Phi(v/v*): a height-dependent kinematic b from one b*.
===================================================================================

Makes "data" with the ``nonlinear`` backend and the paper-like closure
:func:`granflow.closures.rise_fall` (local b rising to about 3.4 b* with
v/v*, then falling), on 1.6 d cells with 2 % noise; fits the linear
Kinematic Model's ``b`` at ``z1 = 9.1 d`` and ``z2 = 29.1 d`` (it changes
with height, as in the paper) and the nonlinear model's ``b_star`` (one value
fits both); and measures Phi back from the data's local b
(:func:`granflow.metrics.phi_estimate`). The closure and b* are inputs, so
their recovery checks the pipeline.

Usage::

    python examples/nonlinear_closure.py [--quick]
"""

from __future__ import annotations

import argparse

import numpy as np

import granflow
from granflow import closures, metrics
from granflow.core.presets import CHOI2005, choi2005

D = CHOI2005["grain_diameter"]


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="two heights only")
    args = parser.parse_args()
    rng = np.random.default_rng(3)
    phi = closures.rise_fall()
    z1, z2 = CHOI2005["z1"], CHOI2005["z2"]
    heights = (z1, z2) if args.quick else tuple(np.unique(np.round(
        np.r_[z1, z2, np.arange(2, 40, 2) * D], 9)))
    scene = choi2005("silo", heights=heights)
    truth = granflow.solve(scene, model="nonlinear", b_star=1.3 * D, phi=phi)
    cell = 1.6 * D
    half = 0.5 * scene.geometry.width
    x = -half + (np.arange(int(round(2 * half / cell))) + 0.5) * cell
    v = truth["v"].interp(x=x).transpose("z", "x").values
    u = truth["u"].interp(x=x).transpose("z", "x").values
    noise = 1 + 0.02 * rng.standard_normal(v.shape)
    data = granflow.field_dataset(x, truth["z"].values, np.clip(v * noise, 0, None), u * noise,
                                  scene=scene)
    kin = granflow.fit_b(data, [z1, z2], model="kinematic")
    non = granflow.fit_b(data, [z1, z2], model="nonlinear", phi=phi)
    print("kinematic b at z1, z2 [d]:", np.round(kin["b"].values / D, 2),
          " rms residual [m/s]:", np.round(kin["rmse"].values, 5))
    print("nonlinear b* at z1, z2 [d]:", np.round(non["b"].values / D, 2),
          " rms residual [m/s]:", np.round(non["rmse"].values, 5), "(input b* = 1.3 d)")
    table = metrics.phi_estimate(data, bins=6, b_star=1.3 * D)
    print("Phi measured from local b against the input closure:")
    for s, p in zip(table["s"].values, table["phi"].values, strict=True):
        print(f"  v/v* = {s:5.2f}: measured {p:5.2f}, input {float(phi(np.array([s]))[0]):5.2f}")


if __name__ == "__main__":
    main()
