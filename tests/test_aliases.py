"""Old and short module paths (``granflow._aliases``): the same module, a warning when old."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings

import pytest

import granflow
from granflow._aliases import ALIASES

PUBLIC = sorted(name for name, (_, old) in ALIASES.items() if not old)
DEPRECATED = sorted(name for name, (_, old) in ALIASES.items() if old)


@pytest.mark.parametrize("name", sorted(ALIASES))
def test_an_alias_is_the_module_itself(name: str) -> None:
    target = ALIASES[name][0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        assert importlib.import_module(name) is importlib.import_module(target)


@pytest.mark.parametrize("name", DEPRECATED)
def test_an_old_path_warns_naming_the_new_one(name: str) -> None:
    """A fresh interpreter, so the first import (the one that warns) happens here."""
    code = (f"import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
            f"try:\n    import {name}\nexcept DeprecationWarning as w:\n    print(w)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert f"{name} is deprecated" in out and ALIASES[name][0] in out


def test_public_namespaces_do_not_warn() -> None:
    code = ("import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
            + "".join(f"import {name}\n" for name in PUBLIC)
            + "from granflow.scenes import choi2005\nfrom granflow.closures import power\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_old_paths_work_as_attributes_too() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # warned once, at first import
        schema = granflow.__getattr__("schema")
    assert schema is importlib.import_module("granflow.core.schema")
    with pytest.raises(AttributeError, match="no_such_thing"):
        granflow.__getattr__("no_such_thing")


def test_functions_keep_their_names() -> None:
    """``granflow.solve`` and ``granflow.sweep`` are functions, not module aliases."""
    assert "granflow.solve" not in ALIASES and "granflow.sweep" not in ALIASES
    assert callable(granflow.solve) and callable(granflow.sweep)
    assert granflow.solve.__module__ == "granflow.plugin.solve"


def test_importing_an_old_module_path_keeps_the_public_function_of_that_name():
    # `import granflow.compare` (the deprecated module path) set the module on the
    # package and replaced the function granflow.compare for every later caller
    import subprocess
    import sys

    code = ("import warnings, granflow\n"
            "warnings.simplefilter('ignore', DeprecationWarning)\n"
            "import granflow.compare, granflow.fitting\n"
            "print(callable(granflow.compare), type(granflow.compare).__name__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split()
    assert out == ["True", "function"]
