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
from granflow.numerics import walls
from granflow.numerics.packing import GEO_COT, GEO_W2, GEO_XC

__all__ = ["BLOCKS", "STEADY_SIGMAS", "bulk_packing", "count_outside", "discharge", "drift",
           "flux_history"]

#: Blocks per run for the block-average errors.
BLOCKS = 8
#: The discharge counts as steady when its drift over the recording is within this
#: many standard errors of zero (:func:`drift`).
STEADY_SIGMAS = 3.0


def count_outside(
    fx: np.ndarray, fz: np.ndarray, diameter: np.ndarray, container: gp.Container,
    tol: float = 0.01,
) -> int:
    """Recorded positions outside the container, other than grains leaving through the orifice.

    The walls are those of every particle backend, :mod:`granflow.numerics.walls`
    (reduced units): at and above the orifice plane a centre is inside when
    :func:`~granflow.numerics.walls.inside` holds for its radius less ``tol`` d
    of contact overlap (side walls, the bottom plate or the funnel, the
    orifice edges as corners). The one thing those walls do not model is the
    LAMMPS plate's thickness: below the orifice plane, down to ``z = -PLATE``,
    a leaving grain is in the slit under the orifice, inside when it lies in
    :func:`~granflow.numerics.walls.x_range` there (the orifice less its
    corners) and, where the slit has faces (a silo's plate; a vertical
    channel, whose side walls go on down), keeps its radius from them:
    ``|x - a| <= W/2 - r``. A hopper's funnel ends at the orifice plane (its
    wedges' undersides), so its slit has only the corners. Below the plate a
    leaving grain falls freely.
    """
    from granflow_dem._lammps import PLATE

    geo = container.array
    x = np.asarray(fx, dtype=float)
    z = np.asarray(fz, dtype=float)
    m = np.broadcast_to(0.5 * diameter, x.shape) - tol
    lo, hi = walls.x_range(z, geo, m)
    legal = (x >= lo) & (x <= hi)  # with z >= 0: walls.inside; below: the orifice less its corners
    if not container.hopper or float(geo[GEO_COT]) == 0.0:  # the slit's faces
        axis = 0.0 if container.hopper else float(geo[GEO_XC])
        legal &= (z >= 0.0) | (np.abs(x - axis) <= float(geo[GEO_W2]) - m)
    ok = (z < -PLATE) | legal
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


#: Exits per block expected before an empty last block counts as a clog.
CLOG_COUNT = 3.0


def _clogged(counts: np.ndarray) -> bool:
    """Whether a run's block exit counts end in a clog (see :data:`CLOG_COUNT`)."""
    if not np.any(counts > 0):
        return True
    return bool(counts[-1] == 0 and np.mean(counts[:-1]) >= CLOG_COUNT)


def _mean_err(blocks: np.ndarray) -> tuple[float, float]:
    blocks = blocks[np.isfinite(blocks)]
    if blocks.size == 0:
        return math.nan, math.nan
    err = float(np.std(blocks, ddof=1) / math.sqrt(blocks.size)) if blocks.size > 1 else math.nan
    return float(np.mean(blocks)), err


def flux_history(diags: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Number flux against time since the orifice opened, runs averaged (reduced units).

    Bins of the recording's block width ``t_rec / BLOCKS``: whole bins of the
    warm-up ending at its end (exits at that instant count in the warm-up), then
    the recording's :data:`BLOCKS` blocks (the ones the errors use).

    Returns
    -------
    t, rate : numpy.ndarray
        Bin centres (tau since the opening) and grains per tau.
    """
    t_rec = diags[0]["t_rec"]
    t_warm = diags[0]["t_warm"]
    width = t_rec / BLOCKS
    n_warm = int(math.floor(t_warm / width + 1e-9))
    warm_edges = t_warm - width * np.arange(n_warm, -1, -1)
    rates = []
    for g in diags:
        t = np.asarray(g["open_exit_t"], dtype=float)
        warm, _ = np.histogram(t[t <= t_warm], bins=warm_edges) if n_warm else (np.zeros(0), 0)
        rec = _blocks(t[t > t_warm] - t_warm, np.ones(int(np.sum(t > t_warm))), t_rec)
        rates.append(np.r_[np.asarray(warm, dtype=float) / width, rec])
    centres = np.r_[warm_edges[:-1] + 0.5 * width, t_warm + width * (np.arange(BLOCKS) + 0.5)]
    return centres, np.mean(rates, axis=0)


def drift(blocks: np.ndarray, t_rec: float) -> tuple[float, float]:
    """Relative change of a flux across the recording, from a straight line through its blocks.

    ``blocks`` holds :data:`BLOCKS` rates per run (runs one after the other; each
    run's block ``j`` lies at ``(j + 1/2) t_rec / BLOCKS``). The slope of an
    ordinary least-squares line (error from the residual scatter) times
    ``t_rec``, divided by the mean rate. Returns ``(drift, standard error)``;
    NaN when the mean is not positive.
    """
    b = np.asarray(blocks, dtype=float)
    runs = b.size // BLOCKS
    t = np.tile((np.arange(BLOCKS) + 0.5) * t_rec / BLOCKS, runs)
    mean = float(np.mean(b)) if b.size else math.nan
    if not mean > 0 or b.size < 4:
        return math.nan, math.nan
    coef, cov = np.polyfit(t, b, 1, cov=True)
    return float(coef[0] * t_rec / mean), float(math.sqrt(cov[0, 0]) * t_rec / mean)


def discharge(diags: list[dict[str, Any]], cfg: dict[str, Any], d: float) -> dict[str, float]:
    """Number, grain-area and bulk flux (SI) with block-average standard errors.

    Each run's recording is cut into :data:`BLOCKS` equal blocks; the rates of
    all blocks of all runs are treated as independent samples (mean, and the
    standard error ``std / sqrt(n_blocks)``). ``Q = area flux / phi`` with
    ``phi`` the bulk area fraction; its relative error adds those of the two
    in quadrature. The steady state: ``dem_flux_time`` (s since the orifice
    opened) and ``dem_flux_history`` (grains s-1, :func:`flux_history`), the
    recording's relative ``dem_flux_drift`` with its error (:func:`drift`) and
    ``dem_steady`` (1 when the drift is within :data:`STEADY_SIGMAS` errors).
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
    change, change_err = drift(np.concatenate(nb), diags[0]["t_rec"])
    hist_t, hist_rate = flux_history(diags)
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
        # although its other blocks average at least CLOG_COUNT exits (a steady
        # Poisson stream empties a block with probability exp(-3) = 5 % or less)
        "dem_clogged": int(any(_clogged(b * g["t_rec"] / BLOCKS) for b, g in
                               zip(nb, diags, strict=True))),
        "dem_number_flux_blocks": np.concatenate(nb) / tau,
        # the steady state: number flux against time since the orifice opened
        # (warm-up and recording, runs averaged), and the recording's drift
        "dem_flux_time": hist_t * tau, "dem_flux_history": hist_rate / tau,
        "dem_flux_drift": change, "dem_flux_drift_err": change_err,
        "dem_steady": int(bool(abs(change) <= STEADY_SIGMAS * change_err)),
    }
