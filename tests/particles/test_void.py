"""The ``void`` backend: Caram-Hong lattice and off-lattice voids."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

import granflow
import granflow.numerics.packing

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


def _assert_legal(scene: granflow.Scene, x: np.ndarray, z: np.ndarray) -> None:
    """Every centre inside, at least d/2 (less 1e-9 d) from every wall segment."""
    from numerics.test_walls import _interior, _wall_distance

    geo = granflow.numerics.packing.Container.from_scene(scene).array
    assert np.all(_interior(x, z, geo))
    assert float(np.min(_wall_distance(x, z, geo))) >= 0.5 * D - 1e-9 * D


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
    variant = ds.attrs["void_variant"]
    assert ds.attrs["granflow_method"] == {"lattice": "Caram-Hong triangular lattice",
                                           "offlattice": "off-lattice directed void walk"}[variant]
    assert granflow.Scene.from_attrs(ds.attrs) == scene


def test_grain_number_is_conserved_and_grains_stay_inside(small_run) -> None:
    scene, ds = small_run
    x = ds["x"].values
    z = ds["z"].values
    seen = np.isfinite(x)
    # the window is the whole container: each void of the recording re-inserts the grain
    # it drained with a new identifier, so the trajectories are the first frame's plus
    # one per void; as many voids as the grain rate J predicts (rounded per frame)
    a = ds.attrs
    assert ds.sizes["particle"] == seen[:, 0].sum() + a["void_recorded"]
    expected = a["void_grain_rate"] * float(ds["time"].values[-1])
    assert abs(a["void_recorded"] - expected) <= 1.0
    # every centre keeps d/2 from every wall segment (less round-off)
    _assert_legal(scene, x[seen], z[seen])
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
        _assert_legal(scene, x[seen], z[seen])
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


def test_offlattice_mean_flow_and_u_follow_the_kinematic_model_at_two_heights() -> None:
    # Off-lattice voids, b = 1.3 d, in a 30 d silo filled to 50 d: the binned mean
    # downward speed v and horizontal velocity u at z = 10 d and 20 d (bins of 2 d, rows
    # +-2 d; two runs of 1 s) against the exact silo series with the realised b
    # (u = b dv/dx). Measured (seeds 1, 2, 3): relative L2 of v 0.124, 0.095, 0.124
    # (10 d) and 0.158, 0.103, 0.110 (20 d); of u at 10 d 0.40, 0.55, 0.58 (at 20 d u
    # is small and the error about 0.8-1.0, noise); integral v dx / Q 0.96-1.01.
    # Bounds at about 5 standard deviations of those: v < 0.25, u(10 d) < 0.9, flux
    # within 6 %.
    L, W = 30 * D, 5.33 * D
    scene = granflow.Scene(granflow.Silo(L, W, 60 * D), D, Q, window=(-L / 2, L / 2, 0.0, 45 * D),
                           observables=("tracks",))
    ds = granflow.solve(scene, model="void", variant="offlattice", duration=1.0, warmup=0.2,
                        seed=7, runs=2, workers=2)
    x, z = ds["x"].values, ds["z"].values
    dt = float(np.diff(ds["time"].values[:2])[0])
    xm, zm = 0.5 * (x[..., 1:] + x[..., :-1]), 0.5 * (z[..., 1:] + z[..., :-1])
    v, u = -(z[..., 1:] - z[..., :-1]) / dt, (x[..., 1:] - x[..., :-1]) / dt
    edges = np.linspace(-L / 2, L / 2, 16)
    xc = 0.5 * (edges[1:] + edges[:-1])
    b = ds.attrs["void_b_measured"]
    m = np.arange(1, 400)[:, None]
    a = (2 * Q / L) * np.sin(np.pi * m * W / L) / (np.pi * m * W / L)
    k = 2 * np.pi * m / L
    for zd in (10.0, 20.0):
        ok = np.isfinite(v) & (np.abs(zm - zd * D) < 2 * D)
        idx = np.digitize(xm[ok], edges) - 1
        vb = np.array([v[ok][idx == i].mean() for i in range(15)])
        ub = np.array([u[ok][idx == i].mean() for i in range(15)])
        decay = np.exp(-b * k**2 * zd * D)
        vk = Q / L + np.sum(a * np.cos(k * xc) * decay, axis=0)
        uk = b * np.sum(-a * k * np.sin(k * xc) * decay, axis=0)
        assert np.sqrt(np.sum((vb - vk) ** 2) / np.sum(vk**2)) < 0.25
        assert abs(np.sum(vb) * (edges[1] - edges[0]) / Q - 1.0) < 0.06
        if zd == 10.0:
            assert np.sqrt(np.sum((ub - uk) ** 2) / np.sum(uk**2)) < 0.9
