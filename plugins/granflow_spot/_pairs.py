"""Neighbour (Verlet) lists of the relaxation (see :func:`granflow_spot._relax.relax_region`).

One list per live grain, kept across relaxations (:class:`~granflow_spot._cells.Pairs`):
grain ``i``'s neighbours are ``j[at[i]:at[i] + n[i]]``, the live grains closer
than its contact distance plus a margin (:data:`PAIR_MARGIN` ``d``) when the
lists were made (:func:`build_pairs`, from the cell list, every grain at once),
and ``x_ref[i], z_ref[i]`` where ``i`` was then. While no live grain is more
than half the margin from where it was listed, every pair in contact is in the
lists (two centres approach by at most the sum of their displacements), so a
sweep over the lists (:func:`_sweep`) gives exactly the displacements of a
sweep over the 3x3 cells (up to the order of summation). Every kernel that
moves a grain in a relaxation checks that (:func:`_drift_ok`, and
:func:`granflow_spot._relax._apply`); block moves are checked when the
relaxation that follows them starts (every grain they moved is movable in it);
anything else (re-insertion, a test moving grains) by :func:`pairs_ok` over
every grain when a kernel is entered. A grain that leaves gets a reference far
away, so that it is listed again when it comes back. ``state[0]`` is 1 while
the lists are valid.

A sweep over the lists visits only the grains that can touch (about 4.5 per
grain with the margin 0.2 d, against about 14 in the 3x3 cells) from one
contiguous slice instead of the cells' linked lists, and the lists are made
about once per :func:`~granflow_spot._kernels.run_spots` call (re-inserted
grains) and when a grain has drifted, not at every relaxation. Measured on
the benchmark's paper silo (12,000 grains): a sweep of a relaxation region
of the former kind (a disk around the whole path, about 100 grains, 450 list
entries) 7.1 us, the check 2.8 us; the lists of every grain 1.5-1.9 ms. The
region along the path (:func:`~granflow_spot._kernels.run_spots`) holds
about 53 grains.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from granflow_spot._cells import clear_of_walls, to_walls

__all__ = ["FAR", "PAIR_MARGIN", "build_pairs", "pairs_ok"]

#: Margin of the lists beyond the contact distance, in grain diameters ``d``.
PAIR_MARGIN = 0.2
#: Reference position of a grain that was not listed (it left): any live position is
#: further than half the margin from it.
FAR = 1e150


@njit(cache=True, nogil=True)
def build_pairs(g, c, pairs, margin):  # type: ignore[no-untyped-def]
    """Make the lists of every live grain (margin ``margin`` m); False if ``pairs.j`` is full.

    The cells searched reach the largest contact distance plus the margin
    (5x5 cells of 1.25 d for grains up to 1.2 d and the margin 0.2 d): a 3x3
    block holds every contact, but not every grain within the margin of one,
    and a pair missing from the lists must have been at least its contact
    distance plus the margin apart.
    """
    grid = c.grid
    ncx = int(grid[3])
    ncz = int(grid[4])
    r_max = 0.0
    for i in range(g.px.size):
        if g.alive[i] and g.rad[i] > r_max:
            r_max = g.rad[i]
    reach = max(int(math.ceil((2.0 * r_max + margin) / grid[2])), 1)
    px = g.px
    pz = g.pz
    rad = g.rad
    alive = g.alive
    head = c.head
    nxt = c.nxt
    pcell = c.pcell
    pair_at = pairs.at
    pair_n = pairs.n
    pair_j = pairs.j
    x_ref = pairs.x_ref
    z_ref = pairs.z_ref
    cap = pair_j.size
    m = 0
    for i in range(px.size):
        pair_at[i] = m
        if not alive[i]:
            pair_n[i] = 0
            x_ref[i] = FAR
            z_ref[i] = FAR
            continue
        xi = px[i]
        zi = pz[i]
        ri = rad[i]
        x_ref[i] = xi
        z_ref[i] = zi
        cell = pcell[i]
        ci = cell % ncx
        cj = cell // ncx
        for jz in range(max(cj - reach, 0), min(cj + reach + 1, ncz)):
            for jx in range(max(ci - reach, 0), min(ci + reach + 1, ncx)):
                j = head[jz * ncx + jx]
                while j >= 0:
                    if j != i:
                        ddx = xi - px[j]
                        ddz = zi - pz[j]
                        cm = ri + rad[j] + margin
                        if ddx * ddx + ddz * ddz < cm * cm:
                            if m >= cap:
                                pairs.state[0] = 0.0
                                return False
                            pair_j[m] = j
                            m += 1
                    j = nxt[j]
        pair_n[i] = m - pair_at[i]
    pairs.state[0] = 1.0
    return True


@njit(cache=True, nogil=True)
def pairs_ok(g, pairs, limit):  # type: ignore[no-untyped-def]
    """Whether the lists are valid (a full pass over the grains).

    Made, and every live grain within ``sqrt(limit)`` m of its reference.
    """
    return pairs.state[0] >= 0.5 and _drift_ok(g, pairs, np.arange(g.px.size), g.px.size, limit)


@njit(cache=True, nogil=True)
def _drift_ok(g, pairs, items, n, limit):  # type: ignore[no-untyped-def]
    """Whether every live grain of ``items[:n]`` is within ``sqrt(limit)`` m of its reference."""
    px = g.px
    pz = g.pz
    alive = g.alive
    x_ref = pairs.x_ref
    z_ref = pairs.z_ref
    for k in range(n):
        i = items[k]
        if alive[i]:
            ex = px[i] - x_ref[i]
            ez = pz[i] - z_ref[i]
            if ex * ex + ez * ez > limit:
                return False
    return True


@njit(cache=True, nogil=True)
def _sweep(g, geo, work, pairs, alpha, items, n, above):  # type: ignore[no-untyped-def]
    """Displacements of the grains ``items[:n]`` (``buf_dx/buf_dz``); returns the worst overlap.

    Each pair overlapping by more than ``above`` times its contact distance
    (centres closer than ``rad_i + rad_j``: ``above = 0``; a repair sweep of
    the relaxation: ``relax_tol``) pushes grain ``i`` by ``alpha`` times the
    overlap along the line of centres, half of it when the other grain is
    movable too (``work.mark``); a wall overlap pushes by ``alpha`` times the
    way back inside. ``work.over[k]``: grain ``items[k]`` was pushed (by such a
    pair, or a wall). The worst overlap (of any overlapping pair, pushed or
    not) is relative to the pair's contact distance; "more than ``above``" is
    tested in squares, ``r^2 < (1 - above)^2 c^2``, as :func:`_worst` lists
    them. The neighbours are read from the (valid) lists. Each pair is computed
    from both sides: computing a pair of two swept grains once and pushing
    the other by the opposite amount halves the square roots, but its
    scattered stores made the sweep about 1.1x slower, and a version without
    branches on the overlap (about 40 % of the list entries overlap) 1.15x.
    Grains clear of the walls (:func:`~granflow_spot._cells.clear_of_walls`)
    skip the wall function: 1.12x faster.
    """
    worst = 0.0
    # "above": closer than (1 - above) contact distances, in squares as in _worst's list
    q_above = (1.0 - above) * (1.0 - above)
    px = g.px
    pz = g.pz
    rad = g.rad
    alive = g.alive
    mark = work.mark
    bdx = work.buf_dx
    bdz = work.buf_dz
    over = work.over
    pair_at = pairs.at
    pair_n = pairs.n
    pair_j = pairs.j
    for k in range(n):
        i = items[k]
        xi = px[i]
        zi = pz[i]
        ri = rad[i]
        sx = 0.0
        sz = 0.0
        hit = False
        if alive[i]:
            a = pair_at[i]
            for q in range(a, a + pair_n[i]):
                j = pair_j[q]
                if not alive[j]:
                    continue
                ddx = xi - px[j]
                ddz = zi - pz[j]
                r2 = ddx * ddx + ddz * ddz
                cij = ri + rad[j]
                c2 = cij * cij
                if r2 < c2 and r2 > 1e-30 * c2:
                    r = math.sqrt(r2)
                    if cij - r > worst * cij:
                        worst = (cij - r) / cij
                    if r2 >= q_above * c2:
                        continue
                    hit = True
                    f = alpha * (cij - r) / r
                    if mark[j]:
                        f *= 0.5
                    sx += f * ddx
                    sz += f * ddz
            if not clear_of_walls(xi, zi, geo, ri):
                wx, wz = to_walls(xi, zi, geo, ri)
                if wx != xi or wz != zi:
                    hit = True
                sx += alpha * (wx - xi)
                sz += alpha * (wz - zi)
        bdx[k] = sx
        bdz[k] = sz
        over[k] = hit
    return worst


@njit(cache=True, nogil=True)
def _worst(g, work, pairs, items, n, tol, out):  # type: ignore[no-untyped-def]
    """Worst overlap (relative to the contact distance) of a pair with a grain of ``items[:n]``.

    The check alone, over the lists: each pair once (a pair of two movable
    grains from the lower index), no displacement, no square root but the
    last. ``items[:n]`` must be every movable grain (``work.mark``). Returns
    ``(worst, m)``: the movable grains of the pairs overlapping by more than
    ``tol`` times their contact distance are ``out[:m]`` (each once).
    """
    px = g.px
    pz = g.pz
    rad = g.rad
    alive = g.alive
    mark = work.mark
    in_list = work.in_list
    pair_at = pairs.at
    pair_n = pairs.n
    pair_j = pairs.j
    q_tol = (1.0 - tol) * (1.0 - tol)  # pairs closer than this (in contact distances^2)
    q_min = 1.0  # the smallest (distance / contact distance)^2 of an overlapping pair
    m = 0
    for k in range(n):
        i = items[k]
        if not alive[i]:
            continue
        xi = px[i]
        zi = pz[i]
        ri = rad[i]
        a = pair_at[i]
        for q in range(a, a + pair_n[i]):
            j = pair_j[q]
            if (mark[j] and j < i) or not alive[j]:
                continue
            ddx = xi - px[j]
            ddz = zi - pz[j]
            r2 = ddx * ddx + ddz * ddz
            cij = ri + rad[j]
            c2 = cij * cij
            if r2 < q_min * c2 and r2 > 1e-30 * c2:
                q_min = r2 / c2
            if r2 < q_tol * c2 and r2 > 1e-30 * c2:
                if not in_list[i]:
                    in_list[i] = True
                    out[m] = i
                    m += 1
                if mark[j] and not in_list[j]:
                    in_list[j] = True
                    out[m] = j
                    m += 1
    for k in range(m):
        in_list[out[k]] = False
    return 1.0 - math.sqrt(q_min), m


@njit(cache=True, nogil=True)
def _next_items(g, work, pairs, items, n, out):  # type: ignore[no-untyped-def]
    """The grains the next sweep must visit, into ``out``; returns their count.

    Those of ``items[:n]`` that the sweep before pushed (``work.over``: a pair
    above its threshold, or a wall), and their movable neighbours: only their
    pairs changed. A sweep over them gives exactly the displacements a sweep
    over every movable grain would: nothing pushed the others, and none of
    their neighbours moved.
    """
    over = work.over
    alive = g.alive
    in_list = work.in_list
    mark = work.mark
    pair_at = pairs.at
    pair_n = pairs.n
    pair_j = pairs.j
    m = 0
    for k in range(n):
        if not over[k]:
            continue
        i = items[k]
        if not alive[i]:
            continue
        if not in_list[i]:
            in_list[i] = True
            out[m] = i
            m += 1
        a = pair_at[i]
        for q in range(a, a + pair_n[i]):
            j = pair_j[q]
            if mark[j] and alive[j] and not in_list[j]:
                in_list[j] = True
                out[m] = j
                m += 1
    for k in range(m):
        in_list[out[k]] = False
    return m
