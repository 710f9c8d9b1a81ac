"""One progress reporter for every long task (simulations, fits, sweeps, benchmarks).

On a terminal it keeps one live line per task, rewritten in place at most
every ``interval`` seconds::

    spot silo W=5.3d: 42.0% (0.63 of 1.5 s simulated) 12.1 s elapsed, about 16.7 s left

When stderr is not a terminal (a log file, CI, a pipe) it writes plain lines
instead, at most every ``plain_interval`` seconds and once at the end, so a
log shows progress without carriage returns. ``enabled=False`` silences it;
``callback(done, total)`` receives every update (a GUI, a test). It is
thread-safe: parallel parts (runs on threads) report their own share with
:meth:`Progress.update_part` and the line shows their sum.

The reporter is written here rather than taken from tqdm or rich because it
needs plain periodic lines when the output is not a terminal and summed
per-thread parts, and it should cost nothing when disabled.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import IO, Any

from granflow.core.interrupt import check_interrupt

__all__ = ["Progress", "format_seconds"]


def format_seconds(seconds: float) -> str:
    """``'12.3 s'``, ``'4 min 05 s'`` or ``'1 h 02 min'`` (for progress lines and logs)."""
    if not seconds >= 0.0 or seconds == float("inf"):
        return "?"
    if seconds < 60.0:
        return f"{seconds:.1f} s"
    if seconds < 3600.0:
        m, s = divmod(int(round(seconds)), 60)
        return f"{m} min {s:02d} s"
    h, m = divmod(int(round(seconds / 60.0)), 60)
    return f"{h} h {m:02d} min"


class Progress:
    """A TTY-aware progress line for one task with a known total.

    Parameters
    ----------
    label : str
        What runs (``"spot silo W=5.3d"``, ``"granflow sweep"``).
    total : float
        The amount of work when done, in ``unit`` (simulated seconds, steps,
        tasks). Must be positive; a non-positive total shows no percentage.
    unit : str, optional
        Unit of ``done`` and ``total`` in the line (``"s simulated"``,
        ``"steps"``, ``"tasks"``); empty shows only the percentage.
    enabled : bool or None, optional
        ``None`` (default): report when stderr is a terminal, or as plain
        lines otherwise only if ``plain`` is true. ``False``: silent.
        ``True``: always report.
    plain : bool, optional
        Whether a non-terminal stream gets plain lines when ``enabled`` is
        ``None`` (default ``False``: libraries stay quiet in logs unless asked).
    callback : callable, optional
        ``callback(done, total)`` on every update, whatever ``enabled`` says.
    stream : file-like, optional
        Where to write (default ``sys.stderr``, looked up at each write).
    interval, plain_interval : float, optional
        Minimum seconds between redraws on a terminal (0.25) and between
        plain lines (10).
    """

    def __init__(
        self,
        label: str,
        total: float,
        *,
        unit: str = "",
        enabled: bool | None = None,
        plain: bool = False,
        callback: Callable[[float, float], Any] | None = None,
        stream: IO[str] | None = None,
        interval: float = 0.25,
        plain_interval: float = 10.0,
    ) -> None:
        self.label = label
        self.total = float(total)
        self.unit = unit
        self.callback = callback
        self._stream = stream
        out = self.stream
        tty = bool(getattr(out, "isatty", lambda: False)())
        self.live = tty
        if enabled is None:
            self.enabled = tty or plain
        else:
            self.enabled = bool(enabled)
        self.interval = interval if tty else plain_interval
        self.done = 0.0
        self._t0 = time.perf_counter()
        self._last = -float("inf")
        self._parts: dict[int, float] = {}
        self._lock = threading.Lock()
        self._drawn = False
        self._closed = False

    @property
    def stream(self) -> IO[str]:
        """The output stream (``sys.stderr`` unless one was given)."""
        return self._stream if self._stream is not None else sys.stderr

    @property
    def elapsed(self) -> float:
        """Seconds since the reporter was made."""
        return time.perf_counter() - self._t0

    def remaining(self) -> float:
        """Estimated seconds left, by linear extrapolation (``inf`` before any progress)."""
        if self.done <= 0.0 or self.total <= 0.0:
            return float("inf")
        return max(self.elapsed * (self.total - self.done) / self.done, 0.0)

    def line(self) -> str:
        """The current progress line (without line ending)."""
        parts = [f"{self.label}:"]
        if self.total > 0.0:
            frac = min(max(self.done / self.total, 0.0), 1.0)
            parts.append(f"{100.0 * frac:5.1f}%")
            if self.unit:
                parts.append(f"({self.done:.4g} of {self.total:.4g} {self.unit})")
        elif self.unit:
            parts.append(f"{self.done:.4g} {self.unit}")
        text = " ".join(parts + [f"{format_seconds(self.elapsed)} elapsed"])
        if 0.0 < self.done < self.total:
            text += f", about {format_seconds(self.remaining())} left"
        return text

    def update(self, done: float) -> None:
        """Report that ``done`` of ``total`` is finished.

        On a worker thread this is also where a Ctrl-C in the main thread
        arrives (``granflow.core.interrupt.check_interrupt``): long
        work that reports progress per chunk stops at its next chunk.
        """
        check_interrupt()
        with self._lock:
            self.done = float(done)
            if self.callback is not None:
                self.callback(self.done, self.total)
            if not self.enabled or self._closed:
                return
            now = time.perf_counter()
            finished = self.total > 0.0 and self.done >= self.total
            if now - self._last < self.interval and not (finished and self.live):
                return
            self._last = now
            self._write()

    def advance(self, amount: float = 1.0) -> None:
        """Add ``amount`` to what is done (a task counter)."""
        self.update(self.done + amount)

    def update_part(self, part: int, done: float) -> None:
        """Report that part ``part`` (one of several parallel runs) has done ``done``."""
        with self._lock:
            self._parts[part] = float(done)
            total = sum(self._parts.values())
        self.update(total)

    def write(self, message: str) -> None:
        """Write ``message`` as a line of its own (a log line during a long task).

        On a terminal the live line is cleared first and drawn again below the
        message; elsewhere, and when the reporter is disabled, the message is
        simply written. Callers decide whether to write at all.
        """
        with self._lock:
            out = self.stream
            if self.enabled and self.live and self._drawn and not self._closed:
                out.write("\r" + message + "\x1b[K\n" + self.line() + "\x1b[K")
            else:
                out.write(message + "\n")
            out.flush()

    def _write(self) -> None:
        out = self.stream
        if self.live:
            out.write("\r" + self.line() + "\x1b[K")
            self._drawn = True
        else:
            out.write(self.line() + "\n")
        out.flush()

    def close(self, message: str | None = None) -> None:
        """End the line; a final ``message`` replaces it (``"done in 12 s"``)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if not self.enabled:
                return
            out = self.stream
            text = f"{self.label}: {message}" if message is not None else self.line()
            if self.live:
                out.write("\r" + text + "\x1b[K\n")
            else:
                out.write(text + "\n")
            out.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
