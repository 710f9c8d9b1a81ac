"""Run the shared conformance suite over every registered backend."""

from __future__ import annotations

import pytest

import granflow
from granflow.testing.conformance import ModelBackendConformance


class TestEveryBackend(ModelBackendConformance):
    """The suite, parametrised over ``granflow.models()``."""

    @pytest.fixture(params=sorted(granflow.models()))
    def conformance_model(self, request):  # type: ignore[override]
        return request.param
