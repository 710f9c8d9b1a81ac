"""``granflow run SCENE.toml``: solve one scene with a model backend.

``granflow run [SCENE.toml] [--model M] [--param k=v ...] [-o OUTDIR]`` solves
the scene (without SCENE.toml but with ``--model`` or ``--param``: the paper's
silo, :func:`granflow.scenes.choi2005`) and writes ``OUTDIR/result.nc`` and
``OUTDIR/scene.toml``, both or neither (a full disk, an error or a Ctrl-C
while writing leaves an earlier pair as it was). ``--param`` strings are
converted with the backend's :class:`~granflow.ParameterSpec`
(:func:`convert_params`).

``granflow run`` with neither a scene, ``--model`` nor ``--param`` runs the
paper's study as before, with a deprecation note: use ``granflow study``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from granflow.cli._common import DEFAULT_OUTDIR, EXIT_OK, _message, _warning_line
from granflow.cli.study import add_study_options, cmd_study

__all__ = ["DEPRECATION_NOTE", "add_parser", "cmd_run", "convert_params", "parse_value"]

#: The note ``granflow run`` without a scene prints on stderr (unless ``--quiet``).
DEPRECATION_NOTE = "granflow run without a scene is deprecated; use granflow study"


def add_parser(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``run`` to the subcommands ``sub``."""
    p_run = sub.add_parser(
        "run",
        parents=[common],
        help="solve a scene (without one: the paper's study, deprecated; use 'granflow study')",
        description=(
            "Solve SCENE.toml (without it, with --model or --param: the paper's flat-bottom "
            "silo, granflow.scenes.choi2005()) with a model backend and write "
            "OUTDIR/result.nc (CF netCDF) and OUTDIR/scene.toml. Deprecated: without "
            "SCENE.toml, --model or --param this runs the paper's study, as "
            "'granflow study' does; that way goes away in the next release."
        ),
    )
    p_run.add_argument(
        "scene",
        nargs="?",
        metavar="SCENE.toml",
        help=(
            "scene file (see granflow.Scene.to_toml); with --model or --param and no file: "
            "the paper's silo"
        ),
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
    add_study_options(p_run, deprecated=True)
    p_run.set_defaults(func=cmd_run)


def _key_value(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        msg = f"--param must be NAME=VALUE (for instance b=0.0039), got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return key, value.strip()


def cmd_run(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow run``: solve a scene (without scene, model or parameters: the study)."""
    if not args.scene and args.model is None and not args.param:
        if not args.quiet:
            _warning_line(DEPRECATION_NOTE)
        return cmd_study(args, out)

    from granflow.core._files import atomic_write_group
    from granflow.core.io import netcdf_writer
    from granflow.core.presets import choi2005
    from granflow.core.scene import Scene
    from granflow.exceptions import GranflowError
    from granflow.plugin.solve import solve

    if args.quick:
        raise GranflowError("--quick applies to the study (granflow study), not to a scene")
    if args.dem:
        raise GranflowError("--dem applies to the study (granflow study); to solve a scene "
                            "by DEM use --model dem")
    scene = Scene.from_toml(args.scene) if args.scene else choi2005()
    params = convert_params(args.param, args.model)
    result = solve(scene, model=args.model, **params)
    outdir = Path(args.outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    result_path, scene_path = outdir / "result.nc", outdir / "scene.toml"
    # both files or neither: a full disk or a Ctrl-C leaves the old pair as it was
    atomic_write_group({result_path: netcdf_writer(result, result_path),
                        scene_path: scene.to_toml})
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
    """Parse ``text`` as a value of ``spec``: :meth:`granflow.ParameterSpec.parse`.

    Kept for callers of the old command-line parser; the value rules (bool,
    int, ``none``, choices, bounds) live in :class:`~granflow.ParameterSpec`.
    """
    return spec.parse(text, model)
