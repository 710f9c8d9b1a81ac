"""Bad-input catalogue, workflows (sweeps).

See ``tests/bad_input_helpers.py``: every case must raise a granflow error that
names the cause, under a watchdog (no hang).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from bad_input_helpers import (
    NAN,
    expect,
    field_scene,
)

pytestmark = pytest.mark.usefixtures("watchdog")


# ------------------------------------------------------------------ sweep
@pytest.fixture
def sweep_mod():  # type: ignore[no-untyped-def]
    import importlib

    try:
        mod = importlib.import_module("granflow.workflows.sweep")
    except ImportError:
        pytest.skip("granflow.sweep does not exist")
    return mod


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"model": "bogus"}, "bogus"),
        ({"scheduler": "bogus"}, "scheduler must be one of"),
        ({"retries": -1}, "retries must be an integer >= 0"),
        ({"retries": "2"}, "retries must be an integer >= 0"),
        ({"runs": 0}, "runs"),
        ({"params": {"b": [NAN]}}, "'b'"),
        ({"params": {"bogus": [1.0]}}, "bogus"),
        ({"workers": 0}, "workers must be an integer >= 1"),
        ({"workers": "2"}, "workers must be an integer >= 1"),
        ({"workers": True}, "workers must be an integer >= 1"),
    ],
    ids=["model", "scheduler", "retries-neg", "retries-str", "runs-0", "param-nan",
         "param-unknown", "workers-0", "workers-str", "workers-bool"],
)
def test_sweep_rejects_bad_arguments(sweep_mod: Any, tmp_path: Path, kw: dict[str, Any],
                                     match: str) -> None:
    args: dict[str, Any] = {"model": "kinematic", "store": tmp_path / "store", "scheduler": "sync",
                            "progress": False, **kw}
    model = args.pop("model")
    expect(lambda: sweep_mod.sweep(field_scene(tol=1e-2), model, **args), match, value=False)


def test_sweep_rejects_a_non_scene(sweep_mod: Any, tmp_path: Path) -> None:
    expect(lambda: sweep_mod.sweep("silo", "kinematic", store=tmp_path / "s", progress=False),
           "scene", value=False)


@pytest.mark.parametrize(
    ("prepare", "match"),
    [
        (lambda d: (d / "store").write_text("a file"), "exists and is not a directory"),
        (lambda d: ((d / "store").mkdir(), (d / "store" / "manifest.json").write_text("{}")),
         "holds a manifest.json that is not a granflow sweep manifest"),
        (lambda d: ((d / "store").mkdir(), (d / "store" / "data.csv").write_text("1,2")),
         r"is not empty \('data.csv'\) and is not a granflow sweep store"),
    ],
    ids=["file", "foreign-manifest", "not-empty"],
)
def test_sweep_refuses_a_store_that_is_not_ours(sweep_mod: Any, tmp_path: Path, prepare: Any,
                                                match: str) -> None:
    prepare(tmp_path)
    expect(lambda: sweep_mod.sweep(field_scene(tol=1e-2), "kinematic", store=tmp_path / "store",
                                   scheduler="sync", progress=False), match, value=False)
