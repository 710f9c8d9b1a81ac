"""Plain-numpy reference of one spot move and one relaxation sweep (for tests).

Brute force over all grains, no cell list: slow, obviously correct, and the
yardstick the numba kernels in :mod:`granflow_spot._kernels` are tested
against. The walls are :mod:`granflow.numerics.walls` called with numpy
arrays -- the same functions the kernels compile -- so kernel and reference
share one geometry (tested on its own against wall segments in
``tests/numerics/test_walls.py``): a grain leaves only when its move crosses
the orifice, any other move is clamped inside.
"""

from __future__ import annotations

import numpy as np

from granflow.numerics import walls

__all__ = ["move_np", "relax_np", "relax_set_np", "spot_move_np"]


def move_np(
    x: np.ndarray, z: np.ndarray, x1: np.ndarray, z1: np.ndarray, rad: np.ndarray,
    geo: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moves of legal centres towards ``(x1, z1)``: ``(x, z, gone)``.

    A move crossing the orifice leaves (the position is the target); any other
    is clamped inside the walls.
    """
    gone = np.asarray(walls.exits(x, z, x1, z1, geo, rad), dtype=bool)
    cx, cz = walls.clamp(x1, z1, geo, rad)
    return np.where(gone, x1, cx), np.where(gone, z1, cz), gone


def spot_move_np(
    x: np.ndarray, z: np.ndarray, rad: np.ndarray, alive: np.ndarray, geo: np.ndarray,
    w: float, rs: float, mx: float, mz: float, dx: float, dz: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One block move: grains within ``rs`` of ``(mx, mz)`` move by ``-w (dx, dz)``.

    Grain ``i`` has radius ``rad[i]`` (kept that far from the walls). Returns new
    ``(x, z, alive)``; grains whose move crossed the orifice have left.
    """
    inside = alive & ((x - mx) ** 2 + (z - mz) ** 2 < rs * rs)
    nx, nz, gone = move_np(x, z, x - w * dx, z - w * dz, rad, geo)
    x_out = np.where(inside, nx, x)
    z_out = np.where(inside, nz, z)
    alive_out = alive & ~(inside & gone)
    return x_out, z_out, alive_out


def relax_np(
    x: np.ndarray, z: np.ndarray, rad: np.ndarray, alive: np.ndarray, geo: np.ndarray,
    alpha: float, cx: float, cz: float, radius: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One relaxation sweep about ``(cx, cz)`` (see ``_kernels.relax_step``).

    A pair overlaps when its centres are closer than ``rad[i] + rad[j]``.
    """
    movable = alive & ((x - cx) ** 2 + (z - cz) ** 2 < radius * radius)
    return relax_set_np(x, z, rad, alive, geo, alpha, movable)


def relax_set_np(
    x: np.ndarray, z: np.ndarray, rad: np.ndarray, alive: np.ndarray, geo: np.ndarray,
    alpha: float, movable: np.ndarray, above: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One relaxation sweep of the grains ``movable & alive`` (the rest stay fixed).

    Only pairs overlapping by more than ``above`` times their contact distance
    push (``above > 0``: a repair sweep of :func:`granflow_spot._relax.relax_region`).
    """
    movable = movable & alive
    idx = np.flatnonzero(movable)
    others = np.flatnonzero(alive)
    ddx = x[idx, None] - x[None, others]
    ddz = z[idx, None] - z[None, others]
    r = np.hypot(ddx, ddz)
    c = rad[idx, None] + rad[None, others]
    closer = ddx * ddx + ddz * ddz < (1.0 - above) * (1.0 - above) * c * c  # as the kernel
    over = (r < c) & (r > 1e-15 * c) & (idx[:, None] != others[None, :]) & closer
    weight = np.where(movable[others][None, :], 0.5, 1.0)
    f = np.where(over, alpha * weight * (c - r) / np.where(r > 0, r, 1.0), 0.0)
    sx = np.sum(f * ddx, axis=1)
    sz = np.sum(f * ddz, axis=1)
    wx, wz = walls.clamp(x[idx], z[idx], geo, rad[idx])
    sx += alpha * (wx - x[idx])
    sz += alpha * (wz - z[idx])
    nx, nz, gone = move_np(x[idx], z[idx], x[idx] + sx, z[idx] + sz, rad[idx], geo)
    x_out = x.copy()
    z_out = z.copy()
    x_out[idx] = nx
    z_out[idx] = nz
    alive_out = alive.copy()
    alive_out[idx] = ~gone
    return x_out, z_out, alive_out
