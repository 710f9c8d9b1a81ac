"""Shared particle helpers (granflow.numerics.particles) and the plugins' wiring."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

import granflow
from granflow.numerics import particles as gp

D = 3e-3


def _scenes() -> list[granflow.Scene]:
    silo = granflow.Scene(granflow.Silo(30 * D, 5.33 * D, 60 * D), D, 3e-3,
                          observables=("tracks",))
    hopper = granflow.Scene(granflow.Hopper(30 * D, 6 * D, 45.0, 60 * D), D, 3e-3,
                            observables=("tracks",))
    return [silo, hopper]


def test_importing_granflow_and_the_plugins_does_not_import_numba() -> None:
    code = (
        "import sys, granflow, granflow.numerics.particles, granflow_void, granflow_spot\n"
        "granflow.models()\n"
        "import granflow_void.model, granflow_spot.model\n"
        "assert 'numba' not in sys.modules, 'numba imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_both_backends_are_registered_by_their_plugins() -> None:
    models = granflow.models()
    for name in ("void", "spot"):
        assert name in models
        assert {"tracks", "diffusion"} <= set(models[name].observables)
        assert models[name].stochastic


@pytest.mark.parametrize("scene", _scenes(), ids=["silo", "hopper"])
def test_jittered_lattice_is_dense_overlap_free_inside_and_reproducible(
    scene: granflow.Scene,
) -> None:
    c = gp.Container.from_scene(scene)
    top = 50 * D
    x, z = gp.jittered_lattice(c, D, top, np.random.default_rng(3))
    x2, z2 = gp.jittered_lattice(c, D, top, np.random.default_rng(3))
    assert np.array_equal(x, x2) and np.array_equal(z, z2)
    assert np.all(c.inside(x, z, 0.5 * D, tol=1e-12))
    dist, _ = cKDTree(np.c_[x, z]).query(np.c_[x, z], k=2)
    assert dist[:, 1].min() >= D * (1 - 1e-9)
    phi = x.size * 0.25 * math.pi * D * D / c.area(top)
    # lattice dilated to 0.82, less the sites lost at the walls and top
    assert 0.74 < phi < 0.83


@pytest.mark.parametrize("scene", _scenes(), ids=["silo", "hopper"])
def test_deposit_rests_on_the_surface_without_overlap(scene: granflow.Scene) -> None:
    c = gp.Container.from_scene(scene)
    rng = np.random.default_rng(5)
    x, z = gp.jittered_lattice(c, D, 40 * D, rng)
    alive = np.ones(x.size, dtype=bool)
    alive[rng.choice(x.size, 40, replace=False)] = False  # holes do not matter
    xs, zs = list(x[alive]), list(z[alive])
    for _ in range(60):
        X, Z = np.array(xs), np.array(zs)
        px, pz = gp.deposit(X, Z, np.ones(X.size, bool), c, D, rng)
        assert np.min(np.hypot(X - px, Z - pz)) >= D * (1 - 1e-6)
        assert c.inside(np.array([px]), np.array([pz]), 0.5 * D, tol=1e-9 * D)[0]
        assert pz < 44 * D  # rests on the packing, not far above it
        xs.append(px)
        zs.append(pz)


def test_particle_rate_is_bulk_flux_times_fraction_over_grain_area() -> None:
    assert gp.particle_rate(2.0, 0.8, 1.0) == pytest.approx(2.0 * 0.8 / (math.pi / 4))


def test_spawn_generators_reproducible_and_independent() -> None:
    s, gens = gp.spawn_generators(7, 3)
    _, again = gp.spawn_generators(7, 3)
    assert s == 7
    draws = [g.random(4) for g in gens]
    assert all(np.array_equal(a, g.random(4)) for a, g in zip(draws, again, strict=True))
    assert not np.array_equal(draws[0], draws[1])
    fresh, _ = gp.spawn_generators(None, 1)
    assert isinstance(fresh, int) and 0 <= fresh < 2**53


def test_assemble_tracks_gives_reinserted_grains_a_new_trajectory_and_nan_outside() -> None:
    # two slots, three frames; slot 1 leaves and comes back as trajectory 5
    fx = np.array([[0.0, 1.0], [0.1, 1.1], [0.2, 0.5]])
    fz = np.array([[1.0, 0.1], [0.9, 0.05], [0.8, 9.0]])
    fid = np.array([[0, 1], [0, 1], [0, 5]])
    fa = np.ones((3, 2), dtype=bool)
    x, z, ids = gp.assemble_tracks([fx], [fz], [fid], [fa], (-1.0, 2.0, 0.0, 5.0))
    assert ids.tolist() == [0, 1]  # trajectory 5 is above the window
    assert np.allclose(x[0, 0], [0.0, 0.1, 0.2])
    assert np.allclose(x[0, 1, :2], [1.0, 1.1]) and np.isnan(x[0, 1, 2])


def test_velocity_error_estimate_falls_as_one_over_sqrt_samples() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (1, 100, 11))
    z = rng.uniform(0, 1, (1, 100, 11))
    e1 = gp.velocity_error_estimate(x, z, (0, 1, 0, 1), 0.1)
    e4 = gp.velocity_error_estimate(np.concatenate([x] * 4, axis=1), z, (0, 1, 0, 1), 0.1)
    assert e4 == pytest.approx(e1 / 2)


def test_frame_recorder_in_small_chunks_equals_dense_assembly() -> None:
    # random frames of 50 slots with re-inserted grains (new ids) and dead slots;
    # chunks of 7 entries force many chunk boundaries, even inside one frame
    rng = np.random.default_rng(11)
    window = (-0.5, 0.5, 0.0, 1.0)
    runs = []
    for _ in range(2):
        fx = rng.uniform(-1, 1, (9, 50))
        fz = rng.uniform(-0.2, 1.2, (9, 50))
        fid = np.tile(np.arange(50), (9, 1))
        fid[5:, :10] += 50  # slots 0-9 hold new trajectories from frame 5
        fa = rng.random((9, 50)) > 0.1
        runs.append((fx, fz, fid, fa))
    x, z, ids = gp.assemble_tracks(*[[r[i] for r in runs] for i in range(4)], window)
    recs = []
    for fx, fz, fid, fa in runs:
        rec = gp.FrameRecorder(window, chunk=7)
        for k in range(9):
            rec.add(fx[k], fz[k], fid[k], fa[k])
        recs.append(rec)
    assert recs[0].samples == int(np.sum(np.isfinite(x[0])))
    x2, z2, ids2 = gp.assemble_recorded(recs, 9)
    assert np.array_equal(ids, ids2)
    assert np.array_equal(x, x2, equal_nan=True) and np.array_equal(z, z2, equal_nan=True)


def test_run_parallel_keeps_the_order_and_reraises() -> None:
    assert gp.run_parallel(lambda i: i * i, 5, 2) == [0, 1, 4, 9, 16]
    assert gp.run_parallel(lambda i: i, 3, 1) == [0, 1, 2]

    def boom(i: int) -> int:
        if i == 1:
            raise ValueError("run 1 failed")
        return i

    with pytest.raises(ValueError, match="run 1 failed"):
        gp.run_parallel(boom, 3, 2)


@pytest.mark.parametrize(("model", "kw"), [
    ("spot", {"duration": 0.03, "warmup": 0.01}),
    ("void", {"duration": 0.1, "warmup": 0.02}),
])
def test_runs_on_threads_give_the_same_result_bit_for_bit(model: str, kw: dict) -> None:
    scene = granflow.Scene(granflow.Silo(20 * D, 5.33 * D, 40 * D), D, 3e-3,
                           window=(-10 * D, 10 * D, 0.0, 20 * D), observables=("tracks",))
    serial = granflow.solve(scene, model=model, runs=3, seed=5, workers=1, **kw)
    threads = granflow.solve(scene, model=model, runs=3, seed=5, workers=2, **kw)
    assert np.array_equal(serial["x"].values, threads["x"].values, equal_nan=True)
    assert np.array_equal(serial["z"].values, threads["z"].values, equal_nan=True)
    assert np.array_equal(serial["particle"].values, threads["particle"].values)
