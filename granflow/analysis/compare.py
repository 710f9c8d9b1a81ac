"""Errors between two fields on any grids: :func:`compare`.

The two fields are brought onto a common grid: along ``x`` and along ``z``
separately, the coarser of the two coordinate axes (larger mean spacing),
restricted to the range both cover, and the finer field is interpolated
linearly onto it. Interpolation propagates NaN, so a point is compared only
where both fields are finite there: walls (NaN outside a hopper) and
unobserved cells are respected. Every reported error is symmetric in the two
fields; ties between equally coarse grids are broken by the coordinates
themselves, not by the argument order, so ``compare(a, b)`` and
``compare(b, a)`` agree exactly. ``compare(a, a)`` is zero.

With ``z=`` the fields are compared at those heights instead: each is
interpolated linearly in ``z`` between its two neighbouring rows (standard
errors propagated as for independent cells); a height outside either
field's rows is refused with the nearest rows named. Fields of different
geometries (a silo against a hopper, another width, orifice, angle or
orifice position) are still compared, cell by cell where both exist, but a
:class:`~granflow.GranflowWarning` names both geometries: the differences
then mix the geometry with the models.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from granflow.analysis._rows import plan_rows
from granflow.analysis.checks import require_kind, require_scene
from granflow.exceptions import GranflowWarning, SchemaError

if TYPE_CHECKING:
    from granflow.core.geometry import Geometry

__all__ = ["compare"]


def _spacing(c: np.ndarray) -> float:
    return float((c[-1] - c[0]) / (c.size - 1)) if c.size > 1 else np.inf


def _common_axis(ca: np.ndarray, cb: np.ndarray, dim: str) -> np.ndarray:
    """The coarser axis of the two, restricted to their overlap."""
    lo, hi = max(ca[0], cb[0]), min(ca[-1], cb[-1])
    scale = max(abs(ca).max(initial=0.0), abs(cb).max(initial=0.0), 1e-300)
    tol = 1e-9 * scale
    if ca.shape == cb.shape and np.allclose(ca, cb, rtol=0.0, atol=tol):
        return ca
    sa, sb = _spacing(ca), _spacing(cb)
    if sa != sb:
        coarse = ca if sa > sb else cb
    else:  # a tie: pick by the coordinates so the choice is symmetric
        coarse = ca if tuple(ca) <= tuple(cb) else cb
    keep = coarse[(coarse >= lo - tol) & (coarse <= hi + tol)]
    if keep.size == 0:
        msg = (
            f"compare: the two fields do not overlap along {dim!r}: "
            f"[{ca[0]!r}, {ca[-1]!r}] m and [{cb[0]!r}, {cb[-1]!r}] m"
        )
        raise SchemaError(msg)
    return np.clip(keep, lo, hi)


def _onto(da: xr.DataArray, dim: str, target: np.ndarray) -> xr.DataArray:
    """``da`` on ``target`` along ``dim``: exact where the points coincide, else linear."""
    c = np.asarray(da[dim].values, dtype=float)
    if c.shape == target.shape and np.array_equal(c, target):
        return da
    if c.size == 1:
        hit = np.isclose(target, c[0], rtol=1e-9, atol=0.0)
        out = da.reindex({dim: target}, method="nearest").where(
            xr.DataArray(hit, dims=dim, coords={dim: target}))
        return out
    return da.interp({dim: target}, method="linear")


def _std_err(ds: xr.Dataset, var: str) -> xr.DataArray | None:
    name = f"{var}_std"
    if name not in ds.data_vars or "count" not in ds.data_vars:
        return None
    cnt = ds["count"].astype(float)
    return (ds[name] / np.sqrt(cnt)).where(cnt > 0)


def _describe(g: Geometry, d: float) -> str:
    text = f"{g.kind} (width {g.width / d:.4g} d, orifice {g.orifice / d:.4g} d"
    if g.kind == "hopper":
        text += f", angle {g.angle:g} deg"
    elif g.orifice_center:
        text += f", orifice at x = {g.orifice_center / d:.4g} d"
    return text + ")"


def _same_geometry(ga: Geometry, gb: Geometry) -> bool:
    """Same container where the flow is: kind, width, orifice (size, place), angle.

    Lengths agree to 1e-6 of the width, angles to 1e-6 degree; the height
    and the depth do not enter.
    """
    if ga.kind != gb.kind:
        return False
    tol = 1e-6 * max(ga.width, gb.width)
    return (all(math.isclose(p, q, rel_tol=0.0, abs_tol=tol) for p, q in (
        (ga.width, gb.width), (ga.orifice, gb.orifice),
        (ga.orifice_center, gb.orifice_center)))
        and math.isclose(ga.angle, gb.angle, rel_tol=0.0, abs_tol=1e-6))


def _rows_at(ds: xr.Dataset, name: str, da: xr.DataArray, z: np.ndarray, d: float,
             sigma: bool = False) -> xr.DataArray:
    """``da`` at the heights ``z`` (m): rows, or linear in z between two rows."""
    plan = plan_rows(np.asarray(ds["z"].values, dtype=float), z, d,
                     f"compare() argument {name}")
    other = [dim for dim in da.dims if dim not in ("z", "x")]
    da = da.transpose(*other, "z", "x")
    arr = np.asarray(da.values, dtype=float)
    vals = plan.sigmas(arr) if sigma else plan.values(arr)
    coords: dict[str, Any] = {str(dim): da[dim] for dim in other}
    coords.update(z=("z", plan.z), x=da["x"])
    return xr.DataArray(vals, dims=(*other, "z", "x"), coords=coords, attrs=da.attrs)


def compare(a: xr.Dataset, b: xr.Dataset, *, var: str = "v",
            z: float | Sequence[float] | None = None) -> xr.Dataset:
    """Per-height errors between two fields.

    Parameters
    ----------
    a, b : Dataset
        Field datasets (model or data) on any grids; ``run``/``time`` dims
        broadcast against each other.
    var : str
        The variable compared (``"v"`` or ``"u"``, m s-1).
    z : float or sequence of float, optional
        Heights to compare at (m); default the rows common to both. Between
        a field's rows it is interpolated linearly in z; outside them refused.

    Returns
    -------
    Dataset
        On the common ``z`` (and ``run``/``time`` when present):

        ``l2``
            root-mean-square difference over the cells of a row (m s-1);
        ``max``
            largest absolute difference (m s-1);
        ``relative``
            ``l2 / sqrt(mean((a^2 + b^2) / 2))`` (1);
        ``chi2``, ``chi2_reduced``
            ``sum (a - b)^2 / (sa^2 + sb^2)`` and its mean per cell, where
            standard errors ``s = {var}_std / sqrt(count)`` exist in either field
            (absent otherwise);
        ``n``
            cells compared;

        and the same over all rows as ``l2_total``, ``max_total``,
        ``relative_total`` (and ``chi2_total``).

    Raises
    ------
    SchemaError
        If either is not a field dataset with its scene, lacks ``var``, the
        two do not overlap, or a height ``z`` lies outside a field's rows.

    Warns
    -----
    GranflowWarning
        When the two fields' geometries differ (both are named).

    Examples
    --------
    >>> import granflow
    >>> scene = granflow.scenes.choi2005("silo")
    >>> d = scene.grain_diameter
    >>> narrow = granflow.solve(scene, model="kinematic", b=1.3 * d)
    >>> wide = granflow.solve(scene, model="kinematic", b=2.0 * d)
    >>> c = granflow.compare(narrow, wide)
    >>> c["relative"].dims, bool((c["relative"] > 0).all())
    (('z',), True)
    """
    scenes = []
    for name, ds in (("a", a), ("b", b)):
        require_kind(ds, "field", f"compare() argument {name}")
        scenes.append(require_scene(ds, f"compare() argument {name}"))
        if var not in ds.data_vars:
            msg = (
                f"compare() argument {name} has no variable {var!r} "
                f"(variables: {list(ds.data_vars)})"
            )
            raise SchemaError(msg)
        nz, nx = int(ds.sizes.get("z", 0)), int(ds.sizes.get("x", 0))
        if nz == 0 or nx == 0:
            msg = (f"compare() argument {name} is an empty field: no rows (z has {nz} and x has "
                   f"{nx} points)")
            raise SchemaError(msg)
        if not bool(np.isfinite(np.asarray(ds[var].values, dtype=float)).any()):
            msg = (f"compare() argument {name} has no finite {var} (every value is NaN: no flow "
                   "observed); nothing to compare")
            raise SchemaError(msg)
    ga, gb = scenes[0].geometry, scenes[1].geometry
    d = scenes[0].grain_diameter
    same = _same_geometry(ga, gb)
    if not same:
        warnings.warn(
            f"compare(): the two fields are of different geometries: a is {_describe(ga, d)}, "
            f"b is {_describe(gb, d)}; they are compared where both have cells, so the "
            "differences mix the geometry with the models", GranflowWarning, stacklevel=2)
    fields = {"a": a, "b": b}
    grid = {"x": _common_axis(np.asarray(a["x"].values, dtype=float),
                              np.asarray(b["x"].values, dtype=float), "x")}
    if z is None:
        grid["z"] = _common_axis(np.asarray(a["z"].values, dtype=float),
                                 np.asarray(b["z"].values, dtype=float), "z")
    else:
        grid["z"] = np.unique(plan_rows(np.asarray(a["z"].values, dtype=float), z, d,
                                        "compare() argument a").z)

    def regrid(da: xr.DataArray, name: str, sigma: bool = False) -> xr.DataArray:
        if z is not None:
            da = _rows_at(fields[name], name, da, grid["z"], d, sigma)
        for dim in ("z", "x"):
            da = _onto(da, dim, grid[dim])
        return da.assign_coords(z=grid["z"], x=grid["x"])

    va, vb = regrid(a[var], "a"), regrid(b[var], "b")
    diff = va - vb
    both = diff.notnull()
    n = both.sum("x")
    mean_sq = (diff**2).where(both).mean("x")
    scale_sq = (0.5 * (va**2 + vb**2)).where(both).mean("x")
    l2 = np.sqrt(mean_sq)
    units = a[var].attrs.get("units", "m s-1")
    out = xr.Dataset(
        {
            "l2": l2.assign_attrs(units=units, long_name=f"rms difference of {var} per row"),
            "max": np.abs(diff).max("x").assign_attrs(
                units=units, long_name=f"largest |difference| of {var}"
            ),
            "relative": (l2 / np.sqrt(scale_sq)).where(scale_sq > 0, 0.0).where(n > 0)
            .assign_attrs(units="1", long_name="l2 / rms of the two fields"),
            "n": n.assign_attrs(units="1", long_name="cells compared"),
        }
    )
    tot_sq = (diff**2).where(both).mean(("z", "x"))
    tot_scale = (0.5 * (va**2 + vb**2)).where(both).mean(("z", "x"))
    out["l2_total"] = np.sqrt(tot_sq).assign_attrs(
        units=units, long_name="rms difference over all rows"
    )
    out["max_total"] = np.abs(diff).max(("z", "x")).assign_attrs(
        units=units, long_name="largest |difference|"
    )
    out["relative_total"] = (np.sqrt(tot_sq / tot_scale)).where(tot_scale > 0, 0.0).assign_attrs(
        units="1", long_name="l2_total / rms of the two fields")
    errors = [regrid(s, name, sigma=True)
              for name, s in (("a", _std_err(a, var)), ("b", _std_err(b, var))) if s is not None]
    if errors:
        var_sum = sum(e.fillna(0.0) ** 2 for e in errors)
        ok = both & (var_sum > 0)
        terms = (diff**2 / var_sum).where(ok)
        out["chi2"] = terms.sum("x").assign_attrs(
            units="1", long_name="sum (a - b)^2 / (sa^2 + sb^2)"
        )
        out["chi2_reduced"] = terms.mean("x").assign_attrs(units="1", long_name="chi2 per cell")
        out["chi2_total"] = terms.sum(("z", "x")).assign_attrs(
            units="1", long_name="chi2 over all rows"
        )
    out.attrs = {
        "granflow_result": "compare",
        "variable": var,
        "grid_z": "common coarser z grid, overlap only" if z is None else
        "the heights asked for, linear in z between each field's rows",
        "grid_x": "common coarser x grid, overlap only",
        "granflow_compare_geometry_a": _describe(ga, d),
        "granflow_compare_geometry_b": _describe(gb, d),
        "granflow_compare_same_geometry": int(same),
    }
    return out
