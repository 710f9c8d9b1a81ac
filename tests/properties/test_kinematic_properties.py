"""Property tests: the invariants of PHYSICS.md over random valid scenes.

For random silos (widths 5d..1000d, orifices d..L, off-centre orifices) and
hoppers (angles in (0.5, 90]), diffusion lengths from 0.01 d to 100 L,
heights up to 300 d and tolerances 1e-2..1e-6, the kinematic backend (and the
nonlinear one, when registered) must either return a field in which

* v is finite between the walls and ``v >= -1e-12 Q/W``;
* ``integral v dx = Q`` at every height: psi spans ``[-Q/2, Q/2]`` between
  the walls (walls are streamlines) to round-off, the PDE's recorded flux
  check is round-off (about ``n eps``, n the cells or terms), and the
  trapezoid of v on the output grid agrees to second order;
* psi is monotone in x;

or raise a clear :class:`granflow.ToleranceError` / :class:`granflow.ParameterError`
saying the tolerance cannot be met.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import granflow

D = 1e-3  # grain diameter (m); scenes are drawn in units of d
Q = 1e-3  # m2 s-1 (the models are linear, or homogeneous, in Q)


def _f(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def _log(lo: float, hi: float) -> st.SearchStrategy[float]:
    return _f(math.log(lo), math.log(hi)).map(math.exp)


@st.composite
def kinematic_cases(draw: st.DrawFn, max_height_d: float = 300.0) -> tuple[granflow.Scene, float]:
    """A random valid scene (units: d) and a diffusion length b (m)."""
    L = draw(_log(5.0, 1000.0))
    W = min(L, draw(_log(1.0, L)))
    top = draw(_log(1.0, max_height_d))
    n = draw(st.integers(1, 3))
    heights = sorted({round(top * f, 9)
                      for f in draw(st.lists(_f(0.0, 1.0), min_size=n, max_size=n))}
                     | {top})
    H = top + 1.0
    if draw(st.booleans()):
        limit = 0.5 * (L - W)
        xc = draw(st.just(0.0) | _f(-limit, limit)) if limit > 0 else 0.0
        geometry: granflow.Geometry = granflow.Silo(L * D, W * D, H * D, orifice_center=xc * D)
    else:
        angle = draw(st.just(90.0) | _f(0.5, 90.0).filter(lambda a: a > 0.5))
        geometry = granflow.Hopper(L * D, W * D, angle, H * D)
    b = draw(_log(0.01, 100.0 * L)) * D
    tol = draw(_log(1e-6, 1e-2))
    scene = granflow.Scene(geometry, D, Q, heights=tuple(h * D for h in heights), tol=tol)
    return scene, b


def check_invariants(ds: xr.Dataset, scene: granflow.Scene) -> None:
    """The invariants of PHYSICS.md on a solved field (raises AssertionError)."""
    g = scene.geometry
    x = ds["x"].values
    W = g.orifice
    v_all = ds["v"].values
    psi_all = ds["psi"].values
    xl_all = ds["x_left"].values
    xr_all = ds["x_right"].values
    res = json.loads(ds.attrs.get("granflow_resolution", "{}"))
    # conservation is exact by construction (psi = -+Q/2 on the walls, an interpolant
    # that integrates to the nodal difference): what is left is round-off, a sum of
    # about n terms of size <= Q each rounded to eps (n cells, series terms or points)
    eps = float(np.finfo(float).eps)
    n_terms = np.atleast_1d(res.get("n_terms", [0]))
    n = max(int(res.get("n_cells", 0)), int(np.max(n_terms)) if n_terms.size else 0,
            x.size, 1)
    round_off = 4.0 * n * eps
    flux_check = res.get("flux_rel_error")
    if flux_check is not None:
        assert np.all(np.isfinite(np.atleast_1d(flux_check)))
        assert np.max(np.abs(np.atleast_1d(flux_check))) <= round_off, (flux_check, round_off)
    error = float(ds.attrs["granflow_error_estimate"])
    assert math.isfinite(error) and error <= scene.tol * (1 + 1e-9), (error, scene.tol)
    for i, z in enumerate(ds["z"].values):
        left, right = (float(w[0]) for w in g.walls(np.array([z])))
        assert xl_all[i] == pytest.approx(left, abs=1e-12 * g.width)
        assert xr_all[i] == pytest.approx(right, abs=1e-12 * g.width)
        inside = (x >= left) & (x <= right)
        v, psi = v_all[i, inside], psi_all[i, inside]
        xs = x[inside]
        where = f"row z = {z / D:.4g} d"
        assert np.all(np.isfinite(v)), f"{where}: non-finite v"
        assert np.all(np.isfinite(psi)), f"{where}: non-finite psi"
        far = (x < left - 1e-12 * g.width) | (x > right + 1e-12 * g.width)
        assert np.all(np.isnan(v_all[i, far])), f"{where}: v outside the walls"
        assert v.min() >= -1e-12 * Q / W, f"{where}: v = {v.min()!r} < 0"
        # walls are streamlines: psi spans [-Q/2, Q/2] between them
        assert psi.min() >= -0.5 * Q * (1 + 1e-12) and psi.max() <= 0.5 * Q * (1 + 1e-12), where
        assert np.all(np.diff(psi) >= -1e-12 * Q), f"{where}: psi not monotone"
        on_left = np.isclose(xs, left, rtol=0, atol=1e-12 * g.width)
        on_right = np.isclose(xs, right, rtol=0, atol=1e-12 * g.width)
        assert np.all(psi[on_left] == pytest.approx(-0.5 * Q, abs=1e-12 * Q)), where
        assert np.all(psi[on_right] == pytest.approx(0.5 * Q, abs=1e-12 * Q)), where
        # integral v dx = Q: psi at the walls, with the gaps between wall and first node
        gap_l, gap_r = xs[0] - left, right - xs[-1]
        # (off-grid walls: the flux in the gaps lies between 0 and gap * max v)
        deficit = Q - (psi[-1] - psi[0])
        slack = round_off * Q
        assert -slack <= deficit <= (gap_l + gap_r) * v.max() + slack, (
            f"{where}: psi between the walls carries {Q - deficit!r}, not Q = {Q!r}")
        # and the trapezoid of v on the output grid, only to second order in dx/width
        if z > 0 and xs.size >= 3 and gap_l == 0 and gap_r == 0:
            dx = float(np.max(np.diff(xs)))
            b = float(ds.attrs.get("kinematic_b", ds.attrs.get("nonlinear_b_star", D)))
            smooth = math.sqrt(2.0 * b * z)  # the orifice's edges are smoothed over this length
            trap = float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(xs)))
            # second order once the edges are resolved; first order (the box's jumps) before
            bound = 10 * scene.tol + min(2.0 * (dx / smooth) ** 2, 2.0 * dx / W)
            assert abs(trap - Q) <= bound * Q + 1e-12 * Q, f"{where}: trapezoid {trap!r} vs Q"


def _solve_or_clear_error(scene: granflow.Scene, model: str, **params: Any) -> xr.Dataset | None:
    try:
        return granflow.solve(scene, model, nx=129, **params)
    except (granflow.ToleranceError, granflow.ParameterError) as exc:
        text = str(exc)
        assert "tol" in text or "cannot" in text, text
        assert isinstance(exc, ValueError)
        return None


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kinematic_cases())
def test_kinematic_invariants_or_clear_error(case: tuple[granflow.Scene, float]) -> None:
    scene, b = case
    ds = _solve_or_clear_error(scene, "kinematic", b=b)
    if ds is not None:
        check_invariants(ds, scene)


@pytest.mark.slow
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kinematic_cases(max_height_d=3000.0))
def test_kinematic_invariants_or_clear_error_many(case: tuple[granflow.Scene, float]) -> None:
    scene, b = case
    if scene.top > scene.geometry.height:  # pragma: no cover - heights are inside by construction
        return
    ds = _solve_or_clear_error(scene, "kinematic", b=b)
    if ds is not None:
        check_invariants(ds, scene)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kinematic_cases().filter(lambda c: c[0].geometry.kind == "silo"
                                and c[0].geometry.orifice_center == 0.0))
def test_silo_series_and_pde_agree_within_tol(case: tuple[granflow.Scene, float]) -> None:
    scene, b = case
    scene = scene.replace(tol=max(scene.tol, 1e-4))
    exact = granflow.solve(scene, "kinematic", b=b, method="series", nx=129)
    pde = _solve_or_clear_error(scene, "kinematic", b=b, method="pde")
    if pde is None:
        return
    check_invariants(pde, scene)
    for i in range(exact.sizes["z"]):
        if exact["z"].values[i] == 0:
            continue
        ve, vp = exact["v"].values[i], pde["v"].values[i]
        err = np.nanmax(np.abs(ve - vp)) / np.nanmax(ve)
        assert err <= scene.tol, (i, err, scene.tol)


def _nonlinear() -> None:
    if "nonlinear" not in granflow.models():
        pytest.skip("the nonlinear backend is not registered")


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kinematic_cases(max_height_d=100.0),
       st.sampled_from(["constant", "linear", "quadratic", "rise_fall"]))
def test_nonlinear_invariants_or_clear_error(case: tuple[granflow.Scene, float], phi: str) -> None:
    _nonlinear()
    scene, b = case
    scene = scene.replace(tol=max(scene.tol, 1e-4))
    ds = _solve_or_clear_error(scene, "nonlinear", b_star=b, phi=phi)
    if ds is not None:
        check_invariants(ds, scene)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kinematic_cases(), st.sampled_from(["constant", "linear", "quadratic", "rise_fall"]))
def test_nonlinear_invariants_or_clear_error_many(case: tuple[granflow.Scene, float],
                                                  phi: str) -> None:
    _nonlinear()
    scene, b = case
    ds = _solve_or_clear_error(scene, "nonlinear", b_star=b, phi=phi)
    if ds is not None:
        check_invariants(ds, scene)


def test_hopper_with_huge_b_is_plug_flow_above_the_kink_within_tol() -> None:
    d = 3e-3
    scene = granflow.Scene(granflow.Hopper(67 * d, 6 * d, 45.0, 51 * d), d, 3e-3,
                           heights=(1 * d, 10 * d, 50 * d), tol=1e-4)
    ds = granflow.solve(scene, "kinematic", b=6700 * d, nx=257)
    v = ds["v"].sel(z=50 * d).values
    plug = 3e-3 / (67 * d)
    assert np.nanmax(np.abs(v - plug)) / plug <= scene.tol


def _accuracy_case(case: tuple[granflow.Scene, float]) -> None:
    scene, b = case
    scene = scene.replace(tol=max(scene.tol, 1e-4))
    ds = _solve_or_clear_error(scene, "kinematic", b=b)
    if ds is None:
        return
    g = scene.geometry
    x, zs = ds["x"].values, ds["z"].values
    if g.kind == "hopper":
        # the independent reference (uniform grid, fourth order, scipy BDF), used
        # only where its two finest grids agree far below tol
        from kinematic._independent_hopper import hopper_v

        args = (g.width, g.orifice, g.angle, b, scene.flow_rate, zs, x)
        coarse, fine = hopper_v(*args, N=512), hopper_v(*args, N=1024)
        pos = zs > 0
        own = np.nanmax(np.abs(fine[pos] - coarse[pos]), axis=1) / np.nanmax(fine[pos], axis=1)
        if not np.all(own <= scene.tol / 20):
            return
        vref = fine
        # the reference's own error is about its change from the coarser grid
        slack = np.zeros(zs.size)
        slack[pos] = own
    else:
        try:
            ref = granflow.solve(scene.replace(tol=scene.tol / 10), "kinematic", b=b, nx=129)
        except granflow.ToleranceError:
            return
        vref = ref["v"].values
        slack = np.full(zs.size, 0.2 * scene.tol)  # the reference's tol/10, twice
    for i, z in enumerate(zs):
        if z == 0:
            continue
        v, vr = ds["v"].values[i], vref[i]
        err = np.nanmax(np.abs(v - vr)) / np.nanmax(vr)
        assert err <= scene.tol + slack[i], (f"z = {z / D:.4g} d", err, scene.tol)


_SMALL_HOPPER = (granflow.Scene(granflow.Hopper(math.exp(2) * D, D, 11.0, 2 * D), D, Q,
                                 heights=(0.0, D), tol=math.exp(-5)), math.e * D)


def test_small_flat_hopper_meets_tol() -> None:
    _accuracy_case(_SMALL_HOPPER)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kinematic_cases().filter(lambda c: c[0].geometry.kind == "hopper"))
@example(_SMALL_HOPPER)
def test_hopper_meets_tol_against_the_independent_solver(
        case: tuple[granflow.Scene, float]) -> None:
    _accuracy_case(case)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kinematic_cases().filter(lambda c: c[0].geometry.kind == "silo"))
def test_silo_meets_tol_against_the_exact_series(case: tuple[granflow.Scene, float]) -> None:
    scene, b = case
    ds = _solve_or_clear_error(scene, "kinematic", b=b)
    if ds is None:
        return
    exact = granflow.solve(scene.replace(tol=1e-10), "kinematic", b=b, method="series", nx=129)
    for i, z in enumerate(ds["z"].values):
        if z == 0:
            continue
        v, ve = ds["v"].values[i], exact["v"].values[i]
        if np.nanmax(ve) == 0.0:  # the orifice box falls between the output nodes
            assert np.nanmax(np.abs(v)) == 0.0, f"z = {z / D:.4g} d"
            continue
        assert np.nanmax(np.abs(v - ve)) / np.nanmax(ve) <= scene.tol, f"z = {z / D:.4g} d"
