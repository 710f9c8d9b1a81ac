"""numba kernels of the ``spot`` backend (imported lazily, inside ``solve``).

State: grain centres ``px, pz`` (m), radii ``rad`` (m; all ``d/2`` unless
the grains are polydisperse), ``alive`` flags, and a cell list of square
cells of side ``h`` (at least the largest contact distance
``max(rad_i + rad_j)``, so a 3x3 block of cells holds every contact) kept up
to date as grains move (doubly linked
lists: ``head[cell]``, ``nxt[i]``, ``prv[i]``, ``pcell[i]``). The grid array
is ``[x0, z0, h, ncx, ncz]``; indices are clamped to the grid, so grains
outside it stay findable (queries always test distances). The walls are the
array of :class:`granflow.numerics.particles.Container`.

Spots are processed one at a time, from birth at the orifice until they
leave the top of the packing (their transit is instantaneous on the frame
scale). Every kernel is a pure function over arrays; randomness comes from
the ``numpy.random.Generator`` passed in (numba shares its bit generator, so
runs are reproducible from the seed). The kernels release the GIL
(``nogil=True``), so independent runs proceed in parallel on threads.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Indices of the wall array (granflow.numerics.particles.Container.array).
_L2, _W2, _XC, _COT, _SIN, _COS, _HOP = 0, 1, 2, 3, 4, 5, 6
# Indices of the statistics array.
ST_MOVES, ST_RELAX, ST_DISP, ST_EXITS, ST_SPOTS, ST_WORST, ST_STALLS = 0, 1, 2, 3, 4, 5, 6
#: Most relaxation sweeps after one spot step (``run_spots``'s ``relax_tol``).
MAX_SWEEPS = 400
#: After 5 STALL sweeps, a relaxation gives up once STALL sweeps cut its worst overlap
#: by less than 10 %.
STALL = 20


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
def build_cells(px, pz, alive, grid, head, nxt, prv, pcell):  # type: ignore[no-untyped-def]
    """Fill the cell list from scratch."""
    head[:] = -1
    for i in range(px.size):
        nxt[i] = -1
        prv[i] = -1
        pcell[i] = -1
        if alive[i]:
            _insert(i, cell_of(px[i], pz[i], grid), head, nxt, prv, pcell)


@njit(cache=True, nogil=True)
def _insert(i, c, head, nxt, prv, pcell):  # type: ignore[no-untyped-def]
    first = head[c]
    nxt[i] = first
    prv[i] = -1
    if first >= 0:
        prv[first] = i
    head[c] = i
    pcell[i] = c


@njit(cache=True, nogil=True)
def _remove(i, head, nxt, prv, pcell):  # type: ignore[no-untyped-def]
    c = pcell[i]
    if c < 0:
        return
    if prv[i] >= 0:
        nxt[prv[i]] = nxt[i]
    else:
        head[c] = nxt[i]
    if nxt[i] >= 0:
        prv[nxt[i]] = prv[i]
    nxt[i] = -1
    prv[i] = -1
    pcell[i] = -1


@njit(cache=True, nogil=True)
def clamp_inside(x: float, z: float, geo: np.ndarray, m: float):  # type: ignore[no-untyped-def]
    """Project a centre to keep ``m`` from every wall (hard walls); ``z < 0`` is left alone."""
    if geo[_HOP] > 0.5:
        s = geo[_SIN]
        c = geo[_COS]
        if z >= 0.0:  # no funnel below the orifice plane
            sd = (geo[_W2] + z * geo[_COT] - x) * s
            if sd < m:
                x -= (m - sd) * s
                z += (m - sd) * c
            sd = (geo[_W2] + z * geo[_COT] + x) * s
            if sd < m:
                x += (m - sd) * s
                z += (m - sd) * c
        half = geo[_L2] - m
        x = min(max(x, -half), half)
    else:
        half = geo[_L2] - m
        x = min(max(x, -half), half)
        xc = geo[_XC]
        w2 = geo[_W2]
        if z < m and z >= 0.0:
            if abs(x - xc) >= w2:
                z = m
            else:
                # orifice edges: corner points (xc +- W/2, 0)
                ex = xc + w2 if x > xc else xc - w2
                ddx = x - ex
                r2 = ddx * ddx + z * z
                if r2 < m * m:
                    r = math.sqrt(r2)
                    if r > 1e-300:
                        x = ex + ddx * m / r
                        z = z * m / r
                    else:
                        x = ex - m if x > xc else ex + m
    return x, z


@njit(cache=True, nogil=True)
def spot_x_range(z: float, geo: np.ndarray, buf: float):  # type: ignore[no-untyped-def]
    """Allowed range of a spot centre at height ``z`` keeping ``buf`` from the walls."""
    if geo[_HOP] > 0.5:
        zz = max(z, 0.0)  # below the orifice plane: the orifice's range
        half = min(geo[_L2] - buf, geo[_W2] + zz * geo[_COT] - buf / geo[_SIN])
        if half < 0.0:
            half = 0.0
        return -half, half
    lo = -geo[_L2] + buf
    hi = geo[_L2] - buf
    if z < buf:  # below the buffer height only over the orifice
        lo = max(lo, geo[_XC] - geo[_W2])
        hi = min(hi, geo[_XC] + geo[_W2])
    if lo > hi:
        mid = 0.5 * (lo + hi)
        return mid, mid
    return lo, hi


@njit(cache=True, nogil=True)
def spot_move(px, pz, rad, alive, grid, head, nxt, prv, pcell, geo, w, rs,
              mx, mz, dx, dz, z_meas, exitq, n_exit, stats, buf_idx):
    """Move every grain within ``rs`` of ``(mx, mz)`` by ``-w (dx, dz)``; returns the exit count.

    Grain ``i`` (radius ``rad[i]``) is kept ``rad[i]`` from the walls; a grain
    whose centre goes below
    ``z = 0`` leaves through the orifice (``alive`` cleared, appended to
    ``exitq``).
    """
    h = grid[2]
    ncx = int(grid[3])
    ncz = int(grid[4])
    ix0 = min(max(int(math.floor((mx - rs - grid[0]) / h)), 0), ncx - 1)
    ix1 = min(max(int(math.floor((mx + rs - grid[0]) / h)), 0), ncx - 1)
    iz0 = min(max(int(math.floor((mz - rs - grid[1]) / h)), 0), ncz - 1)
    iz1 = min(max(int(math.floor((mz + rs - grid[1]) / h)), 0), ncz - 1)
    rs2 = rs * rs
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
    mdx = w * dx
    mdz = w * dz
    for k in range(n):
        i = buf_idx[k]
        z_old = pz[i]
        x_new, z_new = clamp_inside(px[i] - mdx, z_old - mdz, geo, rad[i])
        if 0.0 <= z_old <= z_meas:
            disp += z_old - z_new
        if z_new < 0.0:
            px[i] = x_new
            pz[i] = z_new
            alive[i] = False
            _remove(i, head, nxt, prv, pcell)
            exitq[n_exit] = i
            n_exit += 1
            stats[ST_EXITS] += 1.0
            continue
        px[i] = x_new
        pz[i] = z_new
        c = cell_of(x_new, z_new, grid)
        if c != pcell[i]:
            _remove(i, head, nxt, prv, pcell)
            _insert(i, c, head, nxt, prv, pcell)
    stats[ST_DISP] += disp
    stats[ST_MOVES] += 1.0
    return n_exit


@njit(cache=True, nogil=True)
def relax_step(px, pz, rad, alive, grid, head, nxt, prv, pcell, geo, alpha,
               cx, cz, radius, z_meas, exitq, n_exit, stats, buf_idx, buf_dx, buf_dz, mark,
               keep_below=-1.0):
    """One relaxation sweep about ``(cx, cz)``; returns the exit count.

    Every grain within ``radius`` of the centre is movable; each overlapping
    pair (centres closer than ``rad[i] + rad[j]``) is pushed apart along the line of
    centres by ``alpha * overlap`` -- half each when both are movable, all of
    it on the movable one against a fixed grain outside -- and a movable
    grain overlapping a wall by ``alpha`` times that overlap. All
    displacements are computed first, then applied at once (then the walls
    are enforced as hard constraints). ``stats[ST_WORST]`` is set to the
    largest overlap met before the sweep, relative to the pair's contact
    distance (0: none); if it is at most ``keep_below`` nothing is moved (a
    check, not counted as a sweep).
    """
    worst = 0.0
    h = grid[2]
    ncx = int(grid[3])
    ncz = int(grid[4])
    ix0 = min(max(int(math.floor((cx - radius - grid[0]) / h)), 0), ncx - 1)
    ix1 = min(max(int(math.floor((cx + radius - grid[0]) / h)), 0), ncx - 1)
    iz0 = min(max(int(math.floor((cz - radius - grid[1]) / h)), 0), ncz - 1)
    iz1 = min(max(int(math.floor((cz + radius - grid[1]) / h)), 0), ncz - 1)
    r2max = radius * radius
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
    for k in range(n):
        i = buf_idx[k]
        xi = px[i]
        zi = pz[i]
        ri = rad[i]
        sx = 0.0
        sz = 0.0
        c = pcell[i]
        ci = c % ncx
        cj = c // ncx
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
                            if cij - r > worst * cij:
                                worst = (cij - r) / cij
                            f = alpha * (cij - r) / r
                            if mark[j]:
                                f *= 0.5
                            sx += f * ddx
                            sz += f * ddz
                    j = nxt[j]
        wx, wz = clamp_inside(xi, zi, geo, ri)
        sx += alpha * (wx - xi)
        sz += alpha * (wz - zi)
        buf_dx[k] = sx
        buf_dz[k] = sz
    stats[ST_WORST] = worst
    if worst <= keep_below:
        for k in range(n):
            mark[buf_idx[k]] = False
        return n_exit
    for k in range(n):
        i = buf_idx[k]
        mark[i] = False
        z_old = pz[i]
        x_new, z_new = clamp_inside(px[i] + buf_dx[k], z_old + buf_dz[k], geo, rad[i])
        if 0.0 <= z_old <= z_meas:
            stats[ST_DISP] += z_old - z_new
        px[i] = x_new
        pz[i] = z_new
        if z_new < 0.0:
            alive[i] = False
            _remove(i, head, nxt, prv, pcell)
            exitq[n_exit] = i
            n_exit += 1
            stats[ST_EXITS] += 1.0
            continue
        c = cell_of(x_new, z_new, grid)
        if c != pcell[i]:
            _remove(i, head, nxt, prv, pcell)
            _insert(i, c, head, nxt, prv, pcell)
    stats[ST_RELAX] += 1.0
    return n_exit


@njit(cache=True, nogil=True)
def run_spots(px, pz, rad, alive, grid, head, nxt, prv, pcell, geo, d, b, w, rs, dzs,
              buf, relax, alpha, relax_tol, z_delete, z_meas, n_spots, disp_target, rng, exitq,
              n_exit, stats, buf_idx, buf_dx, buf_dz, mark):
    """Run ``n_spots`` spots, one after the other; returns the exit count.

    A spot is born at a uniformly random point of the orifice, its centre
    ``rs`` below the orifice plane (so the exit region is swept by the whole
    spot, and in steady state the exit flux equals the bulk flux),
    steps ``dz_s`` up and ``N(0, 2 b dz_s)`` sideways, the new centre
    truncated to keep ``buf`` from the walls; each step moves the grains
    within ``rs`` of its midpoint by ``-w`` times the (truncated) step; with
    ``relax = k > 0`` a relaxation follows every ``k``-th step, over the
    region the spot disturbed since the last one (within ``rs + d + l/2`` of
    the midpoint between the spot's centres then and now, ``l`` the path
    length in between; ``rs + d`` about the centre for ``k = 1``'s straight
    step, up to ``l/2``) by :func:`relax_region` with ``relax_tol``; the
    same when the spot leaves, for its steps since the last relaxation.
    The spot is deleted once its centre is above ``z_delete``. Stops early
    once ``stats[ST_DISP]`` (the summed downward grain displacement below
    ``z_meas``, m) reaches ``disp_target``.
    """
    sig = math.sqrt(2.0 * b * dzs)
    radius = rs + d
    for _ in range(n_spots):
        if stats[ST_DISP] >= disp_target:
            break
        stats[ST_SPOTS] += 1.0
        lo, hi = spot_x_range(0.0, geo, buf)
        sx = lo + (hi - lo) * rng.random()
        sz = -rs  # born just below the orifice plane: it sweeps the whole exit region
        k = 0
        ax = sx  # centre at the last relaxation, and the path length since
        az = sz
        path = 0.0
        while sz <= z_delete:
            nz = sz + dzs
            nx = sx + sig * rng.normal()
            lo, hi = spot_x_range(nz, geo, buf)
            nx = min(max(nx, lo), hi)
            ddx = nx - sx
            n_exit = spot_move(px, pz, rad, alive, grid, head, nxt, prv, pcell, geo, w, rs,
                               sx + 0.5 * ddx, sz + 0.5 * dzs, ddx, dzs, z_meas, exitq,
                               n_exit, stats, buf_idx)
            sx = nx
            sz = nz
            path += math.sqrt(ddx * ddx + dzs * dzs)
            k += 1
            last = sz > z_delete  # the spot leaves: relax what it moved since the last time
            if relax > 0 and (k % relax == 0 or (last and k % relax != 0)):
                # every grain moved since the last relaxation lies within rs of the
                # path, so within rs + path / 2 of the chord's midpoint
                cx = 0.5 * (ax + sx)
                cz = 0.5 * (az + sz)
                reach = radius + 0.5 * path
                n_exit = relax_region(px, pz, rad, alive, grid, head, nxt, prv, pcell, geo,
                                      alpha, relax_tol, cx, cz, reach, z_meas, exitq, n_exit,
                                      stats, buf_idx, buf_dx, buf_dz, mark)
                ax = sx
                az = sz
                path = 0.0
    return n_exit


@njit(cache=True, nogil=True)
def relax_region(px, pz, rad, alive, grid, head, nxt, prv, pcell, geo, alpha, tol, cx, cz,
                 reach, z_meas, exitq, n_exit, stats, buf_idx, buf_dx, buf_dz, mark):
    """One relaxation sweep about ``(cx, cz)``, then more until the region is within ``tol``.

    With ``tol > 0`` sweeps follow (at most ``MAX_SWEEPS`` in all) until a check
    finds no pair with a movable grain overlapping by more than ``tol`` times its
    contact distance, or (after ``5 STALL`` sweeps) until ``STALL`` sweeps cut the
    worst overlap by less than 10 % (a jammed region; counted in
    ``stats[ST_STALLS]``); ``tol = 0``: exactly one sweep. Returns the exit
    count.
    """
    n_exit = relax_step(px, pz, rad, alive, grid, head, nxt, prv, pcell, geo, alpha, cx, cz,
                        reach, z_meas, exitq, n_exit, stats, buf_idx, buf_dx, buf_dz, mark)
    if tol <= 0.0:
        return n_exit
    mark_worst = 1e300  # the worst overlap STALL sweeps ago
    for it in range(MAX_SWEEPS - 1):
        n_exit = relax_step(px, pz, rad, alive, grid, head, nxt, prv, pcell, geo, alpha, cx,
                            cz, reach, z_meas, exitq, n_exit, stats, buf_idx, buf_dx, buf_dz,
                            mark, tol)
        worst = stats[ST_WORST]
        if worst <= tol:
            break
        if it >= 5 * STALL and it % STALL == 0:
            # a region that cannot be relaxed (grains jammed between walls and the fixed
            # grains around it) stops once STALL sweeps cut its worst overlap by < 10 %
            if worst > 0.9 * mark_worst:
                stats[ST_STALLS] += 1.0
                break
            mark_worst = worst
    return n_exit


@njit(cache=True, nogil=True)
def max_overlap(px, pz, rad, alive, grid, head, nxt):  # type: ignore[no-untyped-def]
    """Largest pair overlap ``rad_i + rad_j - |r_i - r_j|`` of live grains (m; <= 0: none)."""
    ncx = int(grid[3])
    ncz = int(grid[4])
    worst = -grid[2]
    for i in range(px.size):
        if not alive[i]:
            continue
        c = cell_of(px[i], pz[i], grid)
        ci = c % ncx
        cj = c // ncx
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
