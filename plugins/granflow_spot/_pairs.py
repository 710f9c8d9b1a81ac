"""Pair lists of a relaxation (see :func:`granflow_spot._relax.relax_region`).

The first sweep of a relaxation with a tolerance looks up neighbours in the
cell list and records, for every movable grain, the live grains within its
contact distance plus a margin (:func:`_sweep_record`, into a
:class:`~granflow_spot._cells.Pairs` record). Later sweeps
(:func:`_sweep_pairs`, :func:`_next_items_pairs`) and the check that ends
the relaxation (:func:`_worst_pairs`) read those lists instead of the 3x3
cells. While no grain has moved more than half the margin since the lists
were made (:func:`_drift`), every pair in contact is in them (two centres
approach by at most the sum of their displacements), so a sweep over the
lists gives exactly the displacements of a sweep over the cells, up to the
order of summation.
"""

from __future__ import annotations

import math

from numba import njit

from granflow_spot._cells import wall_clamp

__all__: list[str] = []


@njit(cache=True, nogil=True)
def _sweep_record(g, c, geo, work, pairs, alpha, items, n, margin):  # type: ignore[no-untyped-def]
    """:func:`_sweep` that also makes the pair lists of ``items[:n]``; ``(worst, made)``.

    Grain ``i``'s list: the live grains closer than its contact distance plus
    ``margin`` (m), met in the cell order the sweep adds them up in, and its
    position ``x_ref``, ``z_ref``. ``made`` is False when ``pairs.j`` is full
    (the lists are then unusable). A grain of ``items`` that has left is skipped.
    """
    grid = c.grid
    ncx = int(grid[3])
    ncz = int(grid[4])
    worst = 0.0
    px = g.px
    pz = g.pz
    rad = g.rad
    alive = g.alive
    head = c.head
    nxt = c.nxt
    pcell = c.pcell
    mark = work.mark
    bdx = work.buf_dx
    bdz = work.buf_dz
    over = work.over
    pair_at = pairs.at
    pair_n = pairs.n
    pair_j = pairs.j
    cap = pair_j.size
    m = 0
    made = True
    for k in range(n):
        i = items[k]
        pair_at[i] = m
        if not alive[i]:
            pair_n[i] = 0
            bdx[k] = 0.0
            bdz[k] = 0.0
            over[k] = False
            continue
        xi = px[i]
        zi = pz[i]
        ri = rad[i]
        pairs.x_ref[i] = xi
        pairs.z_ref[i] = zi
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
                        cm = cij + margin
                        if r2 < cm * cm:
                            if m < cap:
                                pair_j[m] = j
                                m += 1
                            else:
                                made = False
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
        pair_n[i] = m - pair_at[i]
        wx, wz = wall_clamp(xi, zi, geo, ri)
        if wx != xi or wz != zi:
            hit = True
        sx += alpha * (wx - xi)
        sz += alpha * (wz - zi)
        bdx[k] = sx
        bdz[k] = sz
        over[k] = hit
    return worst, made


@njit(cache=True, nogil=True)
def _sweep_pairs(g, geo, work, pairs, alpha, items, n):  # type: ignore[no-untyped-def]
    """:func:`_sweep` over the pair lists instead of the cells (the same displacements)."""
    worst = 0.0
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
                hit = True
                if cij - r > worst * cij:
                    worst = (cij - r) / cij
                f = alpha * (cij - r) / r
                if mark[j]:
                    f *= 0.5
                sx += f * ddx
                sz += f * ddz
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
def _worst_pairs(g, work, pairs, items, n):  # type: ignore[no-untyped-def]
    """Worst overlap (relative to the contact distance) of a pair with a grain of ``items[:n]``.

    The check alone, over the pair lists: each pair once (a pair of two
    listed movable grains from the lower index), no displacement, no square
    root but the last. ``items[:n]`` must be every movable grain (``work.mark``).
    """
    px = g.px
    pz = g.pz
    rad = g.rad
    alive = g.alive
    mark = work.mark
    pair_at = pairs.at
    pair_n = pairs.n
    pair_j = pairs.j
    q_min = 1.0  # the smallest (distance / contact distance)^2 of an overlapping pair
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
    return 1.0 - math.sqrt(q_min)


@njit(cache=True, nogil=True)
def _drift(g, pairs, items, n):  # type: ignore[no-untyped-def]
    """Largest squared distance (m^2) of a live grain of ``items[:n]`` from where it was listed."""
    px = g.px
    pz = g.pz
    alive = g.alive
    x_ref = pairs.x_ref
    z_ref = pairs.z_ref
    out = 0.0
    for k in range(n):
        i = items[k]
        if alive[i]:
            ex = px[i] - x_ref[i]
            ez = pz[i] - z_ref[i]
            out = max(out, ex * ex + ez * ez)
    return out


@njit(cache=True, nogil=True)
def _next_items_pairs(g, work, pairs, items, n, out):  # type: ignore[no-untyped-def]
    """:func:`_next_items` with the movable neighbours read from the pair lists."""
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
