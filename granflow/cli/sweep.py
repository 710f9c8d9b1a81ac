"""``granflow sweep SWEEP.toml``: a parameter sweep or ensemble on dask."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, TextIO

from granflow.cli._common import EXIT_OK

__all__ = ["add_parser", "cmd_sweep"]


def add_parser(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``sweep`` to the subcommands ``sub``."""
    p_sweep = sub.add_parser(
        "sweep",
        parents=[common],
        help="run a parameter sweep or ensemble defined in a TOML file",
        description=(
            "Run the sweep in SWEEP.toml (model, [params] grid, runs, seed, store, the base "
            "scene as in Scene.to_toml and a [sweep] table of scene fields to vary; see "
            "granflow.workflows.sweep.read_sweep_toml) on dask. Tasks already complete in the "
            "store are skipped; a failed task is reported after the others finish (exit "
            "status 1)."
        ),
    )
    p_sweep.add_argument("file", metavar="SWEEP.toml", help="sweep definition")
    p_sweep.add_argument(
        "--scheduler",
        choices=("threads", "processes", "sync", "distributed"),
        help="local dask scheduler (default: the file's, else threads)",
    )
    p_sweep.add_argument("--workers", type=int, metavar="N", help="local worker count")
    p_sweep.add_argument(
        "--address", metavar="ADDR",
        help="connect to this dask.distributed scheduler (a sweep file may not name one)",
    )
    p_sweep.add_argument(
        "--store", metavar="DIR",
        help="result directory, anywhere (default: the file's store, inside its directory)",
    )
    p_sweep.add_argument(
        "--allow-executable", action="store_true",
        help="trust the file's program parameters (e.g. dem's executable and mpi_ranks)",
    )
    p_sweep.add_argument(
        "-q", "--quiet", action="store_true", help="no progress counter and no summary"
    )
    p_sweep.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow sweep SWEEP.toml``: run a sweep; print its dimensions and store."""
    from granflow.workflows.sweep import MANIFEST, sweep_from_toml

    progress = False if args.quiet else None
    overrides = {"scheduler": args.scheduler, "workers": args.workers, "store": args.store}
    trust = {"allow_executable": args.allow_executable}
    if args.address:
        from distributed import Client

        with Client(args.address) as client:
            ds = sweep_from_toml(args.file, client=client, progress=progress, **trust,
                                 **overrides)
    else:
        ds = sweep_from_toml(args.file, progress=progress, **trust, **overrides)
    try:
        if not args.quiet:
            attrs = ds.attrs
            dims = ", ".join(f"{d}={n}" for d, n in ds.sizes.items())
            store = Path(attrs["granflow_sweep_store"])
            lines = [
                ("model", str(attrs["granflow_sweep_model"])),
                ("tasks", f"{attrs['granflow_sweep_tasks']} ({attrs['granflow_sweep_solved']} "
                          f"solved, {attrs['granflow_sweep_skipped']} already in the store)"),
                ("dims", dims),
                ("store", str(store)),
                ("manifest", str(store / MANIFEST)),
            ]
            for key, value in lines:
                out.write(f"{key + ':':<16}{value}\n")
    finally:
        ds.close()
    return EXIT_OK
