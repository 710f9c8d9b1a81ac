"""``granflow study``: the paper's study on a synthetic experiment.

The study (:func:`granflow.workflows.study.run_study`: spot-model silo and
hoppers, fits of b, flow rate, diffusion) writes its netCDF archives,
``report.md`` and figures into OUTDIR and prints the summary table.

``granflow run`` without a scene, ``--model`` or ``--param`` was the old way
to run it; it still works for one release (it calls :func:`cmd_study`) and
prints a one-line deprecation note on stderr.
"""

from __future__ import annotations

import argparse
from typing import Any, TextIO

from granflow.cli._common import DEFAULT_OUTDIR, EXIT_OK

__all__ = ["add_parser", "add_study_options", "cmd_study"]


def add_study_options(parser: argparse.ArgumentParser, *, deprecated: bool = False) -> None:
    """Add the study's own options (``--quick``, ``--seed``, ``--dem``) to ``parser``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        ``granflow study``, or ``granflow run`` (``deprecated=True``), whose
        study path without a scene is kept for one release.
    deprecated : bool
        Say in each help text that the option belongs to ``granflow study``.
    """
    def say(flag: str, text: str) -> str:
        return f"deprecated here, use 'granflow study {flag}': {text}" if deprecated else text

    parser.add_argument(
        "--quick",
        action="store_true",
        help=say("--quick", "the study at lower statistics (under a minute on 2 cores)"),
    )
    parser.add_argument(
        "--seed", type=int, default=2005, metavar="N",
        help=say("--seed", "seed of the study (default 2005)"),
    )
    parser.add_argument(
        "--dem",
        action="store_true",
        help=say("--dem", "add the DEM section to the study (the 'dem' backend, LAMMPS; "
                 "several minutes)"),
    )


def add_parser(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``study`` to the subcommands ``sub``."""
    p_study = sub.add_parser(
        "study",
        parents=[common],
        help="run the paper's study (report, archives, figures)",
        description=(
            "Run the paper's study on a synthetic experiment (granflow.workflows.study."
            "run_study: spot-model silo and hoppers, fits, flow rate, diffusion) and write "
            "its netCDF archives, report.md and figures into OUTDIR (--quick: under a "
            "minute, lower statistics). Replaces 'granflow run' without a scene."
        ),
    )
    p_study.add_argument(
        "-o",
        "--outdir",
        metavar="OUTDIR",
        default=DEFAULT_OUTDIR,
        help=f"output directory (default: ./{DEFAULT_OUTDIR})",
    )
    add_study_options(p_study)
    p_study.add_argument(
        "--explain", action="store_true", help="print which backends the study uses"
    )
    p_study.add_argument(
        "-q", "--quiet", action="store_true",
        help="no progress lines (nor the backends' own) and no summary"
    )
    p_study.set_defaults(func=cmd_study)


def cmd_study(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow study``: run :func:`~granflow.workflows.study.run_study`; print its summary.

    Also the study path of the deprecated ``granflow run`` without a scene,
    whose arguments carry the same ``outdir``, ``quick``, ``seed``, ``dem``,
    ``explain`` and ``quiet``.
    """
    from granflow.workflows.study import markdown_table, run_study

    if args.explain:
        out.write(
            "plan: the study simulates tracks with 'spot' (silo and hoppers, flow-rate series) "
            "and 'void' (silo), and fits b with 'kinematic'; see report.md for the settings\n"
        )
    result = run_study(args.outdir, quick=args.quick, seed=args.seed, progress=not args.quiet,
                       dem=args.dem)
    if not args.quiet:
        cols = ["quantity", "paper", "granflow", "status", "verdict"]
        out.write(markdown_table(result.summary, cols) + "\n")
        failed = result.failed_checks
        out.write(f"checks: {len(result.checks) - len(failed)} of {len(result.checks)} pass, "
                  f"{len(failed)} failed"
                  + "".join(f"\n  FAIL {c.sentence()}" for c in failed) + "\n")
        out.write(f"report: {result.paths['report']}\n")
    return EXIT_OK
