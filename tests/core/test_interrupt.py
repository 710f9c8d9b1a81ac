"""granflow.core.interrupt: a Ctrl-C in the main thread stops counted worker threads."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import pytest

from granflow.core.interrupt import WorkerGroup, check_interrupt, stop_requested
from granflow.core.progress import Progress


def test_check_interrupt_is_silent_without_a_stop_and_in_the_main_thread() -> None:
    check_interrupt()
    group = WorkerGroup(grace=0.5)
    group.drain()  # nothing running: returns at once and clears the flag
    assert not stop_requested()


def _looping_worker(started: threading.Event, seen: list[str]):  # type: ignore[no-untyped-def]
    def work(k: int) -> int:
        bar = Progress("worker", 1e9, enabled=False)
        started.set()
        try:
            for i in range(10**9):  # ends only through the stop flag
                bar.update(i)
        except KeyboardInterrupt as exc:
            seen.append(str(exc))
            raise
        return k

    return work


def test_drain_stops_every_worker_at_its_next_progress_update() -> None:
    group = WorkerGroup(grace=30.0)
    started, seen = threading.Event(), []
    with ThreadPoolExecutor(2) as pool:
        futures = [pool.submit(group.wrap(_looping_worker(started, seen)), k) for k in range(2)]
        assert started.wait(30.0)
        while group.active < 2:
            threading.Event().wait(0.01)
        assert group.drain() is True
    assert group.active == 0
    assert len(seen) == 2 and all("Ctrl-C" in s for s in seen)
    for f in futures:
        with pytest.raises(KeyboardInterrupt):
            f.result()
    assert not stop_requested()  # the next call starts clean
    assert group.run(lambda: 7) == 7


def test_waiting_drains_and_re_raises_the_interrupt() -> None:
    group = WorkerGroup(grace=30.0)
    started, seen = threading.Event(), []
    with pytest.raises(KeyboardInterrupt), ThreadPoolExecutor(1) as pool, group.waiting():
        pool.submit(group.wrap(_looping_worker(started, seen)), 0)
        assert started.wait(30.0)
        raise KeyboardInterrupt  # what SIGINT raises in the main thread
    assert seen and group.active == 0 and not stop_requested()


def test_a_task_that_starts_while_the_group_stops_does_not_run() -> None:
    group = WorkerGroup(grace=30.0)
    release, ran = threading.Event(), []
    with ThreadPoolExecutor(2) as pool:
        busy = pool.submit(group.wrap(release.wait), 30.0)  # ignores the flag for a while
        while group.active < 1:
            threading.Event().wait(0.01)
        stopper = threading.Thread(target=group.drain)
        stopper.start()
        while not stop_requested():
            threading.Event().wait(0.01)
        late = pool.submit(group.wrap(ran.append), 1)  # queued behind the Ctrl-C
        with pytest.raises(KeyboardInterrupt):
            late.result(30.0)
        release.set()
        stopper.join(30.0)
        assert busy.result() is True
    assert ran == [] and not stop_requested()


def test_group_waits_at_most_its_grace_for_a_worker_that_ignores_the_stop() -> None:
    group = WorkerGroup(grace=0.2)
    release = threading.Event()
    with ThreadPoolExecutor(1) as pool:
        pool.submit(group.wrap(release.wait), 30.0)
        while group.active < 1:
            threading.Event().wait(0.01)
        assert group.drain() is False  # gave up: the worker never checks
        assert not stop_requested()
        release.set()
