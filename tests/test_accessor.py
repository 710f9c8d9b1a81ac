"""The ``ds.granflow`` accessor: thin wrappers that survive selection and pickling.

Each accessor method must give what the function it wraps gives (same
values), also on a dataset after ``isel``/``sel``; a dataset that carries the
accessor pickles and unpickles with its attributes (the accessor is cached
per object by xarray, not stored in the dataset).
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import xarray as xr

import granflow
from granflow import metrics

D = 3e-3  # the paper's grain diameter, m


@pytest.fixture(scope="module")
def field() -> xr.Dataset:
    scene = granflow.scenes.choi2005(heights=(9.1 * 3e-3, 19.1 * 3e-3, 29.1 * 3e-3))
    return granflow.solve(scene, model="kinematic", b=1.3 * D)


def test_accessor_methods_equal_the_functions(field: xr.Dataset) -> None:
    xr.testing.assert_identical(field.granflow.flux(), metrics.flux(field))
    xr.testing.assert_identical(field.granflow.variance(), metrics.variance(field))
    xr.testing.assert_identical(field.granflow.local_b(), metrics.local_b(field))
    assert field.granflow.kind == "field"
    assert field.granflow.scene() == granflow.Scene.from_attrs(field.attrs)


def test_accessor_after_isel_and_sel(field: xr.Dataset) -> None:
    z2 = float(field["z"][1])
    rows = field.isel(z=[0, 2])
    assert rows.granflow.kind == "field"
    xr.testing.assert_identical(rows.granflow.variance(), metrics.variance(field).isel(z=[0, 2]))
    one = field.sel(z=[z2])
    # the flux of the selected row is the flux of that row of the whole field
    np.testing.assert_array_equal(one.granflow.flux().values,
                                  metrics.flux(field).sel(z=[z2]).values)
    # a new object gets a new accessor bound to it, not the parent's
    assert rows.granflow._ds is rows
    assert field.granflow._ds is field


def test_fit_b_through_the_accessor_after_sel(field: xr.Dataset) -> None:
    z2 = float(field["z"][2])
    res = field.sel(z=[z2]).granflow.fit_b()
    # the field was made with b = 1.3 d; the fit recovers it to the solver's tolerance
    assert abs(float(res["b"].squeeze()) / D - 1.3) < 1e-2


def test_a_dataset_with_the_accessor_pickles(field: xr.Dataset) -> None:
    before = field.granflow.variance()
    back = pickle.loads(pickle.dumps(field))
    xr.testing.assert_identical(back, field)  # values, coordinates and attributes
    xr.testing.assert_identical(back.granflow.variance(), before)
    assert back.granflow._ds is back


def test_the_accessor_on_the_wrong_kind_says_what_it_needs(field: xr.Dataset) -> None:
    with pytest.raises(granflow.SchemaError, match="tracks dataset"):
        field.granflow.to_field()
    plain = xr.Dataset({"v": ("x", np.zeros(3))})
    assert plain.granflow.kind is None
    with pytest.raises(granflow.SchemaError, match="field dataset"):
        plain.granflow.variance()


def test_public_classes_name_the_package() -> None:
    scene = granflow.scenes.choi2005()
    assert repr(type(scene)) == "<class 'granflow.Scene'>"
    assert pickle.loads(pickle.dumps(scene)) == scene
    assert b"cgranflow\nScene" in pickle.dumps(scene, protocol=0)  # pickled by its public path
    backend = granflow.models()["kinematic"]
    text = repr(backend)
    assert "'kinematic'" in text and "velocity" in text and "b [m]" in text
