"""The grains of the ``dem`` backend: the initial fill and the re-insertion (reduced units).

Lengths in grain diameters ``d`` (LAMMPS ``units lj``, see
:mod:`granflow_dem._lammps`): :func:`_reduced_container` is the scene's
container in those units; :func:`deposited_fill` the backend's start, a
disordered pile deposited grain by grain as a silo is filled (the same
steepest-descent deposition that re-inserts grains, so the packing the flow
starts from is the packing it keeps building); :func:`initial_fill` the
older dilute lattice that falls and settles to the fill height (ordered, and
slow to settle: kept for callers that drive the engine directly);
:func:`reinsert` the deposition of the grains that left through the orifice.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from granflow.numerics import particles as gp
from granflow.numerics.packing import GEO_L2, GEO_W2, GEO_XC

if TYPE_CHECKING:
    from granflow import Scene

__all__ = ["deposited_fill", "initial_fill", "reinsert"]

#: Settled packing fraction assumed to size the initial fill (2-D polydisperse disks).
_PHI_SETTLED = 0.83
#: Area fraction of the initial lattice of largest-size disks.
_PHI_LATTICE = 0.80


def _reduced_container(scene: Scene) -> gp.Container:
    """The scene's container with lengths in grain diameters."""
    arr = gp.Container.from_scene(scene).array.copy()
    arr[[GEO_L2, GEO_W2, GEO_XC]] /= scene.grain_diameter
    return gp.Container(arr)


def initial_fill(
    container: gp.Container, top: float, d_range: tuple[float, float], rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grains (reduced units) that, once settled, fill the container to about ``top``.

    A jittered triangular lattice of the largest diameter (area fraction 0.80 of
    largest disks, :func:`granflow.numerics.particles.jittered_lattice`, overlap-free for
    every diameter), the ``n`` lowest sites kept, ``n`` the count that fills the
    container to ``top`` at a settled area fraction of 0.83; diameters uniform
    in ``d_range``.

    Returns
    -------
    x, z, diameter : numpy.ndarray
    """
    d_min, d_max = d_range
    mean_area = 0.25 * math.pi * (d_min**2 + d_min * d_max + d_max**2) / 3.0
    n = max(int(round(_PHI_SETTLED * container.area(top) / mean_area)), 1)
    h = top * _PHI_SETTLED / (_PHI_LATTICE * mean_area / (0.25 * math.pi * d_max**2))
    for _ in range(20):
        x, z = gp.jittered_lattice(container, d_max, h, rng, fraction=_PHI_LATTICE)
        if x.size >= n:
            break
        h *= 1.25
    order = np.argsort(z, kind="stable")[:n]
    x, z = x[order], z[order]
    diameter = rng.uniform(d_min, d_max, x.size)
    return x, z, diameter


#: Area fraction of a deposited pile (numerics.packing.random_packing: 0.79-0.80 measured).
_PHI_DEPOSITED = 0.80


def deposited_fill(
    container: gp.Container, top: float, d_range: tuple[float, float], rng: np.random.Generator,
    lid: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A disordered pile (reduced units) filling the container to about ``top``, at rest.

    :func:`granflow.numerics.packing.random_packing` with the orifice closed:
    grains with diameters uniform in ``d_range`` dropped one at a time onto
    the free surface, each rolling downhill until it rests on two grains or
    a wall (overlap-free); their summed area is 0.80 of the container's area
    below ``top`` (the pile's own area fraction, so the free surface ends
    near ``top``). Unlike the lattice of :func:`initial_fill` nothing falls:
    under gravity the pile only takes up its contact overlaps (about
    ``1e-3 d``), so it settles within a few ``tau``, and its bond order is
    that of the re-inserted grains (``|psi_6|`` about 0.5, against about 1 for
    a lattice), so the flow does not slowly erase an ordered start. ``lid``:
    the highest centre allowed (d). About 0.2 ms per grain.

    Returns
    -------
    x, z, diameter : numpy.ndarray
    """
    d_min, d_max = d_range
    nominal = 0.5 * (d_min + d_max)
    p = (d_max - d_min) / (d_max + d_min)
    x, z, rad = gp.random_packing(container, nominal, top, rng, polydispersity=p,
                                  fraction=_PHI_DEPOSITED, lid=lid)
    return x, z, 2.0 * rad


def reinsert(
    x: np.ndarray, z: np.ndarray, diameter: np.ndarray, alive: np.ndarray, slots: np.ndarray,
    container: gp.Container, lid: float, rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, float]:
    """New resting places on top of the pile for the grains ``slots`` (reduced units).

    Each grain in turn is dropped at a random ``x`` and deposited by steepest
    descent (:func:`granflow.numerics.particles.deposit`) with the largest diameter as
    the contact distance, so it overlaps no grain whatever the diameters; a
    grain that would rest above ``lid`` is dropped again (16 tries, lowest kept).

    Returns
    -------
    x_new, z_new : numpy.ndarray
        The new centres of ``slots``.
    overlap : float
        The largest overlap ``(d_i + d_j)/2 - r_ij`` of a re-inserted grain with
        any other grain (d); negative when none touches.

    Raises
    ------
    DemError
        When the pile has reached the lid: no room to re-insert.
    """
    from granflow_dem._lammps import DemError

    alive = alive.copy()
    d_max = float(np.max(diameter))
    radii = 0.5 * np.asarray(diameter, dtype=float)
    x_new = np.empty(slots.size)
    z_new = np.empty(slots.size)
    worst = -math.inf
    for k, i in enumerate(slots):
        alive[i] = False
        best = (math.nan, math.inf)
        for _ in range(16):
            # each pair at its own contact distance (the nominal d_max only
            # sets the neighbourhood searched)
            xi, zi = gp.deposit(x, z, alive, container, d_max, rng, radii=radii,
                                radius=float(radii[i]))
            if zi < best[1]:
                best = (xi, zi)
            if zi <= lid:
                break
        if best[1] > lid:
            msg = (f"model 'dem': no room to re-insert a grain under the container top "
                   f"(the pile reached {best[1]:.4g} d, the lid is at {lid:.4g} d); use a "
                   "taller container or a lower window")
            raise DemError(msg)
        x[i], z[i] = best
        alive[i] = True
        x_new[k], z_new[k] = best
        others = alive.copy()
        others[i] = False
        r = np.hypot(x[others] - x[i], z[others] - z[i])
        if r.size:
            worst = max(worst, float(np.max(0.5 * (diameter[others] + diameter[i]) - r)))
    return x_new, z_new, worst
