"""One Ctrl-C stops a DEM run: exit status 130 from the CLI and no temporary file left.

A child process runs ``granflow run -m dem`` on a small silo; a wrapper around
the engine's LAMMPS call prints a marker once LAMMPS is stepping, then the test
sends SIGINT. The time from SIGINT to exit is *not* asserted (no wall-clock
assertion; it is measured in the helper's note): the ``timeout`` is only a
watchdog against a hang. LAMMPS runs in calls of at most
``PARTICLE_STEPS_PER_CALL`` particle-steps, so Python sees the interrupt
within one call; the external engine's process group is stopped with it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("lammps")

import granflow

D = 3e-3
#: Watchdog (s) for one child: far above the measured seconds, only against a hang.
WATCHDOG = 300


def _available() -> None:
    reason = granflow.models()["dem"].unavailable_reason()
    if reason is not None:
        pytest.skip(reason)


def _child(scene: Path, out: Path, extra: str, params: list[str]) -> str:
    return textwrap.dedent(f"""
        import sys
        {extra}
        from granflow import cli
        sys.exit(cli.main(["run", {str(scene)!r}, "-m", "dem", *{params!r},
                           "-o", {str(out)!r}]))
    """)


def _interrupt(tmp_path: Path, extra: str, params: list[str]) -> tuple[int, str, Path, str]:
    """Run the child to its marker line, send SIGINT; return (status, stderr, tmpdir, marker)."""
    scene = granflow.Scene(granflow.Silo(16 * D, 6 * D, 26 * D), D, 1e-3,
                           observables=("tracks",)).to_toml(tmp_path / "s.toml")
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    out = tmp_path / "out"
    env = dict(os.environ, TMPDIR=str(tmpdir))
    proc = subprocess.Popen([sys.executable, "-c", _child(scene, out, extra, params)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None
        marker = proc.stdout.readline().strip()
        assert marker.startswith("running"), (marker, proc.stderr.read() if proc.stderr else "")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=WATCHDOG)
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    assert not out.exists() or not any(out.iterdir()), sorted(out.iterdir())
    return proc.returncode, err, tmpdir, marker


def test_one_sigint_stops_the_python_engine_and_leaves_nothing(tmp_path: Path) -> None:
    _available()
    extra = """
        import granflow_dem._lammps as L
        _orig = L.PythonEngine._run_call
        _calls = [0]
        def _marked(self, steps):
            _calls[0] += 1
            if _calls[0] == 3:
                print("running", steps, flush=True)
            _orig(self, steps)
        L.PythonEngine._run_call = _marked
    """
    code, err, tmpdir, marker = _interrupt(tmp_path, extra, ["-p", "duration=5", "-p", "seed=1"])
    assert code == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert list(tmpdir.iterdir()) == []
    # the calls are bounded by PARTICLE_STEPS_PER_CALL (here about 370 grains)
    from granflow_dem._lammps import PARTICLE_STEPS_PER_CALL

    assert int(marker.split()[1]) <= PARTICLE_STEPS_PER_CALL // 300


def _lmp() -> str | None:
    import shutil

    found = shutil.which("lmp")
    if found:
        return found
    venv = Path(sys.executable).parent / "lmp"
    return str(venv) if venv.exists() else None


def test_one_sigint_stops_the_external_lammps_group_and_removes_its_folder(
    tmp_path: Path,
) -> None:
    _available()
    lmp = _lmp()
    if lmp is None:
        pytest.skip("no lmp executable")
    extra = """
        import os, subprocess, time
        import granflow_dem._external as E
        _Popen = subprocess.Popen
        class _Marked(_Popen):
            def __init__(self, *a, **k):
                super().__init__(*a, **k)
                time.sleep(1.0)  # LAMMPS is reading its input and stepping
                print("running", self.pid, flush=True)
        E.subprocess.Popen = _Marked
    """
    code, err, tmpdir, marker = _interrupt(
        tmp_path, extra, ["-p", "duration=50", "-p", "seed=1", "-p", f"executable={lmp}"])
    assert code == 130, err
    assert "interrupted" in err
    # the run's folder (granflow-dem-*) is gone, and so is LAMMPS's process group
    assert list(tmpdir.iterdir()) == []
    assert _live_members(int(marker.split()[1])) == []


def _live_members(pgid: int) -> list[int]:
    """Processes of group ``pgid`` that are not zombies (Linux ``/proc``)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            alive.append(int(stat.parent.name))
    return alive
