"""One Ctrl-C stops work on every thread: :func:`check_interrupt` and :class:`WorkerGroup`.

Python delivers ``SIGINT`` (Ctrl-C) only to the main thread, as
``KeyboardInterrupt``. Work running on other threads (a sweep on dask's
``"threads"`` scheduler, a backend's parallel runs) does not see it, and the
interpreter waits for those threads before it exits: one Ctrl-C would leave
the process running until every simulation in flight has finished.

The remedy is cooperative and costs one flag test per chunk of work:

* Long-running code calls :func:`check_interrupt` between chunks (every
  :meth:`~granflow.core.progress.Progress.update` does, so a backend that
  reports progress needs nothing else). On a worker thread, after a Ctrl-C,
  it raises ``KeyboardInterrupt``; in the main thread it does nothing (the
  signal already arrives there).
* The main thread waits for its workers inside a :class:`WorkerGroup`. When
  ``KeyboardInterrupt`` arrives while it waits, the group sets the stop flag,
  waits (at most ``grace`` seconds) until the workers it started have
  returned, clears the flag and re-raises, so the next call starts clean.

Workers register with :meth:`WorkerGroup.run`, which counts them in and out.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

__all__ = ["WorkerGroup", "check_interrupt", "stop_requested"]

T = TypeVar("T")

_STOP = threading.Event()
_GROUPS = 0  # WorkerGroups draining right now (the flag is cleared when the last ends)
_GROUPS_LOCK = threading.Lock()


def stop_requested() -> bool:
    """Whether a Ctrl-C in the main thread is asking worker threads to stop."""
    return _STOP.is_set()


def check_interrupt() -> None:
    """Raise ``KeyboardInterrupt`` on a worker thread after a Ctrl-C in the main thread.

    Call it between chunks of long work that runs on threads (it is a flag
    test, about 0.1 us). In the main thread it returns at once: ``SIGINT``
    raises there by itself.

    Raises
    ------
    KeyboardInterrupt
        On a thread other than the main thread, while a :class:`WorkerGroup`
        is stopping its workers.
    """
    if _STOP.is_set() and threading.current_thread() is not threading.main_thread():
        raise KeyboardInterrupt("granflow: stopped by Ctrl-C in the main thread")


class WorkerGroup:
    """Worker threads that stop together when the main thread gets Ctrl-C.

    Parameters
    ----------
    grace : float, optional
        Seconds to wait, after a Ctrl-C, for the workers to reach their next
        :func:`check_interrupt` and return (default 5). Workers still running
        after it are left to finish on their own; the interrupt is re-raised
        in any case.

    Examples
    --------
    >>> from concurrent.futures import ThreadPoolExecutor
    >>> group = WorkerGroup()
    >>> with ThreadPoolExecutor(2) as pool, group.waiting():
    ...     squares = list(pool.map(group.wrap(lambda k: k * k), range(4)))
    >>> squares
    [0, 1, 4, 9]
    """

    def __init__(self, grace: float = 5.0) -> None:
        self.grace = float(grace)
        self._active = 0
        self._cond = threading.Condition()

    @property
    def active(self) -> int:
        """How many workers of this group are running now."""
        with self._cond:
            return self._active

    def run(self, func: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Call ``func(*args, **kwargs)`` counted as one running worker."""
        check_interrupt()  # a queued task that starts after Ctrl-C does not run
        with self._cond:
            self._active += 1
        try:
            return func(*args, **kwargs)
        finally:
            with self._cond:
                self._active -= 1
                self._cond.notify_all()

    def wrap(self, func: Callable[..., T]) -> Callable[..., T]:
        """``func`` as a counted worker (for ``pool.map``, ``dask.delayed``)."""

        def counted(*args: Any, **kwargs: Any) -> T:
            return self.run(func, *args, **kwargs)

        counted.__name__ = getattr(func, "__name__", "worker")
        counted.__doc__ = func.__doc__
        return counted

    def drain(self) -> bool:
        """Tell the workers to stop; wait for them (at most ``grace`` s); ``True`` if all did."""
        global _GROUPS
        with _GROUPS_LOCK:
            _GROUPS += 1
            _STOP.set()
        try:
            deadline = time.monotonic() + self.grace
            with self._cond:
                while self._active > 0:
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        return False
                    self._cond.wait(min(left, 0.05))
            return True
        finally:
            with _GROUPS_LOCK:
                _GROUPS -= 1
                if _GROUPS == 0:
                    _STOP.clear()

    @contextmanager
    def waiting(self) -> Iterator[WorkerGroup]:
        """Wrap the main thread's wait for the workers: on Ctrl-C, :meth:`drain`, then re-raise.

        Enter it *inside* a thread pool's ``with`` block: the pool's exit
        waits for its threads, so the workers must have been told to stop
        before it runs.
        """
        try:
            yield self
        except KeyboardInterrupt:
            self.drain()
            raise
