"""Bad-input catalogue, the command line.

See ``tests/bad_input_helpers.py``: every case must raise a granflow error that
names the cause, under a watchdog (no hang).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bad_input_helpers import (
    GOOD_TOML,
    _bad,
    _edit,
    _write,
)

import granflow
import granflow.cli

pytestmark = pytest.mark.usefixtures("watchdog")


# ------------------------------------------------------------------ CLI
@pytest.fixture
def scene_toml(tmp_path: Path) -> Path:
    path = tmp_path / "scene.toml"
    path.write_text(GOOD_TOML)
    return path


def _cli_error(capsys: pytest.CaptureFixture[str], argv: list[str], match: str,
               status: int | None = None) -> str:
    rc = granflow.cli.main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert rc != 0, captured
    if status is not None:
        assert rc == status, captured.err
    assert "Traceback" not in captured.err + captured.out
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("granflow: error: "), lines[0]
    assert "internal error" not in lines[0], lines[0]
    import re

    assert re.search(match, lines[0]), lines[0]
    return lines[0]




CLI_CASES = [
    pytest.param(lambda p, s: ["run", _bad(p, "u.toml", "colour = 1\n" + GOOD_TOML),
                               "-o", str(p / "o")],
                 r"unknown scene key\(s\) \['colour'\]", 1, id="toml-unknown-key"),
    pytest.param(lambda p, s: ["run", str(p / "none.toml"), "-o", str(p / "o")],
                 "cannot read scene file", 1, id="toml-missing"),
    pytest.param(lambda p, s: ["run", s, "-m", "bogus", "-o", str(p / "o")],
                 "no model called 'bogus'", 1, id="model"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "b=nan", "-o", str(p / "o")],
                 "'b'.*finite", 1, id="b-nan"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "b=-1", "-o", str(p / "o")],
                 "'b'.*> 0", 1, id="b-neg"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "b=abc", "-o", str(p / "o")],
                 "'b'.*'abc'", 1, id="b-str"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "bogus=1", "-o", str(p / "o")],
                 "bogus", 1, id="param-unknown"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "nx=1.5", "-o", str(p / "o")],
                 "'nx'", 1, id="nx-frac"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-p", "noequals", "-o", str(p / "o")],
                 "NAME=VALUE", 2, id="param-syntax"),
    pytest.param(lambda p, s: ["run", s, "-m", "void", "-o", str(p / "o")],
                 "cannot answer this scene", 1, id="wrong-observable"),
    pytest.param(lambda p, s: ["run", s, "-m", "kinematic", "-o", _bad(p, "file", "x")],
                 "file|exists|directory", 1, id="outdir-is-file"),
    pytest.param(lambda p, s: ["validate", _bad(p, "t.nc", b"hello")], "not a netCDF file", 1,
                 id="validate-text"),
    pytest.param(lambda p, s: ["validate", str(p / "nope.nc")], "no such file", 1,
                 id="validate-missing"),
    pytest.param(lambda p, s: ["validate"], "required", 2, id="validate-no-args"),
    pytest.param(lambda p, s: ["bogus"], "invalid choice", 2, id="bad-command"),
    pytest.param(lambda p, s: ["models", "--bogus"], "unrecognized arguments", 2, id="bad-option"),
    pytest.param(lambda p, s: ["run", _bad(p, "r.nc", b"\x89HDF\r\n\x1a\n\xff\xfe"),
                               "-o", str(p / "o")],
                 "UTF-8|utf-8|TOML|not a", 1, id="scene-is-binary"),
    # issue 19: exit-3 crashes and misleading messages before
    pytest.param(lambda p, s: ["run", _bad(p, "k.toml", GOOD_TOML.replace('"silo"', '["silo"]')),
                               "-o", str(p / "o")],
                 r"line 6 \(kind\): geometry kind must be one of", 1, id="kind-list"),
    pytest.param(lambda p, s: ["run", _bad(p, "w.toml", GOOD_TOML.replace(
        "width = 0.09", "width = 1" + "0" * 44)), "-o", str(p / "o")],
                 r"width must be in \[1e-12, 1e\+12\] m", 1, id="width-1e44"),
    pytest.param(lambda p, s: ["run", _bad(p, "q.toml", GOOD_TOML.replace(
        "flow_rate = 0.003", "flow_rate = 5e-324")), "-m", "kinematic", "-o", str(p / "o")],
                 r"flow_rate must be in \[1e-30", 1, id="flow-5e-324"),
    pytest.param(lambda p, s: ["run", _bad(p, "big.toml", GOOD_TOML.replace(
        "width = 0.09", "width = 1e300").replace("orifice = 0.015", "orifice = 1e299")
        .replace("height = 0.18", "height = 1e300")), "-m", "kinematic", "-o", str(p / "o")],
                 r"width must be in", 1, id="silo-1e300"),
    pytest.param(lambda p, s: ["run", _bad(p, "d.toml", "x = " + "[" * 5000 + "]" * 5000 + "\n"),
                               "-o", str(p / "o")],
                 "nested too deeply", 1, id="deep-nesting"),
    pytest.param(lambda p, s: ["run", _bad(p, "m.toml", GOOD_TOML.replace("width = 0.09\n", "")),
                               "-o", str(p / "o")],
                 r"silo geometry is missing the required field\(s\) width \(m\)$", 1,
                 id="missing-width"),
    pytest.param(lambda p, s: ["run", _link(p / "z.toml", "/dev/zero"), "-o", str(p / "o")],
                 "cannot read scene file .*a character device, not a regular file", 1,
                 id="scene-dev-zero"),
    pytest.param(lambda p, s: ["run", _fifo(p / "f.toml"), "-o", str(p / "o")],
                 r"cannot read scene file .*a FIFO \(named pipe\)", 1, id="scene-fifo"),
    pytest.param(lambda p, s: ["validate", _fifo(p / "f.nc")], r"f.nc: .*a FIFO \(named pipe\)",
                 1, id="validate-fifo"),
    pytest.param(lambda p, s: ["validate", _link(p / "l.nc", p / "l.nc")],
                 "a symbolic link loop", 1, id="validate-symlink-loop"),
    pytest.param(lambda p, s: ["validate", _link(p / "z.nc", "/dev/zero")],
                 "a character device, not a regular file", 1, id="validate-dev-zero"),
]


def _fifo(path: Path) -> str:
    os.mkfifo(path)
    return str(path)


def _link(path: Path, target: str | Path) -> str:
    path.symlink_to(target)
    return str(path)


@pytest.mark.parametrize(("argv", "match", "status"), CLI_CASES)
def test_cli_prints_one_error_line(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                   scene_toml: Path, argv: Callable[[Path, str], list[str]],
                                   match: str, status: int) -> None:
    _cli_error(capsys, argv(tmp_path, str(scene_toml)), match, status)
    assert not (tmp_path / "o" / "result.nc").exists()


def test_cli_validate_reports_every_bad_file(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                             archive: tuple[Path, bytes]) -> None:
    good = archive[0]
    cut = _write(tmp_path / "cut.nc", archive[1][:100])
    newer = _edit(good, tmp_path / "newer.nc", granflow_schema_version=np.int64(99))
    rc = granflow.cli.main(["validate", str(good), str(cut), str(newer)])
    captured = capsys.readouterr()
    assert rc == 1
    assert f"{good}: ok (field" in captured.out
    errors = captured.err.strip().splitlines()
    assert len(errors) == 2 and all(e.startswith("granflow: error: ") for e in errors)
    assert "truncated" in errors[0] and "newer than this granflow" in errors[1]
    assert "Traceback" not in captured.err


def test_cli_debug_shows_the_traceback(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = _bad(tmp_path, "u.toml", "colour = 1\n" + GOOD_TOML)
    with pytest.raises(granflow.SceneError, match="unknown scene key"):
        granflow.cli.main(["run", bad, "--debug", "-o", str(tmp_path / "o")])


def test_cli_subprocess_error_is_one_line(tmp_path: Path) -> None:
    bad = _bad(tmp_path, "u.toml", GOOD_TOML.replace("width = 0.09", "width = nan"))
    env = {**os.environ, "GRANFLOW_STRICT_PLUGINS": "1"}
    proc = subprocess.run([sys.executable, "-m", "granflow", "run", bad,
                           "-o", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=60, env=env, check=False)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("granflow: error: "), proc.stderr
    assert "width must be finite" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_cli_reads_a_scene_with_a_byte_order_mark(capsys: pytest.CaptureFixture[str],
                                                  tmp_path: Path) -> None:
    scene = _write(tmp_path / "bom.toml", b"\xef\xbb\xbf" + GOOD_TOML.encode())
    rc = granflow.cli.main(["run", str(scene), "-m", "kinematic", "-o", str(tmp_path / "o"), "-q"])
    assert rc == 0, capsys.readouterr().err
    written = granflow.Scene.from_toml(tmp_path / "o" / "scene.toml")
    assert written == granflow.Scene.from_toml(scene)


def test_cli_a_plugin_error_estimate_that_is_not_a_number(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, scene_toml: Path, register_backend: Any,
) -> None:
    """A backend recording ``granflow_error_estimate = "not a number"`` is a plugin error."""
    from granflow import ModelBackend

    class Sloppy(ModelBackend):
        name = "testsloppy"
        observables = frozenset({"velocity"})
        geometries = frozenset({"silo"})

        def solve(self, scene, /):  # type: ignore[no-untyped-def]
            g = scene.geometry
            x = np.linspace(-g.width / 2, g.width / 2, 5)
            z = np.asarray(scene.heights)
            v = np.full((len(z), len(x)), scene.plug_speed)
            ds = granflow.field_dataset(x, z, v, 0 * v, scene=scene)
            ds.attrs["granflow_error_estimate"] = "not a number"
            return ds

    register_backend(Sloppy)
    _cli_error(capsys, ["run", str(scene_toml), "-m", "testsloppy", "-o", str(tmp_path / "o")],
               r"model 'testsloppy' recorded 'granflow_error_estimate' = 'not a number'", 1)
