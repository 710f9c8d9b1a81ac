"""Calibration of :func:`granflow.fit_b`'s stated errors on synthetic data (issue 17).

Every case starts from an exact kinematic field, ``granflow.solve(scene,
model="kinematic", b=1.5 d)`` on the model's own 61-column grid at three
heights, and adds noise; the seeds are the ``run``s of one dataset, so one
:func:`fit_b` call fits them all (sharing model runs). Over the ``N x 3``
fits the fraction inside the intervals of probability 0.683 and 0.954,
``b +- k b_stderr`` with ``k`` the Student quantile for ``stderr_dof`` (1 and
2 when the error is known), must match them within three binomial standard
deviations,
``3 sqrt(p (1 - p) / n)``, or be at least that (one-sided) where the truth
is the best fit of a model that cannot fit the data, since the
chi-squared scaling then treats the misfit as noise and over-covers.

Cases: (a) white noise of known sigma given as ``v_std``/``count``, and the
same without them; (b) frames sharing their noise in blocks of four,
``average="time"``; (c) misfit: a random smooth distortion (correlated along
x over 3 d) on top of white noise, and a field whose profile is no kinematic
one (the mean of b and 3 b), against its best fit. The ``slow`` test repeats
all with 400 seeds. Coverages measured are in the note of issue 17.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.stats import t as student_t

import granflow
from granflow.analysis.fitting import fit_b

D = 3.0e-3
B = 1.5 * D
NX = 61
SCENE = granflow.Scene(granflow.Silo(30 * D, 5 * D, 60 * D), D, 3e-3,
                       heights=(6 * D, 12 * D, 20 * D))
SIG = 0.05 * SCENE.plug_speed  # white noise per cell (m s-1)
NOMINAL = (math.erf(1 / math.sqrt(2)), math.erf(2 / math.sqrt(2)))  # 0.683, 0.954


@pytest.fixture(scope="module")
def exact():
    return granflow.solve(SCENE, model="kinematic", b=B, nx=NX)


def coverage(res, truth):
    """Coverage of the intervals of probability 0.683 and 0.954: ``b +- t b_stderr``.

    ``t`` is the Student quantile for the error's ``stderr_dof`` (normal, 1
    and 2, when the error is known).
    """
    dof = res["stderr_dof"].values
    dev = np.abs(res["b"].values - truth) / res["b_stderr"].values
    k1, k2 = (student_t.ppf(0.5 + p / 2, dof) for p in NOMINAL)
    return float((dev <= k1).mean()), float((dev <= k2).mean()), dev.size


def assert_coverage(res, truth, one_sided=False):
    c1, c2, n = coverage(res, truth)
    for got, p in zip((c1, c2), NOMINAL, strict=True):
        tol = 3 * math.sqrt(p * (1 - p) / n)
        if one_sided:
            assert got >= p - tol, f"coverage {got:.3f} < {p:.3f} - {tol:.3f} (n = {n})"
        else:
            assert abs(got - p) <= tol, f"coverage {got:.3f} not {p:.3f} +- {tol:.3f} (n = {n})"
    return c1, c2


def field(ex, v, **kw):
    runs = np.arange(v.shape[0])
    return granflow.field_dataset(ex["x"].values, ex["z"].values, v, 0 * v, run=runs,
                                  scene=SCENE, **kw)


def fit(ds, **kw):
    with warnings.catch_warnings():  # noisy single fits may stop at a bound: flagged, counted
        warnings.simplefilter("ignore", granflow.GranflowWarning)
        return fit_b(ds, nx=NX, **kw)


def white(ex, n, rng):
    v = ex["v"].values[None] + SIG * rng.standard_normal((n,) + ex["v"].shape)
    return field(ex, v, v_std=np.full(v.shape, 4 * SIG), count=np.full(v.shape, 16))


def frames(ex, n, rng, t=96, block=4):
    noise = SIG * rng.standard_normal((n, t // block) + ex["v"].shape)
    v = ex["v"].values[None, None] + np.repeat(noise, block, axis=1)
    return granflow.field_dataset(ex["x"].values, ex["z"].values, v, 0 * v, run=np.arange(n),
                                  time=0.01 * np.arange(t), scene=SCENE,
                                  v_std=np.full(v.shape, SIG), count=np.ones(v.shape))


def distorted(ex, n, rng, ell=3 * D, amplitude=0.1):
    x = ex["x"].values
    K = np.exp(-0.5 * ((x[:, None] - x[None, :]) / ell) ** 2) + 1e-9 * np.eye(x.size)
    smooth = np.einsum("ij,nzj->nzi", np.linalg.cholesky(K),
                       rng.standard_normal((n,) + ex["v"].shape))
    v = (ex["v"].values[None] + amplitude * SCENE.plug_speed * smooth
         + SIG * rng.standard_normal((n,) + ex["v"].shape))
    return field(ex, v, v_std=np.full(v.shape, SIG), count=np.ones(v.shape))


def mixture(ex, n, rng):
    """The mean of the b and 3 b profiles (no kinematic profile), its best fit, noisy copies."""
    wide = granflow.solve(SCENE, model="kinematic", b=3 * B, nx=NX)
    v0 = 0.5 * (ex["v"].values + wide["v"].values)
    best = fit(granflow.field_dataset(ex["x"].values, ex["z"].values, v0, 0 * v0,
                                      scene=SCENE))["b"].values[:, None]
    v = v0[None] + SIG * rng.standard_normal((n,) + v0.shape)
    return field(ex, v, v_std=np.full(v.shape, SIG), count=np.ones(v.shape)), best


N = 60


def test_white_noise_with_known_sigma(exact):
    rng = np.random.default_rng(1701)
    ds = white(exact, N, rng)
    res = fit(ds)
    assert res.attrs["granflow_fit_weighted"] == 1
    assert_coverage(res, B)
    # 4 sigma flags: about 6e-5 of clean rows, so at most one in 180
    assert int(res["flux_mismatch"].sum()) <= 1
    for flow in ("rows", "free"):
        assert_coverage(fit(ds, flow_rate=flow), B)
    unweighted = fit(ds.drop_vars(["v_std", "count"]))
    assert unweighted.attrs["granflow_fit_weighted"] == 0
    assert_coverage(unweighted, B)


def test_frame_correlated_noise(exact):
    rng = np.random.default_rng(1702)
    res = fit(frames(exact, N, rng), average="time")
    assert res["b"].dims == ("z", "run")
    # 96 frames in blocks of 4 sharing their noise: 24 independent ones
    assert float(res["n_eff"].mean()) == pytest.approx(24.0, rel=0.15)
    assert_coverage(res, B)


def test_random_smooth_misfit(exact):
    rng = np.random.default_rng(1703)
    res = fit(distorted(exact, N, rng))
    assert float(res["chi2_reduced"].mean()) > 3  # the distortion is twice the noise
    assert float(np.median(res["stderr_scale"])) > 1.5 * math.sqrt(
        float(np.median(res["chi2_reduced"])))  # correlation along x counted beyond chi2
    assert float(np.median(res["stderr_dof"])) < 20  # and the error's own uncertainty
    assert_coverage(res, B)


def test_profile_no_model_can_fit_covers_its_best_fit(exact):
    rng = np.random.default_rng(1704)
    ds, best = mixture(exact, N, rng)
    res = fit(ds)
    assert float(res["chi2_reduced"].mean()) > 1.2
    assert_coverage(res, best, one_sided=True)


@pytest.mark.slow
def test_calibration_with_400_seeds(exact):
    rng = np.random.default_rng(1705)
    ds = white(exact, 400, rng)
    cases = {"white": (fit(ds), B, False),
             "white unweighted": (fit(ds.drop_vars(["v_std", "count"])), B, False),
             "white rows": (fit(ds, flow_rate="rows"), B, False),
             "white free": (fit(ds, flow_rate="free"), B, False),
             "frames": (fit(frames(exact, 400, rng), average="time"), B, False),
             "smooth misfit": (fit(distorted(exact, 400, rng)), B, False)}
    ds, best = mixture(exact, 400, rng)
    cases["no model fits"] = (fit(ds), best, True)
    print({name: coverage(res, truth)[:2] for name, (res, truth, _) in cases.items()})
    for res, truth, one_sided in cases.values():
        assert_coverage(res, truth, one_sided=one_sided)
