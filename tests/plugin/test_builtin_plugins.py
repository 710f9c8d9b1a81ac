"""The built-in plugins are wired exactly like third-party ones.

* :data:`granflow.plugin_manager.BUILTIN_PLUGINS` (the fallback list) equals
  the ``[project.entry-points.granflow]`` table of ``pyproject.toml``;
* the core (``granflow/``) never imports a backend package by name: the
  only place a built-in module name may appear is that table;
* ``import granflow; granflow.models()`` stays light: no numba, netCDF4 or
  scipy.optimize.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from granflow.plugin.manager import BUILTIN_PLUGINS

ROOT = Path(__file__).resolve().parents[2]
CORE = ROOT / "granflow"
PLUGIN_PREFIX = "granflow_"


def _pyproject() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)


def test_builtin_plugins_equal_the_entry_point_table() -> None:
    table = _pyproject()["project"]["entry-points"]["granflow"]
    assert BUILTIN_PLUGINS == table


def test_builtin_plugins_are_shipped_in_the_wheel() -> None:
    packages = _pyproject()["tool"]["hatch"]["build"]["targets"]["wheel"]["packages"]
    shipped = {Path(p).name for p in packages}
    assert set(BUILTIN_PLUGINS.values()) <= shipped
    for module in BUILTIN_PLUGINS.values():
        assert (ROOT / "plugins" / module).is_dir(), module


def _core_files() -> list[Path]:
    files = sorted(CORE.rglob("*.py"))
    assert files
    return files


def _is_builtin_name(text: str) -> bool:
    return any(text == m or text.startswith(m + ".") for m in BUILTIN_PLUGINS.values())


def _allowed_table_strings(tree: ast.Module) -> set[int]:
    """ids of the string constants inside the ``BUILTIN_PLUGINS = {...}`` assignment."""
    allowed: set[int] = set()
    for node in tree.body:
        target = None
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            target, value = node.target.id, node.value
        elif isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(
            node.targets[0], ast.Name
        ):
            target, value = node.targets[0].id, node.value
        if target == "BUILTIN_PLUGINS" and value is not None:
            allowed |= {id(n) for n in ast.walk(value) if isinstance(n, ast.Constant)}
    return allowed


def _offences(tree: ast.AST, where: str, allowed: set[int]) -> list[str]:
    """Imports of ``granflow_*`` modules, and built-in module names used as strings."""
    found: list[str] = []
    for node in ast.walk(tree):
        modules: list[str] = []
        if isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules = [node.module]
        found += [
            f"{where}:{node.lineno}: import {m}" for m in modules if m.startswith(PLUGIN_PREFIX)
        ]
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and _is_builtin_name(node.value)
            and id(node) not in allowed
        ):
            found.append(f"{where}:{node.lineno}: names the backend {node.value!r}")
    return found


def test_core_never_imports_a_backend_by_name() -> None:
    offences: list[str] = []
    for path in _core_files():
        rel = path.relative_to(ROOT)
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        is_manager = rel == Path("granflow/plugin/manager.py")
        allowed = _allowed_table_strings(tree) if is_manager else set()
        offences += _offences(tree, str(rel), allowed)
    assert not offences, "the core must reach backends only through the registry:\n" + "\n".join(
        offences
    )


def test_the_scan_catches_imports_and_dynamic_imports() -> None:
    module = next(iter(BUILTIN_PLUGINS.values()))
    source = (
        f"import {module}\n"
        f"from {module}.model import X\n"
        "import granflow_someone_else\n"
        f"importlib.import_module({module!r})\n"
        f"BUILTIN_PLUGINS = {{'x': {module!r}}}\n"
    )
    tree = ast.parse(source)
    found = _offences(tree, "probe.py", set())
    assert [line.split(":")[1] for line in found] == ["1", "2", "3", "4", "5"]
    assert len(_offences(tree, "probe.py", _allowed_table_strings(tree))) == 4


def test_import_and_listing_models_stay_light(tmp_path: Path) -> None:
    code = (
        "import sys, json\n"
        "import granflow\n"
        "granflow.models()\n"
        "heavy = ['numba', 'netCDF4', 'scipy.optimize']\n"
        "print(json.dumps([m for m in heavy if m in sys.modules]))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.setdefault("GRANFLOW_STRICT_PLUGINS", "1")
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == []


@pytest.mark.parametrize("argv", [["--version"], ["models"]])
def test_cli_startup_stays_light(tmp_path: Path, argv: list[str]) -> None:
    """``granflow --version`` and ``granflow models`` import no heavy module either."""
    code = (
        "import sys, json, contextlib, io\n"
        "from granflow.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    rc = main({argv!r})\n"
        "heavy = ['numba', 'netCDF4', 'scipy.optimize']\n"
        "print(json.dumps([rc, [m for m in heavy if m in sys.modules]]))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.setdefault("GRANFLOW_STRICT_PLUGINS", "1")
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == [0, []]
