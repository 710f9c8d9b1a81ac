"""The ``granflow`` command line: models, validate, run, study, and its error rules.

Most tests call :func:`granflow.cli.main` in-process. Runs use the example
``toy`` backend (``examples/third_party_plugin``) registered for the test in
a registry with the built-ins blocked, so they do not depend on them; a few
tests go through a subprocess to check what a user sees (one error line, no
traceback unless ``--debug``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
import xarray as xr

import granflow
from granflow import cli
from granflow.plugin.manager import BUILTIN_PLUGINS, get_model_registry, refresh_models

ROOT = Path(__file__).resolve().parents[2]
TOY_SRC = ROOT / "examples" / "third_party_plugin" / "src"

GOOD_SCENE = """\
# the paper's silo, hand-written
grain_diameter = 0.003
flow_rate = 0.0047
heights = [0.0273, 0.0873]

[geometry]
kind = "silo"
width = 0.2
orifice = 0.016
height = 0.9
"""


# ------------------------------------------------------------------ fixtures
def _register(cls: type[granflow.ModelBackend]) -> None:
    registry = get_model_registry()
    registry.current_provider = f"test ({cls.__module__})"
    try:
        registry.add(cls)
    finally:
        registry.current_provider = "<unknown plugin>"


@pytest.fixture
def toy_only(monkeypatch: pytest.MonkeyPatch) -> Iterator[type[granflow.ModelBackend]]:
    """A registry holding only the example ``toy`` backend (built-ins blocked)."""
    monkeypatch.syspath_prepend(str(TOY_SRC))
    from granflow_toy.model import ToyModel

    monkeypatch.setenv("GRANFLOW_BLOCK_PLUGINS", ",".join(BUILTIN_PLUGINS))
    refresh_models()
    _register(ToyModel)
    yield ToyModel
    refresh_models()


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("granflow: error: "), err
    assert "Traceback" not in err
    return lines[0]


def _field_file(path: Path) -> Path:
    scene = granflow.scenes.choi2005()
    x = np.linspace(-0.1, 0.1, 21)
    z = np.array([0.0273, 0.0873])
    v = np.ones((2, 21)) * scene.plug_speed
    ds = granflow.field_dataset(x, z, v, np.zeros_like(v), scene=scene)
    return granflow.to_netcdf(ds, path)


# ------------------------------------------------------------ help, version
def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "--version")
    assert code == 0
    assert out.strip() == f"granflow {granflow.__version__}"


@pytest.mark.parametrize("command", ["models", "validate", "run"])
def test_help_of_each_subcommand(capsys: pytest.CaptureFixture[str], command: str) -> None:
    code, out, _ = run(capsys, command, "--help")
    assert code == 0
    assert out.startswith(f"usage: granflow {command}")


def test_no_command_prints_help_and_fails(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys)
    assert code == 2
    assert "usage: granflow" in err


def test_unknown_option_is_one_usage_line(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "run", "--no-such-option")
    assert code == 2
    assert "--no-such-option" in one_error_line(err)


# -------------------------------------------------------------------- models
def test_models_lists_backend_parameters_units_and_provider(
    capsys: pytest.CaptureFixture[str], toy_only: type
) -> None:
    code, out, err = run(capsys, "models")
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("toy: point-source similarity solution")
    assert "status:      available" in out
    assert "observables: stream_function, velocity" in out
    assert "geometries:  silo" in out
    assert f"provider:    test ({toy_only.__module__})" in out
    (b_row,) = [line for line in lines if line.strip().startswith("b ")]
    assert b_row.split()[:3] == ["b", "m", "(derived)"]
    assert "float > 0 m" in b_row


def test_models_json(capsys: pytest.CaptureFixture[str], toy_only: type) -> None:
    import json

    code, out, _ = run(capsys, "models", "--json")
    assert code == 0
    (row,) = json.loads(out)
    assert row["name"] == "toy"
    assert row["available"] is True
    assert row["parameters"] == [
        {
            "name": "b",
            "units": "m",
            "default": None,
            "allowed": "float > 0 m",
            "description": "diffusion length (default 1.3 grain diameters)",
        }
    ]


def test_models_shows_why_a_backend_is_unavailable(
    capsys: pytest.CaptureFixture[str], toy_only: type
) -> None:
    class Needy(toy_only):  # type: ignore[misc, valid-type]
        name: ClassVar[str] = "needy"
        requires: ClassVar[tuple[str, ...]] = ("granflow_no_such_module_xyz",)
        install_hint: ClassVar[str] = "pip install granflow-needy[extra]"

    _register(Needy)
    code, out, _ = run(capsys, "models")
    assert code == 0
    block = ("\n" + out).split("\nneedy")[1].split("\n\n")[0]
    assert "unavailable: model 'needy' needs granflow_no_such_module_xyz" in block
    assert "pip install granflow-needy[extra]" in block


def test_models_with_nothing_registered(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("GRANFLOW_DISABLE_PLUGIN_AUTOLOAD", "1")
    monkeypatch.setenv("GRANFLOW_BLOCK_PLUGINS", ",".join(BUILTIN_PLUGINS))
    refresh_models()
    try:
        code, out, _ = run(capsys, "models")
    finally:
        refresh_models()
    assert code == 0
    assert "no model backends are registered" in out


# ------------------------------------------------------------------ validate
def test_validate_good_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _field_file(tmp_path / "good.nc")
    code, out, err = run(capsys, "validate", str(path))
    assert code == 0, err
    assert out.strip() == f"{path}: ok (field, dims z=2, x=21)"


def test_validate_bad_missing_and_truncated(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    good = _field_file(tmp_path / "good.nc")
    bad = tmp_path / "plain.nc"
    xr.Dataset({"v": ("x", np.arange(3.0))}).to_netcdf(bad, engine="netcdf4")
    truncated = tmp_path / "truncated.nc"
    data = good.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    missing = tmp_path / "missing.nc"
    code, out, err = run(capsys, "validate", str(good), str(bad), str(missing), str(truncated))
    assert code == 1
    assert out.strip() == f"{good}: ok (field, dims z=2, x=21)"
    lines = err.strip().splitlines()
    assert len(lines) == 3
    assert "Traceback" not in err
    bad_line, missing_line, truncated_line = lines
    assert bad_line.startswith(f"granflow: error: {bad}: ")
    assert "granflow_kind" in bad_line
    assert missing_line == f"granflow: error: {missing}: no such file"
    assert truncated_line.startswith(f"granflow: error: {truncated}: cannot read")


def test_validate_needs_a_file(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "validate")
    assert code == 2
    one_error_line(err)


# ----------------------------------------------------------------------- run
def test_run_default_scene_with_toy(
    capsys: pytest.CaptureFixture[str], toy_only: type, in_tmp: Path
) -> None:
    code, out, err = run(capsys, "run", "--model", "toy", "--param", "b=0.0039")
    assert code == 0, err
    assert err == ""
    outdir = in_tmp / "granflow-out"
    ds = granflow.open_dataset(outdir / "result.nc")
    assert ds.attrs["granflow_model"] == "toy"
    assert ds.attrs["granflow_method"] == "similarity"
    assert '"b": 0.0039' in ds.attrs["granflow_params"]
    assert granflow.Scene.from_toml(outdir / "scene.toml") == granflow.scenes.choi2005()
    summary = dict(line.split(":", 1) for line in out.strip().splitlines())
    assert summary["model"].strip() == "toy (method similarity)"
    error = ds.attrs["granflow_error_estimate"]
    assert summary["error estimate"].strip().startswith(f"{error:.3g} (does NOT meet tol")
    assert summary["wall time"].strip().endswith(" s")
    assert summary["result"].strip() == str(Path("granflow-out") / "result.nc")


def test_run_scene_file_outdir_quiet(
    capsys: pytest.CaptureFixture[str], toy_only: type, tmp_path: Path
) -> None:
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(GOOD_SCENE)
    outdir = tmp_path / "deep" / "out"
    code, out, err = run(capsys, "run", str(scene_file), "-o", str(outdir), "--quiet")
    assert code == 0, err
    assert out == ""
    ds = granflow.open_dataset(outdir / "result.nc")
    assert granflow.Scene.from_attrs(ds.attrs) == granflow.Scene.from_toml(scene_file)
    np.testing.assert_allclose(ds["z"], [0.0273, 0.0873])


def test_run_explain_planner_choice(
    capsys: pytest.CaptureFixture[str], toy_only: type, in_tmp: Path
) -> None:
    granflow.scenes.choi2005().to_toml(in_tmp / "s.toml")
    code, out, err = run(capsys, "run", "s.toml", "--explain", "--quiet")
    assert code == 0, err
    assert out.startswith("plan: chose 'toy' (method 'similarity')")


def test_run_explain_with_explicit_model(
    capsys: pytest.CaptureFixture[str], toy_only: type, in_tmp: Path
) -> None:
    code, out, _ = run(capsys, "run", "--model", "toy", "--explain", "-q")
    assert code == 0
    assert out.startswith("plan: model 'toy' was chosen with --model; the planner alone would")


def test_run_bool_int_and_none_parameters(
    capsys: pytest.CaptureFixture[str], toy_only: type
) -> None:
    spec_int = granflow.ParameterSpec(name="n", type=int, default=3, bounds=(1, None))
    spec_bool = granflow.ParameterSpec(name="fast", type=bool, default=False)
    spec_str = granflow.ParameterSpec(name="how", type=str, default="a", choices=("a", "b"))
    assert cli.parse_value(spec_int, "40", "m") == 40
    assert cli.parse_value(spec_int, "1e3", "m") == 1000
    assert cli.parse_value(spec_bool, "yes", "m") is True
    assert cli.parse_value(spec_bool, "0", "m") is False
    assert cli.parse_value(spec_str, "B", "m") == "b"
    assert cli.parse_value(toy_only.parameter("b"), "none", "toy") is None
    with pytest.raises(granflow.ParameterError, match="parameter 'n' of model 'm' must be int"):
        cli.parse_value(spec_int, "2.5", "m")
    with pytest.raises(granflow.ParameterError, match="'fast'.* must be bool, got 'maybe'"):
        cli.parse_value(spec_bool, "maybe", "m")
    with pytest.raises(granflow.ParameterError, match="one of 'a', 'b', got 'c'"):
        cli.parse_value(spec_str, "c", "m")


def test_run_bad_toml_names_key_and_line(
    capsys: pytest.CaptureFixture[str], toy_only: type, tmp_path: Path
) -> None:
    scene_file = tmp_path / "typo.toml"
    scene_file.write_text(GOOD_SCENE.replace("flow_rate", "flow_rat"))
    code, _, err = run(capsys, "run", str(scene_file), "-o", str(tmp_path / "out"))
    assert code == 1
    line = one_error_line(err)
    assert "flow_rat" in line
    assert "line 3" in line
    assert not (tmp_path / "out").exists()


def test_run_unparsable_and_missing_scene_file(
    capsys: pytest.CaptureFixture[str], toy_only: type, tmp_path: Path
) -> None:
    broken = tmp_path / "broken.toml"
    broken.write_text("grain_diameter = = 3\n")
    code, _, err = run(capsys, "run", str(broken))
    assert code == 1
    assert "invalid TOML" in one_error_line(err)
    code, _, err = run(capsys, "run", str(tmp_path / "nope.toml"))
    assert code == 1
    assert "cannot read scene file" in one_error_line(err)


def test_run_unknown_model(capsys: pytest.CaptureFixture[str], toy_only: type) -> None:
    code, _, err = run(capsys, "run", "--model", "nosuch")
    assert code == 1
    line = one_error_line(err)
    assert "'nosuch'" in line
    assert "toy" in line  # lists what is registered


@pytest.mark.parametrize(
    ("param", "expected"),
    [
        ("c=1", "model 'toy' has no parameter 'c'; its parameters: b"),
        ("b=abc", "parameter 'b' of model 'toy' must be float > 0 m, got 'abc'"),
        ("b=-1", "parameter 'b' of model 'toy' must be float > 0 m, got -1.0"),
    ],
)
def test_run_bad_param(
    capsys: pytest.CaptureFixture[str], toy_only: type, in_tmp: Path, param: str, expected: str
) -> None:
    code, _, err = run(capsys, "run", "--model", "toy", "--param", param)
    assert code == 1
    assert expected in one_error_line(err)
    assert not (in_tmp / "granflow-out").exists()


def test_run_param_without_model_unknown_everywhere(
    capsys: pytest.CaptureFixture[str], toy_only: type
) -> None:
    code, _, err = run(capsys, "run", "--param", "zeta=1")
    assert code == 1
    assert "no registered model declares it (parameters by model: toy: b)" in one_error_line(err)


def test_run_param_given_twice(capsys: pytest.CaptureFixture[str], toy_only: type) -> None:
    code, _, err = run(capsys, "run", "-m", "toy", "-p", "b=0.004", "-p", "b=0.005")
    assert code == 1
    assert "given twice" in one_error_line(err)


def test_run_param_without_equals_is_usage(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "run", "--param", "b")
    assert code == 2
    assert "NAME=VALUE" in one_error_line(err)


def test_run_scene_no_model_can_serve(
    capsys: pytest.CaptureFixture[str], toy_only: type, tmp_path: Path
) -> None:
    scene_file = granflow.scenes.choi2005("hopper", angle=45).to_toml(tmp_path / "hopper.toml")
    code, _, err = run(capsys, "run", str(scene_file))
    assert code == 1
    line = one_error_line(err)
    assert "no installed model can answer this scene" in line
    assert "hopper" in line
    code, _, err = run(capsys, "run", str(scene_file), "--model", "toy")
    assert code == 1
    assert "model 'toy' cannot answer this scene" in one_error_line(err)


def test_run_height_zero_is_a_scene_error(
    capsys: pytest.CaptureFixture[str], toy_only: type, tmp_path: Path
) -> None:
    scene_file = tmp_path / "zero.toml"
    scene_file.write_text(GOOD_SCENE.replace("[0.0273, 0.0873]", "[0.0, 0.0873]"))
    code, _, err = run(capsys, "run", str(scene_file), "--model", "toy")
    assert code == 1
    assert "singular" in one_error_line(err)


def test_run_unwritable_outdir_is_one_line(
    capsys: pytest.CaptureFixture[str], toy_only: type, tmp_path: Path
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    code, _, err = run(capsys, "run", "-m", "toy", "-o", str(blocker / "out"))
    assert code == 1
    assert str(blocker) in one_error_line(err)


class _Buggy(granflow.ModelBackend):
    name: ClassVar[str] = "buggy"
    description: ClassVar[str] = "raises an unexpected exception"
    observables: ClassVar[frozenset[str]] = frozenset({"velocity"})

    def solve(self, scene: Any, /) -> xr.Dataset:
        msg = "division by a dog"
        raise RuntimeError(msg)


def test_unexpected_error_is_a_bug_line_and_debug_reraises(
    capsys: pytest.CaptureFixture[str], toy_only: type
) -> None:
    _register(_Buggy)
    code, _, err = run(capsys, "run", "--model", "buggy")
    assert code == 3
    line = err.strip()
    assert "\n" not in line
    assert line.startswith("granflow: error: internal error (this is a bug")
    assert "RuntimeError: division by a dog" in line
    assert "--debug" in line
    with pytest.raises(RuntimeError, match="division by a dog"):
        cli.main(["--debug", "run", "--model", "buggy"])
    with pytest.raises(RuntimeError, match="division by a dog"):
        cli.main(["run", "--debug", "--model", "buggy"])


def test_debug_reraises_granflow_errors(toy_only: type) -> None:
    with pytest.raises(granflow.ModelNotFoundError, match="nosuch"):
        cli.main(["--debug", "run", "--model", "nosuch"])


# ---------------------------------------------------------------- study
@pytest.fixture
def fake_study(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> list[dict[str, Any]]:
    """Replace the paper study by a stub that records its arguments (no simulation)."""
    import granflow.workflows.study

    calls: list[dict[str, Any]] = []

    def run_study(outdir: Any, **kwargs: Any) -> Any:
        from types import SimpleNamespace

        calls.append({"outdir": str(outdir), **kwargs})
        row = {"quantity": "b", "paper": "2.24 d", "granflow": "2.2 d", "status": "ok"}
        return SimpleNamespace(summary=[row], paths={"report": Path(outdir) / "report.md"},
                               checks=[], failed_checks=[])

    monkeypatch.setattr(granflow.workflows.study, "run_study", run_study)
    return calls


def test_study_help(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "study", "--help")
    assert code == 0
    assert out.startswith("usage: granflow study")
    for option in ("--quick", "--dem", "--seed", "--outdir", "--quiet"):
        assert option in out


def test_run_help_says_the_study_moved(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "run", "--help")
    assert code == 0
    assert "granflow study" in " ".join(out.split())
    code, out, _ = run(capsys, "--help")
    assert code == 0
    assert "study" in out


def test_study_runs_the_paper_study(
    capsys: pytest.CaptureFixture[str], fake_study: list[dict[str, Any]], tmp_path: Path
) -> None:
    outdir = tmp_path / "study"
    code, out, err = run(capsys, "study", "--quick", "--dem", "--seed", "7", "-o", str(outdir))
    assert code == 0, err
    assert err == ""
    assert fake_study == [
        {"outdir": str(outdir), "quick": True, "seed": 7, "progress": True, "dem": True}
    ]
    assert "| quantity | paper | granflow | status |" in out
    assert out.strip().endswith(f"report: {outdir / 'report.md'}")


def test_study_quiet_and_explain(
    capsys: pytest.CaptureFixture[str], fake_study: list[dict[str, Any]], tmp_path: Path
) -> None:
    code, out, err = run(capsys, "study", "-q", "--explain", "-o", str(tmp_path))
    assert code == 0, err
    assert err == ""
    assert out.startswith("plan: the study simulates tracks with 'spot'")
    assert "| quantity |" not in out
    assert fake_study[0]["progress"] is False
    assert fake_study[0]["quick"] is False and fake_study[0]["seed"] == 2005


def test_study_takes_no_scene(
    capsys: pytest.CaptureFixture[str], fake_study: list[dict[str, Any]], tmp_path: Path
) -> None:
    code, _, err = run(capsys, "study", str(tmp_path / "s.toml"))
    assert code == 2
    assert "unrecognized arguments" in one_error_line(err)
    assert fake_study == []


def test_bare_run_is_the_study_with_a_deprecation_note(
    capsys: pytest.CaptureFixture[str], fake_study: list[dict[str, Any]], tmp_path: Path
) -> None:
    code, out, err = run(capsys, "run", "--quick", "--seed", "3", "-o", str(tmp_path))
    assert code == 0, err
    assert err.splitlines() == [
        "granflow: warning: granflow run without a scene is deprecated; use granflow study"
    ]
    assert err.strip() == f"granflow: warning: {cli.DEPRECATION_NOTE}"
    assert fake_study == [
        {"outdir": str(tmp_path), "quick": True, "seed": 3, "progress": True, "dem": False}
    ]
    assert "| quantity | paper | granflow | status |" in out


def test_bare_run_quiet_prints_nothing(
    capsys: pytest.CaptureFixture[str], fake_study: list[dict[str, Any]], tmp_path: Path
) -> None:
    code, out, err = run(capsys, "run", "--quiet", "-o", str(tmp_path))
    assert code == 0, err
    assert out == "" and err == ""
    assert len(fake_study) == 1


def test_run_scene_still_solves_without_a_note(
    capsys: pytest.CaptureFixture[str], toy_only: type, fake_study: list[dict[str, Any]],
    tmp_path: Path,
) -> None:
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(GOOD_SCENE)
    outdir = tmp_path / "out"
    code, out, err = run(capsys, "run", str(scene_file), "--model", "toy", "-o", str(outdir))
    assert code == 0, err
    assert err == ""
    assert fake_study == []
    assert "model:          toy (method similarity)" in out
    ds = granflow.open_dataset(outdir / "result.nc")
    assert granflow.Scene.from_attrs(ds.attrs) == granflow.Scene.from_toml(scene_file)


def test_study_options_with_a_scene_point_to_granflow_study(
    capsys: pytest.CaptureFixture[str], toy_only: type, tmp_path: Path
) -> None:
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(GOOD_SCENE)
    code, _, err = run(capsys, "run", str(scene_file), "--quick")
    assert code == 1
    assert "granflow study" in one_error_line(err)


# ----------------------------------------------------------- subprocesses
def _fake_toy_dist(where: Path) -> None:
    """A fake installed distribution whose entry point registers the example toy."""
    dist = where / "granflow_fake_cli-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: granflow-fake-cli\nVersion: 1.0\n"
    )
    (dist / "entry_points.txt").write_text("[granflow]\ntoy = granflow_toy\n")


def _cli(
    *argv: str, cwd: Path, pythonpath: list[Path] | None = None
) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if pythonpath:
        env["PYTHONPATH"] = os.pathsep.join(map(str, pythonpath))
    return subprocess.run(
        [sys.executable, "-m", "granflow.cli", *argv],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_subprocess_error_has_no_traceback_and_debug_shows_it(tmp_path: Path) -> None:
    proc = _cli("run", "--model", "granflow_no_such_model", cwd=tmp_path)
    assert proc.returncode == 1
    assert "granflow_no_such_model" in one_error_line(proc.stderr)
    assert proc.stdout == ""
    proc = _cli("--debug", "run", "--model", "granflow_no_such_model", cwd=tmp_path)
    assert proc.returncode == 1
    assert "Traceback (most recent call last)" in proc.stderr
    assert "ModelNotFoundError" in proc.stderr


def test_subprocess_usage_error(tmp_path: Path) -> None:
    proc = _cli("frobnicate", cwd=tmp_path)
    assert proc.returncode == 2
    assert "frobnicate" in one_error_line(proc.stderr)


def test_subprocess_run_through_a_fake_distribution(tmp_path: Path) -> None:
    _fake_toy_dist(tmp_path)
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(GOOD_SCENE)
    proc = _cli("models", cwd=tmp_path, pythonpath=[tmp_path, TOY_SRC])
    assert proc.returncode == 0, proc.stderr
    assert "provider:    'toy' (granflow-fake-cli 1.0)" in proc.stdout
    path = [tmp_path, TOY_SRC]
    proc = _cli("run", "scene.toml", "-m", "toy", "-p", "b=0.004", cwd=tmp_path, pythonpath=path)
    assert proc.returncode == 0, proc.stderr
    assert "model:          toy (method similarity)" in proc.stdout
    ds = granflow.open_dataset(tmp_path / "granflow-out" / "result.nc")
    assert ds.attrs["granflow_model"] == "toy"
    proc = _cli("validate", "granflow-out/result.nc", cwd=tmp_path)
    assert proc.returncode == 0
    assert proc.stdout.startswith("granflow-out/result.nc: ok (field, dims z=2, x=")


def test_subprocess_broken_plugin_is_one_warning_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    dist = tmp_path / "granflow_fake_broken-0.3.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: granflow-fake-broken\nVersion: 0.3\n"
    )
    (dist / "entry_points.txt").write_text("[granflow]\nfakebroken = granflow_fake_broken\n")
    (tmp_path / "granflow_fake_broken.py").write_text("raise ImportError('needs libfoo')\n")
    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "0")
    proc = _cli("models", cwd=tmp_path, pythonpath=[tmp_path])
    assert proc.returncode == 0, proc.stderr
    warning_lines = [ln for ln in proc.stderr.splitlines() if "fakebroken" in ln]
    assert warning_lines == [
        "granflow: warning: plugin 'fakebroken' (granflow-fake-broken 0.3) failed to load: "
        "ImportError: needs libfoo"
    ], proc.stderr
    monkeypatch.setenv("GRANFLOW_STRICT_PLUGINS", "1")
    proc = _cli("models", cwd=tmp_path, pythonpath=[tmp_path])
    assert proc.returncode == 1
    assert "'fakebroken' (granflow-fake-broken 0.3)" in one_error_line(proc.stderr)


def test_python_dash_m_granflow_study_help(tmp_path: Path) -> None:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, "-m", "granflow", "study", "--help"], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: granflow study")


def test_console_script_is_declared() -> None:
    import tomllib

    with open(ROOT / "pyproject.toml", "rb") as fh:
        scripts = tomllib.load(fh)["project"]["scripts"]
    assert scripts["granflow"] == "granflow.cli:entry"  # main(), then a fast exit on Ctrl-C
    text = textwrap.dedent((Path(cli.__file__).parent / "__main__.py").read_text())
    assert 'if __name__ == "__main__":' in text
