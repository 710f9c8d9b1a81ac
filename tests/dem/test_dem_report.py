"""The DEM section's claim verdicts, on synthetic numbers (no LAMMPS).

Every branch of every verdict is reached, and the section's verdicts follow
the numbers: the same claim flips when its numbers change (a verdict written
as fixed text would not).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr

from granflow.workflows.study import dem_report as dr
from granflow.workflows.study.dem_report import (
    NOT_RESOLVED,
    NOT_SUPPORTED,
    SUPPORTED,
    claims,
    dem_section,
    fmt,
    steady_heights,
    verdict_agree,
    verdict_below,
    verdict_better,
    verdict_effect,
    verdict_exponent,
)

D = 3e-3


def test_fmt_gives_the_error_two_significant_digits() -> None:
    assert fmt(1.41234, 0.0034) == "1.4123 +- 0.0034"
    assert fmt(554.2, 4.3) == "554.2 +- 4.3"
    assert fmt(12345.0, 340.0) == "12345 +- 340"
    assert fmt(3e-3 * 1.6, 3e-3 * 0.05, 3e-3) == "1.600 +- 0.050"
    assert fmt(math.nan, 1.0) == "n/a"
    assert "no error" in fmt(1.0, 0.0)


def test_verdict_effect_has_three_outcomes() -> None:
    assert verdict_effect(0.05, 0.01, 0.05) == SUPPORTED
    assert verdict_effect(-0.01, 0.005, 0.05) == NOT_SUPPORTED  # excludes half the effect
    assert verdict_effect(0.01, 0.02, 0.05) == NOT_RESOLVED
    assert verdict_effect(math.nan, 0.01, 0.05) == NOT_RESOLVED
    assert verdict_effect(0.05, 0.0, 0.05) == NOT_RESOLVED


def test_verdict_agree_needs_agreement_and_resolution() -> None:
    assert verdict_agree(1.9, 0.05, 2.0, 0.05) == SUPPORTED
    assert verdict_agree(1.2, 0.05, 2.0, 0.05) == NOT_SUPPORTED
    assert verdict_agree(1.9, 0.5, 2.0, 0.5) == NOT_RESOLVED  # 2 sigma = 1.4 > 25 % of 2
    assert verdict_agree(1.9, math.nan, 2.0, 0.05) == NOT_RESOLVED


def test_verdict_below_respects_bounds() -> None:
    assert verdict_below(0.01, 0.01, 0.1) == SUPPORTED
    assert verdict_below(0.5, 0.1, 0.1) == NOT_SUPPORTED
    assert verdict_below(0.09, 0.05, 0.1) == NOT_RESOLVED
    # an upper bound can only support "below", a lower bound only refute it
    assert verdict_below(0.5, 0.1, 0.1, bound="upper") == NOT_RESOLVED
    assert verdict_below(0.01, 0.01, 0.1, bound="upper") == SUPPORTED
    assert verdict_below(0.01, 0.01, 0.1, bound="lower") == NOT_RESOLVED
    assert verdict_below(0.5, 0.1, 0.1, bound="lower") == NOT_SUPPORTED


def test_verdict_exponent() -> None:
    assert verdict_exponent(1.52, 0.08) == SUPPORTED
    assert verdict_exponent(2.0, 0.1) == NOT_SUPPORTED
    assert verdict_exponent(1.6, 0.6) == NOT_RESOLVED
    assert verdict_exponent(1.5, math.nan) == NOT_RESOLVED


def test_verdict_better_uses_the_student_quantile_of_the_blocks() -> None:
    v, m, s, t = verdict_better([0.02, 0.025, 0.018, 0.022])
    assert v == SUPPORTED and m == pytest.approx(0.02125)
    from scipy import stats

    assert t == pytest.approx(stats.t.ppf(0.975, 3))
    assert verdict_better([-0.02, -0.025, -0.018, -0.022])[0] == NOT_SUPPORTED
    assert verdict_better([0.02, -0.02, 0.01, -0.015])[0] == NOT_RESOLVED
    assert verdict_better([0.02, math.nan])[0] == NOT_RESOLVED  # one finite block


def test_steady_heights_passes_a_steady_flux_and_fails_a_deficit() -> None:
    rng = np.random.default_rng(1)
    n, err = 30, 0.02
    flux = 1.0 + rng.normal(0.0, err, n)
    ok = steady_heights(flux, np.full(n, err), 1.0, 0.01, n_blocks=6)
    assert ok["passed"] and ok["rows"] == n
    from scipy import stats

    assert ok["threshold"] == pytest.approx(stats.t.ppf(1 - 0.05 / (2 * n), 5))
    bad = flux.copy()
    bad[4] = 0.7  # one row 13 sigma low
    assert not steady_heights(bad, np.full(n, err), 1.0, 0.01, n_blocks=6)["passed"]
    assert not steady_heights(flux, np.full(n, err), 1.0, 0.01, n_blocks=1)["passed"]


def _bev(n: float, n_err: float) -> xr.Dataset:
    unit = math.sqrt(9.81 * D**3)
    return xr.Dataset({"n": n, "n_stderr": n_err, "C": 0.8 * unit, "C_stderr": 0.05 * unit,
                       "k": 1.0, "k_stderr": 0.0})


def _g(**over):
    """Synthetic DEM numbers in which every claim is supported."""
    rows = np.arange(2.0, 20.0, 3.2) * D
    W = np.array([6.0, 8.0, 10.0, 12.0]) * D
    g = {
        "d": D, "rows": rows, "b": (1.2 + 0.06 * rows / D) * D,
        "b_err": np.full(rows.size, 0.04 * D),
        "b_var": 1.9 * D, "b_var_err": 0.1 * D, "b_near": 1.8 * D, "b_near_err": 0.05 * D,
        "peclet": {"Pe_x": 300.0, "Pe_x_err": 30.0, "w_x": 0.002, "w_x_err": 0.0005,
                   "diffusive_x": 1.0, "bound": ""},
        "angles": np.array([0.0, 60.0]), "Q_angle": np.array([4e-3, 5.3e-3]),
        "Q_angle_err": np.array([1e-4, 1e-4]),
        "beverloo_k1": _bev(1.5, 0.06), "W": W, "flowing": np.ones(4, bool),
        "Q_W": 1e-3 * (W / D - 1) ** 1.5, "Q_W_err": np.full(4, 1e-4),
        "phi_table": object(), "rmse_diff_blocks": np.array([0.011, 0.012, 0.010, 0.013]),
        "v_star": 0.1, "all_rows": rows, "b_const": 2.0 * D, "rmse_const": 0.05,
        "b_star": 1.8 * D, "rmse_nonlinear": 0.038,
        # for the section
        "silo_attrs": {"dem_friction": 0.5, "dem_k_n": 2e5, "dem_dt": 1e-4, "dem_grains": 2900,
                       "dem_fill_height": 66 * D, "dem_packing_fraction": 0.83,
                       "dem_flux_time": np.linspace(0.05, 1.25, 12),
                       "dem_flux_history": np.full(12, 600.0)},
        "settings": {"top": 56.0, "angles": (60.0,), "warmup": 0.3, "duration": 1.0,
                     "hopper_duration": 0.5, "flow_duration": 0.4, "plug": (36.0, 56.0)},
        "L": 40 * D, "W_silo": 8 * D, "series_L": 40 * D, "Q": 4e-3, "Q_err": 1e-4,
        "wall_s": 600.0, "flux_used": "rows",
        "steady": {"silo": (0.01, 0.03, 1, 0), "hopper60": (-0.02, 0.04, 1, 0)},
        "flux_z": np.arange(0.8, 56, 1.6) * D, "n_blocks": 6,
        "flux_near": 0.98, "flux_far": (0.97, 1.01), "plug_ratio": 0.6, "warnings": [],
        "cell_rel_err_z2": 0.03,
    }
    g["flux_mean"] = np.full(g["flux_z"].size, 4e-3)
    g["flux_err"] = np.full(g["flux_z"].size, 1e-4)
    g.update(over)
    return g


NAMES = ["rises", "variance", "diffusion", "angle", "beverloo", "conjecture"]


def _verdicts(g) -> dict[str, str]:
    return dict(zip(NAMES, (c.verdict for c in claims(g)), strict=True))


def test_every_claim_supported_on_numbers_that_support_it() -> None:
    assert _verdicts(_g()) == dict.fromkeys(NAMES, SUPPORTED)


@pytest.mark.parametrize(("name", "over", "expected"), [
    ("rises", {"b": np.full(6, 2.0 * D)}, NOT_SUPPORTED),
    ("rises", {"b_err": np.full(6, 2.0 * D)}, NOT_RESOLVED),
    ("variance", {"b_var": 1.2 * D}, NOT_SUPPORTED),
    ("variance", {"b_var_err": 1.0 * D}, NOT_RESOLVED),
    ("diffusion", {"peclet": {"Pe_x": 2.0, "Pe_x_err": 0.2, "w_x": 0.8, "w_x_err": 0.1,
                              "diffusive_x": 1.0, "bound": ""}}, NOT_SUPPORTED),
    ("diffusion", {"peclet": None, "peclet_error": "too short"}, NOT_RESOLVED),
    ("angle", {"Q_angle": np.array([4e-3, 3.6e-3])}, NOT_SUPPORTED),
    ("angle", {"Q_angle_err": np.array([1e-3, 1e-3])}, NOT_RESOLVED),
    ("beverloo", {"beverloo_k1": _bev(1.9, 0.05)}, NOT_SUPPORTED),
    ("beverloo", {"beverloo_k1": None}, NOT_RESOLVED),
    ("conjecture", {"rmse_diff_blocks": -np.array([0.011, 0.012, 0.010, 0.013])}, NOT_SUPPORTED),
    ("conjecture", {"rmse_diff_blocks": np.array([0.01, -0.012, 0.004, -0.003])}, NOT_RESOLVED),
    ("conjecture", {"phi_table": None, "phi_error": "no cells"}, NOT_RESOLVED),
])
def test_each_claim_follows_its_numbers(name, over, expected) -> None:
    got = _verdicts(_g(**over))
    assert got[name] == expected
    # the other claims keep their verdicts: each reads only its own numbers
    assert all(v == SUPPORTED for k, v in got.items() if k != name)


def test_section_states_the_verdicts_computed_from_the_numbers(tmp_path) -> None:
    res = SimpleNamespace(outdir=tmp_path, dem=_g())
    text = dem_section(res)
    assert "6 supported, 0 not supported, 0 not resolved" in text
    assert (tmp_path / "figures" / "dem_claims.png").stat().st_size > 1000
    assert "at every one of" in text  # the steady flux passed
    # the same section with other numbers says other things: nothing is fixed text
    res.dem = _g(b=np.full(6, 2.0 * D), Q_angle=np.array([4e-3, 3.6e-3]),
                 flux_mean=np.r_[np.full(5, 3e-3), np.full(30, 4e-3)])
    text2 = dem_section(res)
    assert "4 supported, 2 not supported, 0 not resolved" in text2
    assert "differ from Q beyond their noise" in text2
    rows = [ln for ln in text2.splitlines() if ln.startswith("| b(z) rises")]
    assert rows and rows[0].endswith(f"**{NOT_SUPPORTED}** |")


def test_skipped_section_says_why(tmp_path) -> None:
    res = SimpleNamespace(outdir=tmp_path, dem={"skipped": "no lammps"})
    assert dem_section(res) == "Skipped: no lammps.\n"
    assert dr.VERDICTS == (SUPPORTED, NOT_SUPPORTED, NOT_RESOLVED)


def test_row_number_flux_counts_the_grains_crossing_each_height() -> None:
    """Columns of grains falling one spacing per frame: each passes 1 grain per frame."""
    import granflow
    from granflow.analysis import tracks as gt
    from granflow.workflows.study.dem import row_number_flux

    cell, cols, frames, dt = 1.6 * D, 10, 9, 0.01
    s = cell / 4  # four grains of a column in each row
    L = cols * cell
    scene = granflow.Scene(granflow.Silo(L, 4 * D, 40 * D), D, 1e-3,
                           window=(-0.5 * L, 0.5 * L, 0.0, 12 * cell), observables=("tracks",))
    xs = -0.5 * L + (np.arange(cols) + 0.5) * cell
    z0 = (np.arange(4 * 12 + 4 * frames) + 0.3) * s  # above the window; no step on an edge
    x = np.repeat(xs, z0.size)[:, None] * np.ones(frames)
    z = np.tile(z0, cols)[:, None] - s * np.arange(frames)[None, :]  # v = s / dt downward
    x, z = np.where(z > 0, x, np.nan), np.where(z > 0, z, np.nan)  # gone through the floor
    tr = granflow.tracks_dataset(x, z, np.arange(frames) * dt, scene=scene)
    fld = gt.to_field(tr, cell=cell)
    jz = row_number_flux(fld, frames - 1, cell)
    inner = jz[1:-1]  # the window's edge rows lose the steps that cross the edge
    # exact: every column sends one grain across every level per frame interval
    assert inner == pytest.approx(np.full(inner.size, cols / dt), rel=1e-9)


def test_section_checks_the_number_flux_against_the_exit_flux(tmp_path) -> None:
    n = np.arange(0.8, 56, 1.6).size
    g = _g(flux_kind="number", flux_ref=600.0, flux_ref_err=10.0,
           flux_mean=np.full(n, 600.0), flux_err=np.full(n, 12.0), vdx_range=(0.97, 1.14))
    text = dem_section(SimpleNamespace(outdir=tmp_path, dem=g))
    assert "grains crossing each height per second" in text and "at every one of" in text
    assert "1.14 Q" in text  # integral v dx stated beside, for comparison
    assert "all within the warm-up" not in text  # no flux history given: nothing said
    g["steady_after"] = {"silo": 0.1, "hopper60": 0.5}  # warm-up 0.3 s for both
    assert "later than the warm-up in hopper60" in dem_section(
        SimpleNamespace(outdir=tmp_path, dem=g))
    g["steady_after"] = {"silo": 0.1, "hopper60": 0.2}
    assert "all within the warm-up" in dem_section(SimpleNamespace(outdir=tmp_path, dem=g))
    g["flux_mean"] = np.r_[np.full(5, 480.0), np.full(n - 5, 600.0)]  # 8 sigma low
    text2 = dem_section(SimpleNamespace(outdir=tmp_path, dem=g))
    assert "differ from J, the grains leaving through the orifice per second" in text2


def test_steady_after_finds_the_end_of_the_start_up_transient() -> None:
    from granflow.workflows.study.dem import steady_after

    width, warm = 0.05, 0.3
    t = np.arange(0.5 * width, warm + 8 * width, width)  # 6 warm-up bins, then 8 blocks
    rng = np.random.default_rng(4)
    rate = 600.0 + rng.normal(0.0, 10.0, t.size)
    rate[:2] = [150.0, 420.0]  # the orifice opening: 45 and 18 SD below the steady level
    got = steady_after({"dem_flux_time": t, "dem_flux_history": rate}, warm)
    assert got == pytest.approx(2 * width)  # the end of the second bin
    assert steady_after({"dem_flux_time": t, "dem_flux_history": np.full(t.size, 6.0)},
                        warm) == 0.0
    late = rate.copy()
    late[8] = 300.0  # a bin of the recording far off: the warm-up was too short
    assert steady_after({"dem_flux_time": t, "dem_flux_history": late}, warm) > warm
    assert math.isnan(steady_after({}, warm))
