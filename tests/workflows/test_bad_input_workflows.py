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
    ],
    ids=["model", "scheduler", "retries-neg", "retries-str", "runs-0", "param-nan",
         "param-unknown"],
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
