"""The ``nonlinear`` backend through granflow.solve: registration, output,
provenance, closures round-tripping through netCDF, the estimate."""
from __future__ import annotations

import json

import numpy as np
import pytest

import granflow
from granflow import closures as C


def test_registered_with_its_parameters() -> None:
    backend = granflow.models()["nonlinear"]
    assert backend.fit_parameters() == ("b_star",)
    spec = backend.parameter("phi")
    assert spec.type is object and spec.default == "constant"
    assert {"velocity", "stream_function"} <= set(backend.observables)


@pytest.mark.parametrize("kind", ["silo", "hopper"])
def test_output_like_the_kinematic_backend(kind) -> None:
    scene = granflow.scenes.choi2005(kind, angle=45, tol=1e-4,
                                     observables=("velocity", "stream_function"))
    nl = granflow.solve(scene, model="nonlinear")  # Phi = 1, b* = 1.3 d
    kin = granflow.solve(scene, model="kinematic")
    assert set(kin.data_vars) <= set(nl.data_vars)
    for name in ("v", "u", "psi", "x_left", "x_right"):
        assert nl[name].dims == kin[name].dims and nl[name].attrs == kin[name].attrs
    v, vk = nl.v.values, kin.v.values
    assert np.nanmax(np.abs(v - vk)) <= 1e-4 * np.nanmax(vk)
    assert nl.attrs["granflow_method"] == "pde"
    assert nl.attrs["granflow_error_estimate"] <= 1e-4
    res = json.loads(nl.attrs["granflow_resolution"])
    assert res["closure"] == {"family": "constant", "params": {"value": 1.0}}
    assert nl.attrs["nonlinear_v_star"] == pytest.approx(scene.flow_rate / scene.geometry.width)
    assert nl.attrs["nonlinear_b_star"] == pytest.approx(1.3 * scene.grain_diameter)


def test_closure_round_trips_through_netcdf(tmp_path) -> None:
    scene = granflow.scenes.choi2005("silo", tol=1e-3)
    clo = C.rise_fall(low=0.8, peak=3.0)
    ds = granflow.solve(scene, model="nonlinear", phi=clo, b_star=2e-3)
    path = granflow.to_netcdf(ds, tmp_path / "nl.nc")
    back = granflow.open_dataset(path)
    params = json.loads(back.attrs["granflow_params"])
    again = C.from_dict(params["phi"])
    assert again == clo
    assert C.from_dict(json.loads(back.attrs["nonlinear_phi"])) == clo
    ds2 = granflow.solve(scene, model="nonlinear", phi=again, b_star=params["b_star"])
    assert np.array_equal(ds2.v.values, ds.v.values)


def test_named_and_table_closures_round_trip() -> None:
    scene = granflow.scenes.choi2005("silo", tol=1e-2)
    for phi in ("linear", C.table([0.0, 1.0, 4.0], [1.0, 2.5, 1.2])):
        ds = granflow.solve(scene, model="nonlinear", phi=phi)
        rec = json.loads(ds.attrs["granflow_params"])["phi"]
        assert C.from_dict(rec) == C.resolve(phi)


def test_u_is_local_b_dv_dx_in_the_dataset() -> None:
    scene = granflow.scenes.choi2005("silo", tol=1e-5)
    clo = C.rise_fall()
    ds = granflow.solve(scene, model="nonlinear", phi=clo)
    v, u, x = ds.v.values, ds.u.values, ds.x.values
    bl = ds.attrs["nonlinear_b_star"] * clo(v / ds.attrs["nonlinear_v_star"])
    assert np.allclose(u[:, 3:-3], (bl * np.gradient(v, x, axis=1))[:, 3:-3], rtol=0,
                       atol=5e-3 * np.abs(u).max())


def test_channel_is_plug_flow() -> None:
    scene = granflow.Scene(granflow.Hopper(width=0.2, orifice=0.018, angle=90.0, height=0.9),
                           grain_diameter=3e-3, flow_rate=1e-4, heights=(0.03,))
    ds = granflow.solve(scene, model="nonlinear", phi="quadratic")
    v = ds.v.values
    assert np.allclose(v[np.isfinite(v)], 1e-4 / 0.018)


def test_estimate() -> None:
    """The predicted error is the estimate at the level the solve stops at, not tol
    returned whatever happens (it was ``error = tol`` unconditionally): at most tol/2,
    within 10x of the solve's own estimate, and the pilot's estimate when the pilot
    is the solve."""
    backend = granflow.models()["nonlinear"]
    scene = granflow.scenes.choi2005("silo", tol=1e-4)
    est = backend.estimate(scene, phi="rise_fall")
    assert est.seconds > 0 and est.method == "pde"
    got = granflow.solve(scene, model="nonlinear", phi="rise_fall").attrs[
        "granflow_error_estimate"]
    assert est.error <= 0.5 * scene.tol
    assert 0.1 <= est.error / got <= 10.0, (est.error, got)
    loose = scene.replace(tol=2e-2)
    est2 = backend.estimate(loose, phi="rise_fall")
    got2 = granflow.solve(loose, model="nonlinear", phi="rise_fall").attrs[
        "granflow_error_estimate"]
    assert est2.error == pytest.approx(got2, rel=1e-12)  # the pilot is the solve


def test_bad_phi_parameter_is_a_parameter_error() -> None:
    scene = granflow.scenes.choi2005("silo", tol=1e-2)
    with pytest.raises(granflow.ParameterError, match="phi"):
        granflow.solve(scene, model="nonlinear", phi="no-such-closure")
    with pytest.raises(granflow.ParameterError, match="b_star"):
        granflow.solve(scene, model="nonlinear", b_star=-1.0)


@pytest.mark.parametrize("phi", ["constant", C.rise_fall()], ids=["constant", "rise_fall"])
def test_narrow_hopper_above_the_kink_meets_tol(phi) -> None:
    # 5d hopper, kink at 1.75d: plug flow v = Q/L at 50d (transients decayed by
    # exp(-26)).  Without a Rannacher restart at the kink the wall corner's
    # error rang on under Crank-Nicolson and tol 1e-4 was out of reach.
    d = 3e-3
    scene = granflow.Scene(granflow.Hopper(5 * d, 1.5 * d, 45.0, 100 * d), d, 3e-3,
                           heights=(0.5 * d, 5 * d, 50 * d), tol=1e-4)
    ds = granflow.solve(scene, model="nonlinear", b_star=1.3 * d, phi=phi)
    plug = 3e-3 / (5 * d)
    top = ds.v.isel(z=-1)
    assert float(np.abs(top - plug).max()) <= 1e-4 * plug
    assert ds.attrs["granflow_error_estimate"] <= 1e-4
