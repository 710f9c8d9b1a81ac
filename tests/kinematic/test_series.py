"""Exact solutions of the Kinematic Model (granflow_kinematic._series).

Every check compares two independent representations (cosine series against
mirror images, against the free erf box or point source, against the PDE by
finite differences) or a property that follows from the physics; none uses
stored outputs of the code.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from granflow_kinematic import _series as S

d = 3e-3
L = 0.2
W = 0.016
b = 1.3 * d
Q = 1e-4


@pytest.mark.parametrize("xc", [0.0, 0.03, (L - W) / 2])
@pytest.mark.parametrize("w", [0.0, W, 0.99 * L - 0.0])
@pytest.mark.parametrize("z", [0.2 * d, 9.1 * d, 29.1 * d, 300 * d])
def test_cosine_equals_images(xc, w, z):
    if abs(xc) > (L - w) / 2:
        pytest.skip("orifice across wall")
    x = np.linspace(-L / 2, L / 2, 301)
    n = 6000 if z < d else 600
    p1, v1, u1 = S.silo_cosine(x, z, Q, b, L, w, xc, n)
    p2, v2, u2 = S.silo_images(x, z, Q, b, L, w, xc, 6)
    assert np.max(np.abs(v1 - v2)) <= 1e-11 * np.max(v2)
    assert np.max(np.abs(p1 - p2)) <= 1e-11 * Q
    assert np.max(np.abs(u1 - u2)) <= 1e-9 * np.max(np.abs(u2)) + 1e-15


def test_centred_matches_physics_md_formula():
    x = np.linspace(-L / 2, L / 2, 201)
    z = 9.1 * d
    m = np.arange(1, 200)
    a = 2 * Q / L * np.sin(np.pi * m * W / L) / (np.pi * m * W / L)
    v_ref = Q / L + (a[:, None] * np.cos(2 * np.pi * np.outer(m, x) / L)
                     * np.exp(-b * (2 * np.pi * m / L) ** 2 * z)[:, None]).sum(0)
    _, v, _ = S.silo_cosine(x, z, Q, b, L, W, 0.0, 400)
    assert np.max(np.abs(v - v_ref)) < 1e-13 * v.max()


@pytest.mark.parametrize("w", [0.0, W])
def test_free_solution_when_walls_far(w):
    big = 1000 * d
    x = np.linspace(-0.1, 0.1, 401)
    z = 29.1 * d
    p1, v1, u1 = S.silo_images(x, z, Q, b, big, w, 0.0, 2)
    p2, v2, u2 = S.erf_box(x, z, Q, b, w, 0.0)
    assert np.max(np.abs(v1 - v2)) < 1e-12 * v2.max()
    assert np.max(np.abs(p1 - p2)) < 1e-12 * Q


def test_point_source_is_limit_of_box():
    x = np.linspace(-0.05, 0.05, 201)
    z = 9.1 * d
    p0, v0, u0 = S.point_source(x, z, Q, b)
    p1, v1, u1 = S.erf_box(x, z, Q, b, 1e-6, 0.0)
    # the box adds W^2/12 to the variance: relative change ~ W^2/(24 b z)
    assert np.max(np.abs(v1 - v0)) < 1e-8 * v0.max()
    assert np.max(np.abs(p1 - p0)) < 1e-8 * Q


@pytest.mark.parametrize("w", [0.0, 0.004, W])
@pytest.mark.parametrize("z", [2 * d, 9.1 * d, 29.1 * d])
def test_variance_free_and_series(w, z):
    x = np.linspace(-0.3, 0.3, 60001)
    _, v, _ = S.erf_box(x, z, Q, b, w, 0.0)
    var = np.trapezoid(x * x * v, x) / np.trapezoid(v, x)
    assert var == pytest.approx(2 * b * z + w * w / 12, rel=1e-6)
    # in a wide silo the exact silo solution has the same variance
    big = 0.6
    xs = np.linspace(-big / 2, big / 2, 60001)
    _, vs, _, _ = S.silo_exact(xs, np.array([z]), Q, b, big, w, 0.0, eps=1e-14)
    var_s = np.trapezoid(xs * xs * vs[0], xs) / np.trapezoid(vs[0], xs)
    assert var_s == pytest.approx(2 * b * z + w * w / 12, rel=1e-6)


@pytest.mark.parametrize("xc", [0.0, 0.04])
def test_series_satisfies_pde_and_walls(xc):
    """psi_z = b psi_xx (u is dpsi/dz), v = psi_x, walls are streamlines."""
    x = np.linspace(-L / 2, L / 2, 2001)
    z, dz = 9.1 * d, 1e-6
    pz = [S.silo_cosine(x, zz, Q, b, L, W, xc, 300) for zz in (z - dz, z, z + dz)]
    psi, v, u = pz[1]
    dpsidz = (pz[2][0] - pz[0][0]) / (2 * dz)
    assert np.max(np.abs(dpsidz - u)) < 1e-5 * np.max(np.abs(u))
    h = x[1] - x[0]
    vfd = (psi[2:] - psi[:-2]) / (2 * h)
    assert np.max(np.abs(vfd - v[1:-1])) < 1e-4 * v.max()
    ufd = b * (v[2:] - v[:-2]) / (2 * h)
    assert np.max(np.abs(ufd - u[1:-1])) < 1e-4 * np.max(np.abs(u))
    assert psi[0] == pytest.approx(-Q / 2, abs=1e-15 * Q)
    assert psi[-1] == pytest.approx(Q / 2, abs=1e-13 * Q)
    assert abs(u[0]) < 1e-12 * np.max(np.abs(u)) and abs(u[-1]) < 1e-12 * np.max(np.abs(u))


def test_series_flux_exact_trapezoid():
    # trapezoid on M+1 uniform points integrates cos(n pi s/L) exactly for n < 2M
    x = np.linspace(-L / 2, L / 2, 401)
    for z in (9.1 * d, 29.1 * d):
        _, v, _ = S.silo_cosine(x, z, Q, b, L, W, 0.03, 300)
        assert abs(np.trapezoid(v, x) - Q) < 1e-12 * Q


@pytest.mark.parametrize("z", [0.5 * d, 9.1 * d, 29.1 * d, 300 * d])
@pytest.mark.parametrize("eps", [1e-3, 1e-6, 1e-10])
def test_cosine_tail_bound_is_a_bound(z, eps):
    x = np.linspace(-L / 2, L / 2, 801)
    N, tail = S.cosine_terms(eps, z, L, Q, b, W)
    assert tail <= eps * Q / L
    _, vN, _ = S.silo_cosine(x, z, Q, b, L, W, 0.0, N)
    _, vr, _ = S.silo_images(x, z, Q, b, L, W, 0.0, 6)
    assert np.max(np.abs(vN - vr)) <= tail + 1e-15 * vr.max()
    if N > 1:  # and the count is not absurdly large: N-1 terms would break the bound
        assert S.cosine_tail(N - 1, z, L, Q, b, W) > eps * Q / L


@pytest.mark.parametrize("z", [1e-7, 1e-4, 9.1 * d])
def test_image_count_bound(z):
    x = np.linspace(-L / 2, L / 2, 401)
    eps = 1e-10
    M = S.image_count(eps, z, L, Q, b)
    _, vM, _ = S.silo_images(x, z, Q, b, L, W, 0.02, M)
    _, vr, _ = S.silo_images(x, z, Q, b, L, W, 0.02, M + 4)
    assert np.max(np.abs(vM - vr)) <= eps * Q / L


@pytest.mark.parametrize("xc", [0.0, -0.05])
@pytest.mark.parametrize("w", [0.0, W])
def test_fast_path_matches_numpy(xc, w):
    x = np.linspace(-L / 2, L / 2, 257)
    z = np.array([0.0, 1e-6, 0.5 * d, 9.1 * d, 1000 * d])
    a = S.silo_exact(x, z, Q, b, L, w, xc, eps=1e-13, fast=True)
    c = S.silo_exact(x, z, Q, b, L, w, xc, eps=1e-13, fast=False)
    for f1, f2 in zip(a[:3], c[:3]):
        assert np.allclose(f1, f2, rtol=1e-10, atol=1e-14 * np.nanmax(np.abs(f2)))
    assert [r.form for r in a[3]][0] == "initial"
    # the compiled per-row choice (form, term count, bound) is the Python one's
    assert [(r.form, r.terms) for r in a[3]] == [(r.form, r.terms) for r in c[3]]
    assert {r.form for r in a[3]} >= {"cosine", "images"}
    np.testing.assert_allclose([r.bound for r in a[3]], [r.bound for r in c[3]], rtol=1e-12)


def test_initial_data_and_small_z_limit():
    x = np.linspace(-L / 2, L / 2, 1001)
    psi0, v0, u0 = S.initial_data(x, Q, W, 0.01)
    assert np.all(np.diff(psi0) >= 0) and psi0[0] == -Q / 2 and psi0[-1] == Q / 2
    assert np.trapezoid(v0, x) == pytest.approx(Q, rel=1e-2)
    psi, v, u, _ = S.silo_exact(x, np.array([1e-9]), Q, b, L, W, 0.01, eps=1e-13)
    assert np.max(np.abs(psi[0] - psi0)) < 1e-3 * Q
    # point orifice: the step
    psi0, v0, _ = S.initial_data(x, Q, 0.0, 0.0)
    assert np.all(v0 == 0) and psi0[-1] == Q / 2 and psi0[0] == -Q / 2


def test_free_wall_effect_bounds_image_correction():
    for z in (9.1 * d, 29.1 * d, 100 * d):
        dv, dm = S.free_wall_effect(z, L, Q, b, W, 0.02)
        x = np.linspace(-L / 2, L / 2, 801)
        _, vf, _ = S.erf_box(x, z, Q, b, W, 0.02)
        _, vs, _ = S.silo_images(x, z, Q, b, L, W, 0.02, 4)
        assert np.max(np.abs(vs - vf)) <= dv * vf.max() * (1 + 1e-9)
        assert dm >= 0 and math.isfinite(dm)


try:
    from hypothesis import example, given, settings
    from hypothesis import strategies as st
except ImportError:  # pragma: no cover
    given = None

if given is not None:

    @settings(max_examples=40, deadline=None)
    @given(
        Ld=st.floats(5.0, 1000.0),
        wf=st.floats(0.0, 1.0),
        cf=st.floats(-1.0, 1.0),
        zd=st.floats(1e-3, 1e3),
        bd=st.floats(1e-2, 10.0),
    )
    @example(Ld=167.0, wf=5e-324, cf=0.0, zd=1.0, bd=7.0)  # a subnormal orifice width
    def test_property_exact_silo(Ld, wf, cf, zd, bd):
        """Random silos: the chosen exact form has v >= 0 (to 1e-12 Q/W scale),
        monotone psi with exact wall values, and agrees with the other form."""
        L_, bb, z = Ld * d, bd * d, zd * d
        w = wf * L_
        xc = cf * 0.5 * (L_ - w)
        x = np.linspace(-L_ / 2, L_ / 2, 129)
        psi, v, u, rows = S.silo_exact(x, np.array([z]), Q, bb, L_, w, xc, eps=1e-13)
        scale = Q / max(w, L_ / 1000)
        assert np.all(np.isfinite(v)) and v.min() >= -1e-12 * scale
        assert np.min(np.diff(psi[0])) >= -1e-12 * Q
        assert psi[0, 0] == pytest.approx(-Q / 2, abs=1e-12 * Q)
        assert psi[0, -1] == pytest.approx(Q / 2, abs=1e-12 * Q)
        a = bb * (math.pi / L_) ** 2 * z
        if rows[0].form == "cosine" and a > 1e-4:
            _, v2, _ = S.silo_images(x, z, Q, bb, L_, w, xc, S.image_count(1e-13, z, L_, Q, bb))
        elif rows[0].form == "images" and a > 1e-3:
            _, v2, _ = S.silo_cosine(x, z, Q, bb, L_, w, xc, S.cosine_terms(1e-13, z, L_, Q,
                                                                            bb, w)[0])
        else:
            return
        assert np.max(np.abs(v[0] - v2)) <= 1e-10 * max(v2.max(), Q / L_)
