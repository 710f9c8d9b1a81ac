"""Bring your own data: a LAMMPS dump in d and tau, a PIV grid in mm, read into SI.
================================================================================

Writes two small files as other software would (a LAMMPS ``dump custom``
text file of grains falling freely in reduced units, lengths in grain
diameters ``d`` and times in ``tau = sqrt(d / g)``, and a PIV vector grid in
mm and mm/s with noisy, slightly negative stagnant cells), reads them with
:func:`granflow.analysis.readers.read_lammps_dump` and
:func:`granflow.analysis.readers.read_piv` into SI datasets, and checks the
units: the free fall gives back g = 9.81 m s-2, and the PIV flux per row
``integral v dx`` is the one written.

Usage::

    python examples/your_own_data.py [--quick] [-o OUTDIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

import granflow
from granflow.analysis.readers import read_lammps_dump, read_piv

D = 3e-3  # grain diameter (m)


def write_dump(path: Path, frames: int) -> None:
    """What LAMMPS writes for ``dump 1 all custom 100 file id type x y`` (units lj, g = 1)."""
    dt, every = 1e-3, 100
    x0 = np.array([-6.0, -2.0, 2.0, 6.0])
    y0 = np.array([30.0, 34.0, 38.0, 42.0])
    lines = []
    for k in range(frames):
        t = k * every * dt
        lines += ["ITEM: TIMESTEP", str(k * every), "ITEM: NUMBER OF ATOMS", str(x0.size),
                  "ITEM: BOX BOUNDS ff ff pp", "-1.5e+01 1.5e+01", "0.0e+00 6.0e+01",
                  "-5.0e-01 5.0e-01", "ITEM: ATOMS id type x y"]
        lines += [f"{i + 1} 1 {x:g} {y - 0.5 * t**2:g}" for i, (x, y) in enumerate(zip(x0, y0))]
    path.write_text("\n".join(lines) + "\n")


def write_piv(path: Path, rng: np.random.Generator) -> np.ndarray:
    """A PIV grid (mm, mm/s): a Gaussian downward flow, noise, header and comment lines."""
    xs = np.linspace(-40.0, 40.0, 41)
    zs = np.linspace(10.0, 100.0, 10)
    rows = ["# PIV export: x, z in mm; u, v in mm/s (v downward)",
            "x [mm], z [mm], u [mm/s], v [mm/s], v_std [mm/s], count"]
    flux = []
    for z in zs:
        width = np.sqrt(2 * 1.3 * 3.0 * z)  # spreading as in the kinematic model (mm)
        v = 20.0 * np.exp(-(xs**2) / (2 * width**2)) + rng.normal(0.0, 0.2, xs.size)
        flux.append(np.trapezoid(v, xs))
        rows += [f"{x:g}, {z:g}, 0, {vi:.4f}, 1.5, 60" for x, vi in zip(xs, v)]
    path.write_text("\n".join(rows) + "\n")
    return np.array(flux)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames")
    parser.add_argument("-o", "--outdir", default=None, help="folder (default: a temporary one)")
    args = parser.parse_args()
    scene = granflow.Scene(granflow.Silo(30 * D, 5 * D, 60 * D), D, 1e-4,
                           observables=("tracks",))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.outdir or tmp)
        out.mkdir(parents=True, exist_ok=True)
        write_dump(out / "fall.dump", frames=11 if args.quick else 41)
        tracks = read_lammps_dump(out / "fall.dump", scene=scene, dt=1e-3,
                                  units={"length": "d", "time": "tau"})
        t = tracks["time"].values
        g = [-2 * np.polyfit(t, tracks["z"].sel(particle=p).values, 2)[0]
             for p in tracks["particle"].values]
        print(f"fall.dump: {tracks.sizes['particle']} grains, {t.size} frames, "
              f"time in s (from {tracks['time'].attrs['granflow_original_units']}), "
              f"positions in m (from {tracks['z'].attrs['granflow_original_units']})")
        print(f"  g from the free fall: {np.mean(g):.4f} m s-2 (the d/tau units assume 9.81)")
        flux_mm = write_piv(out / "piv.csv", np.random.default_rng(1))
        field = read_piv(out / "piv.csv", scene=scene,
                         units={"length": "mm", "velocity": "mm s-1"})
        v = field["v"].values
        flux = np.trapezoid(v, field["x"].values, axis=1)
        print(f"piv.csv: field {dict(field.sizes)}, v from {v.min():.2e} to {v.max():.2e} "
              f"m s-1 ({int((v < 0).sum())} measured cells below zero are kept)")
        print(f"  flux per row: {flux.mean():.4e} m2 s-1 (written: {flux_mm.mean() * 1e-6:.4e})")
        path = granflow.to_netcdf(field, out / "piv.nc")
        print(f"  archived as {path.name}: {granflow.open_dataset(path).sizes['x']} x cells")


if __name__ == "__main__":
    main()
