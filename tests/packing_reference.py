"""The grain-by-grain deposition as it was in pure numpy (granflow 0.2), for the tests.

:func:`granflow.numerics.packing.deposit` and :func:`~granflow.numerics.packing.random_packing`
are now numba kernels (:mod:`granflow.numerics._deposit`) of the same steps;
``tests/numerics/test_packing.py`` sets their statistics against these.
Copied unchanged from ``granflow/numerics/packing.py`` (less its Ctrl-C check).
"""

from __future__ import annotations

import math

import numpy as np

from granflow.exceptions import ParameterError
from granflow.numerics.packing import Container

__all__ = ["deposit", "random_packing"]


def _arc_exit(container: Container, xj: float, zj: float, c: float, phi0: float, s: float,
              span: float, r0: float, z_min: float = -np.inf) -> float | None:
    """First rotation in ``(0, span]`` at which a centre rolling about ``(xj, zj)`` leaves.

    The centre is at ``(xj + c sin(phi), zj + c cos(phi))``, ``phi = phi0 + s rot``;
    ``None`` if it stays inside (margin ``r0``, and ``z >= z_min``). The allowed
    region is convex, so 64 samples and a bisection find the exit.
    """
    rot = np.linspace(0.0, span, 65)[1:]
    ang = phi0 + s * rot
    zs = zj + c * np.cos(ang)
    ok = container.inside(xj + c * np.sin(ang), zs, r0, tol=1e-12 * c) & (zs >= z_min)
    if ok.all():
        return None
    k = int(np.argmin(ok))
    a, b = (0.0 if k == 0 else float(rot[k - 1])), float(rot[k])
    for _ in range(40):
        m = 0.5 * (a + b)
        am = phi0 + s * m
        zm = zj + c * math.cos(am)
        if zm >= z_min and container.inside(np.array([xj + c * math.sin(am)]), np.array([zm]),
                                            r0, tol=1e-12 * c)[0]:
            a = m
        else:
            b = m
    return a


def deposit(
    x: np.ndarray, z: np.ndarray, alive: np.ndarray, container: Container, d: float,
    rng: np.random.Generator, *, max_iter: int = 64, x0: float | None = None,
    radii: np.ndarray | None = None, radius: float | None = None, closed: bool = False,
) -> tuple[float, float]:
    """Where a grain dropped at a random ``x`` onto the free surface comes to rest.

    Steepest-descent deposition (Visscher-Bolsterli): the grain falls
    vertically onto the highest grain below it, then rolls around its contact,
    downhill, until it rests on two grains (one on each side) or against a
    side wall. Overlap-free; the deposited layer has an area fraction close to
    that of a random close packing of disks. Only grains within ``8 d`` of the
    drop column are consulted (re-gathered around the grain once it has rolled
    4 d away). Each contact uses the pair's own contact
    distance, so polydisperse grains leave no gaps.

    Parameters
    ----------
    x, z, alive : numpy.ndarray
        Current centres (m) and which grains are in the container.
    container : Container
    d : float
        Grain diameter (m); the nominal one when ``radii`` are given.
    rng : numpy.random.Generator
    x0 : float, optional
        Where to drop the grain (m; clipped to the container at the free surface).
        Default: uniformly at random across the free surface (one draw from ``rng``).
    radii : numpy.ndarray, optional
        Radii (m) of the grains in place; default ``d/2`` each.
    radius : float, optional
        Radius (m) of the dropped grain; default ``d/2``.
    closed : bool
        Treat the orifice as closed by a flat plate (as when a silo is filled):
        no centre below ``radius``. Default False: grains over the orifice may
        rest at ``z = 0`` (the backends count a grain below it as gone).

    Returns
    -------
    (x, z) : tuple of float
        The resting position (m).
    """
    r0 = 0.5 * d if radius is None else float(radius)
    zmax = float(np.max(z[alive])) if np.any(alive) else 0.0
    lo_a, hi_a = container.x_bounds(np.array(zmax), r0)
    lo, hi = float(lo_a), float(hi_a)
    if x0 is None:
        x0 = float(rng.uniform(lo, hi)) if hi > lo else 0.5 * (lo + hi)
    else:
        x0 = float(min(max(float(x0), lo), hi)) if hi > lo else 0.5 * (lo + hi)
    z_min = r0 if closed else -np.inf  # a closed orifice: the floor is flat

    def floor_at(xp: float) -> float:
        return max(float(container.floor(np.array(xp), r0)), z_min)

    X = Z = C = C2 = np.zeros(0)
    xc = x0

    def gather(centre: float) -> None:
        """The grains within 8 d (in x) of ``centre``, and their contact distances."""
        nonlocal X, Z, C, C2, xc
        near = alive & (np.abs(x - centre) < 8.0 * d)
        X = x[near]
        Z = z[near]
        C = r0 + (np.full(X.size, 0.5 * d) if radii is None else radii[near])
        C2 = C * C
        xc = centre

    gather(x0)

    def drop(xp: float, zp: float) -> tuple[float, int]:
        dx2 = C2 - (X - xp) ** 2
        ok = (dx2 > 0.0) & (Z < zp)
        floor = floor_at(xp)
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
        if abs(px - xc) > 4.0 * d:  # rolled far: consult the grains around it now
            gather(px)
            pz, j = drop(px, pz + 1e-9 * d)
            continue
        cj = float(C[j])
        s = math.copysign(1.0, px - X[j]) if px != X[j] else (1.0 if rng.random() < 0.5 else -1.0)
        phi0 = math.atan2(px - X[j], pz - Z[j])  # angle from the upward vertical
        phi_end = s * 0.5 * math.pi
        best = abs(phi_end - phi0)
        event, kk = "fall", -1
        # another grain met while rolling around j: the circles of radius C[j]
        # about j and C[k] about k intersect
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
        # a wall (side, funnel or floor) met while rolling
        rot_wall = _arc_exit(container, float(X[j]), float(Z[j]), cj, phi0, s, best, r0, z_min)
        if rot_wall is not None:
            best, event = rot_wall, "wall"
        ang = phi0 + s * best
        px, pz = X[j] + cj * math.sin(ang), Z[j] + cj * math.cos(ang)
        if event == "wall":
            break
        if event == "grain":
            if (X[kk] - px) * s > 0.0:
                break  # resting on j and kk, one on each side
            j = kk
            continue
        # rolled to the equator of j: fall from there
        pz, j = drop(px, pz - 1e-12 * d)
    # inside the walls (the nearest legal centre; raising it keeps it legal)
    cx, cz = container.clamp(px, pz, r0)
    px, pz = float(cx), max(float(cz), z_min)
    # guard: never overlap a neighbour. A round-off overlap is lifted off its grain;
    # anything larger (a roll that did not settle within max_iter) falls back to a
    # vertical drop from above at px, onto the highest grain of that column, which
    # cannot overlap.
    gap2 = (X - px) ** 2 + (Z - pz) ** 2 - C2
    if gap2.size and float(np.min(gap2 / C2)) < -1e-9:
        kn = int(np.argmin(gap2 / C2))
        pz = float(Z[kn] + math.sqrt(max(C2[kn] - (X[kn] - px) ** 2, 0.0)) + 1e-9 * d)
        gap2 = (X - px) ** 2 + (Z - pz) ** 2 - C2
        if float(np.min(gap2 / C2)) < -1e-9:
            reach2 = C2 - (X - px) ** 2
            col = reach2 > 0.0
            top = float(np.max(Z[col] + np.sqrt(reach2[col]))) if col.any() else -np.inf
            pz = max(top + 1e-9 * d, floor_at(px))
    return px, pz



def random_packing(
    container: Container, d: float, top: float, rng: np.random.Generator, *,
    polydispersity: float = 0.0, fraction: float = 0.80, lid: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A disordered, overlap-free packing filling the container to about ``top``, grain by grain.

    As a silo is filled: grains with diameters uniform in
    ``d (1 +- polydispersity)`` are dropped one at a time at uniformly random
    ``x`` onto the free surface and roll downhill until they rest on two
    grains or against a wall (:func:`deposit`, with each pair's own contact
    distance; the orifice is closed while filling). Their number is that
    whose summed area is ``fraction`` of the container's area below ``top``;
    the bulk of such a packing has an area fraction of about 0.80 and a bond
    order ``|psi_6|`` of about 0.55 (measured 0.79-0.80 and 0.53-0.56 in a silo
    and a hopper with ``polydispersity = 0.2``; 0.79-0.80 and 0.29-0.50 with
    0), so the free surface ends close to ``top``. About 0.17 ms per grain (the
    paper's silo, 12,000 grains: about 2 s). Reproducible from ``rng``.

    Parameters
    ----------
    container : Container
    d : float
        Nominal grain diameter (m).
    top : float
        Nominal fill height (m).
    rng : numpy.random.Generator
    polydispersity : float
        Relative half-width of the diameter distribution, in [0, 0.5).
    fraction : float
        Target area fraction that sets the number of grains, in (0.3, 0.9].
    lid : float, optional
        Highest centre allowed (m). A grain that would rest above it is dropped
        again at another random ``x`` (16 tries); if none fits, filling stops
        there and fewer grains are returned.

    Returns
    -------
    x, z, radius : numpy.ndarray
        Centres and radii (m), in the order deposited (bottom first).
    """
    if not (isinstance(polydispersity, int | float) and 0.0 <= polydispersity < 0.5):
        msg = f"polydispersity must be in [0, 0.5), got {polydispersity!r}"
        raise ParameterError(msg)
    if not (isinstance(fraction, int | float) and 0.3 < fraction <= 0.9):
        msg = f"fraction must be in (0.3, 0.9], got {fraction!r}"
        raise ParameterError(msg)
    if not (math.isfinite(d) and d > 0.0 and math.isfinite(top) and top > 0.0):
        msg = (f"need a grain diameter d > 0 and a fill height top > 0 (m), got d={d!r}, "
               f"top={top!r}")
        raise ParameterError(msg)
    mean_area = 0.25 * math.pi * d * d * (1.0 + polydispersity**2 / 3.0)
    n = int(fraction * container.area(top) / mean_area)
    rad = 0.5 * d * (1.0 + polydispersity * (2.0 * rng.random(n) - 1.0))
    x = np.zeros(n)
    z = np.zeros(n)
    alive = np.zeros(n, dtype=bool)
    for i in range(n):
        for _ in range(16):
            x[i], z[i] = deposit(x, z, alive, container, d, rng, radii=rad, radius=float(rad[i]),
                                 closed=True)
            if lid is None or z[i] <= lid:
                break
        else:
            return x[:i], z[:i], rad[:i]  # full to the lid
        alive[i] = True
    return x, z, rad
