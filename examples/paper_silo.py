"""The paper's study on a synthetic experiment, from Python (what ``granflow study`` does).
========================================================================================

Runs :func:`granflow.workflows.study.run_study`: spot-model tracks of the paper's silo
and hoppers, fields on 1.6 d cells, kinematic fits of ``b`` at
``z1 = 9.1 d`` and ``z2 = 29.1 d``, flow rates, diffusion; then prints the
summary table (paper beside granflow, inputs marked) and where the report is.

Usage::

    python examples/paper_silo.py [--quick] [-o OUTDIR]

Not executed when the documentation is built (it runs the whole study).
``--quick`` (the same as ``granflow study --quick``, seed 2005) took 20.0 s
with a warm numba cache and 38.5 s on a fresh one on the idle 2-core
development machine (2026-12-21, load average 1.4-1.8). From that run
(paper, then granflow):

* best-fit b, silo W = 16 mm: 1.3 d at z1, 2.3 d at z2; granflow
  1.331 +- 0.032 d at z1, 1.372 +- 0.049 d at z2 (the spot model's b = 1.3 d is
  an input, so this checks the pipeline);
* Peclet numbers (spots): Pe_x -> 320, Pe_z -> 150; granflow
  Pe_x = 743 +- 180, Pe_z = 458 +- 210 (quick records are short).

The study's report and summary are explained in the user guide
(:doc:`/user-guide/study`).
"""

from __future__ import annotations

import argparse

from granflow.workflows.study import markdown_table, run_study


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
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
