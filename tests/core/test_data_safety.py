"""Data safety: atomic archives, interrupted runs, and reading in a fresh process.

* Writing over an existing archive is atomic: when the write fails mid-way the
  old file stays byte-identical and no temporary file is left; a reader in
  another process sees either the old or the new file, never a partial one.
* An interrupted ``granflow run`` (a backend raising mid-way, or
  ``KeyboardInterrupt``) leaves every earlier result readable and no
  temporary files behind.
* A file written by this version reads back identically in a fresh process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import granflow
import granflow.cli

D = 3e-3

SCENE_TOML = """\
grain_diameter = 0.003
flow_rate = 0.003
heights = [0.015, 0.03]

[geometry]
kind = "silo"
width = 0.09
orifice = 0.015
height = 0.18
"""

#: Builds the same dataset, bit for bit, in any process (no clocks, no randomness).
BUILD = textwrap.dedent(
    """
    import numpy as np, xarray as xr, granflow

    def build(tag=0):
        d = 3e-3
        scene = granflow.Scene(granflow.Hopper(30 * d, 6 * d, 45.0, 60 * d, depth=8 * d), d,
                               3e-3, heights=(5 * d, 10 * d),
                               observables=("velocity", "stream_function"))
        x = np.linspace(-15 * d, 15 * d, 7)
        z = np.array([5 * d, 10 * d])
        v = np.outer([1.0, 0.5], np.exp(-x**2 / (8 * d) ** 2)) * (1 + tag)
        v[0, 0] = np.nan
        porosity = xr.DataArray(np.linspace(0, 1, 14, dtype=np.float32).reshape(2, 7),
                                dims=("z", "x"), attrs={"units": "1", "flag": np.int8(3)})
        ds = granflow.field_dataset(x, z, v, 0.1 * v, scene=scene, porosity=porosity,
                                    count=np.arange(14, dtype=np.int32).reshape(2, 7))
        ds.attrs.update(tag=tag, user_bool=True, user_none=None, user_list=[1, "a"],
                        user_tuple=(1.5, "b"), user_dict={"k": [1, 2]},
                        user_array=np.array([[1, 2], [3, 4]], dtype=np.int16),
                        user_nan=float("nan"), user_f32=np.float32(2.5),
                        user_text="\\u00e9t\\u00e9")
        return ds
    """
)


def _build(tag: int = 0) -> xr.Dataset:
    namespace: dict[str, object] = {}
    exec(BUILD, namespace)  # noqa: S102 - our own fixed source, shared with subprocesses
    return namespace["build"](tag)  # type: ignore[operator]


def _leftovers(directory: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name not in keep)


# ------------------------------------------------------------------ atomic overwrite
@pytest.fixture
def old_archive(tmp_path: Path) -> tuple[Path, bytes]:
    path = granflow.to_netcdf(_build(0), tmp_path / "archive.nc")
    return path, path.read_bytes()


def _partial_then(exc: BaseException):  # type: ignore[no-untyped-def]
    """A stand-in for ``Dataset.to_netcdf`` that writes half a file, then raises."""
    original = xr.Dataset.to_netcdf

    def to_netcdf(self, path, *args, **kwargs):  # type: ignore[no-untyped-def]
        original(self, path, *args, **kwargs)
        data = Path(path).read_bytes()
        Path(path).write_bytes(data[: len(data) // 2])
        raise exc

    return to_netcdf


@pytest.mark.parametrize(
    "exc",
    [OSError(28, "No space left on device"), RuntimeError("NetCDF: HDF error"),
     KeyboardInterrupt()],
    ids=["ENOSPC", "HDF-error", "KeyboardInterrupt"],
)
def test_failed_overwrite_keeps_the_old_file(monkeypatch: pytest.MonkeyPatch,
                                             old_archive: tuple[Path, bytes],
                                             exc: BaseException) -> None:
    path, before = old_archive
    monkeypatch.setattr(xr.Dataset, "to_netcdf", _partial_then(exc))
    with pytest.raises(type(exc)):
        granflow.to_netcdf(_build(1), path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert _leftovers(path.parent, {path.name}) == []
    assert granflow.open_dataset(path).identical(_build(0))


def test_failed_rename_keeps_the_old_file(monkeypatch: pytest.MonkeyPatch,
                                          old_archive: tuple[Path, bytes]) -> None:
    path, before = old_archive

    def refuse(src: object, dst: object) -> None:
        raise PermissionError(13, "Permission denied", str(dst))

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(PermissionError):
        granflow.to_netcdf(_build(1), path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert _leftovers(path.parent, {path.name}) == []


def test_invalid_dataset_never_touches_the_old_file(old_archive: tuple[Path, bytes]) -> None:
    path, before = old_archive
    bad = _build(1)
    bad["v"].attrs["units"] = "cm s-1"
    with pytest.raises(granflow.SchemaError, match="units"):
        granflow.to_netcdf(bad, path)
    assert path.read_bytes() == before
    assert _leftovers(path.parent, {path.name}) == []


def test_scene_toml_overwrite_is_atomic(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    target = tmp_path / "scene.toml"
    target.write_text(SCENE_TOML)
    scene = granflow.Scene.from_toml(target).replace(tol=1e-2)

    def boom(fd: int) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="Input/output"):
        scene.to_toml(target)
    monkeypatch.undo()
    assert target.read_text() == SCENE_TOML
    assert _leftovers(tmp_path, {"scene.toml"}) == []


READER = textwrap.dedent(
    """
    import sys, time, granflow
    path, deadline = sys.argv[1], time.time() + float(sys.argv[2])
    seen = set()
    reads = 0
    while time.time() < deadline:
        try:
            ds = granflow.open_dataset(path)
        except granflow.SchemaError as exc:
            print("BAD", exc, flush=True)
            sys.exit(1)
        seen.add(int(ds.attrs["tag"]))
        reads += 1
    print("OK", reads, sorted(seen), flush=True)
    """
)


_RACE_BUG = (
    "BUG: granflow/io.py _check_header stats the path (path.stat().st_size) and then opens it "
    "again by name (open(path)) and xarray opens it a third time: when a writer renames a new "
    "version into place between the calls, a reader compares the old file's size with the new "
    "file's HDF5 end-of-file address and reports \"the file is truncated (30512 bytes, its header "
    "says 30518)\" for two complete files (fix: fstat the one open file descriptor)")


def test_reader_in_another_process_sees_old_or_new(tmp_path: Path) -> None:
    path = granflow.to_netcdf(_build(0), tmp_path / "live.nc")
    versions = [_build(tag) for tag in range(1, 4)]
    reader = subprocess.Popen([sys.executable, "-c", READER, str(path), "4"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(1.0)  # let the reader import granflow and start reading
        deadline = time.time() + 2.5
        writes = 0
        while time.time() < deadline:
            granflow.to_netcdf(versions[writes % len(versions)], path)
            writes += 1
        out, err = reader.communicate(timeout=60)
    finally:
        if reader.poll() is None:
            reader.kill()
    assert reader.returncode == 0, out + err
    assert out.startswith("OK"), out + err
    assert writes > 3
    assert _leftovers(tmp_path, {"live.nc"}) == []


def test_replacing_the_file_between_header_check_and_open_is_harmless(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
) -> None:
    import builtins

    import granflow.core.io

    path = granflow.to_netcdf(_build(0), tmp_path / "live.nc")
    newer = granflow.to_netcdf(_build(1), tmp_path / "newer.nc")  # a different size
    assert newer.stat().st_size != path.stat().st_size
    done = []

    def open_after_a_writer_replaced_it(file, *args, **kwargs):  # type: ignore[no-untyped-def]
        if not done and Path(file) == path:
            done.append(True)
            os.replace(newer, path)  # the concurrent writer's atomic rename
        return builtins.open(file, *args, **kwargs)

    monkeypatch.setattr(granflow.core.io, "open", open_after_a_writer_replaced_it, raising=False)
    ds = granflow.open_dataset(path)
    assert done and ds.identical(_build(1))


# ------------------------------------------------------------------ interrupted runs
@pytest.fixture
def earlier_run(tmp_path: Path) -> tuple[Path, dict[str, bytes]]:
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE_TOML)
    outdir = tmp_path / "out"
    assert granflow.cli.main(["run", str(scene), "-m", "kinematic", "-o", str(outdir), "-q"]) == 0
    files = {p.name: p.read_bytes() for p in outdir.iterdir()}
    assert {"result.nc", "scene.toml"} <= set(files)
    return outdir, files


def _assert_earlier_intact(outdir: Path, files: dict[str, bytes]) -> None:
    assert sorted(p.name for p in outdir.iterdir()) == sorted(files), "leftover files"
    for name, data in files.items():
        assert (outdir / name).read_bytes() == data, name
    granflow.open_dataset(outdir / "result.nc")
    granflow.Scene.from_toml(outdir / "scene.toml")


@pytest.mark.parametrize(
    ("exc", "status"),
    [(RuntimeError("kernel exploded at step 17"), 3), (KeyboardInterrupt(), 130),
     (MemoryError(), 3), (granflow.ToleranceError("tol = 1e-9 cannot be met"), 1)],
    ids=["RuntimeError", "KeyboardInterrupt", "MemoryError", "ToleranceError"],
)
def test_backend_failing_mid_run_leaves_earlier_results(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    earlier_run: tuple[Path, dict[str, bytes]], exc: BaseException, status: int,
) -> None:
    outdir, files = earlier_run
    backend = type(granflow.models()["kinematic"])
    original = backend.solve

    def solve_then_fail(self, scene, /, **params):  # type: ignore[no-untyped-def]
        original(self, scene, **params)  # do the work, then die before returning
        raise exc

    monkeypatch.setattr(backend, "solve", solve_then_fail)
    rc = granflow.cli.main(["run", str(outdir / "scene.toml"), "-m", "kinematic",
                            "-o", str(outdir)])
    err = capsys.readouterr().err
    assert rc == status, err
    assert err.startswith("granflow: error: ") and "Traceback" not in err
    _assert_earlier_intact(outdir, files)


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), OSError(28, "No space left on device")],
                         ids=["KeyboardInterrupt", "ENOSPC"])
def test_interrupt_while_writing_the_result_leaves_earlier_results(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    earlier_run: tuple[Path, dict[str, bytes]], exc: BaseException,
) -> None:
    outdir, files = earlier_run
    monkeypatch.setattr(xr.Dataset, "to_netcdf", _partial_then(exc))
    rc = granflow.cli.main(["run", str(outdir / "scene.toml"), "-m", "kinematic",
                            "-o", str(outdir), "-p", "b=0.005"])
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert rc in (1, 130), err
    assert err.strip().count("\n") == 0 and err.startswith("granflow: error: ")
    _assert_earlier_intact(outdir, files)


def test_interrupt_while_writing_the_scene_leaves_readable_files(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    earlier_run: tuple[Path, dict[str, bytes]],
) -> None:
    outdir, files = earlier_run
    scene_cls = granflow.Scene

    def interrupted(self, path):  # type: ignore[no-untyped-def]
        raise KeyboardInterrupt

    monkeypatch.setattr(scene_cls, "to_toml", interrupted)
    rc = granflow.cli.main(["run", str(outdir / "scene.toml"), "-m", "kinematic",
                            "-o", str(outdir), "-p", "b=0.005"])
    monkeypatch.undo()
    capsys.readouterr()
    assert rc == 130
    # the new result may already be in place, but every file is whole and readable
    assert sorted(p.name for p in outdir.iterdir()) == sorted(files)
    granflow.open_dataset(outdir / "result.nc")
    assert (outdir / "scene.toml").read_bytes() == files["scene.toml"]


# ------------------------------------------------------------------ fresh process
WRITE = BUILD + textwrap.dedent(
    """
    import sys
    granflow.to_netcdf(build(int(sys.argv[2])), sys.argv[1])
    """
)
READ = BUILD + textwrap.dedent(
    """
    import sys
    back = granflow.open_dataset(sys.argv[1])
    want = build(int(sys.argv[2]))
    assert back.identical(want), "not identical"
    for k in want.attrs:
        assert type(back.attrs[k]) is type(want.attrs[k]), k
    print("identical")
    """
)


def test_file_reads_back_identically_in_a_fresh_process(tmp_path: Path) -> None:
    path = tmp_path / "fresh.nc"
    env = {**os.environ, "GRANFLOW_STRICT_PLUGINS": "1"}
    subprocess.run([sys.executable, "-c", WRITE, str(path), "2"], check=True, env=env, timeout=120)
    read = subprocess.run([sys.executable, "-c", READ, str(path), "2"], capture_output=True,
                          text=True, env=env, timeout=120, check=False)
    assert read.returncode == 0, read.stderr
    assert read.stdout.strip() == "identical"
    assert granflow.open_dataset(path).identical(_build(2))  # and in this process too
    assert _leftovers(tmp_path, {"fresh.nc"}) == []


def test_solved_result_reads_back_identically_in_a_fresh_process(tmp_path: Path) -> None:
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE_TOML)
    outdir = tmp_path / "out"
    env = {**os.environ, "GRANFLOW_STRICT_PLUGINS": "1"}
    subprocess.run([sys.executable, "-m", "granflow", "run", str(scene), "-m", "kinematic", "-o",
                    str(outdir), "-q"], check=True, env=env, timeout=120)
    here = granflow.open_dataset(outdir / "result.nc")
    code = textwrap.dedent(
        f"""
        import granflow, numpy as np
        ds = granflow.open_dataset({str(outdir / 'result.nc')!r})
        print(float(np.nansum(ds['v'].values)).hex(), ds.attrs['granflow_model'],
              ds.attrs['history'].count(chr(10)))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=120, check=True).stdout.split()
    assert out[0] == float(np.nansum(here["v"].values)).hex()
    assert out[1] == "kinematic" and int(out[2]) == here.attrs["history"].count("\n")


# ------------------------------------------------------------------ interrupted sweep
@pytest.mark.parametrize("exc", [RuntimeError("backend died"), KeyboardInterrupt()],
                         ids=["RuntimeError", "KeyboardInterrupt"])
def test_interrupted_sweep_keeps_earlier_results(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                 exc: BaseException) -> None:
    import importlib
    import json

    try:
        sweep_mod = importlib.import_module("granflow.workflows.sweep")
    except ImportError:
        pytest.skip("granflow.sweep does not exist")
    scene_path = tmp_path / "scene.toml"
    scene_path.write_text(SCENE_TOML)
    scene = granflow.Scene.from_toml(scene_path).replace(tol=1e-2)
    store = tmp_path / "store"
    first = [0.002, 0.003, 0.004]
    sweep_mod.sweep(scene, "kinematic", params={"b": first}, store=store, scheduler="sync",
                    progress=False).close()
    earlier = {p.name: p.read_bytes() for p in store.glob("task-*.nc")}
    assert len(earlier) == 3

    backend = type(granflow.models()["kinematic"])
    original = backend.solve

    def flaky(self, scene, /, **params):  # type: ignore[no-untyped-def]
        if params.get("b") == 0.006:
            raise exc
        return original(self, scene, **params)

    monkeypatch.setattr(backend, "solve", flaky)
    with pytest.raises((granflow.GranflowError, KeyboardInterrupt, RuntimeError)):
        sweep_mod.sweep(scene, "kinematic", params={"b": [*first, 0.005, 0.006, 0.007]},
                        store=store, scheduler="sync", progress=False, retries=0)
    monkeypatch.undo()
    for name, data in earlier.items():
        assert (store / name).read_bytes() == data, name
        granflow.open_dataset(store / name)
    assert not [p.name for p in store.iterdir()
                if p.name.endswith(".tmp") or p.name.startswith(".")]
    if (store / sweep_mod.MANIFEST).exists():
        json.loads((store / sweep_mod.MANIFEST).read_text())  # whole, parseable
    # and the sweep resumes: only the missing tasks are solved
    ds = sweep_mod.sweep(scene, "kinematic", params={"b": [*first, 0.005, 0.006, 0.007]},
                         store=store, scheduler="sync", progress=False)
    try:
        assert ds.sizes["b"] == 6
        assert int(ds.attrs["granflow_sweep_skipped"]) >= 3
    finally:
        ds.close()
    for name, data in earlier.items():
        assert (store / name).read_bytes() == data, name


def test_new_files_get_the_umask_permissions_and_old_ones_keep_theirs(tmp_path: Path) -> None:
    from granflow.core._files import atomic_write_bytes

    mask = os.umask(0o027)
    try:
        new = atomic_write_bytes(tmp_path / "new.bin", b"x")
        assert new.stat().st_mode & 0o777 == 0o640  # as open() would give, not mkstemp's 0600
    finally:
        os.umask(mask)
    old = tmp_path / "old.bin"
    old.write_bytes(b"a")
    old.chmod(0o604)
    atomic_write_bytes(old, b"b")
    assert old.read_bytes() == b"b" and old.stat().st_mode & 0o777 == 0o604
