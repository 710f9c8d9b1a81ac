"""Intersphinx inventories written from the installed packages (no network).

The build must pass with warnings as errors on a machine without internet
access, so the inventories of Python, NumPy, SciPy, xarray, pandas,
matplotlib, dask.distributed and pluggy are not downloaded: this module walks
the installed packages (their public names, classes and their public
members) and writes one ``objects.inv`` per project, whose links point at
that project's published documentation with the URL layout it uses.
:data:`conf.intersphinx_mapping` then reads those local files. A name this
walk misses is reported by the nitpicky build like any broken reference.
"""

from __future__ import annotations

import builtins
import importlib
import inspect
import pkgutil
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

Entry = tuple[str, str, str]  # (name, role, uri)

_PY_TYPES = {"str", "int", "float", "complex", "bool", "list", "tuple", "dict", "set",
             "frozenset", "bytes", "bytearray", "range", "memoryview", "object", "type",
             "slice"}


def _public(module: ModuleType) -> list[str]:
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n in vars(module) if not n.startswith("_")]
    return [n for n in names if isinstance(n, str)]


def _role(obj: object) -> str:
    if inspect.isclass(obj):
        return "exception" if issubclass(obj, BaseException) else "class"
    if inspect.ismodule(obj):
        return "module"
    if callable(obj):
        return "function"
    return "data"


def _walk(root: str, packages: list[str], max_depth: int = 3) -> Iterator[tuple[str, object]]:
    seen: set[str] = set()
    for modname in packages:
        try:
            module = importlib.import_module(modname)
        except Exception:  # noqa: BLE001 - an optional submodule missing is not an error
            continue
        if modname.count(".") - root.count(".") > max_depth:
            continue
        yield modname, module
        for name in _public(module):
            try:
                obj = getattr(module, name)
            except Exception:  # noqa: BLE001
                continue
            full = f"{modname}.{name}"
            if full in seen or inspect.ismodule(obj):
                continue
            seen.add(full)
            yield full, obj
            if inspect.isclass(obj):
                for member in dir(obj):
                    if member.startswith("_"):
                        continue
                    yield f"{full}.{member}", getattr(obj, member, None)


def _entries(root: str, packages: list[str],
             uri: Callable[[str, str, object], str]) -> list[Entry]:
    out: dict[tuple[str, str], str] = {}
    for full, obj in _walk(root, packages):
        parent = full.rsplit(".", 1)[0]
        if inspect.ismodule(obj):
            role = "module"
        elif full.count(".") and inspect.isclass(_resolve(parent)) and not inspect.isclass(obj):
            role = "attribute" if not callable(obj) or isinstance(obj, property) else "method"
        else:
            role = _role(obj)
        out[(full, role)] = uri(full, role, obj)
    return [(name, role, link) for (name, role), link in sorted(out.items())]


def _resolve(dotted: str) -> object:
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:i]))
        except Exception:  # noqa: BLE001
            continue
        for part in parts[i:]:
            obj = getattr(obj, part, None)
        return obj
    return None


def _generated(prefix: str) -> Callable[[str, str, object], str]:
    """``<prefix><name>.html#<name>`` (numpy, scipy, xarray, pandas layout)."""

    def uri(name: str, role: str, obj: object) -> str:
        if role == "module":
            return f"{prefix}{name}.html#module-{name}"
        page = name
        if role in ("method", "attribute"):
            page = name  # one page per method in these projects
        return f"{prefix}{page}.html#{name}"

    return uri


def _python() -> list[Entry]:
    base = "library/"
    entries: list[Entry] = []
    for name in dir(builtins):
        obj = getattr(builtins, name)
        if name.startswith("_"):
            continue
        if inspect.isclass(obj) and issubclass(obj, BaseException):
            entries.append((name, "exception", f"{base}exceptions.html#{name}"))
        elif name in _PY_TYPES:
            page = "functions" if name in {"object", "type", "slice", "range"} else "stdtypes"
            entries.append((name, "class", f"{base}{page}.html#{name}"))
            entries.append((name, "function", f"{base}functions.html#{name}"))
        elif callable(obj):
            entries.append((name, "function", f"{base}functions.html#{name}"))
    for const in ("None", "True", "False", "Ellipsis", "NotImplemented"):
        entries.append((const, "data", f"{base}constants.html#{const}"))
    stdlib = {"os": "os", "os.path": "os.path", "pathlib": "pathlib", "typing": "typing",
              "collections.abc": "collections.abc", "collections": "collections",
              "numbers": "numbers", "json": "json", "doctest": "doctest", "enum": "enum",
              "dataclasses": "dataclasses", "warnings": "warnings", "abc": "abc",
              "argparse": "argparse", "concurrent.futures": "concurrent.futures",
              "subprocess": "subprocess", "tempfile": "tempfile", "io": "io",
              "datetime": "datetime", "functools": "functools", "types": "types",
              "contextlib": "contextlib", "importlib.metadata": "importlib.metadata",
              "sys": "sys", "tomllib": "tomllib", "shutil": "shutil", "logging": "logging"}
    for modname, page in stdlib.items():
        try:
            module = importlib.import_module(modname)
        except ImportError:
            continue
        entries.append((modname, "module", f"{base}{page}.html#module-{modname}"))
        for name in _public(module):
            obj = getattr(module, name, None)
            full = f"{modname}.{name}"
            role = _role(obj) if obj is not None else "data"
            if role == "module":
                continue
            entries.append((full, role, f"{base}{page}.html#{full}"))
            if inspect.isclass(obj):
                for member in vars(obj):
                    if not member.startswith("_"):
                        entries.append((f"{full}.{member}", "method",
                                        f"{base}{page}.html#{full}.{member}"))
    for term in ("sequence", "iterable", "mapping", "path-like object", "file object",
                 "generator", "context manager", "hashable", "callable", "module"):
        anchor = "term-" + term.replace(" ", "-")
        entries.append((term, "std:term", f"glossary.html#{anchor}"))
    entries.append(("bltin-boolean-values", "std:label",
                    f"{base}stdtypes.html#bltin-boolean-values"))
    for name in ("str", "list", "dict", "tuple", "float", "int", "bytes", "set"):
        for member in vars(getattr(builtins, name)):
            if not member.startswith("_"):
                entries.append((f"{name}.{member}", "method",
                                f"{base}stdtypes.html#{name}.{member}"))
    return entries


def _submodules(package: str, names: list[str] | None = None) -> list[str]:
    if names is not None:
        return [package] + [f"{package}.{n}" for n in names]
    module = importlib.import_module(package)
    subs = [package]
    for info in pkgutil.iter_modules(getattr(module, "__path__", [])):
        if not info.name.startswith("_") and "test" not in info.name:
            subs.append(f"{package}.{info.name}")
    return subs


PROJECTS: dict[str, tuple[str, Callable[[], list[Entry]]]] = {}


def _project(name: str, url: str, builder: Callable[[], list[Entry]]) -> None:
    PROJECTS[name] = (url, builder)


_project("python", "https://docs.python.org/3/", _python)
def _numpy() -> list[Entry]:
    entries = _entries(
        "numpy", _submodules("numpy", ["random", "linalg", "fft", "typing", "polynomial", "ma"]),
        _generated("reference/generated/"))
    for term in ("array_like", "array", "ndarray", "dtype", "broadcast", "view", "scalar"):
        entries.append((term, "std:term", f"glossary.html#term-{term.replace('_', '-')}"))
    entries.append(("arrays.scalars", "std:label", "reference/arrays.scalars.html#arrays-scalars"))
    entries.append(("numpy.random.Generator", "class",
                    "reference/random/generator.html#numpy.random.Generator"))
    entries.append(("numpy.random.SeedSequence", "class",
                    "reference/random/bit_generators/generated/numpy.random.SeedSequence.html"
                    "#numpy.random.SeedSequence"))
    return entries


_project("numpy", "https://numpy.org/doc/stable/", _numpy)
_project("scipy", "https://docs.scipy.org/doc/scipy/", lambda: _entries(
    "scipy", _submodules("scipy", ["optimize", "linalg", "interpolate", "integrate", "special",
                                   "stats", "sparse", "signal", "ndimage", "spatial"]),
    _generated("reference/generated/")))
_project("xarray", "https://docs.xarray.dev/en/stable/", lambda: _entries(
    "xarray", ["xarray"], _generated("generated/")))
_project("pandas", "https://pandas.pydata.org/docs/", lambda: _entries(
    "pandas", ["pandas"], _generated("reference/api/")))
_project("matplotlib", "https://matplotlib.org/stable/", lambda: _entries(
    "matplotlib", ["matplotlib", "matplotlib.figure", "matplotlib.axes", "matplotlib.pyplot",
                   "matplotlib.colors"], _generated("api/_as_gen/")))
_project("distributed", "https://distributed.dask.org/en/stable/", lambda: _entries(
    "distributed", ["distributed"], lambda n, r, o: f"api.html#{n}"))
_project("pluggy", "https://pluggy.readthedocs.io/en/stable/", lambda: _entries(
    "pluggy", ["pluggy"], lambda n, r, o: f"api_reference.html#{n}"))


def write_inventory(path: Path, project: str, version: str, entries: list[Entry]) -> None:
    """Write a Sphinx v2 ``objects.inv`` (header, then zlib-compressed lines)."""
    header = (f"# Sphinx inventory version 2\n# Project: {project}\n# Version: {version}\n"
              "# The remainder of this file is compressed using zlib.\n").encode()
    lines = []
    for name, role, uri in entries:
        domain_role = role if ":" in role else f"py:{role}"
        if " " in name and not domain_role.startswith("std:"):
            continue
        lines.append(f"{name} {domain_role} 1 {uri} -\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + zlib.compress("".join(lines).encode()))


def build_all(folder: Path) -> dict[str, tuple[str, str]]:
    """Write every project's inventory into ``folder``; the intersphinx mapping."""
    mapping: dict[str, tuple[str, str]] = {}
    for name, (url, builder) in PROJECTS.items():
        target = folder / f"{name}.inv"
        if not target.exists():
            try:
                version = importlib.import_module(name).__version__  # type: ignore[attr-defined]
            except Exception:  # noqa: BLE001
                version = ""
            write_inventory(target, name, str(version), builder())
        mapping[name] = (url, str(target))
    return mapping
