"""Old and short module paths, served by the modules that now hold them.

The core was flat until 0.2; its modules now live in layers (see
:mod:`granflow`). Two kinds of path are kept importable here, each one line
of :data:`ALIASES`:

* **public namespaces** (``granflow.scenes``, ``granflow.metrics``, ...):
  the short names the README documents; permanent, no warning;
* **old module paths** (``granflow.study``, ``granflow.registry``, ...):
  kept for one release; importing one gives a :class:`DeprecationWarning`
  naming the new path.

``import granflow.scenes`` returns the very module object of
``granflow.core.presets`` (not a copy), so monkeypatching either is the same.
``granflow.solve`` and ``granflow.sweep`` are functions of the package and
have no module alias: import ``granflow.plugin.solve`` or
``granflow.workflows.sweep``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType

__all__ = ["ALIASES", "install"]

#: old or short path -> (module that holds it, deprecated?)
ALIASES: dict[str, tuple[str, bool]] = {
    "granflow.closures": ("granflow.core.closures", False),
    "granflow.scenes": ("granflow.core.presets", False),
    "granflow.metrics": ("granflow.analysis.metrics", False),
    "granflow.tracks": ("granflow.analysis.tracks", False),
    "granflow.linking": ("granflow.analysis.linking", False),
    "granflow.ingest": ("granflow.analysis.ingest", False),
    "granflow.plots": ("granflow.viz.fields", False),
    "granflow.plots_tracks": ("granflow.viz.tracks", False),
    "granflow.geometry": ("granflow.core.geometry", True),
    "granflow.scene": ("granflow.core.scene", True),
    "granflow.schema": ("granflow.core.schema", True),
    "granflow.io": ("granflow.core.io", True),
    "granflow.model": ("granflow.plugin.backend", True),
    "granflow.registry": ("granflow.plugin.registry", True),
    "granflow.hookspecs": ("granflow.plugin.hookspecs", True),
    "granflow.plugin_manager": ("granflow.plugin.manager", True),
    "granflow.planner": ("granflow.plugin.planner", True),
    "granflow.particles": ("granflow.numerics.particles", True),
    "granflow.packing": ("granflow.numerics.packing", True),
    "granflow.compare": ("granflow.analysis.compare", True),
    "granflow.fitting": ("granflow.analysis.fitting", True),
    "granflow.study": ("granflow.workflows.study", True),
    "granflow.report": ("granflow.workflows.study.report", True),
    "granflow.bench": ("granflow.workflows.bench", True),
}


class _AliasLoader(importlib.abc.Loader):
    def __init__(self, target: str, deprecated: bool) -> None:
        self.target, self.deprecated = target, deprecated

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return None  # a placeholder; exec_module puts the real module in its place

    def exec_module(self, module: ModuleType) -> None:
        name = module.__name__
        if self.deprecated:
            warnings.warn(f"{name} is deprecated and will be removed in the next release; "
                          f"import {self.target} instead", DeprecationWarning, stacklevel=2)
        sys.modules[name] = importlib.import_module(self.target)


class _AliasFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: object, target: object = None
                  ) -> importlib.machinery.ModuleSpec | None:
        entry = ALIASES.get(fullname)
        if entry is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(*entry))


_FINDER = _AliasFinder()


class _Package(ModuleType):
    """The type of the ``granflow`` package object.

    Importing an old module path such as ``granflow.compare`` makes Python set
    the module as an attribute of the package, which would replace the public
    function ``granflow.compare`` of the same name (in any later caller). An
    alias module never replaces an attribute that is not a module.
    """

    def __setattr__(self, name: str, value: object) -> None:
        if (isinstance(value, ModuleType) and f"{self.__name__}.{name}" in ALIASES
                and not isinstance(self.__dict__.get(name, value), ModuleType)):
            return
        super().__setattr__(name, value)

    def __reduce__(self) -> tuple[object, tuple[str]]:
        # pickled by reference, as a plain module is (dask ships functions that name it)
        return importlib.import_module, (self.__name__,)


def install() -> None:
    """Put the alias finder on :data:`sys.meta_path` (once)."""
    if _FINDER not in sys.meta_path:
        sys.meta_path.append(_FINDER)
    root = sys.modules.get(__name__.rpartition(".")[0])
    if root is not None and type(root) is ModuleType:
        root.__class__ = _Package
