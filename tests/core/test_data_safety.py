"""Data safety: atomic archives, interrupted runs, and reading in a fresh process.

* Writing over an existing archive is atomic: when the write fails mid-way the
  old file stays byte-identical and no temporary file is left; a reader in
  another process sees either the old or the new file, never a partial one.
* An interrupted ``granflow run`` (a backend raising mid-way, a
  ``KeyboardInterrupt``, a full disk) leaves the earlier result and scene file
  as they were (both new files or neither) and no temporary files behind.
* One Ctrl-C stops a large netCDF write at once (no deadlock in the
  library's lock); a full disk or a read-only directory is reported naming
  the target; temporary files of a killed writer go on the next write.
* A file written by this version reads back identically in a fresh process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from bad_input_helpers import break_netcdf_writes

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
    calls = break_netcdf_writes(monkeypatch, exc)
    with pytest.raises(type(exc)):
        granflow.to_netcdf(_build(1), path)
    monkeypatch.undo()
    assert len(calls) > 1  # it failed part-way, after writing data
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
    import pathlib, sys, granflow
    path, stop = sys.argv[1], pathlib.Path(sys.argv[2])
    seen = set()
    reads = 0
    while not stop.exists() or reads < 2:  # until the writer is done
        try:
            ds = granflow.open_dataset(path)
        except granflow.SchemaError as exc:
            print("BAD", exc, flush=True)
            sys.exit(1)
        seen.add(int(ds.attrs["tag"]))
        reads += 1
        if reads == 1:
            print("READY", flush=True)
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
    stop = tmp_path / "stop"  # the writer's "done" signal (a plain file, not a temp)
    reader = subprocess.Popen([sys.executable, "-c", READER, str(path), str(stop)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert reader.stdout is not None
        first = reader.stdout.readline()  # the reader has imported granflow and read once
        assert first.startswith("READY"), first + reader.stderr.read()
        for writes in range(1, 41):  # 40 renames into place while the reader reads
            granflow.to_netcdf(versions[writes % len(versions)], path)
        stop.touch()
        out, err = reader.communicate(timeout=120)
    finally:
        if reader.poll() is None:
            reader.kill()
    assert reader.returncode == 0, out + err
    assert out.startswith("OK"), out + err
    assert writes > 3
    assert _leftovers(tmp_path, {"live.nc", "stop"}) == []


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
    break_netcdf_writes(monkeypatch, exc)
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
    # both files or neither: the new result is not put in place without its scene
    _assert_earlier_intact(outdir, files)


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


# ------------------------------------------------------------------ Ctrl-C while writing
#: Writes a large archive (about 64 MB of values) over an old one. During its second
#: large library write (inside xarray's lock) another thread sends it a SIGINT, as a
#: Ctrl-C would; it prints how many values it had handed to the library by then.
CTRL_C_WRITER = BUILD + textwrap.dedent(
    """
    import os, signal, sys, threading, time
    from xarray.backends.netCDF4_ import NetCDF4ArrayWrapper

    d = 3e-3
    n = 100
    scene = granflow.Scene(granflow.Silo(30 * d, 5 * d, 60 * d), d, 3e-3)
    rng = np.random.default_rng(5)
    big = granflow.field_dataset(np.linspace(-15 * d, 15 * d, 200), np.linspace(0, 60 * d, 200),
                                 rng.random((n, 200, 200)), rng.random((n, 200, 200)),
                                 time=np.arange(n) * 0.01, scene=scene)
    writes, started = [], threading.Event()

    def ctrl_c():
        started.wait()
        time.sleep(0.05)  # the main thread is in the library's write by now
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=ctrl_c, daemon=True).start()
    original = NetCDF4ArrayWrapper.__setitem__

    def setitem(self, key, value):
        writes.append(np.size(value))
        if sum(w > 1000 for w in writes) == 2:
            started.set()
        original(self, key, value)  # no Python frame between its lock and the library

    NetCDF4ArrayWrapper.__setitem__ = setitem
    try:
        granflow.to_netcdf(big, sys.argv[1])
    except KeyboardInterrupt:
        print("interrupted", sum(writes), "of", 2 * big["v"].size, flush=True)
        sys.exit(130)
    print("finished", flush=True)
    """
)


def test_one_ctrl_c_stops_a_large_netcdf_write(tmp_path: Path) -> None:
    """One SIGINT mid-write: no deadlock in the library's lock, old file kept, no temp.

    ``Dataset.to_netcdf`` writes a variable in one library call; a SIGINT
    during it raised ``KeyboardInterrupt`` inside xarray's lock release (the
    first Python code after the call), and the store's close then waited for
    that lock forever (3 of 3 tries in the issue).
    """
    path = granflow.to_netcdf(_build(0), tmp_path / "archive.nc")
    before = path.read_bytes()
    child = subprocess.Popen([sys.executable, "-c", CTRL_C_WRITER, str(path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:  # a hang guard, not a timing assertion: a deadlock never returns
        out, err = child.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        child.kill()
        child.communicate()
        pytest.fail("the writer did not stop after one Ctrl-C (a deadlock)")
    assert child.returncode == 130, out + err
    done, _, total = out.split()[1:4]
    assert int(done) < int(total), out  # it stopped part-way
    assert "Traceback" not in err, err
    assert path.read_bytes() == before
    assert _leftovers(tmp_path, {path.name}) == []


def test_ctrl_c_is_held_back_only_inside_the_write(monkeypatch: pytest.MonkeyPatch,
                                                   old_archive: tuple[Path, bytes]) -> None:
    """In process: the interrupt is raised at the next block, the old file stays."""
    import signal

    from xarray.backends.netCDF4_ import NetCDF4ArrayWrapper

    path, before = old_archive
    original = NetCDF4ArrayWrapper.__setitem__
    calls: list[int] = []

    def setitem(self, key, value):  # type: ignore[no-untyped-def]
        calls.append(1)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGINT)  # arrives inside the library's lock
        original(self, key, value)

    monkeypatch.setattr(NetCDF4ArrayWrapper, "__setitem__", setitem)
    with pytest.raises(KeyboardInterrupt):
        granflow.to_netcdf(_build(1), path)
    monkeypatch.undo()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    assert path.read_bytes() == before
    assert _leftovers(path.parent, {path.name}) == []
    granflow.to_netcdf(_build(1), path)  # no lock is left held: the next write works
    assert granflow.open_dataset(path).identical(_build(1))


def test_blocks_cover_every_value_once_in_whole_chunks() -> None:
    from granflow.core.io import BLOCK_ELEMENTS, _blocks

    for shape, chunks in [((100, 200, 200), (1, 200, 200)), ((7, 5000), (3, 1024)),
                          ((3000, 700), (3000, 700)), ((10,), (10,))]:
        seen = np.zeros(shape, dtype=int)
        for block in _blocks(shape, chunks):
            seen[block] += 1
            sizes = [s.stop - s.start for s in block]
            for size, start, chunk, n in zip(sizes, [s.start for s in block], chunks, shape,
                                             strict=True):
                assert start % chunk == 0 and (size % chunk == 0 or start + size == n)
            assert np.prod(sizes) <= max(BLOCK_ELEMENTS, np.prod(chunks))
        assert (seen == 1).all(), (shape, chunks)


# ------------------------------------------------------------------ disk full
def _no_space(monkeypatch: pytest.MonkeyPatch) -> None:
    """The file system reports no free space (as it does after a failed write)."""
    import granflow.core._files as files

    monkeypatch.setattr(files, "_free_bytes", lambda directory: 0)


def test_disk_full_in_the_netcdf_library_is_named(monkeypatch: pytest.MonkeyPatch,
                                                  old_archive: tuple[Path, bytes]) -> None:
    """HDF5 reports a full disk as "NetCDF: HDF error" (a RuntimeError): say what it is."""
    import errno

    path, before = old_archive
    break_netcdf_writes(monkeypatch, RuntimeError("NetCDF: HDF error"))
    _no_space(monkeypatch)
    with pytest.raises(OSError, match=rf"^no space left writing {path}$") as info:
        granflow.to_netcdf(_build(1), path)
    monkeypatch.undo()
    assert isinstance(info.value, granflow.GranflowError) and info.value.errno == errno.ENOSPC
    assert info.value.filename == str(path)
    assert path.read_bytes() == before
    assert _leftovers(path.parent, {path.name}) == []


@pytest.mark.parametrize("where", ["write", "fsync"])
def test_disk_full_writing_text_names_the_target(monkeypatch: pytest.MonkeyPatch,
                                                 tmp_path: Path, where: str) -> None:
    import builtins
    import errno

    target = tmp_path / "scene.toml"
    target.write_text(SCENE_TOML)
    scene = granflow.Scene.from_toml(target).replace(tol=1e-2)

    def full(*args: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    if where == "fsync":
        monkeypatch.setattr(os, "fsync", full)
    else:
        real_open = builtins.open

        class Full:
            def __init__(self, fh):  # type: ignore[no-untyped-def]
                self.fh = fh

            def __enter__(self):  # type: ignore[no-untyped-def]
                return self

            def __exit__(self, *exc: object) -> None:
                self.fh.close()

            def write(self, data: bytes) -> int:
                self.fh.write(data[: len(data) // 2])
                full()
                return 0

        def opener(file, mode="r", *args, **kwargs):  # type: ignore[no-untyped-def]
            fh = real_open(file, mode, *args, **kwargs)
            return Full(fh) if "w" in mode and ".scene.toml." in str(file) else fh

        monkeypatch.setattr(builtins, "open", opener)
    with pytest.raises(OSError, match=rf"^no space left writing {target}$"):
        scene.to_toml(target)
    monkeypatch.undo()
    assert target.read_text() == SCENE_TOML
    assert _leftovers(tmp_path, {"scene.toml"}) == []


@pytest.mark.parametrize("full", ["result", "scene"])
@pytest.mark.parametrize("fresh", [False, True], ids=["over-earlier", "fresh-outdir"])
def test_run_on_a_full_disk_writes_both_files_or_neither(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    earlier_run: tuple[Path, dict[str, bytes]], full: str, fresh: bool,
) -> None:
    import errno

    outdir, files = earlier_run
    scene_file = outdir.parent / "scene.toml"
    if fresh:
        outdir = outdir.parent / "fresh"
        files = {}
    if full == "result":
        break_netcdf_writes(monkeypatch, RuntimeError("NetCDF: HDF error"))
        _no_space(monkeypatch)
    else:  # the result is written, then the disk is full
        def no_room(fd: int) -> None:
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(os, "fsync", no_room)
    rc = granflow.cli.main(["run", str(scene_file), "-m", "kinematic", "-o", str(outdir),
                            "-p", "b=0.005"])
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert rc == 1, err
    name = "result.nc" if full == "result" else "scene.toml"
    assert err == f"granflow: error: no space left writing {outdir / name}\n"
    if fresh:
        assert sorted(p.name for p in outdir.iterdir()) == []  # neither file
    else:
        _assert_earlier_intact(outdir, files)  # both old files, byte for byte


def test_a_failed_second_rename_puts_the_first_file_back(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    earlier_run: tuple[Path, dict[str, bytes]],
) -> None:
    """Both or neither even when the rename of the scene file fails after the result's."""
    import errno

    outdir, files = earlier_run
    real_replace = os.replace

    def replace(src: object, dst: object) -> None:
        if Path(str(dst)) == outdir / "scene.toml":
            raise PermissionError(errno.EACCES, "Permission denied", str(dst))
        real_replace(src, dst)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "replace", replace)
    rc = granflow.cli.main(["run", str(outdir / "scene.toml"), "-m", "kinematic",
                            "-o", str(outdir), "-p", "b=0.005"])
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert rc == 1, err
    assert err.startswith(f"granflow: error: cannot write {outdir / 'scene.toml'}: "), err
    _assert_earlier_intact(outdir, files)


def test_read_only_directory_names_the_target(monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str],
                                              tmp_path: Path) -> None:
    """The hidden temporary file is an implementation detail: errors name the target."""
    import errno
    import tempfile

    def refuse(*args: object, prefix: str = "", dir: object = None, **kw: object) -> None:
        raise PermissionError(errno.EACCES, "Permission denied", f"{dir}/{prefix}x1y2z3w4.tmp")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(PermissionError) as info:
        granflow.to_netcdf(_build(0), tmp_path / "archive.nc")
    assert str(info.value) == (f"cannot write {tmp_path / 'archive.nc'}: Permission denied "
                               "(is the directory read-only?)")
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE_TOML)
    rc = granflow.cli.main(["run", str(scene), "-m", "kinematic", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1
    assert err.startswith(f"granflow: error: cannot write {tmp_path / 'o' / 'result.nc'}: "), err
    assert ".tmp" not in err


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root writes into read-only directories")
def test_really_read_only_directory_names_the_target(tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(PermissionError, match=rf"^cannot write {folder / 'a.nc'}: "):
            granflow.to_netcdf(_build(0), folder / "a.nc")
    finally:
        folder.chmod(0o755)


# ------------------------------------------------------------------ stale temporary files
def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    return int(proc.stdout)


def _temp(folder: Path, name: str, age_s: float) -> Path:
    path = folder / name
    path.write_bytes(b"\x89HDF partial")
    then = path.stat().st_mtime - age_s  # aged from its own write time: no clock read
    os.utime(path, (then, then))
    return path


def test_stale_temps_are_removed_on_the_next_write(old_archive: tuple[Path, bytes]) -> None:
    from granflow.core import _files

    path, _ = old_archive
    folder, host = path.parent, _files._HOST
    dead, alive = _dead_pid(), os.getppid()
    other_host = "000000" if host != "000000" else "111111"
    stale = [
        _temp(folder, f".archive.nc.{dead}-{host}.abcd1234.tmp", 30),  # its writer is gone
        _temp(folder, ".archive.nc.k2j4h5g6.tmp", 2 * 3600),  # an old one without a pid
        _temp(folder, f".archive.nc.{alive}-{other_host}.q1w2e3r4.tmp", 2 * 3600),
    ]
    kept = [
        _temp(folder, f".archive.nc.{alive}-{host}.zxcv5678.tmp", 2 * 3600),  # a live writer's
        _temp(folder, f".archive.nc.{dead}-{host}.fresh123.tmp", 1),  # just written
        _temp(folder, ".archive.nc.k2j4h5g7.tmp", 60),  # recent, writer unknown
        _temp(folder, f".archive.nc.{dead}-{other_host}.asdf1234.tmp", 60),  # another machine
        _temp(folder, f".other.nc.{dead}-{host}.abcd1234.tmp", 30),  # another target's
        _temp(folder, ".archive.nc.notes", 2 * 3600),  # not our pattern
        _temp(folder, "archive.nc.abcd1234.tmp", 2 * 3600),  # not hidden: not ours
    ]
    granflow.to_netcdf(_build(1), path)
    assert [p.name for p in stale if p.exists()] == []
    assert [p.name for p in kept if not p.exists()] == []
    removed = _files.remove_stale_temps(folder)  # a whole store: every target's stale temps
    assert [p.name for p in removed] == [kept[4].name]


KILLED_WRITER = CTRL_C_WRITER.replace(
    "os.kill(os.getpid(), signal.SIGINT)", 'print("writing", flush=True)')


def test_temp_of_a_killed_writer_is_removed_by_the_next_write(tmp_path: Path) -> None:
    import signal

    path = granflow.to_netcdf(_build(0), tmp_path / "archive.nc")
    child = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "writing"
        child.send_signal(signal.SIGKILL)
        child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    left = _leftovers(tmp_path, {path.name})
    assert len(left) == 1 and left[0].startswith(f".archive.nc.{child.pid}-"), left
    temp = tmp_path / left[0]
    then = temp.stat().st_mtime - 30  # older than the guard against a pid-namespace neighbour
    os.utime(temp, (then, then))
    granflow.to_netcdf(_build(1), path)
    assert _leftovers(tmp_path, {path.name}) == []
