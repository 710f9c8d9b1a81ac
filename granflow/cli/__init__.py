"""The ``granflow`` command line: list models, validate files, solve a scene, run the study.

Commands (one module each)
--------------------------
``granflow models`` (:mod:`granflow.cli.models`)
    The registered model backends with their availability, observables,
    geometries, parameters (units, default, allowed values) and provider.
``granflow validate FILE...`` (:mod:`granflow.cli.models`)
    Open each netCDF file with :func:`granflow.open_dataset` and report
    ``FILE: ok (kind, dims ...)`` or what is wrong; exit 1 if any file fails.
``granflow run SCENE.toml [--model M] [--param k=v ...] [-o OUTDIR]`` (:mod:`granflow.cli.run`)
    Solve a scene (with ``--model`` or ``--param`` and no file: the paper's
    silo, :func:`granflow.scenes.choi2005`) and write ``OUTDIR/result.nc`` and
    ``OUTDIR/scene.toml``. Without a scene, model or parameter it runs the
    study, with a deprecation note (for one release).
``granflow study [--quick] [--dem] [-o OUTDIR]`` (:mod:`granflow.cli.study`)
    The paper's study on a synthetic experiment: archives, report, figures.
``granflow sweep SWEEP.toml`` (:mod:`granflow.cli.sweep`)
    A parameter sweep or ensemble on dask.
``granflow bench`` (:mod:`granflow.cli.bench`)
    Every backend's benchmark; one table and the figures.

Errors
------
A :class:`granflow.GranflowError`, an :class:`OSError` or a usage error
prints one line ``granflow: error: <message>`` on stderr and exits with
status 1 (2 for usage errors); nothing else is printed. ``--debug`` shows the
traceback instead. Anything else is a bug: one line saying so, status 3.

The console script ``granflow`` calls :func:`main`; ``python -m granflow.cli``
and ``python -m granflow`` do the same.
"""

from __future__ import annotations

import argparse
import atexit
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import TextIO

from granflow.cli import bench, models, run, study, sweep
from granflow.cli._common import (
    EXIT_BUG,
    EXIT_ERROR,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    PROG,
    UsageError,
    _error_line,
    _expected,
    _message,
    _Parser,
    _show_warning,
    debug_parent,
)
from granflow.cli.bench import cmd_bench
from granflow.cli.models import cmd_models, cmd_validate
from granflow.cli.run import DEPRECATION_NOTE, cmd_run, convert_params, parse_value
from granflow.cli.study import cmd_study
from granflow.cli.sweep import cmd_sweep

__all__ = [
    "DEPRECATION_NOTE",
    "EXIT_BUG",
    "EXIT_ERROR",
    "EXIT_OK",
    "EXIT_USAGE",
    "UsageError",
    "build_parser",
    "cmd_bench",
    "cmd_models",
    "cmd_run",
    "cmd_study",
    "cmd_sweep",
    "cmd_validate",
    "convert_params",
    "entry",
    "main",
    "parse_value",
]


def build_parser() -> argparse.ArgumentParser:
    """The ``granflow`` argument parser (``models``, ``validate``, ``run``, ``study``, ...)."""
    from granflow._version import __version__

    common = debug_parent()
    parser = _Parser(
        prog=PROG,
        description=(
            "Dense granular drainage in silos and hoppers: list the model backends, "
            "validate granflow netCDF files, solve a scene, run the paper's study, "
            "sweeps and benchmarks."
        ),
        epilog="Run 'granflow COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    models.add_parsers(sub, common)
    run.add_parser(sub, common)
    study.add_parser(sub, common)
    sweep.add_parser(sub, common)
    bench.add_parser(sub, common)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``granflow`` command line; return the exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; default ``sys.argv[1:]``.

    Returns
    -------
    int
        0 on success, 1 for a granflow or file error, 2 for a usage error,
        3 for an unexpected error (a bug), 130 when interrupted.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        _error_line(str(exc))
        return EXIT_USAGE
    except SystemExit as exc:  # --help, --version
        return exc.code if isinstance(exc.code, int) else EXIT_OK
    func: Callable[[argparse.Namespace, TextIO], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    debug = bool(getattr(args, "debug", False))
    with warnings.catch_warnings():
        if not debug:
            warnings.showwarning = _show_warning
        try:
            return func(args, sys.stdout)
        except KeyboardInterrupt:
            if debug:
                raise
            _error_line("interrupted")
            return EXIT_INTERRUPTED
        except Exception as exc:
            if debug:
                raise
            if _expected(exc):
                _error_line(_message(exc))
                return EXIT_ERROR
            _error_line(
                f"internal error (this is a bug in granflow or a plugin): "
                f"{type(exc).__name__}: {_message(exc)}; rerun with --debug for the "
                "traceback and report it"
            )
            return EXIT_BUG


def entry() -> None:
    """The ``granflow`` console script and ``python -m granflow``: :func:`main`, then exit.

    After a Ctrl-C (status 130) the process ends at once: the exit handlers
    run and the streams are flushed, but the interpreter's teardown, which
    takes 1-2 s with numba, xarray and LAMMPS loaded, is skipped. Every file
    granflow writes is written atomically, so nothing is lost by it.
    """
    status = main()
    if status == EXIT_INTERRUPTED:
        atexit._run_exitfuncs()  # noqa: SLF001 - what a normal exit would run first
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe
                pass
        os._exit(status)
    sys.exit(status)
