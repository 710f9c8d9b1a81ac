"""Archive tracks and fields as CF netCDF and read them back exactly.
==================================================================

Simulates a short spot-model record of the paper's silo, bins it on 1.6 d
cells, writes both with :func:`granflow.to_netcdf`, reopens them with
:func:`granflow.open_dataset` (validated, attributes with their Python
types), checks the round trip is exact and fits ``b`` on the reloaded field.

Usage::

    python examples/archive_and_reload.py [--quick] [-o OUTDIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import granflow
from granflow.analysis.tracks import ensemble_mean, to_field
from granflow.core.presets import CHOI2005, choi2005


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a very short record")
    parser.add_argument("-o", "--outdir", default=None, help="folder (default: a temporary one)")
    args = parser.parse_args()
    duration = 0.03 if args.quick else 0.3
    scene = choi2005("silo", observables=("tracks",))
    tracks = granflow.solve(scene, model="spot", duration=duration, warmup=0.0, runs=2, seed=1)
    field = to_field(tracks)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.outdir or tmp)
        out.mkdir(parents=True, exist_ok=True)
        for name, ds in (("tracks", tracks), ("field", field)):
            path = granflow.to_netcdf(ds, out / f"silo_{name}.nc")
            back = granflow.open_dataset(path)
            assert back.identical(ds), f"{name}: round trip not exact"
            print(f"{path.name}: {ds.attrs['granflow_kind']}, dims {dict(ds.sizes)}, "
                  f"{path.stat().st_size / 1e6:.2f} MB, identical after reload")
            print(f"  provenance: model={back.attrs['granflow_model']!r}, "
                  f"seed={back.attrs.get('granflow_seed')}, history: "
                  f"{back.attrs['history'].splitlines()[-1]}")
        reloaded = ensemble_mean(granflow.open_dataset(out / "silo_field.nc"))
        z = reloaded["z"].values
        z1 = float(z[abs(z - CHOI2005["z1"]).argmin()])
        fit = granflow.fit_b(reloaded, z1)
        d = CHOI2005["grain_diameter"]
        print(f"b fitted on the reloaded field at z = {z1 / d:.1f} d: "
              f"{float(fit['b'][0]) / d:.2f} d (spot input b = 1.3 d)")


if __name__ == "__main__":
    main()
