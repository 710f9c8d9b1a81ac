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

Measured data and model output
    A dataset is *model output* when it carries a ``granflow_model``
    attribute (:func:`granflow.solve` adds it; fields and tracks derived from
    a model's result keep it); anything else is *data* (``is_model_output``).
    Data are held as measured: a measured field may have negative mean ``v``
    (noise in stagnant cells, backflow, a bouncing free surface), with or
    without ``v_std``/``count``. ``v >= 0`` is an invariant of model output
    only: :func:`validate` checks it there (beyond round-off, or beyond 6
    standard errors where ``v_std`` and ``count`` are present), and
    :func:`granflow.solve` checks every backend's result
    (``validate(result, check_sign=True)``), as does the conformance suite.
Spread and counts
    ``v_std``/``u_std`` (per-sample standard deviation, m s-1) are >= 0 or
    NaN; NaN means "spread unknown" (e.g. a cell with fewer than two samples).
    Zero is valid (identical samples, e.g. a stagnant cell of a lattice
    model) and is stored as given: a fit weighting by ``1 / v_std**2`` must
    not give such a cell infinite weight. ``count`` (samples per cell) holds
    whole numbers >= 0, never NaN; ``0`` marks a cell without samples, whose
    ``v`` should be NaN (:func:`field_dataset` warns otherwise). Negative or
    infinite spreads and negative, fractional or NaN counts are a
    :class:`~granflow.exceptions.SchemaError` naming the variable.
Dtypes
    Coordinates and the variables of the tables are stored as float64:
    integer and float32 inputs are promoted (exactly: every float32 and
    every integer below 2**53 is a float64). ``count`` and the integer
    coordinates ``run``/``particle`` keep an integer dtype: ``count`` as
    given, ``run``/``particle`` as int64. Extra variables (DataArrays with
    their own units) are stored as given.
Units
    ``field_dataset(..., units=...)`` converts inputs in other units (mm,
    grain diameters, tau, frames, pixels) to SI first and records the
    original units; see :func:`granflow.to_si`.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import xarray as xr

from granflow._version import __version__
from granflow.core._schema_checks import check_layout, check_positions, check_spread, check_v_sign
from granflow.core.scene import SCENE_ATTRS, Scene
from granflow.core.units import apply_units, record_units
from granflow.exceptions import GranflowWarning, SchemaError

__all__ = [
    "COORDS",
    "FIELD_DIMS",
    "FIELD_VARIABLES",
    "KINDS",
    "SCHEMA_VERSION",
    "TRACKS_DIMS",
    "TRACKS_VARIABLES",
    "field_dataset",
    "is_model_output",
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
    units: Mapping[str, Any] | None = None,
    **extra: Any,
) -> xr.Dataset:
    """Build a validated field dataset.

    Parameters
    ----------
    x, z : array_like
        Cell-centre coordinates (m), strictly increasing.
    v : array_like
        Downward speed (m s-1), shape ``(run?, time?, z, x)``. Measured
        values may be negative (see the module docstring); NaN marks a cell
        without data.
    u : array_like, optional
        Horizontal velocity (m s-1), same shape as ``v``.
    run : array_like of int, optional
        Run labels; adds the leading ``run`` dimension.
    time : array_like, optional
        Window mid-times (s) of an unsteady record; adds a ``time`` dimension.
    scene : Scene or mapping
        The scene the field belongs to (stored as ``scene_*`` attributes).
    units : mapping, optional
        Units the inputs are given in, converted to SI before validation:
        per variable (``{"x": "mm", "v": "mm s-1"}``) or per kind
        (``{"length": "d", "velocity": "d tau-1", "time": "tau"}``), with
        calibration keys ``frame_rate``, ``pixel_size``, ``grain_diameter``
        (default the scene's) and ``g``; see :func:`granflow.to_si`.
        Converted variables record ``granflow_original_units``.
    **extra : array_like, xarray.DataArray or xarray.Variable
        Further variables: ``psi``, ``v_std``, ``u_std``, ``count``,
        ``b_local`` (arrays of ``v``'s shape), or any DataArray (or Variable)
        on the field's dims that carries a ``units`` attribute.

    Returns
    -------
    xarray.Dataset
        ``granflow_kind = "field"``; float64 coordinates and table variables
        (integer and float32 inputs promoted), ``count`` in the integer dtype
        given.

    Raises
    ------
    SchemaError
        Naming the variable whose shape, dims, units or values (negative
        ``v_std``, negative or fractional ``count``) are wrong.

    Warns
    -----
    GranflowWarning
        Where ``count`` is 0 but ``v`` is finite (a value without samples).

    Examples
    --------
    >>> import numpy as np
    >>> import granflow
    >>> scene = granflow.scenes.choi2005("silo")
    >>> x = np.linspace(-0.1, 0.1, 5)
    >>> ds = field_dataset(x, [0.03], np.full((1, 5), 0.02), scene=scene)
    >>> ds["v"].dims, ds["v"].attrs["units"], ds.attrs["granflow_kind"]
    (('z', 'x'), 'm s-1', 'field')
    """
    sc = _scene_of(scene)
    arrays: dict[str, Any] = {"x": x, "z": z, "time": time, "v": v, "u": u, **extra}
    si = {**{k: c["units"] for k, c in COORDS.items()},
          **{k: t["units"] for k, t in FIELD_VARIABLES.items() if t["units"] != "1"}}
    arrays, original, cal = apply_units(arrays, si, units, grain_diameter=sc.grain_diameter)
    coords: dict[str, xr.Variable] = {}
    dims: list[str] = []
    if run is not None:
        coords["run"] = _coord("run", run, integer=True)
        dims.append("run")
    if time is not None:
        coords["time"] = _coord("time", arrays["time"])
        dims.append("time")
    coords["z"] = _coord("z", arrays["z"])
    coords["x"] = _coord("x", arrays["x"])
    dims += ["z", "x"]
    shape = tuple(coords[d].size for d in dims)
    data_vars: dict[str, xr.Variable] = {}
    for name, value in arrays.items():
        if name in ("x", "z", "time") or (name == "u" and value is None):
            continue
        data_vars[name] = _variable(name, value, dims, shape, FIELD_VARIABLES)
    ds = xr.Dataset(data_vars, coords=coords, attrs=_base_attrs("field", sc))
    record_units(ds, original, cal)
    out = _validate(ds, check_sign=None, scene=sc)
    if "count" in ds.data_vars:
        n = np.asarray(ds["count"].broadcast_like(ds["v"]).values)
        empty = (n == 0) & np.isfinite(np.asarray(ds["v"].values, dtype=float))
        if empty.any():
            msg = (f"variable 'count' is 0 at {int(empty.sum())} cell(s) where 'v' is finite "
                   "(a value without samples); set v to NaN there or give the real count")
            warnings.warn(msg, GranflowWarning, stacklevel=2)
    return out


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
    return _validate(ds, check_sign=None, scene=sc)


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
        data = np.asarray(value.values)
        if name in table and name != "count" and data.dtype.kind in "fiu":
            data = data.astype(np.float64)
        return xr.Variable(value.dims, data, attrs=attrs)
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


def is_model_output(ds: xr.Dataset) -> bool:
    """Whether ``ds`` is model output (it has a ``granflow_model`` attribute).

    :func:`granflow.solve` sets ``granflow_model``; datasets derived from a
    model's result keep it. The value ``"tracks"``, which
    ``granflow.tracks.to_field`` writes for tracks that did not come from a
    model, marks data, not a model.
    """
    model = ds.attrs.get("granflow_model")
    return model is not None and model != "tracks"


def validate(ds: xr.Dataset, *, check_sign: bool | None = None) -> xr.Dataset:
    """Check that ``ds`` follows the granflow data model and return it.

    Every problem is collected before raising, so one call reports them all.

    Parameters
    ----------
    ds : xarray.Dataset
        A field or tracks dataset.
    check_sign : bool, optional
        Whether a field's ``v`` must be >= 0: ``None`` (default) checks model
        output only (``is_model_output``), so measured fields may hold
        negative ``v``; ``True`` checks any field (:func:`granflow.solve`
        checks every backend's result so); ``False`` never checks. The check
        allows round-off (``1e-9 max|v|``), and where ``v_std`` and ``count``
        are present 6 standard errors ``v_std / sqrt(count)`` (chance about
        1e-9 per cell for Gaussian noise); cells with fewer than 4 samples or
        an unknown (NaN) spread are not checked.

    Raises
    ------
    SchemaError
        Listing each problem: missing variable, wrong dims, missing or wrong
        units, non-monotonic or NaN coordinates, infinite ``v``, negative
        ``v`` where checked, negative or infinite ``v_std``/``u_std``,
        negative, fractional or NaN ``count``, missing scene attributes,
        unknown schema version.

    Examples
    --------
    >>> import numpy as np
    >>> import granflow
    >>> scene = granflow.scenes.choi2005("silo")
    >>> ds = granflow.field_dataset(np.linspace(-0.1, 0.1, 5), [0.03], np.full((1, 5), 0.02),
    ...                             scene=scene)
    >>> validate(ds) is ds
    True
    >>> try:
    ...     validate(ds.drop_vars("v"))
    ... except granflow.SchemaError as err:
    ...     print(type(err).__name__, "'v'" in str(err))
    SchemaError True
    """
    return _validate(ds, check_sign=check_sign, scene=None)


def _validate(ds: xr.Dataset, *, check_sign: bool | None, scene: Scene | None) -> xr.Dataset:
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
        check_layout(ds, COORDS, FIELD_DIMS, ("z", "x"), FIELD_VARIABLES, _FIELD_REQUIRED,
                     problems)
        check_spread(ds, problems)
        check_v_sign(ds, problems, is_model_output(ds) if check_sign is None else check_sign)
    elif kind == "tracks":
        check_layout(ds, COORDS, TRACKS_DIMS, ("particle", "time"), TRACKS_VARIABLES,
                     _TRACKS_REQUIRED, problems)
        check_positions(ds, problems, scene)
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
