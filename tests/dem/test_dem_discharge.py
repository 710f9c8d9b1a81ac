"""The DEM discharge: steady-state diagnostics and the magnitude of Q against 2-D Beverloo.

The diagnostics (:func:`granflow_dem._measure.flux_history`, :func:`drift`) are
checked on synthetic exit times (no LAMMPS); the magnitude of the measured
``Q`` on the module fixture of ``test_dem_backend`` is checked against the
2-D Beverloo law

    Q = C sqrt(g) (W - k d)^(3/2)       (bulk area flux per unit depth, m2 s-1)

with ``C`` and ``k`` in the bands of :data:`BEVERLOO_2D`. The bands come from
the literature: Beverloo, Leniger & van de Velde, Chem. Eng. Sci. 15, 260
(1961) give C = 0.58, k = 1.4 for 3-D orifices (k between 1 and 3 in
Nedderman, *Statics and kinematics of granular materials*, 1992, ch. 10);
for 2-D silos of disks and beads Mankoc et al., Granular Matter 9, 407
(2007) confirm the exponent 3/2 with k of order 1-2, and the self-similar
outlet profiles of Janda, Zuriguel & Maza, Phys. Rev. Lett. 108, 248001
(2012) (v ~ sqrt(g W) (1 - (2x/W)^2)^(1/2), packing ~ (1 - (2x/W)^2)^(1/nu))
integrate to a prefactor between pi/4 = 0.79 (flat packing) and 0.69
(nu = 2.5) times the bulk packing; the paper's silo (PHYSICS.md) gives
k = 0.94-1. The band C in [0.5, 1.2], k in [0.9, 2] covers these with room
for friction (0.5 here) and the narrow test silo; Q must lie between the
band's lowest and highest prediction, widened by 3 of its standard errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from granflow_dem._measure import BLOCKS, STEADY_SIGMAS, _blocks, drift, flux_history

#: Published ranges of the 2-D Beverloo constants (see the module docstring).
BEVERLOO_2D = {"C": (0.5, 1.2), "k": (0.9, 2.0)}


def beverloo_band(W_over_d: float) -> tuple[float, float]:
    """Lowest and highest 2-D Beverloo ``Q / sqrt(g d^3)`` over the bands of C and k."""
    (c_lo, c_hi), (k_lo, k_hi) = BEVERLOO_2D["C"], BEVERLOO_2D["k"]
    return c_lo * max(W_over_d - k_hi, 0.0) ** 1.5, c_hi * (W_over_d - k_lo) ** 1.5


def _diag(t_exit: np.ndarray, t_warm: float, t_rec: float) -> dict:
    return {"open_exit_t": t_exit, "t_warm": t_warm, "t_rec": t_rec}


def test_flux_history_ends_with_the_recording_blocks_and_counts_every_exit() -> None:
    rng = np.random.default_rng(4)
    t_warm, t_rec = 3.0, 8.0
    t = np.round(np.sort(rng.uniform(0.0, t_warm + t_rec, 400)), 1)  # exits at 0.1 tau chunk ends
    centres, rate = flux_history([_diag(t, t_warm, t_rec)])
    width = t_rec / BLOCKS
    rec = t[t > t_warm] - t_warm
    np.testing.assert_allclose(rate[-BLOCKS:], _blocks(rec, np.ones(rec.size), t_rec),
                               rtol=1e-12)
    np.testing.assert_allclose(np.diff(centres), width, rtol=1e-9)
    n_warm = rate.size - BLOCKS
    assert n_warm == math.floor(t_warm / width)
    # every exit of the binned span is counted once
    span = t >= t_warm - n_warm * width
    assert np.sum(rate) * width == pytest.approx(np.count_nonzero(span), rel=1e-12)


def test_a_steady_stream_has_no_drift_and_a_ramp_has_one() -> None:
    rng = np.random.default_rng(9)
    t_rec = 10.0
    rate = 40.0
    # steady Poisson stream: block counts Poisson(rate * t_rec / BLOCKS), 3 runs
    steady = rng.poisson(rate * t_rec / BLOCKS, 3 * BLOCKS) / (t_rec / BLOCKS)
    change, err = drift(steady, t_rec)
    # the OLS slope error from Poisson counts: sigma_b / sqrt(sum (t - tbar)^2)
    t = (np.arange(BLOCKS) + 0.5) * t_rec / BLOCKS
    sigma_b = math.sqrt(rate * t_rec / BLOCKS) / (t_rec / BLOCKS)
    expected = sigma_b / math.sqrt(3 * np.sum((t - t.mean()) ** 2)) * t_rec / rate
    assert err == pytest.approx(expected, rel=0.5)  # the residual estimate of 24 blocks
    assert abs(change) <= STEADY_SIGMAS * err
    # a flux that grows by 60 % across the recording (a warm-up too short)
    ramp = np.tile(rate * (0.7 + 0.6 * t / t_rec), 3) + (steady - steady.mean())
    change, err = drift(ramp, t_rec)
    assert change == pytest.approx(0.6, abs=3 * err)
    assert abs(change) > STEADY_SIGMAS * err


def test_drift_of_no_flux_is_nan() -> None:
    change, err = drift(np.zeros(BLOCKS), 5.0)
    assert math.isnan(change) and math.isnan(err)


def test_beverloo_band_brackets_the_published_constants() -> None:
    # the 3-D Beverloo constants and the paper's k = 1 with C = 0.79 lie inside
    lo, hi = beverloo_band(8.0)
    for c, k in ((0.58, 1.4), (math.pi / 4, 1.0), (0.69, 0.94)):
        assert lo <= c * (8.0 - k) ** 1.5 <= hi


def test_measured_flow_rate_lies_in_the_2d_beverloo_band(dem_silo) -> None:
    a = dem_silo.attrs
    d = float(a["scene_grain_diameter"])
    unit = math.sqrt(9.81 * d**3)  # d^2 / tau, m2 s-1
    q, q_err = a["dem_flow_rate"] / unit, a["dem_flow_rate_err"] / unit
    lo, hi = beverloo_band(6.0)
    assert lo - 3 * q_err <= q <= hi + 3 * q_err, (q, q_err, lo, hi)


def test_the_run_shows_its_steady_state(dem_silo) -> None:
    a = dem_silo.attrs
    t, rate = np.asarray(a["dem_flux_time"]), np.asarray(a["dem_flux_history"])
    assert t.shape == rate.shape and t.size >= BLOCKS
    np.testing.assert_allclose(rate[-BLOCKS:], a["dem_number_flux_blocks"], rtol=1e-12)
    # the warm-up's bins (0.05 s = 2.9 tau of warm-up, blocks of 1.07 tau) come
    # first, all after the opening
    assert t.size == BLOCKS + 2 and np.all(np.diff(t) > 0) and t[0] > 0
    change, err = a["dem_flux_drift"], a["dem_flux_drift_err"]
    assert err > 0
    assert a["dem_steady"] == int(abs(change) <= STEADY_SIGMAS * err)
    assert a["dem_steady"] == 1 and a["dem_clogged"] == 0


def test_a_clog_is_an_empty_last_block_after_a_flowing_run() -> None:
    from granflow_dem._measure import CLOG_COUNT, _clogged

    assert _clogged(np.array([9, 8, 10, 7, 9, 3, 1, 0]))
    assert _clogged(np.zeros(BLOCKS))
    # blocks too short to tell: a steady stream of about one exit per block
    assert not _clogged(np.array([1, 2, 0, 1, 1, 2, 1, 0]))
    assert not _clogged(np.full(BLOCKS, CLOG_COUNT))
