"""``granflow bench``: every backend's benchmark, one table and the figures."""

from __future__ import annotations

import argparse
from typing import Any, TextIO

from granflow.cli._common import EXIT_ERROR, EXIT_OK

__all__ = ["add_parser", "cmd_bench"]


def add_parser(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``bench`` to the subcommands ``sub``."""
    p_bench = sub.add_parser(
        "bench",
        parents=[common],
        help="run every backend's benchmark; write one table and the figures",
        description=(
            "Run the benchmarks in benchmarks/*.py (kinematic, fitting, tracks, particles, "
            "sweep, nonlinear when present) as subprocesses and write OUTDIR/bench.md (one "
            "combined table and each benchmark's output) and the work-precision figures."
        ),
    )
    p_bench.add_argument("--quick", action="store_true", help="short runs of each benchmark")
    p_bench.add_argument(
        "-o", "--outdir", metavar="OUTDIR", default="granflow-bench",
        help="output directory (default: ./granflow-bench)",
    )
    p_bench.add_argument(
        "--only", action="append", default=None, metavar="NAME",
        help="run only this benchmark (repeatable), e.g. --only kinematic",
    )
    p_bench.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p_bench.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow bench``: run the benchmarks; write ``bench.md`` and the figures."""
    from granflow.workflows.bench import run_bench

    result = run_bench(args.outdir, quick=args.quick, only=args.only, progress=not args.quiet)
    if not args.quiet:
        out.write(result.table + "\n")
        out.write(f"report: {result.report}\n")
    return EXIT_ERROR if result.failed else EXIT_OK
