"""hypothesis strategies for valid granflow scenes and datasets.

Everything drawn here passes :func:`granflow.validate`; shapes, NaNs, the
optional ``run``/``time`` dimensions, extra variables and attributes of
every netCDF-awkward type (bool, None, dict, list, tuple, numpy scalars and
arrays) are random. Built on :func:`granflow.field_dataset`,
:func:`granflow.tracks_dataset`, :class:`granflow.Silo`,
:class:`granflow.Hopper` and :class:`granflow.Scene`.

Examples
--------
>>> from hypothesis import given
>>> from granflow.testing import strategies as gst
>>> @given(gst.field_datasets())
... def test_valid(ds):
...     assert ds.attrs["granflow_kind"] == "field"
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import xarray as xr
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from granflow.core.geometry import Geometry, Hopper, Silo
from granflow.core.scene import OBSERVABLES, Scene
from granflow.core.schema import field_dataset, tracks_dataset

__all__ = [
    "attribute_values",
    "coordinates",
    "field_datasets",
    "geometries",
    "provenance_attrs",
    "scenes",
    "tracks_datasets",
]

_NAN = st.just(float("nan"))
_TEXT = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12)
_KEY = st.text(st.characters(codec="ascii", categories=("Ll", "Lu", "Nd")), min_size=1, max_size=8)


def _pos(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def geometries(draw: st.DrawFn) -> Geometry:
    """A :class:`~granflow.Silo` or :class:`~granflow.Hopper` with random sizes (m)."""
    width = draw(_pos(0.01, 1.0))
    orifice = width * draw(_pos(0.05, 1.0))
    height = draw(_pos(0.05, 2.0))
    depth = draw(st.none() | _pos(1e-3, 0.1))
    if draw(st.booleans()):
        limit = 0.5 * (width - orifice)
        center = draw(st.just(0.0) | _pos(-limit, limit)) if limit > 0 else 0.0
        return Silo(width, orifice, height, depth=depth, orifice_center=center)
    angle = draw(st.just(90.0) | _pos(1.0, 90.0))
    return Hopper(width, orifice, angle, height, depth=depth)


@st.composite
def scenes(draw: st.DrawFn, geometry: st.SearchStrategy[Geometry] | None = None) -> Scene:
    """A valid :class:`~granflow.Scene`: random grain, flow rate, heights, window, observables."""
    geom = draw(geometry if geometry is not None else geometries())
    d = geom.orifice * draw(_pos(0.01, 1.0))
    H = geom.height
    window = None
    z_lo, z_hi = 0.0, H
    if draw(st.booleans()):
        half = 0.5 * geom.width
        xs = sorted(draw(st.lists(_pos(-half, half), min_size=2, max_size=2, unique=True)))
        zs = sorted(draw(st.lists(_pos(0.0, H), min_size=2, max_size=2, unique=True)))
        window = (xs[0], xs[1], zs[0], zs[1])
        z_lo, z_hi = zs  # heights inside the window (outside it a scene warns)
    heights = draw(
        st.none()
        | st.lists(_pos(z_lo, z_hi), min_size=1, max_size=4, unique=True)
        .map(lambda h: tuple(sorted(h)))
    )
    observables = draw(st.lists(st.sampled_from(OBSERVABLES), min_size=1, max_size=4, unique=True))
    return Scene(
        geom,
        d,
        draw(_pos(1e-6, 1.0).filter(lambda q: q > 0)),
        heights=heights,
        window=window,
        observables=tuple(observables),
        tol=draw(_pos(1e-6, 0.5).filter(lambda t: t > 0)),
    )


def coordinates(n: int, lo: float = -1.0, hi: float = 1.0) -> st.SearchStrategy[np.ndarray]:
    """``n`` strictly increasing finite floats in ``[lo, hi]``."""
    return st.lists(_pos(lo, hi), min_size=n, max_size=n, unique=True).map(
        lambda v: np.asarray(sorted(v), dtype=float)
    )


def attribute_values() -> st.SearchStrategy[Any]:
    """Attribute values of every type granflow archives must reproduce exactly."""
    scalars = st.one_of(
        _TEXT,
        st.integers(-(2**63), 2**63 - 1),
        st.floats(allow_infinity=True, allow_nan=True),
        st.booleans(),
        st.none(),
        st.sampled_from([np.float32(1.5), np.int32(-7), np.int64(3), np.float64(np.nan),
                         np.uint8(2), np.bool_(True)]),
    )
    arrays = hnp.arrays(
        st.sampled_from([np.float64, np.float32, np.int32, np.int64, np.bool_]),
        hnp.array_shapes(min_dims=1, max_dims=2, min_side=0, max_side=3),
    )
    nested = st.one_of(
        st.lists(_TEXT, max_size=3),
        st.lists(_TEXT, max_size=3).map(tuple),
        st.dictionaries(_KEY, st.integers(-5, 5) | _TEXT | st.booleans() | st.none(), max_size=3),
    )
    return st.one_of(scalars, arrays, nested)


@st.composite
def provenance_attrs(draw: st.DrawFn) -> dict[str, Any]:
    """Simulation provenance attributes plus a few extra ones of awkward types."""
    attrs: dict[str, Any] = {}
    if draw(st.booleans()):
        params = draw(st.dictionaries(_KEY, st.integers(-9, 9) | _pos(-1, 1) | st.booleans(),
                                      max_size=3))
        attrs.update(
            granflow_model=draw(st.sampled_from(["kinematic", "nonlinear", "void", "spot"])),
            granflow_params=json.dumps(params),
            granflow_method=draw(st.sampled_from(["exact", "default", "fft"])),
            granflow_error_estimate=draw(_pos(0.0, 1.0)),
            granflow_wall_time_s=draw(_pos(0.0, 100.0)),
            history=draw(_TEXT),
        )
        if draw(st.booleans()):
            attrs["granflow_seed"] = draw(st.integers(0, 2**63 - 1))
    extra = draw(st.dictionaries(_KEY.map(lambda k: f"user_{k}"), attribute_values(), max_size=3))
    attrs.update(extra)
    return attrs


@st.composite
def field_datasets(
    draw: st.DrawFn, scene: st.SearchStrategy[Scene] | None = None, max_side: int = 4
) -> xr.Dataset:
    """A valid field dataset with random shape, NaNs, ``run``/``time`` and extra variables."""
    sc = draw(scene if scene is not None else scenes())
    nz, nx = draw(st.integers(1, max_side)), draw(st.integers(1, max_side))
    dims: list[int] = []
    run = time = None
    if draw(st.booleans()):
        run = np.asarray(sorted(draw(st.lists(st.integers(0, 99), min_size=1, max_size=3,
                                              unique=True))))
        dims.append(run.size)
    if draw(st.booleans()):
        time = draw(coordinates(draw(st.integers(1, 3)), 0.0, 100.0))
        dims.append(time.size)
    shape = (*dims, nz, nx)

    def field(lo: float, hi: float, dtype: Any = np.float64) -> st.SearchStrategy[np.ndarray]:
        return hnp.arrays(dtype, shape, elements=_pos(lo, hi) | _NAN)

    extra: dict[str, Any] = {}
    if draw(st.booleans()):
        extra["psi"] = draw(field(-1.0, 1.0))
    if draw(st.booleans()):
        extra["v_std"] = draw(field(0.0, 1.0))
    if draw(st.booleans()):
        dtype = draw(st.sampled_from([np.int32, np.int64]))
        # at least one sample per cell: count 0 with a finite v warns (a value without samples)
        extra["count"] = draw(hnp.arrays(dtype, shape, elements=st.integers(1, 1000)))
    if draw(st.booleans()):
        values = draw(hnp.arrays(np.float32, (nz, nx), elements=st.floats(0, 1, width=32) | _NAN))
        extra["porosity"] = xr.DataArray(values, dims=("z", "x"), attrs={"units": "1"})
    ds = field_dataset(
        draw(coordinates(nx)),
        draw(coordinates(nz, 0.0, 2.0)),
        draw(field(0.0, 10.0)),
        draw(st.none() | field(-10.0, 10.0)),
        run=run,
        time=time,
        scene=sc,
        **extra,
    )
    ds.attrs.update(draw(provenance_attrs()))
    if draw(st.booleans()):
        ds["v"].attrs.update(draw(st.dictionaries(_KEY.map(lambda k: f"user_{k}"),
                                                  attribute_values(), max_size=2)))
    return ds


@st.composite
def tracks_datasets(
    draw: st.DrawFn, scene: st.SearchStrategy[Scene] | None = None, max_side: int = 4
) -> xr.Dataset:
    """A valid tracks dataset: random particles, frames, NaN gaps, optional ``run``."""
    sc = draw(scene if scene is not None else scenes())
    n_p, n_t = draw(st.integers(1, max_side)), draw(st.integers(1, max_side + 2))
    run = None
    shape: tuple[int, ...] = (n_p, n_t)
    if draw(st.booleans()):
        run = np.asarray(sorted(draw(st.lists(st.integers(0, 99), min_size=1, max_size=3,
                                              unique=True))))
        shape = (run.size, n_p, n_t)
    particle = draw(
        st.none()
        | st.lists(st.integers(0, 10**6), min_size=n_p, max_size=n_p, unique=True).map(
            lambda p: np.asarray(sorted(p), dtype=np.int64)
        )
    )
    # positions inside the container: a height, then a fraction of the width there
    z = draw(hnp.arrays(np.float64, shape, elements=_pos(0.0, sc.geometry.height) | _NAN))
    frac = draw(hnp.arrays(np.float64, shape, elements=_pos(0.0, 1.0)))
    left, right = sc.geometry.walls(np.nan_to_num(z))
    x = np.where(np.isnan(z), np.nan, left + frac * (right - left))
    if not np.isfinite(x).any():  # at least one particle seen
        x.flat[0], z.flat[0] = 0.0, 0.0
    ds = tracks_dataset(
        x, z, draw(coordinates(n_t, 0.0, 100.0)), particle=particle, run=run, scene=sc
    )
    ds.attrs.update(draw(provenance_attrs()))
    return ds
