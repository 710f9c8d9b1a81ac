"""A conformance suite every model backend must pass (built-in or third-party).

Use it from a plugin's own tests::

    from granflow.testing.conformance import ModelBackendConformance

    class TestToy(ModelBackendConformance):
        model_name = "toy"

granflow runs it over every registered backend (``tests/models``).
"""

from __future__ import annotations

import pickle
import re
from typing import Any, ClassVar

import numpy as np
import pytest

from granflow.core import presets
from granflow.core.scene import OBSERVABLES, Scene
from granflow.core.schema import validate
from granflow.exceptions import ParameterError
from granflow.plugin.backend import Estimate, ModelBackend
from granflow.plugin.solve import models, solve

__all__ = ["ModelBackendConformance", "conformance_scenes"]


def conformance_scenes(backend: ModelBackend) -> list[Scene]:
    """Small paper scenes (silo and/or 45 degree hopper) the backend claims to serve."""
    wanted = tuple(o for o in OBSERVABLES if o in backend.observables)[:1]
    scenes = []
    if "silo" in backend.geometries:
        scenes.append(presets.choi2005("silo", observables=wanted, tol=1e-3))
    if "hopper" in backend.geometries:
        scenes.append(presets.choi2005("hopper", angle=45, observables=wanted, tol=1e-3))
    return scenes


class ModelBackendConformance:
    """Mixin of pytest tests; set :attr:`model_name` (and optionally :attr:`params`)."""

    #: The backend under test.
    model_name: ClassVar[str] = ""
    #: Parameters passed to every solve (e.g. short durations for particle models).
    params: ClassVar[dict[str, Any]] = {}

    @pytest.fixture
    def conformance_model(self) -> str:
        """The backend's name (override this fixture to parametrise)."""
        return self.model_name

    @pytest.fixture
    def conformance_params(self) -> dict[str, Any]:
        """Parameters for every solve (override this fixture to vary by model)."""
        return dict(self.params)

    @pytest.fixture
    def backend(self, conformance_model: str) -> ModelBackend:
        """The registered backend under test (fails if missing, skips if unavailable)."""
        model_name = conformance_model
        registered = models()
        if model_name not in registered:
            pytest.fail(f"model {model_name!r} is not registered; installed: {sorted(registered)}")
        backend = registered[model_name]
        reason = backend.unavailable_reason()
        if reason is not None:
            pytest.skip(reason)
        return backend

    def test_capabilities_are_well_formed(self, backend: ModelBackend) -> None:
        """Name, description, observables and parameter specs are well formed."""
        assert re.fullmatch(r"[a-z][a-z0-9_]*", backend.name)
        assert backend.description, "describe the backend in one line"
        assert set(backend.observables) <= set(OBSERVABLES)
        for spec in backend.parameters:
            assert isinstance(spec.units, str)
            assert spec.allowed()

    def test_solves_its_scenes_with_a_valid_result(
        self, backend: ModelBackend, conformance_params: dict[str, Any]
    ) -> None:
        """Every scene the backend claims solves to a valid, picklable result."""
        for scene in conformance_scenes(backend):
            ds = solve(scene, model=backend.name, **conformance_params)
            validate(ds)
            assert ds.attrs["granflow_model"] == backend.name
            assert np.isfinite(ds.attrs["granflow_error_estimate"])
            assert Scene.from_attrs(ds.attrs) == scene
            if ds.attrs["granflow_kind"] == "field":
                v = ds["v"].values
                inside = np.isfinite(v)
                assert inside.any()
                assert np.all(v[inside] >= -1e-12 * np.max(np.abs(v[inside])))
            pickle.loads(pickle.dumps(ds))

    def test_estimate_is_an_estimate(
        self, backend: ModelBackend, conformance_params: dict[str, Any]
    ) -> None:
        """``estimate`` returns an :class:`Estimate` with positive time, non-negative error."""
        for scene in conformance_scenes(backend):
            params = backend.check_params(dict(conformance_params))
            est = backend.estimate(scene, **params)
            assert isinstance(est, Estimate)
            assert est.seconds > 0
            assert est.error >= 0

    def test_rejects_unknown_parameters(self, backend: ModelBackend) -> None:
        """An unknown keyword is a :class:`ParameterError`."""
        scene = conformance_scenes(backend)[0]
        with pytest.raises(ParameterError, match="unknown parameter"):
            solve(scene, model=backend.name, no_such_parameter=1.0)
