"""The checks :func:`granflow.core.schema.validate` runs, one function per topic.

Each appends plain-language problems to ``problems`` (nothing raises here);
the conventions they enforce are described in :mod:`granflow.core.schema`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

if TYPE_CHECKING:
    from granflow.core.scene import Scene

__all__ = ["check_layout", "check_positions", "check_spread", "check_v_sign"]


def check_layout(
    ds: xr.Dataset,
    coords: Mapping[str, Mapping[str, Any]],
    order: tuple[str, ...],
    required_dims: tuple[str, ...],
    table: Mapping[str, Mapping[str, Any]],
    required_vars: tuple[str, ...],
    problems: list[str],
) -> None:
    for dim in required_dims:
        if dim not in ds.dims:
            problems.append(f"dimension {dim!r} is missing (dims are {tuple(ds.dims)})")
    for present in ds.dims:
        if present not in order:
            problems.append(f"unexpected dimension {present!r}; allowed: {order}")
    for name in order:
        if name not in ds.coords:
            if name in ds.dims:
                problems.append(f"coordinate {name!r} is missing")
            continue
        coord = ds.variables[name]
        units = coord.attrs.get("units")
        want = coords[name]["units"]
        if units != want:
            problems.append(f"coordinate {name!r} must have units {want!r}, got {units!r}")
        values = np.asarray(coord.values)
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            problems.append(f"coordinate {name!r} has NaN or infinite values")
        elif values.ndim == 1 and values.size > 1 and np.any(np.diff(values) <= 0):
            if name == "particle":
                problems.append(f"coordinate {name!r} has duplicate or unsorted identifiers")
            else:
                problems.append(f"coordinate {name!r} must be strictly increasing")
    for name in required_vars:
        if name not in ds.data_vars:
            problems.append(f"variable {name!r} is missing")
    want_dims = tuple(d for d in order if d in ds.dims)
    variables = ds.variables
    for hashable in ds.data_vars:
        name = str(hashable)
        var = variables[name]
        dims = var.dims
        if name in table and dims != want_dims:
            problems.append(f"variable {name!r} has dims {dims}; expected {want_dims}")
        elif any(d not in order for d in dims):
            problems.append(f"variable {name!r} has dims {dims}; allowed dims: {order}")
        units = var.attrs.get("units")
        if units is None:
            problems.append(f"variable {name!r} has no 'units' attribute")
        elif name in table and units != table[name]["units"]:
            problems.append(
                f"variable {name!r} must have units {table[name]['units']!r}, got {units!r}"
            )


def check_spread(ds: xr.Dataset, problems: list[str]) -> None:
    """``v_std``/``u_std`` >= 0 or NaN (unknown); ``count`` whole numbers >= 0."""
    for name in ("v_std", "u_std"):
        if name not in ds.data_vars:
            continue
        std = np.asarray(ds.variables[name].values)
        if std.dtype.kind not in "fiu":
            problems.append(f"variable {name!r} must be numeric, got dtype {std.dtype}")
            continue
        std = std.astype(float)
        if np.isinf(std).any():
            problems.append(f"variable {name!r} has {int(np.isinf(std).sum())} infinite "
                            "value(s); use NaN where the spread is unknown")
        neg = std < 0  # NaN compares False
        if neg.any():
            problems.append(
                f"variable {name!r} (a standard deviation) is negative at {int(neg.sum())} "
                f"point(s), down to {float(std[neg].min())!r} m s-1; it must be >= 0 "
                "(or NaN where unknown)")
    if "count" not in ds.data_vars:
        return
    n = np.asarray(ds.variables["count"].values)
    if n.dtype.kind not in "fiu":
        problems.append(f"variable 'count' must hold whole numbers, got dtype {n.dtype}")
        return
    n = n.astype(float)
    if np.isnan(n).any():
        problems.append(f"variable 'count' has NaN at {int(np.isnan(n).sum())} point(s); "
                        "a count is a whole number >= 0 (0 for a cell without samples)")
    with np.errstate(invalid="ignore"):
        fractional = np.isinf(n) | (np.isfinite(n) & (n != np.round(n)))
    if fractional.any():
        shown = float(n[fractional].flat[0])
        problems.append(f"variable 'count' must hold whole numbers of samples; got {shown!r} "
                        f"at {int(fractional.sum())} point(s)")
    neg = n < 0
    if neg.any():
        problems.append(f"variable 'count' is negative at {int(neg.sum())} point(s), down to "
                        f"{float(n[neg].min())!r}; a count is >= 0")


#: Largest upward mean speed, as a share of the field's fastest ``|v|``, accepted in a
#: binned model field (one with ``v_std`` and ``count``) whatever its standard error.
STAGNANT_CREEP = 0.01


def check_v_sign(ds: xr.Dataset, problems: list[str], check_sign: bool = True) -> None:
    if "v" not in ds.data_vars:
        return
    v = np.asarray(ds.variables["v"].values, dtype=float)
    if np.any(np.isinf(v)):
        problems.append(
            f"variable 'v' (downward speed) has {int(np.isinf(v).sum())} infinite value(s); "
            "use NaN for cells without data"
        )
    if not check_sign or not np.any(v < 0):  # NaN compares False
        return
    finite = v[np.isfinite(v)]
    scale = float(np.max(np.abs(finite)))
    allowed = np.full(v.shape, 1e-9 * scale)
    if "v_std" in ds.data_vars and "count" in ds.data_vars:
        std = np.asarray(ds["v_std"].broadcast_like(ds["v"]).values, dtype=float)
        n = np.asarray(ds["count"].broadcast_like(ds["v"]).values, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            stderr = std / np.sqrt(np.maximum(n, 1.0))
        # stagnant cells of a particle model scatter both ways; allow 6
        # standard errors (chance 1e-9 per cell) and skip cells too sparse to
        # estimate their spread, or whose spread is unknown
        allowed = allowed + 6.0 * np.abs(stderr)
        allowed[~(n >= 4) | ~np.isfinite(stderr)] = np.inf
        # and an upward creep of up to STAGNANT_CREEP of the fastest speed: in a stagnant
        # flank a particle model's relaxation can push the same few grains up step after
        # step, so their steps are correlated and v_std / sqrt(count) understates the
        # error (a spot silo's flank, 6 steps of 2 grains: -0.2 % of the fastest |v| at
        # 9 standard errors); a flipped sign or a solver's undershoot is far larger
        allowed = np.maximum(allowed, STAGNANT_CREEP * scale)
    bad = np.isfinite(v) & (v < -allowed)
    if np.any(bad):
        worst = float(np.min(v[bad]))
        problems.append(
            f"variable 'v' (downward speed) is negative beyond round-off at {int(bad.sum())} "
            f"point(s), down to {worst!r} m s-1; v >= 0 is required of model output "
            "(a binned field may hold noise within 6 standard errors and an upward "
            f"creep within {STAGNANT_CREEP:.0%} of its fastest |v|)"
        )


def check_positions(ds: xr.Dataset, problems: list[str], scene: Scene | None) -> None:
    """Tracks: some finite positions, none outside the container by more than d/2."""
    if "x" not in ds.data_vars or "z" not in ds.data_vars:
        return
    x = np.asarray(ds.variables["x"].values, dtype=float)
    z = np.asarray(ds.variables["z"].values, dtype=float)
    if x.shape != z.shape:
        return  # reported as a dims problem
    seen = np.isfinite(x) & np.isfinite(z)
    if np.any(np.isinf(x) | np.isinf(z)):
        problems.append(
            "variables 'x'/'z' have infinite positions; use NaN where a particle is unseen"
        )
    if x.size and not seen.any():
        problems.append("variables 'x' and 'z' hold no finite position (every particle is unseen)")
        return
    if scene is None:
        return  # the scene attributes are missing or invalid: reported already
    tol = 0.5 * scene.grain_diameter
    g = scene.geometry
    xs, zs = x[seen], z[seen]
    left, right = g.walls(np.clip(zs, 0.0, g.height))
    outside = (xs < left - tol) | (xs > right + tol) | (zs < -tol) | (zs > g.height + tol)
    if outside.any():
        i = int(np.argmax(outside))
        problems.append(
            f"{int(outside.sum())} tracked position(s) lie outside the {g.kind} by more than "
            f"d/2 = {tol!r} m, e.g. (x, z) = ({float(xs[i])!r}, {float(zs[i])!r}) m"
        )
