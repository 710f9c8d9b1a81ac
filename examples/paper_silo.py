"""The paper's study on a synthetic experiment, from Python (what ``granflow study`` does).

Runs :func:`granflow.workflows.study.run_study`: spot-model tracks of the paper's silo
and hoppers, fields on 1.6 d cells, kinematic fits of ``b`` at
``z1 = 9.1 d`` and ``z2 = 29.1 d``, flow rates, diffusion; then prints the
summary table (paper beside granflow, inputs marked) and where the report is.

Usage::

    python examples/paper_silo.py [--quick] [-o OUTDIR]

``--quick`` takes under a minute on 2 cores; the full run about 8 minutes.
"""

from __future__ import annotations

import argparse

from granflow.workflows.study import markdown_table, run_study


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="lower statistics, < 1 minute")
    parser.add_argument("-o", "--outdir", default="granflow-out", help="output folder")
    args = parser.parse_args()
    result = run_study(args.outdir, quick=args.quick, seed=2005)
    print(markdown_table(result.summary, ["quantity", "paper", "granflow", "status"]))
    silo = result.geometries["silo_W16"]
    d = 3e-3
    print(f"\nsilo: b = {silo['b_z1'] / d:.2f} d at z1, {silo['b_z2'] / d:.2f} d at z2 "
          "(the spot model's b = 1.3 d is an input)")
    print(f"report: {result.paths['report']}")


if __name__ == "__main__":
    main()
