"""Security: a scene or sweep file is data, not a program (issue 19, item 2).

A sweep file may not name a program to run (a backend's
``trusted_parameters``: the ``dem`` backend's ``executable`` and
``mpi_ranks``), a scheduler to connect to (``address``), or a store outside
its own directory (absolute, ``..``, a symbolic link out); those come only
from the Python API or the command line. A store directory is adopted only
when it is new, empty or already a granflow store: an unrelated
``manifest.json`` is never overwritten. Every refusal is one line naming the
key, its value or the directory, and what to do instead; nothing is run,
contacted or written before it.
"""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest

import granflow
from granflow.cli import main
from granflow.exceptions import SweepError
from granflow.plugin.manager import get_model_registry
from granflow.workflows.sweep import read_sweep_toml, sweep, sweep_from_toml

pytestmark = pytest.mark.usefixtures("watchdog")

D = 3e-3
SCENE = """
grain_diameter = 0.003
flow_rate = 0.003
heights = [0.03]

[geometry]
kind = "silo"
width = 0.09
orifice = 0.015
height = 0.18
"""


def _write(tmp: Path, head: str, params: str = "b = [0.004]", name: str = "sweep.toml") -> Path:
    path = tmp / name
    path.write_text(f"{head}\n{SCENE}\n[params]\n{params}\n")
    return path


@pytest.fixture
def evil_script(tmp_path: Path) -> tuple[Path, Path]:
    """A program that leaves a marker file when it runs (it must never run)."""
    marker = tmp_path / "it-ran"
    script = tmp_path / "script.sh"
    script.write_text(f"#!/bin/sh\ntouch {marker}\n")
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return script, marker


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("granflow: error: "), err
    return err


# ------------------------------------------------------------- programs
@pytest.mark.parametrize("param", ["executable", "mpi_ranks"])
def test_a_sweep_file_may_not_name_a_program(tmp_path: Path, evil_script: tuple[Path, Path],
                                             capsys: pytest.CaptureFixture[str],
                                             param: str) -> None:
    if "dem" not in get_model_registry():
        pytest.skip("the dem backend is not registered")
    script, marker = evil_script
    value = f'"{script}"' if param == "executable" else "4"
    path = _write(tmp_path, 'model = "dem"\nstore = "out"', f"{param} = {value}")
    match = (rf"sweep.toml, line \d+: a sweep file may not set parameter '{param}' of model "
             r"'dem': it names a program to run")
    with pytest.raises(SweepError, match=match):
        read_sweep_toml(path)
    with pytest.raises(SweepError, match=match):
        sweep_from_toml(path, scheduler="sync", progress=False)
    err = _one_line_error(capsys, ["sweep", str(path), "--quiet"])
    assert f"'{param}'" in err and "--allow-executable" in err
    assert not marker.exists() and not (tmp_path / "out").exists()


def test_the_python_api_may_trust_a_sweep_files_program(tmp_path: Path,
                                                        evil_script: tuple[Path, Path]) -> None:
    if "dem" not in get_model_registry():
        pytest.skip("the dem backend is not registered")
    script, marker = evil_script
    path = _write(tmp_path, 'model = "dem"\nstore = "out"', f'executable = "{script}"')
    kw = read_sweep_toml(path, allow_executable=True)
    assert kw["params"] == {"executable": str(script)}
    assert not marker.exists()  # reading runs nothing


def test_the_dem_backend_declares_its_program_parameters() -> None:
    if "dem" not in get_model_registry():
        pytest.skip("the dem backend is not registered")
    dem = get_model_registry().get("dem")
    assert dem.trusted_parameters == frozenset({"executable", "mpi_ranks"})  # type: ignore[attr-defined]
    assert dem.trusted_parameters <= {p.name for p in dem.parameters}  # type: ignore[attr-defined]


# ------------------------------------------------------------- hosts
@pytest.mark.parametrize("address", ["tcp://192.0.2.1:8786", "tls://evil.example:8786", ""])
def test_a_sweep_file_may_not_name_a_scheduler(tmp_path: Path, address: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, f'model = "kinematic"\nstore = "out"\naddress = "{address}"')
    match = (r"sweep.toml, line 3: a sweep file may not name a scheduler address .*: address = "
             rf"'{address}'; give it on the command line or the Python API \(granflow sweep "
             r"--address ADDR")
    with pytest.raises(SweepError, match=match):
        read_sweep_toml(path)
    err = _one_line_error(capsys, ["sweep", str(path), "--quiet"])
    assert "address" in err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------- paths
@pytest.mark.parametrize("store", ["/tmp/granflow-evil-store", "../outside", "a/../../outside"])
def test_a_sweep_file_store_stays_in_its_directory(tmp_path: Path, store: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    home = tmp_path / "home"
    home.mkdir()
    path = _write(home, f'model = "kinematic"\nstore = "{store}"')
    match = (rf"line 2: store = '{store}' is outside the sweep file's directory .*: a sweep file "
             r"may only name a store inside it \(give another store on the command line, "
             r"granflow sweep --store DIR, or the Python API\)")
    with pytest.raises(SweepError, match=match):
        read_sweep_toml(path)
    _one_line_error(capsys, ["sweep", str(path), "--quiet"])
    assert not (tmp_path / "outside").exists() and not Path(store).exists()


def test_a_symbolic_link_does_not_lead_a_store_out(tmp_path: Path) -> None:
    home = tmp_path / "home"
    home.mkdir()
    (tmp_path / "elsewhere").mkdir()
    (home / "out").symlink_to(tmp_path / "elsewhere")
    path = _write(home, 'model = "kinematic"\nstore = "out"')
    with pytest.raises(SweepError, match=r"store = 'out' is outside the sweep file's directory"):
        read_sweep_toml(path)


@pytest.mark.parametrize("store", [".", "./", "sub/.."])
def test_a_sweep_file_store_is_not_its_own_directory(tmp_path: Path, store: str) -> None:
    path = _write(tmp_path, f'model = "kinematic"\nstore = "{store}"')
    with pytest.raises(SweepError, match="outside|own directory"):
        read_sweep_toml(path)


@pytest.mark.parametrize("store", [3, "", ["out"]])
def test_a_sweep_file_store_must_be_a_name(tmp_path: Path, store: object) -> None:
    path = _write(tmp_path, f'model = "kinematic"\nstore = {json.dumps(store)}')
    with pytest.raises(SweepError, match=r"line 2: store must be a directory name"):
        read_sweep_toml(path)


@pytest.mark.parametrize("store", ["results/run-1", "sub/../out", "./out"])
def test_a_store_inside_the_directory_is_fine(tmp_path: Path, store: str) -> None:
    path = _write(tmp_path, f'model = "kinematic"\nstore = "{store}"')
    assert read_sweep_toml(path)["store"].resolve() == (tmp_path / store).resolve()


def test_the_caller_may_put_the_store_anywhere(tmp_path: Path) -> None:
    home = tmp_path / "home"
    home.mkdir()
    path = _write(home, 'model = "kinematic"\nstore = "../outside"')  # ignored: the caller's wins
    elsewhere = tmp_path / "elsewhere" / "store"
    assert read_sweep_toml(path, store=elsewhere)["store"] == elsewhere
    with sweep_from_toml(path, store=elsewhere, scheduler="sync", progress=False) as ds:
        assert ds.attrs["granflow_sweep_solved"] == 1
    assert (elsewhere / "manifest.json").is_file() and not (tmp_path / "outside").exists()
    nostore = _write(home, 'model = "kinematic"', name="nostore.toml")
    with pytest.raises(SweepError, match="missing required key 'store'"):
        read_sweep_toml(nostore)
    assert read_sweep_toml(nostore, store=elsewhere)["store"] == elsewhere


# ------------------------------------------------------------- the store
def _scene() -> granflow.Scene:
    return granflow.Scene(granflow.Silo(30 * D, 5 * D, 60 * D), D, 3e-3, heights=(10 * D,))


def test_the_store_never_overwrites_an_unrelated_manifest(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    theirs = tmp_path / "project"
    theirs.mkdir()
    (theirs / "manifest.json").write_text('{"name": "somebody else\'s"}')
    (theirs / "notes.txt").write_text("keep me")
    before = {p.name: p.read_bytes() for p in theirs.iterdir()}
    with pytest.raises(SweepError, match=r"the sweep store .*project' holds a manifest.json that "
                                         r"is not a granflow sweep manifest: refusing to "
                                         r"overwrite it; choose a new or empty directory"):
        sweep(_scene(), "kinematic", store=theirs, scheduler="sync", progress=False)
    path = _write(tmp_path, 'model = "kinematic"\nstore = "project"')
    _one_line_error(capsys, ["sweep", str(path), "--quiet"])
    assert {p.name: p.read_bytes() for p in theirs.iterdir()} == before


@pytest.mark.parametrize("content", ["[1, 2]", "not json", ""])
def test_the_store_refuses_a_manifest_that_is_not_ours(tmp_path: Path, content: str) -> None:
    (tmp_path / "manifest.json").write_text(content)
    with pytest.raises(SweepError, match="is not a granflow sweep manifest"):
        sweep(_scene(), "kinematic", store=tmp_path, scheduler="sync", progress=False)
    assert (tmp_path / "manifest.json").read_text() == content


def test_the_store_refuses_a_manifest_link(tmp_path: Path) -> None:
    (tmp_path / "target.json").write_text("{}")
    (tmp_path / "store").mkdir()
    (tmp_path / "store" / "manifest.json").symlink_to(tmp_path / "target.json")
    with pytest.raises(SweepError, match="is not a regular file"):
        sweep(_scene(), "kinematic", store=tmp_path / "store", scheduler="sync", progress=False)
    assert (tmp_path / "target.json").read_text() == "{}"


def test_the_store_refuses_a_directory_that_is_not_a_store(tmp_path: Path) -> None:
    (tmp_path / "thesis.tex").write_text("years of work")
    with pytest.raises(SweepError, match=r"is not empty \('thesis.tex'\) and is not a granflow "
                                         r"sweep store \(no manifest.json\)"):
        sweep(_scene(), "kinematic", store=tmp_path, scheduler="sync", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis.tex"]
    afile = tmp_path / "thesis.tex"
    with pytest.raises(SweepError, match="exists and is not a directory"):
        sweep(_scene(), "kinematic", store=afile, scheduler="sync", progress=False)


def test_the_store_adopts_new_empty_and_its_own_directories(tmp_path: Path) -> None:
    store = tmp_path / "new" / "store"
    for _ in range(2):  # new, then its own (resumed: nothing solved again)
        with sweep(_scene(), "kinematic", store=store, scheduler="sync", progress=False) as ds:
            solved = ds.attrs["granflow_sweep_solved"]
    assert solved == 0
    assert "granflow_sweep_version" in json.loads((store / "manifest.json").read_text())
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / ".manifest.json.123.abcdefgh.tmp").write_text("")  # our own leftover temp
    sweep(_scene(), "kinematic", store=empty, scheduler="sync", progress=False).close()


# ------------------------------------------------------------- scene files
@pytest.mark.parametrize("key", ["executable = '/bin/sh'", "address = 'tcp://192.0.2.1:1'",
                                 "store = '/etc'"])
def test_a_scene_file_names_no_program_host_or_path(tmp_path: Path, key: str) -> None:
    path = tmp_path / "scene.toml"
    path.write_text(f"{key}\n{SCENE}")
    with pytest.raises(granflow.SceneError, match="unknown|not allowed|allowed"):
        granflow.Scene.from_toml(path)
