"""The study's verdict logic on synthetic numbers: every branch, and sentences that flip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from granflow.workflows.study.verdicts import (
    check_value,
    compare,
    count_failed,
    fmt_pm,
    fmt_sig,
    shape,
    trend,
)


# ------------------------------------------------------------------ formats
@pytest.mark.parametrize(("value", "err", "text"), [
    (1.4123, 0.0012, "1.4123 +- 0.0012"),
    (1.41, 0.004, "1.4100 +- 0.0040"),
    (554.3, 4.2, "554.3 +- 4.2"),
    (554.3, 42.0, "554 +- 42"),
    (1.6, 0.05, "1.600 +- 0.050"),
    (-0.25, 0.31, "-0.25 +- 0.31"),
])
def test_errors_have_two_significant_digits(value: float, err: float, text: str) -> None:
    assert fmt_pm(value, err) == text


def test_a_zero_or_missing_error_is_said_not_hidden() -> None:
    assert fmt_pm(1.41, 0.0) == "1.41 (no error estimate)"
    assert fmt_pm(1.41, math.nan, "d") == "1.41d (no error estimate)"
    assert fmt_pm(math.nan, 0.1) == "n/a"
    assert fmt_pm(1.41, 1e-9) == "1.4100000000 +- 0.0000000010"  # the error is never 0.00


def test_fmt_sig() -> None:
    assert fmt_sig(0.0012345) == "0.0012"
    assert fmt_sig(554.3) == "554"
    assert fmt_sig(1.349, 3) == "1.35"
    assert fmt_sig(0.0) == "0"
    assert fmt_sig(math.inf) == "n/a"


# ------------------------------------------------------------------- checks
def test_check_passes_within_k_errors_and_fails_beyond() -> None:
    ok = check_value("b", 1.35, 0.02, 1.3, k=3.0)  # 2.5 errors off
    bad = check_value("b", 1.60, 0.05, 1.3, k=3.0)  # 6 errors off (the silo row)
    assert ok.passed and ok.verdict == "PASS"
    assert not bad.passed and bad.verdict == "FAIL"
    assert "3 standard errors" in bad.criterion and "1.3" in bad.criterion
    assert bad.sentence().endswith("FAIL") and "1.600 +- 0.050" in bad.sentence()
    assert count_failed([ok, bad]) == 1


def test_check_band_widens_the_allowance_and_needs_a_reason() -> None:
    base = check_value("Q", 1.05, 0.01, 1.0)
    assert not base.passed
    banded = check_value("Q", 1.05, 0.01, 1.0, band=0.03, reason="compaction")
    assert banded.passed
    assert banded.allowed == pytest.approx(0.06)
    assert "compaction" in banded.criterion
    with pytest.raises(ValueError, match="reason"):
        check_value("Q", 1.05, 0.01, 1.0, band=0.03)
    with pytest.raises(ValueError, match="positive"):
        check_value("Q", 1.05, 0.01, 1.0, k=0)


def test_check_without_error_or_value() -> None:
    assert check_value("x", 1.0, math.nan, 1.0).passed  # exact, no error needed
    assert not check_value("x", 1.01, math.nan, 1.0).passed
    assert not check_value("x", math.nan, 0.1, 1.0).passed


# ------------------------------------------------------------------- trends
def test_trend_rises_falls_and_none() -> None:
    x = np.arange(5.0)
    e = np.full(5, 0.1)
    assert trend(x, 1.0 + 0.5 * x, e).word == "rises"
    assert trend(x, 1.0 - 0.5 * x, e).word == "falls"
    assert trend(x, np.array([1.0, 1.05, 0.95, 1.0, 1.02]), e).word == \
        "shows no significant trend"
    assert trend([1.0], [2.0], [0.1]).word == "not resolved"


def test_trend_threshold_is_k_standard_errors() -> None:
    x = np.array([0.0, 1.0])
    e = np.array([0.1, 0.1])  # slope error sqrt(2) * 0.1 = 0.141
    assert trend(x, [0.0, 0.27], e, k=2.0).word == "shows no significant trend"
    assert trend(x, [0.0, 0.30], e, k=2.0).word == "rises"
    t = trend(x, [0.0, 0.30], e, k=2.0)
    assert t.slope_err == pytest.approx(math.sqrt(2) * 0.1)
    assert "2 standard errors" in t.criterion


def test_trend_scatter_beyond_the_errors_widens_the_slope_error() -> None:
    x = np.arange(6.0)
    y = 0.1 * x + np.array([1, -1, 1, -1, 1, -1.0])  # scatter 10x the quoted errors
    assert trend(x, y, np.full(6, 0.1)).word == "shows no significant trend"
    assert trend(x, 0.1 * x, np.full(6, 0.01)).word == "rises"


def test_trend_without_errors_uses_the_scatter() -> None:
    x = np.arange(5.0)
    assert trend(x, 2.0 * x + np.array([0.1, -0.1, 0, 0.1, -0.1])).word == "rises"


def test_shape_rise_then_fall() -> None:
    # the local-b bins: 1.44 -> 1.85 -> 0.69
    s = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
    b = np.array([1.44, 1.6, 1.85, 1.3, 0.69])
    e = np.full(5, 0.05)
    word, crit = shape(s, b, e)
    assert word == "rises then falls" and "interior maximum" in crit
    word, _ = shape(s, -b, e)
    assert word == "falls then rises"
    # the same numbers with large errors: nothing resolved
    assert shape(s, b, np.full(5, 1.0))[0] == "shows no significant trend"
    assert shape(s, 1.0 + s, e)[0] == "rises"  # a monotone rise is the trend's word


# -------------------------------------------------------------- comparisons
def test_compare_branches() -> None:
    assert compare(2.0, 0.1, 1.0, 0.1).word == "larger than"
    assert compare(1.0, 0.1, 2.0, 0.1).word == "smaller than"
    assert compare(1.1, 0.1, 1.0, 0.1).word == "agrees within errors with"
    assert compare(1.1, math.nan, 1.0, 0.1).word == "not resolved"
    assert compare(2.0, 0.1, 1.0, 0.1).phrase == "is larger than"
    assert compare(1.1, 0.1, 1.0, 0.1).phrase == "agrees within errors with"
    assert compare(1.1, math.nan, 1.0, 0.1).phrase == "is not resolved against"
    c = compare(1.3, 0.05, 1.0, 0.05, k=2.0)
    assert c.sigma == pytest.approx(0.3 / math.hypot(0.05, 0.05))
    assert "combined standard errors" in c.criterion


# ------------------------------------------------- the spot model's b near the orifice
def test_block_moves_b_expectation_matches_the_relax0_runs() -> None:
    # block moves alone (relax=0) in the paper's silo, 8 runs of 0.1 s + 0.7 s (seeds
    # 101-108): fitted b 1.274 +- 0.007 d at z1 = 9.1 d, 1.308 +- 0.006 d at z2 = 29.1 d.
    # The variance argument of block_b leaves out the cells' averaging and the fit's
    # shape: allowed 3 standard errors + 0.01 d. The former expectation b + r_s^2/(8 z)
    # (1.386 d at z1) missed that a spot diffuses only above the wall buffer.
    from granflow.workflows.study.spot_field import block_b, spot_source

    W = 16.0 / 3.0
    z0, var0 = spot_source(W, 1.3, 2.5)
    assert z0 == pytest.approx(0.9, abs=1e-9)  # the last step clamped to the opening
    assert W**2 / 12 < var0 < W**2 / 4  # uniform, plus the clamped walkers at the edges
    for z, measured, err in ((9.1, 1.274, 0.007), (29.1, 1.308, 0.006)):
        assert abs(block_b(z, 1.3, 2.5, W) - measured) <= 3 * err + 0.01
    assert abs((1.3 + 2.5**2 / (8 * 9.1)) - 1.274) > 0.1
    # deterministic (fixed seed), and b_fit -> b far above the orifice
    assert spot_source(W, 1.3, 2.5) == (z0, var0)
    assert block_b(1e6, 1.3, 2.5, W) == pytest.approx(1.3, abs=1e-6)


def test_spot_b_checks_pass_the_default_model_and_fail_a_wrong_b() -> None:
    from granflow.workflows.study.spot_field import SPOT_RELAX_SHIFT, spot_b_expected

    W = 16.0 / 3.0
    for which, z in (("z1", 9.1), ("z2", 29.1), ("var", math.nan)):
        target, band = spot_b_expected(which, 1.3, 2.5, W, z)
        shift, err = SPOT_RELAX_SHIFT[which]
        assert band == pytest.approx(0.5 * shift + 3 * err) and err > 0
        block = target - 0.5 * shift
        # the block moves' field and the relaxed one after 0.8 s (its calibration) both
        # pass with a study-sized error
        for b in (block, block + shift):
            assert check_value(which, b, 0.02, target, band=band, reason="r").passed
        # b imposed 1.3 d but recovered 1.6 d (the silo row) fails
        assert not check_value(which, 1.60, 0.05, target, band=band, reason="r").passed
