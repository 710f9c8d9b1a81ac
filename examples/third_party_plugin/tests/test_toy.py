"""Tests of the toy plugin: granflow's shared conformance suite plus its own physics.

Run them (strict plugin loading, as granflow's own tests do) with::

    GRANFLOW_STRICT_PLUGINS=1 python -m pytest
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import granflow
from granflow.testing.conformance import ModelBackendConformance
from granflow_toy.model import ToyModel, error_bound, similarity_solution


class TestToy(ModelBackendConformance):
    """The conformance suite every granflow backend passes."""

    model_name = "toy"


def test_registered_through_its_entry_point() -> None:
    assert "toy" in granflow.models()
    assert isinstance(granflow.models()["toy"], ToyModel)


def test_flux_and_stream_function() -> None:
    scene = granflow.scenes.choi2005("silo", observables=("velocity", "stream_function"))
    ds = granflow.solve(scene, model="toy", b=2.0 * scene.grain_diameter)
    assert ds.attrs["granflow_method"] == "similarity"
    Q, half, b = scene.flow_rate, 0.5 * scene.geometry.width, 2.0 * scene.grain_diameter
    flux = ds["v"].integrate("x")
    # no walls: the flux between them is Q less the Gaussian tail beyond them
    inside = [Q * math.erf(half / math.sqrt(4 * b * z)) for z in scene.heights]
    np.testing.assert_allclose(flux, inside, rtol=1e-4)
    np.testing.assert_allclose(ds["psi"].isel(x=-1) - ds["psi"].isel(x=0), inside, rtol=1e-12)
    # v = dpsi/dx and u = dpsi/dz = b dv/dx (closed forms agree)
    dpsi = ds["psi"].differentiate("x")
    np.testing.assert_allclose(dpsi, ds["v"], rtol=0, atol=1e-3 * float(ds["v"].max()))


def test_u_is_b_dv_dx() -> None:
    x = np.linspace(-0.05, 0.05, 2001)
    z = np.array([0.02, 0.05])
    b = 0.004
    v, u, _ = similarity_solution(x, z, 1e-3, b)
    np.testing.assert_allclose(u, b * np.gradient(v, x, axis=1), rtol=0, atol=1e-4 * v.max())


def test_error_bound_holds_against_the_silo_series() -> None:
    """The bound is not below the true error against the exact silo solution."""
    L, W, b, Q = 0.2, 0.016, 0.0039, 1e-3
    x = np.linspace(-L / 2, L / 2, 4001)
    for z in (0.01, 0.05, 0.3, 0.9):
        m = np.arange(1, 4000)
        k = 2 * math.pi * m / L
        a = (2 * Q / L) * np.sinc(m * W / L)  # np.sinc(t) = sin(pi t) / (pi t)
        v_true = Q / L + np.sum(
            a[:, None] * np.cos(k[:, None] * x[None, :]) * np.exp(-b * k[:, None] ** 2 * z),
            axis=0,
        )
        v_toy, _, _ = similarity_solution(x, np.array([z]), Q, b)
        true_error = np.max(np.abs(v_toy[0] - v_true)) / np.max(v_true)
        bound = error_bound(np.array([z]), b, L, W)[0]
        assert bound >= true_error, (z, bound, true_error)
        assert bound <= 3 * true_error + 1e-12, (z, bound, true_error)


def test_height_zero_is_a_clear_scene_error() -> None:
    scene = granflow.scenes.choi2005("silo", heights=(0.0, 0.03))
    with pytest.raises(granflow.SceneError, match="singular"):
        granflow.solve(scene, model="toy")


def test_hopper_is_refused_by_name() -> None:
    scene = granflow.scenes.choi2005("hopper", angle=45)
    with pytest.raises(granflow.ModelNotFoundError, match="hopper"):
        granflow.solve(scene, model="toy")


def test_bad_b_names_the_parameter() -> None:
    scene = granflow.scenes.choi2005("silo")
    with pytest.raises(granflow.ParameterError, match="'b'"):
        granflow.solve(scene, model="toy", b=-1.0)
