"""netCDF archive: CF-1.10 files written atomically, read back exactly.

:func:`to_netcdf` validates a field or tracks dataset, encodes its
attributes into netCDF-safe values and writes a zlib-compressed netCDF4 file
through a temporary file beside the target (renamed into place only on
success). :func:`open_dataset` reads it back so that
``open_dataset(to_netcdf(ds, path)).identical(ds)`` holds, attribute types
included.

netCDF attributes hold only strings, numbers and 1-D numeric arrays, so
attributes of other types are encoded and their Python type is recorded in
the global attribute ``granflow_encoding`` (JSON, one tag per encoded
attribute):

========================  ===========================  ================
attribute value           stored as                    tag
========================  ===========================  ================
``str``                   string                       (none)
numpy number scalar       that dtype                   (none)
``int`` / ``float``       int64 / float64              ``int``/``float``
``bool``, ``numpy.bool_`` int8 0 or 1                  ``bool``/``npbool``
``None``                  empty string                 ``none``
``dict``/``list``/tuple   JSON string                  ``dict``/``list``/``tuple``
``numpy.ndarray``         flat array (bool as int8)    ``[array, dtype, shape]``
========================  ===========================  ================

CF adjustments made only in the file and undone on reading: coordinate
variables get no ``_FillValue``; the ``time`` coordinate's units ``s`` become
``seconds since 1970-01-01 00:00:00`` (CF 4.4 requires a reference time; the
date is a placeholder for the start of the record, said in ``comment``).
Tracks files are CF discrete-sampling-geometry trajectory collections in the
orthogonal multidimensional representation (CF 1.10 section 9.3.1): shared
``time(time)``, instance variable ``particle`` with ``cf_role =
"trajectory_id"``, positions ``x(particle, time)`` and ``z(particle, time)``.

Writing goes through xarray's netCDF4 store in chunk-aligned blocks of at
most ``BLOCK_ELEMENTS`` values with SIGINT held back: one Ctrl-C is
raised between two blocks, outside the library's lock (``Dataset.to_netcdf``
writes a variable in one call, and a Ctrl-C during it deadlocked in the
store's close), so a large write stops within a fraction of a second, the
old file stays and no temporary file is left. A full disk or a read-only
directory is a :class:`granflow.core._files.FileWriteError` naming the file.
Reading refuses anything but a regular file (a FIFO, a device) up front.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import stat
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from granflow.core._files import atomic_write, deferred_interrupt, file_kind, read_error
from granflow.core.schema import SCHEMA_VERSION, validate
from granflow.exceptions import SchemaError

__all__ = ["BLOCK_ELEMENTS", "ENCODING_ATTR", "decode", "netcdf_writer", "open_dataset",
           "to_netcdf"]

#: Global attribute recording how attributes were encoded (JSON).
ENCODING_ATTR = "granflow_encoding"
_TIME_UNITS = "seconds since 1970-01-01 00:00:00"
_TIME_COMMENT = (
    "elapsed time since the start of the record; the reference date is a placeholder "
    "required by CF (granflow stores units 's')"
)
#: Attribute names xarray or netCDF interpret while encoding or decoding.
_RESERVED = frozenset(
    {"_FillValue", "missing_value", "scale_factor", "add_offset", "coordinates", "dtype",
     "_Unsigned", "_Encoding", "compress", "bounds", "grid_mapping", "cell_measures"}
)
#: Largest number of values written in one call to the netCDF library (and in one
#: chunk): between two blocks a pending Ctrl-C is raised (about 0.2 s of zlib work).
BLOCK_ELEMENTS = 1 << 19
#: HDF5 chunk cache of a variable being written (bytes; see :func:`_chunking`).
_CHUNK_CACHE_BYTES = 1 << 20
_DATA_KINDS = "biuf"
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_ALLOWED = (
    "str, int, float, bool, None, numpy numeric scalars or arrays, "
    "and JSON-serialisable dict/list/tuple"
)


# -- attribute encoding ------------------------------------------------------
def _encode_value(where: str, name: str, value: Any) -> tuple[Any, Any]:
    """Return ``(netCDF value, tag or None)`` for one attribute."""
    if isinstance(value, np.generic) and value.dtype.kind in "iuf" and value.dtype != np.float16:
        return value, None  # numpy number scalars come back with their dtype
    if isinstance(value, str):
        if "\x00" in value:
            raise SchemaError(f"{where} attribute {name!r} contains a NUL character; "
                              "netCDF strings cannot")
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise SchemaError(f"{where} attribute {name!r} is not valid UTF-8 text") from None
        return str(value), "npstr" if type(value) is np.str_ else None
    if isinstance(value, bool | np.bool_):
        return np.int8(bool(value)), "bool" if isinstance(value, bool) else "npbool"
    if value is None:
        return "", "none"
    if isinstance(value, int):
        if not -(2**63) <= value < 2**63:
            raise SchemaError(f"{where} attribute {name!r} = {value} does not fit in int64")
        return np.int64(value), "int"
    if isinstance(value, float):
        return np.float64(value), "float"
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf" and value.dtype != np.float16:
        flat = value.astype(np.int8) if value.dtype.kind == "b" else value
        return np.ascontiguousarray(flat.ravel()), ["array", value.dtype.str, list(value.shape)]
    if isinstance(value, dict | list | tuple):
        tag = type(value).__name__
        try:
            text = json.dumps(value, allow_nan=False, ensure_ascii=False)
            back = json.loads(text)
            same = (tuple(back) if tag == "tuple" else back) == value
        except RecursionError:
            msg = (f"{where} attribute {name!r} is nested too deeply to store "
                   f"(more levels than Python's recursion limit, {sys.getrecursionlimit()})")
            raise SchemaError(msg) from None
        except (TypeError, ValueError) as exc:
            msg = (
                f"{where} attribute {name!r} cannot be stored as JSON ({exc}); "
                f"allowed: {_ALLOWED}"
            )
            raise SchemaError(msg) from None
        if not same:
            msg = (
                f"{where} attribute {name!r} does not survive a JSON round trip exactly "
                "(nested tuples or non-string keys?); use lists and string keys"
            )
            raise SchemaError(msg)
        return text, tag
    msg = (
        f"{where} attribute {name!r} has unsupported type {type(value).__name__}; "
        f"allowed: {_ALLOWED}"
    )
    raise SchemaError(msg)


def _decode_value(value: Any, tag: Any) -> Any:
    """Invert :func:`_encode_value` given the raw value read from the file."""
    if tag is None:
        return value
    if isinstance(tag, list):
        _, dtype, shape = tag
        return np.asarray(value).astype(np.dtype(dtype)).reshape(shape)
    if tag in ("int", "float", "bool"):
        return {"int": int, "float": float, "bool": bool}[tag](np.asarray(value).item())
    if tag == "npbool":
        return np.bool_(np.asarray(value).item())
    if tag == "npstr":
        return np.str_(value)
    if tag == "none":
        return None
    if tag in ("dict", "list", "tuple"):
        back = json.loads(value)
        return tuple(back) if tag == "tuple" else back
    raise ValueError(f"unknown attribute tag {tag!r}")


def _decode_attrs(path: str, where: str, attrs: Mapping[Any, Any],
                  tags: Mapping[str, Any]) -> dict[Any, Any]:
    out = {}
    for key, value in attrs.items():
        try:
            out[key] = _decode_value(value, tags.get(key))
        except RecursionError:
            msg = f"{path!r}: {where} attribute {key!r} is nested too deeply to decode"
            raise SchemaError(msg) from None
    return out


def _encode_attrs(where: str, attrs: Mapping[Any, Any], tags: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in attrs.items():
        if (not isinstance(name, str) or not name or "/" in name or name.startswith("_")
                or name in _RESERVED):
            msg = (
                f"{where} attribute name {name!r} is not allowed: names must be non-empty strings "
                f"without '/', not starting with '_', and not one of {sorted(_RESERVED)}"
            )
            raise SchemaError(msg)
        out[name], tag = _encode_value(where, name, value)
        if tag is not None:
            tags[name] = tag
    return out


# -- writing -----------------------------------------------------------------
def _chunks(var: xr.Variable, kind: str) -> tuple[int, ...]:
    """Chunk shape: one (run, time) plane of a field; time/particle blocks of tracks.

    A chunk holds at most ``BLOCK_ELEMENTS`` values (a larger plane is
    split along its leading axes).
    """
    sizes = dict(zip(var.dims, var.shape, strict=True))
    time_chunk = max(1, min(sizes.get("time", 1), 1024))
    out = []
    for dim, n in sizes.items():
        if dim == "run" or (dim == "time" and kind == "field"):
            out.append(1)
        elif dim == "time":
            out.append(time_chunk)
        elif dim == "particle":
            out.append(max(1, min(n, 131072 // time_chunk)))
        else:
            out.append(max(1, n))
    for axis in range(len(out)):  # at most BLOCK_ELEMENTS per chunk (one Ctrl-C-safe block)
        total = math.prod(out)
        if total <= BLOCK_ELEMENTS:
            break
        out[axis] = max(1, out[axis] * BLOCK_ELEMENTS // total)
    return tuple(out)


def _encode(ds: xr.Dataset) -> tuple[xr.Dataset, dict[str, dict[str, Any]]]:
    """A netCDF-ready copy of ``ds`` and the per-variable encoding for xarray."""
    if ENCODING_ATTR in ds.attrs:
        raise SchemaError(f"global attribute {ENCODING_ATTR!r} is reserved for granflow.io")
    out = ds.copy(deep=False)
    out.encoding = {}
    manifest: dict[str, Any] = {"attrs": {}, "cf": {}}
    encoding: dict[str, dict[str, Any]] = {}
    kind = str(ds.attrs.get("granflow_kind"))
    for name, var in out.variables.items():
        if not isinstance(name, str) or not name or "/" in name:
            raise SchemaError(f"variable name {name!r} is not allowed in netCDF")
        dtype = var.dtype
        if dtype.kind not in _DATA_KINDS or dtype == np.float16:
            msg = (
                f"variable {name!r} has dtype {dtype}; netCDF archives allow bool, "
                "integer, float32 and float64"
            )
            raise SchemaError(msg)
        tags: dict[str, Any] = {}
        var.attrs = _encode_attrs(f"variable {name!r}", var.attrs, tags)
        if tags:
            manifest["attrs"][name] = tags
        var.encoding = {}
        enc: dict[str, Any] = {"zlib": True, "complevel": 4}
        if name in out.dims:
            enc["_FillValue"] = None  # CF 2.5.1: coordinate variables have no missing values
        elif dtype.kind == "f":
            enc["_FillValue"] = np.nan
            enc["chunksizes"] = _chunks(var, kind)
        else:
            enc["chunksizes"] = _chunks(var, kind)
        encoding[name] = enc
    if "time" in out.dims and "time" in out.variables and out["time"].attrs.get("units") == "s":
        time_attrs = out.variables["time"].attrs
        manifest["cf"]["time"] = {
            "units": "s", **({} if "comment" in time_attrs else {"comment": None})
        }
        time_attrs["units"] = _TIME_UNITS
        time_attrs.setdefault("comment", _TIME_COMMENT)
    global_tags: dict[str, Any] = {}
    out.attrs = _encode_attrs("global", ds.attrs, global_tags)
    manifest["attrs"][""] = global_tags
    out.attrs[ENCODING_ATTR] = json.dumps(manifest, sort_keys=True)
    return out, encoding


def _as_path(path: object) -> Path:
    if not isinstance(path, str | os.PathLike):
        msg = f"path must be a string or os.PathLike, got {path!r} of type {type(path).__name__}"
        raise SchemaError(msg)
    return Path(path)


def to_netcdf(ds: xr.Dataset, path: str | os.PathLike[str]) -> Path:
    """Write a granflow dataset to a CF-1.10 netCDF4 file, atomically.

    Parameters
    ----------
    ds : xarray.Dataset
        A field or tracks dataset; validated (:func:`granflow.validate`) and
        its attributes checked before anything is written.
    path : str or os.PathLike
        Target file. It is written through a temporary file in the same
        directory and renamed into place, so a failure leaves no partial file
        and an existing file untouched.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    SchemaError
        If ``ds`` is not a valid granflow dataset, or a variable or attribute
        cannot be stored exactly (the message names it and what is allowed).
    FileWriteError
        (an :class:`OSError`) naming ``path``: "no space left writing
        FILE", a read-only directory ...

    Notes
    -----
    One Ctrl-C stops the write within about a second (the data go out in
    blocks of at most ``BLOCK_ELEMENTS`` values, and the interrupt is
    raised between two blocks, never inside the netCDF library's lock); the
    old file stays and the temporary file is removed.
    """
    path = _as_path(path)
    return atomic_write(path, netcdf_writer(ds, path))


def netcdf_writer(ds: xr.Dataset, path: str | os.PathLike[str]) -> Callable[[Path], None]:
    """Validate and encode ``ds`` now; return ``write(tmp)``, which writes it to ``tmp``.

    :func:`to_netcdf` is ``atomic_write(path, netcdf_writer(ds, path))``;
    writers of several files at once (``granflow run``) pass the writer to
    :func:`granflow.core._files.atomic_write_group`. Errors name ``path``.
    """
    path = _as_path(path)
    if path.is_dir():
        msg = f"cannot write {str(path)!r}: it is a directory; give a file name such as result.nc"
        raise SchemaError(msg)
    try:
        validate(ds)
        out, encoding = _encode(ds)
    except SchemaError as exc:
        raise SchemaError(f"not writing {str(path)!r}: {exc}") from None

    def write(tmp: Path) -> None:
        with deferred_interrupt() as checkpoint:
            _write_store(out, encoding, tmp, checkpoint)

    return write


def _write_store(out: xr.Dataset, encoding: dict[str, dict[str, Any]], tmp: Path,
                 checkpoint: Callable[[], None]) -> None:
    """Write ``out`` to ``tmp`` in blocks, calling ``checkpoint()`` between them.

    ``Dataset.to_netcdf`` writes each variable in one library call and, when a
    ``KeyboardInterrupt`` arrives during that call, raises it inside xarray's
    lock release, so the store's ``close`` then waits for that lock forever.
    Here SIGINT is held back (:func:`granflow.core._files.deferred_interrupt`)
    and raised by ``checkpoint`` between blocks, outside every lock.
    """
    store = xr.backends.NetCDF4DataStore.open(tmp, mode="w", format="NETCDF4")
    try:
        out.dump_to_store(store, writer=_BlockWriter(checkpoint), encoding=encoding)
    except BaseException:
        with contextlib.suppress(Exception):  # the first error is the one to report
            store.close()
        raise
    store.close()
    checkpoint()


class _BlockWriter:
    """xarray's array writer, by chunk-aligned blocks of at most ``BLOCK_ELEMENTS`` values."""

    def __init__(self, checkpoint: Callable[[], None]) -> None:
        self.checkpoint = checkpoint

    def add(self, source: Any, target: Any, region: Any = None) -> None:
        checkpoint = self.checkpoint
        checkpoint()
        data = np.asarray(source)
        if region is not None or data.ndim == 0 or data.size <= BLOCK_ELEMENTS:
            target[region if region is not None else ...] = data
            return
        for block in _blocks(data.shape, _chunking(target, data.shape)):
            target[block] = data[block]
            checkpoint()


def _chunking(target: Any, shape: tuple[int, ...]) -> tuple[int, ...]:
    """The HDF5 chunk shape of a netCDF variable being written (rows when unknown).

    Also shrinks the variable's chunk cache (netCDF's default holds 64 MiB):
    chunks are then compressed and written in the call that writes them, not
    all at once when the cache is flushed, which would put seconds of zlib
    work between two checkpoints.
    """
    try:
        var = target.get_array()
        chunks = var.chunking()
        var.set_var_chunk_cache(size=_CHUNK_CACHE_BYTES)
    except Exception:  # not the netCDF4 wrapper xarray has today
        chunks = None
    if not isinstance(chunks, list | tuple) or len(chunks) != len(shape):
        return (1, *shape[1:])
    return tuple(max(1, int(c)) for c in chunks)


def _blocks(shape: tuple[int, ...], chunks: tuple[int, ...]) -> Iterator[tuple[slice, ...]]:
    """Chunk-aligned blocks covering ``shape``, each of at most ``BLOCK_ELEMENTS`` values.

    A block is whole chunks (never part of one: HDF5 would read, decompress
    and rewrite it), grown from the last axis; one chunk larger than the
    limit is one block.
    """
    block = list(chunks)
    for axis in reversed(range(len(shape))):
        per = math.prod(block)
        factor = max(1, BLOCK_ELEMENTS // per)
        block[axis] = min(shape[axis], block[axis] * factor)
        if block[axis] < shape[axis]:
            break
    starts = [range(0, n, b) for n, b in zip(shape, block, strict=True)]
    for corner in itertools.product(*starts):
        yield tuple(slice(c, min(c + b, n)) for c, b, n in zip(corner, block, shape, strict=True))


# -- reading -----------------------------------------------------------------
def _check_header(path: Path) -> None:
    """Fail early on a missing, non-netCDF or truncated file."""
    try:  # size and header from one descriptor: a concurrent rename cannot mix files;
        # opened without blocking (a FIFO) and read only if it is a regular file
        with open(path, "rb", opener=_open_nonblocking) as fh:
            st = os.fstat(fh.fileno())
            if not stat.S_ISREG(st.st_mode):
                kind = file_kind(st.st_mode)
                msg = f"cannot read {str(path)!r}: it is {kind}, not a regular file"
                raise SchemaError(msg)
            size = st.st_size
            head = fh.read(64)
    except OSError as exc:
        raise SchemaError(f"cannot read {str(path)!r}: {read_error(exc)}") from None
    if head.startswith(_HDF5_SIGNATURE):
        version = head[8] if len(head) > 8 else -1
        # end-of-file address in the HDF5 superblock (versions 0/1 and 2/3)
        if version in (0, 1) and len(head) > 14:
            off, start = head[13], 24 + (4 if version == 1 else 0) + 2 * head[13]
        elif version in (2, 3) and len(head) > 10:
            off, start = head[9], 12 + 2 * head[9]
        else:
            off, start = 0, 0
        if off in (4, 8) and len(head) >= start + off:
            eof = int.from_bytes(head[start:start + off], "little")
            if size < eof:
                msg = (
                    f"cannot read {str(path)!r}: the file is truncated "
                    f"({size} bytes, its header says {eof}); it was not written completely"
                )
                raise SchemaError(msg)
        elif len(head) < 48:
            raise SchemaError(f"cannot read {str(path)!r}: the file is truncated ({size} bytes)")
    elif not head.startswith((b"CDF\x01", b"CDF\x02", b"CDF\x05")):
        msg = (
            f"cannot read {str(path)!r}: not a netCDF file (it starts with {head[:8]!r}); "
            "granflow archives are netCDF4 files written by ds.granflow.to_netcdf"
        )
        raise SchemaError(msg)


def _open_nonblocking(path: str, flags: int) -> int:
    return os.open(path, flags | os.O_NONBLOCK)


def decode(ds: xr.Dataset, path: Path) -> xr.Dataset:
    """Undo granflow's attribute encoding on a dataset just read from ``path``, and check it.

    Used by :func:`open_dataset` and by readers that open netCDF files
    themselves (the sweep store); ``path`` only names the file in errors.
    """
    where = str(path)
    attrs = dict(ds.attrs)
    kind = attrs.get("granflow_kind")
    if kind is None:
        msg = (
            f"{where!r} is not a granflow file: it has no global attribute 'granflow_kind' "
            "(expected 'field' or 'tracks'); write archives with ds.granflow.to_netcdf"
        )
        raise SchemaError(msg)
    version = attrs.get("granflow_schema_version")
    try:
        v_int = int(np.asarray(version).item())
    except (TypeError, ValueError):
        raise SchemaError(
            f"{where!r}: global attribute 'granflow_schema_version' must be an integer, "
            f"got {version!r}"
        ) from None
    if v_int > SCHEMA_VERSION:
        msg = (
            f"{where!r} has granflow_schema_version {v_int}, newer than this granflow reads "
            f"(up to {SCHEMA_VERSION}); upgrade granflow"
        )
        raise SchemaError(msg)
    try:
        manifest = json.loads(attrs.pop(ENCODING_ATTR, "{}"))
        all_tags: dict[str, dict[str, Any]] = manifest.get("attrs", {})
        cf: dict[str, dict[str, Any]] = manifest.get("cf", {})
        for name, changed in cf.items():
            var_attrs = ds.variables[name].attrs
            for key, original in changed.items():
                if original is None:
                    var_attrs.pop(key, None)
                else:
                    var_attrs[key] = original
        for vname, var in ds.variables.items():
            tags = all_tags.get(str(vname), {})
            var.attrs = _decode_attrs(where, f"variable {vname!r}", var.attrs, tags)
            var.encoding = {}
        ds.attrs = _decode_attrs(where, "global", attrs, all_tags.get("", {}))
    except SchemaError:
        raise
    except RecursionError:
        msg = f"{where!r}: global attribute {ENCODING_ATTR!r} is nested too deeply to decode"
        raise SchemaError(msg) from None
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        msg = f"{where!r}: global attribute {ENCODING_ATTR!r} is damaged ({exc!r})"
        raise SchemaError(msg) from None
    ds.encoding = {}
    return ds


def open_dataset(path: str | os.PathLike[str]) -> xr.Dataset:
    """Read a granflow netCDF archive into memory, exactly as it was written.

    Parameters
    ----------
    path : str or os.PathLike
        A file written by :func:`to_netcdf` (``ds.granflow.to_netcdf``).

    Returns
    -------
    xarray.Dataset
        The validated field or tracks dataset, loaded (the file is closed).

    Raises
    ------
    SchemaError
        Naming the file and the cause: missing, not netCDF, truncated or
        damaged, not a granflow file, a newer ``granflow_schema_version``, or
        contents that do not follow the data model.
    """
    path = _as_path(path)
    _check_header(path)
    try:
        with xr.open_dataset(
            path, engine="netcdf4", decode_times=False, decode_timedelta=False, cache=False
        ) as raw:
            ds = decode(raw, path)
            ds = ds.load()
    except SchemaError:
        raise
    except Exception as exc:  # netCDF4/HDF5 raise OSError, RuntimeError, IndexError ...
        msg = (
            f"cannot read {str(path)!r}: the file is damaged or truncated "
            f"({type(exc).__name__}: {exc})"
        )
        raise SchemaError(msg) from None
    try:
        return validate(ds)
    except SchemaError as exc:
        raise SchemaError(f"{str(path)!r}: {exc}") from None

