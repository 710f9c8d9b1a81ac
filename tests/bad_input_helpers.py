"""Shared pieces of the bad-input catalogue (``tests/*/test_bad_input_*.py``).

Each case must raise a granflow error (a :class:`granflow.GranflowError`, and a
``ValueError`` where a value is at fault) whose message names the cause: no
bare numpy / numba / netCDF / KeyError / TypeError traceback, no hang, no NaN
result, no partial file. Inputs are tiny, and every test of the catalogue runs
under the ``watchdog`` fixture of ``tests/conftest.py``.

``tests/conftest.py`` loads this module as a pytest plugin, so its fixtures
(``field``, ``tracks``, ``archive``: small module-scoped datasets) serve every
catalogue file; a test module that defines a fixture of the same name uses
its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import pytest
import xarray as xr

import granflow

D = 3e-3
NAN = math.nan
INF = math.inf


def expect(call: Callable[[], Any], match: str, *,
           exc: type[BaseException] = granflow.GranflowError,
           value: bool = True) -> BaseException:
    """``call()`` must raise a granflow error of type ``exc`` matching ``match``."""
    with pytest.raises(exc, match=match) as info:
        call()
    err = info.value
    assert isinstance(err, granflow.GranflowError), f"{type(err).__name__} is not a GranflowError"
    if value:
        assert isinstance(err, ValueError), f"{type(err).__name__} is not a ValueError"
    return err


def break_netcdf_writes(monkeypatch: pytest.MonkeyPatch, exc: BaseException,
                        after: int = 1) -> list[int]:
    """Make the netCDF library's array writes raise ``exc`` after ``after`` good ones.

    A write that fails part-way (disk full, an HDF5 error, a Ctrl-C), wherever
    granflow calls the library from; returns the list counting the calls.
    """
    from xarray.backends.netCDF4_ import NetCDF4ArrayWrapper

    original = NetCDF4ArrayWrapper.__setitem__
    calls: list[int] = []

    def setitem(self: Any, key: Any, value: Any) -> None:
        calls.append(1)
        if len(calls) > after:
            raise exc
        original(self, key, value)

    monkeypatch.setattr(NetCDF4ArrayWrapper, "__setitem__", setitem)
    return calls


def silo(**kw: Any) -> granflow.Silo:
    return granflow.Silo(**{"width": 30 * D, "orifice": 5 * D, "height": 60 * D, **kw})


def field_scene(**kw: Any) -> granflow.Scene:
    return granflow.Scene(silo(), D, 3e-3, **{"heights": (5 * D, 10 * D, 20 * D), **kw})


def tracks_scene() -> granflow.Scene:
    return granflow.Scene(granflow.Silo(30 * D, 5.33 * D, 60 * D), D, 3e-3,
                          observables=("tracks",))


def make_field() -> xr.Dataset:
    """A small kinematic field on :func:`field_scene`."""
    return granflow.solve(field_scene(), "kinematic")


def make_archive(folder: Path) -> tuple[Path, bytes]:
    """A good field archive in ``folder``: its path and its bytes."""
    ds = granflow.solve(field_scene(heights=(5 * D, 10 * D)), "kinematic")
    path = granflow.to_netcdf(ds, folder / "good.nc")
    return path, path.read_bytes()


def make_tracks() -> xr.Dataset:
    """Two particles, three frames, on :func:`tracks_scene`."""
    z = np.array([[0.05, 0.04, 0.03], [0.06, 0.05, 0.04]])
    return granflow.tracks_dataset(np.zeros((2, 3)), z, [0.0, 0.01, 0.02], scene=tracks_scene())


def _wrong_units_v(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    out["v"].attrs["units"] = "cm s-1"
    return out


def _wrong_units_x(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    return out.assign_coords(x=out["x"].assign_attrs(units="mm"))


FIELD_METHODS: dict[str, Callable[[xr.Dataset], Any]] = {
    "fit_b": lambda ds: ds.granflow.fit_b(z=10 * D),
    "variance": lambda ds: ds.granflow.variance(),
    "local_b": lambda ds: ds.granflow.local_b(),
    "phi_estimate": lambda ds: ds.granflow.phi_estimate(),
    "flow_rate": lambda ds: ds.granflow.flow_rate(),
    "compare": lambda ds: ds.granflow.compare(ds),
    "plot": lambda ds: ds.granflow.plot(),
}


TRACKS_METHODS: dict[str, Callable[[xr.Dataset], Any]] = {
    "to_field": lambda ds: ds.granflow.to_field(),
    "diffusion": lambda ds: ds.granflow.diffusion(),
    "peclet": lambda ds: ds.granflow.peclet(),
}


_X = np.zeros((2, 3))


_Z = np.array([[0.05, 0.04, 0.03], [0.06, 0.05, 0.04]])


_T = [0.0, 0.01, 0.02]


def _with(ds: xr.Dataset, **attrs: Any) -> xr.Dataset:
    out = ds.copy()
    out.attrs.update(attrs)
    return out


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _edit(src: Path, dst: Path, **attrs: Any) -> Path:
    dst.write_bytes(src.read_bytes())
    with netCDF4.Dataset(dst, "a") as nc:
        for name, value in attrs.items():
            if value is None:
                nc.delncattr(name)
            else:
                nc.setncattr(name, value)
    return dst


GOOD_TOML = """\
grain_diameter = 0.003
flow_rate = 0.003
heights = [0.03]

[geometry]
kind = "silo"
width = 0.09
orifice = 0.015
height = 0.18
"""


def _bad(tmp_path: Path, name: str, text: str | bytes) -> str:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return str(path)


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def field() -> xr.Dataset:
    """A small kinematic field (:func:`make_field`)."""
    return make_field()


@pytest.fixture(scope="module")
def tracks() -> xr.Dataset:
    """Two short tracks (:func:`make_tracks`)."""
    return make_tracks()


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes]:
    """A good archive and its bytes (:func:`make_archive`)."""
    return make_archive(tmp_path_factory.mktemp("archive"))
