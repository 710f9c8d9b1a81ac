"""Relaxation kernels of the ``spot`` backend (see :mod:`granflow_spot._kernels`).

A relaxation sweep pushes overlapping grains apart (Jacobi: every
displacement computed from the positions before the sweep, then all applied
at once). :func:`relax_step` is one sweep; :func:`relax_region` makes one
sweep and then, until no pair with a movable grain overlaps by more than
``relax_tol`` times its contact distance, repair sweeps in which only the
pairs above ``relax_tol`` push (issue #20, item 6). The sweeps, and the
checks, read the neighbour lists of :mod:`granflow_spot._pairs`, kept across
relaxations and made again (every grain, from the cell list) only once a
grain has moved more than half their margin since they were made: the same
displacements as a sweep over the 3x3 cells, up to the order of summation.

Repair sweeps instead of further full sweeps (measured on the benchmark's
paper silo, one run of 0.5 s + 1.5 s, seed 2005, against the code before):
further full sweeps pushed every small overlap again in the 18 % of
relaxations whose check failed, visited nearly every movable grain each
time, and stalled in 0.24 % of relaxations (a region whose worst pair, in
99.5 % of the stalls between two movable grains, stayed at 1.0-1.7 % after
120 sweeps); repair sweeps visit the grains of the pairs above ``relax_tol``
(the first) or the grains the sweep before pushed and their movable
neighbours (the others), and stall in 0.011 %. CPU per run 34.0 s against
40.4 s (the two side by side on the 2-core development machine), the share
of the block moves that relaxation gives back 0.149 against 0.168 (one sweep
per relaxation: 0.165), every pair with a movable grain within 1 % in both.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from granflow_spot._cells import (
    PAIR_SLOTS,
    ST_CHECKS,
    ST_DISP,
    ST_EXITS,
    ST_LIST_BUILDS,
    ST_MOVABLE,
    ST_REBUILDS,
    ST_RELAXATIONS,
    ST_STALLS,
    ST_SWEEPS,
    ST_WORST,
    Path,
    _insert,
    _remove,
    cell_of,
    clear_of_walls,
    leaves,
    to_walls,
)
from granflow_spot._pairs import (
    FAR,
    PAIR_MARGIN,
    _drift_ok,
    _next_items,
    _sweep,
    _worst,
    build_pairs,
    pairs_ok,
)

__all__ = ["MAX_SWEEPS", "PAIR_MARGIN", "PAIR_SLOTS", "STALL", "ensure_pairs", "relax_path",
           "relax_region", "relax_step"]

#: Most relaxation sweeps after one spot step (``SpotParams.relax_tol``).
MAX_SWEEPS = 400
#: After 5 STALL sweeps, a relaxation gives up once STALL sweeps cut its worst overlap
#: by less than 10 %.
STALL = 20


@njit(cache=True, nogil=True)
def _disk(reg):  # type: ignore[no-untyped-def]
    """The region ``reg`` (a disk) as a :class:`~granflow_spot._cells.Path` of one point."""
    return Path(np.full(1, reg.cx), np.full(1, reg.cz), np.full(1, reg.radius), 1)


@njit(cache=True, nogil=True)
def _gather(g, c, work, path):  # type: ignore[no-untyped-def]
    """The movable grains of ``path`` into ``work.buf_idx``, marked; returns their number.

    A grain is movable when it lies within ``path.mr[t]`` of ``(path.mx[t],
    path.mz[t])`` for some ``t < path.n``: the cells of the bounding box of
    those disks are searched once, and each grain in them is tested against
    the points until one holds it.
    """
    grid = c.grid
    h = grid[2]
    ncx = int(grid[3])
    ncz = int(grid[4])
    mx = path.mx
    mz = path.mz
    mr = path.mr
    m = path.n
    x_lo = 1e300
    x_hi = -1e300
    z_lo = 1e300
    z_hi = -1e300
    for t in range(m):
        x_lo = min(x_lo, mx[t] - mr[t])
        x_hi = max(x_hi, mx[t] + mr[t])
        z_lo = min(z_lo, mz[t] - mr[t])
        z_hi = max(z_hi, mz[t] + mr[t])
    ix0 = min(max(int(math.floor((x_lo - grid[0]) / h)), 0), ncx - 1)
    ix1 = min(max(int(math.floor((x_hi - grid[0]) / h)), 0), ncx - 1)
    iz0 = min(max(int(math.floor((z_lo - grid[1]) / h)), 0), ncz - 1)
    iz1 = min(max(int(math.floor((z_hi - grid[1]) / h)), 0), ncz - 1)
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
                x = px[j]
                z = pz[j]
                for t in range(m):
                    ddx = x - mx[t]
                    ddz = z - mz[t]
                    if ddx * ddx + ddz * ddz < mr[t] * mr[t]:
                        buf_idx[n] = j
                        mark[j] = True
                        n += 1
                        break
                j = nxt[j]
    return n


@njit(cache=True, nogil=True)
def _apply(g, c, geo, work, pairs, p, items, n, n_exit):  # type: ignore[no-untyped-def]
    """Apply the displacements of a sweep of ``items[:n]`` at once; returns the exit count.

    A grain that moves more than half the lists' margin from where it was
    listed marks the lists invalid (``pairs.state[0] = 0``); one that leaves
    gets a far reference (listed again when it comes back).
    """
    z_meas = p.z_meas
    margin = PAIR_MARGIN * p.d
    limit = 0.25 * margin * margin
    px = g.px
    pz = g.pz
    rad = g.rad
    alive = g.alive
    exitq = work.exitq
    stats = work.stats
    bdx = work.buf_dx
    bdz = work.buf_dz
    x_ref = pairs.x_ref
    z_ref = pairs.z_ref
    disp = 0.0
    drift = 0.0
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
        # (written out here and in spot_move: an inlined helper cost twice the time)
        x = x1
        z = z1
        if not clear_of_walls(x1, z1, geo, rad[i]):
            if leaves(x0, z_old, x1, z1, geo, rad[i]):
                alive[i] = False
                _remove(i, c)
                exitq[n_exit] = i
                stats[ST_EXITS] += 1.0
                n_exit += 1
            else:
                x, z = to_walls(x1, z1, geo, rad[i])
        px[i] = x
        pz[i] = z
        if alive[i]:
            cell = cell_of(x, z, c.grid)
            if cell != c.pcell[i]:
                _remove(i, c)
                _insert(i, cell, c)
            ex = x - x_ref[i]
            ez = z - z_ref[i]
            drift = max(drift, ex * ex + ez * ez)
        else:
            x_ref[i] = FAR
            z_ref[i] = FAR
        if 0.0 <= z_old <= z_meas:
            disp += z_old - pz[i]
    if drift > limit:
        pairs.state[0] = 0.0
    stats[ST_DISP] += disp
    stats[ST_SWEEPS] += 1.0
    return n_exit


@njit(cache=True, nogil=True)
def ensure_pairs(g, c, work, pairs, p):  # type: ignore[no-untyped-def]
    """Make the neighbour lists again unless they are valid for every grain (a full pass).

    For a caller that moved grains outside the kernels (re-insertion, tests):
    :func:`granflow_spot._kernels.run_spots` calls it when it starts, and
    :func:`relax_region`, :func:`relax_step` when called on their own. Returns
    False if the lists do not fit in ``pairs.j``.
    """
    margin = PAIR_MARGIN * p.d
    if pairs_ok(g, pairs, 0.25 * margin * margin):
        return True
    work.stats[ST_LIST_BUILDS] += 1.0
    return build_pairs(g, c, pairs, margin)


@njit(cache=True, nogil=True)
def relax_step(g, c, geo, work, pairs, p, reg, n_exit):  # type: ignore[no-untyped-def]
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
    if not ensure_pairs(g, c, work, pairs, p):
        return -1
    n = _gather(g, c, work, _disk(reg))
    work.stats[ST_WORST] = _sweep(g, geo, work, pairs, p.alpha, work.buf_idx, n, 0.0)
    n_exit = _apply(g, c, geo, work, pairs, p, work.buf_idx, n, n_exit)
    for k in range(n):
        work.mark[work.buf_idx[k]] = False
    return n_exit


@njit(cache=True, nogil=True)
def relax_lists(g, c, geo, work, pairs, p, path, n_exit):  # type: ignore[no-untyped-def]
    """:func:`relax_path` for lists kept valid by the kernels (no full pass first).

    Every grain moved outside a relaxation since the lists were last checked
    must be movable in this one (block moves: the path covers them).
    Returns the exit count, or -1 if the lists do not fit in ``pairs.j``.
    One function that calls the sweeps' kernels directly: numba optimises a
    kernel together with every kernel it calls, so each level of calls
    compiled them all again.
    """
    stats = work.stats
    stats[ST_RELAXATIONS] += 1.0
    n_mov = _gather(g, c, work, path)
    stats[ST_MOVABLE] += n_mov
    items = work.buf_idx
    alpha = p.alpha
    tol = p.relax_tol
    margin = PAIR_MARGIN * p.d
    ok = True
    if pairs.state[0] < 0.5 or not _drift_ok(g, pairs, items, n_mov, 0.25 * margin * margin):
        stats[ST_LIST_BUILDS] += 1.0
        ok = build_pairs(g, c, pairs, margin)
    done = not ok
    if not done:
        stats[ST_WORST] = _sweep(g, geo, work, pairs, alpha, items, n_mov, 0.0)
        n_exit = _apply(g, c, geo, work, pairs, p, items, n_mov, n_exit)
        done = tol <= 0.0  # one sweep
    if not done and pairs.state[0] < 0.5:
        stats[ST_REBUILDS] += 1.0
        stats[ST_LIST_BUILDS] += 1.0
        ok = build_pairs(g, c, pairs, margin)
        done = not ok
    cur = items
    n = n_mov
    if not done:
        # after the first sweep nearly every movable grain still overlaps a little; most
        # relaxations end here, at a check alone, which lists the grains of the pairs
        # above tol: the first repair sweep visits them
        worst, n = _worst(g, work, pairs, items, n_mov, tol, work.list_a)
        stats[ST_WORST] = worst
        if worst <= tol or n == 0:  # n == 0: a worst above tol by a rounding of its root
            stats[ST_CHECKS] += 1.0
            done = True
    mark_worst = 1e300  # the worst overlap STALL sweeps ago
    it = 0
    # sweep it reads list_a (it even) or list_b; the first repair sweep (and one after a
    # failed final check) reads the check's list as it is: the grains of the pairs above
    # tol (their neighbours have no pair to repair), later ones the grains pushed and
    # their movable neighbours (_next_items from the other list)
    listed = True
    while not done and it < MAX_SWEEPS - 1:
        out = work.list_a if it % 2 == 0 else work.list_b
        if listed:
            listed = False
        else:
            n = _next_items(g, work, pairs, cur, n, out)
        cur = out
        # repair sweeps: only the pairs overlapping by more than tol push (work.over: the
        # grains they, or a wall, pushed), so the next sweep visits those and their movable
        # neighbours
        worst = _sweep(g, geo, work, pairs, alpha, cur, n, tol)
        stats[ST_WORST] = worst
        if worst <= tol:
            # the sweeps visited only the grains whose pairs changed; the check over every
            # movable grain ends the relaxation (it should not fail: a pair whose grains no
            # repair sweep moved kept the overlap it had at the check that began them)
            it += 1  # the check lists into the next sweep's list (cur is spent)
            worst, n = _worst(g, work, pairs, items, n_mov, tol,
                              work.list_a if it % 2 == 0 else work.list_b)
            stats[ST_WORST] = worst
            if worst <= tol or n == 0:
                stats[ST_CHECKS] += 1.0
                break
            listed = True
            continue
        n_exit = _apply(g, c, geo, work, pairs, p, cur, n, n_exit)
        if pairs.state[0] < 0.5:
            stats[ST_REBUILDS] += 1.0
            stats[ST_LIST_BUILDS] += 1.0
            ok = build_pairs(g, c, pairs, margin)
            if not ok:
                break
        if it >= 5 * STALL and it % STALL == 0:
            # a region that cannot be relaxed (its grains squeezed by the fixed grains
            # around it) stops once STALL sweeps cut its worst overlap by < 10 %
            if worst > 0.9 * mark_worst:
                stats[ST_STALLS] += 1.0
                break
            mark_worst = worst
        it += 1
    for k in range(n_mov):
        work.mark[items[k]] = False
    return n_exit if ok else -1


@njit(cache=True, nogil=True)
def relax_region(g, c, geo, work, pairs, p, reg, n_exit):  # type: ignore[no-untyped-def]
    """Relax the region ``reg`` until no movable grain overlaps by more than ``p.relax_tol``.

    One sweep over every movable grain (the grains within ``reg.radius`` of
    its centre when the relaxation starts), then, with ``relax_tol > 0``, a
    check alone (each pair with a movable grain once, no displacement): most
    relaxations end there. Otherwise repair sweeps, in which only the pairs
    overlapping by more than ``relax_tol`` times their contact distance push,
    over only the grains of those pairs (the first, as the check listed them),
    then over the grains the sweep before pushed and the movable grains around
    them (the same displacements as repair sweeps of every movable grain, to
    rounding of the walls' clamp, at a fraction of the cost), until
    a sweep finds no such pair and a check over every movable grain confirms
    it (at most ``MAX_SWEEPS`` sweeps), or (after ``5 STALL`` sweeps) until
    ``STALL`` sweeps cut the worst overlap by less than 10 % (a jammed region;
    counted in ``ST_STALLS``); ``relax_tol = 0``: exactly one sweep. Neighbours
    come from the lists ``pairs`` (:mod:`granflow_spot._pairs`), checked over every grain first
    (:func:`ensure_pairs`) and made again between sweeps once a grain has
    moved more than half their margin (``ST_REBUILDS``). Returns the exit
    count, or -1 if the lists do not fit in ``pairs.j`` (the caller raises).
    """
    if not ensure_pairs(g, c, work, pairs, p):
        return -1
    return relax_lists(g, c, geo, work, pairs, p, _disk(reg), n_exit)


@njit(cache=True, nogil=True)
def relax_path(g, c, geo, work, pairs, p, path, n_exit):  # type: ignore[no-untyped-def]
    """:func:`relax_region` over the region of a spot's path ``path`` (a ``Path`` record).

    The movable grains are those within ``path.mr[t]`` of ``(path.mx[t],
    path.mz[t])`` for some ``t < path.n`` (the union of those disks), when
    the relaxation starts; otherwise as :func:`relax_region`.
    """
    if not ensure_pairs(g, c, work, pairs, p):
        return -1
    return relax_lists(g, c, geo, work, pairs, p, path, n_exit)
