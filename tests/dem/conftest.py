"""The shared DEM run of ``tests/dem``: the tiny silo, simulated once per session.

L = 16 d, W = 6 d (narrower 2-D orifices clog by arching), H = 26 d (filled to
22 d: about 370 disks), 3 tau of warm-up and 8.6 tau of recording; a few
seconds of LAMMPS on one core. Skipped without LAMMPS.
"""

from __future__ import annotations

import importlib.util

import pytest

D = 3e-3
L_SILO, W_SILO, H_SILO = 16 * D, 6 * D, 26 * D


@pytest.fixture(scope="session")
def dem_silo():
    """Tracks of the tiny silo (seed 7, warm-up 0.05 s, recording 0.15 s)."""
    if importlib.util.find_spec("lammps") is None:
        pytest.skip("lammps is not installed")
    import granflow

    backend = granflow.models()["dem"]
    if backend.unavailable_reason() is not None:
        pytest.skip(backend.unavailable_reason())
    scene = granflow.Scene(granflow.Silo(L_SILO, W_SILO, H_SILO), D, 1e-3,
                           observables=("tracks",))
    return granflow.solve(scene, model="dem", seed=7, warmup=0.05, duration=0.15)
