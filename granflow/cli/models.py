"""``granflow models`` and ``granflow validate``: what is installed, what a file holds."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any, TextIO

from granflow.cli._common import EXIT_ERROR, EXIT_OK, _error_line, _message

__all__ = ["add_parsers", "cmd_models", "cmd_validate"]


def add_parsers(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``models`` and ``validate`` to the subcommands ``sub``."""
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


# --------------------------------------------------------------------- models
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


# ------------------------------------------------------------------- validate
def cmd_validate(args: argparse.Namespace, out: TextIO) -> int:
    """``granflow validate FILE...``: check each file; status 1 if any fails."""
    from granflow.core.io import open_dataset
    from granflow.exceptions import GranflowError

    failed = 0
    for name in args.files:
        path = Path(name)
        try:  # open_dataset says what else is wrong: a symbolic link loop, a FIFO ...
            if not path.exists() and not _is_loop(path):
                msg = ("a broken symbolic link (its target does not exist)"
                       if path.is_symlink() else "no such file")
                raise FileNotFoundError(msg)
            ds = open_dataset(path)
        except (GranflowError, OSError) as exc:
            failed += 1
            _error_line(f"{name}: {_message(exc)}")
            continue
        kind = ds.attrs.get("granflow_kind", "?")
        dims = ", ".join(f"{d}={n}" for d, n in ds.sizes.items())
        out.write(f"{name}: ok ({kind}, dims {dims})\n")
    return EXIT_ERROR if failed else EXIT_OK


def _is_loop(path: Path) -> bool:
    import errno
    import os

    try:
        os.stat(path)
    except OSError as exc:
        return exc.errno == errno.ELOOP
    return False
