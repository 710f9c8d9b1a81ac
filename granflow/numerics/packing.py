"""Packings of disks in a container: walls, lattices, deposition, random packings.

* :class:`Container` -- the walls as a small float array the kernels read;
* :func:`lattice_sites` -- the sites of a triangular lattice inside the walls;
* :func:`jittered_lattice` -- a dilated triangular lattice with jitter (ordered;
  for a start that is settled afterwards, as the DEM does);
* :func:`deposit` -- one grain dropped onto the free surface, rolling downhill;
* :func:`random_packing` -- a disordered packing built grain by grain with
  :func:`deposit`, as a silo is filled;
* :func:`bond_order` -- the local order ``|psi_6|`` of a packing.

The deposition (:func:`deposit`, :func:`random_packing`) runs in numba kernels
(``granflow.numerics._deposit``, imported on the first call, so importing
this module does not import numba; ``cache=True``: compiled once per
install, a few seconds); the rest is numpy. :mod:`granflow.particles`
re-exports every name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from granflow.core.interrupt import check_interrupt
from granflow.exceptions import ParameterError
from granflow.numerics import walls

if TYPE_CHECKING:
    from granflow.core.scene import Scene

__all__ = [
    "GEO_COS", "GEO_COT", "GEO_HOPPER", "GEO_L2", "GEO_SIN", "GEO_W2", "GEO_XC",
    "PACKING_FRACTION", "TRIANGULAR_FRACTION", "Container", "bond_order", "deposit",
    "jittered_lattice", "lattice_sites", "random_packing",
]

#: Nominal area fraction of a dense random packing of disks (PHYSICS.md).
PACKING_FRACTION = 0.82
#: Area fraction of the close-packed triangular lattice, ``pi / (2 sqrt 3)``.
TRIANGULAR_FRACTION = math.pi / (2.0 * math.sqrt(3.0))

# Indices into Container.array (read by the plugins' kernels).
GEO_L2, GEO_W2, GEO_XC, GEO_COT, GEO_SIN, GEO_COS, GEO_HOPPER = range(7)


@dataclass(frozen=True)
class Container:
    """The container's walls in the form the kernels use.

    Attributes
    ----------
    array : numpy.ndarray
        ``[L/2, W/2, x_c, cot(theta), sin(theta), cos(theta), is_hopper]``
        (m, m, m, 1, 1, 1, 0/1). A silo has a flat floor at ``z = 0`` except
        over the orifice ``|x - x_c| < W/2``; a hopper has funnel walls
        ``|x| = W/2 + z cot(theta)`` below the vertical walls ``|x| = L/2``
        and no floor. The orifice edges are corners; the geometry (legal
        centres, clamping, exits) is :mod:`granflow.numerics.walls`, which the
        methods below and the particle kernels share.
    """

    array: np.ndarray

    @classmethod
    def from_scene(cls, scene: Scene) -> Container:
        """The container of ``scene``'s geometry."""
        g = scene.geometry
        hopper = g.kind == "hopper"
        theta = math.radians(g.angle) if hopper else 0.5 * math.pi
        cot = 0.0 if (not hopper or g.angle >= 90.0) else 1.0 / math.tan(theta)
        arr = np.array(
            [0.5 * g.width, 0.5 * g.orifice, g.orifice_center, cot, math.sin(theta),
             math.cos(theta) if hopper and g.angle < 90.0 else 0.0, 1.0 if hopper else 0.0],
            dtype=np.float64,
        )
        return cls(arr)

    @property
    def hopper(self) -> bool:
        """Whether the walls are a hopper's."""
        return bool(self.array[GEO_HOPPER])

    def x_bounds(self, z: np.ndarray | float, margin: float | np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Legal range of a centre at heights ``z``, ``margin`` from every wall (m).

        :func:`granflow.numerics.walls.x_range`: side walls, the bottom plate or
        funnel, and the orifice edges as corners.
        """
        lo, hi = walls.x_range(np.asarray(z, dtype=float), self.array, margin)
        return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)

    def floor(self, x: np.ndarray | float, margin: float | np.ndarray) -> np.ndarray:
        """Lowest centre height at ``x`` keeping ``margin`` from the floor, funnel or edges (m).

        :func:`granflow.numerics.walls.floor` (side walls aside; 0 over the orifice).
        """
        return np.asarray(walls.floor(np.asarray(x, dtype=float), self.array, margin),
                          dtype=float)

    def inside(
        self, x: np.ndarray, z: np.ndarray, margin: float | np.ndarray = 0.0,
        tol: float = 1e-12,
    ) -> np.ndarray:
        """True where a centre keeps ``margin`` (less ``tol``) from every wall and ``z >= 0``.

        :func:`granflow.numerics.walls.inside`.
        """
        return np.asarray(walls.inside(np.asarray(x, dtype=float), np.asarray(z, dtype=float),
                                       self.array, margin, tol), dtype=bool)

    def clamp(self, x: np.ndarray | float, z: np.ndarray | float,
              margin: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The legal centres nearest ``(x, z)`` (m): :func:`granflow.numerics.walls.clamp`."""
        cx, cz = walls.clamp(np.asarray(x, dtype=float), np.asarray(z, dtype=float),
                             self.array, margin)
        return np.asarray(cx, dtype=float), np.asarray(cz, dtype=float)

    def area(self, top: float, n: int = 4001, margin: float = 0.0) -> float:
        """Area of the container between ``z = 0`` and ``top`` (m^2), trapezoids on ``n`` heights.

        With ``margin`` (m): the area where a centre keeps that far from every
        wall (:meth:`x_bounds`), zero at heights where none can.
        """
        z = np.linspace(0.0, top, n)
        lo, hi = self.x_bounds(z, margin)
        w = np.maximum(hi - lo, 0.0)
        return float(np.sum(0.5 * (w[1:] + w[:-1]) * np.diff(z)))



def lattice_sites(container: Container, spacing: float, top: float, margin: float) -> np.ndarray:
    """Sites of a triangular lattice (rows horizontal) inside the container.

    Rows are at ``z = margin + j spacing sqrt(3)/2``, ``z <= top``; row ``j``
    has sites at ``x_c + (k + (j mod 2)/2) spacing``. Only sites keeping
    ``margin`` from every wall are returned.

    Returns
    -------
    numpy.ndarray
        Shape ``(n, 3)``: ``x``, ``z`` (m) and the row index ``j``.
    """
    a = container.array
    h = spacing * math.sqrt(3.0) / 2.0
    nrow = int(math.floor((top - margin) / h + 1e-9)) + 1
    if nrow <= 0:
        return np.zeros((0, 3))
    ncol = int(math.ceil(a[GEO_L2] / spacing)) + 2
    j = np.repeat(np.arange(nrow), 2 * ncol + 1)
    k = np.tile(np.arange(-ncol, ncol + 1), nrow)
    x = a[GEO_XC] + (k + 0.5 * (j % 2)) * spacing
    z = margin + j * h
    keep = container.inside(x, z, margin, tol=1e-9 * spacing) & (z <= top + 1e-12)
    return np.column_stack([x[keep], z[keep], j[keep].astype(float)])



def jittered_lattice(
    container: Container, d: float, top: float, rng: np.random.Generator,
    fraction: float = PACKING_FRACTION,
) -> tuple[np.ndarray, np.ndarray]:
    """An ordered, overlap-free start: disks of diameter ``d`` on a jittered lattice.

    Fills the container up to ``top``. Not a random packing (its bond order
    ``|psi_6|`` is about 1; use :func:`random_packing` for that): a triangular
    lattice dilated to the area fraction ``fraction`` (spacing
    ``a = d sqrt(0.9069 / fraction)``), each disk displaced uniformly within a
    circle of radius ``(a - d) / 2`` about its site: overlap-free by
    construction, vectorised and reproducible from ``rng``. The lattice is
    centred on the orifice. Meant for a start that is settled afterwards (the
    DEM fills its container from it under gravity).

    Returns
    -------
    x, z : numpy.ndarray
        Centres (m), every one at least ``d/2`` from the walls.
    """
    if not 0.3 < fraction <= TRIANGULAR_FRACTION:
        msg = f"packing fraction must be in (0.3, {TRIANGULAR_FRACTION:.4f}], got {fraction!r}"
        raise ParameterError(msg)
    a = d * math.sqrt(TRIANGULAR_FRACTION / fraction)
    jitter = 0.5 * (a - d)
    sites = lattice_sites(container, a, top - 0.5 * d, 0.5 * a)
    n = sites.shape[0]
    r = jitter * np.sqrt(rng.random(n))
    phi = 2.0 * np.pi * rng.random(n)
    x = sites[:, 0] + r * np.cos(phi)
    z = sites[:, 1] + r * np.sin(phi)
    return x, z


def _check_rng(rng: object) -> None:
    """Refuse anything but a :class:`numpy.random.Generator` (the kernels draw from it)."""
    if not isinstance(rng, np.random.Generator):
        msg = (f"rng must be a numpy.random.Generator (numpy.random.default_rng(seed)), got "
               f"{type(rng).__name__}")
        raise ParameterError(msg)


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
    distance, so polydisperse grains leave no gaps. A numba kernel
    (``granflow.numerics._deposit``); the random draws are those of
    ``rng`` (one ``uniform`` for the drop point unless ``x0`` is given, one
    ``random`` to break a tie of a grain dropped exactly over another).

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
    from granflow.numerics import _deposit as K  # noqa: N812 - numba, imported lazily

    _check_rng(rng)
    r0 = 0.5 * d if radius is None else float(radius)
    n = int(np.size(x))
    sizes = {"x": np.shape(x), "z": np.shape(z), "alive": np.shape(alive)}
    if radii is not None:
        sizes["radii"] = np.shape(radii)
    if any(shape != (n,) for shape in sizes.values()):
        msg = ("deposit needs 1-D arrays of one length (one entry per grain), got shapes "
               + ", ".join(f"{k}={v}" for k, v in sizes.items()))
        raise ParameterError(msg)
    # the grains in place and the dropped one last (index n): the kernel of random_packing
    xs = np.append(np.asarray(x, dtype=np.float64), 0.0)
    zs = np.append(np.asarray(z, dtype=np.float64), 0.0)
    live = np.append(np.asarray(alive, dtype=np.bool_), False)
    rad = np.full(n + 1, r0) if radii is None else np.append(
        np.asarray(radii, dtype=np.float64), r0)
    zmax = float(np.max(zs[:n][live[:n]])) if np.any(live) else 0.0
    buf = np.empty((4, n + 1))
    K.fill(xs, zs, rad, live, n, n + 1, zmax, container.array, float(d), radii is None,
           bool(closed), 0.0 if x0 is None else float(x0), x0 is not None, math.inf, 1, rng,
           int(max_iter), buf[0], buf[1], buf[2], buf[3])
    return float(xs[n]), float(zs[n])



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
    0), so the free surface ends close to ``top``. About 0.04 ms per grain (the
    paper's silo, 12,000 grains: 0.5 s; the former numpy code, step for step
    the same and bit for bit the same packing, took 0.2-0.8 ms). Reproducible
    from ``rng``.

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
    _check_rng(rng)
    mean_area = 0.25 * math.pi * d * d * (1.0 + polydispersity**2 / 3.0)
    n = int(fraction * container.area(top) / mean_area)
    rad = 0.5 * d * (1.0 + polydispersity * (2.0 * rng.random(n) - 1.0))
    from granflow.numerics import _deposit as K  # noqa: N812 - numba, imported lazily

    x = np.zeros(n)
    z = np.zeros(n)
    alive = np.zeros(n, dtype=np.bool_)
    buf = np.empty((4, max(n, 1)))
    top_lid = math.inf if lid is None else float(lid)
    i, zmax = 0, 0.0
    while i < n:
        check_interrupt()  # on a worker thread, a Ctrl-C stops the packing here
        i1 = min(i + 256, n)
        i, zmax = K.fill(x, z, rad, alive, i, i1, zmax, container.array, float(d), False, True,
                         0.0, False, top_lid, 16, rng, 64, buf[0], buf[1], buf[2], buf[3])
        if i < i1:
            return x[:i], z[:i], rad[:i]  # full to the lid
    return x, z, rad


def bond_order(x: np.ndarray, z: np.ndarray, rad: np.ndarray, reach: float = 1.2) -> np.ndarray:
    """Local bond-orientational order ``|psi_6|`` of every grain (1: triangular lattice).

    Neighbours are grains closer than ``reach`` times the pair's contact
    distance; a grain with no neighbour gets NaN.
    """
    pts = np.c_[x, z]
    pairs = cKDTree(pts).query_pairs(2.0 * reach * float(np.max(rad)), output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    dx = x[j] - x[i]
    dz = z[j] - z[i]
    near = np.hypot(dx, dz) < reach * (rad[i] + rad[j])
    i, j, dx, dz = i[near], j[near], dx[near], dz[near]
    e = np.exp(6j * np.arctan2(dz, dx))
    s = np.zeros(x.size, dtype=complex)
    c = np.zeros(x.size)
    np.add.at(s, i, e)
    np.add.at(s, j, e)  # the bond angle + pi has the same 6-fold phase
    np.add.at(c, i, 1.0)
    np.add.at(c, j, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.abs(s) / np.where(c > 0, c, np.nan)
