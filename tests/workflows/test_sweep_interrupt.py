"""One Ctrl-C stops a sweep on dask threads; a backend's ``sys.exit`` fails one task.

Issue 19: SIGINT reaches only the main thread, and the interpreter waits for
worker threads before it exits, so a sweep of long tasks on the ``"threads"``
scheduler ran on after Ctrl-C until every task in flight had finished. The
tasks here are a toy backend that would run for 100 s, updating a progress
reporter every 10 ms; the test asserts the outcome (exit status 130, every
task in flight stopped, none of the queued ones started, no temporary file),
not a time: the subprocess timeout is only a hang detector.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import granflow
from granflow.workflows.sweep import sweep

TOY = '''
import time

import numpy as np

import granflow


class Toy(granflow.ModelBackend):
    """A point-source field; ``b >= 1`` m runs long (``slow``) or calls ``sys.exit`` (``exit``)."""

    name = "{name}"
    observables = frozenset({{"velocity"}})
    geometries = frozenset({{"silo"}})
    parameters = (granflow.ParameterSpec(name="b", units="m", default=0.004, positive=True),)

    def solve(self, scene, /, *, b):
        if b >= 1.0 and "{mode}" == "exit":
            import sys

            sys.exit(0)
        if b >= 1.0 and "{mode}" == "slow":
            marks = __import__("pathlib").Path("{marks}")
            (marks / f"start-{{b}}").touch()
            bar = granflow.numerics.Progress("toy", 10_000, enabled=False)
            try:
                for k in range(10_000):  # 100 s unless stopped
                    time.sleep(0.01)
                    bar.update(k)
            except KeyboardInterrupt:
                (marks / f"stopped-{{b}}").touch()
                raise
        x = np.linspace(-0.5 * scene.geometry.width, 0.5 * scene.geometry.width, 21)
        z = np.asarray(scene.heights)
        s = np.sqrt(4 * 0.004 * z)[:, None]
        v = scene.flow_rate / (np.sqrt(np.pi) * s) * np.exp(-(x[None, :] / s) ** 2)
        ds = granflow.field_dataset(x, z, v, -x[None, :] / (2 * z[:, None]) * v, scene=scene)
        ds.attrs["granflow_method"] = "toy"
        ds.attrs["granflow_error_estimate"] = 0.5
        return ds

    def estimate(self, scene, /, *, b):
        return granflow.Estimate(seconds=1e-3, error=0.5, method="toy")
'''


def _toy(name: str, mode: str, marks: Path | str = "") -> type:
    space: dict[str, object] = {}
    exec(textwrap.dedent(TOY.format(name=name, mode=mode, marks=marks)), space)  # noqa: S102
    return space["Toy"]  # type: ignore[return-value]


def test_a_backend_calling_sys_exit_in_solve_is_a_plugin_error(register_backend) -> None:
    register_backend(_toy("exittoy", "exit"))
    scene = granflow.scenes.choi2005()
    with pytest.raises(granflow.PluginError,
                       match=r"model 'exittoy' .*raised SystemExit\(0\) in solve\(\)"):
        granflow.solve(scene, model="exittoy", b=2.0)
    assert granflow.solve(scene, model="exittoy", b=0.004).attrs["granflow_model"] == "exittoy"


def test_a_backend_calling_sys_exit_fails_one_sweep_task(register_backend, tmp_path) -> None:
    register_backend(_toy("exittoy", "exit"))
    scene = granflow.scenes.choi2005()
    with pytest.raises(granflow.SweepError) as info:
        sweep(scene, "exittoy", params={"b": [0.004, 2.0, 0.005]}, store=tmp_path / "s",
              scheduler="threads", workers=2, progress=False)
    err = info.value
    assert err.solved == 2
    ((failure,),) = [err.failures]
    assert failure["params"]["b"] == 2.0
    assert failure["error_type"] == "PluginError" and "SystemExit" in failure["error"]


CHILD = '''
import sys

import granflow
from granflow.plugin.manager import get_model_registry
from granflow.workflows.sweep import sweep

space = {{}}
exec({toy!r}, space)
registry = get_model_registry()
registry.current_provider = "test (slow toy)"
registry.add(space["Toy"])
try:
    sweep(granflow.scenes.choi2005(), "slowtoy", params={{"b": [1.0, 2.0, 3.0, 4.0]}},
          store={store!r}, scheduler="threads", workers=2, progress=False)
except KeyboardInterrupt:
    print("interrupted", flush=True)
    sys.exit(130)
'''


def test_one_ctrl_c_stops_a_sweep_of_long_tasks_on_threads(tmp_path: Path) -> None:
    marks, store = tmp_path / "marks", tmp_path / "store"
    marks.mkdir()
    toy = textwrap.dedent(TOY.format(name="slowtoy", mode="slow", marks=marks))
    script = CHILD.format(toy=toy, store=str(store))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(2400):  # a hang detector for the start (polls, not a clock)
            if len(list(marks.glob("start-*"))) >= 2:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        else:
            pytest.fail("the two first tasks never started")
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)  # the tasks alone would run 100 s
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert "interrupted" in out
    started = sorted(p.name for p in marks.glob("start-*"))
    stopped = sorted(p.name.replace("stopped", "start") for p in marks.glob("stopped-*"))
    assert len(started) == 2 and stopped == started  # both in flight stopped, none queued ran
    assert not [p for p in store.rglob("*") if p.name.endswith(".tmp")]


PROCESS_CHILD = '''
import sys

import granflow
from granflow.workflows.sweep import sweep

try:
    sweep(granflow.scenes.choi2005(), "slowtoy", params={{"b": [1.0, 2.0, 3.0, 4.0, 5.0]}},
          store={store!r}, scheduler={scheduler!r}, workers=2, progress=False)
except KeyboardInterrupt:
    print("interrupted", flush=True)
    sys.exit(130)
'''

PID_TOY = TOY.replace('(marks / f"start-{{b}}").touch()',
                      '(marks / f"start-{{b}}").write_text(str(__import__("os").getpid()))')


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize("scheduler", [
    "processes",
    pytest.param("distributed", marks=pytest.mark.slow),  # its nannies kill after 4 s anyway
])
def test_one_ctrl_c_ends_the_worker_processes_of_a_sweep(tmp_path: Path, scheduler: str) -> None:
    # dask's own process pool left a worker running its queued spot tasks for minutes
    # after the sweep had exited on Ctrl-C; the toy comes from a fake installed
    # distribution so that the spawned workers find it through its entry point
    marks, store, site = tmp_path / "marks", tmp_path / "store", tmp_path / "site"
    marks.mkdir()
    site.mkdir()
    info = site / "granflow_fake_slowtoy-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: granflow-fake-slowtoy\n"
                                   "Version: 1.0\n")
    (info / "entry_points.txt").write_text("[granflow]\nslowtoy = granflow_fake_slowtoy\n")
    source = textwrap.dedent(PID_TOY.format(name="slowtoy", mode="slow", marks=marks))
    source += ("\n\n@granflow.hookimpl\ndef granflow_register_models(registry):\n"
               "    registry.add(Toy)\n")
    (site / "granflow_fake_slowtoy.py").write_text(source)
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    script = PROCESS_CHILD.format(store=str(store), scheduler=scheduler)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path,
                            start_new_session=True)
    try:
        for _ in range(3600):  # a hang detector for the start (polls, not a clock)
            if len(list(marks.glob("start-*"))) >= 2:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        else:
            pytest.fail("the two first tasks never started")
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C at a terminal: the whole group
        out, err = proc.communicate(timeout=60)  # the tasks alone would run 100 s
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, err
    assert "interrupted" in out
    pids = [int(p.read_text()) for p in marks.glob("start-*")]
    assert pids and not [pid for pid in pids if _alive(pid)]  # no worker runs on
    assert not [p for p in store.rglob("*") if p.name.endswith(".tmp")]
