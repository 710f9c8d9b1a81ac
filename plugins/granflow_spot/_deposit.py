"""Steepest-descent deposition of one disk onto disks of other sizes (polydisperse grains).

:func:`granflow.particles.deposit` treats every grain as one diameter ``d``. With
``polydispersity > 0`` the spot backend used to deposit every re-inserted grain as
if it and all its neighbours were of the largest size: overlap-free, but each
contact then leaves a gap of up to ``2 p d``, so the re-inserted packing is looser
than the one it replaces, the free surface climbs (about 2 d in 1 s of a 20 d silo
at ``p = 0.1``; a 75 d silo filled to 73 d reached its lid) and the loose grains
are carried down into the window. Here each contact uses the pair's own contact
distance ``r0 + r_k``. The algorithm is that of :func:`granflow.particles.deposit`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from granflow import particles as gp


def deposit_sized(
    x: np.ndarray, z: np.ndarray, rad: np.ndarray, alive: np.ndarray,
    container: gp.Container, r0: float, d: float, rng: np.random.Generator, *,
    max_iter: int = 64, x0: float | None = None,
) -> tuple[float, float]:
    """Where a disk of radius ``r0`` dropped onto the free surface comes to rest (m).

    ``rad`` are the radii of the grains in place (m); ``d`` the nominal diameter
    (only grains within ``8 d`` of the drop column are consulted). Falls onto the
    highest grain below, rolls downhill around its contact until it rests on two
    grains (one on each side) or against a side wall; never overlaps a neighbour.
    """
    zmax = float(np.max(z[alive])) if np.any(alive) else 0.0
    lo, hi = container.x_bounds(np.array(zmax), r0)
    lo, hi = float(lo), float(hi)
    if x0 is None:
        x0 = float(rng.uniform(lo, hi)) if hi > lo else 0.5 * (lo + hi)
    else:
        x0 = min(max(float(x0), lo), hi) if hi > lo else 0.5 * (lo + hi)
    near = alive & (np.abs(x - x0) < 8.0 * d)
    X = x[near]
    Z = z[near]
    C = r0 + rad[near]  # contact distance with each neighbour
    C2 = C * C

    def drop(xp: float, zp: float) -> tuple[float, int]:
        dx2 = C2 - (X - xp) ** 2
        ok = (dx2 > 0.0) & (Z < zp)
        floor = float(container.floor(np.array(xp), r0))
        if not np.any(ok):
            return floor, -1
        land = np.where(ok, Z + np.sqrt(np.maximum(dx2, 0.0)), -np.inf)
        j = int(np.argmax(land))
        if land[j] <= floor:
            return floor, -1
        return float(land[j]), j

    px, (pz, j) = x0, drop(x0, np.inf)
    for _ in range(max_iter):
        if j < 0:
            break
        cj = float(C[j])
        s = math.copysign(1.0, px - X[j]) if px != X[j] else (1.0 if rng.random() < 0.5 else -1.0)
        phi0 = math.atan2(px - X[j], pz - Z[j])  # angle from the upward vertical
        phi_end = s * 0.5 * math.pi
        best = abs(phi_end - phi0)
        event, kk = "fall", -1
        # another grain met while rolling around j: the circles of radius C[j] about j
        # and C[k] about k intersect
        cx = X - X[j]
        cz = Z - Z[j]
        dist2 = cx * cx + cz * cz
        cand = (dist2 < (cj + C) ** 2) & (dist2 > 1e-24)
        cand[j] = False
        for k in np.flatnonzero(cand):
            dk = math.sqrt(dist2[k])
            a = (cj * cj - C2[k] + dist2[k]) / (2.0 * dk)
            h2 = cj * cj - a * a
            if h2 <= 0.0:
                continue
            hchord = math.sqrt(h2)
            mx, mz = a * cx[k] / dk, a * cz[k] / dk
            for sign in (1.0, -1.0):
                qx = mx + sign * hchord * (-cz[k] / dk)
                qz = mz + sign * hchord * (cx[k] / dk)
                ang = math.atan2(qx, qz)
                rot = (ang - phi0) * s
                if 1e-12 < rot < best:
                    best, event, kk = rot, "grain", int(k)
        # a side wall met while rolling
        wall = hi if s > 0 else lo
        sin_w = (wall - X[j]) / cj
        if -1.0 <= sin_w <= 1.0:
            ang = math.asin(sin_w)
            rot = (ang - phi0) * s
            if 0.0 <= rot < best:
                best, event = rot, "wall"
        ang = phi0 + s * best
        px, pz = X[j] + cj * math.sin(ang), Z[j] + cj * math.cos(ang)
        if event == "wall":
            px = min(max(px, lo), hi)
            break
        if event == "grain":
            if (X[kk] - px) * s > 0.0:
                break  # resting on j and kk, one on each side
            j = kk
            continue
        # rolled to the equator of j: fall from there
        pz, j = drop(px, pz - 1e-12 * d)
    px = min(max(px, lo), hi)
    pz = max(pz, float(container.floor(np.array(px), r0)))
    # round-off guard: never overlap a neighbour
    for _ in range(8):
        gap2 = (X - px) ** 2 + (Z - pz) ** 2 - C2
        if gap2.size == 0 or float(np.min(gap2 / C2)) >= -1e-9:
            break
        k = int(np.argmin(gap2 / C2))
        pz = float(Z[k] + math.sqrt(max(C2[k] - (X[k] - px) ** 2, 0.0)) + 1e-9 * d)
    return px, pz
