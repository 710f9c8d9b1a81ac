"""The study compiles each numba kernel set in one process only (study.compiling)."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import pytest

from granflow.workflows.study import compiling

pytestmark = pytest.mark.skipif("fork" not in mp.get_all_start_methods(),
                                reason="the stand-in warm-up reaches the workers only by fork")


def _stand_in(log: Path, fail: bool = False):
    def warm() -> None:
        with log.open("a") as f:
            f.write("compiled\n")
        if fail:
            raise RuntimeError("a warm-up that fails")
    return warm


def _worker(gates, out: Path, k: int) -> None:
    compiling.install_gates(gates)
    compiling.compile_once("thing")
    compiling.compile_once("thing")  # a second task: nothing left to do
    (out / f"done{k}").write_text("ok")


@pytest.mark.parametrize("fail", [False, True])
def test_one_process_compiles_and_the_others_wait(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch,
                                                  fail: bool) -> None:
    log = tmp_path / "log"
    monkeypatch.setitem(compiling.WARM, "thing", _stand_in(log, fail))
    ctx = mp.get_context("fork")
    gates = {"thing": (ctx.Lock(), ctx.Event())}
    procs = [ctx.Process(target=_worker, args=(gates, tmp_path, k)) for k in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=60)
    assert [p.exitcode for p in procs] == [0, 0, 0]
    assert log.read_text() == "compiled\n"  # once, whoever claimed it; a failure is the task's
    assert gates["thing"][1].is_set()
    assert all((tmp_path / f"done{k}").is_file() for k in range(3))


def test_outside_the_workers_nothing_is_gated(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    log = tmp_path / "log"
    monkeypatch.setitem(compiling.WARM, "thing", _stand_in(log))
    monkeypatch.setattr(compiling, "_GATES", {})
    compiling.compile_once("thing")  # one process: each task compiles what it needs itself
    assert not log.exists()


def test_the_parent_opens_the_gate_it_claimed(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    log = tmp_path / "log"
    monkeypatch.setitem(compiling.WARM, "kinematic", _stand_in(log, fail=True))
    ready = mp.get_context("fork").Event()
    compiling.warm_and_open(ready)
    assert ready.is_set() and log.read_text() == "compiled\n"
