"""Kinematic profiles in the paper's hoppers and what the fitted b does with the angle.
====================================================================================

For the silo (W = 16 mm) and the hoppers (W = 18 mm, 30/45/60 degrees) this
solves the Kinematic Model with ``b = 1.3 d``, bins it on the paper's
``1.6 d`` cells with 2 % noise (a stand-in for a measurement), fits ``b`` at
``z1 = 9.1 d`` and ``z2 = 29.1 d`` with :func:`granflow.fit_b`, predicts
``z2`` from the ``z1`` fit with :func:`granflow.predict`, and reports
``<x^2>_v`` and ``b`` from its slope (:func:`granflow.metrics.b_from_variance`).
With a constant b imposed, every fit must give back 1.3 d: a check of the
fitting pipeline, not a physical result. Writes ``hoppers.png``.

Usage::

    python examples/hoppers.py [--quick] [-o OUTDIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import granflow
from granflow import metrics, plots
from granflow.core.presets import CHOI2005, choi2005

D = CHOI2005["grain_diameter"]


def measured(scene: granflow.Scene, b: float, rng: np.random.Generator) -> granflow.Scene:
    """A noisy field on 1.6 d cell centres from the Kinematic Model (m, m/s)."""
    cell = 1.6 * D
    half = 0.5 * scene.geometry.width
    x = -half + (np.arange(int(round(2 * half / cell))) + 0.5) * cell
    z = np.array([CHOI2005["z1"], CHOI2005["z2"]] + list(np.arange(1, 25) * cell))
    z = np.unique(np.round(z, 9))
    model = granflow.solve(scene.replace(heights=tuple(z)), model="kinematic", b=b)
    v = np.array([np.interp(x, model["x"].values, np.nan_to_num(row), left=np.nan,
                            right=np.nan) for row in model["v"].transpose("z", "x").values])
    inside = np.isfinite(model["v"].interp(x=x).transpose("z", "x").values)
    v = np.where(inside, v * (1 + 0.02 * rng.standard_normal(v.shape)), np.nan)
    return granflow.field_dataset(x, z, np.clip(v, 0, None), scene=scene)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="two geometries only")
    parser.add_argument("-o", "--outdir", default=".", help="folder for hoppers.png")
    args = parser.parse_args()
    rng = np.random.default_rng(2005)
    cases = [("silo", 0.0)] + [("hopper", a)
                               for a in ((45.0,) if args.quick else (30.0, 45.0, 60.0))]
    z1, z2 = CHOI2005["z1"], CHOI2005["z2"]
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5 * len(cases), 4), layout="constrained")
    axes = fig.subplots(1, len(cases))
    print(f"{'geometry':<14} {'b(z1)/d':>8} {'b(z2)/d':>8} {'b(<x2>)/d':>10}")
    for ax, (kind, angle) in zip(np.atleast_1d(axes), cases, strict=True):
        scene = choi2005(kind, angle=angle)
        ds = measured(scene, 1.3 * D, rng)
        fit = granflow.fit_b(ds, [z1, z2])
        bv = metrics.b_from_variance(ds, 30 * D)
        plots.plot_profiles(ds, [z1, z2], fit=fit, predict=True, ax=ax)
        label = "silo" if kind == "silo" else f"hopper {angle:g} deg"
        ax.set_title(label)
        b1, b2 = fit["b"].values / D
        print(f"{label:<14} {b1:>8.2f} {b2:>8.2f} {float(bv['b']) / D:>10.2f}")
    out = Path(args.outdir) / "hoppers.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    print(f"figure: {out}")


if __name__ == "__main__":
    main()
