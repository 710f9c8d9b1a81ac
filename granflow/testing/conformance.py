"""A conformance suite every model backend must pass (built-in or third-party).

Use it from a plugin's own tests::

    from granflow.testing.conformance import ModelBackendConformance

    class TestToy(ModelBackendConformance):
        model_name = "toy"

granflow runs it over every registered backend (``tests/models``).

``v >= 0`` (the downward speed) is an invariant of model output, not of data:
:func:`assert_v_nonnegative` checks it on every result, a field directly and
tracks through the field binned from them, each within the result's own
error estimate.
"""

from __future__ import annotations

import pickle
import re
import warnings
from typing import Any, ClassVar

import numpy as np
import pytest
import xarray as xr

from granflow.analysis.tracks import to_field
from granflow.core import presets
from granflow.core.scene import OBSERVABLES, Scene
from granflow.core.schema import validate
from granflow.exceptions import ParameterError
from granflow.plugin.backend import Estimate, ModelBackend
from granflow.plugin.solve import models, solve

__all__ = ["ERROR_ESTIMATE_FACTOR", "ModelBackendConformance", "assert_v_nonnegative",
           "conformance_scenes"]

#: How far a backend's ``granflow_error_estimate`` may understate its true
#: error (the kinematic PDE path's estimate is tested to agree within 10x;
#: the series and erf paths give bounds).
ERROR_ESTIMATE_FACTOR = 10.0
#: Standard errors a binned cell mean may lie below zero (Gaussian chance
#: about 1e-9 per cell), as :func:`granflow.validate` allows model output.
SIGMAS = 6.0


def conformance_scenes(backend: ModelBackend) -> list[Scene]:
    """Small paper scenes (silo and/or 45 degree hopper) the backend claims to serve."""
    wanted = tuple(o for o in OBSERVABLES if o in backend.observables)[:1]
    scenes = []
    if "silo" in backend.geometries:
        scenes.append(presets.choi2005("silo", observables=wanted, tol=1e-3))
    if "hopper" in backend.geometries:
        scenes.append(presets.choi2005("hopper", angle=45, observables=wanted, tol=1e-3))
    return scenes


def assert_v_nonnegative(ds: xr.Dataset) -> None:
    """Assert that a model's result has ``v >= 0`` within its own error estimate.

    A field: ``v >= -(ERROR_ESTIMATE_FACTOR * e + 64 eps) * max_x |v|`` in each
    row, where ``e = granflow_error_estimate`` is the relative error of ``v``
    (``max|v - v_exact| / max v`` per row) and ``eps`` the dtype's precision.
    Tracks: the field binned from them (:func:`granflow.tracks.to_field`,
    1.6 d cells) has ``v >= -(SIGMAS * v_std / sqrt(count) + 64 eps (max|v| +
    max|x, z| / dt))`` (``dt`` the frame interval: the round-off of a speed
    computed from positions) in every cell with at least 4 samples (the binned field's own per-cell
    error; a tracks result's ``granflow_error_estimate`` is only its order of
    magnitude).
    """
    if ds.attrs["granflow_kind"] == "tracks":
        field = to_field(ds)
        v = np.asarray(field["v"].values, dtype=float)
        n = np.asarray(field["count"].values, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            stderr = np.asarray(field["v_std"].values, dtype=float) / np.sqrt(n)
        # round-off: a speed is a difference of positions over a frame interval, so
        # a resting grain's speed is off by about eps * |position| / interval
        t = np.asarray(ds["time"].values, dtype=float)
        frame = float(np.min(np.diff(t))) if t.size > 1 else 1.0
        scale = max(float(np.nanmax(np.abs(ds[c].values))) for c in ("x", "z"))
        eps = 64 * np.finfo(float).eps * (float(np.nanmax(np.abs(v))) + scale / frame)
        checked = (n >= 4) & np.isfinite(v) & np.isfinite(stderr)
        allowed = SIGMAS * stderr + eps
        what = f"{SIGMAS:g} standard errors of the binned cell mean"
    else:
        v = np.asarray(ds["v"].values, dtype=float)
        error = float(ds.attrs["granflow_error_estimate"])
        assert np.isfinite(error) and error >= 0, f"granflow_error_estimate = {error!r}"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # rows without data
            row = np.nanmax(np.abs(v), axis=-1, keepdims=True)
        rel = ERROR_ESTIMATE_FACTOR * error + 64 * np.finfo(ds["v"].dtype).eps
        allowed = rel * np.broadcast_to(row, v.shape)
        checked = np.isfinite(v)
        what = f"{ERROR_ESTIMATE_FACTOR:g} x the error estimate {error:.3g} of the row maximum"
    assert checked.any(), "the result has no cell with data to check v >= 0 on"
    bad = checked & (v < -allowed)
    assert not bad.any(), (
        f"{int(bad.sum())} cell(s) have v < 0 beyond {what}: down to "
        f"{float(v[bad].min())!r} m s-1 (v >= 0 is an invariant of model output)")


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
            assert_v_nonnegative(ds)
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
