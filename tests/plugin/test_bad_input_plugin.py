"""Bad-input catalogue, plugin host and backends (solve, parameters, impossible containers).

See ``tests/bad_input_helpers.py``: every case must raise a granflow error that
names the cause, under a watchdog (no hang).
"""

from __future__ import annotations

import signal
from typing import Any

import numpy as np
import pytest
from bad_input_helpers import (
    INF,
    NAN,
    D,
    expect,
    field_scene,
    tracks_scene,
)

import granflow
import granflow.cli

pytestmark = pytest.mark.usefixtures("watchdog")


# ------------------------------------------------------------------ solve
def test_solve_rejects_a_non_scene() -> None:
    expect(lambda: granflow.solve(None, "kinematic"), "scene must be a granflow.Scene",
           exc=granflow.SceneError)
    expect(lambda: granflow.solve({"width": 1}, "kinematic"), "scene must be a granflow.Scene",
           exc=granflow.SceneError)


@pytest.mark.parametrize("model", ["bogus", 3, "", "KINEMATIC"])
def test_solve_rejects_unknown_models(model: Any) -> None:
    expect(lambda: granflow.solve(field_scene(), model), "no model called", value=False,
           exc=granflow.ModelNotFoundError)


@pytest.mark.parametrize(("model", "scene"), [("kinematic", "tracks"), ("void", "field"),
                                              ("spot", "field")])
def test_solve_rejects_observables_a_backend_cannot_produce(model: str, scene: str) -> None:
    sc = tracks_scene() if scene == "tracks" else field_scene()
    expect(lambda: granflow.solve(sc, model), f"model '{model}' cannot answer this scene",
           exc=granflow.ModelNotFoundError, value=False)


BAD_FLOAT = [(NAN, "finite"), (INF, "finite"), (-1.0, "must be"), (0.0, "must be"),
             ("1e-3", "must be"), ([1e-3], "must be"), (True, "must be")]
BAD_INT = [(NAN, "integer"), (1.5, "integer"), ("10", "must be"), (-5, "must be"), (None, None)]

SOLVE_PARAM_CASES: list[Any] = []
for _model, _float_params, _int_params in [
    ("kinematic", ["b"], ["nx"]),
    ("nonlinear", ["b_star"], ["nx"]),
    ("void", ["frame_rate", "duration"], ["runs", "seed"]),
    ("spot", ["b", "w", "r_s", "dz_s", "frame_rate", "duration", "alpha"], ["runs", "relax"]),
]:
    for _p in _float_params:
        for _v, _why in BAD_FLOAT:
            SOLVE_PARAM_CASES.append(pytest.param(_model, _p, _v, _why,
                                                  id=f"{_model}-{_p}={_v!r}"))
    for _p in _int_params:
        for _v, _why in BAD_INT:
            if _v is None:
                continue
            SOLVE_PARAM_CASES.append(pytest.param(_model, _p, _v, _why,
                                                  id=f"{_model}-{_p}={_v!r}"))
    SOLVE_PARAM_CASES.append(pytest.param(_model, "bogus", 1.0, "unknown parameter",
                                          id=f"{_model}-unknown"))
    SOLVE_PARAM_CASES.append(pytest.param(_model, "method" if _model in ("kinematic", "nonlinear")
                                          else "warmup", "bogus", "must be", id=f"{_model}-str"))


def _need(model: str) -> None:
    if model not in granflow.models():
        pytest.skip(f"backend {model!r} is not registered")


@pytest.mark.parametrize(("model", "name", "value", "why"), SOLVE_PARAM_CASES)
def test_solve_rejects_bad_parameters(model: str, name: str, value: Any, why: str) -> None:
    _need(model)
    sc = field_scene(tol=1e-2) if model in ("kinematic", "nonlinear") else tracks_scene()
    match = why if name == "bogus" else f"'{name}'.*{why}"
    expect(lambda: granflow.solve(sc, model, **{name: value}), match, exc=granflow.ParameterError)


@pytest.mark.parametrize(
    ("model", "params", "match"),
    [
        ("kinematic", {"method": "series"},
         "method = 'series' is exact only for a flat-bottom silo"),
        ("kinematic", {"method": "erf"}, "method = 'erf' is exact only for a flat-bottom silo"),
        ("kinematic", {"method": "pde", "b": 1e40},
         r"b = 1e\+40 m is out of range for the PDE path \(method 'pde'\): need b <= "),
        ("void", {"variant": "bogus"}, "'variant'.*must be one of"),
        ("void", {"a": 1e-5}, "'a'.*must be >= d"),
        ("void", {"a": NAN}, "'a'.*finite"),
        ("void", {"b": 1e-3}, "'b'.*applies to variant 'offlattice'"),
        ("void", {"seed": 2**70}, "'seed'.*must be"),
        ("spot", {"r_s": 1e-9}, "'r_s'.*must be >= d/2"),
        ("spot", {"w": 2.0}, "'w'.*must be"),
        ("nonlinear", {"phi": "bogus"}, "'phi'.*not a known closure"),
        ("nonlinear", {"phi": NAN}, "'phi'.*not a closure"),
        ("nonlinear", {"phi": lambda s: -s}, "Phi must be finite and non-negative"),
        ("nonlinear", {"phi": lambda s: np.nan * s}, "Phi must be finite and non-negative"),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_solve_rejects_bad_backend_specific_values(model: str, params: dict[str, Any],
                                                   match: str) -> None:
    _need(model)
    if model == "kinematic":
        sc = granflow.Scene(granflow.Hopper(30 * D, 6 * D, 45.0, 60 * D), D, 3e-3,
                            heights=(10 * D,))
    elif model == "nonlinear":
        sc = field_scene(tol=1e-2)
    else:
        sc = tracks_scene()
    expect(lambda: granflow.solve(sc, model, **params), match, exc=granflow.ParameterError)


def test_kinematic_unreachable_tolerance_is_a_tolerance_error() -> None:
    sc = granflow.Scene(granflow.Hopper(30 * D, 6 * D, 45.0, 60 * D), D, 3e-3, heights=(10 * D,),
                        tol=1e-3)
    expect(lambda: granflow.solve(sc, "kinematic", b=1e-9), "tol = 0.001 cannot be met",
           exc=granflow.ToleranceError)


@pytest.mark.parametrize("b", [pytest.param(1e20), 1e6, 1e40, 1.7e308])
def test_kinematic_huge_b_answers_plug_flow_quickly(b: float) -> None:
    signal.alarm(5)  # plug flow at once: a few seconds are plenty
    ds = granflow.solve(field_scene(heights=(10 * D,)), "kinematic", b=b)
    v = ds["v"].values
    assert np.all(np.isfinite(v))
    np.testing.assert_allclose(v, 3e-3 / (30 * D), rtol=1e-6)


def test_kinematic_huge_b_in_a_hopper_is_its_plug_flow_limit() -> None:
    signal.alarm(5)  # the quasi-static limit at once
    geo = granflow.Hopper(30 * D, 6 * D, 45.0, 60 * D)
    ds = granflow.solve(granflow.Scene(geo, D, 3e-3, heights=(2 * D, 10 * D)), "kinematic",
                        b=1e40)
    assert ds.attrs["granflow_method"] == "plug"
    width = np.minimum(30 * D, 6 * D + 2 * ds["z"].values)  # cot 45 = 1
    v = ds["v"].values
    inside = np.isfinite(v)
    assert inside.sum(axis=1).min() > 0 and np.all(np.isfinite(ds["u"].values[inside]))
    np.testing.assert_allclose(v, np.where(inside, 3e-3 / width[:, None], np.nan), rtol=1e-12)


@pytest.mark.parametrize("q", [1e120, 1e-120])
def test_kinematic_flow_rate_beyond_the_float_range_is_refused(q: float) -> None:
    from granflow_kinematic.solver import solve_kinematic

    expect(lambda: solve_kinematic(L=0.2, W=0.016, Q=q, b=0.004, z=np.array([0.03]),
                                   x=np.linspace(-0.1, 0.1, 9)),
           "flow_rate Q = .* m\\^2/s is out of range", exc=granflow.ParameterError)


# -------------------------------------------------------------- particles in impossible containers
@pytest.mark.parametrize(
    ("model", "outcome"),
    [
        pytest.param("void", "raises", id="void"),
        pytest.param("spot", "raises", id="spot"),
    ],
)
def test_particle_backends_refuse_a_one_grain_wide_silo(model: str, outcome: str) -> None:
    del outcome
    sc = granflow.Scene(granflow.Silo(D, D, 10 * D), D, 1e-3, observables=("tracks",))
    expect(lambda: granflow.solve(sc, model, duration=0.02, warmup=0.0, seed=1),
           "must be|too narrow|width|L/2", value=True)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_spot_conserves_the_particle_number_in_every_frame() -> None:
    geo = granflow.Hopper(20 * D, 4 * D, 89.0, 30 * D)
    sc = granflow.Scene(geo, D, 1e-3, observables=("tracks",))
    ds = granflow.solve(sc, "spot", duration=0.3, warmup=0.01, seed=7, relax=0)
    counts = np.isfinite(ds["x"].values).sum(axis=0)
    assert np.all(counts == counts[0]), np.unique(counts, return_counts=True)
