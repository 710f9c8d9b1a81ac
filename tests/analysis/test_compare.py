"""compare(a, b): per-height errors on any grids, symmetric, zero on itself, walls respected."""

from __future__ import annotations

import math

import numpy as np
import pytest

import granflow
from granflow.analysis.compare import compare

D = 3.0e-3


def series(x, z, b, scene, terms=300):
    g = scene.geometry
    L, W, Q = g.width, g.orifice, scene.flow_rate
    m = np.arange(1, terms + 1)
    k = 2.0 * math.pi * m / L
    E = np.exp(-b * np.outer(np.asarray(z, float), k**2)) * (2.0 * Q / L) * np.sinc(m * W / L)
    return Q / L + E @ np.cos(np.outer(k, np.asarray(x, float)))


def silo(nx=201, z_d=(9.1, 19.1, 29.1), b=1.3 * D, cells=False, **extra):
    scene = granflow.scenes.choi2005()
    half = scene.geometry.width / 2
    if cells:
        x = np.arange(-half + 0.8 * D, half, 1.6 * D)
    else:
        x = np.linspace(-half, half, nx)
    z = np.asarray(z_d) * D
    v = series(x, z, b, scene)
    return granflow.field_dataset(x, z, v, 0 * v, scene=scene, **extra)


def test_compare_with_itself_is_zero():
    ds = silo()
    res = compare(ds, ds)
    for name in ("l2", "max", "relative", "l2_total", "max_total", "relative_total"):
        assert float(np.abs(res[name]).max()) == 0.0, name
    assert np.all(res["n"] == ds.sizes["x"])
    assert res["l2"].dims == ("z",)
    assert res["l2"].attrs["units"] == "m s-1" and res["relative"].attrs["units"] == "1"


def test_compare_is_symmetric_across_grids():
    a = silo(nx=401)
    b = silo(b=1.6 * D, cells=True, z_d=(9.1, 29.1))
    ab, ba = compare(a, b), compare(b, a)
    for name in ab.data_vars:
        assert np.array_equal(ab[name].values, ba[name].values, equal_nan=True), name
    assert np.allclose(ab["z"], [9.1 * D, 29.1 * D])
    assert int(ab["n"][0]) == b.sizes["x"]  # the coarser x grid (1.6 d cells)


def test_compare_errors_are_the_direct_ones_on_the_coarse_grid():
    fine, coarse = silo(nx=2001), silo(nx=101, b=1.6 * D)
    res = compare(fine, coarse)
    x = coarse["x"].values
    direct = (series(x, coarse["z"].values, 1.3 * D, granflow.scenes.choi2005())
              - coarse["v"].values)
    l2 = np.sqrt(np.mean(direct**2, axis=1))
    assert np.allclose(res["l2"], l2, rtol=1e-4)
    assert np.allclose(res["max"], np.abs(direct).max(axis=1), rtol=1e-3)
    same = compare(silo(nx=2001), silo(nx=101))
    assert float(same["relative"].max()) < 1e-5  # interpolation error only


def test_rows_common_to_both_are_compared():
    a = silo(z_d=(9.1, 19.1, 29.1))
    b = silo(z_d=(9.1, 29.1))
    res = compare(a, b)
    assert np.allclose(res["z"], [9.1 * D, 29.1 * D])
    # the shared rows come from two solves: equal to round-off, not bit for bit
    assert float(res["l2"].max()) <= 1e-12 * float(np.abs(a["v"]).max())


def test_walls_are_respected_in_a_hopper():
    scene = granflow.scenes.choi2005("hopper", angle=45)
    a = granflow.solve(scene, model="kinematic", b=2.1 * D)
    b = granflow.solve(scene, model="kinematic", b=2.6 * D, nx=137)
    res = compare(a, b)
    assert bool(res["l2"].notnull().all()) and bool((res["l2"] > 0).all())
    finite = b["v"].notnull().sum("x")
    assert np.all(res["n"] <= finite) and np.all(res["n"] >= finite - 2)
    assert np.array_equal(compare(b, a)["l2"].values, res["l2"].values)
    assert float(compare(a, a)["max_total"]) == 0.0


def test_chi_squared_with_standard_errors(rng):
    model = silo(nx=134)
    sig = 0.02 * granflow.scenes.choi2005().plug_speed
    noisy = model["v"].values + sig * np.clip(rng.standard_normal(model["v"].shape), -2.9, 2.9)
    data = granflow.field_dataset(
        model["x"].values, model["z"].values, noisy, 0 * noisy, scene=granflow.scenes.choi2005(),
        v_std=np.full(noisy.shape, 4 * sig), count=np.full(noisy.shape, 16),
    )
    res = compare(data, model)
    expected = (((noisy - model["v"].values) / sig) ** 2).sum(axis=1)
    assert np.allclose(res["chi2"], expected, rtol=1e-9)
    assert float(res["chi2_reduced"].mean()) == pytest.approx(1.0, abs=0.25)
    assert float(res["chi2_total"]) == pytest.approx(float(res["chi2"].sum()))
    assert "chi2" not in compare(model, model)
    assert np.allclose(compare(model, data)["chi2"], res["chi2"])


def test_runs_broadcast():
    one = silo()
    v = np.stack([one["v"].values, 1.1 * one["v"].values])
    runs = granflow.field_dataset(one["x"].values, one["z"].values, v, 0 * v, run=[0, 1],
                                  scene=granflow.scenes.choi2005())
    res = compare(runs, one)
    assert res["l2"].dims == ("run", "z")
    assert float(res["l2"].sel(run=0).max()) == 0.0
    assert float(res["l2"].sel(run=1).min()) > 0.0


def test_compare_errors():
    ds = silo()
    tracks = granflow.tracks_dataset(np.zeros((2, 3)), np.zeros((2, 3)), np.arange(3.0),
                                     scene=granflow.scenes.choi2005())
    with pytest.raises(granflow.SchemaError, match="argument b needs a granflow field dataset"):
        compare(ds, tracks)
    with pytest.raises(granflow.SchemaError, match="no variable 'psi'"):
        compare(ds, ds, var="psi")
    high = silo(z_d=(60.0, 70.0))
    with pytest.raises(granflow.SchemaError, match="do not overlap along 'z'"):
        compare(ds, high)


# -- issue 17 (rows anywhere) and issue 19 (a silo against a hopper) ----------------


def test_compare_at_heights_between_rows():
    a = silo(cells=True, z_d=(8.0, 9.6, 11.2))
    b = silo(b=1.6 * D, nx=201, z_d=(9.1, 10.0))
    res = compare(a, b, z=[9.1 * D, 10.0 * D])
    assert np.allclose(res["z"], [9.1 * D, 10.0 * D])
    za = a["z"].values
    f = (np.array([9.1, 10.0]) * D - za[[0, 1]]) / (za[[1, 2]] - za[[0, 1]])
    va = a["v"].values
    rows_a = (1 - f[:, None]) * va[[0, 1]] + f[:, None] * va[[1, 2]]
    xa = a["x"].values  # the coarser grid: b interpolated onto it
    rows_b = np.vstack([np.interp(xa, b["x"].values, row) for row in b["v"].values])
    l2 = np.sqrt(np.mean((rows_a - rows_b) ** 2, axis=1))
    assert np.allclose(res["l2"], l2, rtol=1e-9)
    assert np.array_equal(compare(b, a, z=[9.1 * D, 10.0 * D])["l2"].values, res["l2"].values)
    assert "linear in z" in res.attrs["grid_z"]
    with pytest.raises(granflow.SchemaError, match=r"argument a: z=0\.036 m is not a row") as info:
        compare(a, b, z=0.036)
    assert "above the highest row, z = 0.0336 m (11.20 d)" in str(info.value)
    assert "8.00 d" not in str(info.value)  # the nearest row, not all of them


def test_compare_names_different_geometries():
    scene = granflow.scenes.choi2005()
    hopper = granflow.scenes.choi2005("hopper", angle=45)
    a = granflow.solve(scene, model="kinematic", b=1.3 * D)
    b = granflow.solve(hopper, model="kinematic", b=2.1 * D)
    with pytest.warns(granflow.GranflowWarning, match=r"a is silo \(.*\), b is hopper \(.*45 deg"):
        res = compare(a, b)
    assert res.attrs["granflow_compare_same_geometry"] == 0
    assert "hopper" in res.attrs["granflow_compare_geometry_b"]
    narrow = granflow.solve(scene.replace(geometry=granflow.Silo(0.15, 0.016, 0.9), window=None),
                            model="kinematic", b=1.3 * D)
    with pytest.warns(granflow.GranflowWarning, match="width 50 d"):
        compare(a, narrow)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", granflow.GranflowWarning)
        same = compare(a, granflow.solve(scene, model="kinematic", b=1.6 * D, nx=137))
    assert same.attrs["granflow_compare_same_geometry"] == 1
