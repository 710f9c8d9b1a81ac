"""Bad-input catalogue, data model (geometry, scenes, datasets, validation, files, TOML).

See ``tests/bad_input_helpers.py``: every case must raise a granflow error that
names the cause, under a watchdog (no hang).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import pytest
import xarray as xr
from bad_input_helpers import (
    _T,
    _X,
    _Z,
    GOOD_TOML,
    INF,
    NAN,
    TRACKS_METHODS,
    D,
    _edit,
    _with,
    _write,
    _wrong_units_v,
    _wrong_units_x,
    expect,
    field_scene,
    silo,
    tracks_scene,
)

import granflow
import granflow.cli

pytestmark = pytest.mark.usefixtures("watchdog")


# ------------------------------------------------------------------ geometry
BAD_NUMBERS = [
    (NAN, "finite"), (INF, "finite"), (-INF, "finite"), (-1.0, "> 0"), (0.0, "> 0"),
    ("0.2", "real number"), (None, "real number"), ([0.2], "real number"),
    (np.array([0.2]), "real number"), (True, "real number"), (np.float64(NAN), "finite"),
]


@pytest.mark.parametrize(("value", "why"), BAD_NUMBERS, ids=repr)
@pytest.mark.parametrize("field_name", ["width", "orifice", "height", "depth"])
def test_silo_rejects_bad_sizes(field_name: str, value: Any, why: str) -> None:
    if field_name == "depth" and value is None:
        pytest.skip("depth=None means 'not given' (valid)")
    kw = {"width": 0.2, "orifice": 0.016, "height": 0.9, field_name: value}
    expect(lambda: granflow.Silo(**kw), f"{field_name} must .*{why}", exc=granflow.SceneError)


@pytest.mark.parametrize(("value", "why"), BAD_NUMBERS, ids=repr)
@pytest.mark.parametrize("field_name", ["width", "orifice", "height", "angle"])
def test_hopper_rejects_bad_values(field_name: str, value: Any, why: str) -> None:
    kw = {"width": 0.2, "orifice": 0.018, "angle": 45.0, "height": 0.9, field_name: value}
    if field_name == "angle" and why == "> 0":
        why = r"\(0, 90\]"
    expect(lambda: granflow.Hopper(**kw), f"{field_name} must .*{why}", exc=granflow.SceneError)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: granflow.Silo(0.2, 0.3, 0.9), "orifice must be <= width"),
        (lambda: granflow.Silo(0.2, 0.016, 0.9, orifice_center=NAN),
         "orifice_center must be finite"),
        (lambda: granflow.Silo(0.2, 0.016, 0.9, orifice_center=0.5), "orifice_center must lie"),
        (lambda: granflow.Silo(0.2, 0.016, 0.9, orifice_center="0"),
         "orifice_center must be a real"),
        (lambda: granflow.Hopper(0.2, 0.3, 45, 0.9), "orifice must be <= width"),
        (lambda: granflow.Hopper(0.2, 0.018, 90.0001, 0.9), r"angle must be in \(0, 90\]"),
        (lambda: granflow.Hopper(0.2, 0.018, 1e-300 * 0, 0.9), r"angle must be in \(0, 90\]"),
    ],
    ids=["W>L", "xc-nan", "xc-outside", "xc-str", "hopper-W>L", "angle>90", "angle=0"],
)
def test_geometry_rejects_inconsistent_values(make: Callable[[], Any], match: str) -> None:
    expect(make, match, exc=granflow.SceneError)


#: lengths outside what floating point handles (ZeroDivisionError, np.linspace size before)
LENGTH_CASES = [
    pytest.param(lambda: granflow.Silo(1e300, 1e299, 1e300),
                 r"width must be in \[1e-12, 1e\+12\] m", id="1e300"),
    pytest.param(lambda: granflow.Silo(1e-300, 1e-300, 1e-300),
                 r"width must be in \[1e-12, 1e\+12\] m", id="1e-300"),
    pytest.param(lambda: granflow.Silo(10**44, 5 * D, 60 * D), r"width must be in \[1e-12",
                 id="int-1e44"),
    pytest.param(lambda: granflow.Silo(10**400, 5 * D, 60 * D), "width must be finite",
                 id="int-1e400"),
    pytest.param(lambda: granflow.Silo(0.2, 0.016, 0.9, depth=1e13), "depth must be in",
                 id="depth"),
    pytest.param(lambda: granflow.Silo(10.0, 1e-12, 1.0),
                 r"orifice = 1e-12 m is too small next to width = 10.0 m.*orifice/width >= 1e-12",
                 id="W/L"),
    pytest.param(lambda: granflow.Silo(1e-3, 1e-3, 1e10), "width = 0.001 m is too small next "
                 "to height", id="L/H"),
    pytest.param(lambda: granflow.Hopper(1e6, 1e-7, 45, 1.0), "orifice = 1e-07 m is too small",
                 id="hopper-W/L"),
    pytest.param(lambda: granflow.Scene(granflow.Silo(1e6, 1.0, 1e6), 1e-7, 1.0),
                 "grain_diameter = 1e-07 m is too small next to width", id="d/L"),
    pytest.param(lambda: granflow.Scene(silo(), D, 5e-324),
                 r"flow_rate must be in \[1e-30, 1e\+30\] m2 s-1", id="flow-5e-324"),
    pytest.param(lambda: granflow.Scene(silo(), D, 1e308), r"flow_rate must be in \[1e-30",
                 id="flow-1e308"),
    pytest.param(lambda: granflow.Scene(silo(), D, 10**400), "flow_rate must be finite",
                 id="flow-int-1e400"),
]


@pytest.mark.parametrize(("make", "match"), LENGTH_CASES)
def test_lengths_and_flow_rates_stay_where_floating_point_works(make: Callable[[], Any],
                                                                match: str) -> None:
    expect(make, match, exc=granflow.SceneError)


@pytest.mark.parametrize(
    "scene",
    [
        pytest.param(lambda: granflow.Scene(granflow.Silo(1e300, 1e299, 1e300), 1e298, 1.0),
                     id="1e300"),
        pytest.param(lambda: granflow.Scene(granflow.Silo(1e-300, 1e-300, 1e-300), 1e-300, 1.0),
                     id="1e-300"),
        pytest.param(lambda: granflow.Scene(silo(), D, 5e-324, heights=(5 * D,)), id="flow"),
    ],
)
def test_solve_of_an_absurd_scene_names_the_field(scene: Callable[[], Any]) -> None:
    """These reached a ZeroDivisionError in the kinematic series (exit 3 from the CLI)."""
    expect(lambda: granflow.solve(scene(), "kinematic"), "must be in", exc=granflow.SceneError)


# ------------------------------------------------------------------ scene
SCENE_CASES = [
    ("grain_diameter", NAN, "grain_diameter must be finite"),
    ("grain_diameter", 0.0, "grain_diameter must be > 0"),
    ("grain_diameter", -D, "grain_diameter must be > 0"),
    ("grain_diameter", "3e-3", "grain_diameter must be a real number"),
    ("grain_diameter", None, "grain_diameter must be a real number"),
    ("grain_diameter", 1.0, "grain_diameter must be <= the orifice"),
    ("flow_rate", -1.0, "flow_rate must be > 0"),
    ("flow_rate", 0.0, "flow_rate must be > 0"),
    ("flow_rate", INF, "flow_rate must be finite"),
    ("flow_rate", [1e-3], "flow_rate must be a real number"),
    ("tol", 0.0, r"tol must be in \(0, 1\)"),
    ("tol", 1.0, r"tol must be in \(0, 1\)"),
    ("tol", -1e-3, r"tol must be in \(0, 1\)"),
    ("tol", NAN, "tol must be finite"),
    ("tol", "1e-3", "tol must be a real number"),
    ("heights", [NAN], r"heights\[0\] must be finite"),
    ("heights", [2.0], r"heights\[0\] must be in \[0, H"),
    ("heights", [-D], r"heights\[0\] must be in \[0, H"),
    ("heights", [0.1, 0.05], "heights must be strictly increasing"),
    ("heights", [0.05, 0.05], "heights must be strictly increasing"),
    ("heights", "abc", "heights must be a sequence"),
    ("heights", 0.05, "heights must be a sequence"),
    ("heights", [], "heights must not be empty"),
    ("heights", [None], r"heights\[0\] must be a real number"),
    ("heights", {0.01: 1, 0.02: 2}, r"heights must be a sequence .*got \{0.01: 1, 0.02: 2\} of "
     "type dict"),
    ("heights", {0.02, 0.01}, "heights must be a sequence .*of type set"),
    ("heights", np.array([[0.01, 0.02]]), "heights must be a 1-D sequence"),
    ("heights", [[0.01]], r"heights\[0\] must be a real number"),
    ("window", {"x_min": 0}, "window must be"),
    ("window", (0, 1), "window must have 4 values"),
    ("window", (NAN, 0.0, 0.0, 0.1), "window.x_min must be finite"),
    ("window", (-1.0, 0.0, 0.0, 0.1), "window x range"),
    ("window", (0.0, 0.01, 0.1, 0.0), "window z range"),
    ("window", "abcd", "window must be"),
    ("observables", ["bogus"], "unknown observable 'bogus'"),
    ("observables", [], "observables must not be empty"),
    ("observables", None, "observables must be a sequence"),
]


@pytest.mark.parametrize(("name", "value", "match"), SCENE_CASES,
                         ids=[f"{n}={v!r}" for n, v, _ in SCENE_CASES])
def test_scene_rejects_bad_fields(name: str, value: Any, match: str) -> None:
    kw: dict[str, Any] = {"grain_diameter": D, "flow_rate": 1e-3, name: value}
    expect(lambda: granflow.Scene(silo(), **kw), match, exc=granflow.SceneError)


@pytest.mark.parametrize("geometry", [None, "silo", {"kind": "silo"}, 0.2])
def test_scene_rejects_a_non_geometry(geometry: Any) -> None:
    expect(lambda: granflow.Scene(geometry, D, 1e-3), "geometry must be a granflow.Silo",
           exc=granflow.SceneError)


def test_heights_outside_the_window_are_answered_with_a_warning() -> None:
    """The window is the observed region; a model may be asked beyond it, but say so."""
    window = (-15 * D, 15 * D, 0.0, 20 * D)
    with pytest.warns(granflow.GranflowWarning,
                      match=r"heights \[0.15\] m lie outside the window's z range \[0.0, 0.06\]"):
        scene = granflow.Scene(silo(), D, 3e-3, heights=(10 * D, 50 * D), window=window)
    assert scene.heights == (10 * D, 50 * D)


SCENE_ATTR_CASES = [
    pytest.param({"scene_geometry": ["silo"]}, r"geometry kind must be one of .*'scene_geometry'"
                 r".*got \['silo'\] of type list", id="geometry-list"),
    pytest.param({"scene_geometry": {"kind": "silo"}}, "geometry kind must be one of .*of type "
                 "dict", id="geometry-dict"),
    pytest.param({"scene_width": "wide"}, "dataset attribute 'scene_width' must be a number, "
                 "got 'wide'", id="width-text"),
    pytest.param({"scene_width": [0.1, 0.2]}, "dataset attribute 'scene_width' must be a number",
                 id="width-list"),
    pytest.param({"scene_heights": [[0.01], [0.02, 0.03]]}, "dataset attribute 'scene_heights' "
                 "must be a list of numbers", id="heights-ragged"),
    pytest.param({"scene_width": 1e300}, "width must be in", id="width-huge"),
]


@pytest.mark.parametrize(("attrs", "match"), SCENE_ATTR_CASES)
def test_scene_from_attrs_names_the_attribute(attrs: dict[str, Any], match: str) -> None:
    good = field_scene().to_attrs()
    expect(lambda: granflow.Scene.from_attrs({**good, **attrs}), match, exc=granflow.SceneError)


def test_scene_replace_rejects_unknown_fields() -> None:
    expect(lambda: field_scene().replace(colour="red"), "unknown scene field",
           exc=granflow.SceneError)


CHOI_CASES = [
    ({"kind": "bogus"}, "kind must be 'silo' or 'hopper'"),
    ({"kind": None}, "kind must be 'silo' or 'hopper'"),
    ({"orifice": NAN}, "orifice must be finite"),
    ({"orifice": -1.0}, "orifice must be > 0"),
    ({"orifice": 0.0}, "orifice must be > 0"),
    ({"orifice": 0.001}, "orifice must exceed k d"),
    ({"orifice": 0.5}, "orifice must be <= width"),
    ({"orifice": "0.01"}, "orifice must be a real number"),
    ({"kind": "hopper", "angle": NAN}, "angle must be finite"),
    ({"kind": "hopper", "angle": 0.0}, r"angle must be in \(0, 90\]"),
    ({"kind": "hopper", "angle": 120.0}, r"angle must be in \(0, 90\]"),
    ({"kind": "hopper", "angle": "30"}, "angle must be a real number"),
    ({"kind": "hopper", "angle": None}, "angle must be a real number"),
    ({"flow_rate": NAN}, "flow_rate must be finite"),
    ({"flow_rate": -1.0}, "flow_rate must be > 0"),
    ({"tol": 2.0}, r"tol must be in \(0, 1\)"),
    ({"heights": (5.0,)}, r"heights\[0\] must be in \[0, H"),
    ({"observables": ("speed",)}, "unknown observable 'speed'"),
]


@pytest.mark.parametrize(("kw", "match"), CHOI_CASES, ids=[repr(k) for k, _ in CHOI_CASES])
def test_choi2005_rejects_bad_values(kw: dict[str, Any], match: str) -> None:
    expect(lambda: granflow.scenes.choi2005(**kw), match, exc=granflow.SceneError)


# ------------------------------------------------------------------ datasets
_FX = np.linspace(-0.045, 0.045, 5)
_FZ = np.array([0.01, 0.02])
_FV = np.ones((2, 5))

FIELD_DATASET_CASES = [
    pytest.param((np.r_[NAN, _FX[1:]], _FZ, _FV), {}, "coordinate 'x' has NaN", id="x-nan"),
    pytest.param((_FX[::-1], _FZ, _FV), {}, "'x' must be strictly increasing", id="x-unsorted"),
    pytest.param((_FX, [0.01, 0.01], _FV), {}, "'z' must be strictly increasing", id="z-dup"),
    pytest.param((_FX, _FZ, np.ones((5, 2))), {}, "variable 'v' must have shape", id="shape"),
    pytest.param((_FX, _FZ, "abc"), {}, "variable 'v' must be numeric", id="v-str"),
    pytest.param((_FX, _FZ, None), {}, "variable 'v' must be numeric", id="v-None"),
    pytest.param((_FX, _FZ, _FV * 1j), {}, "variable 'v' must be numeric", id="v-complex"),
    pytest.param((np.ones((5, 1)), _FZ, _FV), {}, "coordinate 'x' must be 1-D", id="x-2d"),
    pytest.param((_FX, _FZ, _FV), {"scene": None}, "scene must be a granflow.Scene", id="scene"),
    pytest.param((_FX, _FZ, _FV), {"foo": _FV}, "unknown variable 'foo'", id="extra-unknown"),
    pytest.param((_FX, _FZ, _FV), {"foo": xr.DataArray(_FV, dims=("z", "x"))},
                 "'foo' has no 'units'", id="extra-no-units"),
    pytest.param((_FX, _FZ, _FV[None]), {"run": [0.5]}, "'run' must hold integers",
                 id="run-float"),
    pytest.param((_FX, _FZ, _FV[None]), {"time": [NAN]}, "'time' has NaN", id="time-nan"),
    pytest.param((_FX, _FZ, _FV * INF), {}, "'v'.*(finite|infinite)", id="v-inf"),
    pytest.param((["a"] * 5, _FZ, _FV), {}, "coordinate 'x'", id="x-str"),
    pytest.param((_FX, _FZ, _FV),
                 {"foo": xr.DataArray(np.ones((3, 3)), dims=("z", "x"), attrs={"units": "1"})},
                 "'foo'", id="extra-wrong-shape"),
]


@pytest.mark.parametrize(("args", "kw", "match"), FIELD_DATASET_CASES)
def test_field_dataset_rejects_bad_input(args: tuple[Any, ...], kw: dict[str, Any],
                                         match: str) -> None:
    kw = {"scene": field_scene(), **kw}
    expect(lambda: granflow.field_dataset(*args, **kw), match, exc=granflow.SchemaError)


def test_a_measured_field_may_hold_negative_v() -> None:
    """Data as measured (noise, backflow); only model output must have v >= 0 (#17)."""
    ds = granflow.field_dataset(_FX, _FZ, -_FV, scene=field_scene())
    assert float(ds["v"].max()) < 0.0
    expect(lambda: granflow.validate(ds, check_sign=True), "'v' .*is negative",
           exc=granflow.SchemaError)


TRACKS_DATASET_CASES = [
    pytest.param((_X, _Z, [0.0, 0.01, 0.01]), {}, "'time' must be strictly increasing",
                 id="t-dup"),
    pytest.param((_X, _Z, _T), {"particle": [3, 3]}, "'particle' has duplicate", id="ids-dup"),
    pytest.param((np.zeros(3), np.ones(3), _T), {}, "variable 'x' must have shape", id="1-D"),
    pytest.param(("abc", _Z, _T), {}, "'x'", id="str"),
    pytest.param((_X + 5.0, _Z, _T), {}, "outside", id="outside-silo"),
]


@pytest.mark.parametrize(("args", "kw", "match"), TRACKS_DATASET_CASES)
def test_tracks_dataset_rejects_bad_input(args: tuple[Any, ...], kw: dict[str, Any],
                                          match: str) -> None:
    kw = {"scene": tracks_scene(), **kw}
    expect(lambda: granflow.tracks_dataset(*args, **kw), match, exc=granflow.SchemaError)




VALIDATE_CASES: list[Any] = [
    pytest.param(lambda f: None, "expected an xarray.Dataset", id="None"),
    pytest.param(lambda f: xr.Dataset(), "granflow_kind", id="plain"),
    pytest.param(_wrong_units_v, "'v' must have units 'm s-1', got 'cm s-1'", id="v-cm-s-1"),
    pytest.param(_wrong_units_x, "'x' must have units 'm', got 'mm'", id="x-mm"),
    pytest.param(lambda f: _with(f, granflow_schema_version=99), "is 99, newer than", id="newer"),
    pytest.param(lambda f: _with(f, granflow_schema_version="abc"), "must be an integer",
                 id="ver-str"),
    pytest.param(lambda f: _with(f, scene_width=NAN), "width must be finite", id="scene-nan"),
    pytest.param(lambda f: _with(f, scene_width="abc"), "scene attributes are invalid",
                 id="scene-str"),
    pytest.param(lambda f: _with(f, scene_geometry="cone"), "geometry kind must be", id="kind"),
    pytest.param(lambda f: _with(f, scene_heights=np.array([NAN])), r"heights\[0\] must be finite",
                 id="heights-nan"),
    pytest.param(lambda f: _with(f, scene_observables=5), "unknown observable", id="observables"),
    pytest.param(lambda f: _with(f, Conventions="none"), "'Conventions' must name CF", id="cf"),
    pytest.param(lambda f: f.drop_vars("v"), "variable 'v' is missing", id="no-v"),
    pytest.param(lambda f: f.assign(v=-f["v"]), "'v' .*is negative", id="v-negative"),
]


@pytest.mark.parametrize(("mangle", "match"), VALIDATE_CASES)
def test_validate_names_the_problem(field: xr.Dataset, mangle: Callable[[xr.Dataset], Any],
                                    match: str) -> None:
    expect(lambda: granflow.validate(mangle(field)), match, exc=granflow.SchemaError)


# ------------------------------------------------------------------ files


@pytest.mark.parametrize("fraction", [0.0, 0.0003, 0.0012, 0.003, 0.03, 0.5, 0.99, -1])
def test_open_dataset_rejects_truncated_files(archive: tuple[Path, bytes], tmp_path: Path,
                                              fraction: float) -> None:
    _, data = archive
    n = len(data) - 1 if fraction == -1 else int(fraction * len(data))
    path = _write(tmp_path / "cut.nc", data[:n])
    expect(lambda: granflow.open_dataset(path), "truncated|not a netCDF file",
           exc=granflow.SchemaError)


@pytest.mark.parametrize("where", [0.005, 0.03, 0.1, 0.5, 0.98])
def test_open_dataset_rejects_corrupted_files(archive: tuple[Path, bytes], tmp_path: Path,
                                              where: float) -> None:
    _, data = archive
    blob = bytearray(data)
    at = int(where * len(blob))
    blob[at:at + 64] = np.random.default_rng(at).integers(0, 256, 64, dtype=np.uint8).tobytes()
    path = _write(tmp_path / "bad.nc", bytes(blob))
    try:
        ds = granflow.open_dataset(path)
    except granflow.SchemaError as exc:
        assert "damaged" in str(exc) or "truncated" in str(exc) or "not" in str(exc)
    else:  # the bytes hit padding: then the content must be intact
        original = granflow.open_dataset(archive[0])
        assert ds.identical(original)




OPEN_CASES = [
    pytest.param({"granflow_schema_version": np.int64(99)}, "granflow_schema_version 99, newer",
                 id="newer-schema"),
    pytest.param({"granflow_schema_version": "abc"}, "must be an integer", id="schema-str"),
    pytest.param({"granflow_kind": None}, "is not a granflow file", id="no-kind"),
    pytest.param({"granflow_encoding": "{not json"}, "'granflow_encoding' is damaged",
                 id="manifest"),
    pytest.param({"scene_width": np.float64(NAN)}, "width must be finite", id="scene-nan"),
]


@pytest.mark.parametrize(("attrs", "match"), OPEN_CASES)
def test_open_dataset_rejects_bad_attributes(archive: tuple[Path, bytes], tmp_path: Path,
                                             attrs: dict[str, Any], match: str) -> None:
    path = _edit(archive[0], tmp_path / "edited.nc", **attrs)
    expect(lambda: granflow.open_dataset(path), match, exc=granflow.SchemaError)


def test_open_dataset_rejects_wrong_units_in_a_file(archive: tuple[Path, bytes],
                                                    tmp_path: Path) -> None:
    path = tmp_path / "units.nc"
    path.write_bytes(archive[1])
    with netCDF4.Dataset(path, "a") as nc:
        nc.variables["v"].units = "cm s-1"
        nc.variables["x"].units = "mm"
    err = expect(lambda: granflow.open_dataset(path), "'v' must have units 'm s-1', got 'cm s-1'",
                 exc=granflow.SchemaError)
    assert "'x' must have units 'm', got 'mm'" in str(err)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: p / "missing.nc", "no such file"),
        (lambda p: p, "Is a directory"),
        (lambda p: _write(p / "text.nc", b"hello world\n"), "not a netCDF file"),
        (lambda p: _write(p / "empty.nc", b""), "not a netCDF file"),
        (lambda p: (xr.Dataset({"a": ("q", [1.0])}).to_netcdf(p / "plain.nc"), p / "plain.nc")[1],
         "is not a granflow file"),
        pytest.param(lambda p: None, "path|file"),
        (lambda p: _fifo(p / "pipe.nc"), r"it is a FIFO \(named pipe\), not a regular file"),
        (lambda p: _link(p / "zero.nc", "/dev/zero"), "it is a character device, not a regular"),
        (lambda p: _link(p / "loop.nc", p / "loop.nc"), "a symbolic link loop"),
    ],
    ids=["missing", "directory", "text", "empty", "plain-netcdf", "None", "fifo", "dev-zero",
         "symlink-loop"],
)
def test_open_dataset_rejects_non_archives(tmp_path: Path, make: Callable[[Path], Any],
                                           match: str) -> None:
    target = make(tmp_path)
    expect(lambda: granflow.open_dataset(target), match, exc=granflow.SchemaError)


def _fifo(path: Path) -> Path:
    import os

    os.mkfifo(path)
    return path


def _link(path: Path, target: str | Path) -> Path:
    path.symlink_to(target)
    return path


def test_deeply_nested_attributes_are_refused(archive: tuple[Path, bytes], tmp_path: Path,
                                              field: xr.Dataset) -> None:
    """5,000 levels: a RecursionError in json before; now an error naming the attribute."""
    deep: list[Any] = []
    for _ in range(5000):
        deep = [deep]
    expect(lambda: granflow.to_netcdf(_with(field, user_deep=deep), tmp_path / "deep.nc"),
           "global attribute 'user_deep' is nested too deeply to store", exc=granflow.SchemaError)
    assert not list(tmp_path.iterdir())
    import json

    src = _write(tmp_path / "src.nc", archive[1])
    with netCDF4.Dataset(src) as nc:
        manifest = json.loads(nc.getncattr("granflow_encoding"))
    manifest["attrs"][""]["user_deep"] = "list"
    bad = _edit(src, tmp_path / "bad.nc", user_deep="[" * 5000 + "]" * 5000,
                granflow_encoding=json.dumps(manifest))
    expect(lambda: granflow.open_dataset(bad), "attribute 'user_deep' is nested too deeply",
           exc=granflow.SchemaError)
    worse = _edit(src, tmp_path / "worse.nc", granflow_encoding="[" * 5000 + "]" * 5000)
    expect(lambda: granflow.open_dataset(worse), "'granflow_encoding' is nested too deeply",
           exc=granflow.SchemaError)


@pytest.mark.parametrize("stored", ['["silo"]', '{"kind": "silo"}'], ids=["list", "dict"])
def test_open_dataset_with_a_non_text_scene_geometry(archive: tuple[Path, bytes], tmp_path: Path,
                                                     stored: str) -> None:
    """``scene_geometry`` stored as a list or dict: TypeError unhashable before."""
    import json

    src = _write(tmp_path / "src.nc", archive[1])
    with netCDF4.Dataset(src) as nc:
        manifest = json.loads(nc.getncattr("granflow_encoding"))
    manifest["attrs"][""]["scene_geometry"] = "list" if stored[0] == "[" else "dict"
    bad = _edit(src, tmp_path / "bad.nc", scene_geometry=stored,
                granflow_encoding=json.dumps(manifest))
    expect(lambda: granflow.open_dataset(bad), "geometry kind must be one of .*'scene_geometry'",
           exc=granflow.SchemaError)


# ------------------------------------------------------------------ TOML

TOML_CASES = [
    pytest.param("colour = 'red'\n" + GOOD_TOML, r"line 1 \(colour\): unknown scene key",
                 id="unknown-key"),
    pytest.param(GOOD_TOML + "colour = 'red'\n", r"line 10 \(colour\): unknown silo field",
                 id="unknown-geometry-key"),
    pytest.param(GOOD_TOML.replace('"silo"', '"cone"'), "geometry kind must be one of", id="kind"),
    pytest.param(GOOD_TOML.replace("width = 0.09", 'width = "wide"'),
                 r"\(width\): width must be a real", id="width-str"),
    pytest.param(GOOD_TOML.replace("width = 0.09", "width = nan"), "width must be finite",
                 id="nan"),
    pytest.param(GOOD_TOML.replace("flow_rate = 0.003", "flow_rate = inf"),
                 "flow_rate must be finite", id="inf"),
    pytest.param(GOOD_TOML.replace("width = 0.09", "width = -0.09"), "width must be > 0",
                 id="neg"),
    pytest.param(GOOD_TOML.replace("width = 0.09", "width = 0"), "width must be > 0", id="zero"),
    pytest.param(GOOD_TOML + "[[[\n", "invalid TOML", id="syntax"),
    pytest.param("grain_diameter = 0.003\nflow_rate = 1\n", "missing the 'geometry' table",
                 id="no-geometry"),
    pytest.param("geometry = 3\n" + GOOD_TOML.split("[geometry]")[0], "geometry must be a table",
                 id="geometry-scalar"),
    pytest.param(GOOD_TOML.replace("heights = [0.03]", 'heights = "abc"'),
                 "heights must be a sequence", id="heights-str"),
    pytest.param(GOOD_TOML.replace("heights = [0.03]", "heights = [1.0]"),
                 r"heights\[0\] must be in", id="heights-outside"),
    pytest.param(GOOD_TOML.replace("heights = [0.03]", "observables = 5"), "observables must be",
                 id="observables-int"),
    pytest.param(GOOD_TOML.replace('"silo"', '"hopper"'), "angle", id="hopper-no-angle"),
    pytest.param(GOOD_TOML.replace("heights = [0.03]", 'tol = "small"'), "tol must be a real",
                 id="tol-str"),
    pytest.param(GOOD_TOML.replace("flow_rate = 0.003", "flow_rate = 1979-05-27"),
                 "flow_rate must be a real", id="date"),
    pytest.param(GOOD_TOML.replace("grain_diameter = 0.003\n", ""), "missing the required key "
                 "'grain_diameter'", id="missing-key"),
    pytest.param(GOOD_TOML.replace("width = 0.09\n", ""), r"line 5 \(geometry\): silo geometry "
                 r"is missing the required field\(s\) width \(m\)$", id="missing-width"),
    pytest.param(GOOD_TOML.replace('kind = "silo"', 'kind = ["silo"]'), r"line 6 \(kind\): "
                 r"geometry kind must be one of \['hopper', 'silo'\], got \['silo'\]",
                 id="kind-list"),
    pytest.param(GOOD_TOML.replace("width = 0.09", "width = 1" + "0" * 44),
                 r"line 7 \(width\): width must be in \[1e-12, 1e\+12\] m", id="int-width-1e44"),
    pytest.param(GOOD_TOML.replace("flow_rate = 0.003", "flow_rate = 5e-324"),
                 r"line 2 \(flow_rate\): flow_rate must be in", id="flow-denormal"),
    pytest.param("x = " + "[" * 5000 + "]" * 5000 + "\n" + GOOD_TOML, "nested too deeply",
                 id="deep-top"),
    pytest.param(GOOD_TOML + "depth = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply",
                 id="deep-geometry"),
    pytest.param(GOOD_TOML + "depth = " + "[" * 50 + "]" * 50 + "\n",
                 r"line 10 \(depth\): depth must be a real number, got \[\[\[\[\.\.\.\]\]\]\]",
                 id="nested-depth"),
    pytest.param(GOOD_TOML.replace("heights = [0.03]", "heights = {a = 0.03}"),
                 r"line 3 \(heights\): heights must be a sequence .*of type dict",
                 id="heights-table"),
    pytest.param('"gr\u00f6\u00dfe" = 1\n' + GOOD_TOML,
                 r"line 1 \(gr\u00f6\u00dfe\): unknown scene key", id="unicode-key"),
    pytest.param(GOOD_TOML + '"\u00e9paisseur" = 1\n',
                 r"line 10 \(\u00e9paisseur\): unknown silo field", id="unicode-geometry-key"),
    pytest.param(GOOD_TOML + "width = 0.1\n", r"invalid TOML: Cannot overwrite a value \(at line "
                 r"10, column 12\)", id="duplicate-key"),
    pytest.param(GOOD_TOML.replace("[geometry]", "[geometry]\n# width = 2 (a comment)\n"
                                   "'orifice' = 0.015").replace("orifice = 0.015\n", "")
                 .replace("width = 0.09", 'width = "wide"'),
                 r"line 9 \(width\)", id="comment-and-quoted-key"),
]


@pytest.mark.parametrize(("text", "match"), TOML_CASES)
def test_scene_from_toml_names_the_key(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "scene.toml"
    path.write_text(text)
    expect(lambda: granflow.Scene.from_toml(path), match, exc=granflow.SceneError)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: p / "missing.toml", "cannot read scene file"),
        (lambda p: p, "cannot read scene file"),
        pytest.param(lambda p: _write(p / "binary.toml", b"\x89HDF\r\n\x1a\n\xff\xfe"),
                     "UTF-8|utf-8|TOML"),
        pytest.param(lambda p: None, "path|file"),
        (lambda p: _fifo(p / "pipe.toml"), r"cannot read scene file .*FIFO \(named pipe\)"),
        (lambda p: _link(p / "zero.toml", "/dev/zero"), "cannot read scene file .*character "
         "device, not a regular file"),
        (lambda p: _link(p / "loop.toml", p / "loop.toml"), "cannot read scene file .*a symbolic "
         "link loop"),
        (lambda p: _write(p / "huge.toml", b"# " + b"x" * (1 << 20) + b"\n"),
         "cannot read scene file .* more than the 1048576-byte limit"),
        (lambda p: _write(p / "latin1.toml", "# \u00e9t\u00e9\n".encode("latin-1")),
         r"is not UTF-8 text \(byte 2\)"),
    ],
    ids=["missing", "directory", "binary", "None", "fifo", "dev-zero", "symlink-loop", "huge",
         "latin-1"],
)
def test_scene_from_toml_rejects_unreadable_files(tmp_path: Path, make: Callable[[Path], Any],
                                                  match: str) -> None:
    target = make(tmp_path)
    expect(lambda: granflow.Scene.from_toml(target), match, exc=granflow.SceneError)


def test_scene_toml_with_a_byte_order_mark_is_read(tmp_path: Path) -> None:
    """A UTF-8 BOM (Windows editors) was "Invalid statement (at line 1, column 1)"."""
    plain, bom = tmp_path / "plain.toml", tmp_path / "bom.toml"
    plain.write_text(GOOD_TOML)
    bom.write_bytes(b"\xef\xbb\xbf" + GOOD_TOML.encode())
    assert granflow.Scene.from_toml(bom) == granflow.Scene.from_toml(plain)


def test_toml_errors_find_the_key_in_its_own_table(tmp_path: Path) -> None:
    """A key of the same name in another table (a sweep file) does not mislead the line."""
    from granflow.core.scene import locate_toml_error

    text = ("model = 'kinematic'\n[sweep]\norifice = [0.01, 0.02]\nwidth = [0.1]\n"
            "[geometry]\nkind = 'silo'\nwidth = 'wide'\norifice = 0.015\nheight = 0.18\n")
    where = locate_toml_error("width must be a real number", text, tmp_path / "s.toml")
    assert where.startswith(f"{tmp_path / 's.toml'}, line 7 (width): ")
    where = locate_toml_error("unknown scene key(s) ['model']; allowed: ['width']", text,
                              tmp_path / "s.toml")
    assert where.startswith(f"{tmp_path / 's.toml'}, line 1 (model): ")
    where = locate_toml_error("scene is missing the required key 'flow_rate'", text,
                              tmp_path / "s.toml")
    assert where == f"{tmp_path / 's.toml'}: scene is missing the required key 'flow_rate'"


def test_scene_toml_round_trip_is_exact(tmp_path: Path) -> None:
    path = tmp_path / "scene.toml"
    path.write_text(GOOD_TOML)
    scene = granflow.Scene.from_toml(path)
    assert granflow.Scene.from_toml(scene.to_toml(tmp_path / "again.toml")) == scene


# ------------------------------------------------------------------ bad tracks datasets
@pytest.fixture(scope="module")
def moving_tracks() -> xr.Dataset:
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.01, 0.01, (20, 30))
    z = 0.1 - np.arange(30)[None] * 0.0005 + rng.uniform(0, 0.01, (20, 1))
    return granflow.tracks_dataset(x, z, np.arange(30) / 125, scene=tracks_scene())


def _tracks_mm(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    out["x"].attrs["units"] = "mm"
    return out


def _tracks_ms(ds: xr.Dataset) -> xr.Dataset:
    return ds.assign_coords(time=ds["time"].assign_attrs(units="ms"))


def _tracks_dup(ds: xr.Dataset) -> xr.Dataset:
    return ds.assign_coords(particle=np.r_[0, 0, np.arange(2, ds.sizes["particle"])])


def _tracks_reversed(ds: xr.Dataset) -> xr.Dataset:
    return ds.assign_coords(time=ds["time"].values[::-1].copy())


def _tracks_nan(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    out["x"][:] = NAN
    out["z"][:] = NAN
    return out


def _tracks_outside(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    out["x"][:] = 5.0
    return out


_TRACKS_VALIDATE_BUG = ("granflow/tracks.py to_field/diffusion/peclet check only granflow_kind "
                        "and never validate the tracks: ")
BAD_TRACKS = [
    pytest.param(_tracks_mm, "units", id="x-in-mm"),
    pytest.param(_tracks_ms, "units", id="time-in-ms"),
    pytest.param(_tracks_dup, "duplicate", id="duplicate-ids"),
]


@pytest.mark.parametrize("method", sorted(TRACKS_METHODS))
@pytest.mark.parametrize(("mangle", "match"), BAD_TRACKS)
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_tracks_methods_reject_invalid_tracks(moving_tracks: xr.Dataset, method: str,
                                              mangle: Callable[[xr.Dataset], xr.Dataset],
                                              match: str) -> None:
    bad = mangle(moving_tracks)
    expect(lambda: TRACKS_METHODS[method](bad), match, exc=granflow.SchemaError)


@pytest.mark.parametrize("method", ["diffusion", "peclet"])
@pytest.mark.parametrize("mangle", [_tracks_nan, _tracks_outside], ids=["all-nan", "outside"])
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_diffusion_of_unusable_tracks_says_why(moving_tracks: xr.Dataset, method: str,
                                               mangle: Callable[[xr.Dataset], xr.Dataset]) -> None:
    expect(lambda: TRACKS_METHODS[method](mangle(moving_tracks)), "no particle segment",
           exc=granflow.SchemaError)


@pytest.mark.parametrize(
    ("mangle", "match"),
    [
        pytest.param(_tracks_reversed, "time.*increasing", id="frames-out-of-order"),
        pytest.param(_tracks_nan, "no .*(particle|sample|position)", id="all-nan"),
        pytest.param(_tracks_outside, "outside|no .*(particle|sample)", id="outside"),
    ],
)
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_to_field_of_unusable_tracks_says_why(moving_tracks: xr.Dataset,
                                              mangle: Callable[[xr.Dataset], xr.Dataset],
                                              match: str) -> None:
    expect(lambda: mangle(moving_tracks).granflow.to_field(), match, exc=granflow.SchemaError)
