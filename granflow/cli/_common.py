"""What every ``granflow`` command shares: exit statuses, error lines, parsers.

The exit statuses, the one-line error and warning format, and the
argument-parser plumbing.

This module imports nothing heavy (``granflow --version`` and
``granflow models`` stay fast); the command modules import their layers lazily.
"""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn, TextIO

__all__ = [
    "DEFAULT_OUTDIR",
    "EXIT_BUG",
    "EXIT_ERROR",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_USAGE",
    "PROG",
    "UsageError",
    "debug_parent",
]

#: Exit statuses.
EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_BUG = 3
EXIT_INTERRUPTED = 130

PROG = "granflow"
DEFAULT_OUTDIR = "granflow-out"


class UsageError(Exception):
    """A malformed command line (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, raised as :class:`UsageError`."""

    def error(self, message: str) -> NoReturn:
        hint = f"; see '{self.prog} --help'"
        raise UsageError(f"{message}{hint}")


def debug_parent() -> argparse.ArgumentParser:
    """A parent parser with ``--debug``, so it works before and after the command."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--debug",
        action="store_true",
        default=argparse.SUPPRESS,
        help="show the full traceback of an error",
    )
    return common


# ----------------------------------------------------------- errors, warnings
def _message(exc: BaseException) -> str:
    """One line describing ``exc`` (exception groups are flattened)."""
    from granflow.exceptions import GranflowError

    if isinstance(exc, BaseExceptionGroup):
        parts = [_message(e) for e in exc.exceptions]
        text = f"{exc.message}: " + "; ".join(parts)
    elif isinstance(exc, GranflowError):  # its own words (a FileWriteError is an OSError too)
        text = str(exc) or type(exc).__name__
    elif isinstance(exc, OSError) and exc.strerror and exc.filename:
        text = f"{exc.filename}: {exc.strerror}"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def _expected(exc: BaseException) -> bool:
    """Whether ``exc`` is a user-facing error, not a bug.

    A granflow error, a file problem, or a warning the user turned into an
    error with ``-W error``.
    """
    from granflow.exceptions import GranflowError

    if isinstance(exc, BaseExceptionGroup):
        return all(_expected(e) for e in exc.exceptions)
    return isinstance(exc, GranflowError | OSError | Warning)


def _error_line(message: str) -> None:
    sys.stderr.write(f"{PROG}: error: {message}\n")
    sys.stderr.flush()


def _warning_line(message: str, stream: TextIO | None = None) -> None:
    stream = stream or sys.stderr
    stream.write(f"{PROG}: warning: {' '.join(message.split())}\n")
    stream.flush()


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    """:func:`warnings.showwarning` replacement: one ``granflow: warning:`` line."""
    _warning_line(str(message), file)
