"""granflow.closures: families, tables, callables, validation, serialisation."""
from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

import granflow
from granflow import closures as C


def test_families_values_and_derivatives() -> None:
    s = np.array([0.0, 0.5, 1.0, 2.0, 4.0])
    assert np.all(C.constant()(s) == 1.0)
    assert np.allclose(C.constant(2.5)(s), 2.5)
    assert np.allclose(C.power(2)(s), s**2)
    assert np.allclose(C.power(0.5, scale=3)(s), 3 * np.sqrt(s))
    assert C.power(1).degenerate and not C.constant().degenerate
    h = 1e-6
    for clo in (C.power(2), C.rise_fall(), C.table([0, 1, 3], [1, 2, 1.5])):
        x = np.array([0.3, 1.7, 2.5])
        num = (clo(x + h) - clo(x - h)) / (2 * h)
        assert np.allclose(clo.derivative(x), num, rtol=1e-5, atol=1e-8)


def test_rise_fall_shape_like_the_paper() -> None:
    f = C.rise_fall()  # b* = d: local b from d, peak 3.4 d at 2 v*, falling beyond
    s = np.linspace(0, 30, 30001)
    v = f(s)
    assert v[0] == pytest.approx(1.0)
    assert v.max() == pytest.approx(3.4, rel=1e-6)
    assert s[np.argmax(v)] == pytest.approx(2.0, abs=2e-3)
    assert v[-1] < 1.1 and np.all(v >= 1.0)
    assert np.all(np.diff(v[s < 2]) > 0) and np.all(np.diff(v[s > 2.001]) < 0)


def test_table_is_monotone_pchip_with_constant_extension() -> None:
    t = C.table([0.5, 1.0, 2.0, 4.0], [1.0, 3.0, 3.2, 2.0])
    s = np.linspace(0.5, 4.0, 2001)
    v = t(s)
    assert np.allclose(t(np.array([0.5, 1.0, 2.0, 4.0])), [1.0, 3.0, 3.2, 2.0])
    # monotone between data (PCHIP: no overshoot)
    assert v.min() >= 1.0 - 1e-12 and v.max() <= 3.2 + 1e-12
    assert np.all(t(np.array([0.0, 0.2])) == 1.0) and np.all(t(np.array([5.0, 100.0])) == 2.0)
    from scipy.interpolate import PchipInterpolator

    assert np.allclose(v, PchipInterpolator([0.5, 1.0, 2.0, 4.0], [1.0, 3.0, 3.2, 2.0])(s))


def test_table_from_a_phi_estimate_dataset() -> None:
    ds = xr.Dataset({"phi": ("s", [1.0, 2.0, 1.5])}, coords={"s": ("s", [0.5, 1.5, 3.0])})
    t = C.resolve(ds)
    assert t == C.table([0.5, 1.5, 3.0], [1.0, 2.0, 1.5])
    assert C.from_dict(ds.to_dict()) == t
    assert C.table(ds) == t


def test_phi_estimate_table_drives_the_solver() -> None:
    scene = granflow.scenes.choi2005("silo", tol=1e-2)
    field = granflow.solve(scene, model="kinematic")
    tab = granflow.metrics.phi_estimate(field, bins=6)
    ds = granflow.solve(scene, model="nonlinear", phi=tab, b_star=float(tab.attrs["b_star"]))
    assert np.all(np.isfinite(ds.v.values)) and ds.attrs["granflow_error_estimate"] <= 1e-2


@pytest.mark.parametrize("clo", [C.constant(1.7), C.power(2.5, 0.3), C.rise_fall(0.5, 4, 1.5, 3),
                                 C.table([0, 1, 2], [1, 2, 0.5])])
def test_to_dict_round_trip(clo) -> None:
    d = clo.to_dict()
    text = json.dumps(d)
    assert C.from_dict(json.loads(text)) == clo
    assert C.from_dict(text) == clo
    assert C.resolve(d) == clo


def test_names_and_resolve() -> None:
    assert C.resolve("constant") == C.constant()
    assert C.resolve("linear") == C.power(1)
    assert C.resolve(None) == C.constant()
    assert isinstance(C.resolve(C.power(1)), C.Closure)
    with pytest.raises(granflow.ParameterError, match="not a known closure name"):
        C.resolve("cubic-ish")
    with pytest.raises(granflow.ParameterError, match="not a closure"):
        C.resolve(3.0)


def test_callable_is_recorded_by_name_and_not_reproducible() -> None:
    def my_phi(s):
        return 1.0 + 0.5 * s

    clo = C.resolve(my_phi)
    assert np.allclose(clo(np.array([0.0, 2.0])), [1.0, 2.0])
    d = clo.to_dict()
    assert d["reproducible"] is False and "my_phi" in d["callable"]
    with pytest.raises(granflow.ParameterError, match="reproducible"):
        C.from_dict(d)
    from granflow.plugin.solve import params_to_json

    rec = json.loads(params_to_json({"phi": my_phi}))["phi"]
    assert rec["reproducible"] is False


@pytest.mark.parametrize("bad", [np.nan, np.inf, -1.0])
def test_bad_values_name_s(bad) -> None:
    def phi(s):
        return np.where(s > 3.0, bad, 1.0)

    with pytest.raises(granflow.ParameterError, match=r"at s = v/v\* = 3\.\d"):
        C.resolve(phi)(np.linspace(0, 5, 51))


@pytest.mark.parametrize("args", [dict(s=[0, 1], phi=[1, -1]), dict(s=[1, 0], phi=[1, 1]),
                                  dict(s=[0, 1], phi=[1, np.nan]), dict(s=[0, 1, 2], phi=[1, 2])])
def test_bad_tables(args) -> None:
    with pytest.raises(granflow.ParameterError):
        C.table(**args)


def test_bad_family_parameters() -> None:
    for make in (lambda: C.power(-1), lambda: C.constant(0), lambda: C.rise_fall(low=-1),
                 lambda: C.power(np.nan)):
        with pytest.raises(granflow.ParameterError, match="closure parameter"):
            make()
    with pytest.raises(granflow.ParameterError, match="unknown closure family"):
        C.from_dict({"family": "spline"})
