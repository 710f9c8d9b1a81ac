"""Files: atomic writes (a temporary file beside the target, then a rename), safe reads.

Writing
-------
:func:`atomic_path` yields a temporary path ``.<name>.<pid>-<host>.<random>.tmp``
beside the target and renames it over the target only when the body
succeeds; on any exception (``KeyboardInterrupt`` included) the temporary
file is removed and the target is untouched. :func:`atomic_group` does the
same for several targets at once (:func:`atomic_write_group`, all or none:
``granflow run``'s result and scene file). A failure names the *target*, never the hidden temporary
file: :class:`FileWriteError` ("no space left writing FILE", "cannot write
FILE: permission denied ..."), an :class:`OSError` and a granflow error.

Temporary files left by a killed writer are removed on the next write to the
same target (:func:`remove_stale_temps`): those written on this machine (the
``<host>`` tag) by a process (``<pid>``) that is gone and not modified for
:data:`DEAD_WRITER_AGE_S`, and any not modified for :data:`STALE_AGE_S` (a
writer on another machine sharing the directory, or a file from a version
without the tags). A running writer's temporary file is never removed (it
is modified as the writer goes; a file of a live process is kept).

:func:`deferred_interrupt` holds SIGINT back during a write that must not
be interrupted inside a library's lock (the netCDF writer), and raises the
``KeyboardInterrupt`` at the next safe point.

Reading
-------
:func:`read_input` reads a small input file (a scene or sweep TOML) only
from a regular file and only up to a size cap: a FIFO does not block, a link
to ``/dev/zero`` is not read until memory runs out; :func:`read_error` and
:func:`file_kind` word the reasons (also for the netCDF reader, which opens
archives itself).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import secrets
import signal
import socket
import stat
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import FrameType
from typing import NoReturn

from granflow.exceptions import GranflowError

__all__ = [
    "DEAD_WRITER_AGE_S",
    "INPUT_CAP_BYTES",
    "STALE_AGE_S",
    "FileWriteError",
    "atomic_path",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_group",
    "deferred_interrupt",
    "file_kind",
    "read_error",
    "read_input",
    "remove_stale_temps",
]

#: A temporary file whose writer process (on this machine) is gone is stale when it
#: has not been modified for this many seconds.
DEAD_WRITER_AGE_S = 10.0
#: Any temporary file of ours not modified for this many seconds is stale.
STALE_AGE_S = 3600.0
#: Largest input file :func:`read_input` reads by default (bytes; 1 MiB).
INPUT_CAP_BYTES = 1 << 20

# .<name>.<pid>-<host>.<mkstemp's 8 characters><suffix>.tmp, and the older
# .<name>.<8 characters><suffix>.tmp
_TAIL = r"(?:(?P<pid>\d{1,10})-(?P<host>[0-9a-f]{6})\.)?[a-z0-9_]{8}[^/]*\.tmp"
#: This machine's tag in temporary file names.
_HOST = hashlib.sha1(socket.gethostname().encode(), usedforsecurity=False).hexdigest()[:6]
_TEMP = re.compile(rf"^\.(?P<name>.+?)\.{_TAIL}$")
_TEMP_TAIL = re.compile(rf"^{_TAIL}$")
_FULL = frozenset({errno.ENOSPC, errno.EDQUOT})
#: Free space below which a write error from a library (HDF5 says only "HDF error") is
#: taken for a full disk (bytes).
_NEARLY_FULL = 1 << 20


class FileWriteError(GranflowError, OSError):
    """Writing a file failed (disk full, read-only directory ...); names the target.

    An :class:`OSError` (``errno``, ``filename`` = the target) and a granflow
    error; the old file, if any, is untouched.
    """

    def __init__(self, code: int, reason: str, target: os.PathLike[str] | str) -> None:
        super().__init__(code, reason, str(target))
        self.reason = reason

    def __str__(self) -> str:
        if self.errno in _FULL:
            return f"no space left writing {self.filename}"
        return f"cannot write {self.filename}: {self.reason}"

    @staticmethod
    def make(code: int, reason: str, target: os.PathLike[str] | str) -> FileWriteError:
        """The error for ``code``; also a :class:`PermissionError` etc. where Python has one."""
        return _BY_ERRNO.get(code, FileWriteError)(code, reason, target)


class _PermissionWriteError(FileWriteError, PermissionError):
    __doc__ = FileWriteError.__doc__


class _NotFoundWriteError(FileWriteError, FileNotFoundError):
    __doc__ = FileWriteError.__doc__


class _IsADirectoryWriteError(FileWriteError, IsADirectoryError):
    __doc__ = FileWriteError.__doc__


class _NotADirectoryWriteError(FileWriteError, NotADirectoryError):
    __doc__ = FileWriteError.__doc__


_BY_ERRNO: dict[int, type[FileWriteError]] = {
    errno.EACCES: _PermissionWriteError, errno.EPERM: _PermissionWriteError,
    errno.ENOENT: _NotFoundWriteError, errno.EISDIR: _IsADirectoryWriteError,
    errno.ENOTDIR: _NotADirectoryWriteError,
}


# ---------------------------------------------------------------- interrupts
@contextlib.contextmanager
def deferred_interrupt() -> Iterator[Callable[[], None]]:
    """Hold SIGINT back; yield ``checkpoint()``, which raises a pending interrupt.

    In the main thread (where Python delivers signals) with the default
    handler installed, a Ctrl-C only sets a flag; ``checkpoint()`` raises
    ``KeyboardInterrupt`` at a point the caller chose, and leaving the block
    raises it if it was not raised yet. A second Ctrl-C raises at once (to
    force a way out). Elsewhere (another thread, a custom handler) this is a
    no-op and ``checkpoint()`` does nothing.
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield _no_checkpoint
        return
    hits: list[int] = []

    def handler(signum: int, frame: FrameType | None) -> None:
        hits.append(signum)
        if len(hits) > 1:
            raise KeyboardInterrupt

    def checkpoint() -> None:
        if hits:
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield checkpoint
    finally:
        signal.signal(signal.SIGINT, previous)
    checkpoint()


def _no_checkpoint() -> None:
    return None


# ---------------------------------------------------------------- stale temps
def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):  # another user's, or not a pid
        return pid > 0
    return True


def remove_stale_temps(directory: os.PathLike[str] | str, name: str | None = None) -> list[Path]:
    """Remove the stale temporary files of :func:`atomic_path` in ``directory``.

    Parameters
    ----------
    directory : path
        The folder to clean.
    name : str, optional
        Only the temporary files of this target (file name); default all of
        ours (for instance every task file of a sweep store when it resumes).

    Returns
    -------
    list of pathlib.Path
        The files removed. Only regular files named by our pattern are
        considered. One written on this machine is removed when the process
        that wrote it is no longer running and it was not modified for
        :data:`DEAD_WRITER_AGE_S` seconds (never while its writer runs); one
        from another machine or an older version when it was not modified
        for :data:`STALE_AGE_S` seconds.
    """
    removed: list[Path] = []
    now = time.time()
    prefix = None if name is None else f".{name}."
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for entry in entries:
        if prefix is None:
            match = _TEMP.match(entry.name)
        elif entry.name.startswith(prefix):
            match = _TEMP_TAIL.match(entry.name[len(prefix):])
        else:
            continue
        if match is None:
            continue
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if not stat.S_ISREG(st.st_mode):
            continue
        age = now - st.st_mtime
        pid = match["pid"]
        if pid is not None and match["host"] == _HOST:  # ours: stale when its writer is gone
            stale = (int(pid) != os.getpid() and not _alive(int(pid))
                     and age > DEAD_WRITER_AGE_S)
        else:  # another machine's or an older version's: stale when long untouched
            stale = age > STALE_AGE_S
        if stale:
            with contextlib.suppress(OSError):
                os.unlink(entry.path)
                removed.append(Path(entry.path))
    return removed


# ---------------------------------------------------------------- writing
def _free_bytes(directory: Path) -> int | None:
    """Bytes this process may still write on ``directory``'s file system (None: unknown)."""
    try:
        st = os.statvfs(directory)
    except (OSError, AttributeError):
        return None
    blocks = st.f_bfree if hasattr(os, "geteuid") and os.geteuid() == 0 else st.f_bavail
    return blocks * st.f_frsize


def _write_error(exc: BaseException, target: Path, tmp: Path | None) -> FileWriteError | None:
    """The :class:`FileWriteError` naming ``target`` that ``exc`` stands for, if any.

    Call it before the temporary file is removed: a full disk is recognised
    by its free space when a library hides the ``ENOSPC`` (HDF5 says "HDF
    error", netCDF even "Permission denied").
    """
    if isinstance(exc, FileWriteError):
        if tmp is not None and exc.filename == str(tmp):
            return FileWriteError.make(exc.errno or errno.EIO, exc.reason, target)
        return None
    if not isinstance(exc, OSError | RuntimeError) or isinstance(exc, GranflowError):
        return None
    if isinstance(exc, OSError) and exc.errno in _FULL:
        return FileWriteError.make(exc.errno, "no space left on the device", target)
    free = _free_bytes(target.parent)
    if free is not None and free < _NEARLY_FULL:
        return FileWriteError.make(errno.ENOSPC, f"no space left on the device ({exc})", target)
    if isinstance(exc, OSError) and exc.errno is not None:
        names = {str(target), str(target.parent)} | ({str(tmp)} if tmp else set())
        if exc.filename is None or str(exc.filename) in names:
            reason = exc.strerror or str(exc)
            if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
                reason += " (is the directory read-only?)"
            return FileWriteError.make(exc.errno, reason, target)
    return None


def _make_temp(target: Path, suffix: str) -> Path:
    if target.is_dir():
        msg = f"cannot write {str(target)!r}: it is a directory"
        raise IsADirectoryError(msg)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(target.parent, target.name)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}-{_HOST}.",
                                   suffix=suffix + ".tmp", dir=target.parent)
    except OSError as exc:  # it names the temporary file mkstemp tried
        tried = Path(exc.filename) if isinstance(exc.filename, str) else None
        err = _write_error(exc, target, tried)
        if err is None:
            raise
        raise err from None
    os.close(fd)
    return Path(tmp)


def _discard(tmp: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()


@contextlib.contextmanager
def atomic_path(target: Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it over ``target`` on success.

    On any exception the temporary file is removed and ``target`` is left
    untouched (an existing file keeps its old content). An :class:`OSError`
    of the write (or a library error on a full disk) becomes a
    :class:`FileWriteError` naming ``target``.
    """
    target = Path(target)
    tmp: Path | None = None
    try:
        tmp = _make_temp(target, suffix)
        yield tmp
        _finish([tmp], [target])
    except BaseException as exc:
        _fail(exc, [tmp] if tmp else [], [target])


def atomic_write_group(writers: Mapping[Path, Callable[[Path], object]]) -> list[Path]:
    """Call each ``writer(tmp_path)``, then rename all into place: all or none.

    Each temporary file is made just before its writer runs. A failure (a
    :class:`FileWriteError` naming the target being written, a
    ``KeyboardInterrupt`` ...) leaves every target as it was; when a rename
    fails (rare: every temporary file is complete by then) the targets
    renamed before it get their old content back. SIGINT is held back while
    renaming.
    """
    targets = [Path(t) for t in writers]
    temps: list[Path] = []
    try:
        for target, writer in zip(targets, writers.values(), strict=True):
            temps.append(_make_temp(target, ""))
            writer(temps[-1])
        _finish(temps, targets)
    except BaseException as exc:
        _fail(exc, temps, targets[:len(temps)] or targets[:1])
    return targets


def _finish(temps: list[Path], targets: list[Path]) -> None:
    for tmp, target in zip(temps, targets, strict=True):
        # mkstemp creates the file private (0600): give it the permissions a
        # plain open() would (an existing target keeps its own)
        os.chmod(tmp, _mode_for(target))
    with deferred_interrupt():
        _commit(temps, targets)


def _fail(exc: BaseException, temps: list[Path], targets: list[Path]) -> NoReturn:
    """Remove ``temps`` and raise: ``exc``, or the :class:`FileWriteError` it stands for.

    The last target is the one being written when ``exc`` came.
    """
    err = _write_error(exc, targets[-1], temps[-1] if len(temps) == len(targets) else None)
    for tmp in temps:
        _discard(tmp)
    if err is not None:
        raise err from exc
    raise exc


def _commit(temps: list[Path], targets: list[Path]) -> None:
    """Rename ``temps`` over ``targets``; undo the renames done if one fails.

    The old targets are kept as hard links until all renames are done (no
    data is copied); where a link cannot be made (a file system without hard
    links) that target cannot be rolled back and keeps its new content.
    """
    if len(targets) == 1:
        os.replace(temps[0], targets[0])
        return
    backups: list[Path | None] = []  # None: the target did not exist
    kept: list[bool] = []  # False: it existed but could not be backed up
    done: list[int] = []
    try:
        for target in targets:
            backup = target.with_name(
                f".{target.name}.{os.getpid()}-{_HOST}.{secrets.token_hex(4)}.backup.tmp")
            try:
                os.link(target, backup)
            except FileNotFoundError:
                backups.append(None)
                kept.append(True)
            except OSError:
                backups.append(None)
                kept.append(False)
            else:
                backups.append(backup)
                kept.append(True)
        for i, (tmp, target) in enumerate(zip(temps, targets, strict=True)):
            os.replace(tmp, target)
            done.append(i)
    except BaseException:
        for i in reversed(done):
            old = backups[i]
            with contextlib.suppress(OSError):
                if old is not None:
                    os.replace(old, targets[i])
                elif kept[i]:
                    targets[i].unlink()
        raise
    finally:
        for old in backups:
            if old is not None:
                _discard(old)


def _mode_for(target: Path) -> int:
    """Permission bits for ``target``: its current ones, else 0o666 less the umask."""
    try:
        return target.stat().st_mode & 0o7777
    except FileNotFoundError:
        mask = os.umask(0o022)  # read the umask (set back at once)
        os.umask(mask)
        return 0o666 & ~mask


def atomic_write_bytes(target: Path, data: bytes) -> Path:
    """Write ``data`` to ``target`` atomically and return ``target``."""
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(target)


def atomic_write(target: Path, writer: Callable[[Path], object], suffix: str = "") -> Path:
    """Call ``writer(tmp_path)`` and rename the result over ``target`` atomically."""
    with atomic_path(target, suffix=suffix) as tmp:
        writer(tmp)
    return Path(target)


# ---------------------------------------------------------------- reading
def read_error(exc: OSError) -> str:
    """What an :class:`OSError` of opening or reading a file means, in a few words."""
    if exc.errno == errno.ENOENT:
        return "no such file"
    if exc.errno == errno.ELOOP:
        return "a symbolic link loop (too many levels of symbolic links)"
    return exc.strerror or str(exc)


_KINDS = [(stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket")]


def file_kind(mode: int) -> str:
    """"a directory", "a FIFO (named pipe)", ... for a ``st_mode`` that is not a regular file."""
    return next((name for test, name in _KINDS if test(mode)), "a special file")


def _open_regular(path: Path, what: str, error: type[Exception]) -> tuple[int, os.stat_result]:
    """Open ``path`` for reading without blocking; it must be a regular file."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        msg = f"cannot read {what} {str(path)!r}: {read_error(exc)}"
        raise error(msg) from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        kind = file_kind(st.st_mode)
        msg = f"cannot read {what} {str(path)!r}: it is {kind}, not a regular file"
        raise error(msg)
    return fd, st


def read_input(path: os.PathLike[str] | str, what: str, error: type[Exception],
               cap: int = INPUT_CAP_BYTES) -> bytes:
    """The bytes of a small input file, read only from a regular file, at most ``cap``.

    Parameters
    ----------
    path : path
        The file.
    what : str
        How errors name it ("scene file").
    error : exception class
        Raised (naming the file and the cause) for a missing or unreadable
        file, a symbolic link loop, a directory, FIFO or device, or a file
        larger than ``cap`` bytes.
    cap : int
        Size limit (bytes); default :data:`INPUT_CAP_BYTES` (1 MiB).
    """
    path = Path(path)
    fd, st = _open_regular(path, what, error)
    try:
        if st.st_size > cap:
            msg = (f"cannot read {what} {str(path)!r}: it is {st.st_size} bytes, more than "
                   f"the {cap}-byte limit for {what}s")
            raise error(msg)
        chunks: list[bytes] = []
        size = 0
        while size <= cap:
            try:
                chunk = os.read(fd, cap + 1 - size)
            except OSError as exc:
                msg = f"cannot read {what} {str(path)!r}: {read_error(exc)}"
                raise error(msg) from None
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > cap:
            msg = f"cannot read {what} {str(path)!r}: it grew past the {cap}-byte limit"
            raise error(msg)
    finally:
        os.close(fd)
    return b"".join(chunks)

