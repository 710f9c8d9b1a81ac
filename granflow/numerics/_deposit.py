"""numba kernels of the steepest-descent deposition (:mod:`granflow.numerics.packing`).

:func:`deposit_one` is :func:`granflow.numerics.packing.deposit` compiled: the
same steps in the same order (fall onto the highest grain below, roll
downhill around the contact, stop on two grains or at a wall, clamp, the
overlap guard), the same random draws from the same
:class:`numpy.random.Generator`, scalar loops instead of array expressions.
:func:`fill` is the loop of :func:`granflow.numerics.packing.random_packing`
over a block of grains (the caller checks for Ctrl-C between blocks).

The walls are :func:`granflow.numerics.walls.jitted` (one geometry for the
kernels and the numpy code). This module imports numba at import time:
import it only inside functions (``cache=True``: compiled once per install).
All lengths in m.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from granflow.numerics import walls as _walls

_W = _walls.jitted()
_x_range = _W.x_range
_floor = _W.floor
_clamp = _W.clamp

#: Neighbours consulted: within this many d (in x) of the drop column ...
_GATHER_IN_D = 8.0
#: ... re-gathered once the grain has rolled this far from it.
_REGATHER_IN_D = 4.0


@njit(cache=True, nogil=True)
def _gather(x, z, alive, n, rad, uniform, d, r0, centre, X, Z, C, C2):
    """The alive grains among the first ``n`` within 8 d (in x) of ``centre``; their count."""
    m = 0
    reach = _GATHER_IN_D * d
    for i in range(n):
        if alive[i] and abs(x[i] - centre) < reach:
            X[m] = x[i]
            Z[m] = z[i]
            c = r0 + (0.5 * d if uniform else rad[i])
            C[m] = c
            C2[m] = c * c
            m += 1
    return m


@njit(cache=True, nogil=True)
def _drop(xp, zp, X, Z, C2, m, geo, r0, z_min):
    """Where a grain falling at ``xp`` from below ``zp`` lands: ``(z, j)`` (``j = -1``: floor)."""
    fl = max(_floor(xp, geo, r0), z_min)
    best = -np.inf
    j = -1
    for k in range(m):
        dx = X[k] - xp
        dx2 = C2[k] - dx * dx
        if dx2 > 0.0 and Z[k] < zp:
            land = Z[k] + math.sqrt(dx2)
            if land > best:
                best = land
                j = k
    if j < 0 or best <= fl:
        return fl, -1
    return best, j


@njit(cache=True, nogil=True)
def _arc_exit(geo, xj, zj, c, phi0, s, span, r0, z_min):
    """First rotation in ``(0, span]`` at which a centre rolling about ``(xj, zj)`` leaves.

    ``-1.0`` if it stays inside (64 samples, then 40 bisections: the allowed
    region is convex).
    """
    tol = 1e-12 * c
    step = span / 64.0
    k = -1
    for i in range(1, 65):
        rot = span if i == 64 else i * step
        ang = phi0 + s * rot
        xs = xj + c * math.sin(ang)
        zs = zj + c * math.cos(ang)
        lo, hi = _x_range(zs + tol, geo, r0)  # walls.inside, for one centre
        if not (zs >= -tol and xs >= lo - tol and xs <= hi + tol and zs >= z_min):
            k = i
            break
    if k < 0:
        return -1.0
    a = 0.0 if k == 1 else (k - 1) * step
    b = span if k == 64 else k * step
    for _ in range(40):
        mid = 0.5 * (a + b)
        am = phi0 + s * mid
        xm = xj + c * math.sin(am)
        zm = zj + c * math.cos(am)
        lo, hi = _x_range(zm + tol, geo, r0)
        if zm >= z_min and zm >= -tol and xm >= lo - tol and xm <= hi + tol:
            a = mid
        else:
            b = mid
    return a


@njit(cache=True, nogil=True)
def deposit_one(x, z, alive, n, rad, uniform, geo, d, r0, closed, x0, has_x0, zmax, rng,
                max_iter, X, Z, C, C2):
    """Rest position ``(x, z)`` of a grain of radius ``r0`` dropped onto the first ``n`` grains.

    :func:`granflow.numerics.packing.deposit`, step for step. ``uniform``:
    every grain in place has radius ``d/2`` (``rad`` unused); ``has_x0``:
    drop at ``x0`` (else one uniform draw from ``rng``); ``zmax``: the highest
    centre in place (0 if none). ``X, Z, C, C2``: scratch of size ``>= n``.
    """
    lo, hi = _x_range(zmax, geo, r0)
    if hi > lo:
        if has_x0:
            x0 = min(max(x0, lo), hi)
        else:
            x0 = rng.uniform(lo, hi)
    else:
        x0 = 0.5 * (lo + hi)
    z_min = r0 if closed else -np.inf
    xc = x0
    m = _gather(x, z, alive, n, rad, uniform, d, r0, x0, X, Z, C, C2)
    px = x0
    pz, j = _drop(x0, np.inf, X, Z, C2, m, geo, r0, z_min)
    for _ in range(max_iter):
        if j < 0:
            break
        if abs(px - xc) > _REGATHER_IN_D * d:  # rolled far: the grains around it now
            xc = px
            m = _gather(x, z, alive, n, rad, uniform, d, r0, px, X, Z, C, C2)
            pz, j = _drop(px, pz + 1e-9 * d, X, Z, C2, m, geo, r0, z_min)
            continue
        cj = C[j]
        xj = X[j]
        zj = Z[j]
        if px != xj:
            s = 1.0 if px > xj else -1.0
        else:
            s = 1.0 if rng.random() < 0.5 else -1.0
        phi0 = math.atan2(px - xj, pz - zj)  # angle from the upward vertical
        best = abs(s * 0.5 * math.pi - phi0)
        event = 0  # 0 fall, 1 grain, 2 wall
        kk = -1
        # another grain met while rolling around j: the circles of radius C[j] about j
        # and C[k] about k intersect
        for k in range(m):
            if k == j:
                continue
            cx = X[k] - xj
            cz = Z[k] - zj
            dist2 = cx * cx + cz * cz
            reach = cj + C[k]
            if not (dist2 < reach * reach and dist2 > 1e-24):
                continue
            dk = math.sqrt(dist2)
            a = (cj * cj - C2[k] + dist2) / (2.0 * dk)
            h2 = cj * cj - a * a
            if h2 <= 0.0:
                continue
            hchord = math.sqrt(h2)
            mx = a * cx / dk
            mz = a * cz / dk
            for sign in (1.0, -1.0):
                qx = mx + sign * hchord * (-cz / dk)
                qz = mz + sign * hchord * (cx / dk)
                rot = (math.atan2(qx, qz) - phi0) * s
                if 1e-12 < rot < best:
                    best = rot
                    event = 1
                    kk = k
        # a wall (side, funnel or floor) met while rolling
        rot_wall = _arc_exit(geo, xj, zj, cj, phi0, s, best, r0, z_min)
        if rot_wall >= 0.0:
            best = rot_wall
            event = 2
        ang = phi0 + s * best
        px = xj + cj * math.sin(ang)
        pz = zj + cj * math.cos(ang)
        if event == 2:
            break
        if event == 1:
            if (X[kk] - px) * s > 0.0:
                break  # resting on j and kk, one on each side
            j = kk
            continue
        # rolled to the equator of j: fall from there
        pz, j = _drop(px, pz - 1e-12 * d, X, Z, C2, m, geo, r0, z_min)
    # inside the walls (the nearest legal centre; raising it keeps it legal)
    px, cz = _clamp(px, pz, geo, r0)
    pz = max(cz, z_min)
    # guard: never overlap a neighbour (packing.deposit says why)
    worst = np.inf
    kn = -1
    for k in range(m):
        g = ((X[k] - px) ** 2 + (Z[k] - pz) ** 2 - C2[k]) / C2[k]
        if g < worst:
            worst = g
            kn = k
    if kn >= 0 and worst < -1e-9:
        pz = Z[kn] + math.sqrt(max(C2[kn] - (X[kn] - px) ** 2, 0.0)) + 1e-9 * d
        worst = np.inf
        for k in range(m):
            g = ((X[k] - px) ** 2 + (Z[k] - pz) ** 2 - C2[k]) / C2[k]
            worst = min(worst, g)
        if worst < -1e-9:
            top = -np.inf
            for k in range(m):
                reach2 = C2[k] - (X[k] - px) ** 2
                if reach2 > 0.0:
                    top = max(top, Z[k] + math.sqrt(reach2))
            pz = max(top + 1e-9 * d, _floor(px, geo, r0), z_min)
    return px, pz


@njit(cache=True, nogil=True)
def fill(x, z, rad, alive, i0, i1, zmax, geo, d, uniform, closed, x0, has_x0, lid, tries, rng,
         max_iter, X, Z, C, C2):
    """Deposit grains ``i0 .. i1-1`` (radii ``rad``) in turn onto the alive grains before each.

    The one entry point from Python (it calls :func:`deposit_one`): a packing
    (``closed``, ``tries = 16``, at random ``x``) and one grain dropped onto a
    pile (``i1 = i0 + 1``, ``tries = 1``, ``lid = inf``). A grain resting above
    ``lid`` is dropped again, up to ``tries`` times. ``uniform``: the grains in
    place have radius ``d/2``. Returns ``(i, zmax)``: the next grain to deposit
    (``i < i1``: full to the lid, grain ``i`` did not fit) and the highest
    centre.
    """
    for i in range(i0, i1):
        r0 = rad[i]
        ok = False
        for _ in range(tries):
            px, pz = deposit_one(x, z, alive, i, rad, uniform, geo, d, r0, closed, x0, has_x0,
                                 zmax, rng, max_iter, X, Z, C, C2)
            x[i] = px
            z[i] = pz
            if pz <= lid:
                ok = True
                break
        if not ok:
            return i, zmax
        alive[i] = True
        zmax = max(zmax, z[i])
    return i1, zmax
