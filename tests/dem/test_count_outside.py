"""The DEM's wall check (``count_outside``) against the LAMMPS walls drawn as segments.

``count_outside`` uses :mod:`granflow.numerics.walls` plus the plate's
thickness. The reference here is written independently from the LAMMPS
commands of ``granflow_dem._lammps``: the side walls (planes ``x = +-side``),
a silo's plate (two blocks ``-PLATE <= z <= 0`` beside the slit), a hopper's
funnel (two wedges from the orifice edges to the side walls, horizontal
undersides at ``z = 0``). A centre is inside when it lies in the container
or in the column under the orifice (down to ``z = -PLATE``; below, a leaving
grain falls freely) and its distance to every wall solid is at least its
radius less the contact overlap allowed. Points closer than 1e-9 d to that
boundary are left out (round-off of a few operations on lengths of order
10 d: about 1e-14 d).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import granflow

D = 3e-3
R = 0.46  # radius in d (grain 0.92 d)
TOL = 0.01  # contact overlap allowed (d), count_outside's default
EDGE = 1e-9  # points this close (d) to the legal boundary are left out


def _seg_dist(x, z, a, b):
    ex, ez = b[0] - a[0], b[1] - a[1]
    t = np.clip(((x - a[0]) * ex + (z - a[1]) * ez) / (ex * ex + ez * ez), 0.0, 1.0)
    return np.hypot(x - a[0] - t * ex, z - a[1] - t * ez)


def _polygon_dist(x, z, poly):
    """Distance to a convex polygon's boundary, negative inside it."""
    d = np.min([_seg_dist(x, z, poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly))],
               axis=0)
    inside = np.ones(x.shape, bool)
    for i in range(len(poly)):
        (ax, az), (bx, bz) = poly[i], poly[(i + 1) % len(poly)]
        inside &= (bx - ax) * (z - az) - (bz - az) * (x - ax) >= 0.0  # counter-clockwise
    return np.where(inside, -d, d)


def _reference(x, z, geometry, plate):
    """Signed clearance (d) of each centre: distance to the nearest wall solid, or -1 outside."""
    L2, W2 = geometry.width / 2 / D, geometry.orifice / 2 / D
    far = 1e3
    if isinstance(geometry, granflow.Silo):
        a = geometry.orifice_center / D
        side = L2
        solids = [[(-far, -plate), (a - W2, -plate), (a - W2, 0.0), (-far, 0.0)],
                  [(a + W2, -plate), (far, -plate), (far, 0.0), (a + W2, 0.0)]]
        channel = (z >= 0.0) & (np.abs(x) <= side)
    else:
        a = 0.0
        th = math.radians(geometry.angle)
        vertical = geometry.angle >= 90.0
        side = W2 if vertical else L2
        solids = []
        if not vertical:
            z_t = (L2 - W2) * math.tan(th)
            solids = [[(W2, 0.0), (far, 0.0), (far, z_t), (L2, z_t)],
                      [(-W2, 0.0), (-L2, z_t), (-far, z_t), (-far, 0.0)]]
        channel = (z >= 0.0) & (np.abs(x) <= side)
    slit = (z < 0.0) & (z >= -plate) & (np.abs(x - a) < W2)
    clear = np.minimum(side - x, side + x)  # the side planes
    for poly in solids:
        clear = np.minimum(clear, _polygon_dist(x, z, poly))
    clear = np.where(channel | slit, clear, -1.0)
    return np.where(z < -plate, np.inf, clear)


GEOMETRIES = {
    "silo": granflow.Silo(16 * D, 6 * D, 26 * D),
    "silo-offcentre": granflow.Silo(16 * D, 6 * D, 26 * D, orifice_center=4 * D),
    "hopper-30": granflow.Hopper(16 * D, 6 * D, 30.0, 26 * D),
    "hopper-45": granflow.Hopper(16 * D, 6 * D, 45.0, 26 * D),
    "hopper-60": granflow.Hopper(16 * D, 6 * D, 60.0, 26 * D),
    "hopper-89.9": granflow.Hopper(16 * D, 6 * D, 89.9, 26 * D),
    "vertical-channel": granflow.Hopper(16 * D, 6 * D, 90.0, 26 * D),
}


def _points(geometry, rng):
    """Anywhere in and around the container, near the orifice corners, in and below the slit."""
    a = geometry.orifice_center / D if isinstance(geometry, granflow.Silo) else 0.0
    w2, n = geometry.orifice / 2 / D, 4000
    corner = a + rng.choice([-w2, w2], n)
    x = np.concatenate([rng.uniform(-9, 9, n), corner + rng.uniform(-0.8, 0.8, n),
                        a + rng.uniform(-w2 - 0.5, w2 + 0.5, n)])
    z = np.concatenate([rng.uniform(-1.5, 27, n), rng.uniform(-0.8, 0.8, n),
                        rng.uniform(-1.3, 0.2, n)])
    return x, z


@pytest.mark.parametrize("name", list(GEOMETRIES))
def test_count_outside_is_the_segment_distance_check(name: str) -> None:
    from granflow_dem._fill import _reduced_container
    from granflow_dem._lammps import PLATE
    from granflow_dem._measure import count_outside

    geometry = GEOMETRIES[name]
    c = _reduced_container(granflow.Scene(geometry, D, 1e-3))
    x, z = _points(geometry, np.random.default_rng(11))
    m = R - TOL
    clear = _reference(x, z, geometry, PLATE)
    keep = np.abs(clear - m) > EDGE
    x, z, clear = x[keep], z[keep], clear[keep]
    want = clear < m
    # one point per grain in one frame, and the points one at a time for the disagreements
    got = count_outside(x[None], z[None], np.full(x.size, 2 * R), c)
    flags = np.array([count_outside(x[i:i + 1, None], z[i:i + 1, None], np.array([2 * R]), c)
                      for i in range(x.size)], dtype=bool)
    bad = flags != want
    assert not bad.any(), (name, x[bad][:5], z[bad][:5], clear[bad][:5])
    assert got == int(want.sum())
    # the sample holds both outcomes near the corners and in the slit
    near = (z > -PLATE) & (z < 0.8)
    assert want[near].any() and (~want[near]).any()
    slit = (z < 0) & (z >= -PLATE)
    assert want[slit].any() and (~want[slit]).any()


def test_count_outside_frames_and_sizes_broadcast() -> None:
    from granflow_dem._fill import _reduced_container
    from granflow_dem._measure import count_outside

    c = _reduced_container(granflow.Scene(GEOMETRIES["silo"], D, 1e-3))
    # two frames of three grains (diameters 1, 0.9, 1 d; the slit's faces at x = +-3 d):
    # frame 1: inside; in the slit; in a slit face (2.7 + 0.5 - 0.01 > 3: outside).
    # frame 2: inside; in the slit (2.5 + 0.45 - 0.01 <= 3); fallen below the plate
    fx = np.array([[0.0, 0.0, 2.7], [0.0, 2.5, 2.7]])
    fz = np.array([[5.0, -0.5, -0.5], [5.0, -0.5, -2.0]])
    dia = np.array([1.0, 0.9, 1.0])
    assert count_outside(fx, fz, dia, c) == 1
