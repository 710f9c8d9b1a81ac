"""What the ``dem`` backend measures in its recordings (reduced units in, SI out).

:func:`count_outside` (grains outside the container: a check of the walls),
:func:`bulk_packing` (the area fraction in the bulk per frame) and
:func:`discharge` (number, grain-area and bulk flux with block-average
standard errors, converted to SI).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from granflow.numerics import particles as gp
from granflow.numerics.packing import GEO_COT, GEO_L2, GEO_W2, GEO_XC

__all__ = ["BLOCKS", "bulk_packing", "count_outside", "discharge"]

#: Blocks per run for the block-average errors.
BLOCKS = 8


def _segment_distance(
    px: np.ndarray, pz: np.ndarray, a: tuple[float, float], b: tuple[float, float],
) -> np.ndarray:
    """Distance from points to the segment ``a``-``b`` (reduced units)."""
    ex, ez = b[0] - a[0], b[1] - a[1]
    t = np.clip(((px - a[0]) * ex + (pz - a[1]) * ez) / (ex * ex + ez * ez), 0.0, 1.0)
    return np.hypot(px - a[0] - t * ex, pz - a[1] - t * ez)


def count_outside(
    fx: np.ndarray, fz: np.ndarray, diameter: np.ndarray, container: gp.Container,
    tol: float = 0.01, far: float = 1e6,
) -> int:
    """Recorded positions outside the container, other than grains leaving through the orifice.

    The container's walls as segments (reduced units): the side walls; for a
    silo the top of the bottom plate and the plate's faces in the slit
    (``-1 d <= z <= 0``); for a hopper the funnel walls from the orifice edges
    ``(+-W/2, 0)`` to the vertical walls, and the wedges' undersides. A centre
    is inside when it lies on the container's side of them (above the plate or
    funnel, or in the slit below the orifice) and keeps its radius, less ``tol``
    d of contact overlap, from every segment. Below the plate a leaving grain
    falls freely.
    """
    from granflow_dem._lammps import PLATE

    a = container.array
    half, w2, xc = float(a[GEO_L2]), float(a[GEO_W2]), float(a[GEO_XC])
    r = np.broadcast_to(0.5 * diameter, fx.shape) - tol
    x = np.asarray(fx, dtype=float)
    z = np.asarray(fz, dtype=float)
    if container.hopper:
        cot = float(a[GEO_COT])
        side = w2 if cot == 0.0 else half
        u = np.abs(x)  # mirror: both funnel walls alike
        dist = side - u
        if cot > 0.0:
            z_t = (half - w2) / cot
            dist = np.minimum(dist, _segment_distance(u, z, (w2, 0.0), (half, z_t)))
            dist = np.minimum(dist, _segment_distance(u, z, (w2, 0.0), (w2 + far, 0.0)))
            interior = np.where(z >= 0.0, u <= w2 + z * cot, u < w2)
        else:
            interior = u <= side
        below = z < -PLATE  # falling below the orifice plane (no wall there)
    else:
        u = np.abs(x - xc)
        dist = half - np.abs(x)
        for sign in (-1.0, 1.0):  # plate tops and the slit's faces
            edge = xc + sign * w2
            outer = sign * (half + far)
            dist = np.minimum(dist, _segment_distance(x, z, (edge, 0.0), (outer, 0.0)))
            dist = np.minimum(dist, _segment_distance(x, z, (edge, 0.0), (edge, -PLATE)))
        interior = np.where(z >= 0.0, np.abs(x) <= half, u < w2)
        below = z < -PLATE
    ok = below | (interior & (dist >= r))
    return int(np.count_nonzero(~ok))


def bulk_packing(
    fx: np.ndarray, fz: np.ndarray, diameter: np.ndarray, container: gp.Container, top: float,
) -> np.ndarray:
    """Area fraction per frame in the bulk: heights 0.3-0.8 of the fill, 1.5 d from the walls.

    Centres inside the box are counted with their whole area (unbiased for a
    homogeneous packing); reduced units.
    """
    z_a, z_b = 0.3 * top, 0.8 * top
    lo, hi = container.x_bounds(np.array(z_a), 1.5)
    lo, hi = float(lo), float(hi)
    if hi <= lo or z_b <= z_a:
        return np.full(fx.shape[0], np.nan)
    inside = (fx >= lo) & (fx <= hi) & (fz >= z_a) & (fz <= z_b)
    area = 0.25 * math.pi * diameter**2
    return (inside * area).sum(axis=1) / ((hi - lo) * (z_b - z_a))


def _blocks(values_t: np.ndarray, weights: np.ndarray, t_rec: float) -> np.ndarray:
    """Rates (sum of weights per unit time) in ``BLOCKS`` equal blocks of ``[0, t_rec]``."""
    edges = np.linspace(0.0, t_rec, BLOCKS + 1)
    sums, _ = np.histogram(values_t, bins=edges, weights=weights)
    return sums / (t_rec / BLOCKS)


def _mean_err(blocks: np.ndarray) -> tuple[float, float]:
    blocks = blocks[np.isfinite(blocks)]
    if blocks.size == 0:
        return math.nan, math.nan
    err = float(np.std(blocks, ddof=1) / math.sqrt(blocks.size)) if blocks.size > 1 else math.nan
    return float(np.mean(blocks)), err


def discharge(diags: list[dict[str, Any]], cfg: dict[str, Any], d: float) -> dict[str, float]:
    """Number, grain-area and bulk flux (SI) with block-average standard errors.

    Each run's recording is cut into :data:`BLOCKS` equal blocks; the rates of
    all blocks of all runs are treated as independent samples (mean, and the
    standard error ``std / sqrt(n_blocks)``). ``Q = area flux / phi`` with
    ``phi`` the bulk area fraction; its relative error adds those of the two
    in quadrature.
    """
    tau = cfg["tau"]
    nb, ab, pb = [], [], []
    for g in diags:
        t = g["exit_t"]
        nb.append(_blocks(t, np.ones(t.size), g["t_rec"]))
        ab.append(_blocks(t, g["exit_area"], g["t_rec"]))
        phi = g["phi"]
        k = phi.size // BLOCKS
        if k >= 1:
            pb.append(phi[: k * BLOCKS].reshape(BLOCKS, k).mean(axis=1))
        else:
            pb.append(phi)
    J, J_err = _mean_err(np.concatenate(nb))
    A, A_err = _mean_err(np.concatenate(ab))
    phi, phi_err = _mean_err(np.concatenate(pb))
    J, J_err = J / tau, J_err / tau
    A, A_err = A * d * d / tau, A_err * d * d / tau
    Q = A / phi if phi > 0 else math.nan
    rel = math.hypot(A_err / A, phi_err / phi) if A > 0 and phi > 0 else math.nan
    return {
        "dem_number_flux": J, "dem_number_flux_err": J_err,
        "dem_area_flux": A, "dem_area_flux_err": A_err,
        "dem_packing_fraction": phi, "dem_packing_fraction_err": phi_err,
        "dem_flow_rate": Q, "dem_flow_rate_err": Q * rel if A > 0 else math.nan,
        "dem_blocks": BLOCKS * len(diags),
        # an arch across the orifice stops a 2-D flow: no exit in a run's last block
        "dem_clogged": int(any(b[-1] == 0 for b in nb)),
        "dem_number_flux_blocks": np.concatenate(nb) / tau,
    }
