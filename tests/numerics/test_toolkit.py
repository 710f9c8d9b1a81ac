"""The public backend toolkit ``granflow.numerics``: light to import, documented, usable."""

from __future__ import annotations

import importlib
import subprocess
import sys

import numpy as np
import pytest

import granflow
import granflow.numerics as gn

MODULES = ["granflow.numerics", "granflow.numerics.grid", "granflow.numerics.checks",
           "granflow.numerics.packing", "granflow.numerics.particles",
           "granflow.numerics.continuum"]


def test_importing_the_toolkit_does_not_import_numba() -> None:
    code = ("import sys, granflow.numerics, granflow.numerics.grid, granflow.numerics.checks, "
            "granflow.numerics.particles, granflow.numerics.continuum; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False"]


@pytest.mark.parametrize("name", MODULES)
def test_every_public_name_is_documented(name: str) -> None:
    mod = importlib.import_module(name)
    assert mod.__doc__ and mod.__all__
    for item in mod.__all__:
        obj = getattr(mod, item)
        if callable(obj):
            assert getattr(obj, "__doc__", None), f"{name}.{item} has no docstring"


def test_output_grid_spans_the_container_at_the_scene_heights() -> None:
    scene = granflow.scenes.choi2005()
    x, z = gn.output_grid(scene, None)
    w = scene.geometry.width
    assert x[0] == pytest.approx(-w / 2) and x[-1] == pytest.approx(w / 2)
    np.testing.assert_allclose(np.diff(x), w / (x.size - 1), rtol=1e-12)
    assert x.size >= 65
    np.testing.assert_array_equal(z, np.asarray(scene.heights))


def test_the_provenance_and_progress_doors_are_the_core_ones() -> None:
    from granflow.core import progress, provenance

    assert gn.to_json is provenance.to_json and gn.append_history is provenance.append_history
    assert gn.Progress is progress.Progress
    from granflow.numerics import particles

    assert particles.Progress is progress.Progress
