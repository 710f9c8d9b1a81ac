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

The records and the cell list live in :mod:`granflow_spot._cells`, the
relaxation (:func:`relax_step`, :func:`relax_region`) in
:mod:`granflow_spot._relax` and its neighbour lists (:class:`Pairs`, kept
across relaxations) in :mod:`granflow_spot._pairs`; this module re-exports
them. (Numba's cache of
a kernel is keyed on its own file; this module deletes, when imported, the
package's cached kernels older than any of those modules or the toolkit
modules they inline: :func:`_drop_stale_cache`.)
:func:`spot_move` is inlined into :func:`run_spots` (numba ``inline="always"``):
called, every move paid for its record arguments, and five more arrays in
:class:`Work` made moves twice as slow.

Spots are processed one at a time, from birth at the orifice until they
leave the top of the packing (their transit is instantaneous on the frame
scale). Randomness comes from the ``numpy.random.Generator`` passed in
(numba shares its bit generator, so runs are reproducible from the seed).
The kernels release the GIL (``nogil=True``), so independent runs proceed in
parallel on threads.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from granflow.numerics.particles import GEO_HOPPER, GEO_L2, GEO_W2, GEO_XC
from granflow_spot._cells import (
    N_STATS,
    PAIR_SLOTS,
    ST_BLOCK,
    ST_CHECKS,
    ST_DISP,
    ST_EXITS,
    ST_LIST_BUILDS,
    ST_MOVABLE,
    ST_MOVES,
    ST_REBUILDS,
    ST_RELAXATIONS,
    ST_SPOTS,
    ST_STALLS,
    ST_SWEEPS,
    ST_WORST,
    Cells,
    Grains,
    Move,
    Pairs,
    Path,
    Region,
    SpotParams,
    Work,
    _insert,
    _remove,
    build_cells,
    cell_of,
    clear_of_walls,
    leaves,
    pair_arrays,
    to_walls,
    wall_x_range,
    work_arrays,
)
from granflow_spot._pairs import FAR
from granflow_spot._relax import (
    MAX_SWEEPS,
    PAIR_MARGIN,
    STALL,
    ensure_pairs,
    relax_lists,
    relax_path,
    relax_region,
    relax_step,
)

__all__ = [
    "MAX_SWEEPS", "N_STATS", "PAIR_MARGIN", "PAIR_SLOTS", "PATH_REGION", "REGION_MARGIN",
    "STALL", "ST_BLOCK", "ST_CHECKS", "ST_DISP", "ST_EXITS", "ST_LIST_BUILDS", "ST_MOVABLE",
    "ST_MOVES", "ST_REBUILDS", "ST_RELAXATIONS", "ST_SPOTS", "ST_STALLS", "ST_SWEEPS",
    "ST_WORST", "Cells", "Grains", "Move", "Pairs", "Path", "Region", "SpotParams", "Work",
    "build_cells", "cell_of", "ensure_pairs", "max_overlap", "pair_arrays", "relax_lists",
    "relax_path", "relax_region", "relax_step", "run_spots", "spot_move", "spot_x_range",
    "work_arrays",
]


#: The relaxation region after block moves (see :func:`run_spots`): ``False`` (the model as
#: calibrated), the grains within ``rs + REGION_MARGIN d + l/2`` of the midpoint of the
#: chord of the spot's path since the last relaxation (``l`` its length); ``True``, the
#: grains within ``rs + REGION_MARGIN d`` of at least one of its steps' midpoints (about
#: 53 movable grains instead of 100 in the paper silo). The path region is a different
#: model: in whole runs of the paper silo (4 seeds, 0.3 s) it gave back 0.189 of the block
#: moves against 0.175, the centre speed fell 6 %, and 3.6 times as many relaxations
#: stalled (1.6 sweeps per relaxation -> 2.5; measured before the repair sweeps); so it
#: is off. Numba freezes both constants when it compiles: clear the ``__pycache__`` after
#: changing them.
PATH_REGION = False
REGION_MARGIN = 1.0


@njit(cache=True, nogil=True, inline="always")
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
        # (written out here and in _apply: an inlined helper cost twice the time); most
        # moves end clear of every wall, where neither can apply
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
def spot_x_range(z, geo, buf):  # type: ignore[no-untyped-def]
    """The range ``[lo, hi]`` of a spot centre at height ``z`` (m).

    ``buf`` from the side walls and the funnel
    (:func:`granflow.numerics.walls.x_range`), and below the height ``buf``
    also anywhere over the orifice opening ``|x - a| <= W/2`` (``a`` its
    axis): spots are the sources of the Kinematic Model, whose boundary
    condition is a uniform speed over the whole orifice. Keeping ``buf`` from
    the orifice corners too (the first version of the shared walls) narrowed
    the source to ``W - 2 buf`` near ``z = 0``: in the paper silo
    (W = 5.3 d, 1 run of 0.1 s after 0.1 s) the fitted b at z1 = 9.1 d was
    1.16-1.19 d (3 seeds) against 1.22-1.40 d, mean 1.29 d (9 seeds), with
    the whole opening.
    """
    lo, hi = wall_x_range(z, geo, buf)
    if z < buf:
        a = 0.0 if geo[GEO_HOPPER] > 0.5 else geo[GEO_XC]
        lo = max(min(lo, a - geo[GEO_W2]), -geo[GEO_L2] + buf)
        hi = min(max(hi, a + geo[GEO_W2]), geo[GEO_L2] - buf)
    return lo, hi


@njit(cache=True, nogil=True)
def run_spots(g, c, geo, work, pairs, p, z_delete, n_spots, disp_target, rng, n_exit):  # type: ignore[no-untyped-def]
    """Run up to ``n_spots`` spots, one after the other; returns the exit count.

    A spot is born at a uniformly random point of the orifice's range for
    its centre (:func:`spot_x_range`), its centre ``rs`` below the orifice
    plane (so the exit region is swept by the whole spot, and in steady
    state the exit flux equals the bulk flux), steps ``dz_s`` up and ``N(0,
    2 b dz_s)`` sideways, the new centre truncated to that range at its
    height; each step moves the grains within ``rs`` of its midpoint by
    ``-w`` times the (truncated) step; with ``relax = k > 0`` a relaxation
    follows every ``k``-th step, over the region the spot disturbed since
    the last one: with :data:`PATH_REGION` off (the default), the grains within
    ``rs + d + l/2`` of the midpoint between the spot's centres then and now
    (``l`` the path length in between); on, the grains within ``rs + max(d, 2
    w s)`` of at least one of those steps' midpoints (``s`` the step's length;
    a grain a step moved ends within ``rs + w s`` of its midpoint, ``rs + 2 w
    s`` if the walls clamped it); by :func:`relax_path` (as
    :func:`relax_lists`: the lists are checked over every grain once, here);
    the same when the spot leaves, for its steps since the last relaxation.
    The spot is deleted once its centre is above ``z_delete``. Stops early
    once ``stats[ST_DISP]`` reaches ``disp_target`` (m). The relaxations read
    the neighbour lists ``pairs``, checked over every grain when this starts
    (grains re-inserted since).
    """
    if p.relax > 0 and not ensure_pairs(g, c, work, pairs, p):
        raise RuntimeError("spot: the neighbour lists do not fit in pairs.j")
    stats = work.stats
    dzs = p.dzs
    rs = p.rs
    buf = p.buf
    relax = p.relax
    sig = math.sqrt(2.0 * p.b * dzs)
    margin = REGION_MARGIN * p.d
    w2 = 2.0 * p.w
    # the midpoints of the steps since the last relaxation, and their regions' radii
    n_path = max(relax, 1)
    path_x = np.empty(n_path)
    path_z = np.empty(n_path)
    path_r = np.empty(n_path)
    for _ in range(n_spots):
        if stats[ST_DISP] >= disp_target:
            break
        stats[ST_SPOTS] += 1.0
        sz = -rs  # born below the orifice plane: it sweeps the whole exit region
        lo, hi = spot_x_range(sz, geo, buf)
        sx = lo + (hi - lo) * rng.random()
        k = 0
        m = 0  # steps since the last relaxation, their path length, the centre then
        length = 0.0
        ax = sx
        az = sz
        while sz <= z_delete:
            nz = sz + dzs
            nx = sx + sig * rng.normal()
            lo, hi = spot_x_range(nz, geo, buf)
            nx = min(max(nx, lo), hi)
            ddx = nx - sx
            n_before = n_exit
            n_exit = spot_move(g, c, geo, work, p, Move(sx + 0.5 * ddx, sz + 0.5 * dzs, ddx, dzs),
                               n_exit)
            for q in range(n_before, n_exit):  # gone: listed again if it comes back
                pairs.x_ref[work.exitq[q]] = FAR
            step = math.sqrt(ddx * ddx + dzs * dzs)
            if relax > 0 and PATH_REGION:  # a compile-time constant: off, no work per step
                path_x[m] = sx + 0.5 * ddx
                path_z[m] = sz + 0.5 * dzs
                path_r[m] = rs + max(margin, w2 * step)
                m += 1
            length += step
            sx = nx
            sz = nz
            k += 1
            last = sz > z_delete  # the spot leaves: relax what it moved since the last time
            if relax > 0 and (k % relax == 0 or (last and k % relax != 0)):
                # a grain a block move shifted lies within rs + w s of its step's midpoint
                # (+ w s more if clamped at a wall), so within rs + l/2 + 2 w s of the
                # chord's; one it did not shift can overlap only a grain that moved, so
                # every pair that can overlap has a movable grain
                if not PATH_REGION:
                    path_x[0] = 0.5 * (ax + sx)
                    path_z[0] = 0.5 * (az + sz)
                    path_r[0] = rs + margin + 0.5 * length
                    m = 1
                n_exit = relax_lists(g, c, geo, work, pairs, p, Path(path_x, path_z, path_r, m),
                                     n_exit)
                if n_exit < 0:
                    raise RuntimeError("spot: the neighbour lists do not fit in pairs.j")
                m = 0
                length = 0.0
                ax = sx
                az = sz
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


def _stale_files(cache_dir: str, sources: list[str]) -> list[str]:
    """The numba cache files in ``cache_dir`` older than the newest of ``sources``.

    Each index (``*.nbi``) older than the newest source, and its data files
    (``*.nbc`` of the same stem). Missing sources or folders give nothing.
    """
    import glob
    import os

    try:
        newest = max(os.stat(s).st_mtime for s in sources)
    except (OSError, ValueError):
        return []
    out: list[str] = []
    for index in glob.glob(os.path.join(glob.escape(cache_dir), "*.nbi")):
        try:
            if os.stat(index).st_mtime >= newest:
                continue
        except OSError:
            continue
        stem = os.path.basename(index)[: -len(".nbi")]
        out.append(index)
        out.extend(glob.glob(os.path.join(glob.escape(cache_dir), glob.escape(stem) + ".*nbc")))
    return out


def _drop_stale_cache() -> None:
    """Delete this package's cached kernels that are older than any of their sources.

    numba's cache (``cache=True``) checks only the file of the function it
    compiled: after an edit, or a ``git pull``, of :mod:`granflow_spot._relax`,
    ``_pairs``, ``_cells`` or the toolkit modules they inline, :func:`run_spots`
    (whose own file did not change) would load its cached old code (measured
    on the 2-core development machine after the repair sweeps were written:
    the paper-silo benchmark cost 1.62x one sweep, the old relaxation's,
    until the cache was cleared: 1.37x).
    Runs at import, before any kernel loads its cache; errors (a read-only
    cache folder) are ignored, and numba then compiles or loads as before.
    """
    import contextlib
    import os

    from granflow.numerics import packing, particles, walls

    cache = getattr(run_spots, "_cache", None)
    cache_dir = getattr(cache, "_cache_path", None)
    if not isinstance(cache_dir, str) or not os.path.isdir(cache_dir):
        return
    here = os.path.dirname(os.path.abspath(__file__))
    sources = [os.path.join(here, f) for f in ("_cells.py", "_kernels.py", "_pairs.py",
                                                 "_relax.py")]
    sources += [m.__file__ for m in (walls, particles, packing) if m.__file__]
    for f in _stale_files(cache_dir, sources):
        with contextlib.suppress(OSError):
            os.remove(f)


_drop_stale_cache()
