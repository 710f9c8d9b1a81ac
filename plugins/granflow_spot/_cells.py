"""State records and the cell list of the ``spot`` kernels (see :mod:`granflow_spot._kernels`).

The named records every kernel takes (namedtuples, so a swapped argument
fails to compile instead of running), the statistics' ``ST_*`` indices,
:func:`work_arrays`, and the cell list kept up to date as grains move
(:func:`cell_of`, :func:`build_cells` and the inlined insert and remove).
Imported lazily, with the kernels.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from granflow.numerics import walls as _walls
from granflow.numerics.particles import GEO_COS, GEO_HOPPER, GEO_L2, GEO_SIN, GEO_W2

_W = _walls.jitted()
wall_clamp = _W.clamp
wall_exits = _W.exits
wall_x_range = _W.x_range

#: Grain state: centres (m), radii (m), alive flags.
Grains = namedtuple("Grains", ["px", "pz", "rad", "alive"])
#: Cell list: ``grid = [x0, z0, h, ncx, ncz]``, ``head``, ``nxt``, ``prv``, ``pcell``.
Cells = namedtuple("Cells", ["grid", "head", "nxt", "prv", "pcell"])
#: Scratch and output: ``stats`` (``ST_*``), the exit queue ``exitq``, the movable list
#: ``buf_idx`` and its flags ``mark``, the displacements ``buf_dx``, ``buf_dz`` of the
#: grains of a sweep, the sweep lists ``list_a``, ``list_b`` (``in_list`` flags),
#: ``over`` (a grain of the sweep was pushed, by a pair above the sweep's threshold or a wall).
Work = namedtuple("Work", ["stats", "exitq", "buf_idx", "buf_dx", "buf_dz", "mark", "list_a",
                           "list_b", "in_list", "over"])
#: The neighbour lists of the relaxation (:mod:`granflow_spot._pairs`), kept across
#: relaxations: grain ``i``'s neighbours are ``j[at[i]:at[i] + n[i]]``, listed with ``i`` at
#: ``(x_ref[i], z_ref[i])`` (m); ``state[0]`` is 1 while they are valid. A record of its
#: own, passed only to the relaxation: five more arrays in :class:`Work` made every spot
#: move twice as slow.
Pairs = namedtuple("Pairs", ["at", "n", "j", "x_ref", "z_ref", "state"])
#: Spot parameters (m unless stated): ``d``; ``b``; ``w`` (1); spot radius ``rs``; step
#: ``dzs``; wall buffer ``buf``; ``relax`` (steps per relaxation, int); ``alpha`` (1);
#: ``relax_tol`` (1); measurement height ``z_meas``.
SpotParams = namedtuple("SpotParams", ["d", "b", "w", "rs", "dzs", "buf", "relax", "alpha",
                                       "relax_tol", "z_meas"])
#: One block move: grains within ``rs`` of ``(mx, mz)`` move by ``-w (dx, dz)``.
Move = namedtuple("Move", ["mx", "mz", "dx", "dz"])
#: A relaxation region: grains within ``radius`` of ``(cx, cz)`` are movable.
Region = namedtuple("Region", ["cx", "cz", "radius"])
#: A relaxation region that follows a spot's path: the grains within ``mr[t]`` of
#: ``(mx[t], mz[t])`` for some ``t < n`` are movable (arrays in m; ``n`` points used).
Path = namedtuple("Path", ["mx", "mz", "mr", "n"])

# Statistics (``Work.stats``). ST_DISP: summed downward displacement of grains below
# z_meas (m), block moves and relaxation; ST_BLOCK: the block moves' share alone;
# ST_REBUILDS: neighbour lists made again between the sweeps of a relaxation (a grain it
# moved went more than half the margin from where it was listed); ST_LIST_BUILDS: every
# making of the lists (those, and when a relaxation or run_spots starts with a grain that
# moved too far: block moves, re-insertion); ST_MOVABLE: movable grains, summed over
# the relaxations.
ST_MOVES, ST_SWEEPS, ST_DISP, ST_EXITS, ST_SPOTS, ST_WORST, ST_STALLS = range(7)
ST_RELAXATIONS, ST_CHECKS, ST_BLOCK, ST_REBUILDS, ST_LIST_BUILDS, ST_MOVABLE = range(7, 13)
N_STATS = 13
#: Neighbour-list slots per grain, all grains together (a grain has about 4.5 neighbours
#: within the margin 0.2 d in a relaxed packing, measured; at most about 10).
PAIR_SLOTS = 16


def work_arrays(n: int) -> Work:
    """Fresh scratch arrays for ``n`` grains."""
    return Work(np.zeros(N_STATS), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n),
                np.zeros(n), np.zeros(n, np.bool_), np.zeros(n, np.int64),
                np.zeros(n, np.int64), np.zeros(n, np.bool_), np.zeros(n, np.bool_))


def pair_arrays(n: int) -> Pairs:
    """Empty (not yet made) neighbour lists for ``n`` grains (``PAIR_SLOTS`` slots per grain)."""
    return Pairs(np.zeros(n, np.int64), np.zeros(n, np.int64),
                 np.zeros(PAIR_SLOTS * n, np.int64), np.zeros(n), np.zeros(n), np.zeros(1))


@njit(cache=True, nogil=True)
def cell_of(x: float, z: float, grid: np.ndarray) -> int:
    """Flat cell index of the point ``(x, z)`` (clamped to the grid)."""
    h = grid[2]
    ncx = int(grid[3])
    ncz = int(grid[4])
    ix = int(math.floor((x - grid[0]) / h))
    iz = int(math.floor((z - grid[1]) / h))
    ix = min(max(ix, 0), ncx - 1)
    iz = min(max(iz, 0), ncz - 1)
    return iz * ncx + ix


@njit(cache=True, nogil=True)
def to_walls(x: float, z: float, geo: np.ndarray, m: float) -> tuple[float, float]:
    """:func:`granflow.numerics.walls.clamp`, compiled once for every kernel.

    The walls' functions are inlined into their callers (numba ``inline="always"``),
    so each kernel calling them typed and compiled them again; the kernels call
    this instead (and only where :func:`clear_of_walls` is False).
    """
    return wall_clamp(x, z, geo, m)


@njit(cache=True, nogil=True)
def leaves(x0: float, z0: float, x1: float, z1: float, geo: np.ndarray, r: float) -> bool:
    """:func:`granflow.numerics.walls.exits`, compiled once for every kernel (:func:`to_walls`)."""
    return wall_exits(x0, z0, x1, z1, geo, r)


@njit(cache=True, nogil=True)
def clear_of_walls(x: float, z: float, geo: np.ndarray, m: float) -> bool:
    """A sufficient test that ``(x, z)`` is legal for margin ``m`` (m), without a square root.

    True only where :func:`granflow.numerics.walls.clamp` returns the centre
    unchanged and no move ending there leaves (``z >= m``): inside the side
    walls, at least ``m`` above ``z = 0`` (so clear of the orifice corners) and,
    in a hopper, at least ``m`` inside the near funnel wall's line (the same
    expression as ``clamp``'s). The kernels skip the wall functions there
    (most grains, most of the time), with the same results.
    """
    half = geo[GEO_L2] - m
    if x < -half or x > half or z < m:
        return False
    if geo[GEO_HOPPER] > 0.5:
        return (geo[GEO_W2] - abs(x)) * geo[GEO_SIN] + z * geo[GEO_COS] >= m
    return True


@njit(cache=True, nogil=True)
def build_cells(g, c):  # type: ignore[no-untyped-def]
    """Fill the cell list ``c`` of the grains ``g`` from scratch."""
    c.head[:] = -1
    for i in range(g.px.size):
        c.nxt[i] = -1
        c.prv[i] = -1
        c.pcell[i] = -1
        if g.alive[i]:
            _insert(i, cell_of(g.px[i], g.pz[i], c.grid), c)


@njit(cache=True, nogil=True, inline="always")
def _insert(i, cell, c):  # type: ignore[no-untyped-def]
    head = c.head
    prv = c.prv
    first = head[cell]
    c.nxt[i] = first
    prv[i] = -1
    if first >= 0:
        prv[first] = i
    head[cell] = i
    c.pcell[i] = cell


@njit(cache=True, nogil=True, inline="always")
def _remove(i, c):  # type: ignore[no-untyped-def]
    pcell = c.pcell
    nxt = c.nxt
    prv = c.prv
    cell = pcell[i]
    if cell < 0:
        return
    if prv[i] >= 0:
        nxt[prv[i]] = nxt[i]
    else:
        c.head[cell] = nxt[i]
    if nxt[i] >= 0:
        prv[nxt[i]] = prv[i]
    nxt[i] = -1
    prv[i] = -1
    pcell[i] = -1
