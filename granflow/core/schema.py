"""The granflow data model: field and tracks datasets, and :func:`validate`.

Two kinds of dataset, told apart by the global attribute ``granflow_kind``:

``field``
    Eulerian mean flow on a grid: dims ``(run, time, z, x)``, the leading two
    optional; variables ``v`` (downward speed) and ``u`` (horizontal
    velocity), optionally ``psi``, ``v_std``, ``u_std``, ``count``, ``b_local``.
``tracks``
    Lagrangian particle positions: dims ``(run, particle, time)``, ``run``
    optional; variables ``x`` and ``z`` (m), NaN where a particle is not seen;
    a CF discrete-sampling-geometry ``featureType = "trajectory"``.

Both carry SI units in CF ``units`` attributes, ``Conventions = "CF-1.10"``,
the scene as flat ``scene_*`` global attributes (:meth:`granflow.Scene.to_attrs`)
and ``granflow_schema_version``. The tables below are the single source of
truth; :func:`validate` walks them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import xarray as xr

from granflow._version import __version__
from granflow.core.scene import SCENE_ATTRS, Scene
from granflow.exceptions import SchemaError

__all__ = [
    "COORDS",
    "FIELD_DIMS",
    "FIELD_VARIABLES",
    "KINDS",
    "SCHEMA_VERSION",
    "TRACKS_DIMS",
    "TRACKS_VARIABLES",
    "field_dataset",
    "tracks_dataset",
    "validate",
]

#: Version of the data model written into every dataset.
SCHEMA_VERSION = 1
#: Dataset kinds (the ``granflow_kind`` attribute).
KINDS = ("field", "tracks")
#: Canonical dimension order of a field dataset (leading ones optional).
FIELD_DIMS = ("run", "time", "z", "x")
#: Canonical dimension order of a tracks dataset (``run`` optional).
TRACKS_DIMS = ("run", "particle", "time")

#: Coordinate conventions.
COORDS: dict[str, dict[str, Any]] = {
    "x": {"units": "m", "long_name": "horizontal position from the container centre line",
          "axis": "X"},
    "z": {"units": "m", "long_name": "height above the orifice plane", "positive": "up",
          "axis": "Z"},
    "time": {"units": "s", "standard_name": "time", "long_name": "time", "axis": "T"},
    "run": {"units": "1", "long_name": "independent run (realisation) number"},
    "particle": {"units": "1", "long_name": "particle identifier", "cf_role": "trajectory_id"},
}

#: Field variables: units and meaning (all on the field's dims).
FIELD_VARIABLES: dict[str, dict[str, Any]] = {
    "v": {"units": "m s-1", "long_name": "downward speed (positive downward)"},
    "u": {"units": "m s-1", "long_name": "horizontal velocity (positive to the right)"},
    "psi": {"units": "m2 s-1", "long_name": "stream function (v = dpsi/dx, u = dpsi/dz)"},
    "v_std": {"units": "m s-1", "long_name": "standard deviation of the downward speed"},
    "u_std": {"units": "m s-1", "long_name": "standard deviation of the horizontal velocity"},
    "count": {"units": "1", "long_name": "number of samples in the cell"},
    "b_local": {"units": "m", "long_name": "local diffusion length u / (dv/dx)"},
}
_FIELD_REQUIRED = ("v",)

#: Tracks variables (dims ``(run, particle, time)``).
TRACKS_VARIABLES: dict[str, dict[str, Any]] = {
    "x": {"units": "m", "long_name": "particle horizontal position"},
    "z": {"units": "m", "long_name": "particle height above the orifice plane",
          "positive": "up"},
}
_TRACKS_REQUIRED = ("x", "z")

_REQUIRED_SCENE = ("kind", "width", "orifice", "height", "grain_diameter", "flow_rate")


def _scene_of(scene: Scene | Mapping[str, Any]) -> Scene:
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Mapping):
        try:
            return Scene.from_attrs(scene)
        except ValueError as exc:
            raise SchemaError(str(exc)) from None
    msg = (
        "scene must be a granflow.Scene (or its attributes), "
        f"got {scene!r} of type {type(scene).__name__}"
    )
    raise SchemaError(msg)


def _base_attrs(kind: str, scene: Scene) -> dict[str, Any]:
    scene_attrs = scene.to_attrs()
    attrs: dict[str, Any] = {
        "Conventions": "CF-1.10",
        "title": f"granflow {kind} dataset",
        "granflow_kind": kind,
        "granflow_schema_version": SCHEMA_VERSION,
        "granflow_version": __version__,
    }
    attrs.update(scene_attrs)
    return attrs


def _coord(name: str, values: npt.ArrayLike, *, integer: bool = False) -> xr.Variable:
    arr = np.asarray(values)
    if arr.ndim != 1:
        msg = f"coordinate {name!r} must be 1-D, got shape {arr.shape}"
        raise SchemaError(msg)
    if integer:
        if not np.issubdtype(arr.dtype, np.integer):
            msg = f"coordinate {name!r} must hold integers, got dtype {arr.dtype}"
            raise SchemaError(msg)
        arr = arr.astype(np.int64)
    else:
        try:
            arr = arr.astype(np.float64)
        except (TypeError, ValueError):
            msg = f"coordinate {name!r} must hold numbers, got {values!r}"
            raise SchemaError(msg) from None
    return xr.Variable((name,), arr, attrs=dict(COORDS[name]))


def field_dataset(
    x: npt.ArrayLike,
    z: npt.ArrayLike,
    v: npt.ArrayLike,
    u: npt.ArrayLike | None = None,
    *,
    run: npt.ArrayLike | None = None,
    time: npt.ArrayLike | None = None,
    scene: Scene | Mapping[str, Any],
    **extra: Any,
) -> xr.Dataset:
    """Build a validated field dataset.

    Parameters
    ----------
    x, z : array_like
        Cell-centre coordinates (m), strictly increasing.
    v : array_like
        Downward speed (m s-1), shape ``(run?, time?, z, x)``.
    u : array_like, optional
        Horizontal velocity (m s-1), same shape as ``v``.
    run : array_like of int, optional
        Run labels; adds the leading ``run`` dimension.
    time : array_like, optional
        Window mid-times (s) of an unsteady record; adds a ``time`` dimension.
    scene : Scene or mapping
        The scene the field belongs to (stored as ``scene_*`` attributes).
    **extra : array_like, xarray.DataArray or xarray.Variable
        Further variables: ``psi``, ``v_std``, ``u_std``, ``count``,
        ``b_local`` (arrays of ``v``'s shape), or any DataArray (or Variable)
        on the field's dims that carries a ``units`` attribute.

    Returns
    -------
    xarray.Dataset
        ``granflow_kind = "field"``.

    Raises
    ------
    SchemaError
        Naming the variable whose shape, dims or units are wrong.
    """
    coords: dict[str, xr.Variable] = {}
    dims: list[str] = []
    if run is not None:
        coords["run"] = _coord("run", run, integer=True)
        dims.append("run")
    if time is not None:
        coords["time"] = _coord("time", time)
        dims.append("time")
    coords["z"] = _coord("z", z)
    coords["x"] = _coord("x", x)
    dims += ["z", "x"]
    shape = tuple(coords[d].size for d in dims)
    data_vars: dict[str, xr.Variable] = {}
    arrays = {"v": v, **({"u": u} if u is not None else {}), **extra}
    for name, value in arrays.items():
        data_vars[name] = _variable(name, value, dims, shape, FIELD_VARIABLES)
    sc = _scene_of(scene)
    ds = xr.Dataset(data_vars, coords=coords, attrs=_base_attrs("field", sc))
    return _validate(ds, check_sign=True, scene=sc)


def tracks_dataset(
    x: npt.ArrayLike,
    z: npt.ArrayLike,
    time: npt.ArrayLike,
    *,
    particle: npt.ArrayLike | None = None,
    run: npt.ArrayLike | None = None,
    scene: Scene | Mapping[str, Any],
) -> xr.Dataset:
    """Build a validated tracks dataset.

    Parameters
    ----------
    x, z : array_like
        Particle positions (m), shape ``(run?, particle, time)``; NaN where a
        particle is not seen. ``z`` is the height above the orifice.
    time : array_like
        Frame times (s), strictly increasing.
    particle : array_like of int, optional
        Particle identifiers (default ``0 .. n-1``).
    run : array_like of int, optional
        Run labels; adds the leading ``run`` dimension.
    scene : Scene or mapping
        The scene the tracks belong to.

    Returns
    -------
    xarray.Dataset
        ``granflow_kind = "tracks"``, ``featureType = "trajectory"``.
    """
    x_arr = _float_array("x", x)
    z = _float_array("z", z)
    n_particle = x_arr.shape[-2] if x_arr.ndim >= 2 else -1
    coords: dict[str, xr.Variable] = {}
    dims: list[str] = []
    if run is not None:
        coords["run"] = _coord("run", run, integer=True)
        dims.append("run")
    if particle is None:
        particle = np.arange(max(n_particle, 0))
    coords["particle"] = _coord("particle", particle, integer=True)
    coords["time"] = _coord("time", time)
    dims += ["particle", "time"]
    shape = tuple(coords[d].size for d in dims)
    data_vars = {
        "x": _variable("x", x_arr, dims, shape, TRACKS_VARIABLES),
        "z": _variable("z", z, dims, shape, TRACKS_VARIABLES),
    }
    sc = _scene_of(scene)
    attrs = _base_attrs("tracks", sc)
    attrs["featureType"] = "trajectory"
    ds = xr.Dataset(data_vars, coords=coords, attrs=attrs)
    return _validate(ds, check_sign=True, scene=sc)


def _float_array(name: str, value: Any) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        msg = f"variable {name!r} must hold numbers (positions in m), got {value!r}"
        raise SchemaError(msg) from None


def _variable(
    name: str,
    value: Any,
    dims: list[str],
    shape: tuple[int, ...],
    table: Mapping[str, Mapping[str, Any]],
) -> xr.Variable:
    if isinstance(value, (xr.DataArray, xr.Variable)):
        if "units" not in value.attrs and name not in table:
            msg = f"variable {name!r} has no 'units' attribute; give it CF units (e.g. 'm s-1')"
            raise SchemaError(msg)
        sizes = dict(zip(dims, shape, strict=True))
        for dim, size in value.sizes.items():
            if dim not in sizes:
                msg = f"variable {name!r} has dimension {dim!r}; allowed: {tuple(dims)}"
                raise SchemaError(msg)
            if size != sizes[dim]:
                msg = (
                    f"variable {name!r} has {size} values along {dim!r}; "
                    f"the dataset has {sizes[dim]}"
                )
                raise SchemaError(msg)
        attrs = {**table.get(name, {}), **value.attrs}
        return xr.Variable(value.dims, value.values, attrs=attrs)
    if name not in table:
        msg = (
            f"unknown variable {name!r}: pass it as an xarray.DataArray with a 'units' "
            f"attribute, or use one of {sorted(table)}"
        )
        raise SchemaError(msg)
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        msg = f"variable {name!r} must be numeric, got dtype {arr.dtype}"
        raise SchemaError(msg)
    if arr.shape != shape:
        msg = f"variable {name!r} must have shape {shape} for dims {tuple(dims)}, got {arr.shape}"
        raise SchemaError(msg)
    if name != "count":
        arr = arr.astype(np.float64)
    return xr.Variable(tuple(dims), arr, attrs=dict(table[name]))


def validate(ds: xr.Dataset, *, check_sign: bool = True) -> xr.Dataset:
    """Check that ``ds`` follows the granflow data model and return it.

    Every problem is collected before raising, so one call reports them all.

    Raises
    ------
    SchemaError
        Listing each problem: missing variable, wrong dims, missing or wrong
        units, non-monotonic or NaN coordinates, negative ``v`` beyond
        round-off (or beyond 6 standard errors when ``v_std`` and ``count``
        are present; cells with fewer than 4 samples are not checked; off
        with ``check_sign=False``, which the metrics use: a measured field
        without uncertainties may scatter below zero in stagnant cells),
        missing scene attributes, unknown schema version.
    """
    return _validate(ds, check_sign=check_sign, scene=None)


def _validate(ds: xr.Dataset, *, check_sign: bool, scene: Scene | None) -> xr.Dataset:
    """:func:`validate`; ``scene``: the already validated scene the attributes came from."""
    if not isinstance(ds, xr.Dataset):
        msg = f"expected an xarray.Dataset, got {type(ds).__name__}"
        raise SchemaError(msg)
    problems: list[str] = []
    attrs = ds.attrs
    kind = attrs.get("granflow_kind")
    version = attrs.get("granflow_schema_version")
    if kind not in KINDS:
        problems.append(
            f"attribute 'granflow_kind' must be one of {KINDS}, got {kind!r} "
            "(build datasets with granflow.field_dataset or granflow.tracks_dataset)"
        )
    if version is None:
        problems.append("attribute 'granflow_schema_version' is missing")
    else:
        try:
            v_int = int(np.asarray(version).item())
        except (TypeError, ValueError):
            v_int = None
        if v_int is None:
            problems.append(
                f"attribute 'granflow_schema_version' must be an integer, got {version!r}"
            )
        elif v_int > SCHEMA_VERSION:
            problems.append(
                f"attribute 'granflow_schema_version' is {v_int}, newer than this granflow "
                f"({__version__}) understands ({SCHEMA_VERSION}); upgrade granflow"
            )
        elif v_int != SCHEMA_VERSION:
            problems.append(
                f"attribute 'granflow_schema_version' is {v_int}; supported: {SCHEMA_VERSION}"
            )
    conventions = str(attrs.get("Conventions", ""))
    if "CF-" not in conventions:
        problems.append(
            f"attribute 'Conventions' must name CF (e.g. 'CF-1.10'), got {conventions!r}"
        )
    missing_scene = [SCENE_ATTRS[k] for k in _REQUIRED_SCENE if SCENE_ATTRS[k] not in attrs]
    if missing_scene:
        problems.append(
            f"missing scene attribute(s) {', '.join(missing_scene)} "
            "(pass scene= to the constructor or ds.attrs.update(scene.to_attrs()))"
        )
    elif scene is None:
        try:
            scene = Scene.from_attrs(attrs)
        except ValueError as exc:
            problems.append(f"scene attributes are invalid: {exc}")
    if kind == "field":
        _check_layout(ds, FIELD_DIMS, ("z", "x"), FIELD_VARIABLES, _FIELD_REQUIRED, problems)
        _check_v_sign(ds, problems, check_sign)
    elif kind == "tracks":
        _check_layout(
            ds, TRACKS_DIMS, ("particle", "time"), TRACKS_VARIABLES, _TRACKS_REQUIRED, problems
        )
        _check_positions(ds, problems, scene)
        if attrs.get("featureType") != "trajectory":
            problems.append(
                "attribute 'featureType' must be 'trajectory' for tracks, "
                f"got {attrs.get('featureType')!r}"
            )
    if problems:
        lines = "\n  - ".join(problems)
        msg = (
            f"dataset does not follow the granflow data model ({len(problems)} problem(s)):"
            f"\n  - {lines}"
        )
        raise SchemaError(msg)
    return ds


def _check_layout(
    ds: xr.Dataset,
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
        want = COORDS[name]["units"]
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


def _check_v_sign(ds: xr.Dataset, problems: list[str], check_sign: bool = True) -> None:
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
            stderr = np.where(n > 0, std / np.sqrt(np.maximum(n, 1.0)), 0.0)
        # measured fields: zero-mean stagnant cells scatter both ways; allow 6
        # standard errors (chance 1e-9 per cell) and skip cells too sparse to
        # estimate their spread
        allowed = allowed + 6.0 * np.nan_to_num(stderr)
        allowed[n < 4] = np.inf
    bad = np.isfinite(v) & (v < -allowed)
    if np.any(bad):
        worst = float(np.min(v[bad]))
        problems.append(
            f"variable 'v' (downward speed) is negative beyond round-off at {int(bad.sum())} "
            f"point(s), down to {worst!r} m s-1; v >= 0 is required"
        )


def _check_positions(ds: xr.Dataset, problems: list[str], scene: Scene | None) -> None:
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
