"""Heights anywhere: rows of a field at heights between its cell rows.

:func:`plan_rows` maps requested heights onto a field's rows. A height
within :data:`Z_ATOL_D` grain diameters of a row is that row, exactly; a
height between two rows is interpolated **linearly in z between the two
neighbouring rows** (``v = (1 - f) v0 + f v1``), and its standard error is
propagated as for independent cells, ``s^2 = (1 - f)^2 s0^2 + f^2 s1^2``
(:meth:`RowPlan.sigmas`). A NaN in either neighbour gives NaN. The distance
to the nearest row is kept (:attr:`RowPlan.distance`) so a result can report
how far it is from measured data. Heights below the lowest or above the
highest row are not extrapolated: the error names the nearest rows, never
the whole list. :func:`match_heights` is the exact-row form used by the
figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from granflow.exceptions import FitError, SchemaError

if TYPE_CHECKING:
    from granflow.core.scene import Scene

__all__ = ["Z_ATOL_D", "RowPlan", "match_heights", "nearest_rows", "plan_rows"]

#: Heights within ``Z_ATOL_D`` grain diameters are the same row.
Z_ATOL_D = 1e-3


def _fmt(z: float, d: float) -> str:
    return f"{z:.6g} m ({z / d:.2f} d)"


def nearest_rows(zd: np.ndarray, zi: float, d: float) -> str:
    """``"nearest rows: ..."``: the one or two rows of ``zd`` closest to ``zi`` (m)."""
    if zd.size == 0:
        return "the field has no rows"
    order = np.argsort(np.abs(zd - zi), kind="stable")
    if zd.size == 1 or not np.isfinite(zi):
        return f"nearest row: z = {_fmt(float(zd[order[0]]), d)}"
    below = zd[zd <= zi]
    above = zd[zd >= zi]
    if below.size and above.size:
        pair = [float(below.max()), float(above.min())]
    else:
        pair = sorted(float(zd[k]) for k in order[:2])
    return f"nearest rows: z = {_fmt(pair[0], d)} and {_fmt(pair[1], d)}"


@dataclass(frozen=True)
class RowPlan:
    """Where each requested height lies among the data rows.

    ``k0``/``k1`` are the neighbouring row indices (equal on a row), ``f``
    the weight of ``k1`` (0 on a row), ``distance`` the distance to the
    nearest row (m, 0 on a row).
    """

    z: np.ndarray
    k0: np.ndarray
    k1: np.ndarray
    f: np.ndarray
    distance: np.ndarray

    def values(self, arr: np.ndarray) -> np.ndarray:
        """``arr`` (``..., z, x``) at the planned heights, linear in z between rows."""
        a0, a1 = arr[..., self.k0, :], arr[..., self.k1, :]
        f = self.f[:, None]
        with np.errstate(invalid="ignore"):
            mixed = (1.0 - f) * a0 + f * a1
        return np.where(f == 0.0, a0, mixed)

    def sigmas(self, sig: np.ndarray) -> np.ndarray:
        """Standard errors (``..., z, x``) at the planned heights (independent cells)."""
        s0, s1 = sig[..., self.k0, :], sig[..., self.k1, :]
        f = self.f[:, None]
        with np.errstate(invalid="ignore"):
            mixed = np.sqrt(((1.0 - f) * s0) ** 2 + (f * s1) ** 2)
        return np.where(f == 0.0, s0, mixed)


def plan_rows(zd: np.ndarray, want: Any, d: float, what: str) -> RowPlan:
    """Plan the heights ``want`` (m) on the rows ``zd`` (m, increasing).

    Raises
    ------
    SchemaError
        A height that is not finite or lies outside the rows; the message
        names the nearest rows.
    """
    try:
        heights = np.atleast_1d(np.asarray(want, dtype=float)).ravel()
    except (TypeError, ValueError):
        msg = f"{what}: heights z must be numbers in m, got {want!r}"
        raise SchemaError(msg) from None
    if heights.size == 0:
        msg = f"{what}: heights z is empty; give at least one height in m (or None: every row)"
        raise SchemaError(msg)
    atol = Z_ATOL_D * d
    k0, k1, f, dist = [], [], [], []
    for zi in heights:
        zi = float(zi)
        if not np.isfinite(zi):
            msg = (f"{what}: z={zi!r} m is not a row of the data: heights must be finite "
                   f"({nearest_rows(zd, zi, d)})")
            raise SchemaError(msg)
        if zd.size == 0:
            msg = f"{what}: z={zi!r} m is not a row of the data: the field has no rows"
            raise SchemaError(msg)
        near = int(np.argmin(np.abs(zd - zi)))
        if abs(zd[near] - zi) <= atol:
            k0.append(near)
            k1.append(near)
            f.append(0.0)
            dist.append(0.0)
            continue
        if zi < zd[0] or zi > zd[-1]:
            side, edge = ("above the highest", zd[-1]) if zi > zd[-1] else ("below the lowest",
                                                                             zd[0])
            msg = (
                f"{what}: z={zi!r} m is not a row of the data: it lies {side} row, "
                f"z = {_fmt(float(edge), d)}; heights between two rows are interpolated, "
                "beyond the rows not"
            )
            raise SchemaError(msg)
        j = int(np.searchsorted(zd, zi))  # zd[j - 1] < zi < zd[j]
        k0.append(j - 1)
        k1.append(j)
        f.append(float((zi - zd[j - 1]) / (zd[j] - zd[j - 1])))
        dist.append(float(min(zi - zd[j - 1], zd[j] - zi)))
    return RowPlan(heights, np.asarray(k0, dtype=int), np.asarray(k1, dtype=int),
                   np.asarray(f, dtype=float), np.asarray(dist, dtype=float))


def flowing_rows(v: np.ndarray) -> np.ndarray:
    """Rows (``..., z, x`` -> ``z``) with ``v > 0`` somewhere in every sample."""
    with np.errstate(invalid="ignore"):
        flow = np.nan_to_num(v, nan=0.0) > 0
    flow = flow.any(axis=-1)
    return flow.reshape((-1, flow.shape[-1])).all(axis=0)


def check_plan(plan: RowPlan, v: np.ndarray, d: float, what: str) -> None:
    """Refuse planned rows at the orifice plane or without flow (``v``: ``..., z, x``)."""
    flowing = flowing_rows(v)
    for i, zi in enumerate(plan.z):
        if zi <= 0.0:
            msg = (f"{what}: z={float(zi)!r} m is the orifice plane (or below it), where v does "
                   "not depend on the model parameter; choose heights above z = 0")
            raise FitError(msg)
        if not flowing[i]:
            where = "row" if plan.distance[i] == 0 else "height (interpolated between rows)"
            msg = (f"{what}: the {where} z={float(zi)!r} m ({float(zi) / d:.2f} d) has no flow "
                   "(v is 0 or NaN everywhere); choose rows with flow")
            raise FitError(msg)


def match_heights(ds: xr.Dataset, z: Any, scene: Scene, what: str) -> np.ndarray:
    """Indices of the data rows at the requested heights (every flowing row for None).

    Exact rows only (within :data:`Z_ATOL_D` d); for heights between rows use
    :func:`plan_rows`. Errors name the nearest rows.
    """
    zd = np.asarray(ds["z"].values, dtype=float)
    v = ds["v"]
    other = [dim for dim in v.dims if dim not in ("z", "x")]
    arr = np.asarray(v.transpose(*other, "z", "x").values, dtype=float)
    flowing = flowing_rows(arr)
    if z is None:
        idx = np.flatnonzero(flowing & (zd > 0))
        if idx.size == 0:
            msg = f"{what}: no row of the field has flow above z = 0 (every v is 0 or NaN)"
            raise FitError(msg)
        return idx
    d = scene.grain_diameter
    plan = plan_rows(zd, z, d, what)
    for zi, dist in zip(plan.z, plan.distance, strict=True):
        if dist > 0:
            msg = (f"{what}: z={float(zi)!r} m is not a row of the data; "
                   f"{nearest_rows(zd, float(zi), d)}")
            raise SchemaError(msg)
    check_plan(plan, arr[..., plan.k0, :], d, what)
    return np.unique(plan.k0)
