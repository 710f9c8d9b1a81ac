"""Run the shared conformance suite over every registered backend."""

from __future__ import annotations

import pytest

import granflow
from granflow.testing.conformance import ModelBackendConformance

#: Short runs for the particle backends (physical seconds).
PARAMS = {
    "spot": {"duration": 0.02, "warmup": 0.0, "seed": 1},
    "void": {"duration": 0.2, "warmup": 0.0, "seed": 1},
}


class TestEveryBackend(ModelBackendConformance):
    """The suite, parametrised over ``granflow.models()``."""

    @pytest.fixture(params=sorted(granflow.models()))
    def conformance_model(self, request):  # type: ignore[override]
        return request.param

    @pytest.fixture
    def conformance_params(self, conformance_model):  # type: ignore[override]
        return dict(PARAMS.get(conformance_model, {}))
