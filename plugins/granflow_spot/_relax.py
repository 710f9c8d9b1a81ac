"""Relaxation kernels of the ``spot`` backend (see :mod:`granflow_spot._kernels`).

A relaxation sweep pushes overlapping grains apart (Jacobi: every
displacement computed from the positions before the sweep, then all applied
at once). :func:`relax_step` is one sweep; :func:`relax_region` sweeps until
no pair with a movable grain overlaps by more than ``relax_tol`` times its
contact distance. Its first sweep looks up neighbours in the cell list and
records, for every movable grain, a pair list: the live grains within its
contact distance plus :data:`PAIR_MARGIN` ``d``. Later sweeps, and the check
that ends the relaxation, read those lists instead of the 3x3 cells. While
no grain has moved more than half the margin since the lists were made,
every pair in contact is in them (two centres approach by at most the sum
of their displacements), so a sweep over the lists gives exactly the
displacements of a sweep over the cells (up to the order of summation);
once a grain has moved further, the next sweep makes them again. The
pair-list kernels are :mod:`granflow_spot._pairs`.
"""

from __future__ import annotations

import math

from numba import njit

from granflow_spot._cells import (
    PAIR_SLOTS,
    ST_CHECKS,
    ST_DISP,
    ST_EXITS,
    ST_REBUILDS,
    ST_RELAXATIONS,
    ST_STALLS,
    ST_SWEEPS,
    ST_WORST,
    _insert,
    _remove,
    cell_of,
    wall_clamp,
    wall_exits,
)
from granflow_spot._pairs import (
    _drift,
    _next_items_pairs,
    _sweep_pairs,
    _sweep_record,
    _worst_pairs,
)

__all__ = ["MAX_SWEEPS", "PAIR_MARGIN", "PAIR_SLOTS", "STALL", "relax_region", "relax_step"]

#: Most relaxation sweeps after one spot step (``SpotParams.relax_tol``).
MAX_SWEEPS = 400
#: After 5 STALL sweeps, a relaxation gives up once STALL sweeps cut its worst overlap
#: by less than 10 %.
STALL = 20
#: Pair-list margin beyond the contact distance, in grain diameters ``d``.
PAIR_MARGIN = 0.1


@njit(cache=True, nogil=True)
def _gather(g, c, work, reg):  # type: ignore[no-untyped-def]
    """The movable grains (within ``reg.radius`` of its centre) into ``work.buf_idx``, marked."""
    grid = c.grid
    h = grid[2]
    ncx = int(grid[3])
    ncz = int(grid[4])
    cx = reg.cx
    cz = reg.cz
    radius = reg.radius
    ix0 = min(max(int(math.floor((cx - radius - grid[0]) / h)), 0), ncx - 1)
    ix1 = min(max(int(math.floor((cx + radius - grid[0]) / h)), 0), ncx - 1)
    iz0 = min(max(int(math.floor((cz - radius - grid[1]) / h)), 0), ncz - 1)
    iz1 = min(max(int(math.floor((cz + radius - grid[1]) / h)), 0), ncz - 1)
    r2max = radius * radius
    px = g.px
    pz = g.pz
    head = c.head
    nxt = c.nxt
    buf_idx = work.buf_idx
    mark = work.mark
    n = 0
    for iz in range(iz0, iz1 + 1):
        for ix in range(ix0, ix1 + 1):
            j = head[iz * ncx + ix]
            while j >= 0:
                ddx = px[j] - cx
                ddz = pz[j] - cz
                if ddx * ddx + ddz * ddz < r2max:
                    buf_idx[n] = j
                    mark[j] = True
                    n += 1
                j = nxt[j]
    return n


@njit(cache=True, nogil=True)
def _sweep(g, c, geo, work, alpha, items, n):  # type: ignore[no-untyped-def]
    """Displacements of the grains ``items[:n]`` (``buf_dx/buf_dz``); returns the worst overlap.

    Each overlapping pair (centres closer than ``rad_i + rad_j``) pushes grain
    ``i`` by ``alpha`` times the overlap along the line of centres, half of it
    when the other grain is movable too (``work.mark``); a wall overlap pushes
    by ``alpha`` times the way back inside. ``work.over[k]``: grain ``k`` met
    an overlap. The worst overlap is relative to the pair's contact distance.
    """
    grid = c.grid
    ncx = int(grid[3])
    ncz = int(grid[4])
    worst = 0.0
    px = g.px
    pz = g.pz
    rad = g.rad
    head = c.head
    nxt = c.nxt
    pcell = c.pcell
    mark = work.mark
    bdx = work.buf_dx
    bdz = work.buf_dz
    over = work.over
    for k in range(n):
        i = items[k]
        xi = px[i]
        zi = pz[i]
        ri = rad[i]
        sx = 0.0
        sz = 0.0
        hit = False
        cell = pcell[i]
        ci = cell % ncx
        cj = cell // ncx
        for jz in range(max(cj - 1, 0), min(cj + 2, ncz)):
            for jx in range(max(ci - 1, 0), min(ci + 2, ncx)):
                j = head[jz * ncx + jx]
                while j >= 0:
                    if j != i:
                        ddx = xi - px[j]
                        ddz = zi - pz[j]
                        r2 = ddx * ddx + ddz * ddz
                        cij = ri + rad[j]
                        c2 = cij * cij
                        if r2 < c2 and r2 > 1e-30 * c2:
                            r = math.sqrt(r2)
                            hit = True
                            if cij - r > worst * cij:
                                worst = (cij - r) / cij
                            f = alpha * (cij - r) / r
                            if mark[j]:
                                f *= 0.5
                            sx += f * ddx
                            sz += f * ddz
                    j = nxt[j]
        wx, wz = wall_clamp(xi, zi, geo, ri)
        if wx != xi or wz != zi:
            hit = True
        sx += alpha * (wx - xi)
        sz += alpha * (wz - zi)
        bdx[k] = sx
        bdz[k] = sz
        over[k] = hit
    return worst


@njit(cache=True, nogil=True)
def _apply(g, c, geo, work, p, items, n, n_exit):  # type: ignore[no-untyped-def]
    """Apply the displacements of a sweep of ``items[:n]`` at once; returns the exit count."""
    z_meas = p.z_meas
    px = g.px
    pz = g.pz
    rad = g.rad
    alive = g.alive
    exitq = work.exitq
    stats = work.stats
    bdx = work.buf_dx
    bdz = work.buf_dz
    disp = 0.0
    for k in range(n):
        i = items[k]
        if not alive[i]:
            continue
        if bdx[k] == 0.0 and bdz[k] == 0.0:
            continue
        z_old = pz[i]
        x0 = px[i]
        x1 = x0 + bdx[k]
        z1 = z_old + bdz[k]
        # the move leaves if it crosses the orifice, else it is clamped inside the walls
        # (written out here and in _apply: an inlined helper cost twice the time)
        if wall_exits(x0, z_old, x1, z1, geo, rad[i]):
            px[i] = x1
            pz[i] = z1
            alive[i] = False
            _remove(i, c)
            exitq[n_exit] = i
            stats[ST_EXITS] += 1.0
            n_exit += 1
        else:
            x, z = wall_clamp(x1, z1, geo, rad[i])
            px[i] = x
            pz[i] = z
            cell = cell_of(x, z, c.grid)
            if cell != c.pcell[i]:
                _remove(i, c)
                _insert(i, cell, c)
        if 0.0 <= z_old <= z_meas:
            disp += z_old - pz[i]
    stats[ST_DISP] += disp
    stats[ST_SWEEPS] += 1.0
    return n_exit


@njit(cache=True, nogil=True)
def _next_items(g, c, work, items, n, out):  # type: ignore[no-untyped-def]
    """The grains the next sweep must visit, into ``out``; returns their count.

    Those of ``items[:n]`` that met an overlap, and the movable grains around
    them (only they can overlap now). A sweep over them gives exactly the
    displacements a sweep over every movable grain would: the others met no
    overlap before, and none of their neighbours moved.
    """
    grid = c.grid
    ncx = int(grid[3])
    ncz = int(grid[4])
    over = work.over
    alive = g.alive
    in_list = work.in_list
    mark = work.mark
    head = c.head
    nxt = c.nxt
    pcell = c.pcell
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
        cell = pcell[i]
        ci = cell % ncx
        cj = cell // ncx
        for jz in range(max(cj - 1, 0), min(cj + 2, ncz)):
            for jx in range(max(ci - 1, 0), min(ci + 2, ncx)):
                j = head[jz * ncx + jx]
                while j >= 0:
                    if mark[j] and not in_list[j]:
                        in_list[j] = True
                        out[m] = j
                        m += 1
                    j = nxt[j]
    for k in range(m):
        in_list[out[k]] = False
    return m


@njit(cache=True, nogil=True)
def relax_step(g, c, geo, work, p, reg, n_exit):  # type: ignore[no-untyped-def]
    """One relaxation sweep over every grain within ``reg.radius`` of ``(reg.cx, reg.cz)``.

    Each overlapping pair is pushed apart along the line of centres by
    ``p.alpha * overlap`` -- half each when both are movable, all of it on the
    movable one against a fixed grain outside -- and a movable grain
    overlapping a wall by ``p.alpha`` times that overlap; all displacements
    computed first, then applied at once (moves that cross the orifice leave,
    others are clamped inside the walls). ``work.stats[ST_WORST]``: the largest
    overlap met before the sweep, relative to the pair's contact distance.
    Returns the exit count.
    """
    n = _gather(g, c, work, reg)
    work.stats[ST_WORST] = _sweep(g, c, geo, work, p.alpha, work.buf_idx, n)
    n_exit = _apply(g, c, geo, work, p, work.buf_idx, n, n_exit)
    for k in range(n):
        work.mark[work.buf_idx[k]] = False
    return n_exit


@njit(cache=True, nogil=True)
def relax_region(g, c, geo, work, pairs, p, reg, n_exit):  # type: ignore[no-untyped-def]
    """Relax the region ``reg`` until no movable grain overlaps by more than ``p.relax_tol``.

    One sweep over every movable grain (the grains within ``reg.radius`` of
    its centre when the relaxation starts), then, with ``relax_tol > 0``, sweeps
    over only the grains that met an overlap in the sweep before and the
    movable grains around them (the same displacements as full sweeps, at a
    fraction of the cost), until a check finds no pair with a movable grain
    overlapping by more than ``relax_tol`` times its contact distance (at most
    ``MAX_SWEEPS`` sweeps), or (after ``5 STALL`` sweeps) until ``STALL`` sweeps
    cut the worst overlap by less than 10 % (a jammed region; counted in
    ``ST_STALLS``); ``relax_tol = 0``: exactly one sweep. With ``relax_tol > 0``
    the first sweep makes the pair lists (margin ``PAIR_MARGIN p.d``) that the
    later sweeps read, and is followed by a check alone, over those lists
    (each pair once, no displacement): most relaxations end there, since after
    a block move nearly every movable grain overlaps a little and the next
    sweep would visit them all. A sweep after a grain has moved more than half the
    margin since makes them again (over every movable grain: the grains that
    met no overlap and have no moving neighbour get no displacement, so that
    is the same sweep; counted in ``ST_REBUILDS``); if the lists do not fit in
    ``pairs.j``, the later sweeps read the cells. Returns the exit count.
    """
    stats = work.stats
    stats[ST_RELAXATIONS] += 1.0
    n_mov = _gather(g, c, work, reg)
    alpha = p.alpha
    tol = p.relax_tol
    items = work.buf_idx
    margin = PAIR_MARGIN * p.d
    limit = 0.25 * margin * margin  # (margin / 2)^2
    listed = False
    if tol > 0.0:
        worst, listed = _sweep_record(g, c, geo, work, pairs, alpha, items, n_mov, margin)
    else:
        worst = _sweep(g, c, geo, work, alpha, items, n_mov)
    stats[ST_WORST] = worst
    n_exit = _apply(g, c, geo, work, p, items, n_mov, n_exit)
    drift = 0.0  # the largest squared displacement since the lists were made (m^2)
    if listed:
        drift = _drift(g, pairs, items, n_mov)
    done = tol <= 0.0  # one sweep
    if listed and not done and drift <= limit:
        # after the first sweep nearly every movable grain still overlaps a little, so
        # the next sweep would visit them all; most relaxations end here, at a check
        # alone, from the pair lists
        worst = _worst_pairs(g, work, pairs, items, n_mov)
        if worst <= tol:
            stats[ST_WORST] = worst
            stats[ST_CHECKS] += 1.0
            done = True
    if not done:
        cur = items
        n = n_mov
        mark_worst = 1e300  # the worst overlap STALL sweeps ago
        for it in range(MAX_SWEEPS - 1):
            if listed and drift > limit:
                stats[ST_REBUILDS] += 1.0
                cur = items
                n = n_mov
                worst, listed = _sweep_record(g, c, geo, work, pairs, alpha, cur, n, margin)
                drift = 0.0
            else:
                out = work.list_a if it % 2 == 0 else work.list_b
                if listed:
                    n = _next_items_pairs(g, work, pairs, cur, n, out)
                    cur = out
                    worst = _sweep_pairs(g, geo, work, pairs, alpha, cur, n)
                else:
                    n = _next_items(g, c, work, cur, n, out)
                    cur = out
                    worst = _sweep(g, c, geo, work, alpha, cur, n)
            stats[ST_WORST] = worst
            if worst <= tol:
                stats[ST_CHECKS] += 1.0
                break
            n_exit = _apply(g, c, geo, work, p, cur, n, n_exit)
            if listed:
                drift = max(drift, _drift(g, pairs, cur, n))
            if it >= 5 * STALL and it % STALL == 0:
                # a region that cannot be relaxed (grains jammed between walls and the
                # fixed grains around it) stops once STALL sweeps cut its worst overlap
                # by < 10 %
                if worst > 0.9 * mark_worst:
                    stats[ST_STALLS] += 1.0
                    break
                mark_worst = worst
    for k in range(n_mov):
        work.mark[items[k]] = False
    return n_exit
