"""Plain-numpy reference of one spot move and one relaxation (for tests).

Brute force over all grains, no cell list: slow, obviously correct, and the
yardstick the numba kernels in :mod:`granflow_spot._kernels` are tested
against. Same conventions as the kernels (walls from
:class:`granflow.numerics.packing.Container`, hard walls at ``d/2``).
"""

from __future__ import annotations

import numpy as np

from granflow.numerics.packing import (
    GEO_COS,
    GEO_COT,
    GEO_HOPPER,
    GEO_L2,
    GEO_SIN,
    GEO_W2,
    GEO_XC,
)

__all__ = ["clamp_inside_np", "relax_np", "spot_move_np"]


def clamp_inside_np(
    x: np.ndarray, z: np.ndarray, geo: np.ndarray, m: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised twin of ``_kernels.clamp_inside`` (``m`` a scalar or one per centre)."""
    x = np.array(x, dtype=float, copy=True)
    z = np.array(z, dtype=float, copy=True)
    if geo[GEO_HOPPER] > 0.5:
        s, c = geo[GEO_SIN], geo[GEO_COS]
        up = z >= 0.0
        sd = (geo[GEO_W2] + z * geo[GEO_COT] - x) * s
        push = np.where(up & (sd < m), m - sd, 0.0)
        x -= push * s
        z += push * c
        sd = (geo[GEO_W2] + z * geo[GEO_COT] + x) * s
        push = np.where(up & (sd < m), m - sd, 0.0)
        x += push * s
        z += push * c
        half = geo[GEO_L2] - m
        x = np.clip(x, -half, half)
        return x, z
    half = geo[GEO_L2] - m
    x = np.clip(x, -half, half)
    xc, w2 = geo[GEO_XC], geo[GEO_W2]
    low = (z < m) & (z >= 0.0)
    floor = low & (np.abs(x - xc) >= w2)
    z = np.where(floor, m, z)
    edge = low & ~floor
    ex = np.where(x > xc, xc + w2, xc - w2)
    ddx = x - ex
    r = np.hypot(ddx, z)
    corner = edge & (r < m) & (r > 1e-300)
    scale = np.where(corner, m / np.where(r > 0, r, 1.0), 1.0)
    x = np.where(corner, ex + ddx * scale, x)
    z = np.where(corner, z * scale, z)
    return x, z


def spot_move_np(
    x: np.ndarray, z: np.ndarray, rad: np.ndarray, alive: np.ndarray, geo: np.ndarray,
    w: float, rs: float, mx: float, mz: float, dx: float, dz: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One block move: grains within ``rs`` of ``(mx, mz)`` move by ``-w (dx, dz)``.

    Grain ``i`` has radius ``rad[i]`` (kept that far from the walls). Returns new
    ``(x, z, alive)``; grains below ``z = 0`` have left.
    """
    inside = alive & ((x - mx) ** 2 + (z - mz) ** 2 < rs * rs)
    nx, nz = clamp_inside_np(x - w * dx, z - w * dz, geo, rad)
    x_out = np.where(inside, nx, x)
    z_out = np.where(inside, nz, z)
    alive_out = alive & ~(inside & (z_out < 0.0))
    return x_out, z_out, alive_out


def relax_np(
    x: np.ndarray, z: np.ndarray, rad: np.ndarray, alive: np.ndarray, geo: np.ndarray,
    alpha: float, cx: float, cz: float, radius: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One relaxation sweep about ``(cx, cz)`` (see ``_kernels.relax_step``).

    A pair overlaps when its centres are closer than ``rad[i] + rad[j]``.
    """
    movable = alive & ((x - cx) ** 2 + (z - cz) ** 2 < radius * radius)
    idx = np.flatnonzero(movable)
    others = np.flatnonzero(alive)
    ddx = x[idx, None] - x[None, others]
    ddz = z[idx, None] - z[None, others]
    r = np.hypot(ddx, ddz)
    c = rad[idx, None] + rad[None, others]
    over = (r < c) & (r > 1e-15 * c) & (idx[:, None] != others[None, :])
    weight = np.where(movable[others][None, :], 0.5, 1.0)
    f = np.where(over, alpha * weight * (c - r) / np.where(r > 0, r, 1.0), 0.0)
    sx = np.sum(f * ddx, axis=1)
    sz = np.sum(f * ddz, axis=1)
    wx, wz = clamp_inside_np(x[idx], z[idx], geo, rad[idx])
    sx += alpha * (wx - x[idx])
    sz += alpha * (wz - z[idx])
    nx, nz = clamp_inside_np(x[idx] + sx, z[idx] + sz, geo, rad[idx])
    x_out = x.copy()
    z_out = z.copy()
    x_out[idx] = nx
    z_out[idx] = nz
    alive_out = alive.copy()
    alive_out[idx] = nz >= 0.0
    return x_out, z_out, alive_out
