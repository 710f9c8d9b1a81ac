"""The ``granflow`` command line: list models, validate files, run a scene.

Subcommands
-----------
``granflow models``
    The registered model backends with their availability, observables,
    geometries, parameters (units, default, allowed values) and provider.
``granflow validate FILE...``
    Open each netCDF file with :func:`granflow.open_dataset` and report
    ``FILE: ok (kind, dims ...)`` or what is wrong; exit 1 if any file fails.
``granflow run [SCENE.toml] [--model M] [--param k=v ...] [-o OUTDIR]``
    Solve a scene (default: the paper's silo, :func:`granflow.scenes.choi2005`)
    and write ``OUTDIR/result.nc`` and ``OUTDIR/scene.toml``.

Errors
------
A :class:`granflow.GranflowError`, an :class:`OSError` or a usage error
prints one line ``granflow: error: <message>`` on stderr and exits with
status 1 (2 for usage errors); nothing else is printed. ``--debug`` shows the
traceback instead. Anything else is a bug: one line saying so, status 3.

The console script ``granflow`` calls :func:`main`; ``python -m granflow.cli``
does the same.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn, TextIO

__all__ = ["EXIT_BUG", "EXIT_ERROR", "EXIT_OK", "EXIT_USAGE", "build_parser", "main"]

#: Exit statuses.
EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_BUG = 3

PROG = "granflow"
DEFAULT_OUTDIR = "granflow-out"
_TRUE = frozenset({"1", "true", "yes", "on", "y", "t"})
_FALSE = frozenset({"0", "false", "no", "off", "n", "f"})
_NONE = frozenset({"none", "null"})


class UsageError(Exception):
    """A malformed command line (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, raised as :class:`UsageError`."""

    def error(self, message: str) -> NoReturn:
        hint = f"; see '{self.prog} --help'"
        raise UsageError(f"{message}{hint}")


# --------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The ``granflow`` argument parser (subcommands ``models``, ``validate``, ``run``)."""
    from granflow._version import __version__

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--debug",
        action="store_true",
        default=argparse.SUPPRESS,
        help="show the full traceback of an error",
    )
    parser = _Parser(
        prog=PROG,
        description=(
            "Dense granular drainage in silos and hoppers: list the model backends, "
            "validate granflow netCDF files, run a scene."
        ),
        epilog="Run 'granflow COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p_models = sub.add_parser(
        "models",
        parents=[common],
        help="list the registered model backends",
        description=(
            "List the registered model backends: availability (and what to install when a "
            "backend cannot run here), observables, geometries, parameters with units, "
            "default and allowed values, and the plugin that provides each."
        ),
    )
    p_models.add_argument("--json", action="store_true", help="print the listing as JSON")
    p_models.set_defaults(func=cmd_models)

    p_validate = sub.add_parser(
        "validate",
        parents=[common],
        help="check granflow netCDF files against the data model",
        description=(
            "Open each FILE with granflow.open_dataset and report 'FILE: ok (kind, dims ...)' "
            "or what is wrong. Exit status 1 if any file fails."
        ),
    )
    p_validate.add_argument("files", nargs="+", metavar="FILE", help="netCDF file(s)")
    p_validate.set_defaults(func=cmd_validate)

    p_run = sub.add_parser(
        "run",
        parents=[common],
        help="run the paper's study (no SCENE.toml), or solve a scene",
        description=(
            "Without SCENE.toml, --model or --param: run the paper's study on a synthetic "
            "experiment (granflow.study.run_study: spot-model silo and hoppers, fits, flow "
            "rate, diffusion) and write its netCDF archives, report.md and figures into "
            "OUTDIR (--quick: under a minute, lower statistics). Otherwise solve SCENE.toml "
            "(default: the paper's flat-bottom silo, granflow.scenes.choi2005()) with a model "
            "backend and write OUTDIR/result.nc (CF netCDF) and OUTDIR/scene.toml."
        ),
    )
    p_run.add_argument(
        "scene",
        nargs="?",
        metavar="SCENE.toml",
        help="scene file (see granflow.Scene.to_toml); default: the paper's silo",
    )
    p_run.add_argument(
        "-m",
        "--model",
        metavar="M",
        help="model backend (see 'granflow models'); default: the planner's choice",
    )
    p_run.add_argument(
        "-p",
        "--param",
        action="append",
        default=[],
        metavar="K=V",
        type=_key_value,
        help="a model parameter, repeatable (for instance --param b=0.0039)",
    )
    p_run.add_argument(
        "-o",
        "--outdir",
        metavar="OUTDIR",
        default=DEFAULT_OUTDIR,
        help=f"output directory (default: ./{DEFAULT_OUTDIR})",
    )
    p_run.add_argument(
        "--explain", action="store_true", help="print why the planner chose the model"
    )
    p_run.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    p_run.add_argument(
        "--quick",
        action="store_true",
        help="the study at lower statistics (under a minute on 2 cores)",
    )
    p_run.add_argument(
        "--seed", type=int, default=2005, metavar="N", help="seed of the study (default 2005)"
    )
    p_run.add_argument(
        "--dem",
        action="store_true",
        help="add the DEM section to the study (the 'dem' backend, LAMMPS; several minutes)",
    )
    p_run.set_defaults(func=cmd_run)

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

    p_sweep = sub.add_parser(
        "sweep",
        parents=[common],
        help="run a parameter sweep or ensemble defined in a TOML file",
        description=(
            "Run the sweep in SWEEP.toml (model, [params] grid, runs, seed, store, the base "
            "scene as in Scene.to_toml and a [sweep] table of scene fields to vary; see "
            "granflow.sweep.read_sweep_toml) on dask. Tasks already complete in the store are "
            "skipped; a failed task is reported after the others finish (exit status 1)."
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
        "--address", metavar="ADDR", help="connect to this dask.distributed scheduler"
    )
    p_sweep.add_argument(
        "-q", "--quiet", action="store_true", help="no progress counter and no summary"
    )
    p_sweep.set_defaults(func=cmd_sweep)
    return parser


def _key_value(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        msg = f"--param must be NAME=VALUE (for instance b=0.0039), got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return key, value.strip()


# ------------------------------------------------------------------- commands
def cmd_models(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow models``: print the registered backends."""
    from granflow.plugin.manager import get_model_registry

    registry = get_model_registry()
    rows = [_describe_model(registry, name) for name in registry.names()]
    if args.json:
        out.write(json.dumps(rows, indent=2) + "\n")
        return EXIT_OK
    if not rows:
        out.write(
            "no model backends are registered; install a plugin that provides one "
            "(see examples/third_party_plugin)\n"
        )
        return EXIT_OK
    for i, row in enumerate(rows):
        if i:
            out.write("\n")
        out.write(_format_model(row))
    return EXIT_OK


def _describe_model(registry: Any, name: str) -> dict[str, Any]:
    cls = type(registry.get(name))
    reason = cls.unavailable_reason()
    return {
        "name": name,
        "description": cls.description,
        "available": reason is None,
        "unavailable_reason": reason,
        "observables": sorted(cls.observables),
        "geometries": sorted(cls.geometries),
        "provider": registry.provider(name),
        "parameters": [
            {
                "name": p.name,
                "units": p.units,
                "default": _jsonable_default(p.default),
                "allowed": p.allowed(),
                "description": p.description,
            }
            for p in cls.parameters
        ],
    }


def _jsonable_default(value: Any) -> Any:
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    return repr(value)


def _format_model(row: dict[str, Any]) -> str:
    status = "available" if row["available"] else f"unavailable: {row['unavailable_reason']}"
    lines = [f"{row['name']}" + (f": {row['description']}" if row["description"] else "")]
    fields = [
        ("status", status),
        ("provider", row["provider"]),
        ("observables", ", ".join(row["observables"])),
        ("geometries", ", ".join(row["geometries"])),
    ]
    lines += [f"  {key + ':':<13}{value}" for key, value in fields]
    params = row["parameters"]
    if not params:
        lines.append(f"  {'parameters:':<13}(none)")
        return "\n".join(lines) + "\n"
    lines.append("  parameters:")
    table = [("name", "units", "default", "allowed", "description")]
    for p in params:
        default = "(derived)" if p["default"] is None else repr(p["default"])
        table.append((p["name"], p["units"] or "-", default, p["allowed"], p["description"]))
    widths = [max(len(r[c]) for r in table) for c in range(4)]
    for r in table:
        cells = [r[c].ljust(widths[c]) for c in range(4)] + [r[4]]
        lines.append("    " + "  ".join(cells).rstrip())
    return "\n".join(lines) + "\n"


def cmd_validate(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow validate FILE...``: check each file; status 1 if any fails."""
    from granflow.core.io import open_dataset
    from granflow.exceptions import GranflowError

    failed = 0
    for name in args.files:
        path = Path(name)
        try:
            if not path.exists():
                msg = "no such file"
                raise FileNotFoundError(msg)
            if path.is_dir():
                msg = "is a directory, not a netCDF file"
                raise IsADirectoryError(msg)
            ds = open_dataset(path)
        except (GranflowError, OSError) as exc:
            failed += 1
            _error_line(f"{name}: {_message(exc)}")
            continue
        kind = ds.attrs.get("granflow_kind", "?")
        dims = ", ".join(f"{d}={n}" for d, n in ds.sizes.items())
        out.write(f"{name}: ok ({kind}, dims {dims})\n")
    return EXIT_ERROR if failed else EXIT_OK


def cmd_run(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow run``: the study (no scene, model or parameters), else solve a scene."""
    import granflow
    from granflow.core.io import to_netcdf

    if not args.scene and args.model is None and not args.param:
        return _cmd_study(args, out)
    if args.quick:
        from granflow.exceptions import GranflowError

        raise GranflowError("--quick applies to the study (granflow run without a scene, "
                            "--model or --param)")
    if getattr(args, "dem", False):
        from granflow.exceptions import GranflowError

        raise GranflowError("--dem applies to the study (granflow run without a scene, "
                            "--model or --param); to solve a scene by DEM use --model dem")
    scene = granflow.Scene.from_toml(args.scene) if args.scene else granflow.scenes.choi2005()
    params = convert_params(args.param, args.model)
    result = granflow.solve(scene, model=args.model, **params)
    outdir = Path(args.outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    result_path = to_netcdf(result, outdir / "result.nc")
    scene_path = scene.to_toml(outdir / "scene.toml")
    attrs = result.attrs
    if args.explain:
        out.write(f"plan: {_explanation(scene, args.model, params, attrs)}\n")
    if not args.quiet:
        error = float(attrs.get("granflow_error_estimate", math.nan))
        verdict = "meets" if error <= scene.tol else "does NOT meet"
        lines = [
            ("model", f"{attrs.get('granflow_model')} (method {attrs.get('granflow_method')})"),
            ("parameters", attrs.get("granflow_params", "{}")),
            ("error estimate", f"{error:.3g} ({verdict} tol = {scene.tol:.3g})"),
            ("wall time", f"{float(attrs.get('granflow_wall_time_s', math.nan)):.3g} s"),
            ("result", str(result_path)),
            ("scene", str(scene_path)),
        ]
        for key, value in lines:
            out.write(f"{key + ':':<16}{value}\n")
    return EXIT_OK


def _cmd_study(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow run`` without a scene: the paper's study (:func:`granflow.study.run_study`)."""
    from granflow.workflows.report import markdown_table
    from granflow.workflows.study import run_study

    if args.explain:
        out.write(
            "plan: the study simulates tracks with 'spot' (silo and hoppers, flow-rate series) "
            "and 'void' (silo), and fits b with 'kinematic'; see report.md for the settings\n"
        )
    result = run_study(args.outdir, quick=args.quick, seed=args.seed, progress=not args.quiet,
                       dem=args.dem)
    if not args.quiet:
        cols = ["quantity", "paper", "granflow", "status"]
        out.write(markdown_table(result.summary, cols) + "\n")
        out.write(f"report: {result.paths['report']}\n")
    return EXIT_OK


def cmd_bench(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow bench``: run the benchmarks; write ``bench.md`` and the figures."""
    from granflow.workflows.bench import run_bench

    result = run_bench(args.outdir, quick=args.quick, only=args.only, progress=not args.quiet)
    if not args.quiet:
        out.write(result.table + "\n")
        out.write(f"report: {result.report}\n")
    return EXIT_ERROR if result.failed else EXIT_OK


def cmd_sweep(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow sweep SWEEP.toml``: run a sweep; print its dimensions and store."""
    from granflow.workflows.sweep import MANIFEST, sweep_from_toml

    progress = False if args.quiet else None
    overrides = {"scheduler": args.scheduler, "workers": args.workers}
    if args.address:
        from distributed import Client

        with Client(args.address) as client:
            ds = sweep_from_toml(args.file, client=client, progress=progress, **overrides)
    else:
        ds = sweep_from_toml(args.file, progress=progress, **overrides)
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


def _explanation(scene: Any, model: str | None, params: dict[str, Any], attrs: dict) -> str:
    plan_text = attrs.get("granflow_plan")
    if plan_text:
        return str(plan_text)
    from granflow.exceptions import GranflowError
    from granflow.plugin.planner import plan

    try:
        planned = plan(scene, **params).explanation
    except GranflowError as exc:
        planned = f"the planner could not choose: {_message(exc)}"
    return f"model {model!r} was chosen with --model; the planner alone would have: {planned}"


def convert_params(pairs: Sequence[tuple[str, str]], model: str | None) -> dict[str, Any]:
    """Convert ``--param`` strings with the backend's :class:`~granflow.ParameterSpec` types.

    Parameters
    ----------
    pairs : sequence of (name, text)
        From the command line.
    model : str or None
        The chosen backend; ``None``: the type comes from any registered
        backend that declares the parameter (the planner then only
        considers backends that accept every given parameter).

    Returns
    -------
    dict
        ``{name: value}`` of ``float``, ``int``, ``bool``, ``str`` or ``None``.

    Raises
    ------
    ParameterError
        For a parameter the backend (or every backend) does not declare, a
        value that does not parse as the parameter's type, or a name given twice.
    ModelNotFoundError
        If ``model`` is not registered.
    """
    from granflow.exceptions import ParameterError
    from granflow.plugin.manager import get_model_registry

    if not pairs:
        return {}
    registry = get_model_registry()
    specs: dict[str, Any] = {}
    owner: dict[str, str] = {}
    if model is not None:
        cls = type(registry.get(model))
        for name, _ in pairs:
            specs[name] = cls.parameter(name)  # ParameterError listing its parameters
            owner[name] = model
    else:
        for name, _ in pairs:
            for other in registry.names():
                cls = type(registry.get(other))
                if any(p.name == name for p in cls.parameters):
                    specs[name] = cls.parameter(name)
                    owner[name] = other
                    break
            else:
                listing = "; ".join(
                    f"{n}: " + (", ".join(p.name for p in type(registry.get(n)).parameters)
                                or "(none)")
                    for n in registry.names()
                )
                msg = (
                    f"unknown parameter {name!r}: no registered model declares it "
                    f"(parameters by model: {listing or 'no models registered'})"
                )
                raise ParameterError(msg)
    out: dict[str, Any] = {}
    for name, text in pairs:
        if name in out:
            msg = f"parameter {name!r} is given twice with --param"
            raise ParameterError(msg)
        out[name] = parse_value(specs[name], text, owner[name])
    return out


def parse_value(spec: Any, text: str, model: str) -> Any:
    """Parse ``text`` as a value of ``spec`` (:meth:`granflow.ParameterSpec.parse`)."""
    return spec.parse(text, model)


# ----------------------------------------------------------------------- main
def _message(exc: BaseException) -> str:
    """One line describing ``exc`` (exception groups are flattened)."""
    if isinstance(exc, BaseExceptionGroup):
        parts = [_message(e) for e in exc.exceptions]
        text = f"{exc.message}: " + "; ".join(parts)
    elif isinstance(exc, OSError) and exc.strerror and exc.filename:
        text = f"{exc.filename}: {exc.strerror}"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def _expected(exc: BaseException) -> bool:
    """Is ``exc`` a user-facing error (a granflow error, a file problem, or a
    warning the user turned into an error with ``-W error``)?"""
    from granflow.exceptions import GranflowError

    if isinstance(exc, BaseExceptionGroup):
        return all(_expected(e) for e in exc.exceptions)
    return isinstance(exc, GranflowError | OSError | Warning)


def _error_line(message: str) -> None:
    sys.stderr.write(f"{PROG}: error: {message}\n")
    sys.stderr.flush()


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    stream = file or sys.stderr
    stream.write(f"{PROG}: warning: {' '.join(str(message).split())}\n")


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
        3 for an unexpected error (a bug).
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
            return 130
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


if __name__ == "__main__":
    raise SystemExit(main())
