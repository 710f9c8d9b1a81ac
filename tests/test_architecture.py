"""The layer rule and the plugin rule, checked by walking every import (AST).

* The core (``granflow/``) is layered; a module imports only from its own
  layer or the layers before it (``LAYERS``), never the package root.
* A backend package (``plugins/granflow_*``) imports only ``granflow``, its
  public namespaces (``granflow.scenes``, ``granflow.closures``, ...),
  ``granflow.numerics`` and ``granflow.testing``, and never another backend.
* There is no import cycle inside the core or inside any plugin package.

Every import counts: top-level, inside functions (lazy) and under
``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from granflow._aliases import ALIASES

ROOT = Path(__file__).resolve().parents[1]

#: The core's layers, first to last; each may import only from itself and earlier ones.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("errors", ("granflow.exceptions", "granflow._version")),
    ("core data model", ("granflow.core",)),
    ("plugin host", ("granflow.plugin",)),
    ("backend toolkit", ("granflow.numerics",)),
    ("analysis", ("granflow.analysis",)),
    ("figures", ("granflow.viz",)),
    ("workflows", ("granflow.workflows", "granflow.testing")),
    ("interfaces", ("granflow.cli", "granflow.accessor", "granflow.__main__")),
    ("package", ("granflow._aliases", "granflow")),
)

#: What a backend may import from granflow (module prefixes).
PLUGIN_ALLOWED = ("granflow.numerics", "granflow.testing")
PUBLIC_NAMESPACES = frozenset(name for name, (_, deprecated) in ALIASES.items()
                              if not deprecated)


def _module_name(path: Path, base: Path) -> str:
    parts = list(path.relative_to(base).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules(base: Path, package: str) -> dict[str, Path]:
    root = base / package
    return {_module_name(p, base): p for p in sorted(root.rglob("*.py"))}


def _imports(path: Path, name: str, known: set[str]) -> list[tuple[int, str]]:
    """``(line, module)`` for every import in ``path``, resolved to modules where known."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                found.append((node.lineno, sub if sub in known else mod))
    return found


def _layer(module: str) -> int | None:
    best: tuple[int, int] | None = None  # (prefix length, layer index)
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > best[0]:
                    best = (len(prefix), index)
    return None if best is None else best[1]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _graph(modules: dict[str, Path], prefix: str) -> dict[str, set[str]]:
    known = set(modules)
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = {m for _, m in _imports(path, name, known) if m in known and m != name}
        # a package's __init__ importing its own children is how packages work;
        # a child importing its package (or the root) is what makes a cycle
        graph[name] = {m for m in deps if not m.startswith(name + ".")}
    return {k: {m for m in v if m.startswith(prefix)} for k, v in graph.items()}


CORE = _modules(ROOT, "granflow")
PLUGIN_DIRS = sorted(p for p in (ROOT / "plugins").iterdir() if (p / "__init__.py").is_file())


def test_every_core_module_has_a_layer() -> None:
    missing = [name for name in CORE if _layer(name) is None]
    assert not missing, f"modules outside every layer (add them to LAYERS): {missing}"


def test_core_imports_follow_the_layers() -> None:
    known = set(CORE)
    offences = []
    for name, path in CORE.items():
        own = _layer(name)
        assert own is not None
        for line, mod in _imports(path, name, known):
            if not (mod == "granflow" or mod.startswith("granflow.")):
                continue
            if name == "granflow" or name == "granflow._aliases":
                continue  # the package root re-exports every layer
            target = _layer(mod)
            if mod == "granflow":
                offences.append(f"{path.relative_to(ROOT)}:{line} imports the package root "
                                "(import from the layer that defines the name)")
            elif target is None:
                offences.append(f"{path.relative_to(ROOT)}:{line} imports {mod}, in no layer")
            elif target > own:
                offences.append(f"{path.relative_to(ROOT)}:{line} ({LAYERS[own][0]}) imports "
                                f"{mod} ({LAYERS[target][0]}), a later layer")
    assert not offences, "\n".join(offences)


def test_no_import_cycle_in_the_core() -> None:
    cycles = _cycles(_graph(CORE, "granflow"))
    assert not cycles, f"import cycles: {cycles}"


@pytest.mark.parametrize("plugin", PLUGIN_DIRS, ids=lambda p: p.name)
def test_plugin_imports_only_the_public_toolkit(plugin: Path) -> None:
    modules = _modules(plugin.parent, plugin.name)
    known = set(modules)
    offences = []
    for name, path in modules.items():
        for line, mod in _imports(path, name, known):
            where = f"{path.relative_to(ROOT)}:{line}"
            if mod.startswith("granflow_") and not (
                    mod == plugin.name or mod.startswith(plugin.name + ".")):
                offences.append(f"{where} imports another backend, {mod}")
            elif mod.startswith("granflow."):
                ok = mod in PUBLIC_NAMESPACES or any(
                    mod == p or mod.startswith(p + ".") for p in PLUGIN_ALLOWED)
                if not ok:
                    offences.append(f"{where} imports {mod}: backends may import only granflow, "
                                    f"its public namespaces, {', '.join(PLUGIN_ALLOWED)}")
    assert not offences, "\n".join(offences)


@pytest.mark.parametrize("plugin", PLUGIN_DIRS, ids=lambda p: p.name)
def test_no_import_cycle_in_a_plugin(plugin: Path) -> None:
    modules = _modules(plugin.parent, plugin.name)
    cycles = _cycles(_graph(modules, plugin.name))
    assert not cycles, f"import cycles in {plugin.name}: {cycles}"


def test_the_third_party_example_follows_the_plugin_rule() -> None:
    src = ROOT / "examples" / "third_party_plugin" / "src"
    modules = _modules(src, "granflow_toy")
    uses_toolkit = False
    for name, path in modules.items():
        for _, mod in _imports(path, name, set(modules)):
            if mod.startswith("granflow."):
                assert mod in PUBLIC_NAMESPACES or mod.startswith(PLUGIN_ALLOWED), mod
            uses_toolkit |= mod.startswith("granflow.numerics")
    assert uses_toolkit, "the example should show the toolkit's door (granflow.numerics)"


def test_no_module_over_600_lines() -> None:
    long = []
    for base in (ROOT / "granflow", ROOT / "plugins"):
        for path in base.rglob("*.py"):
            n = len(path.read_text().splitlines())
            if n > 600:
                long.append(f"{path.relative_to(ROOT)}: {n} lines")
    assert not long, "\n".join(long)


def test_the_checker_sees_a_violation(tmp_path: Path) -> None:
    """The walker resolves lazy, relative and TYPE_CHECKING imports (it can fail)."""
    pkg = tmp_path / "granflow" / "core"
    pkg.mkdir(parents=True)
    (tmp_path / "granflow" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..viz import x\n"
        "def f():\n    from granflow.core import b\n")
    (pkg / "b.py").write_text("from . import a\n")
    modules = _modules(tmp_path, "granflow")
    found = _imports(modules["granflow.core.a"], "granflow.core.a", set(modules))
    assert [m for _, m in found] == ["typing", "granflow.viz", "granflow.core.b"]
    assert _cycles(_graph(modules, "granflow")) == [["granflow.core.a", "granflow.core.b"]]
    assert _layer("granflow.viz.x") > _layer("granflow.core.a")
