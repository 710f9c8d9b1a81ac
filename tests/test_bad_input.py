"""Bad-input catalogue: every public entry point against bad values.

Each case must raise a granflow error (a :class:`granflow.GranflowError`, and a
``ValueError`` where a value is at fault) whose message names the cause: no
bare numpy / numba / netCDF / KeyError / TypeError traceback, no hang, no NaN
result, no partial file.

Inputs are tiny, and every test runs under a ``signal.alarm`` watchdog.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import pandas as pd
import pytest
import xarray as xr

import granflow
import granflow.cli

D = 3e-3
NAN = math.nan
INF = math.inf
WATCHDOG_S = 20


class Hang(Exception):  # noqa: N818 - a test signal, not a granflow error
    """Raised by the watchdog when a call does not return in time."""


@pytest.fixture(autouse=True)
def watchdog():
    """Fail (rather than hang) any case that runs longer than ``WATCHDOG_S``."""

    def fire(signum, frame):  # type: ignore[no-untyped-def]
        raise Hang(f"no answer within {WATCHDOG_S} s (hang)")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(WATCHDOG_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def expect(call: Callable[[], Any], match: str, *, exc: type[BaseException] = granflow.GranflowError,
           value: bool = True) -> BaseException:
    """``call()`` must raise a granflow error of type ``exc`` matching ``match``."""
    with pytest.raises(exc, match=match) as info:
        call()
    err = info.value
    assert isinstance(err, granflow.GranflowError), f"{type(err).__name__} is not a GranflowError"
    if value:
        assert isinstance(err, ValueError), f"{type(err).__name__} is not a ValueError"
    return err


# ------------------------------------------------------------------ fixtures
def silo(**kw: Any) -> granflow.Silo:
    return granflow.Silo(**{"width": 30 * D, "orifice": 5 * D, "height": 60 * D, **kw})


def field_scene(**kw: Any) -> granflow.Scene:
    return granflow.Scene(silo(), D, 3e-3, **{"heights": (5 * D, 10 * D, 20 * D), **kw})


def tracks_scene() -> granflow.Scene:
    return granflow.Scene(granflow.Silo(30 * D, 5.33 * D, 60 * D), D, 3e-3, observables=("tracks",))


@pytest.fixture(scope="module")
def field() -> xr.Dataset:
    return granflow.solve(field_scene(), "kinematic")


@pytest.fixture(scope="module")
def tracks() -> xr.Dataset:
    z = np.array([[0.05, 0.04, 0.03], [0.06, 0.05, 0.04]])
    return granflow.tracks_dataset(np.zeros((2, 3)), z, [0.0, 0.01, 0.02], scene=tracks_scene())


# ------------------------------------------------------------------ geometry
BAD_NUMBERS = [
    (NAN, "finite"), (INF, "finite"), (-INF, "finite"), (-1.0, "> 0"), (0.0, "> 0"),
    ("0.2", "real number"), (None, "real number"), ([0.2], "real number"),
    (np.array([0.2]), "real number"), (True, "real number"), (np.float64(NAN), "finite"),
]


@pytest.mark.parametrize(("value", "why"), BAD_NUMBERS, ids=repr)
@pytest.mark.parametrize("field_name", ["width", "orifice", "height", "depth"])
def test_silo_rejects_bad_sizes(field_name: str, value: Any, why: str) -> None:
    if field_name == "depth" and value is None:
        pytest.skip("depth=None means 'not given' (valid)")
    kw = {"width": 0.2, "orifice": 0.016, "height": 0.9, field_name: value}
    expect(lambda: granflow.Silo(**kw), f"{field_name} must .*{why}", exc=granflow.SceneError)


@pytest.mark.parametrize(("value", "why"), BAD_NUMBERS, ids=repr)
@pytest.mark.parametrize("field_name", ["width", "orifice", "height", "angle"])
def test_hopper_rejects_bad_values(field_name: str, value: Any, why: str) -> None:
    kw = {"width": 0.2, "orifice": 0.018, "angle": 45.0, "height": 0.9, field_name: value}
    if field_name == "angle" and why == "> 0":
        why = r"\(0, 90\]"
    expect(lambda: granflow.Hopper(**kw), f"{field_name} must .*{why}", exc=granflow.SceneError)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: granflow.Silo(0.2, 0.3, 0.9), "orifice must be <= width"),
        (lambda: granflow.Silo(0.2, 0.016, 0.9, orifice_center=NAN), "orifice_center must be finite"),
        (lambda: granflow.Silo(0.2, 0.016, 0.9, orifice_center=0.5), "orifice_center must lie"),
        (lambda: granflow.Silo(0.2, 0.016, 0.9, orifice_center="0"), "orifice_center must be a real"),
        (lambda: granflow.Hopper(0.2, 0.3, 45, 0.9), "orifice must be <= width"),
        (lambda: granflow.Hopper(0.2, 0.018, 90.0001, 0.9), r"angle must be in \(0, 90\]"),
        (lambda: granflow.Hopper(0.2, 0.018, 1e-300 * 0, 0.9), r"angle must be in \(0, 90\]"),
    ],
    ids=["W>L", "xc-nan", "xc-outside", "xc-str", "hopper-W>L", "angle>90", "angle=0"],
)
def test_geometry_rejects_inconsistent_values(make: Callable[[], Any], match: str) -> None:
    expect(make, match, exc=granflow.SceneError)


# ------------------------------------------------------------------ scene
SCENE_CASES = [
    ("grain_diameter", NAN, "grain_diameter must be finite"),
    ("grain_diameter", 0.0, "grain_diameter must be > 0"),
    ("grain_diameter", -D, "grain_diameter must be > 0"),
    ("grain_diameter", "3e-3", "grain_diameter must be a real number"),
    ("grain_diameter", None, "grain_diameter must be a real number"),
    ("grain_diameter", 1.0, "grain_diameter must be <= the orifice"),
    ("flow_rate", -1.0, "flow_rate must be > 0"),
    ("flow_rate", 0.0, "flow_rate must be > 0"),
    ("flow_rate", INF, "flow_rate must be finite"),
    ("flow_rate", [1e-3], "flow_rate must be a real number"),
    ("tol", 0.0, r"tol must be in \(0, 1\)"),
    ("tol", 1.0, r"tol must be in \(0, 1\)"),
    ("tol", -1e-3, r"tol must be in \(0, 1\)"),
    ("tol", NAN, "tol must be finite"),
    ("tol", "1e-3", "tol must be a real number"),
    ("heights", [NAN], r"heights\[0\] must be finite"),
    ("heights", [2.0], r"heights\[0\] must be in \[0, H"),
    ("heights", [-D], r"heights\[0\] must be in \[0, H"),
    ("heights", [0.1, 0.05], "heights must be strictly increasing"),
    ("heights", [0.05, 0.05], "heights must be strictly increasing"),
    ("heights", "abc", "heights must be a sequence"),
    ("heights", 0.05, "heights must be a sequence"),
    ("heights", [], "heights must not be empty"),
    ("heights", [None], r"heights\[0\] must be a real number"),
    ("window", (0, 1), "window must have 4 values"),
    ("window", (NAN, 0.0, 0.0, 0.1), "window.x_min must be finite"),
    ("window", (-1.0, 0.0, 0.0, 0.1), "window x range"),
    ("window", (0.0, 0.01, 0.1, 0.0), "window z range"),
    ("window", "abcd", "window must be"),
    ("observables", ["bogus"], "unknown observable 'bogus'"),
    ("observables", [], "observables must not be empty"),
    ("observables", None, "observables must be a sequence"),
]


@pytest.mark.parametrize(("name", "value", "match"), SCENE_CASES,
                         ids=[f"{n}={v!r}" for n, v, _ in SCENE_CASES])
def test_scene_rejects_bad_fields(name: str, value: Any, match: str) -> None:
    kw: dict[str, Any] = {"grain_diameter": D, "flow_rate": 1e-3, name: value}
    expect(lambda: granflow.Scene(silo(), **kw), match, exc=granflow.SceneError)


@pytest.mark.parametrize("geometry", [None, "silo", {"kind": "silo"}, 0.2])
def test_scene_rejects_a_non_geometry(geometry: Any) -> None:
    expect(lambda: granflow.Scene(geometry, D, 1e-3), "geometry must be a granflow.Silo",
           exc=granflow.SceneError)


def test_scene_replace_rejects_unknown_fields() -> None:
    expect(lambda: field_scene().replace(colour="red"), "unknown scene field", exc=granflow.SceneError)


CHOI_CASES = [
    ({"kind": "bogus"}, "kind must be 'silo' or 'hopper'"),
    ({"kind": None}, "kind must be 'silo' or 'hopper'"),
    ({"orifice": NAN}, "orifice must be finite"),
    ({"orifice": -1.0}, "orifice must be > 0"),
    ({"orifice": 0.0}, "orifice must be > 0"),
    ({"orifice": 0.001}, "orifice must exceed k d"),
    ({"orifice": 0.5}, "orifice must be <= width"),
    ({"orifice": "0.01"}, "orifice must be a real number"),
    ({"kind": "hopper", "angle": NAN}, "angle must be finite"),
    ({"kind": "hopper", "angle": 0.0}, r"angle must be in \(0, 90\]"),
    ({"kind": "hopper", "angle": 120.0}, r"angle must be in \(0, 90\]"),
    ({"kind": "hopper", "angle": "30"}, "angle must be a real number"),
    ({"kind": "hopper", "angle": None}, "angle must be a real number"),
    ({"flow_rate": NAN}, "flow_rate must be finite"),
    ({"flow_rate": -1.0}, "flow_rate must be > 0"),
    ({"tol": 2.0}, r"tol must be in \(0, 1\)"),
    ({"heights": (5.0,)}, r"heights\[0\] must be in \[0, H"),
    ({"observables": ("speed",)}, "unknown observable 'speed'"),
]


@pytest.mark.parametrize(("kw", "match"), CHOI_CASES, ids=[repr(k) for k, _ in CHOI_CASES])
def test_choi2005_rejects_bad_values(kw: dict[str, Any], match: str) -> None:
    expect(lambda: granflow.scenes.choi2005(**kw), match, exc=granflow.SceneError)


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
            SOLVE_PARAM_CASES.append(pytest.param(_model, _p, _v, _why, id=f"{_model}-{_p}={_v!r}"))
    for _p in _int_params:
        for _v, _why in BAD_INT:
            if _v is None:
                continue
            SOLVE_PARAM_CASES.append(pytest.param(_model, _p, _v, _why, id=f"{_model}-{_p}={_v!r}"))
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
        ("kinematic", {"method": "series"}, "method = 'series' is exact only for a flat-bottom silo"),
        ("kinematic", {"method": "erf"}, "method = 'erf' is exact only for a flat-bottom silo"),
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
        sc = granflow.Scene(granflow.Hopper(30 * D, 6 * D, 45.0, 60 * D), D, 3e-3, heights=(10 * D,))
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


@pytest.mark.parametrize("b", [pytest.param(1e20), 1e6])
def test_kinematic_huge_b_answers_plug_flow_quickly(b: float) -> None:
    signal.alarm(5)  # plug flow at once: a few seconds are plenty
    ds = granflow.solve(field_scene(heights=(10 * D,)), "kinematic", b=b)
    v = ds["v"].values
    assert np.all(np.isfinite(v))
    np.testing.assert_allclose(v, 3e-3 / (30 * D), rtol=1e-6)


# ------------------------------------------------------------------ sweep
@pytest.fixture
def sweep_mod():  # type: ignore[no-untyped-def]
    import importlib

    try:
        mod = importlib.import_module("granflow.sweep")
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
    ids=["model", "scheduler", "retries-neg", "retries-str", "runs-0", "param-nan", "param-unknown"],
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


# ------------------------------------------------------------------ accessor
def _wrong_units_v(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    out["v"].attrs["units"] = "cm s-1"
    return out


def _wrong_units_x(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    return out.assign_coords(x=out["x"].assign_attrs(units="mm"))


def _all_nan(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    for name in ("v", "u", "psi"):
        out[name][:] = NAN
    return out


def _empty(ds: xr.Dataset) -> xr.Dataset:
    return ds.isel(z=slice(0, 0))


FIELD_METHODS: dict[str, Callable[[xr.Dataset], Any]] = {
    "fit_b": lambda ds: ds.granflow.fit_b(z=10 * D),
    "variance": lambda ds: ds.granflow.variance(),
    "local_b": lambda ds: ds.granflow.local_b(),
    "phi_estimate": lambda ds: ds.granflow.phi_estimate(),
    "flow_rate": lambda ds: ds.granflow.flow_rate(),
    "compare": lambda ds: ds.granflow.compare(ds),
    "plot": lambda ds: ds.granflow.plot(),
}
TRACKS_METHODS: dict[str, Callable[[xr.Dataset], Any]] = {
    "to_field": lambda ds: ds.granflow.to_field(),
    "diffusion": lambda ds: ds.granflow.diffusion(),
    "peclet": lambda ds: ds.granflow.peclet(),
}


@pytest.mark.parametrize("method", sorted(FIELD_METHODS))
def test_field_methods_on_tracks_say_which_kind_they_need(tracks: xr.Dataset, method: str) -> None:
    expect(lambda: FIELD_METHODS[method](tracks), "needs a granflow field dataset",
           exc=granflow.SchemaError)


@pytest.mark.parametrize("method", sorted(TRACKS_METHODS))
def test_tracks_methods_on_a_field_say_which_kind_they_need(field: xr.Dataset, method: str) -> None:
    expect(lambda: TRACKS_METHODS[method](field), "needs a granflow tracks dataset",
           exc=granflow.SchemaError)


@pytest.mark.parametrize("method", sorted(FIELD_METHODS) + sorted(TRACKS_METHODS))
@pytest.mark.parametrize("ds", [xr.Dataset(), xr.Dataset({"v": ("x", [1.0])})], ids=["empty", "plain"])
def test_methods_on_non_granflow_datasets(ds: xr.Dataset, method: str) -> None:
    call = {**FIELD_METHODS, **TRACKS_METHODS}[method]
    expect(lambda: call(ds), "granflow_kind=None", exc=granflow.SchemaError)


@pytest.mark.parametrize("method", sorted(FIELD_METHODS))
@pytest.mark.parametrize(("mangle", "unit"), [(_wrong_units_v, "cm s-1"), (_wrong_units_x, "mm")],
                         ids=["v-cm-s-1", "x-mm"])
def test_field_methods_reject_wrong_units(field: xr.Dataset, method: str,
                                          mangle: Callable[[xr.Dataset], xr.Dataset],
                                          unit: str) -> None:
    bad = mangle(field)
    expect(lambda: FIELD_METHODS[method](bad), f"units .*{unit}|{unit}.*units",
           exc=granflow.SchemaError)


@pytest.mark.parametrize(("mangle", "unit"), [(_wrong_units_v, "cm s-1"), (_wrong_units_x, "mm")],
                         ids=["v-cm-s-1", "x-mm"])
def test_to_netcdf_rejects_wrong_units(field: xr.Dataset, tmp_path: Path,
                                       mangle: Callable[[xr.Dataset], xr.Dataset], unit: str) -> None:
    target = tmp_path / "out.nc"
    expect(lambda: mangle(field).granflow.to_netcdf(target), f"units 'm.*got '{unit}'",
           exc=granflow.SchemaError)
    assert list(tmp_path.iterdir()) == []  # no partial file, no temporary file


EMPTY_FIELD_CASES = [
    pytest.param("fit_b", "not a row of the data", id="fit_b"),
    pytest.param("phi_estimate", "found no cell", id="phi_estimate"),
    pytest.param("flow_rate", "empty|no rows|no data", id="flow_rate"),
    pytest.param("compare", "empty|no rows|no data|no common", id="compare"),
    pytest.param("plot", "empty|no rows|no data", id="plot"),
]


@pytest.mark.parametrize(("method", "match"), EMPTY_FIELD_CASES)
def test_field_methods_on_an_empty_field(field: xr.Dataset, method: str, match: str) -> None:
    bad = _empty(field)
    expect(lambda: FIELD_METHODS[method](bad), match, value=False)


ALL_NAN_CASES = [
    pytest.param("fit_b", "no flow", id="fit_b"),
    pytest.param("phi_estimate", "found no cell", id="phi_estimate"),
    pytest.param("variance", "NaN|no flow|no finite", id="variance"),
    pytest.param("flow_rate", "NaN|no flow|no finite", id="flow_rate"),
    pytest.param("compare", "NaN|no flow|no finite", id="compare"),
]


@pytest.mark.parametrize(("method", "match"), ALL_NAN_CASES)
def test_field_methods_on_an_all_nan_field(field: xr.Dataset, method: str, match: str) -> None:
    bad = _all_nan(field)
    expect(lambda: FIELD_METHODS[method](bad), match, value=False)


ACCESSOR_ARG_CASES = [
    pytest.param(lambda ds: ds.granflow.fit_b(z=NAN), "z=nan m is not a row", id="fit_b-z-nan"),
    pytest.param(lambda ds: ds.granflow.fit_b(z=5.0), "z=5.0 m is not a row", id="fit_b-z-outside"),
    pytest.param(lambda ds: ds.granflow.fit_b(z=10 * D, bounds=(-1, 1)), "bounds for 'b'",
                 id="fit_b-bounds-neg"),
    pytest.param(lambda ds: ds.granflow.fit_b(z=10 * D, bounds="ab"), "bounds must be",
                 id="fit_b-bounds-str"),
    pytest.param(lambda ds: ds.granflow.local_b(NAN), "threshold must be >= 0", id="local_b-nan"),
    pytest.param(lambda ds: ds.granflow.local_b(-1), "threshold must be >= 0", id="local_b-neg"),
    pytest.param(lambda ds: ds.granflow.local_b("a"), "threshold", id="local_b-str"),
    pytest.param(lambda ds: ds.granflow.phi_estimate(0), "bins must be", id="phi-bins-0"),
    pytest.param(lambda ds: ds.granflow.phi_estimate(-3), "bins must be", id="phi-bins-neg"),
    pytest.param(lambda ds: ds.granflow.phi_estimate("a"), "bins", id="phi-bins-str"),
    pytest.param(lambda ds: ds.granflow.phi_estimate([0.0, NAN, 1.0]), "bins", id="phi-bins-nan"),
    pytest.param(lambda ds: ds.granflow.flow_rate(0), "rows >= 1", id="flow_rate-0"),
    pytest.param(lambda ds: ds.granflow.flow_rate("a"), "rows", id="flow_rate-str"),
    pytest.param(lambda ds: ds.granflow.compare(ds, var="bogus"), "has no variable 'bogus'",
                 id="compare-var"),
    pytest.param(lambda ds: ds.granflow.compare(None), "argument b needs a granflow field",
                 id="compare-None"),
    pytest.param(lambda ds: ds.granflow.plot("bogus"), "plot kind must be one of", id="plot-kind"),
    pytest.param(lambda ds: ds.granflow.fit_b(z=10 * D, model="bogus"), "no model called 'bogus'",
                 id="fit_b-model"),
]


@pytest.mark.parametrize(("call", "match"), ACCESSOR_ARG_CASES)
def test_field_accessor_rejects_bad_arguments(field: xr.Dataset, call: Callable[[xr.Dataset], Any],
                                              match: str) -> None:
    expect(lambda: call(field), match, value=False)


TRACKS_ARG_CASES = [
    pytest.param(lambda ds: ds.granflow.to_field(NAN), "cell must be", id="cell-nan"),
    pytest.param(lambda ds: ds.granflow.to_field(0.0), "cell must be", id="cell-0"),
    pytest.param(lambda ds: ds.granflow.to_field(-1.0), "cell must be", id="cell-neg"),
    pytest.param(lambda ds: ds.granflow.to_field("a"), "cell must be", id="cell-str"),
    pytest.param(lambda ds: ds.granflow.to_field(1e-12), "cell", id="cell-tiny"),
    pytest.param(lambda ds: ds.granflow.diffusion(max_lag=0), "max_lag must be", id="max_lag-0"),
    pytest.param(lambda ds: ds.granflow.diffusion(max_lag=-1), "max_lag must be", id="max_lag-neg"),
    pytest.param(lambda ds: ds.granflow.peclet(b=NAN), "b must be a diffusion length", id="pe-b-nan"),
    pytest.param(lambda ds: ds.granflow.peclet(b=-1.0), "b must be a diffusion length", id="pe-b-neg"),
]


@pytest.mark.parametrize(("call", "match"), TRACKS_ARG_CASES)
@pytest.mark.filterwarnings("ignore::RuntimeWarning", "ignore::granflow.GranflowWarning")
def test_tracks_accessor_rejects_bad_arguments(tracks: xr.Dataset, call: Callable[[xr.Dataset], Any],
                                               match: str) -> None:
    expect(lambda: call(tracks), match, value=False)


@pytest.mark.parametrize(
    "target",
    [
        pytest.param("dir", id="directory"),
        pytest.param(None, id="None"),
    ],
)
def test_to_netcdf_rejects_bad_targets(field: xr.Dataset, tmp_path: Path, target: Any) -> None:
    path = tmp_path / "existing_dir" if target == "dir" else target
    if target == "dir":
        path.mkdir()
    expect(lambda: field.granflow.to_netcdf(path), "director|path", value=False)
    assert [p.name for p in tmp_path.iterdir()] in ([], ["existing_dir"])


# ------------------------------------------------------------------ ingestion
PX = D / 7.7


def _frame(**cols: Any) -> pd.DataFrame:
    base: dict[str, Any] = {"x": [100.0, 100.0, 101.0, 101.0], "y": [50.0, 52.0, 50.0, 52.0],
                            "frame": [0, 1, 0, 1], "particle": [0, 0, 1, 1]}
    base.update(cols)
    return pd.DataFrame(base)


def _df_kw(**kw: Any) -> dict[str, Any]:
    return {"pixel_size": PX, "frame_rate": 125.0, "orifice_px": (100.0, 400.0),
            "scene": tracks_scene(), **kw}


DF_CASES = [
    pytest.param(_frame(frame=[0, 0, 0, 1]), {}, "each \\(particle, frame\\) must appear once",
                 id="duplicate-ids"),
    pytest.param(_frame(x=[NAN, 100, 101, 101]), {}, "column 'x' must be finite", id="nan-x"),
    pytest.param(_frame(y=[INF, 52, 50, 52]), {}, "column 'y' must be finite", id="inf-y"),
    pytest.param(_frame(x=["a", 100, 101, 101]), {}, "column 'x' must be finite", id="str-x"),
    pytest.param(_frame(x=[1e6, 100, 101, 101]), {}, "lie outside the silo", id="outside"),
    pytest.param(_frame(y=[1000.0, 52, 50, 52]), {}, "lie outside the silo", id="below-orifice"),
    pytest.param(_frame(frame=[0.5, 1, 0, 1]), {}, "column 'frame' must hold whole numbers",
                 id="fractional-frame"),
    pytest.param(_frame(frame=[NAN, 1, 0, 1]), {}, "column 'frame' must hold whole numbers",
                 id="nan-frame"),
    pytest.param(_frame(particle=[0.5, 0, 1, 1]), {}, "column 'particle' must hold whole numbers",
                 id="fractional-particle"),
    pytest.param(_frame().iloc[:0], {}, "no valid rows", id="empty"),
    pytest.param(_frame().drop(columns="frame"), {}, "missing column", id="missing-column"),
    pytest.param({"x": [1.0]}, {}, "df must be a pandas.DataFrame", id="not-a-frame"),
    pytest.param(_frame(frame=[0, 10**12, 0, 1]), {}, "frame", id="huge-frame"),
    pytest.param(_frame(), {"pixel_size": NAN}, "pixel_size must be", id="pixel-nan"),
    pytest.param(_frame(), {"pixel_size": 0.0}, "pixel_size must be", id="pixel-0"),
    pytest.param(_frame(), {"pixel_size": -1.0}, "pixel_size must be", id="pixel-neg"),
    pytest.param(_frame(), {"pixel_size": "a"}, "pixel_size must be", id="pixel-str"),
    pytest.param(_frame(), {"pixel_size": None}, "pixel_size must be", id="pixel-None"),
    pytest.param(_frame(), {"frame_rate": INF}, "frame_rate must be", id="fps-inf"),
    pytest.param(_frame(), {"frame_rate": 0}, "frame_rate must be", id="fps-0"),
    pytest.param(_frame(), {"orifice_px": None}, "orifice_px must be", id="orifice-None"),
    pytest.param(_frame(), {"orifice_px": (NAN, 0)}, "orifice_px must be finite", id="orifice-nan"),
    pytest.param(_frame(), {"orifice_px": 5}, "orifice_px must be", id="orifice-int"),
    pytest.param(_frame(), {"scene": None}, "scene must be a granflow.Scene", id="scene-None"),
    pytest.param(_frame(), {"scene": {"a": 1}}, "dataset has no scene", id="scene-dict"),
    pytest.param(_frame(), {"tolerance": "a"}, "tolerance", id="tolerance-str"),
    pytest.param(_frame(), {"tolerance": NAN}, "tolerance must", id="tolerance-nan"),
    pytest.param(_frame(), {"tolerance": -1.0}, "tolerance must", id="tolerance-neg"),
]


@pytest.mark.parametrize(("df", "kw", "match"), DF_CASES)
def test_tracks_from_dataframe_rejects_bad_input(df: Any, kw: dict[str, Any], match: str) -> None:
    expect(lambda: granflow.tracks_from_dataframe(df, **_df_kw(**kw)), match)


def test_tracks_from_dataframe_sorts_frames_given_out_of_order() -> None:
    ordered = granflow.tracks_from_dataframe(_frame(), **_df_kw())
    shuffled = granflow.tracks_from_dataframe(
        _frame(frame=[1, 0, 1, 0], y=[52.0, 50.0, 52.0, 50.0]), **_df_kw())
    xr.testing.assert_equal(ordered[["x", "z"]], shuffled[["x", "z"]])


_X = np.zeros((2, 3))
_Z = np.array([[0.05, 0.04, 0.03], [0.06, 0.05, 0.04]])
_T = [0.0, 0.01, 0.02]

ARRAY_CASES = [
    pytest.param((_X, _Z, _T), {"particle": [1, 1]}, "particle' has duplicate", id="duplicate-ids"),
    pytest.param((_X, _Z, _T), {"particle": [2, 1]}, "particle' has duplicate or unsorted",
                 id="unsorted-ids"),
    pytest.param((_X, _Z, [0.0, 0.02, 0.01]), {}, "time must be finite and strictly increasing",
                 id="frames-out-of-order"),
    pytest.param((_X, _Z, [0.0, NAN, 0.02]), {}, "time must be finite", id="time-nan"),
    pytest.param((_X + 1.0, _Z, _T), {}, "outside the silo", id="outside-x"),
    pytest.param((_X, _Z - 1.0, _T), {}, "outside the silo", id="below-orifice"),
    pytest.param((_X + INF, _Z, _T), {}, "array 'x' must be finite or NaN", id="inf"),
    pytest.param((np.where([[1, 0, 0], [0, 0, 0]], NAN, _X), _Z, _T), {},
                 "x and z must be NaN together", id="half-nan"),
    pytest.param((_X, _Z[:, :2], _T), {}, "x and z must have the same shape", id="shape"),
    pytest.param(([0.0], [0.05], [0.0]), {}, "x must be 2-D", id="1-D"),
    pytest.param((_X, _Z, _T), {"particle": [0.5, 1.5]}, "'particle' must hold integers",
                 id="float-ids"),
    pytest.param((_X, _Z, _T), {"scene": None}, "scene must be a granflow.Scene", id="scene-None"),
    pytest.param(("abc", _Z, _T), {}, "'x'|x must", id="str-x"),
    pytest.param((_X, _Z, _T), {"tolerance": "a"}, "tolerance", id="tolerance-str"),
]


@pytest.mark.parametrize(("args", "kw", "match"), ARRAY_CASES)
def test_tracks_from_arrays_rejects_bad_input(args: tuple[Any, ...], kw: dict[str, Any],
                                              match: str) -> None:
    kw = {"scene": tracks_scene(), **kw}
    expect(lambda: granflow.tracks_from_arrays(*args, **kw), match)


_FRAMES = [np.array([[0.0, 0.05], [0.01, 0.05]]), np.array([[0.0, 0.049], [0.01, 0.049]])]

LINK_CASES = [
    pytest.param(_FRAMES, {"search_radius": NAN}, "search_radius must be", id="radius-nan"),
    pytest.param(_FRAMES, {"search_radius": 0.0}, "search_radius must be", id="radius-0"),
    pytest.param(_FRAMES, {"search_radius": -1.0}, "search_radius must be", id="radius-neg"),
    pytest.param(_FRAMES, {"search_radius": INF}, "search_radius must be", id="radius-inf"),
    pytest.param([np.array([[NAN, 0.05]]), _FRAMES[1]], {}, "NaN or infinite positions",
                 id="nan-position"),
    pytest.param([np.zeros((2, 3)), _FRAMES[1]], {}, r"must be an \(n, 2\) array", id="shape"),
    pytest.param([], {}, "positions_per_frame is empty", id="no-frames"),
    pytest.param(_FRAMES, {"method": "bogus"}, "method must be 'greedy' or 'mutual'", id="method"),
    pytest.param(_FRAMES, {"scene": tracks_scene()}, "needs frame_rate", id="scene-no-fps"),
    pytest.param(_FRAMES, {"scene": tracks_scene(), "frame_rate": NAN}, "frame_rate must be",
                 id="fps-nan"),
    pytest.param([f + 1.0 for f in _FRAMES], {"scene": tracks_scene(), "frame_rate": 125.0},
                 "outside the silo", id="outside"),
    pytest.param(_FRAMES, {"scene": tracks_scene(), "frame_rate": 125.0, "start_time": NAN},
                 "time must be finite", id="start-nan"),
    pytest.param(_FRAMES, {"predict": 5}, "predict must be", id="predict-int"),
    pytest.param(_FRAMES, {"search_radius": "a"}, "search_radius", id="radius-str"),
    pytest.param("abc", {}, "positions_per_frame", id="frames-str"),
    pytest.param(None, {}, "positions_per_frame", id="frames-None"),
]


@pytest.mark.parametrize(("frames", "kw", "match"), LINK_CASES)
def test_link_rejects_bad_input(frames: Any, kw: dict[str, Any], match: str) -> None:
    kw = {"search_radius": 0.66 * D, **kw}
    expect(lambda: granflow.link(frames, **kw), match)


# ------------------------------------------------------------------ datasets
_FX = np.linspace(-0.045, 0.045, 5)
_FZ = np.array([0.01, 0.02])
_FV = np.ones((2, 5))

FIELD_DATASET_CASES = [
    pytest.param((np.r_[NAN, _FX[1:]], _FZ, _FV), {}, "coordinate 'x' has NaN", id="x-nan"),
    pytest.param((_FX[::-1], _FZ, _FV), {}, "'x' must be strictly increasing", id="x-unsorted"),
    pytest.param((_FX, [0.01, 0.01], _FV), {}, "'z' must be strictly increasing", id="z-dup"),
    pytest.param((_FX, _FZ, np.ones((5, 2))), {}, "variable 'v' must have shape", id="shape"),
    pytest.param((_FX, _FZ, -_FV), {}, "'v' .*is negative", id="v-negative"),
    pytest.param((_FX, _FZ, "abc"), {}, "variable 'v' must be numeric", id="v-str"),
    pytest.param((_FX, _FZ, None), {}, "variable 'v' must be numeric", id="v-None"),
    pytest.param((_FX, _FZ, _FV * 1j), {}, "variable 'v' must be numeric", id="v-complex"),
    pytest.param((np.ones((5, 1)), _FZ, _FV), {}, "coordinate 'x' must be 1-D", id="x-2d"),
    pytest.param((_FX, _FZ, _FV), {"scene": None}, "scene must be a granflow.Scene", id="scene"),
    pytest.param((_FX, _FZ, _FV), {"foo": _FV}, "unknown variable 'foo'", id="extra-unknown"),
    pytest.param((_FX, _FZ, _FV), {"foo": xr.DataArray(_FV, dims=("z", "x"))},
                 "'foo' has no 'units'", id="extra-no-units"),
    pytest.param((_FX, _FZ, _FV[None]), {"run": [0.5]}, "'run' must hold integers", id="run-float"),
    pytest.param((_FX, _FZ, _FV[None]), {"time": [NAN]}, "'time' has NaN", id="time-nan"),
    pytest.param((_FX, _FZ, _FV * INF), {}, "'v'.*(finite|infinite)", id="v-inf"),
    pytest.param((["a"] * 5, _FZ, _FV), {}, "coordinate 'x'", id="x-str"),
    pytest.param((_FX, _FZ, _FV),
                 {"foo": xr.DataArray(np.ones((3, 3)), dims=("z", "x"), attrs={"units": "1"})},
                 "'foo'", id="extra-wrong-shape"),
]


@pytest.mark.parametrize(("args", "kw", "match"), FIELD_DATASET_CASES)
def test_field_dataset_rejects_bad_input(args: tuple[Any, ...], kw: dict[str, Any], match: str) -> None:
    kw = {"scene": field_scene(), **kw}
    expect(lambda: granflow.field_dataset(*args, **kw), match, exc=granflow.SchemaError)


TRACKS_DATASET_CASES = [
    pytest.param((_X, _Z, [0.0, 0.01, 0.01]), {}, "'time' must be strictly increasing", id="t-dup"),
    pytest.param((_X, _Z, _T), {"particle": [3, 3]}, "'particle' has duplicate", id="ids-dup"),
    pytest.param((np.zeros(3), np.ones(3), _T), {}, "variable 'x' must have shape", id="1-D"),
    pytest.param(("abc", _Z, _T), {}, "'x'", id="str"),
    pytest.param((_X + 5.0, _Z, _T), {}, "outside", id="outside-silo"),
]


@pytest.mark.parametrize(("args", "kw", "match"), TRACKS_DATASET_CASES)
def test_tracks_dataset_rejects_bad_input(args: tuple[Any, ...], kw: dict[str, Any], match: str) -> None:
    kw = {"scene": tracks_scene(), **kw}
    expect(lambda: granflow.tracks_dataset(*args, **kw), match, exc=granflow.SchemaError)


def _with(ds: xr.Dataset, **attrs: Any) -> xr.Dataset:
    out = ds.copy()
    out.attrs.update(attrs)
    return out


VALIDATE_CASES: list[Any] = [
    pytest.param(lambda f: None, "expected an xarray.Dataset", id="None"),
    pytest.param(lambda f: xr.Dataset(), "granflow_kind", id="plain"),
    pytest.param(_wrong_units_v, "'v' must have units 'm s-1', got 'cm s-1'", id="v-cm-s-1"),
    pytest.param(_wrong_units_x, "'x' must have units 'm', got 'mm'", id="x-mm"),
    pytest.param(lambda f: _with(f, granflow_schema_version=99), "is 99, newer than", id="newer"),
    pytest.param(lambda f: _with(f, granflow_schema_version="abc"), "must be an integer", id="ver-str"),
    pytest.param(lambda f: _with(f, scene_width=NAN), "width must be finite", id="scene-nan"),
    pytest.param(lambda f: _with(f, scene_width="abc"), "scene attributes are invalid", id="scene-str"),
    pytest.param(lambda f: _with(f, scene_geometry="cone"), "geometry kind must be", id="kind"),
    pytest.param(lambda f: _with(f, scene_heights=np.array([NAN])), r"heights\[0\] must be finite",
                 id="heights-nan"),
    pytest.param(lambda f: _with(f, scene_observables=5), "unknown observable", id="observables"),
    pytest.param(lambda f: _with(f, Conventions="none"), "'Conventions' must name CF", id="cf"),
    pytest.param(lambda f: f.drop_vars("v"), "variable 'v' is missing", id="no-v"),
    pytest.param(lambda f: f.assign(v=-f["v"]), "'v' .*is negative", id="v-negative"),
]


@pytest.mark.parametrize(("mangle", "match"), VALIDATE_CASES)
def test_validate_names_the_problem(field: xr.Dataset, mangle: Callable[[xr.Dataset], Any],
                                    match: str) -> None:
    expect(lambda: granflow.validate(mangle(field)), match, exc=granflow.SchemaError)


# ------------------------------------------------------------------ files
@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes]:
    ds = granflow.solve(field_scene(heights=(5 * D, 10 * D)), "kinematic")
    path = granflow.to_netcdf(ds, tmp_path_factory.mktemp("archive") / "good.nc")
    return path, path.read_bytes()


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("fraction", [0.0, 0.0003, 0.0012, 0.003, 0.03, 0.5, 0.99, -1])
def test_open_dataset_rejects_truncated_files(archive: tuple[Path, bytes], tmp_path: Path,
                                              fraction: float) -> None:
    _, data = archive
    n = len(data) - 1 if fraction == -1 else int(fraction * len(data))
    path = _write(tmp_path / "cut.nc", data[:n])
    expect(lambda: granflow.open_dataset(path), "truncated|not a netCDF file",
           exc=granflow.SchemaError)


@pytest.mark.parametrize("where", [0.005, 0.03, 0.1, 0.5, 0.98])
def test_open_dataset_rejects_corrupted_files(archive: tuple[Path, bytes], tmp_path: Path,
                                              where: float) -> None:
    _, data = archive
    blob = bytearray(data)
    at = int(where * len(blob))
    blob[at:at + 64] = np.random.default_rng(at).integers(0, 256, 64, dtype=np.uint8).tobytes()
    path = _write(tmp_path / "bad.nc", bytes(blob))
    try:
        ds = granflow.open_dataset(path)
    except granflow.SchemaError as exc:
        assert "damaged" in str(exc) or "truncated" in str(exc) or "not" in str(exc)
    else:  # the bytes hit padding: then the content must be intact
        original = granflow.open_dataset(archive[0])
        assert ds.identical(original)


def _edit(src: Path, dst: Path, **attrs: Any) -> Path:
    dst.write_bytes(src.read_bytes())
    with netCDF4.Dataset(dst, "a") as nc:
        for name, value in attrs.items():
            if value is None:
                nc.delncattr(name)
            else:
                nc.setncattr(name, value)
    return dst


OPEN_CASES = [
    pytest.param({"granflow_schema_version": np.int64(99)}, "granflow_schema_version 99, newer",
                 id="newer-schema"),
    pytest.param({"granflow_schema_version": "abc"}, "must be an integer", id="schema-str"),
    pytest.param({"granflow_kind": None}, "is not a granflow file", id="no-kind"),
    pytest.param({"granflow_encoding": "{not json"}, "'granflow_encoding' is damaged", id="manifest"),
    pytest.param({"scene_width": np.float64(NAN)}, "width must be finite", id="scene-nan"),
]


@pytest.mark.parametrize(("attrs", "match"), OPEN_CASES)
def test_open_dataset_rejects_bad_attributes(archive: tuple[Path, bytes], tmp_path: Path,
                                             attrs: dict[str, Any], match: str) -> None:
    path = _edit(archive[0], tmp_path / "edited.nc", **attrs)
    expect(lambda: granflow.open_dataset(path), match, exc=granflow.SchemaError)


def test_open_dataset_rejects_wrong_units_in_a_file(archive: tuple[Path, bytes], tmp_path: Path) -> None:
    path = tmp_path / "units.nc"
    path.write_bytes(archive[1])
    with netCDF4.Dataset(path, "a") as nc:
        nc.variables["v"].units = "cm s-1"
        nc.variables["x"].units = "mm"
    err = expect(lambda: granflow.open_dataset(path), "'v' must have units 'm s-1', got 'cm s-1'",
                 exc=granflow.SchemaError)
    assert "'x' must have units 'm', got 'mm'" in str(err)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: p / "missing.nc", "no such file"),
        (lambda p: p, "Is a directory"),
        (lambda p: _write(p / "text.nc", b"hello world\n"), "not a netCDF file"),
        (lambda p: _write(p / "empty.nc", b""), "not a netCDF file"),
        (lambda p: (xr.Dataset({"a": ("q", [1.0])}).to_netcdf(p / "plain.nc"), p / "plain.nc")[1],
         "is not a granflow file"),
        pytest.param(lambda p: None, "path|file"),
    ],
    ids=["missing", "directory", "text", "empty", "plain-netcdf", "None"],
)
def test_open_dataset_rejects_non_archives(tmp_path: Path, make: Callable[[Path], Any],
                                           match: str) -> None:
    target = make(tmp_path)
    expect(lambda: granflow.open_dataset(target), match, exc=granflow.SchemaError)


# ------------------------------------------------------------------ TOML
GOOD_TOML = """\
grain_diameter = 0.003
flow_rate = 0.003
heights = [0.03]

[geometry]
kind = "silo"
width = 0.09
orifice = 0.015
height = 0.18
"""

TOML_CASES = [
    pytest.param("colour = 'red'\n" + GOOD_TOML, r"line 1 \(colour\): unknown scene key",
                 id="unknown-key"),
    pytest.param(GOOD_TOML + "colour = 'red'\n", r"line 10 \(colour\): unknown silo field",
                 id="unknown-geometry-key"),
    pytest.param(GOOD_TOML.replace('"silo"', '"cone"'), "geometry kind must be one of", id="kind"),
    pytest.param(GOOD_TOML.replace("width = 0.09", 'width = "wide"'), r"\(width\): width must be a real",
                 id="width-str"),
    pytest.param(GOOD_TOML.replace("width = 0.09", "width = nan"), "width must be finite", id="nan"),
    pytest.param(GOOD_TOML.replace("flow_rate = 0.003", "flow_rate = inf"), "flow_rate must be finite",
                 id="inf"),
    pytest.param(GOOD_TOML.replace("width = 0.09", "width = -0.09"), "width must be > 0", id="neg"),
    pytest.param(GOOD_TOML.replace("width = 0.09", "width = 0"), "width must be > 0", id="zero"),
    pytest.param(GOOD_TOML + "[[[\n", "invalid TOML", id="syntax"),
    pytest.param("grain_diameter = 0.003\nflow_rate = 1\n", "missing the 'geometry' table",
                 id="no-geometry"),
    pytest.param("geometry = 3\n" + GOOD_TOML.split("[geometry]")[0], "geometry must be a table",
                 id="geometry-scalar"),
    pytest.param(GOOD_TOML.replace("heights = [0.03]", 'heights = "abc"'), "heights must be a sequence",
                 id="heights-str"),
    pytest.param(GOOD_TOML.replace("heights = [0.03]", "heights = [1.0]"), r"heights\[0\] must be in",
                 id="heights-outside"),
    pytest.param(GOOD_TOML.replace("heights = [0.03]", "observables = 5"), "observables must be",
                 id="observables-int"),
    pytest.param(GOOD_TOML.replace('"silo"', '"hopper"'), "angle", id="hopper-no-angle"),
    pytest.param(GOOD_TOML.replace("heights = [0.03]", 'tol = "small"'), "tol must be a real",
                 id="tol-str"),
    pytest.param(GOOD_TOML.replace("flow_rate = 0.003", "flow_rate = 1979-05-27"),
                 "flow_rate must be a real", id="date"),
    pytest.param(GOOD_TOML.replace("grain_diameter = 0.003\n", ""), "missing the required key "
                 "'grain_diameter'", id="missing-key"),
]


@pytest.mark.parametrize(("text", "match"), TOML_CASES)
def test_scene_from_toml_names_the_key(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "scene.toml"
    path.write_text(text)
    expect(lambda: granflow.Scene.from_toml(path), match, exc=granflow.SceneError)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: p / "missing.toml", "cannot read scene file"),
        (lambda p: p, "cannot read scene file"),
        pytest.param(lambda p: _write(p / "binary.toml", b"\x89HDF\r\n\x1a\n\xff\xfe"), "UTF-8|utf-8|TOML"),
        pytest.param(lambda p: None, "path|file"),
    ],
    ids=["missing", "directory", "binary", "None"],
)
def test_scene_from_toml_rejects_unreadable_files(tmp_path: Path, make: Callable[[Path], Any],
                                                  match: str) -> None:
    target = make(tmp_path)
    expect(lambda: granflow.Scene.from_toml(target), match, exc=granflow.SceneError)


def test_scene_toml_round_trip_is_exact(tmp_path: Path) -> None:
    path = tmp_path / "scene.toml"
    path.write_text(GOOD_TOML)
    scene = granflow.Scene.from_toml(path)
    assert granflow.Scene.from_toml(scene.to_toml(tmp_path / "again.toml")) == scene


# ------------------------------------------------------------------ CLI
@pytest.fixture
def scene_toml(tmp_path: Path) -> Path:
    path = tmp_path / "scene.toml"
    path.write_text(GOOD_TOML)
    return path


def _cli_error(capsys: pytest.CaptureFixture[str], argv: list[str], match: str,
               status: int | None = None) -> str:
    rc = granflow.cli.main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert rc != 0, captured
    if status is not None:
        assert rc == status, captured.err
    assert "Traceback" not in captured.err + captured.out
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("granflow: error: "), lines[0]
    assert "internal error" not in lines[0], lines[0]
    import re

    assert re.search(match, lines[0]), lines[0]
    return lines[0]


def _bad(tmp_path: Path, name: str, text: str | bytes) -> str:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return str(path)


CLI_CASES = [
    pytest.param(lambda p, s: ["run", _bad(p, "u.toml", "colour = 1\n" + GOOD_TOML), "-o", str(p / "o")],
                 r"unknown scene key\(s\) \['colour'\]", 1, id="toml-unknown-key"),
    pytest.param(lambda p, s: ["run", str(p / "none.toml"), "-o", str(p / "o")], "cannot read scene file",
                 1, id="toml-missing"),
    pytest.param(lambda p, s: ["run", s, "-m", "bogus", "-o", str(p / "o")], "no model called 'bogus'",
                 1, id="model"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "b=nan", "-o", str(p / "o")],
                 "'b'.*finite", 1, id="b-nan"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "b=-1", "-o", str(p / "o")],
                 "'b'.*> 0", 1, id="b-neg"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "b=abc", "-o", str(p / "o")],
                 "'b'.*'abc'", 1, id="b-str"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "bogus=1", "-o", str(p / "o")],
                 "bogus", 1, id="param-unknown"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "nx=1.5", "-o", str(p / "o")],
                 "'nx'", 1, id="nx-frac"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "noequals", "-o", str(p / "o")],
                 "NAME=VALUE", 2, id="param-syntax"),
    pytest.param(lambda p, s: ["run", s, "-m", "void", "-o", str(p / "o")],
                 "cannot answer this scene", 1, id="wrong-observable"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-o", _bad(p, "file", "x")],
                 "file|exists|directory", 1, id="outdir-is-file"),
    pytest.param(lambda p, s: ["validate", _bad(p, "t.nc", b"hello")], "not a netCDF file", 1,
                 id="validate-text"),
    pytest.param(lambda p, s: ["validate", str(p / "nope.nc")], "no such file", 1, id="validate-missing"),
    pytest.param(lambda p, s: ["validate"], "required", 2, id="validate-no-args"),
    pytest.param(lambda p, s: ["bogus"], "invalid choice", 2, id="bad-command"),
    pytest.param(lambda p, s: ["models", "--bogus"], "unrecognized arguments", 2, id="bad-option"),
    pytest.param(lambda p, s: ["run", _bad(p, "r.nc", b"\x89HDF\r\n\x1a\n\xff\xfe"), "-o", str(p / "o")],
                 "UTF-8|utf-8|TOML|not a", 1, id="scene-is-binary"),
]


@pytest.mark.parametrize(("argv", "match", "status"), CLI_CASES)
def test_cli_prints_one_error_line(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                   scene_toml: Path, argv: Callable[[Path, str], list[str]],
                                   match: str, status: int) -> None:
    _cli_error(capsys, argv(tmp_path, str(scene_toml)), match, status)
    assert not (tmp_path / "o" / "result.nc").exists()


def test_cli_validate_reports_every_bad_file(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                             archive: tuple[Path, bytes]) -> None:
    good = archive[0]
    cut = _write(tmp_path / "cut.nc", archive[1][:100])
    newer = _edit(good, tmp_path / "newer.nc", granflow_schema_version=np.int64(99))
    rc = granflow.cli.main(["validate", str(good), str(cut), str(newer)])
    captured = capsys.readouterr()
    assert rc == 1
    assert f"{good}: ok (field" in captured.out
    errors = captured.err.strip().splitlines()
    assert len(errors) == 2 and all(e.startswith("granflow: error: ") for e in errors)
    assert "truncated" in errors[0] and "newer than this granflow" in errors[1]
    assert "Traceback" not in captured.err


def test_cli_debug_shows_the_traceback(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = _bad(tmp_path, "u.toml", "colour = 1\n" + GOOD_TOML)
    with pytest.raises(granflow.SceneError, match="unknown scene key"):
        granflow.cli.main(["run", bad, "--debug", "-o", str(tmp_path / "o")])


def test_cli_subprocess_error_is_one_line(tmp_path: Path) -> None:
    bad = _bad(tmp_path, "u.toml", GOOD_TOML.replace("width = 0.09", "width = nan"))
    env = {**os.environ, "GRANFLOW_STRICT_PLUGINS": "1"}
    proc = subprocess.run([sys.executable, "-m", "granflow", "run", bad, "-o", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=60, env=env, check=False)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("granflow: error: "), proc.stderr
    assert "width must be finite" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


# ------------------------------------------------------------------ bad tracks datasets
@pytest.fixture(scope="module")
def moving_tracks() -> xr.Dataset:
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.01, 0.01, (20, 30))
    z = 0.1 - np.arange(30)[None] * 0.0005 + rng.uniform(0, 0.01, (20, 1))
    return granflow.tracks_dataset(x, z, np.arange(30) / 125, scene=tracks_scene())


def _tracks_mm(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    out["x"].attrs["units"] = "mm"
    return out


def _tracks_ms(ds: xr.Dataset) -> xr.Dataset:
    return ds.assign_coords(time=ds["time"].assign_attrs(units="ms"))


def _tracks_dup(ds: xr.Dataset) -> xr.Dataset:
    return ds.assign_coords(particle=np.r_[0, 0, np.arange(2, ds.sizes["particle"])])


def _tracks_reversed(ds: xr.Dataset) -> xr.Dataset:
    return ds.assign_coords(time=ds["time"].values[::-1].copy())


def _tracks_nan(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    out["x"][:] = NAN
    out["z"][:] = NAN
    return out


def _tracks_outside(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    out["x"][:] = 5.0
    return out


_TRACKS_VALIDATE_BUG = ("granflow/tracks.py to_field/diffusion/peclet check only granflow_kind "
                        "and never validate the tracks: ")
BAD_TRACKS = [
    pytest.param(_tracks_mm, "units", id="x-in-mm"),
    pytest.param(_tracks_ms, "units", id="time-in-ms"),
    pytest.param(_tracks_dup, "duplicate", id="duplicate-ids"),
]


@pytest.mark.parametrize("method", sorted(TRACKS_METHODS))
@pytest.mark.parametrize(("mangle", "match"), BAD_TRACKS)
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_tracks_methods_reject_invalid_tracks(moving_tracks: xr.Dataset, method: str,
                                              mangle: Callable[[xr.Dataset], xr.Dataset],
                                              match: str) -> None:
    bad = mangle(moving_tracks)
    expect(lambda: TRACKS_METHODS[method](bad), match, exc=granflow.SchemaError)


@pytest.mark.parametrize("method", ["diffusion", "peclet"])
@pytest.mark.parametrize("mangle", [_tracks_nan, _tracks_outside], ids=["all-nan", "outside"])
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_diffusion_of_unusable_tracks_says_why(moving_tracks: xr.Dataset, method: str,
                                               mangle: Callable[[xr.Dataset], xr.Dataset]) -> None:
    expect(lambda: TRACKS_METHODS[method](mangle(moving_tracks)), "no particle segment",
           exc=granflow.SchemaError)


@pytest.mark.parametrize(
    ("mangle", "match"),
    [
        pytest.param(_tracks_reversed, "time.*increasing", id="frames-out-of-order"),
        pytest.param(_tracks_nan, "no .*(particle|sample|position)", id="all-nan"),
        pytest.param(_tracks_outside, "outside|no .*(particle|sample)", id="outside"),
    ],
)
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_to_field_of_unusable_tracks_says_why(moving_tracks: xr.Dataset,
                                              mangle: Callable[[xr.Dataset], xr.Dataset],
                                              match: str) -> None:
    expect(lambda: mangle(moving_tracks).granflow.to_field(), match, exc=granflow.SchemaError)


# ------------------------------------------------------------------ particles in impossible containers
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
