"""The backend contract, the registry's validation, solve() and the planner."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import granflow
from granflow import (
    Estimate,
    ModelBackend,
    ModelNotFoundError,
    ParameterError,
    ParameterSpec,
    PluginConflictError,
    PluginError,
    SceneError,
)
from granflow.plugin.planner import plan
from granflow.plugin.registry import ModelRegistry


class Plug(ModelBackend):
    """Uniform plug flow v = Q / L(z): exact only far above the orifice."""

    name = "testplug"
    description = "plug flow"
    observables = frozenset({"velocity"})
    geometries = frozenset({"silo"})
    parameters = (
        ParameterSpec(name="scale", units="1", default=1.0, positive=True, bounds=(None, 10.0)),
        ParameterSpec(name="label", type=str, default="a", choices=("a", "b")),
        ParameterSpec(name="n", type=int, default=3, bounds=(1, None), units="1"),
    )

    def solve(self, scene, /, *, scale, label, n):
        g = scene.geometry
        x = np.linspace(-g.width / 2, g.width / 2, 5)
        z = np.asarray(scene.heights or (0.1,))
        v = np.full((len(z), len(x)), scale * scene.plug_speed)
        ds = granflow.field_dataset(x, z, v, 0 * v, scene=scene)
        ds.attrs.update(granflow_method="plug", granflow_error_estimate=0.5)
        return ds

    def estimate(self, scene, /, *, scale, label, n):
        return Estimate(seconds=1e-9, error=0.5, method="plug", reason="cheap and rough")


class Exact(Plug):
    name = "testexact"
    parameters = ()
    observables = frozenset({"velocity", "stream_function"})

    def solve(self, scene, /):
        ds = super().solve(scene, scale=1.0, label="a", n=1)
        ds.attrs["granflow_error_estimate"] = 1e-9
        return ds

    def estimate(self, scene, /):
        return Estimate(seconds=1e-8, error=1e-9, method="exact", reason="exact")


def test_solve_stamps_provenance(register_backend, silo_scene):
    register_backend(Plug)
    ds = granflow.solve(silo_scene, model="testplug", scale=2)
    assert ds.attrs["granflow_model"] == "testplug"
    assert json.loads(ds.attrs["granflow_params"]) == {"scale": 2.0, "label": "a", "n": 3}
    assert ds.attrs["granflow_version"] == granflow.__version__
    assert ds.attrs["granflow_method"] == "plug"
    assert ds.attrs["granflow_error_estimate"] == 0.5
    assert ds.attrs["granflow_wall_time_s"] >= 0
    assert "solve(model='testplug')" in ds.attrs["history"]
    np.testing.assert_allclose(ds["v"], 2 * silo_scene.plug_speed)
    assert "testplug" in granflow.models()


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"colour": 1},
         r"unknown parameter\(s\) 'colour' for model 'testplug'; its parameters: scale"),
        ({"scale": -1.0},
         r"parameter 'scale' of model 'testplug' must be float > 0 <= 10.0, got -1.0"),
        ({"scale": 11}, "must be float > 0 <= 10.0"),
        ({"scale": math.nan}, "must be finite"),
        ({"scale": "big"}, "must be float > 0 <= 10.0 1, got 'big' of type str|must be float"),
        ({"scale": True}, "parameter 'scale'"),
        ({"label": "c"}, r"parameter 'label' .* must be one of 'a', 'b', got 'c'"),
        ({"n": 2.5}, "parameter 'n' of model 'testplug' must be an integer"),
        ({"n": 0}, "parameter 'n' of model 'testplug' must be int >= 1"),
    ],
)
def test_bad_parameters(register_backend, silo_scene, params, match):
    register_backend(Plug)
    with pytest.raises(ParameterError, match=match):
        granflow.solve(silo_scene, model="testplug", **params)


def test_unknown_model_and_incapable_scene(register_backend, silo_scene, hopper_scene):
    register_backend(Plug)
    register_backend(Exact)
    with pytest.raises(ModelNotFoundError, match="no model called 'nope'; registered:.*testplug"):
        granflow.solve(silo_scene, model="nope")
    with pytest.raises(ModelNotFoundError, match="does not support the hopper geometry"):
        granflow.solve(hopper_scene, model="testplug")
    stream = silo_scene.replace(observables=("velocity", "stream_function"))
    with pytest.raises(ModelNotFoundError,
                       match=r"cannot produce stream_function.*models that can: .*testexact"):
        granflow.solve(stream, model="testplug")
    with pytest.raises(SceneError, match="scene must be a granflow.Scene"):
        granflow.solve("silo", model="testplug")


def test_unavailable_backend_says_what_to_install(register_backend, silo_scene):
    class Missing(Plug):
        name = "testmissing"
        requires = ("granflow_no_such_module",)
        install_hint = "pip install granflow[nothing]"

    register_backend(Missing)
    with pytest.raises(ModelNotFoundError,
                       match=r"needs granflow_no_such_module.*pip install granflow\[nothing\]"):
        granflow.solve(silo_scene, model="testmissing")


def test_planner_picks_the_cheapest_that_meets_tol(register_backend, silo_scene):
    register_backend(Plug)
    register_backend(Exact)
    rough = silo_scene.replace(tol=0.9)
    assert plan(rough).model == "testplug"
    choice = plan(silo_scene)  # tol 1e-3: only the exact one meets it
    assert choice.model == "testexact"
    assert "chose 'testexact'" in choice.explanation
    assert "not 'testplug'" in choice.explanation
    ds = granflow.solve(silo_scene)
    assert ds.attrs["granflow_model"] == "testexact"
    assert "chose 'testexact'" in ds.attrs["granflow_plan"]
    # parameters restrict the candidates to backends that accept them
    assert plan(silo_scene, scale=2.0).model == "testplug"


def test_backend_returning_garbage_is_a_plugin_error(register_backend, silo_scene):
    class Bad(Plug):
        name = "testbad"

        def solve(self, scene, /, *, scale, label, n):
            ds = super().solve(scene, scale=scale, label=label, n=n)
            del ds.attrs["granflow_error_estimate"]
            return ds

    register_backend(Bad)
    with pytest.raises(PluginError, match="did not record 'granflow_error_estimate'"):
        granflow.solve(silo_scene, model="testbad")


def _define(name="okname", **attrs):
    ns = {"name": name, "observables": frozenset({"velocity"}), **attrs}
    if "solve" not in ns:
        def solve(self, scene, /):
            raise AssertionError
        ns["solve"] = solve
    return type("B", (ModelBackend,), ns)


def _kw(self, scene, /, **kw):
    raise AssertionError


def _positional(self, scene, b):
    raise AssertionError


def _keyword(self, scene, /, *, b):
    raise AssertionError


@pytest.mark.parametrize(
    ("backend", "match"),
    [
        (int, "not a granflow.ModelBackend subclass"),
        (_define("Bad-Name"), "invalid name 'Bad-Name'"),
        (_define("auto"), "invalid name 'auto'"),
        (_define(observables=frozenset({"pressure"})), "observables"),
        (_define(geometries=frozenset({"cone"})), "geometries"),
        (_define(solve=_kw), "must list its parameters explicitly"),
        (_define(solve=_positional), "positional-only"),
        (_define(solve=_keyword), r"keywords \['b'\] must equal its declared parameters \[\]"),
        (_define(parameters=("b",)), "must be granflow.ParameterSpec"),
    ],
)
def test_registry_rejects_bad_backends(backend, match):
    registry = ModelRegistry()
    registry.current_provider = "'acme' (acme 1.0)"
    with pytest.raises(PluginError, match=match) as info:
        registry.add(backend)
    if backend is not int:
        assert "acme" in str(info.value)


def test_registry_conflict_names_both_providers(monkeypatch):
    # strict mode only since issue 19 (tolerant mode keeps the first: the next test)
    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "1")
    registry = ModelRegistry()
    registry.current_provider = "'one' (dist-one 1.0)"
    registry.add(Plug)
    registry.current_provider = "'two' (dist-two 0.3)"

    class Other(Plug):
        name = "testplug"

    with pytest.raises(PluginConflictError,
                       match=r"'one' \(dist-one 1.0\) and 'two' \(dist-two 0.3\)"):
        registry.add(Other)
    registry.add(Plug)  # the same class again is not a conflict


def test_registry_conflict_keeps_the_first_in_tolerant_mode(monkeypatch):
    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "0")
    registry = ModelRegistry()
    registry.current_provider = "'one' (dist-one 1.0)"
    registry.add(Plug)

    class Other(Plug):
        name = "testplug"

    registry.current_provider = "'two' (dist-two 0.3)"
    with pytest.warns(granflow.GranflowPluginWarning,
                      match=r"model 'testplug' is provided by two plugins: 'one' \(dist-one 1.0\) "
                            r"and 'two' \(dist-two 0.3\); keeping the first, 'one'"):
        registry.add(Other)
    assert type(registry.get("testplug")) is Plug
    assert registry.provider("testplug") == "'one' (dist-one 1.0)"
    registry.add(Other, replace=True)  # an explicit replacement is not a conflict
    assert type(registry.get("testplug")) is Other


@pytest.mark.parametrize("mode", ["tolerant", "strict"])
def test_metric_registry_conflict(monkeypatch, mode):
    from granflow.plugin.registry import MetricRegistry

    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "1" if mode == "strict" else "0")
    registry = MetricRegistry()
    registry.current_provider = "'one' (dist-one 1.0)"

    def first(ds):  # type: ignore[no-untyped-def]
        return 1

    def second(ds):  # type: ignore[no-untyped-def]
        return 2

    registry.add("score", first)
    registry.current_provider = "'two' (dist-two 0.3)"
    match = r"metric 'score' is provided by two plugins: 'one' \(dist-one 1.0\) and 'two'"
    if mode == "strict":
        with pytest.raises(PluginConflictError, match=match):
            registry.add("score", second)
    else:
        with pytest.warns(granflow.GranflowPluginWarning, match=match):
            registry.add("score", second)
    assert registry.get("score").func is first
    registry.add("score", first)  # the same function again is not a conflict


def test_model_not_found_is_a_key_error_with_a_readable_message():
    registry = ModelRegistry()
    with pytest.raises(KeyError) as info:
        registry.get("x")
    assert str(info.value).startswith("no model called 'x'")
