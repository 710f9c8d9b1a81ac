"""granflow.numerics.walls: one wall geometry, numpy and numba, against an independent one.

The independent geometry is the walls as line segments (as the DEM's check
draws them): the side walls, and the bottom plate or the funnel walls
starting at the orifice edges. A centre is legal when it lies on the
container's side of them and its distance to every segment is at least its
radius. Tolerances: 1e-12 d (round-off of a few operations on lengths of
order 10-100 d).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import granflow
from granflow.numerics import walls
from granflow.numerics.packing import Container

D = 1.0
TOL = 1e-12 * 100 * D  # lengths up to ~100 d, a few operations each


def _geo(kind: str, angle: float = 45.0, W: float = 6 * D, xc: float = 0.0) -> np.ndarray:
    if kind == "silo":
        g = granflow.Silo(30 * D, W, 60 * D, orifice_center=xc)
    else:
        g = granflow.Hopper(30 * D, W, angle, 60 * D)
    return Container.from_scene(granflow.Scene(g, D, 1.0, observables=("tracks",))).array


CASES = {
    "silo": _geo("silo"),
    "silo-offcentre": _geo("silo", W=4 * D, xc=5 * D),
    "silo-narrow": _geo("silo", W=1.0 * D),
    "hopper-30": _geo("hopper", 30.0),
    "hopper-45": _geo("hopper", 45.0),
    "hopper-60": _geo("hopper", 60.0),
    "hopper-10": _geo("hopper", 10.0),
    "hopper-90": _geo("hopper", 90.0),
    "hopper-narrow": _geo("hopper", 45.0, W=1.0 * D),
}


def _segments(geo: np.ndarray) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    L2, W2, xc, _cot, s, c, hop = (float(v) for v in geo)
    far = 1e4 * D
    segs = [((-L2, -far), (-L2, far)), ((L2, -far), (L2, far))]
    if hop:
        if c == 0.0:  # a vertical channel
            for sg in (-1.0, 1.0):
                segs.append(((sg * W2, 0.0), (sg * W2, far)))
        else:
            z_t = (L2 - W2) * s / c
            for sg in (-1.0, 1.0):
                segs.append(((sg * W2, 0.0), (sg * L2, z_t)))
    else:
        segs.append(((xc + W2, 0.0), (L2, 0.0)))
        segs.append(((xc - W2, 0.0), (-L2, 0.0)))
    return segs


def _seg_dist(x, z, a, b):
    ex, ez = b[0] - a[0], b[1] - a[1]
    t = np.clip(((x - a[0]) * ex + (z - a[1]) * ez) / (ex * ex + ez * ez), 0.0, 1.0)
    return np.hypot(x - a[0] - t * ex, z - a[1] - t * ez)


def _wall_distance(x, z, geo):
    return np.min([_seg_dist(x, z, a, b) for a, b in _segments(geo)], axis=0)


def _interior(x, z, geo):
    """On the container's side of the walls (the slit below the orifice included)."""
    L2, W2, xc, cot, _s, _c, hop = (float(v) for v in geo)
    ax = 0.0 if hop else xc
    u = np.abs(x - ax)
    up = (z >= 0.0) & (u <= W2 + z * cot) if hop else z >= 0.0
    return (np.abs(x) <= L2) & (up | (u < W2))


def _legal(x, z, geo, m, tol=TOL):
    return _interior(x, z, geo) & (_wall_distance(x, z, geo) >= m - tol)


def _points(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Points near the orifice, the walls, below the plate and beyond the walls."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-17, 17, n), rng.uniform(-5, 5, n), rng.uniform(-1, 1, n)])
    z = np.concatenate([rng.uniform(-4, 30, n), rng.uniform(-2, 2, n), rng.uniform(-1, 1, n)])
    return x * D, z * D


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("m", [0.5 * D, 0.4 * D, 1.0 * D])
def test_clamped_centres_keep_their_radius_from_every_wall_segment(name: str, m: float) -> None:
    geo = CASES[name]
    x, z = _points(4000, 1)
    cx, cz = walls.clamp(x, z, geo, m)
    ok = _legal(cx, cz, geo, m)
    assert ok.all(), (cx[~ok][:5], cz[~ok][:5], _wall_distance(cx[~ok][:5], cz[~ok][:5], geo))
    # legal centres are left where they are; clamping is idempotent
    legal = _legal(x, z, geo, m, tol=-TOL) & (z >= 0.0)
    np.testing.assert_allclose(cx[legal], x[legal], rtol=0, atol=TOL)
    np.testing.assert_allclose(cz[legal], z[legal], rtol=0, atol=TOL)
    cx2, cz2 = walls.clamp(cx, cz, geo, m)
    np.testing.assert_allclose(cx2, cx, rtol=0, atol=TOL)
    np.testing.assert_allclose(cz2, cz, rtol=0, atol=TOL)
    # inside(): exact without tol; with tol it admits centres within tol of legal ones
    assert np.array_equal(walls.inside(x, z, geo, m), _legal(x, z, geo, m, tol=0.0) & (z >= 0))
    t = 1e-6 * D
    near = walls.inside(x, z, geo, m, tol=t)
    assert np.all(near[_legal(x, z, geo, m, tol=0.0) & (z >= 0)])
    assert np.all(_legal(x[near], z[near], geo, m, tol=3 * t) & (z[near] >= -t))


@pytest.mark.parametrize("name", ["silo", "silo-offcentre", "hopper-30", "hopper-45", "hopper-90"])
def test_clamp_is_the_nearest_legal_point_near_the_orifice(name: str) -> None:
    # brute force over a fine grid of legal points: no legal point is nearer than the
    # clamped one (to the grid spacing). Centres above the orifice plane only: one below
    # it that does not leave is lifted to z = 0 first (pushed back up, never sideways
    # into the orifice)
    geo = CASES[name]
    m = 0.5 * D
    ax = 0.0 if geo[6] else float(geo[2])
    gx, gz = np.meshgrid(np.linspace(ax - 6, ax + 6, 601) * D, np.linspace(-0.5, 4, 226) * D)
    gx, gz = gx.ravel(), gz.ravel()
    keep = _legal(gx, gz, geo, m, tol=-TOL) & (gz >= 0.0)
    gx, gz = gx[keep], gz[keep]
    rng = np.random.default_rng(7)
    px = ax + rng.uniform(-5, 5, 300) * D
    pz = rng.uniform(0.0, 1.5, 300) * D
    cx, cz = walls.clamp(px, pz, geo, m)
    moved = np.hypot(cx - px, cz - pz)
    nearest = np.min(np.hypot(gx[None, :] - px[:, None], gz[None, :] - pz[:, None]), axis=1)
    spacing = 0.02 * D * math.sqrt(2)
    assert np.all(moved <= nearest + spacing)


@pytest.mark.parametrize(("angle", "lost"), [(30.0, 1.0), (45.0, 0.414)])
def test_the_hopper_orifice_edge_is_a_corner(angle: float, lost: float) -> None:
    # at z = 0 a centre of radius d/2 reaches W/2 - d/2, not W/2 - (d/2) / sin(theta):
    # the infinite-line convention lost 1.0 d of opening at 30 deg and 0.41 d at 45 deg
    geo = CASES[f"hopper-{angle:.0f}"]
    r = 0.5 * D
    lo, hi = walls.x_range(np.array(0.0), geo, r)
    assert float(hi) == pytest.approx(3 * D - r, abs=TOL)
    assert float(lo) == pytest.approx(-(3 * D - r), abs=TOL)
    s = math.sin(math.radians(angle))
    assert 2 * (r / s - r) == pytest.approx(lost * D, abs=0.001 * D)
    x, z = walls.clamp(np.array([2.49, -2.49]) * D, np.zeros(2), geo, r)
    np.testing.assert_allclose(x, [2.49 * D, -2.49 * D], atol=TOL)
    np.testing.assert_allclose(z, 0.0, atol=TOL)
    # and the funnel still holds a centre r from its line higher up
    lo, hi = walls.x_range(np.array(5.0 * D), geo, r)
    assert float(hi) == pytest.approx(3 * D + 5 * D / math.tan(math.radians(angle)) - r / s,
                                      abs=TOL)


@pytest.mark.parametrize("name", list(CASES))
def test_x_range_is_the_legal_interval_and_floor_the_lowest_legal_height(name: str) -> None:
    geo = CASES[name]
    m = 0.5 * D
    z = np.linspace(-2.0, 25.0, 541) * D
    lo, hi = walls.x_range(z, geo, m)
    fits = lo < hi
    eps = 1e-9 * D
    for xs in (lo + eps, hi - eps, 0.5 * (lo + hi)):
        assert np.all(_legal(xs[fits], z[fits], geo, m))
    for xs in (lo - 1e-6 * D, hi + 1e-6 * D):
        assert not np.any(_legal(xs[fits], z[fits], geo, m, tol=-TOL))
    # floor: legal at the floor, not below it (away from the side walls)
    ax = 0.0 if geo[6] else float(geo[2])
    x = ax + np.linspace(-8.0, 8.0, 801) * D
    x = x[np.abs(x) < float(geo[0]) - m]
    f = walls.floor(x, geo, m)
    ok = f < 1e3 * D
    assert np.all(_legal(x[ok], f[ok] + eps, geo, m))
    raised = f[ok] > 1e-6 * D
    assert not np.any(_legal(x[ok][raised], f[ok][raised] - 1e-6 * D, geo, m, tol=-TOL))


@pytest.mark.parametrize("name", list(CASES))
def test_grains_leave_only_through_the_orifice(name: str) -> None:
    geo = CASES[name]
    r = 0.5 * D
    rng = np.random.default_rng(3)
    x0, z0 = walls.clamp(*_points(3000, 5), geo, r)  # legal starts
    x1 = x0 + rng.normal(0, 3, x0.size) * D
    z1 = z0 - rng.uniform(0, 4, x0.size) * D
    gone = walls.exits(x0, z0, x1, z1, geo, r)
    frac = np.where(z1 < 0, z0 / np.where(z1 < 0, z0 - z1, 1.0), 0.0)
    xc = x0 + (x1 - x0) * frac
    ax = 0.0 if geo[6] else float(geo[2])
    W2 = float(geo[1])
    assert np.all(np.abs(xc[gone] - ax) <= W2 - r + TOL)
    assert np.array_equal(gone, (z1 < 0) & (np.abs(xc - ax) <= W2 - r))
    assert gone.any()
    # a grain wider than the orifice never leaves
    x0, z0 = walls.clamp(x0, z0, geo, W2 + 0.1 * D)
    assert not walls.exits(x0, z0, x1, z1, geo, W2 + 0.1 * D).any()


@pytest.mark.parametrize("name", list(CASES))
def test_numba_and_numpy_are_the_same_functions(name: str) -> None:
    geo = CASES[name]
    J = walls.jitted()
    x, z = _points(300, 11)
    rng = np.random.default_rng(2)
    m = rng.uniform(0.4, 0.6, x.size) * D
    cx, cz = walls.clamp(x, z, geo, m)
    lo, hi = walls.x_range(z, geo, m)
    fl = walls.floor(x, geo, m)
    x1, z1 = x + rng.normal(0, 1, x.size) * D, z - 1.0 * D
    gone = walls.exits(x, z, x1, z1, geo, m)
    for i in range(x.size):
        a, b = J.clamp(x[i], z[i], geo, m[i])
        assert abs(a - cx[i]) <= TOL and abs(b - cz[i]) <= TOL
        a, b = J.x_range(z[i], geo, m[i])
        assert abs(a - lo[i]) <= TOL and abs(b - hi[i]) <= TOL
        assert abs(J.floor(x[i], geo, m[i]) - fl[i]) <= TOL * max(1.0, abs(fl[i]))
        assert J.exits(x[i], z[i], x1[i], z1[i], geo, m[i]) == gone[i]


def test_container_methods_are_the_walls() -> None:
    c = Container(CASES["hopper-30"])
    x, z = _points(500, 4)
    lo, hi = c.x_bounds(z, 0.5 * D)
    lo2, hi2 = walls.x_range(z, c.array, 0.5 * D)
    assert np.array_equal(lo, lo2) and np.array_equal(hi, hi2)
    assert np.array_equal(c.inside(x, z, 0.5 * D), walls.inside(x, z, c.array, 0.5 * D, 1e-12))
    assert np.array_equal(c.floor(x, 0.5 * D), walls.floor(x, c.array, 0.5 * D))
    cx, cz = c.clamp(x, z, 0.5 * D)
    assert np.all(_legal(cx, cz, c.array, 0.5 * D))
