"""netCDF archives: exact round trips, atomic writes, clear read errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
from bad_input_helpers import break_netcdf_writes

import granflow
from granflow.core import io as gio

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402

from granflow.testing import strategies as gst  # noqa: E402

SETTINGS = settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


# -- helpers -------------------------------------------------------------------
def assert_same_attrs(where: str, a: dict[str, Any], b: dict[str, Any]) -> None:
    assert list(a) == list(b) or set(a) == set(b), f"{where}: keys {sorted(a)} != {sorted(b)}"
    for key, value in a.items():
        other = b[key]
        assert type(other) is type(value), f"{where} {key!r}: {type(other)} != {type(value)}"
        if isinstance(value, np.ndarray | np.generic):
            assert other.dtype == value.dtype, (
                f"{where} {key!r}: dtype {other.dtype} != {value.dtype}"
            )
            assert np.shape(other) == np.shape(value), f"{where} {key!r}: shape changed"
            np.testing.assert_array_equal(other, value)
        elif isinstance(value, float) and np.isnan(value):
            assert np.isnan(other)
        else:
            assert other == value, f"{where} {key!r}: {other!r} != {value!r}"


def assert_archived_exactly(back: xr.Dataset, ds: xr.Dataset) -> None:
    xr.testing.assert_identical(back, ds)
    assert back.identical(ds)
    assert_same_attrs("global", ds.attrs, back.attrs)
    assert set(back.coords) == set(ds.coords)
    for name, var in ds.variables.items():
        assert back[name].dtype == var.dtype, f"{name}: dtype {back[name].dtype} != {var.dtype}"
        assert_same_attrs(f"variable {name!r}", dict(var.attrs), dict(back[name].attrs))


@pytest.fixture
def field(silo_scene: granflow.Scene) -> xr.Dataset:
    x = np.linspace(-0.1, 0.1, 6)
    z = np.linspace(0.0, 0.3, 5)
    v = np.abs(np.sin(np.add.outer(z, x)))[None, None].repeat(2, 0).repeat(3, 1)
    v[0, 1, 2, 3] = np.nan
    count = np.full(v.shape, 7, dtype=np.int32)
    ds = granflow.field_dataset(
        x, z, v, -0.1 * v, run=[0, 1], time=[0.0, 0.5, 1.0], scene=silo_scene,
        v_std=0.1 * np.abs(v), count=count,
    )
    ds.attrs.update(
        granflow_model="kinematic",
        granflow_params=json.dumps({"b": 0.0023}),
        granflow_version=granflow.__version__,
        granflow_method="exact",
        granflow_error_estimate=1e-12,
        granflow_wall_time_s=0.25,
        granflow_seed=20051,
        history="2026-01-01T00:00:00Z granflow: solve(model='kinematic')",
    )
    return ds


@pytest.fixture
def tracks(hopper_scene: granflow.Scene, rng: np.random.Generator) -> xr.Dataset:
    x = rng.uniform(-0.1, 0.1, (2, 4, 7))
    z = rng.uniform(0.1, 0.5, (2, 4, 7))  # above the kink: inside
    x[0, 1, :3] = np.nan
    z[0, 1, :3] = np.nan
    return granflow.tracks_dataset(
        x, z, np.arange(7) / 125.0, particle=[3, 5, 8, 13], run=[0, 1], scene=hopper_scene
    )


# -- round trips ----------------------------------------------------------------
class TestRoundTrip:
    def test_field(self, field: xr.Dataset, tmp_path: Path) -> None:
        path = field.granflow.to_netcdf(tmp_path / "field.nc")
        assert path == tmp_path / "field.nc"
        back = granflow.open_dataset(path)
        assert_archived_exactly(back, field)
        assert back["count"].dtype == np.int32
        assert isinstance(back.attrs["scene_heights"], np.ndarray)
        assert isinstance(back.attrs["granflow_seed"], int)
        assert np.isnan(back["v"].values[0, 1, 2, 3])

    def test_tracks(self, tracks: xr.Dataset, tmp_path: Path) -> None:
        back = granflow.open_dataset(granflow.to_netcdf(tracks, tmp_path / "tracks.nc"))
        assert_archived_exactly(back, tracks)
        assert back["particle"].attrs["cf_role"] == "trajectory_id"

    def test_awkward_attribute_types(self, field: xr.Dataset, tmp_path: Path) -> None:
        field.attrs.update(
            flag=True, nothing=None, options={"a": [1, 2], "b": None}, names=["a", "b"],
            pair=("x", "y"), one=np.array([1.5]), grid=np.arange(6, dtype=np.int32).reshape(2, 3),
            mask=np.array([True, False]), f32=np.float32(0.5), empty="", unicode="Δz ≥ 0",
        )
        field["v"].attrs["valid_min"] = 0.0
        back = granflow.open_dataset(granflow.to_netcdf(field, tmp_path / "a.nc"))
        assert_archived_exactly(back, field)

    def test_rewrite_after_read(self, tracks: xr.Dataset, tmp_path: Path) -> None:
        back = granflow.open_dataset(granflow.to_netcdf(tracks, tmp_path / "a.nc"))
        again = granflow.open_dataset(granflow.to_netcdf(back.isel(time=slice(0, 3)),
                                                         tmp_path / "b.nc"))
        assert_archived_exactly(again, tracks.isel(time=slice(0, 3)))
        assert all(not v.encoding for v in again.variables.values())

    def test_input_not_mutated(self, field: xr.Dataset, tmp_path: Path) -> None:
        before = field.copy(deep=True)
        field["v"].encoding = {"zlib": False, "chunksizes": (1, 1, 2, 2)}
        granflow.to_netcdf(field, tmp_path / "a.nc")
        assert_archived_exactly(field, before)
        assert field["v"].encoding == {"zlib": False, "chunksizes": (1, 1, 2, 2)}

    @SETTINGS
    @given(ds=gst.field_datasets())
    def test_field_property(self, ds: xr.Dataset, tmp_path: Path) -> None:
        path = granflow.to_netcdf(ds, tmp_path / "p.nc")
        assert_archived_exactly(granflow.open_dataset(path), ds)

    @SETTINGS
    @given(ds=gst.tracks_datasets())
    def test_tracks_property(self, ds: xr.Dataset, tmp_path: Path) -> None:
        path = granflow.to_netcdf(ds, tmp_path / "p.nc")
        assert_archived_exactly(granflow.open_dataset(path), ds)


# -- file layout ----------------------------------------------------------------
class TestLayout:
    def test_field_file(self, field: xr.Dataset, tmp_path: Path) -> None:
        netCDF4 = pytest.importorskip("netCDF4")
        field.attrs.update(flag=True, options={"a": 1})
        path = granflow.to_netcdf(field, tmp_path / "f.nc")
        with netCDF4.Dataset(path) as nc:
            assert nc.Conventions == "CF-1.10"
            assert nc.data_model == "NETCDF4"
            v = nc["v"]
            assert v.filters()["zlib"] and v.chunking() == [1, 1, 5, 6]
            assert np.isnan(v.getncattr("_FillValue"))
            for coord in ("run", "time", "z", "x"):
                assert "_FillValue" not in nc[coord].ncattrs(), coord
            assert nc["time"].units.startswith("seconds since ")
            assert nc["count"].dtype == np.int32
            assert nc.getncattr("flag") == 1 and nc.getncattr("flag").dtype == np.int8
            assert json.loads(nc.getncattr("options")) == {"a": 1}
            assert gio.ENCODING_ATTR in nc.ncattrs()

    def test_tracks_file_is_cf_trajectory(self, tracks: xr.Dataset, tmp_path: Path) -> None:
        netCDF4 = pytest.importorskip("netCDF4")
        path = granflow.to_netcdf(tracks, tmp_path / "t.nc")
        with netCDF4.Dataset(path) as nc:
            assert nc.featureType == "trajectory"
            assert nc["particle"].cf_role == "trajectory_id"
            assert nc["particle"].dimensions == ("particle",)
            assert nc["time"].dimensions == ("time",)  # orthogonal: frames shared by all
            assert nc["x"].dimensions == ("run", "particle", "time")
            assert nc["x"].filters()["zlib"]
            assert nc["x"].chunking() == [1, 4, 7]
            roles = [n for n, var in nc.variables.items() if "cf_role" in var.ncattrs()]
            assert roles == ["particle"]


# -- writing: validation first, atomic ------------------------------------------
class TestWrite:
    def _leftovers(self, directory: Path) -> list[str]:
        return sorted(p.name for p in directory.iterdir())

    def test_invalid_dataset_writes_nothing(self, field: xr.Dataset, tmp_path: Path) -> None:
        del field.attrs["scene_width"]
        with pytest.raises(granflow.SchemaError, match=r"(?s)not writing .*a\.nc.*scene_width"):
            granflow.to_netcdf(field, tmp_path / "a.nc")
        assert self._leftovers(tmp_path) == []

    @pytest.mark.parametrize(
        ("where", "name", "value", "match"),
        [
            ("global", "bad", {1, 2}, r"global attribute 'bad' has unsupported type set"),
            ("global", "nested", [(1, 2)], r"'nested' does not survive a JSON round trip"),
            ("global", "nan_json", {"a": float("nan")}, r"'nan_json' cannot be stored as JSON"),
            ("v", "_FillValue", -1.0, r"variable 'v' attribute name '_FillValue' is not allowed"),
            ("v", "coordinates", "x z", r"'coordinates' is not allowed"),
            ("global", "raw", b"bytes", r"'raw' has unsupported type bytes.*allowed: str"),
            ("global", "huge", 2**70, r"'huge' = .* does not fit in int64"),
            ("global", gio.ENCODING_ATTR, "{}", r"reserved for granflow.io"),
        ],
    )
    def test_unstorable_attribute(
        self, field: xr.Dataset, tmp_path: Path, where: str, name: str, value: Any, match: str
    ) -> None:
        target = field.attrs if where == "global" else field[where].attrs
        target[name] = value
        with pytest.raises(granflow.SchemaError, match="(?s)" + match):
            granflow.to_netcdf(field, tmp_path / "a.nc")
        assert self._leftovers(tmp_path) == []

    def test_unstorable_dtype(self, field: xr.Dataset, tmp_path: Path) -> None:
        field["phase"] = field["v"].astype(complex).assign_attrs(units="1")
        with pytest.raises(granflow.SchemaError,
                           match=r"(?s)variable 'phase' has dtype complex128"):
            granflow.to_netcdf(field, tmp_path / "a.nc")
        assert self._leftovers(tmp_path) == []

    @pytest.fixture
    def failing_writer(self, monkeypatch: pytest.MonkeyPatch) -> None:
        break_netcdf_writes(monkeypatch, RuntimeError("disk full (injected)"))

    def test_failure_leaves_no_partial_file(
        self, field: xr.Dataset, tmp_path: Path, failing_writer: None
    ) -> None:
        with pytest.raises(RuntimeError, match="injected"):
            granflow.to_netcdf(field, tmp_path / "new.nc")
        assert self._leftovers(tmp_path) == []

    def test_failure_keeps_existing_file(
        self, field: xr.Dataset, tracks: xr.Dataset, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch,
    ) -> None:
        path = granflow.to_netcdf(field, tmp_path / "old.nc")
        before = path.read_bytes()

        calls = break_netcdf_writes(monkeypatch, RuntimeError("killed (injected)"))
        with pytest.raises(RuntimeError, match="injected"):
            granflow.to_netcdf(tracks, path)
        monkeypatch.undo()
        assert len(calls) > 1  # it failed part-way, after writing data
        assert path.read_bytes() == before
        assert self._leftovers(tmp_path) == ["old.nc"]
        assert_archived_exactly(granflow.open_dataset(path), field)

    def test_overwrite(self, field: xr.Dataset, tracks: xr.Dataset, tmp_path: Path) -> None:
        path = granflow.to_netcdf(field, tmp_path / "a.nc")
        granflow.to_netcdf(tracks, path)
        assert_archived_exactly(granflow.open_dataset(path), tracks)
        assert self._leftovers(tmp_path) == ["a.nc"]


# -- reading: clear errors ------------------------------------------------------
class TestReadErrors:
    def test_missing(self, tmp_path: Path) -> None:
        with pytest.raises(granflow.SchemaError,
                           match=r"(?s)cannot read .*nope\.nc.*no such file"):
            granflow.open_dataset(tmp_path / "nope.nc")

    def test_text_file(self, tmp_path: Path) -> None:
        path = tmp_path / "notes.nc"
        path.write_text("just some text\n")
        with pytest.raises(granflow.SchemaError, match=r"(?s)notes\.nc.*not a netCDF file"):
            granflow.open_dataset(path)

    def test_empty_file(self, tmp_path: Path) -> None:
        path = tmp_path / "empty.nc"
        path.write_bytes(b"")
        with pytest.raises(granflow.SchemaError, match=r"(?s)empty\.nc.*not a netCDF file"):
            granflow.open_dataset(path)

    def test_directory(self, tmp_path: Path) -> None:
        with pytest.raises(granflow.SchemaError, match=r"(?s)cannot read"):
            granflow.open_dataset(tmp_path)

    @pytest.mark.parametrize("fraction", [0.5, 0.9, 0.02])
    def test_truncated(self, field: xr.Dataset, tmp_path: Path, fraction: float) -> None:
        path = granflow.to_netcdf(field, tmp_path / "cut.nc")
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * fraction)])
        with pytest.raises(granflow.SchemaError, match=r"(?s)cut\.nc.*truncated"):
            granflow.open_dataset(path)

    def test_plain_netcdf(self, tmp_path: Path) -> None:
        path = tmp_path / "plain.nc"
        xr.Dataset({"a": ("t", np.arange(3.0))}).to_netcdf(path, engine="netcdf4")
        with pytest.raises(granflow.SchemaError,
                           match=r"(?s)plain\.nc.*not a granflow file.*granflow_kind"):
            granflow.open_dataset(path)

    def test_newer_schema_version(self, field: xr.Dataset, tmp_path: Path) -> None:
        netCDF4 = pytest.importorskip("netCDF4")
        path = granflow.to_netcdf(field, tmp_path / "future.nc")
        with netCDF4.Dataset(path, "a") as nc:
            nc.setncattr("granflow_schema_version", np.int64(99))
        with pytest.raises(
            granflow.SchemaError,
            match=r"(?s)future\.nc.*granflow_schema_version 99.*newer.*upgrade",
        ):
            granflow.open_dataset(path)

    def test_invalid_contents(self, field: xr.Dataset, tmp_path: Path) -> None:
        netCDF4 = pytest.importorskip("netCDF4")
        path = granflow.to_netcdf(field, tmp_path / "bad.nc")
        with netCDF4.Dataset(path, "a") as nc:
            nc["v"].units = "cm s-1"
        with pytest.raises(granflow.SchemaError,
                           match=r"(?s)bad\.nc.*'v' must have units 'm s-1'"):
            granflow.open_dataset(path)

    def test_damaged_manifest(self, field: xr.Dataset, tmp_path: Path) -> None:
        netCDF4 = pytest.importorskip("netCDF4")
        path = granflow.to_netcdf(field, tmp_path / "m.nc")
        with netCDF4.Dataset(path, "a") as nc:
            nc.setncattr(gio.ENCODING_ATTR, "{not json")
        with pytest.raises(granflow.SchemaError, match=r"(?s)m\.nc.*granflow_encoding.*damaged"):
            granflow.open_dataset(path)

    def test_is_value_error(self, tmp_path: Path) -> None:
        with pytest.raises(ValueError):
            granflow.open_dataset(tmp_path / "nope.nc")


def test_import_granflow_does_not_import_netcdf4() -> None:
    code = (
        "import sys, granflow, granflow.core.io; "
        "bad = [m for m in ('netCDF4', 'h5netcdf', 'h5py') if m in sys.modules]; "
        "assert not bad, bad"
    )
    env = {**os.environ, "GRANFLOW_STRICT_PLUGINS": "1"}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
