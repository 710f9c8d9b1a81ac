"""numba kernels of the ``void`` backend (imported lazily, inside ``solve``).

The void models only permute grains over a fixed set of *slots* (grain
positions): a void at slot ``s`` moving into slot ``t`` brings the grain of
``t`` down into ``s``. ``occ[slot]`` is the grain at a slot (-1: the void),
``slot_of[grain]`` its inverse. A void is born at the orifice, where the
first grain it meets leaves the container, and walks up until it leaves the
top of the packing, where that grain is re-inserted (with a new trajectory
identifier). Voids are processed one after the other (non-interacting; their
transit is instantaneous on the frame scale), so grain number is conserved
exactly and grains never overlap.
"""

from __future__ import annotations

import math

from numba import njit

from granflow.numerics import walls as _walls

#: The legal range of a centre at a height (granflow.numerics.walls.x_range, compiled).
_x_range = _walls.jitted().x_range

# statistics: sum dx^2, sum dz, sum dx, steps, voids
ST_DX2, ST_DZ, ST_DX, ST_STEPS, ST_VOIDS = 0, 1, 2, 3, 4
_L2, _W2, _XC, _COT, _SIN, _COS, _HOP = 0, 1, 2, 3, 4, 5, 6


@njit(cache=True, nogil=True)
def run_lattice_voids(occ, slot_of, sx, sz, up_left, up_right, orifice, n_voids, rng,
                      tid, next_id, stats):
    """Caram-Hong voids on a triangular lattice; returns the next trajectory id.

    ``up_left[s]``, ``up_right[s]``: the two sites above ``s`` (-1 where a
    wall, the hopper wedge or the top blocks it). A void goes to one of them
    with probability 1/2, to the open one if only one is open, and leaves the
    packing when both are blocked. ``orifice``: bottom-row sites over the
    orifice, where voids are born (uniformly).
    """
    n_or = orifice.size
    for _ in range(n_voids):
        s = orifice[rng.integers(0, n_or)]
        gone = occ[s]
        occ[s] = -1
        while True:
            left = up_left[s]
            right = up_right[s]
            if left < 0 and right < 0:
                break
            if left < 0:
                t = right
            elif right < 0:
                t = left
            elif rng.random() < 0.5:
                t = left
            else:
                t = right
            q = occ[t]
            occ[s] = q
            slot_of[q] = s
            occ[t] = -1
            ddx = sx[t] - sx[s]
            stats[ST_DX2] += ddx * ddx
            stats[ST_DX] += ddx
            stats[ST_DZ] += sz[t] - sz[s]
            stats[ST_STEPS] += 1.0
            s = t
        occ[s] = gone
        slot_of[gone] = s
        tid[gone] = next_id
        next_id += 1
        stats[ST_VOIDS] += 1.0
    return next_id


@njit(cache=True, nogil=True)
def _nearest_above(tx, tz, zmin, sx, sz, occ, grid, start, items, reach):
    """Occupied slot nearest ``(tx, tz)``, higher than ``zmin``, within ``reach``; else -1."""
    h = grid[2]
    ncx = int(grid[3])
    ncz = int(grid[4])
    ix0 = min(max(int(math.floor((tx - reach - grid[0]) / h)), 0), ncx - 1)
    ix1 = min(max(int(math.floor((tx + reach - grid[0]) / h)), 0), ncx - 1)
    iz0 = min(max(int(math.floor((max(tz - reach, zmin) - grid[1]) / h)), 0), ncz - 1)
    iz1 = min(max(int(math.floor((tz + reach - grid[1]) / h)), 0), ncz - 1)
    best = -1
    best_r2 = reach * reach
    for iz in range(iz0, iz1 + 1):
        for ix in range(ix0, ix1 + 1):
            c = iz * ncx + ix
            for k in range(start[c], start[c + 1]):
                t = items[k]
                if occ[t] < 0 or sz[t] <= zmin:
                    continue
                ddx = sx[t] - tx
                ddz = sz[t] - tz
                r2 = ddx * ddx + ddz * ddz
                if r2 < best_r2:
                    best_r2 = r2
                    best = t
    return best


@njit(cache=True, nogil=True)
def run_offlattice_voids(occ, slot_of, sx, sz, grid, start, items, geo, d, sig, dzv,
                         n_voids, rng, tid, next_id, stats):
    """Off-lattice directed random-walk voids; returns the next trajectory id.

    A void at ``(x_v, z_v)`` aims at ``(x_v + dx, z_v + dz_v)``,
    ``dx ~ N(0, sig^2)`` (the aim kept to the legal range of a grain centre at its
    height, :func:`granflow.numerics.walls.x_range`: side walls, funnel and orifice
    corners), and
    exchanges with the grain whose slot is nearest the aim among the slots
    above it (within ``2 dz_v + 2 d``); when there is none it has left the top.
    A void is born at a uniform point of the orifice at ``z = 0``.
    """
    reach = 2.0 * dzv + 2.0 * d
    if geo[_HOP] > 0.5:
        lo0, hi0 = -geo[_W2], geo[_W2]
    else:
        lo0, hi0 = geo[_XC] - geo[_W2], geo[_XC] + geo[_W2]
    for _ in range(n_voids):
        vx = lo0 + (hi0 - lo0) * rng.random()
        vz = 0.0
        s = -1
        gone = -1
        while True:
            tz = vz + dzv
            tx = vx + sig * rng.normal()
            lo, hi = _x_range(tz, geo, 0.5 * d)
            tx = min(max(tx, lo), hi)
            t = _nearest_above(tx, tz, vz, sx, sz, occ, grid, start, items, reach)
            if t < 0:
                break
            q = occ[t]
            if s < 0:
                gone = q  # the first grain met leaves through the orifice
            else:
                occ[s] = q
                slot_of[q] = s
                ddx = sx[t] - vx
                stats[ST_DX2] += ddx * ddx
                stats[ST_DX] += ddx
                stats[ST_DZ] += sz[t] - vz
                stats[ST_STEPS] += 1.0
            occ[t] = -1
            s = t
            vx = sx[t]
            vz = sz[t]
        if s >= 0:
            occ[s] = gone
            slot_of[gone] = s
            tid[gone] = next_id
            next_id += 1
            stats[ST_VOIDS] += 1.0
    return next_id
