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
#: ``over`` (a grain of the sweep met an overlap).
Work = namedtuple("Work", ["stats", "exitq", "buf_idx", "buf_dx", "buf_dz", "mark", "list_a",
                           "list_b", "in_list", "over"])
#: The pair lists of a relaxation: grain ``i``'s neighbours are ``j[at[i]:at[i] + n[i]]``,
#: listed with ``i`` at ``(x_ref[i], z_ref[i])`` (m). A record of its own, passed only to
#: the relaxation: five more arrays in :class:`Work` made every spot move twice as slow.
Pairs = namedtuple("Pairs", ["at", "n", "j", "x_ref", "z_ref"])
#: Spot parameters (m unless stated): ``d``; ``b``; ``w`` (1); spot radius ``rs``; step
#: ``dzs``; wall buffer ``buf``; ``relax`` (steps per relaxation, int); ``alpha`` (1);
#: ``relax_tol`` (1); measurement height ``z_meas``.
SpotParams = namedtuple("SpotParams", ["d", "b", "w", "rs", "dzs", "buf", "relax", "alpha",
                                       "relax_tol", "z_meas"])
#: One block move: grains within ``rs`` of ``(mx, mz)`` move by ``-w (dx, dz)``.
Move = namedtuple("Move", ["mx", "mz", "dx", "dz"])
#: A relaxation region: grains within ``radius`` of ``(cx, cz)`` are movable.
Region = namedtuple("Region", ["cx", "cz", "radius"])

# Statistics (``Work.stats``). ST_DISP: summed downward displacement of grains below
# z_meas (m), block moves and relaxation; ST_BLOCK: the block moves' share alone;
# ST_REBUILDS: pair lists made again within a relaxation (a grain moved more than half
# the margin).
ST_MOVES, ST_SWEEPS, ST_DISP, ST_EXITS, ST_SPOTS, ST_WORST, ST_STALLS = range(7)
ST_RELAXATIONS, ST_CHECKS, ST_BLOCK, ST_REBUILDS = 7, 8, 9, 10
N_STATS = 11
#: Pair-list slots per grain (a grain has at most about 8 neighbours within the margin).
PAIR_SLOTS = 16


def work_arrays(n: int) -> Work:
    """Fresh scratch arrays for ``n`` grains."""
    return Work(np.zeros(N_STATS), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n),
                np.zeros(n), np.zeros(n, np.bool_), np.zeros(n, np.int64),
                np.zeros(n, np.int64), np.zeros(n, np.bool_), np.zeros(n, np.bool_))


def pair_arrays(n: int) -> Pairs:
    """Empty pair lists for ``n`` grains (``PAIR_SLOTS`` slots per grain)."""
    return Pairs(np.zeros(n, np.int64), np.zeros(n, np.int64),
                 np.zeros(PAIR_SLOTS * n, np.int64), np.zeros(n), np.zeros(n))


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
