"""Tracks to fields, diffusion and Peclet numbers (granflow.tracks)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import granflow
from granflow import tracks as gt
from granflow.analysis.ingest import tracks_from_arrays

FPS = 125.0
DT = 1.0 / FPS
V = 0.02  # plug speed (m/s): 0.16 mm per frame


@pytest.fixture
def scene() -> granflow.Scene:
    return granflow.scenes.choi2005()


def uniform_field(scene: granflow.Scene, v: float, u: float = 0.0):
    xs = np.linspace(-0.1, 0.1, 3)
    zs = np.linspace(0.0, 0.5, 3)
    return granflow.field_dataset(xs, zs, np.full((3, 3), v), np.full((3, 3), u), scene=scene)


def walks(scene, *, n=1000, frames=300, diff=1e-7, phi=0.0, seed=11, x_range=(-0.09, 0.09)):
    """Random walks falling at V: steps with variance 2 D dt per axis.

    ``phi > 0`` makes the steps an AR(1) sequence (persistent, super-diffusive at
    short lags) with the same stationary step variance.
    """
    rng = np.random.default_rng(seed)
    s = math.sqrt(2.0 * diff * DT)
    noise = rng.normal(0.0, s, (2, n, frames - 1))
    if phi > 0:
        steps = np.empty_like(noise)
        steps[..., 0] = noise[..., 0]
        for k in range(1, frames - 1):
            steps[..., k] = phi * steps[..., k - 1] + math.sqrt(1 - phi**2) * noise[..., k]
        noise = steps
    x0 = rng.uniform(*x_range, n)
    z0 = rng.uniform(0.2, 0.45, n)
    x = np.concatenate([x0[:, None], x0[:, None] + np.cumsum(noise[0], axis=1)], axis=1)
    z = np.concatenate([z0[:, None], z0[:, None] + np.cumsum(noise[1] - V * DT, axis=1)], axis=1)
    return tracks_from_arrays(x, z, np.arange(frames) * DT, scene=scene)


# -- to_field ----------------------------------------------------------------
def test_uniform_plug_flow_gives_exactly_the_plug_speed(scene):
    rng = np.random.default_rng(1)
    n, frames = 400, 50
    x0 = rng.uniform(-0.1, 0.1, n)
    z0 = rng.uniform(0.1, 0.45, n)
    t = np.arange(frames) * DT
    x = np.repeat(x0[:, None], frames, axis=1)
    z = z0[:, None] - V * t[None, :]
    f = gt.to_field(tracks_from_arrays(x, z, t, scene=scene))
    seen = f["count"].values > 0
    assert int(f["count"].sum()) == n * (frames - 1)
    np.testing.assert_allclose(f["v"].values[seen], V, rtol=1e-9)
    np.testing.assert_allclose(f["u"].values[seen], 0.0, atol=1e-12)
    np.testing.assert_allclose(f["v_std"].values[seen], 0.0, atol=1e-9 * V)
    assert np.all(np.isnan(f["v"].values[~seen])) and np.all(f["count"].values[~seen] == 0)


def test_grid_is_aligned_with_left_wall_and_orifice(scene):
    d = scene.grain_diameter
    t = np.arange(2) * DT
    # one step with midpoint just right of the left wall, 1.5 cells up
    x = np.array([[-0.1 + 0.2 * d, -0.1 + 0.2 * d]])
    z = np.array([[2.4 * d + 1e-5, 2.4 * d - 1e-5]])
    f = gt.to_field(tracks_from_arrays(x, z, t, scene=scene))
    cell = 1.6 * d
    assert f.attrs["granflow_cell"] == pytest.approx(cell)
    np.testing.assert_allclose(np.diff(f["x"].values), cell)
    assert f["x"].values[0] == pytest.approx(-0.1 + cell / 2)
    assert f["z"].values[0] == pytest.approx(cell / 2)
    j, i = np.argwhere(f["count"].values == 1)[0]
    assert (j, i) == (1, 0)
    assert f["v"].values[j, i] == pytest.approx(2e-5 / DT)


def test_velocity_sign_conventions_and_std(scene):
    t = np.arange(3) * DT
    x = np.array([[0.0, 1e-4, 3e-4]])  # moving right: u > 0
    z = np.array([[0.2, 0.2 - 1e-4, 0.2 - 3e-4]])  # moving down: v > 0
    f = gt.to_field(tracks_from_arrays(x, z, t, scene=scene), cell=0.05)
    c = f["count"].values > 0
    assert f["count"].values[c].tolist() == [2]
    assert f["u"].values[c][0] == pytest.approx(1.5e-4 / DT)
    assert f["v"].values[c][0] == pytest.approx(1.5e-4 / DT)
    assert f["v_std"].values[c][0] == pytest.approx(np.std([1e-4 / DT, 2e-4 / DT], ddof=1))


def test_runs_give_per_run_values_mean_and_sem(scene):
    t = np.arange(20) * DT
    speeds = np.array([0.018, 0.020, 0.025])
    rng = np.random.default_rng(2)
    x0 = rng.uniform(-0.1, 0.1, 300)
    z0 = rng.uniform(0.2, 0.45, 300)
    x = np.broadcast_to(x0[None, :, None], (3, 300, 20))
    z = z0[None, :, None] - speeds[:, None, None] * t[None, None, :]
    tr = tracks_from_arrays(x, z, t, run=[0, 1, 2], scene=scene)
    f = gt.to_field(tr)
    assert f["v"].dims == ("run", "z", "x")
    assert f["v_mean"].dims == ("z", "x")
    both = (f["count"].values > 0).all(axis=0)
    for r, s in enumerate(speeds):
        np.testing.assert_allclose(f["v"].values[r][(f["count"].values[r] > 0)], s, rtol=1e-9)
    np.testing.assert_allclose(f["v_mean"].values[both], speeds.mean(), rtol=1e-9)
    np.testing.assert_allclose(f["v_sem"].values[both], speeds.std(ddof=1) / np.sqrt(3), rtol=1e-7)
    ens = gt.ensemble_mean(f)
    assert "run" not in ens.dims and ens.attrs["granflow_kind"] == "field"
    np.testing.assert_array_equal(ens["count"].values, f["count"].sum("run").values)


def test_ensemble_of_noisy_stagnant_runs_is_accepted_with_pooled_spread(scene):
    # three runs of a stagnant region: zero-mean speeds of spread 1e-3 m/s, 50
    # samples per cell and run, so an ensemble cell mean scatters by about
    # 1e-3 / sqrt(150) = 8e-5 m/s either side of zero; the ensemble must carry
    # the pooled spread so the schema's 6-standard-error sign check applies
    # (it used to reject a mean of -1.7e-5 m/s as "negative beyond round-off")
    rng = np.random.default_rng(11)
    xs = np.linspace(-0.1, 0.1, 4)
    zs = np.linspace(0.0, 0.5, 3)
    n = np.full((3, 3, 4), 50)
    std = rng.uniform(0.8e-3, 1.2e-3, size=n.shape)
    v = 0.01 + rng.normal(0.0, 1e-3 / np.sqrt(50), size=n.shape)
    v[:, 0, 0] = [-2e-4, 1e-4, 5e-5]  # a stagnant cell: mean -1.7e-5 m/s
    f = granflow.field_dataset(xs, zs, v, np.zeros_like(v), run=[0, 1, 2], scene=scene,
                               v_std=std, u_std=std, count=n)
    ens = gt.ensemble_mean(f)
    assert ens["v"].values[0, 0] == pytest.approx(-1.6667e-5, rel=1e-3)
    pooled = np.sqrt((std**2 * 49).sum(axis=0) / (3 * 49))
    np.testing.assert_allclose(ens["v_std"].values, pooled, rtol=1e-12)
    np.testing.assert_array_equal(ens["count"].values, 150)
    # -6e-4 m/s in every run is within each run's 6 standard errors (about
    # 8.5e-4) but not within the pooled ensemble's (about 4.9e-4). Issue 17 made
    # measured fields hold negative v as measured (the ensemble keeps it), so the
    # sign check is that of model output (validate(check_sign=True)), which must
    # use the pooled spread: the runs pass it, their ensemble does not
    std[:] = 1e-3
    v[:, 0, 0] = -6e-4
    bad = granflow.field_dataset(xs, zs, v, np.zeros_like(v), run=[0, 1, 2], scene=scene,
                                 v_std=std, u_std=std, count=n)
    granflow.validate(bad, check_sign=True)
    ens_bad = gt.ensemble_mean(bad)
    assert ens_bad["v"].values[0, 0] == pytest.approx(-6e-4, rel=1e-12)
    with pytest.raises(granflow.SchemaError, match="negative"):
        granflow.validate(ens_bad, check_sign=True)


def test_field_provenance_and_errors(scene):
    tr = walks(scene, n=20, frames=10)
    f = gt.to_field(tr, cell=0.01)
    assert f.attrs["scene_grain_diameter"] == scene.grain_diameter
    assert f.attrs["granflow_method"] == "granflow.tracks.to_field"
    assert json.loads(f.attrs["granflow_params"]) == {"cell": 0.01}
    assert "granflow.tracks.to_field(cell=0.01)" in f.attrs["history"]
    with pytest.raises(granflow.SchemaError, match="cell must be a cell size > 0 m"):
        gt.to_field(tr, cell=-1.0)
    with pytest.raises(granflow.SchemaError, match=r"to_field\(\) needs a granflow tracks"):
        gt.to_field(f)


def test_hopper_cells_outside_the_walls_are_empty(hopper_scene):
    t = np.arange(5) * DT
    x = np.array([[0.0] * 5])
    z = np.array([0.3 - V * t])
    f = gt.to_field(tracks_from_arrays(x, z, t, scene=hopper_scene))
    assert f["x"].values[0] == pytest.approx(-0.1 + 0.8 * hopper_scene.grain_diameter)
    assert int(f["count"].sum()) == 4


def test_memory_is_chunked(scene, monkeypatch):
    """Chunking over time changes nothing."""
    tr = walks(scene, n=50, frames=40)
    whole = gt.to_field(tr)
    from granflow.analysis import _binning

    monkeypatch.setattr(_binning, "CHUNK_ELEMENTS", 50 * 7)  # where to_field reads it
    chunked = gt.to_field(tr)
    np.testing.assert_array_equal(whole["count"].values, chunked["count"].values)
    np.testing.assert_allclose(whole["v"].values, chunked["v"].values, rtol=1e-12)


# -- diffusion and Peclet ------------------------------------------------------
PE_TRUE = 320.0  # the paper's Pe_x; D = V d / Pe


def test_random_walk_recovers_diffusion_and_peclet(scene):
    d = scene.grain_diameter
    D = V * d / PE_TRUE
    tr = walks(scene, diff=D)
    diff = gt.diffusion(tr, field=uniform_field(scene, V), max_lag=100)
    for name, units in (("msd_x", "m2"), ("lag", "s"), ("fallen", "m"), ("V", "m s-1")):
        assert diff[name].attrs["units"] == units
    assert diff["lag_frames"].values[0] == 1
    # lag 1: <dx^2> = 2 D dt; a mean of N squared Gaussians has relative error sqrt(2/N)
    n1 = int(diff["n_samples"][0])
    rel = math.sqrt(2.0 / n1)
    assert diff["msd_x"].values[0] == pytest.approx(2 * D * DT, rel=4 * rel)
    # the bootstrap error agrees with that (its own scatter is ~1/sqrt(2 n_boot) = 5%)
    assert diff["msd_x_err"].values[0] / diff["msd_x"].values[0] == pytest.approx(rel, rel=0.25)
    assert diff["V"].item() == pytest.approx(V, rel=1e-3)
    np.testing.assert_allclose(diff["alpha_x"], 1.0, atol=0.1)
    assert diff["crossover_x"].item() == 0.0  # diffusive from the first lag
    pe = gt.peclet(diff, b=1.3 * d)
    # Tolerance: the bootstrap over particles (independent here by construction)
    # estimates the standard error of the Pe estimator, a smooth function of
    # ~1e5 segment means and hence close to Gaussian: 3 sigma fails with
    # probability 0.3 %, and the seed is fixed.
    for ax in ("x", "z"):
        assert abs(pe[f"Pe_{ax}"].item() - PE_TRUE) < 3 * pe[f"Pe_{ax}_err"].item()
        assert 0 < pe[f"Pe_{ax}_err"].item() < 0.05 * PE_TRUE
        assert pe[f"b_p_{ax}"].item() == pytest.approx(d / pe[f"Pe_{ax}"].item())
        assert pe[f"b_p_{ax}_d"].item() == pytest.approx(1 / pe[f"Pe_{ax}"].item())
        assert pe[f"w_{ax}"].item() == pytest.approx(pe[f"b_p_{ax}"].item() / (1.3 * d))
        assert pe[f"b_p_{ax}"].attrs["units"] == "m"


def test_default_mean_field_from_the_tracks(scene):
    """With the mean flow taken from the same tracks the Pe estimate is unbiased.

    The old default removed the tracks' own binned field, whose cell means
    hold each grain's own steps: a relative bias of order m / N (m frames
    per cell transit, N samples per cell, here 0.12), which the test once
    allowed for. Issue 17 made the default cross-fitted (the held-out flows
    of diffusion()); the tolerance is now 3 bootstrap standard errors alone.
    """
    d = scene.grain_diameter
    tr = walks(scene, diff=V * d / PE_TRUE, n=2000, frames=300)
    diff = gt.diffusion(tr, max_lag=100)
    pe = gt.peclet(diff)
    for ax in ("x", "z"):
        assert abs(pe[f"Pe_{ax}"].item() - PE_TRUE) < 3 * pe[f"Pe_{ax}_err"].item()


def test_persistent_steps_give_a_crossover(scene):
    """AR(1) steps: MSD ~ lag^2 at short lags, ~ lag at long lags.

    The exact MSD of AR(1) steps (variance s^2, correlation phi) is
    s^2 [k + 2 sum_{j<k} (k - j) phi^j]; the expected crossover is that curve
    put through the same exponent and crossover code at the same lags. The
    tolerance is 3 bootstrap standard errors of the measured crossover
    (near-Gaussian estimator: 0.3 % false failures; the seed is fixed).
    """
    d = scene.grain_diameter
    phi = 0.6  # step correlation time ~2 frames; crossover after falling ~1 d
    D = V * d / PE_TRUE
    tr = walks(scene, diff=D, phi=phi, n=600, frames=400)
    diff = gt.diffusion(tr, field=uniform_field(scene, V), max_lag=200)
    k = diff["lag_frames"].values
    s2 = 2 * D * DT
    exact = np.array([s2 * (kk + 2 * sum((kk - j) * phi**j for j in range(1, kk))) for kk in k])
    alpha = gt._alpha(diff["lag"].values, exact)
    want = gt._crossover(diff["fallen_d"].values, alpha, 1.1)
    assert diff["alpha_x"].values[1] > 1.5  # super-diffusive at short lags
    assert 0.2 < want < 5.0  # the paper's regime: crossover after falling about d
    # x and z are independent copies of the same process here: average them
    # (a threshold-crossing statistic from a few lags is noisy; pooling halves it)
    got = 0.5 * (diff["crossover_x"].item() + diff["crossover_z"].item())
    err = 0.5 * math.hypot(diff["crossover_x_err"].item(), diff["crossover_z_err"].item())
    assert abs(got - want) < 3 * err
    # long-lag Pe: MSD -> s^2 k (1 + phi)/(1 - phi) - offset, so Pe -> PE_TRUE (1 - phi)/(1 + phi)
    pe = gt.peclet(diff)
    assert pe["Pe_x"].item() < PE_TRUE * 0.5


def test_window_selects_particles(scene):
    d = scene.grain_diameter
    left = walks(scene, diff=V * d / 100, n=300, seed=1, x_range=(-0.09, -0.01))
    right = walks(scene, diff=V * d / 1000, n=300, seed=2, x_range=(0.01, 0.09))
    x = np.concatenate([left["x"].values, right["x"].values])
    z = np.concatenate([left["z"].values, right["z"].values])
    tr = tracks_from_arrays(x, z, left["time"].values, scene=scene)
    field = uniform_field(scene, V)
    pe_l = gt.peclet(gt.diffusion(tr, field=field, window=(-0.1, 0.0, 0.0, 0.5), max_lag=50))
    pe_r = gt.peclet(gt.diffusion(tr, field=field, window=(0.0, 0.1, 0.0, 0.5), max_lag=50))
    assert abs(pe_l["Pe_x"].item() - 100) < 3 * pe_l["Pe_x_err"].item()
    assert abs(pe_r["Pe_x"].item() - 1000) < 3 * pe_r["Pe_x_err"].item()


def test_peclet_regime_and_errors(scene):
    tr = walks(scene, n=100, frames=60)
    diff = gt.diffusion(tr, field=uniform_field(scene, V), max_lag=20)
    with pytest.raises(granflow.FitError, match="no lag with distance fallen >= fallen_min"):
        gt.peclet(diff, fallen_min=1e3)
    with pytest.raises(granflow.SchemaError, match="b must be a diffusion length > 0 m"):
        gt.peclet(diff, b=-1.0)
    with pytest.raises(granflow.SchemaError, match="needs the output of granflow.tracks.diff"):
        gt.peclet(uniform_field(scene, V))
    unresolved = diff.assign(crossover_x=np.nan, crossover_z=np.nan)
    with pytest.warns(granflow.GranflowWarning, match="no diffusive regime resolved"):
        gt.peclet(unresolved)
    pe = gt.peclet(tr)  # a tracks dataset goes through diffusion() first
    assert "Pe_x" in pe
    with pytest.raises(granflow.SchemaError, match="max_lag must be a whole number of frames"):
        gt.diffusion(tr, max_lag=1000)
    with pytest.raises(granflow.SchemaError, match="no particle segment starts inside the window"):
        gt.diffusion(tr, field=uniform_field(scene, V), window=(-0.1, 0.1, 0.46, 0.5))


def test_diffusion_pools_runs(scene):
    d = scene.grain_diameter
    D = V * d / PE_TRUE
    a, b = walks(scene, diff=D, n=300, seed=4), walks(scene, diff=D, n=300, seed=5)
    x = np.stack([a["x"].values, b["x"].values])
    z = np.stack([a["z"].values, b["z"].values])
    tr = tracks_from_arrays(x, z, a["time"].values, run=[1, 2], scene=scene)
    diff = gt.diffusion(tr, field=uniform_field(scene, V), max_lag=50)
    assert int(diff["n_particles"][0]) == 600  # (run, particle) pairs are the units
    pe = gt.peclet(diff)
    assert abs(pe["Pe_x"].item() - PE_TRUE) < 3 * pe["Pe_x_err"].item()
    gt.diffusion(tr, max_lag=10)  # default mean flow: the run mean of to_field(tracks)


def test_stagnant_zone_is_a_valid_field(scene):
    rng = np.random.default_rng(0)
    n, frames = 3000, 200
    x = rng.uniform(-0.09, 0.09, (n, 1)) + np.cumsum(rng.normal(0, 5e-5, (n, frames)), axis=1)
    z = rng.uniform(0.05, 0.45, (n, 1)) + np.cumsum(rng.normal(0, 5e-5, (n, frames)), axis=1)
    f = gt.to_field(tracks_from_arrays(x, z, np.arange(frames) * DT, scene=scene))
    assert abs(float(f["v"].mean())) < 1e-3


def test_diffusion_input_errors(scene):
    tr = walks(scene, n=10, frames=20)
    with pytest.raises(granflow.SchemaError, match="n_boot must be a whole number"):
        gt.diffusion(tr, n_boot=0)
    with pytest.raises(granflow.SchemaError, match="window must be"):
        gt.diffusion(tr, window=(0.1, -0.1, 0.0, 0.5))
    with pytest.raises(granflow.SchemaError, match="lags must be whole frames in"):
        gt.diffusion(tr, lags=[0, 3])
    t = tr["time"].values.copy()
    t[5:] += DT  # one frame missing from the time axis
    uneven = tr.assign_coords(time=("time", t, tr["time"].attrs))
    with pytest.raises(granflow.SchemaError, match="uniformly spaced frames"):
        gt.diffusion(uneven)
    with pytest.raises(granflow.SchemaError, match="needs a granflow tracks dataset"):
        gt.diffusion(gt.to_field(tr))


def test_mean_flow_at_interpolates_and_skips_empty_cells(scene):
    xs = np.array([-0.05, 0.0, 0.05])
    zs = np.array([0.1, 0.2])
    v = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, np.nan]]) * 0.01
    f = granflow.field_dataset(xs, zs, v, np.zeros((2, 3)), scene=scene)
    u_at, v_at = gt.mean_flow_at(f, np.array([-0.025, 0.025, 0.2]), np.array([0.15, 0.1, 0.1]))
    np.testing.assert_allclose(v_at, [0.015, 0.025, 0.03])  # linear; clipped beyond the edge
    _, v_nan = gt.mean_flow_at(f, np.array([0.05]), np.array([0.2]))
    assert v_nan[0] == pytest.approx(0.07 / 3)  # empty corner: mean of its 3 neighbours
    np.testing.assert_allclose(u_at, 0.0)
