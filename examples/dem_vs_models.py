"""DEM as ground truth: what the kinematic, nonlinear and Beverloo models get right and wrong.
===========================================================================================

Runs the ``dem`` backend (LAMMPS; ``pip install granflow[dem]``) in 2-D silos
and hoppers of 3 mm disks and measures, from the DEM's own tracks and
discharge:

1. a silo (L = 30 d, W = 6 d): the mean-flow field on 1.6 d cells, the
   kinematic ``b(z)`` fitted row by row (:func:`granflow.fit_b`), the
   speed-weighted variance ``<x^2>_v`` and the ``b`` from its slope, local
   ``b = u / (dv/dx)`` against ``v/v*``, the closure ``Phi`` estimated from it
   (:func:`granflow.metrics.phi_estimate`), and the nonlinear model with that
   ``Phi`` against a constant ``b``, both fitted jointly to all rows;
2. the flow rate against the orifice width (4 widths) with a Beverloo fit
   whose exponent is *predicted* by the DEM, not assumed;
3. the flow rate against the hopper angle.

The scene's ``flow_rate`` is replaced by the DEM's measured bulk flux before
fitting (the DEM's discharge is a result). Every number printed is measured
here; the closing lines say where each model fails. ``--quick`` (about 3
minutes on one core) shortens the records; the full run takes about 6-10
minutes.

Usage::

    python examples/dem_vs_models.py [--quick] [--outdir DIR]

Not executed when the documentation is built (it takes minutes of LAMMPS).
Measured in a full run on the 2-core development machine (2026-12-14): in
the 30 d silo with a 6 d orifice (1,264 disks) Q = 45 +- 1.5 cm^2/s; the
kinematic b(z) between 4 and 23 d lies between 2.7 and 3.3 d and does not
rise with height as the paper's does; b from the slope of ``<x^2>_v`` is
2.25 d; Beverloo with k = 1 gives the exponent n = 1.78 +- 0.10 (k free:
1.9 +- 1.1, unconstrained by four orifices); a 60 degree hopper drains
1.54 +- 0.07 times faster than the flat silo (the paper: about 1.33).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

import granflow
from granflow import closures, metrics

D = 3e-3  # grain diameter (m)


def dem(scene: granflow.Scene, seed: int, duration: float, warmup: float):
    """One DEM run; the tracks and the scene with the measured bulk flux."""
    t0 = time.perf_counter()
    tracks = granflow.solve(scene, model="dem", seed=seed, warmup=warmup, duration=duration)
    a = tracks.attrs
    print(f"    {a['dem_grains']} disks, {time.perf_counter() - t0:.0f} s: J = "
          f"{a['dem_number_flux']:.4g} +- {a['dem_number_flux_err']:.2g} grains/s, "
          f"phi = {a['dem_packing_fraction']:.3f}, Q = {a['dem_flow_rate'] * 1e4:.3f} +- "
          f"{a['dem_flow_rate_err'] * 1e4:.2f} cm2/s"
          + ("  [CLOGGED: an arch stopped the flow]" if a["dem_clogged"] else ""))
    return tracks


def silo_study(quick: bool) -> dict:
    """Part 1: b(z), <x^2>_v, local b, Phi, nonlinear vs constant b."""
    print("1. silo L = 30 d, W = 6 d, window 30 d high (filled to 40 d)")
    scene = granflow.Scene(granflow.Silo(30 * D, 6 * D, 50 * D), D, 1e-3,
                           window=(-15 * D, 15 * D, 0.0, 30 * D), observables=("tracks",))
    tracks = dem(scene, 1, 0.1 if quick else 0.5, 0.05 if quick else 0.1)
    Q = tracks.attrs["dem_flow_rate"]
    a = tracks.attrs
    print(f"    discharge drift over the recording {100 * a['dem_flux_drift']:+.0f} +- "
          f"{100 * a['dem_flux_drift_err']:.0f} % ("
          + ("steady" if a["dem_steady"] else "NOT steady") + " within 3 standard errors; "
          "flux against time in dem_flux_time / dem_flux_history)")
    field = tracks.granflow.to_field(cell=1.6 * D)
    field.attrs.update(scene.replace(flow_rate=Q).to_attrs())
    z = field["z"].values
    rows = z[(z > 3 * D) & (z < 26 * D)][::2]
    flux = metrics.flux(field) / Q
    near = float(flux.isel(z=0))
    far = flux.sel(z=slice(10 * D, 26 * D))
    print(f"    bulk flux integral v dx / Q: {near:.2f} in the lowest cell row "
          f"(z = {z[0] / D:.1f} d), {float(far.min()):.2f} .. {float(far.max()):.2f} at "
          "10-26 d (1 = incompressible, Q from the exits over the bulk packing fraction)")
    kin = granflow.fit_b(field, list(rows), model="kinematic")
    print("    kinematic b(z) fitted per row:")
    for zz, b, e in zip(rows, kin["b"].values, kin["b_stderr"].values, strict=True):
        print(f"      z = {zz / D:5.1f} d: b = {b / D:5.2f} +- {e / D:4.2f} d")
    x2 = metrics.variance(field)
    bv = metrics.b_from_variance(field, 12 * D)
    print(f"    <x^2>_v at z = {rows[0] / D:.1f}, {rows[-1] / D:.1f} d: "
          f"{float(x2.sel(z=rows[0])) / D**2:.1f}, {float(x2.sel(z=rows[-1])) / D**2:.1f} d^2;"
          f" b from its slope below 12 d: {float(bv['b']) / D:.2f} d")
    lb = metrics.local_b(field)
    vstar = Q / scene.geometry.width
    s = (field["v"] / vstar).values.ravel()
    good = np.isfinite(lb.values.ravel()) & np.isfinite(s)
    print(f"    local b = u/(dv/dx) in {int(good.sum())} cells: median "
          f"{np.median(lb.values.ravel()[good]) / D:.2f} d, interquartile "
          f"{np.percentile(lb.values.ravel()[good], 25) / D:.2f}-"
          f"{np.percentile(lb.values.ravel()[good], 75) / D:.2f} d")
    const = granflow.fit_b(field, list(rows), model="kinematic", joint=True)
    rc = float(const["rmse"])
    print(f"    one constant b for all rows: b = {float(const['b']) / D:.2f} d, rms misfit "
          f"{rc / vstar:.3f} v*")
    rn = math.nan
    try:
        table = metrics.phi_estimate(field, bins=5)
        print("    Phi(v/v*) from local b (normalised by its mean):")
        for sv, p, e in zip(table["s"].values, table["phi"].values,
                            table["phi_stderr"].values, strict=True):
            print(f"      v/v* = {sv:5.2f}: Phi = {p:4.2f} +- {e:4.2f}")
        non = granflow.fit_b(field, list(rows), model="nonlinear", joint=True,
                             phi=closures.table(table))
        rn = float(non["rmse"])
        print(f"    nonlinear with the measured Phi: b* = {float(non['b']) / D:.2f} d, rms "
              f"misfit {rn / vstar:.3f} v*")
    except granflow.GranflowError as exc:
        print(f"    no nonlinear fit: {exc}")
    return {"rows": rows, "b": kin["b"].values, "b_err": kin["b_stderr"].values,
            "flux_near": near, "flux_far": (float(far.min()), float(far.max())),
            "const": rc, "non": rn, "bv": float(bv["b"]), "vstar": vstar}


def width_study(quick: bool) -> dict:
    """Part 2: Q(W) and the Beverloo fit with a free exponent."""
    widths = np.array([6.0, 7.0, 8.0, 10.0])
    print(f"2. flow rate against orifice width W = {widths.tolist()} d (silo L = 30 d, "
          "filled to 20 d)")
    Q, Qe, ok = [], [], []
    for i, w in enumerate(widths):
        scene = granflow.Scene(granflow.Silo(30 * D, w * D, 30 * D), D, 1e-3,
                               window=(-15 * D, 15 * D, 0.0, 10 * D), observables=("tracks",))
        a = dem(scene, 10 + i, 0.1 if quick else 0.3, 0.05).attrs
        Q.append(a["dem_flow_rate"])
        Qe.append(a["dem_flow_rate_err"])
        ok.append(not a["dem_clogged"] and a["dem_flow_rate"] > 0)
    Q, Qe, ok = np.array(Q), np.array(Qe), np.array(ok)
    fit = None
    if ok.sum() >= 4:
        fit = metrics.beverloo_fit(Q[ok], widths[ok] * D, D, dim=2, Q_err=Qe[ok])
        print(f"    Beverloo Q = C (W/d - k)^n: n = {float(fit['n']):.2f} +- "
              f"{float(fit['n_stderr']):.2f}, k = {float(fit['k']):.2f} +- "
              f"{float(fit['k_stderr']):.2f} (2-D Beverloo: n = 1.5; paper: 1.48 with k = 1)")
        fixed = metrics.beverloo_fit(Q[ok], widths[ok] * D, D, dim=2, k=1.0, Q_err=Qe[ok])
        n1, n1e = float(fixed["n"]), float(fixed["n_stderr"])
        print(f"    with k = 1 held: n = {n1:.2f} +- {n1e:.2f}")
    else:
        n1 = n1e = math.nan
        print("    fewer than 4 flowing orifices: no Beverloo fit")
    return {"W": widths, "Q": Q, "Q_err": Qe, "fit": fit, "ok": ok, "n_k1": n1, "n_k1_err": n1e}


def angle_study(quick: bool) -> dict:
    """Part 3: Q against the hopper angle (W = 6 d), the flat silo (angle 0) filled alike."""
    angles = [45.0, 60.0] if quick else [30.0, 45.0, 60.0]
    print(f"3. flow rate against hopper angle {angles} deg and the flat silo (L = 30 d, "
          "W = 6 d, all filled to 35 d)")
    Q, Qe = [], []
    for i, th in enumerate([0.0, *angles]):
        geom = (granflow.Silo(30 * D, 6 * D, 40 * D) if th == 0.0
                else granflow.Hopper(30 * D, 6 * D, th, 40 * D))
        scene = granflow.Scene(geom, D, 1e-3, window=(-15 * D, 15 * D, 0.0, 25 * D),
                               observables=("tracks",))
        a = dem(scene, 20 + i, 0.1 if quick else 0.3, 0.05).attrs
        Q.append(a["dem_flow_rate"])
        Qe.append(a["dem_flow_rate_err"])
    q0, e0 = Q[0], Qe[0]
    for th, q, e in zip(angles, Q[1:], Qe[1:], strict=True):
        r = q / q0
        re = r * math.hypot(e / q, e0 / q0)
        print(f"    theta = {th:4.0f} deg: Q / Q_silo = {r:.2f} +- {re:.2f} "
              "(paper, 3-D beads: rises with theta, about 1.33 at 60 deg)")
    return {"angle": np.array([0.0, *angles]), "Q": np.array(Q), "Q_err": np.array(Qe)}


def figure(one: dict, two: dict, three: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    ax[0].errorbar(one["rows"] / D, one["b"] / D, one["b_err"] / D, fmt="o")
    ax[0].set_xlabel("z / d")
    ax[0].set_ylabel("fitted b / d")
    ax[0].set_title("DEM silo: kinematic b(z)")
    ok = two["ok"]
    ax[1].errorbar(two["W"][ok], two["Q"][ok] * 1e4, two["Q_err"][ok] * 1e4, fmt="o")
    if two["fit"] is not None:
        w = np.linspace(two["W"].min(), two["W"].max(), 50)
        f = two["fit"]
        ax[1].plot(w, float(f["C"]) * np.clip(w - float(f["k"]), 0, None) ** float(f["n"]) * 1e4,
                   label=f"n = {float(f['n']):.2f}")
        ax[1].legend()
    ax[1].set_xlabel("W / d")
    ax[1].set_ylabel("Q (cm2/s)")
    ax[1].set_title("flow rate against orifice")
    ax[2].errorbar(three["angle"], three["Q"] * 1e4, three["Q_err"] * 1e4, fmt="o")
    ax[2].set_xlabel("hopper angle (deg; 0 = silo)")
    ax[2].set_ylabel("Q (cm2/s)")
    ax[2].set_title("W = 6 d")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "dem_vs_models.png", dpi=100)
    print(f"figure: {out / 'dem_vs_models.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter records (about 3 min)")
    parser.add_argument("--outdir", default="granflow-out")
    args = parser.parse_args()
    reason = granflow.models()["dem"].unavailable_reason()
    if reason is not None:
        print(f"skipped: {reason}")
        return
    t0 = time.perf_counter()
    one = silo_study(args.quick)
    two = width_study(args.quick)
    three = angle_study(args.quick)
    figure(one, two, three, Path(args.outdir))
    print("\nwhere each model fails (from the numbers above):")
    b, be, zr = one["b"] / D, one["b_err"] / D, one["rows"] / D
    w = 1 / be**2
    chi2 = float(np.sum(w * (b - np.sum(w * b) / np.sum(w)) ** 2) / (b.size - 1))
    coef, cov = np.polyfit(zr, b, 1, w=1 / be, cov="unscaled")
    slope, slope_err = 10 * coef[0], 10 * math.sqrt(cov[0, 0])
    if chi2 > 3:
        print(f"  - kinematic, constant b: the fitted b varies with height far beyond its errors "
              f"(reduced chi-square {chi2:.1f} against one b; slope {slope:+.2f} +- "
              f"{slope_err:.2f} d per 10 d), so no single b fits every height")
    else:
        print(f"  - kinematic, constant b: b(z) is constant within its errors here (reduced "
              f"chi-square {chi2:.1f}); the record is too short to say more")
    if math.isnan(one["non"]):
        print("  - nonlinear: not tested (the measured Phi was unusable, see above)")
    elif one["non"] < 0.9 * one["const"]:
        print(f"  - nonlinear with the DEM's Phi fits better than a constant b "
              f"({one['non'] / one['vstar']:.3f} vs {one['const'] / one['vstar']:.3f} v* rms)")
    elif one["non"] <= 1.1 * one["const"]:
        print(f"  - nonlinear with the DEM's Phi fits about as well as a constant b "
              f"({one['non'] / one['vstar']:.3f} vs {one['const'] / one['vstar']:.3f} v* rms, "
              "within 10 %): the measured Phi does not remove the misfit")
    else:
        print(f"  - nonlinear with the DEM's Phi does NOT beat a constant b "
              f"({one['non'] / one['vstar']:.3f} vs {one['const'] / one['vstar']:.3f} v* rms): "
              "a Phi binned from noisy local b does not capture the DEM's flow")
    lo, hi = one["flux_far"]
    print(f"  - both kinematic models take Q as input and assume incompressible flow "
          f"(integral v dx = Q at every height); in the DEM it is {one['flux_near']:.2f} Q at "
          f"the orifice row and {lo:.2f} .. {hi:.2f} Q at 10-26 d")
    fit = two["fit"]
    if fit is not None:
        n, ne = float(fit["n"]), float(fit["n_stderr"])
        if not 0 < ne <= 0.5:
            verdict = ("is not constrained by 4 widths (k and n are strongly correlated; "
                       "an error of 0 means the fit ran into a bound)")
        else:
            verdict = ("is consistent with" if abs(n - 1.5) <= 2 * ne else "differs from") + \
                " the 2-D value 1.5"
        print(f"  - Beverloo: the DEM exponent n = {n:.2f} +- {ne:.2f} with k free {verdict}; "
              f"with k = 1 held n = {two['n_k1']:.2f} +- {two['n_k1_err']:.2f}")
    rel = three["Q"][1:] / three["Q"][0]
    trend = "rises" if np.all(np.diff(np.r_[1.0, rel]) > 0) else "does not rise monotonically"
    print(f"  - hopper angle: Q {trend} with theta in this 2-D DEM (ratios "
          f"{np.round(rel, 2).tolist()}); no kinematic model predicts Q, it is their input")
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
