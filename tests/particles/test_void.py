"""The ``void`` backend: Caram-Hong lattice and off-lattice voids."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

import granflow

D = 3e-3
Q = 3e-3


def _silo(L: float, H: float, window_z: tuple[float, float] | None = None) -> granflow.Scene:
    win = None if window_z is None else (-L / 2, L / 2, *window_z)
    return granflow.Scene(granflow.Silo(L, 5.33 * D, H), D, Q, window=win, observables=("tracks",))


def _hopper() -> granflow.Scene:
    return granflow.Scene(granflow.Hopper(30 * D, 6 * D, 45.0, 50 * D), D, Q,
                          window=(-15 * D, 15 * D, 0.0, 40 * D), observables=("tracks",))


def _particle_b(ds, x_half: float) -> float:
    """b_p = Var(dx) / (2 <distance fallen>) over the record, for grains seen at both ends."""
    x = ds["x"].values
    z = ds["z"].values
    if x.ndim == 2:
        x, z = x[None], z[None]
    dxs, dzs = [], []
    for r in range(x.shape[0]):
        ok = np.isfinite(x[r, :, 0]) & np.isfinite(x[r, :, -1]) & (np.abs(x[r, :, 0]) < x_half)
        dxs.append(x[r, ok, -1] - x[r, ok, 0])
        dzs.append(z[r, ok, -1] - z[r, ok, 0])
    dx = np.concatenate(dxs)
    dz = np.concatenate(dzs)
    assert dx.size > 200
    return float(np.var(dx) / (2.0 * np.mean(-dz)))


@pytest.fixture(scope="module", params=["lattice", "offlattice"])
def small_run(request):
    scene = _silo(30 * D, 50 * D)
    ds = granflow.solve(scene, model="void", variant=request.param, duration=0.3, warmup=0.05,
                        seed=11)
    return scene, ds


def test_result_is_a_valid_tracks_dataset_with_provenance(small_run) -> None:
    scene, ds = small_run
    granflow.validate(ds)
    assert ds.attrs["granflow_kind"] == "tracks"
    assert ds["x"].dims == ("particle", "time")
    assert ds.sizes["time"] == math.floor(0.3 * 125) + 1  # frames 0, 1/f, ... <= duration
    assert np.allclose(np.diff(ds["time"].values), 1 / 125)
    assert ds.attrs["granflow_seed"] == 11
    assert np.isfinite(ds.attrs["granflow_error_estimate"])
    assert 0 < ds.attrs["granflow_error_estimate"] < 1
    assert "lattice" in ds.attrs["granflow_method"]
    assert granflow.Scene.from_attrs(ds.attrs) == scene


def test_grain_number_is_conserved_and_grains_stay_inside(small_run) -> None:
    scene, ds = small_run
    x = ds["x"].values
    z = ds["z"].values
    seen = np.isfinite(x)
    # the window is the whole container: every grain is seen in every frame
    counts = seen.sum(axis=0)
    assert np.all(counts == counts[0])
    assert np.all(scene.geometry.contains(x[seen], z[seen]))
    # grains never overlap (voids only permute them over fixed positions)
    for k in (0, x.shape[1] - 1):
        p = np.c_[x[seen[:, k], k], z[seen[:, k], k]]
        dist, _ = cKDTree(p).query(p, k=2)
        assert dist[:, 1].min() >= D * (1 - 1e-9)


def test_grains_drain_at_the_scenes_flow_rate(small_run) -> None:
    scene, ds = small_run
    # mean downward speed in the plug region = Q / L (bulk flux, PHYSICS.md); the
    # count of falling grains is large, so 15 % covers the noise of a 0.3 s record
    z = ds["z"].values
    x = ds["x"].values
    ok = np.isfinite(z[:, 0]) & np.isfinite(z[:, -1]) & (z[:, 0] > 25 * D) & (z[:, 0] < 40 * D)
    v = -(z[ok, -1] - z[ok, 0]) / ds["time"].values[-1]
    assert np.mean(v) == pytest.approx(scene.plug_speed, rel=0.15)
    assert np.all(np.isfinite(x[ok, -1]))


def test_same_seed_same_result_different_seed_different_result() -> None:
    scene = _silo(20 * D, 30 * D)
    a = granflow.solve(scene, model="void", variant="offlattice", duration=0.1, warmup=0.0, seed=5)
    b = granflow.solve(scene, model="void", variant="offlattice", duration=0.1, warmup=0.0, seed=5)
    c = granflow.solve(scene, model="void", variant="offlattice", duration=0.1, warmup=0.0, seed=6)
    assert np.array_equal(a["x"].values, b["x"].values, equal_nan=True)
    assert np.array_equal(a["z"].values, b["z"].values, equal_nan=True)
    same = a.sizes == c.sizes and np.array_equal(a["x"].values, c["x"].values, equal_nan=True)
    assert not same


def test_runs_are_independent_streams_along_run() -> None:
    scene = _silo(20 * D, 30 * D)
    ds = granflow.solve(scene, model="void", duration=0.1, warmup=0.0, seed=5, runs=2)
    assert ds["x"].dims == ("run", "particle", "time")
    assert ds.sizes["run"] == 2
    assert not np.array_equal(ds["x"].values[0], ds["x"].values[1], equal_nan=True)
    granflow.validate(ds)


def test_hopper_runs_and_respects_the_funnel() -> None:
    scene = _hopper()
    for variant in ("lattice", "offlattice"):
        ds = granflow.solve(scene, model="void", variant=variant, duration=0.2, warmup=0.05,
                            seed=2)
        x = ds["x"].values
        z = ds["z"].values
        seen = np.isfinite(x)
        assert seen.any()
        assert np.all(scene.geometry.contains(x[seen], z[seen]))
        assert ds.attrs["void_count"] > 10


def test_lattice_particle_diffusion_equals_the_voids() -> None:
    # Caram-Hong: b = a / (4 sqrt 3); b_p / b = 1 up to noise. Over 8 seeds this
    # measurement (16 d silo, plug region 130-190 d, 0.6 s) gave 0.97 +- 0.05, so
    # [0.7, 1.4] is more than 5 standard deviations wide on either side.
    scene = _silo(16 * D, 200 * D, (130 * D, 190 * D))
    ds = granflow.solve(scene, model="void", variant="lattice", duration=0.6, warmup=0.1, seed=1)
    b = D / (4 * math.sqrt(3))
    assert ds.attrs["void_b"] == pytest.approx(b)
    assert ds.attrs["void_b_measured"] == pytest.approx(b, rel=0.02)
    assert 0.7 <= _particle_b(ds, 4 * D) / b <= 1.4


def test_offlattice_particle_diffusion_equals_the_voids() -> None:
    # Off-lattice, b = 1.3 d: b_p / b over 8 seeds (3 runs each, 30 d silo, plug
    # region 45-85 d, 1 s) was 0.89 +- 0.04 (walls and the converging flow below
    # lower it a little); [0.7, 1.4] leaves 4.5 standard deviations below.
    scene = _silo(30 * D, 90 * D, (45 * D, 85 * D))
    ds = granflow.solve(scene, model="void", variant="offlattice", duration=1.0, warmup=0.1,
                        seed=3, runs=3)
    b = 1.3 * D
    # the aimed step is calibrated so that the voids realise b (to a few per cent)
    assert ds.attrs["void_b_measured"] == pytest.approx(b, rel=0.06)
    assert 0.7 <= _particle_b(ds, 8 * D) / b <= 1.4


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"variant": "hexagonal"}, "variant"),
        ({"variant": "lattice", "a": 0.5 * D}, "'a'"),
        ({"variant": "lattice", "b": D}, "'b'"),
        ({"variant": "offlattice", "b": -D}, "'b'"),
        ({"variant": "offlattice", "b": float("nan")}, "'b'"),
        ({"variant": "offlattice", "dz_v": 100 * D}, "'dz_v'"),
        ({"duration": 0.0}, "'duration'"),
        ({"duration": 0.001}, "'duration'"),
        ({"warmup": -1.0}, "'warmup'"),
        ({"runs": 0}, "'runs'"),
        ({"seed": -3}, "'seed'"),
        ({"frame_rate": float("nan")}, "'frame_rate'"),
    ],
)
def test_bad_parameters_are_rejected_by_name(params: dict, match: str) -> None:
    scene = _silo(20 * D, 30 * D)
    with pytest.raises(granflow.ParameterError, match=match):
        granflow.solve(scene, model="void", **params)
    backend = granflow.models()["void"]
    with pytest.raises(granflow.ParameterError, match=match):
        backend.solve(scene, **params)


def test_estimate_is_positive_and_finite() -> None:
    backend = granflow.models()["void"]
    scene = granflow.scenes.choi2005("silo", observables=("tracks",))
    est = backend.estimate(scene, **backend.check_params({}))
    assert 0 < est.seconds < 60
    assert 0 < est.error < 1


def test_a_drawn_seed_is_recorded_and_reproduces_the_run() -> None:
    scene = _silo(20 * D, 30 * D)
    a = granflow.solve(scene, model="void", variant="offlattice", duration=0.05, warmup=0.0)
    seed = a.attrs["granflow_seed"]
    b = granflow.solve(scene, model="void", variant="offlattice", duration=0.05, warmup=0.0,
                       seed=seed)
    assert np.array_equal(a["x"].values, b["x"].values, equal_nan=True)
