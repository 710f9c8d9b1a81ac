"""Entry point granflow_kinematic.solver: method choice, accuracy control,
invariants on the hard cases, input validation, the a-priori estimate.

References are the exact silo solution (series) and, for hoppers, an
independently written solver (``_independent_hopper``: uniform grid, fourth-order
differences, scipy's BDF), far more accurate than any tolerance tested here.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from _independent_hopper import hopper_v

from granflow_kinematic import _pde as P
from granflow_kinematic import _series as S
from granflow_kinematic import solver
from granflow_kinematic.solver import (
    KinematicError,
    KinematicSolution,
    KinematicToleranceError,
    estimate_kinematic,
    solve_kinematic,
)

d = 3e-3
L = 0.2
b = 1.3 * d
Q = 1e-4
ZP = np.array([9.1 * d, 29.1 * d])  # the paper's heights
XP = np.linspace(-L / 2, L / 2, 201)


def rel_rows(a, r):
    return float(np.max(np.nanmax(np.abs(a - r), axis=1) / np.nanmax(np.abs(r), axis=1)))


_HREF: dict = {}


def hopper_ref(angle, z, x, W=0.018, L_=L):
    """v from the independent reference solver (tests/kinematic/_independent_hopper.py:
    uniform grid, fourth-order differences, scipy BDF; no code shared with the backend).
    Its own error, measured against N = 2048 and rtol = 1e-12: 1e-12 .. 2e-9 (30, 45,
    60, 0.5, 10, 89.9 deg), far below the tolerances tested here (>= 1e-6)."""
    key = (angle, tuple(z), tuple(x), W, L_)
    if key not in _HREF:
        _HREF[key] = hopper_v(L_, W, angle, b, Q, np.asarray(z), np.asarray(x), N=1024)
    return _HREF[key]


def test_independent_reference_converges_at_fourth_order():
    """The reference solver itself: fourth-order convergence in its grid, flux Q."""
    z = np.array([9.1 * d])
    x = np.linspace(-L / 2, L / 2, 2001)
    v = [hopper_v(L, 0.018, 45.0, b, Q, z, x, N=n, rtol=1e-12) for n in (64, 128, 256)]
    d1, d2 = rel_rows(v[0], v[2]), rel_rows(v[1], v[2])
    assert math.log2(d1 / d2 - 1.0) >= 3.5, (d1, d2)  # (e64 - e256)/(e128 - e256) = 17
    inside = np.isfinite(v[2][0])
    flux = np.trapezoid(v[2][0, inside], x[inside])
    assert flux == pytest.approx(Q, rel=1e-5)  # trapezoid on 2001 points across the edge


# ------------------------------------------------------------ method choice
def test_paper_silo_auto_is_series_and_exact():
    s = solve_kinematic(L=L, W=0.016, Q=Q, b=b, z=ZP, x=XP, tol=1e-6)
    assert isinstance(s, KinematicSolution)
    assert s.method == "series" and s.reason
    ref = S.silo_images(XP, ZP[0], Q, b, L, 0.016, 0.0, 6)[1]
    assert np.max(np.abs(s.v[0] - ref)) <= 1e-6 * ref.max()
    assert s.error_estimate <= 1e-6
    assert s.v.shape == (2, XP.size) and s.x_left.shape == (2,)


def test_wide_silo_auto_is_erf():
    s = solve_kinematic(L=1000 * d, W=5 * d, Q=Q, b=b, z=ZP, x=np.linspace(-1.5, 1.5, 301))
    assert s.method == "erf"
    ref = S.erf_box(s.x, ZP[1], Q, b, 5 * d)[1]
    assert np.max(np.abs(s.v[1] - ref)) < 1e-12 * ref.max()


def test_hopper_auto_is_pde_and_channel_is_plug():
    s = solve_kinematic(L=L, W=0.018, angle=45, Q=Q, b=b, z=ZP, x=XP)
    assert s.method == "pde" and "hopper" in s.reason
    c = solve_kinematic(L=L, W=0.018, angle=90, Q=Q, b=b, z=ZP, x=XP)
    inside = np.abs(XP) <= 0.009
    assert np.allclose(c.v[:, inside], Q / 0.018) and np.all(np.isnan(c.v[:, ~inside]))
    assert np.allclose(c.x_right, 0.009)


def test_forced_methods():
    s = solve_kinematic(L=L, W=0.016, Q=Q, b=b, z=ZP, x=XP, method="pde", tol=1e-3)
    assert s.method == "pde" and s.resolution["n_cells"] > 0 and s.resolution["n_steps"] > 0
    with pytest.raises(KinematicToleranceError):
        solve_kinematic(L=L, W=0.016, Q=Q, b=b, z=ZP, x=XP, method="erf")
    with pytest.raises(KinematicError, match="method"):
        solve_kinematic(L=L, W=0.018, angle=30, Q=Q, b=b, z=ZP, x=XP, method="series")


def test_z0_rows_exact_initial_data():
    z = np.array([0.0, 9.1 * d])
    s = solve_kinematic(L=L, W=0.016, xc=0.02, Q=Q, b=b, z=z, x=XP)
    psi0, v0, _ = S.initial_data(XP, Q, 0.016, 0.02)
    assert np.array_equal(s.psi[0], psi0) and np.array_equal(s.v[0], v0)
    h = solve_kinematic(L=L, W=0.018, angle=30, Q=Q, b=b, z=z, x=XP)
    inside = np.abs(XP) <= 0.009
    assert np.allclose(h.v[0, inside], Q / 0.018, rtol=1e-12)
    assert np.all(np.isnan(h.v[0, ~inside]))


# ------------------------------------------------------------ accuracy control
@pytest.mark.parametrize("tol", [1e-2, 1e-3, 1e-4, 1e-5, 1e-6])
@pytest.mark.parametrize("xc", [0.0, 0.03])
def test_silo_pde_meets_tol_against_series(tol, xc):
    s = solve_kinematic(L=L, W=0.016, xc=xc, Q=Q, b=b, z=ZP, x=XP, tol=tol, method="pde")
    ref = S.silo_exact(XP, ZP, Q, b, L, 0.016, xc, eps=1e-15)[1]
    err = rel_rows(s.v, ref)
    assert err <= tol
    assert 0.1 <= s.error_estimate / err <= 10.0, (err, s.error_estimate)


@pytest.mark.parametrize("tol", [1e-2, 1e-3, 1e-4, 1e-5, 1e-6])
@pytest.mark.parametrize("angle", [30, 45, 60])
def test_hopper_meets_tol_against_finer_run(tol, angle):
    s = solve_kinematic(L=L, W=0.018, angle=angle, Q=Q, b=b, z=ZP, x=XP, tol=tol)
    ref = hopper_ref(angle, ZP, XP)
    err = rel_rows(s.v, ref)
    assert err <= tol
    assert 0.1 <= s.error_estimate / err <= 10.0, (err, s.error_estimate)


@pytest.mark.parametrize("angle", [0.5, 5.0, 89.9])
def test_extreme_hopper_angles_meet_tol(angle):
    """Very flat funnel (strong advection in mapped coordinates) and nearly
    vertical channel, requested heights straddling the kink when it is low."""
    zt = 0.5 * (L - 0.018) * math.tan(math.radians(angle))
    z = np.array(sorted({9.1 * d, 29.1 * d} | ({zt} if zt < 0.1 else set())))
    s = solve_kinematic(L=L, W=0.018, angle=angle, Q=Q, b=b, z=z, x=XP, tol=1e-4)
    ref = hopper_ref(angle, z, XP)
    err = rel_rows(s.v, ref)
    assert err <= 1e-4 and 0.1 <= s.error_estimate / err <= 10


def test_kink_straddled_hopper_meets_tol():
    angle = 45
    zt = 0.5 * (L - 0.018) * math.tan(math.radians(angle))
    z = np.array([0.9 * zt, zt, 1.1 * zt])
    s = solve_kinematic(L=L, W=0.018, angle=angle, Q=Q, b=b, z=z, x=XP, tol=1e-4)
    ref = hopper_ref(angle, z, XP)
    err = rel_rows(s.v, ref)
    assert err <= 1e-4 and 0.1 <= s.error_estimate / err <= 10
    assert s.resolution["z_t"] == pytest.approx(zt)


@pytest.mark.parametrize("tol", [1e-3, 1e-5])
def test_narrow_hopper_above_the_kink_meets_tol(tol):
    """A 5d hopper whose heights lie far above its kink (z_t = 1.75d): plug
    flow v = Q/L at 50d (the slowest transient has decayed by exp(-26)), the
    independent reference at 0.5d and 5d.  Before the kink got its own Rannacher start,
    Crank-Nicolson's large steps left the wall corner's high-frequency error
    undamped: first-order convergence, and tol 1e-4 was out of reach."""
    Ln, Wn = 5 * d, 1.5 * d
    z = np.array([0.5 * d, 5 * d, 50 * d])
    x = np.linspace(-Ln / 2, Ln / 2, 129)
    s = solve_kinematic(L=Ln, W=Wn, angle=45, Q=Q, b=b, z=z, x=x, tol=tol)
    ref = np.vstack([hopper_ref(45.0, z[:2], x, W=Wn, L_=Ln), np.full((1, x.size), Q / Ln)])
    err = rel_rows(s.v, ref)
    assert err <= tol
    assert 0.1 <= s.error_estimate / err <= 10.0, (err, s.error_estimate)
    assert rel_rows(s.v[2:], ref[2:]) <= tol


def test_second_order_above_the_kink():
    Ln, Wn = 5 * d, 1.5 * d
    g = P.Geometry(1, Ln, Wn, 0.0, b, Q, 1.0, 0.5 * (Ln - Wn))
    x = np.linspace(-Ln / 2, Ln / 2, 129)
    errs = [rel_rows(P.solve_level(g, np.array([50 * d]), x, s).v, np.full((1, x.size), Q / Ln))
            for s in (4, 8, 16)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders >= 1.7), (errs, orders)


def test_tolerance_error_when_cap_too_small():
    with pytest.raises(KinematicToleranceError, match="max_nx") as e:
        solve_kinematic(L=L, W=0.016, Q=Q, b=b, z=ZP, x=XP, tol=1e-6, method="pde", max_nx=64)
    assert "reached" in str(e.value) or "estimated" in str(e.value)


@pytest.mark.parametrize("tol", [1e-3, 1e-5])
def test_flat_hopper_resolution_follows_tol(tol):
    """A 10 deg hopper with a row at z = 3 d: the monotonicity test was absolute
    (nodal psi dips >= -1e-12 Q), so dips of 1e-7 .. 5e-12 Q refused every coarse
    level and every tol from 1e-3 to 1e-6 ran to 2048 cells.  The dips now count
    relative to tol (their effect on v at most 0.1 tol): the resolution follows tol
    and the error against the independent reference stays within it."""
    z = np.array([3 * d])
    s = solve_kinematic(L=L, W=0.018, angle=10, Q=Q, b=b, z=z, x=XP, tol=tol)
    err = rel_rows(s.v, hopper_ref(10, z, XP))
    assert err <= tol
    assert 0.1 <= s.error_estimate / err <= 10.0, (err, s.error_estimate)
    cells = {1e-3: 256, 1e-5: 1024}[tol]  # measured: 128 and 1024 cells
    assert s.resolution["n_cells"] <= cells, s.resolution["levels"]


def test_unmet_tol_quotes_only_a_trusted_estimate():
    """Silo, method 'pde', z = 1e-4 d, tol = 1e-3: the levels never became asymptotic
    before the cap, and the error said "cannot be met ... reached 1.11e-05" (an
    extrapolated estimate the control itself did not trust, below tol).  The message
    now says that no estimate could be trusted and gives the last level difference."""
    import granflow

    scene = granflow.scenes.choi2005("silo", tol=1e-3)
    scene = scene.replace(heights=(1e-4 * scene.grain_diameter,))
    with pytest.raises(KinematicToleranceError) as e:
        granflow.solve(scene, "kinematic", method="pde")
    msg = str(e.value)
    assert "cannot be met" in msg and "no error estimate could be trusted" in msg, msg
    assert "reached" not in msg


# ------------------------------------------------------------ invariants
def wall_x(kw, z, n=241):
    """Output abscissae including the walls the solver reports at every height."""
    x = np.linspace(-kw["L"] / 2, kw["L"] / 2, n)
    s = solve_kinematic(Q=Q, z=z, x=x, tol=1e-2, **kw)
    return np.unique(np.concatenate([x, s.x_left, s.x_right]))


HARD = [
    # name, kwargs (without x, Q), heights
    ("point", dict(L=L, W=0.0, b=b), [0, 1e-6, 9.1 * d, 29.1 * d, 300 * d]),
    ("W=0.99L", dict(L=L, W=0.99 * L, b=b), [0, 1e-6, 9.1 * d, 300 * d]),
    ("W=1e-16L", dict(L=L, W=1e-16 * L, b=b, xc=0.03), [0, 1e-6, 9.1 * d, 29.1 * d]),
    ("b=1e-3d", dict(L=L, W=0.016, b=1e-3 * d), [0, 9.1 * d, 300 * d]),
    ("b=100L", dict(L=L, W=0.016, b=100 * L), [0, 1e-9, 9.1 * d]),
    ("tall", dict(L=L, W=0.016, b=b), [9.1 * d, 300 * d, 1000 * d]),
    ("off-centre", dict(L=L, W=0.016, b=b, xc=0.05), [0, 9.1 * d, 29.1 * d]),
    ("at wall", dict(L=L, W=0.016, b=b, xc=(L - 0.016) / 2), [0, 9.1 * d, 29.1 * d]),
    ("L=5d", dict(L=5 * d, W=2 * d, b=b), [0, 9.1 * d, 300 * d]),
    ("L=1000d", dict(L=1000 * d, W=5 * d, b=b), [0, 9.1 * d, 300 * d]),
]
HARD_PDE = [h for h in HARD if h[0] not in ("b=1e-3d",)]
HOPPERS = [0.5, 30, 45, 60, 89.9, 90]


def check_invariants(s, W, L_, tol=1e-3):
    ok = np.isfinite(s.v)
    assert np.array_equal(ok, np.isfinite(s.psi)) and np.array_equal(ok, np.isfinite(s.u))
    inside = (s.x[None, :] >= s.x_left[:, None]) & (s.x[None, :] <= s.x_right[:, None])
    assert np.array_equal(ok, inside)
    scale = Q / max(W, L_ / 1000)
    assert np.nanmin(s.v) >= -1e-12 * scale
    assert np.nanmin(np.diff(s.psi, axis=1)) >= -1e-12 * Q  # roundoff of psi ~ Q/2
    for i in range(s.z.size):
        on_l = s.x == s.x_left[i]
        on_r = s.x == s.x_right[i]
        assert on_l.any() and on_r.any()
        assert np.all(s.psi[i, on_l] == -Q / 2) and np.all(s.psi[i, on_r] == Q / 2)
    if s.method == "pde":
        assert s.resolution["flux_rel_error"] < 1e-10
    assert s.error_estimate <= tol


@pytest.mark.parametrize("name,kw,z", HARD, ids=[h[0] for h in HARD])
def test_hard_silo_auto(name, kw, z):
    z = np.array(z)
    x = wall_x(kw, z)
    s = solve_kinematic(Q=Q, z=z, x=x, tol=1e-3, **kw)
    check_invariants(s, kw["W"], kw["L"])
    ref = S.silo_exact(x, z, Q, kw["b"], kw["L"], kw["W"], kw.get("xc", 0.0), eps=1e-14,
                       fast=False)[1]
    pos = z > 0
    assert rel_rows(s.v[pos], ref[pos]) <= 1e-3


@pytest.mark.parametrize("name,kw,z", HARD_PDE, ids=[h[0] for h in HARD_PDE])
def test_hard_silo_pde(name, kw, z):
    z = np.array([zz for zz in z if zz == 0 or zz >= 1e-3])
    x = wall_x(kw, z)
    s = solve_kinematic(Q=Q, z=z, x=x, tol=1e-3, method="pde", **kw)
    check_invariants(s, kw["W"], kw["L"])
    ref = S.silo_exact(x, z, Q, kw["b"], kw["L"], kw["W"], kw.get("xc", 0.0), eps=1e-14)[1]
    pos = z > 0
    assert rel_rows(s.v[pos], ref[pos]) <= 1e-3


def test_hard_silo_pde_tiny_b_is_clear_error():
    with pytest.raises(KinematicToleranceError, match="tol"):
        solve_kinematic(L=L, W=0.016, Q=Q, b=1e-3 * d, z=np.array([9.1 * d]), x=XP,
                        tol=1e-3, method="pde", max_nx=256)


@pytest.mark.parametrize("angle", HOPPERS)
@pytest.mark.parametrize("case", ["paper", "kink", "tall", "b big", "W=0.99L"])
def test_hard_hoppers(angle, case):
    W, bb = 0.018, b
    zt = 0.5 * (L - W) * math.tan(math.radians(min(angle, 89.999)))
    if case == "paper":
        z = np.array([0.0, 9.1 * d, 29.1 * d])
    elif case == "kink":
        z = np.unique([zz for zz in (0.999 * zt, zt, 1.001 * zt, 9.1 * d) if zz < 1000 * d])
    elif case == "tall":
        z = np.array([9.1 * d, 1000 * d])
    elif case == "b big":
        z, bb = np.array([9.1 * d, 29.1 * d]), 100 * L
    else:
        z, W = np.array([9.1 * d, 29.1 * d]), 0.99 * L
    kw = dict(L=L, W=W, angle=angle, b=bb)
    x = wall_x(kw, z)
    s = solve_kinematic(Q=Q, z=z, x=x, tol=1e-3, **kw)
    check_invariants(s, W, L)


@pytest.mark.parametrize("angle, meets", [(0.5, False), (30, True), (60, False)])
def test_hard_hopper_tiny_b(angle, meets):
    """b = 1e-3 d (layers of 0.2 d at the paper's heights): the outcome is pinned
    (measured): 30 deg meets tol 1e-3 with 8192 cells; at 0.5 and 60 deg the observed
    convergence predicts far more cells than the cap, a clear ToleranceError."""
    z = np.array([9.1 * d, 29.1 * d])
    kw = dict(L=L, W=0.018, angle=angle, b=1e-3 * d)
    x = np.linspace(-L / 2, L / 2, 241)
    if not meets:
        with pytest.raises(KinematicToleranceError, match="cannot be met.*would be needed"):
            solve_kinematic(Q=Q, z=z, x=x, tol=1e-3, **kw)
        return
    th = math.radians(angle)
    Lz = np.minimum(L, 0.018 + 2.0 * z * (math.cos(th) / math.sin(th)))  # as the solver
    x = np.unique(np.concatenate([x, -0.5 * Lz, 0.5 * Lz]))
    s = solve_kinematic(Q=Q, z=z, x=x, tol=1e-3, **kw)
    check_invariants(s, 0.018, L)


def test_variance_grows_like_2bz_where_walls_far():
    x = np.linspace(-1.5, 1.5, 30001)
    z = np.array([2 * d, 9.1 * d, 29.1 * d])
    for Ls in (1000 * d, 0.6):  # erf and series
        s = solve_kinematic(L=Ls, W=0.016, Q=Q, b=b, z=z, x=x[np.abs(x) <= Ls / 2], tol=1e-8)
        xx = s.x
        for i, zi in enumerate(z):
            var = np.trapezoid(xx * xx * s.v[i], xx) / np.trapezoid(s.v[i], xx)
            assert var == pytest.approx(2 * b * zi + 0.016 ** 2 / 12, rel=1e-5)


def test_symmetry_of_centred_solution():
    s = solve_kinematic(L=L, W=0.018, angle=30, Q=Q, b=b, z=ZP, x=XP, tol=1e-4)
    assert np.allclose(s.psi, -s.psi[:, ::-1], atol=1e-14 * Q, equal_nan=True)
    assert np.allclose(s.v, s.v[:, ::-1], rtol=1e-10, equal_nan=True)
    assert np.allclose(s.u, -s.u[:, ::-1], atol=1e-12 * np.nanmax(np.abs(s.u)), equal_nan=True)


# ------------------------------------------------------------ validation
BAD = [
    (dict(b=0.0), "b"),
    (dict(b=-1.0), "b"),
    (dict(b=float("nan")), "b"),
    (dict(b=float("inf")), "b"),
    (dict(tol=0.0), "tol"),
    (dict(tol=2.0), "tol"),
    (dict(tol=float("nan")), "tol"),
    (dict(method="fast"), "method"),
    (dict(xc=0.1), "xc"),
    (dict(W=0.3), "W"),
    (dict(W=-0.01), "W"),
    (dict(L=0.0), "L"),
    (dict(Q=0.0), "Q"),
    (dict(angle=95.0), "angle"),
    (dict(angle=-5.0), "angle"),
    (dict(angle=30.0, xc=0.01), "xc"),
    (dict(angle=30.0, W=0.0), "W"),
    (dict(z=np.array([-1.0, 0.1])), "z"),
    (dict(z=np.array([0.2, 0.1])), "z"),
    (dict(x=np.array([0.05, -0.05])), "x"),
    (dict(x=np.array([0.0, np.nan])), "x"),
    (dict(max_nx=3), "max_nx"),
]


@pytest.mark.parametrize("bad,name", BAD)
def test_validation_messages(bad, name):
    kw = dict(L=L, W=0.016, Q=Q, b=b, z=ZP, x=XP, tol=1e-3)
    kw.update(bad)
    with pytest.raises(KinematicError) as e:
        solve_kinematic(**kw)
    assert isinstance(e.value, ValueError)
    assert name in str(e.value)


# ------------------------------------------------------------ a-priori estimate
@pytest.mark.parametrize("angle,W,tol", [(0, 0.016, 1e-6), (30, 0.018, 1e-5), (60, 0.018, 1e-3),
                                         (45, 0.018, 1e-4)])
def test_estimate_predicts_method_cost_error(angle, W, tol):
    kw = dict(L=L, W=W, angle=angle, Q=Q, b=b, z=ZP, x=XP, tol=tol)
    s = solve_kinematic(**kw)
    # The predicted cost against measured wall time depends on the CPU and its
    # load: benchmarks/planner.py checks it. Here: the method, a finite
    # positive cost, and an error not below the true one.
    solver._COST.clear()
    meth, secs, err = estimate_kinematic(**kw)
    assert math.isfinite(secs) and secs > 0.0
    assert meth == s.method
    if angle == 0:
        true = rel_rows(s.v, S.silo_exact(XP, ZP, Q, b, L, W, 0.0, eps=1e-15)[1])
    else:
        true = rel_rows(s.v, hopper_ref(angle, ZP, XP))
    assert err >= true


def test_import_is_light():
    """Importing the solver must not import numba (nor scipy)."""
    import os
    import subprocess
    import sys

    import granflow_kinematic.solver as mod

    plugins = os.path.dirname(os.path.dirname(os.path.abspath(mod.__file__)))
    code = (f"import sys; sys.path.insert(0, {plugins!r}); import granflow_kinematic.solver, "
            "granflow_kinematic._pde, granflow_kinematic._series; "
            "print('numba' in sys.modules, 'scipy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["False", "False"]


try:
    from hypothesis import given, settings
    from hypothesis import strategies as st
except ImportError:  # pragma: no cover
    given = None

if given is not None:

    @settings(max_examples=25, deadline=None)
    @given(
        Ld=st.floats(5.0, 300.0),
        wf=st.floats(0.02, 1.0),
        angle=st.sampled_from([0.0, 0.0, 1.0, 20.0, 45.0, 70.0, 89.0, 90.0]),
        cf=st.floats(-1.0, 1.0),
        zd=st.lists(st.floats(0.0, 400.0), min_size=1, max_size=4),
        bd=st.floats(0.1, 10.0),
        method=st.sampled_from(["auto", "pde"]),
    )
    def test_property_solver_invariants(Ld, wf, angle, cf, zd, bd, method):
        """Random scenes: finite, v >= 0, monotone psi, exact wall values,
        Q conserved (PDE flux check), estimate below tol -- or a clear error."""
        L_, bb = Ld * d, bd * d
        W = wf * L_
        xc = 0.0 if angle else cf * 0.5 * (L_ - W)
        z = np.unique(np.array(zd) * d)
        kw = dict(L=L_, W=W, xc=xc, angle=angle, b=bb, method=method)
        try:
            x = wall_x(kw, z)
            s = solve_kinematic(Q=Q, z=z, x=x, tol=1e-2, **kw)
        except KinematicToleranceError as e:
            assert "tol" in str(e)
            return
        check_invariants(s, W, L_, tol=1e-2)
