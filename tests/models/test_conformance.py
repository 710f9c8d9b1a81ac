"""Run the shared conformance suite over every registered backend."""

from __future__ import annotations

import pytest

import granflow
from granflow.testing.conformance import ModelBackendConformance

#: Short runs for the particle backends (physical seconds).
PARAMS = {
    "spot": {"duration": 0.02, "warmup": 0.0, "seed": 1},
    "void": {"duration": 0.2, "warmup": 0.0, "seed": 1},
    "dem": {"duration": 0.016, "warmup": 0.0, "settle": 0.05, "seed": 1},
}

#: Backends whose conformance run is too long for the default suite (the paper's
#: silo is about 12,000 disks for DEM: minutes of LAMMPS); run with -m slow.
#: tests/dem runs the cheap parts of the suite for dem on every default run.
SLOW = frozenset({"dem"})


class TestEveryBackend(ModelBackendConformance):
    """The suite, parametrised over ``granflow.models()``."""

    @pytest.fixture(params=[
        pytest.param(name, marks=pytest.mark.slow) if name in SLOW else name
        for name in sorted(granflow.models())
    ])
    def conformance_model(self, request):  # type: ignore[override]
        return request.param

    @pytest.fixture
    def conformance_params(self, conformance_model):  # type: ignore[override]
        return dict(PARAMS.get(conformance_model, {}))
