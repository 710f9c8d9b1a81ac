"""numba kernels of the ``spot`` backend (imported lazily, inside ``solve``).

State, passed as named records (namedtuples, so a swapped argument fails to
compile instead of running): :class:`Grains` (centres ``px, pz`` and radii
``rad`` in m, ``alive`` flags), :class:`Cells` (a cell list of square cells
of side ``h``, at least the largest contact distance, so a 3x3 block of
cells holds every contact, kept up to date as grains move: doubly linked
lists ``head[cell]``, ``nxt[i]``, ``prv[i]``, ``pcell[i]``; ``grid`` is
``[x0, z0, h, ncx, ncz]``, indices clamped to the grid), :class:`Work`
(scratch arrays, the exit queue and the statistics, read by the ``ST_*``
names) and :class:`SpotParams`. The walls are the wall array of
:class:`granflow.numerics.packing.Container`; every wall test is
:mod:`granflow.numerics.walls` (the same functions as the numpy reference's,
compiled): a grain leaves only when its move crosses the orifice
(:func:`~granflow.numerics.walls.exits`), any other move is clamped inside
(:func:`~granflow.numerics.walls.clamp`).

Spots are processed one at a time, from birth at the orifice until they
leave the top of the packing (their transit is instantaneous on the frame
scale). Randomness comes from the ``numpy.random.Generator`` passed in
(numba shares its bit generator, so runs are reproducible from the seed).
The kernels release the GIL (``nogil=True``), so independent runs proceed in
parallel on threads.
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
#: grains of a sweep, the sweep lists ``list_a``, ``list_b`` (``in_list`` flags) and
#: ``over`` (a grain of the sweep met an overlap).
Work = namedtuple("Work", ["stats", "exitq", "buf_idx", "buf_dx", "buf_dz", "mark", "list_a",
                           "list_b", "in_list", "over"])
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
# z_meas (m), block moves and relaxation; ST_BLOCK: the block moves' share alone.
ST_MOVES, ST_SWEEPS, ST_DISP, ST_EXITS, ST_SPOTS, ST_WORST, ST_STALLS = range(7)
ST_RELAXATIONS, ST_CHECKS, ST_BLOCK = 7, 8, 9
N_STATS = 10
#: Most relaxation sweeps after one spot step (``SpotParams.relax_tol``).
MAX_SWEEPS = 400
#: After 5 STALL sweeps, a relaxation gives up once STALL sweeps cut its worst overlap
#: by less than 10 %.
STALL = 20


def work_arrays(n: int) -> Work:
    """Fresh scratch arrays for ``n`` grains."""
    return Work(np.zeros(N_STATS), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n),
                np.zeros(n), np.zeros(n, np.bool_), np.zeros(n, np.int64),
                np.zeros(n, np.int64), np.zeros(n, np.bool_), np.zeros(n, np.bool_))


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


@njit(cache=True, nogil=True)
def spot_move(g, c, geo, work, p, mv, n_exit):  # type: ignore[no-untyped-def]
    """Move every grain within ``p.rs`` of ``(mv.mx, mv.mz)`` by ``-p.w (mv.dx, mv.dz)``.

    Grain ``i`` is kept ``rad[i]`` from the walls; a grain whose move crosses
    the orifice leaves (``alive`` cleared, appended to ``work.exitq``).
    Returns the exit count.
    """
    grid = c.grid
    rs = p.rs
    mx = mv.mx
    mz = mv.mz
    h = grid[2]
    ncx = int(grid[3])
    ncz = int(grid[4])
    ix0 = min(max(int(math.floor((mx - rs - grid[0]) / h)), 0), ncx - 1)
    ix1 = min(max(int(math.floor((mx + rs - grid[0]) / h)), 0), ncx - 1)
    iz0 = min(max(int(math.floor((mz - rs - grid[1]) / h)), 0), ncz - 1)
    iz1 = min(max(int(math.floor((mz + rs - grid[1]) / h)), 0), ncz - 1)
    rs2 = rs * rs
    buf_idx = work.buf_idx
    px = g.px
    pz = g.pz
    head = c.head
    nxt = c.nxt
    n = 0
    for iz in range(iz0, iz1 + 1):
        # only the cells of this row that the disk reaches
        zb0 = grid[1] + iz * h
        gap = 0.0
        if mz < zb0:
            gap = zb0 - mz
        elif mz > zb0 + h:
            gap = mz - zb0 - h
        if gap >= rs and iz0 != iz1:
            continue
        half_w = math.sqrt(max(rs2 - gap * gap, 0.0))
        jx0 = min(max(int(math.floor((mx - half_w - grid[0]) / h)), ix0), ix1)
        jx1 = min(max(int(math.floor((mx + half_w - grid[0]) / h)), ix0), ix1)
        row = iz * ncx
        for ix in range(jx0, jx1 + 1):
            j = head[row + ix]
            while j >= 0:
                ddx = px[j] - mx
                ddz = pz[j] - mz
                if ddx * ddx + ddz * ddz < rs2:
                    buf_idx[n] = j
                    n += 1
                j = nxt[j]
    disp = 0.0
    mdx = p.w * mv.dx
    mdz = p.w * mv.dz
    z_meas = p.z_meas
    rad = g.rad
    alive = g.alive
    exitq = work.exitq
    stats = work.stats
    for k in range(n):
        i = buf_idx[k]
        z_old = pz[i]
        x0 = px[i]
        x1 = x0 - mdx
        z1 = z_old - mdz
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
            cell = cell_of(x, z, grid)
            if cell != c.pcell[i]:
                _remove(i, c)
                _insert(i, cell, c)
        if 0.0 <= z_old <= z_meas:
            disp += z_old - pz[i]
    work.stats[ST_DISP] += disp
    work.stats[ST_BLOCK] += disp
    work.stats[ST_MOVES] += 1.0
    return n_exit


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
def relax_region(g, c, geo, work, p, reg, n_exit):  # type: ignore[no-untyped-def]
    """Relax the region ``reg`` until no movable grain overlaps by more than ``p.relax_tol``.

    One sweep over every movable grain (the grains within ``reg.radius`` of
    its centre when the relaxation starts), then, with ``relax_tol > 0``, sweeps
    over only the grains that met an overlap in the sweep before and the
    movable grains around them (the same displacements as full sweeps, at a
    fraction of the cost), until a check finds no pair with a movable grain
    overlapping by more than ``relax_tol`` times its contact distance (at most
    ``MAX_SWEEPS`` sweeps), or (after ``5 STALL`` sweeps) until ``STALL`` sweeps
    cut the worst overlap by less than 10 % (a jammed region; counted in
    ``ST_STALLS``); ``relax_tol = 0``: exactly one sweep. Returns the exit count.
    """
    stats = work.stats
    stats[ST_RELAXATIONS] += 1.0
    n_mov = _gather(g, c, work, reg)
    alpha = p.alpha
    tol = p.relax_tol
    stats[ST_WORST] = _sweep(g, c, geo, work, alpha, work.buf_idx, n_mov)
    n_exit = _apply(g, c, geo, work, p, work.buf_idx, n_mov, n_exit)
    if tol > 0.0:
        cur = work.buf_idx
        n = n_mov
        mark_worst = 1e300  # the worst overlap STALL sweeps ago
        for it in range(MAX_SWEEPS - 1):
            out = work.list_a if it % 2 == 0 else work.list_b
            n = _next_items(g, c, work, cur, n, out)
            cur = out
            worst = _sweep(g, c, geo, work, alpha, cur, n)
            stats[ST_WORST] = worst
            if worst <= tol:
                stats[ST_CHECKS] += 1.0
                break
            n_exit = _apply(g, c, geo, work, p, cur, n, n_exit)
            if it >= 5 * STALL and it % STALL == 0:
                # a region that cannot be relaxed (grains jammed between walls and the
                # fixed grains around it) stops once STALL sweeps cut its worst overlap
                # by < 10 %
                if worst > 0.9 * mark_worst:
                    stats[ST_STALLS] += 1.0
                    break
                mark_worst = worst
    for k in range(n_mov):
        work.mark[work.buf_idx[k]] = False
    return n_exit


@njit(cache=True, nogil=True)
def run_spots(g, c, geo, work, p, z_delete, n_spots, disp_target, rng, n_exit):  # type: ignore[no-untyped-def]
    """Run up to ``n_spots`` spots, one after the other; returns the exit count.

    A spot is born at a uniformly random point of the orifice's legal range
    for its centre (:func:`granflow.numerics.walls.x_range` with the wall
    buffer), its centre ``rs`` below the orifice plane (so the exit region is
    swept by the whole spot, and in steady state the exit flux equals the
    bulk flux), steps ``dz_s`` up and ``N(0, 2 b dz_s)`` sideways, the new
    centre truncated to that range at its height; each step moves the grains
    within ``rs`` of its midpoint by ``-w`` times the (truncated) step; with
    ``relax = k > 0`` a relaxation follows every ``k``-th step, over the
    region the spot disturbed since the last one (within ``rs + d + l/2`` of
    the midpoint between the spot's centres then and now, ``l`` the path
    length in between), by :func:`relax_region`; the same when the spot
    leaves, for its steps since the last relaxation. The spot is deleted once
    its centre is above ``z_delete``. Stops early once ``stats[ST_DISP]``
    reaches ``disp_target`` (m).
    """
    stats = work.stats
    dzs = p.dzs
    rs = p.rs
    buf = p.buf
    relax = p.relax
    sig = math.sqrt(2.0 * p.b * dzs)
    radius = rs + p.d
    for _ in range(n_spots):
        if stats[ST_DISP] >= disp_target:
            break
        stats[ST_SPOTS] += 1.0
        sz = -rs  # born below the orifice plane: it sweeps the whole exit region
        lo, hi = wall_x_range(sz, geo, buf)
        sx = lo + (hi - lo) * rng.random()
        k = 0
        ax = sx  # centre at the last relaxation, and the path length since
        az = sz
        path = 0.0
        while sz <= z_delete:
            nz = sz + dzs
            nx = sx + sig * rng.normal()
            lo, hi = wall_x_range(nz, geo, buf)
            nx = min(max(nx, lo), hi)
            ddx = nx - sx
            n_exit = spot_move(g, c, geo, work, p, Move(sx + 0.5 * ddx, sz + 0.5 * dzs, ddx, dzs),
                               n_exit)
            sx = nx
            sz = nz
            path += math.sqrt(ddx * ddx + dzs * dzs)
            k += 1
            last = sz > z_delete  # the spot leaves: relax what it moved since the last time
            if relax > 0 and (k % relax == 0 or (last and k % relax != 0)):
                # every grain moved since the last relaxation lies within rs of the
                # path, so within rs + path / 2 of the chord's midpoint
                reg = Region(0.5 * (ax + sx), 0.5 * (az + sz), radius + 0.5 * path)
                n_exit = relax_region(g, c, geo, work, p, reg, n_exit)
                ax = sx
                az = sz
                path = 0.0
    return n_exit


@njit(cache=True, nogil=True)
def max_overlap(g, c):  # type: ignore[no-untyped-def]
    """Largest pair overlap ``rad_i + rad_j - |r_i - r_j|`` of live grains (m; <= 0: none)."""
    grid = c.grid
    ncx = int(grid[3])
    ncz = int(grid[4])
    worst = -grid[2]
    px = g.px
    pz = g.pz
    rad = g.rad
    head = c.head
    nxt = c.nxt
    for i in range(px.size):
        if not g.alive[i]:
            continue
        cell = cell_of(px[i], pz[i], grid)
        ci = cell % ncx
        cj = cell // ncx
        for jz in range(max(cj - 1, 0), min(cj + 2, ncz)):
            for jx in range(max(ci - 1, 0), min(ci + 2, ncx)):
                j = head[jz * ncx + jx]
                while j >= 0:
                    if j > i:
                        ddx = px[i] - px[j]
                        ddz = pz[i] - pz[j]
                        r2 = ddx * ddx + ddz * ddz
                        cij = rad[i] + rad[j]
                        if r2 < cij * cij:
                            ov = cij - math.sqrt(r2)
                            if ov > worst:
                                worst = ov
                    j = nxt[j]
    return worst
