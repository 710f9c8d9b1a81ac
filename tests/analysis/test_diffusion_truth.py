"""Diffusion and Peclet numbers against synthetic tracks whose diffusion is known (issue 17).

The tracks: grains of a jittered square packing (spacing 1.4 d, about 0.5
grains per d^2) fall through a camera window ``OBS`` for 400 frames at
125 frames/s, with independent Gaussian steps of variance ``2 D dt`` per
axis: ``D_x = V d / PE_X`` and ``D_z = V d / PE_Z``, so the truth is
``Pe_x = 100`` and ``Pe_z = 50`` (``Pe = V d / D``, ``V`` the mean downward
speed, 0.02 m/s). A grain is seen only inside the window: grains enter at the
top and leave at the bottom and sides, as in a camera record. Flows: a plug,
and a linear shear ``v = V (1 + 0.5 x / 0.09 m)`` (0.5 V to 1.5 V across the
window; the density stays uniform, so the mean speed of the steps is ``V``).
"Linked": the detections of every frame, shuffled, are joined by granflow's
own linker (:func:`granflow.link`, the paper's 0.66 d radius); trackpy is
not installed with the test extras.

Tolerances. The stated error of ``Pe`` is a bootstrap over particles (here
independent by construction) of a smooth function of about 1e5 segment
sums, close to Gaussian: ``|Pe - truth| < 3 err`` fails with probability
0.3 % per check, and the seeds are fixed. The stated errors are about 1 %,
so the issue's 5 % is a check at about 5 err. That the stated errors mean
what they say is checked on its own (coverage over independent records).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import granflow
from granflow import tracks as gt
from granflow.analysis.ingest import tracks_from_arrays

FPS = 125.0
DT = 1.0 / FPS
V = 0.02
PE_X, PE_Z = 100.0, 50.0
OBS = (-0.09, 0.09, 0.10, 0.25)  # the camera window (m)


@pytest.fixture(scope="module")
def scene() -> granflow.Scene:
    return granflow.scenes.choi2005()


def packing_flow(scene, *, frames=400, shear=0.0, seed=0, spacing=1.4, obs=OBS):
    """Positions ``(x, z)`` (particle, frame) of the falling packing, NaN outside ``obs``."""
    d = scene.grain_diameter
    rng = np.random.default_rng(seed)
    x0, x1, z0, z1 = obs
    vmax = V * (1 + abs(shear))
    a = spacing * d
    X, Z = np.meshgrid(np.arange(x0 + 0.5 * a, x1, a), np.arange(z0, z1 + vmax * frames * DT, a))
    X = X.ravel() + rng.uniform(-0.15, 0.15, X.size) * a
    Z = Z.ravel() + rng.uniform(-0.15, 0.15, X.size) * a
    n = X.size
    steps = rng.normal(0.0, 1.0, (2, n, frames - 1))
    sx = steps[0] * math.sqrt(2 * V * d / PE_X * DT)
    sz = steps[1] * math.sqrt(2 * V * d / PE_Z * DT)
    x = np.empty((n, frames))
    z = np.empty((n, frames))
    x[:, 0], z[:, 0] = X, Z
    for k in range(frames - 1):
        x[:, k + 1] = x[:, k] + sx[:, k]
        xm = 0.5 * (x[:, k] + x[:, k + 1])
        z[:, k + 1] = z[:, k] - V * (1 + shear * xm / x1) * DT + sz[:, k]
    seen = (x > x0) & (x < x1) & (z > z0) & (z < z1)
    x[~seen] = np.nan
    z[~seen] = np.nan
    keep = seen.any(axis=1)
    return x[keep], z[keep]


def camera_tracks(scene, *, linked=False, seed=0, **kw):
    x, z = packing_flow(scene, seed=seed, **kw)
    t = np.arange(x.shape[1]) * DT
    if not linked:
        return tracks_from_arrays(x, z, t, scene=scene)
    rng = np.random.default_rng(seed + 1000)
    frames = []
    for k in range(x.shape[1]):
        ok = np.isfinite(x[:, k])
        pos = np.column_stack([x[ok, k], z[ok, k]])
        frames.append(pos[rng.permutation(pos.shape[0])])
    return granflow.link(frames, search_radius=0.66 * scene.grain_diameter, scene=scene,
                         frame_rate=FPS)


def assert_recovers(pe, truth_x=PE_X, truth_z=PE_Z):
    for ax, truth in (("x", truth_x), ("z", truth_z)):
        got, err = pe[f"Pe_{ax}"].item(), pe[f"Pe_{ax}_err"].item()
        assert abs(got / truth - 1) < 0.05, (ax, got, err)
        assert abs(got - truth) < 3 * err, (ax, got, err)
        assert 0 < err < 0.03 * truth
        assert int(pe[f"diffusive_{ax}"]) == 1 and "bound" not in pe[f"Pe_{ax}"].attrs
        assert abs(pe[f"alpha_{ax}"].item() - 1) < 0.05


@pytest.mark.parametrize("linked", [False, True], ids=["tracks", "linked"])
@pytest.mark.parametrize("shear", [0.0, 0.5], ids=["plug", "shear"])
def test_peclet_recovers_the_known_diffusion(scene, shear, linked):
    tr = camera_tracks(scene, shear=shear, linked=linked, seed=1)
    diff = gt.diffusion(tr, window=OBS, max_lag=200)
    assert "cross-fitted" in diff.attrs["granflow_mean_flow"]
    assert diff.attrs["granflow_held_out_fallback"] < 0.01
    assert diff["crossover_x"].item() == 0.0  # diffusive from the first lag: every lag is used
    pe = gt.peclet(diff)
    assert_recovers(pe)
    # the per-lag values are flat within noise over the lags used
    assert np.ptp(pe["Pe_x_lag"].values) < 0.15 * PE_X


def test_the_tracks_own_field_no_longer_biases_the_msd(scene):
    """A sparse, short record: the cell means hold a large share of each grain's own steps.

    With spacing 2.5 d (0.16 grains per d^2) and 240 frames a grain takes
    m = 1.6 d / (V dt) = 30 frames to cross a cell of N ~ 0.16 * 1.6^2 * 240
    = 100 steps: binning the tracks and removing that field (the old
    default) lowers <dx^2> by up to m / N at long lags and raises Pe (here
    by 11 %, five times its stated error); the cross-fitted default must not.
    """
    tr = camera_tracks(scene, seed=7, spacing=2.5, frames=240)
    diff = gt.diffusion(tr, window=OBS, max_lag=120)
    pe = gt.peclet(diff)
    assert_recovers(pe)
    old = gt.peclet(gt.diffusion(tr, window=OBS, max_lag=120, field=gt.to_field(tr)))
    for ax, truth in (("x", PE_X), ("z", PE_Z)):  # the old way: biased far beyond its error
        assert old[f"Pe_{ax}"].item() - truth > 4 * old[f"Pe_{ax}_err"].item()


def test_float32_camera_record_in_grain_diameters_and_tau(scene):
    """Positions in d and times in tau = sqrt(d / g), float32, as LAMMPS or a camera writes them.

    Converted to SI in single precision (float32 times a Python float stays
    float32) or in double precision after the fact (the round-off is kept):
    both are uniform to their precision and must be accepted (the check used
    a relative 1e-6 of a step; float32 round-off is about 1e-4 of one here).
    """
    d = scene.grain_diameter
    tau = math.sqrt(d / 9.81)
    x, z = packing_flow(scene, seed=3)
    frames = x.shape[1]
    t_tau = (np.arange(frames) * DT / tau).astype(np.float32)
    x_d, z_d = (x / d).astype(np.float32), (z / d).astype(np.float32)
    single = tracks_from_arrays(x_d * d, z_d * d, t_tau * tau, scene=scene)
    double = tracks_from_arrays(x_d.astype(float) * d, z_d.astype(float) * d,
                                t_tau.astype(float) * tau, scene=scene)
    step = np.diff(double["time"].values)
    assert np.ptp(step) > 1e-6 * DT  # the round-off the old check refused
    for tr in (single, double):
        diff = gt.diffusion(tr, window=OBS, max_lag=200)
        # the frame interval is recovered to float32 precision
        assert diff.attrs["granflow_frame_interval"] == pytest.approx(DT, rel=1e-5)
        assert_recovers(gt.peclet(diff))
    missing = np.delete(np.arange(frames), 200)  # one frame dropped: still refused
    gap = double.isel(time=missing)
    with pytest.raises(granflow.SchemaError, match="uniformly spaced frames.*missing frame"):
        gt.diffusion(gap)


def _walkers(scene, *, n=600, frames=300, persist=0.0, cage=0.0, seed=5):
    """Fully seen grains in a uniform plug (u = 0, v = V): AR(1) steps or caged motion.

    ``cage > 0``: the lateral position relaxes to its start with that rate
    per frame (an Ornstein-Uhlenbeck cage: <dx^2> saturates, exponent < 1).
    """
    rng = np.random.default_rng(seed)
    s = math.sqrt(2.0 * V * scene.grain_diameter / PE_X * DT)
    noise = rng.normal(0.0, s, (2, n, frames - 1))
    if persist > 0:
        for k in range(1, frames - 1):
            noise[..., k] = persist * noise[..., k - 1] + math.sqrt(1 - persist**2) * noise[..., k]
    x = np.empty((n, frames))
    x[:, 0] = rng.uniform(-0.05, 0.05, n)
    for k in range(frames - 1):
        x[:, k + 1] = x[:, k] + noise[0, :, k] - cage * (x[:, k] - x[:, 0])
    z0 = rng.uniform(0.2, 0.45, n)
    z = z0[:, None] + np.concatenate([np.zeros((n, 1)), np.cumsum(noise[1] - V * DT, axis=1)], 1)
    return tracks_from_arrays(x, z, np.arange(frames) * DT, scene=scene)


def _plug(scene):
    xs, zs = np.linspace(-0.1, 0.1, 3), np.linspace(0.0, 0.5, 3)
    return granflow.field_dataset(xs, zs, np.full((3, 3), V), np.zeros((3, 3)), scene=scene)


@pytest.mark.parametrize(("kw", "bound"),
                         [({"persist": 0.97}, "upper"), ({"cage": 0.02}, "lower")],
                         ids=["ballistic", "caged"])
def test_lags_that_are_not_diffusive_give_a_flagged_bound(scene, kw, bound):
    # persistent steps (correlation time ~ 33 frames) are still super-diffusive over
    # the lags used, a cage of 50 frames makes <dx^2> saturate: neither is diffusive,
    # so Pe_x is a bound with a warning, not a number with a tiny error
    diff = gt.diffusion(_walkers(scene, **kw), field=_plug(scene), max_lag=100)
    with pytest.warns(granflow.GranflowWarning, match=f"Pe_x = .* is only a {bound} bound"):
        pe = gt.peclet(diff, fallen_min=0.2)
    assert int(pe["diffusive_x"]) == 0
    assert pe["Pe_x"].attrs["bound"] == bound
    assert pe["b_p_x"].attrs["bound"] == {"upper": "lower", "lower": "upper"}[bound]
    alpha = pe["alpha_x"].item()
    assert (alpha > 1.1) if bound == "upper" else (alpha < 0.9)
    per_lag = pe["Pe_x_lag"].values
    assert pe["Pe_x_err"].item() >= 0.5 * (per_lag.max() - per_lag.min())
    assert int(pe["diffusive_z"]) == (1 if "cage" in kw else 0)


def test_stated_errors_cover_the_truth_at_their_nominal_rate(scene):
    """Coverage of the 1- and 2-sigma intervals of Pe over 40 independent short records.

    Both axes of each record count (80 intervals; x and z are independent
    apart from the shared V, whose error is 0.2 % against 2 % for Pe).
    Expected 68.3 % and 95.4 %; the tolerance is 3 binomial standard
    deviations of 80 trials (about 0.16 and 0.07).
    """
    hits1 = hits2 = total = 0
    obs = (-0.09, 0.09, 0.10, 0.16)
    for seed in range(40):
        tr = camera_tracks(scene, seed=100 + seed, frames=200, obs=obs)
        pe = gt.peclet(gt.diffusion(tr, window=obs, max_lag=100, n_boot=100))
        for ax, truth in (("x", PE_X), ("z", PE_Z)):
            dev = abs(pe[f"Pe_{ax}"].item() - truth) / pe[f"Pe_{ax}_err"].item()
            hits1 += dev < 1
            hits2 += dev < 2
            total += 1
    for hits, p in ((hits1, 0.683), (hits2, 0.954)):
        assert abs(hits / total - p) < 3 * math.sqrt(p * (1 - p) / total), (hits, total)
