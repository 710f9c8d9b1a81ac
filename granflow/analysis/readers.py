"""Readers for data granflow did not make: LAMMPS text dumps and PIV vector grids.

:func:`read_lammps_dump` reads a LAMMPS text dump (``dump ID group custom N
file id type x y ...``, any column order, unscaled ``x``/``xu`` or scaled
``xs``/``xsu`` positions) into a tracks dataset; :func:`read_piv` reads a
PIV vector grid given as plain columns ``x, z, u, v[, v_std, count]`` (a
CSV or whitespace text file, or a :class:`pandas.DataFrame`) into a field
dataset. Both convert to SI with a ``units=`` mapping
(:func:`granflow.to_si`: ``mm``, grain diameters ``d``, ``tau``,
frames, pixels) and record the original units in the attributes.

Files are read only if they are regular files (never a FIFO or a device
such as ``/dev/zero``) of at most ``max_bytes`` bytes (default
:data:`MAX_BYTES`). Malformed input raises a one-line
:class:`~granflow.exceptions.SchemaError` naming the file, the line (or
row) and the column at fault.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import xarray as xr

from granflow.analysis._lammps_dump import number, parse_frames
from granflow.analysis.ingest import tracks_from_arrays
from granflow.core._files import read_input
from granflow.core.scene import Scene
from granflow.core.schema import field_dataset
from granflow.exceptions import SchemaError

__all__ = ["MAX_BYTES", "MAX_ENTRIES", "PIV_COLUMNS", "read_lammps_dump", "read_piv",
           "read_text"]

#: Largest file a reader reads by default (bytes).
MAX_BYTES = 1 << 30
#: Largest dense ``particle x time`` array a dump may expand to.
MAX_ENTRIES = 200_000_000
#: Columns of a PIV grid, in the order assumed for a file without a header.
PIV_COLUMNS = ("x", "z", "u", "v", "v_std", "count")
_PIV_KNOWN = (*PIV_COLUMNS, "u_std")


def read_text(path: str | os.PathLike[str], max_bytes: int = MAX_BYTES,
              what: str = "data file") -> str:
    """The UTF-8 text of the regular file ``path``, at most ``max_bytes`` bytes.

    Raises
    ------
    SchemaError
        If ``path`` does not exist, is not a regular file (a directory, FIFO,
        device), is larger than ``max_bytes``, is gzip-compressed or is not
        UTF-8 text; the message names the file (as ``what``).
    """
    try:
        name = os.fspath(path)
    except TypeError:
        msg = f"path must be a file name, got {path!r} of type {type(path).__name__}"
        raise SchemaError(msg) from None
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes <= 0:
        msg = f"max_bytes must be a whole number of bytes > 0, got {max_bytes!r}"
        raise SchemaError(msg)
    data = read_input(name, what, SchemaError, cap=max_bytes)
    if data[:2] == b"\x1f\x8b":
        msg = f"cannot read {what} {name!r}: it is gzip-compressed; decompress it first (gunzip)"
        raise SchemaError(msg)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        msg = f"{name!r} line {line}: not UTF-8 text (byte {data[exc.start]:#04x})"
        raise SchemaError(msg) from None


def read_lammps_dump(
    path: str | os.PathLike[str],
    *,
    scene: Scene | Mapping[str, Any],
    dt: float | None = None,
    units: Mapping[str, Any] | None = None,
    axes: tuple[str, str] = ("x", "y"),
    origin: tuple[float, float] = (0.0, 0.0),
    types: Sequence[int] | None = None,
    tolerance: float | None = None,
    max_bytes: int = MAX_BYTES,
) -> xr.Dataset:
    """Read a LAMMPS text dump (``dump custom`` with ``id``, ``x``, ``y``) into tracks.

    Parameters
    ----------
    path : str or os.PathLike
        The dump: frames of ``ITEM: TIMESTEP``, ``ITEM: NUMBER OF ATOMS``,
        ``ITEM: BOX BOUNDS ...`` and ``ITEM: ATOMS id [type] x y ...`` in any
        column order, with unscaled (``x``, ``xu``) or, in an orthogonal box,
        scaled (``xs``, ``xsu``) positions; other columns are ignored, and so
        is ``ITEM: UNITS`` (``dump_modify units yes``); ``ITEM: TIME``
        (``dump_modify time yes``) gives the times when ``dt`` is not given. Atoms may come and go
        between frames (NaN where unseen); timesteps must increase.
    scene : Scene or mapping
        The scene the grains belong to (its container bounds the positions).
    dt : float, optional
        The time step, in ``units["time"]`` (default s): ``time = timestep *
        dt``. Without it the dump's ``ITEM: TIME`` values are used (in the
        same unit); one of the two is required.
    units : mapping, optional
        ``{"length": ..., "time": ...}``: the dump's length unit and ``dt``'s
        time unit (default ``m`` and ``s``), e.g. ``{"length": "d", "time":
        "tau"}`` for ``units lj`` with the grain diameter as length and
        gravity as the force scale (as granflow's ``dem`` backend runs), or
        ``{"length": "mm", "time": "ms"}``; see :func:`granflow.to_si`.
    axes : (str, str)
        The dump axes that are granflow's ``x`` (horizontal) and ``z``
        (height): ``("x", "y")`` for a 2-D simulation (default), ``("x", "z")``
        for a 3-D one with gravity along ``-z``.
    origin : (float, float)
        Where granflow's ``(x, z) = (0, 0)`` (the orifice centre line's
        intercept with the orifice plane) lies, in dump coordinates.
    types : sequence of int, optional
        Keep only atoms of these types (needs a ``type`` column), e.g. to
        leave out frozen wall grains.
    tolerance : float, optional
        How far outside the container a position may lie (m); default ``d/2``.
    max_bytes : int
        Largest file read (bytes).

    Returns
    -------
    xarray.Dataset
        A tracks dataset (particle = atom id, float64 SI positions, time in
        s), with the integer ``timestep`` coordinate along ``time`` and the
        attributes ``granflow_source`` (the file) and
        ``granflow_original_units``/``granflow_unit_calibration``.

    Raises
    ------
    SchemaError
        Naming the line and column of malformed input (a missing or
        unexpected ``ITEM:`` line, a count that does not match, a value
        that is not a number, a duplicate atom id, a timestep that does not
        increase), a missing ``id`` or position column, or positions
        outside the container.
    """
    name = repr(os.fspath(path)) if isinstance(path, (str, os.PathLike)) else repr(path)
    if axes not in (("x", "y"), ("x", "z"), ("y", "z"), ("y", "x"), ("z", "x"), ("z", "y")):
        msg = f"axes must be two of 'x', 'y', 'z' (granflow's x and z), got {axes!r}"
        raise SchemaError(msg)
    frames = parse_frames(name, read_text(path, max_bytes, "LAMMPS dump"), axes, types)
    if not frames:
        msg = f"{name}: no frames (expected 'ITEM: TIMESTEP' sections)"
        raise SchemaError(msg)
    steps = np.array([f[0] for f in frames], dtype=np.int64)
    if dt is None:
        if any(f[1] is None for f in frames):
            msg = (f"{name}: pass dt= (the time step, in units['time'], default s); the "
                   "dump has no 'ITEM: TIME' sections to take the times from")
            raise SchemaError(msg)
        time = np.array([f[1] for f in frames], dtype=float)
    else:
        step_dt = number(str(dt), "dt", "the time step")
        if step_dt <= 0:
            msg = f"dt must be a time step > 0, got {dt!r}"
            raise SchemaError(msg)
        time = steps * step_dt
    particles = np.unique(np.concatenate([f[2] for f in frames]))
    if particles.size * len(frames) > MAX_ENTRIES:
        msg = (f"{name}: {particles.size} atom ids over {len(frames)} frames would need "
               f"{particles.size * len(frames)} entries, more than {MAX_ENTRIES}; "
               "select atoms with types= or split the dump")
        raise SchemaError(msg)
    x = np.full((particles.size, len(frames)), np.nan)
    z = np.full_like(x, np.nan)
    for k, (_, _, ids, fx, fz) in enumerate(frames):
        rows = np.searchsorted(particles, ids)
        x[rows, k] = fx - origin[0]
        z[rows, k] = fz - origin[1]
    lengths = {"length": "m", "time": "s", **(units or {})}
    ds = tracks_from_arrays(x, z, time, particle=particles, scene=scene, tolerance=tolerance,
                            units=lengths)
    ds = ds.assign_coords(timestep=("time", steps, {"units": "1",
                                                    "long_name": "LAMMPS timestep"}))
    ds.attrs["granflow_source"] = f"LAMMPS dump {Path(os.fspath(path)).name}"
    return ds


# ------------------------------------------------------------------- PIV grid
def _lattice(values: np.ndarray, axis: str, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Regular lattice through ``values`` and each value's index on it."""
    uniq = np.unique(values)
    span = float(uniq[-1] - uniq[0])
    if uniq.size == 1 or span == 0.0:
        return uniq[:1], np.zeros(values.size, dtype=np.int64)
    tol = 1e-6 * span
    clusters = np.split(uniq, np.flatnonzero(np.diff(uniq) > tol) + 1)
    centres = np.array([c.mean() for c in clusters])
    if centres.size == 1:
        return centres, np.zeros(values.size, dtype=np.int64)
    step = float(np.min(np.diff(centres)))
    k = (centres - centres[0]) / step
    if np.max(np.abs(k - np.round(k))) > 0.01:
        gaps = np.diff(centres)
        msg = (f"{where}: the {axis} values are not on a regular grid (spacings from "
               f"{gaps.min():.6g} to {gaps.max():.6g}, not multiples of one step); "
               "read_piv needs a regular vector grid")
        raise SchemaError(msg)
    count = int(round(span / step)) + 1
    lattice = centres[0] + np.arange(count) * (span / (count - 1))
    index = np.clip(np.round((values - centres[0]) / (span / (count - 1))), 0, count - 1)
    return lattice, index.astype(np.int64)


def _piv_table(source: str | os.PathLike[str] | pd.DataFrame,
               columns: Mapping[str, str] | Sequence[str] | None,
               max_bytes: int) -> tuple[dict[str, np.ndarray], list[str], str]:
    """Columns by granflow name, each row's label (``line N``/``row R``), the source name."""
    if isinstance(source, pd.DataFrame):
        name = "DataFrame"
        table = {str(c): source[c] for c in source.columns}
        labels = [f"row {r!r}" for r in source.index]
        header = list(table)
    else:
        name = repr(os.fspath(source)) if isinstance(source, (str, os.PathLike)) else repr(source)
        text = read_text(source, max_bytes, "PIV file")
        rows = [(k + 1, ln.strip()) for k, ln in enumerate(text.split("\n"))
                if ln.strip() and not ln.lstrip().startswith(("#", "%"))]
        if not rows:
            msg = f"{name}: no data lines"
            raise SchemaError(msg)
        first = rows[0][1]
        sep = next((s for s in (",", ";", "\t") if s in first), None)
        cells = [[c.strip().strip("\"'") for c in (ln.split(sep) if sep else ln.split())]
                 for _, ln in rows]
        try:
            [float(c) for c in cells[0]]
            header = []
        except ValueError:
            header = [c.split("[")[0].split("(")[0].strip().lower() for c in cells[0]]
            rows, cells = rows[1:], cells[1:]
        if not header:
            if isinstance(columns, Sequence) and not isinstance(columns, str):
                header = list(columns)
            else:
                header = list(PIV_COLUMNS[: len(cells[0])])
        for (line, _), fields in zip(rows, cells):
            if len(fields) != len(header):
                msg = (f"{name} line {line}: {len(fields)} values, expected {len(header)} "
                       f"({', '.join(header)})")
                raise SchemaError(msg)
        table = {h: [row[k] for row in cells] for k, h in enumerate(header)}
        labels = [f"line {line}" for line, _ in rows]
    rename = dict(columns) if isinstance(columns, Mapping) else {}
    out: dict[str, np.ndarray] = {}
    for gname in _PIV_KNOWN:
        col = rename.get(gname, gname)
        if col not in table:
            if gname in ("x", "z", "v") or gname in rename:
                msg = (f"{name}: no column {col!r} ({gname}); columns are {header}; "
                       f"name one with columns={{{gname!r}: ...}}")
                raise SchemaError(msg)
            continue
        raw = table[col]
        vals = pd.to_numeric(pd.Series(list(raw)), errors="coerce").to_numpy(dtype=float)
        bad = np.isnan(vals) & ~pd.Series(list(raw)).astype(str).str.strip().str.lower().isin(
            ["nan", ""]).to_numpy()
        if bad.any():
            k = int(np.argmax(bad))
            msg = f"{name} {labels[k]}, column {col!r}: {list(raw)[k]!r} is not a number"
            raise SchemaError(msg)
        out[gname] = vals
    return out, labels, name


def read_piv(
    source: str | os.PathLike[str] | pd.DataFrame,
    *,
    scene: Scene | Mapping[str, Any],
    units: Mapping[str, Any] | None = None,
    columns: Mapping[str, str] | Sequence[str] | None = None,
    v_positive: Literal["down", "up"] = "down",
    origin: tuple[float, float] = (0.0, 0.0),
    max_bytes: int = MAX_BYTES,
) -> xr.Dataset:
    """Read a PIV vector grid given as plain columns into a field dataset.

    Parameters
    ----------
    source : str, os.PathLike or pandas.DataFrame
        A text file (comma, semicolon, tab or whitespace separated; lines
        starting with ``#`` or ``%`` are comments) or a DataFrame, one row
        per grid node with columns ``x``, ``z`` (height), ``v`` and
        optionally ``u``, ``v_std``, ``u_std``, ``count``. A header line
        names the columns (``"x [mm]"`` reads as ``x``; other columns are
        ignored); without one the columns are taken in the order
        ``PIV_COLUMNS`` (``x, z, u, v, v_std, count``).
    scene : Scene or mapping
        The scene the field belongs to.
    units : mapping, optional
        Units of the columns, e.g. ``{"length": "mm", "velocity": "mm s-1"}``
        or ``{"length": "px", "velocity": "px frame-1", "pixel_size": 1e-4,
        "frame_rate": 500}`` (:func:`granflow.to_si`); default SI.
    columns : mapping or sequence of str, optional
        A mapping from granflow names to the source's column names
        (``{"z": "y"}``), or, for a file without a header, the granflow names
        of its columns in order.
    v_positive : {"down", "up"}
        ``"down"``: the ``v`` column is granflow's downward speed; ``"up"``:
        it is the velocity along ``+z`` (most PIV software), negated on reading.
    origin : (float, float)
        The source's ``(x, z)`` of granflow's origin (orifice centre line,
        orifice plane), in the source's length unit; subtracted.
    max_bytes : int
        Largest file read (bytes).

    Returns
    -------
    xarray.Dataset
        A field dataset on the regular grid through the nodes (nodes missing
        from the source are NaN, with ``count`` 0). Measured ``v`` may be
        negative.

    Raises
    ------
    SchemaError
        Naming the line (or row) and column of a value that is not a
        number, a row with the wrong number of values, a missing column,
        NaN coordinates, a node given twice, or nodes not on a regular grid.

    Examples
    --------
    >>> import pandas as pd
    >>> import granflow
    >>> scene = granflow.scenes.choi2005("silo")
    >>> df = pd.DataFrame({"x": [-10.0, 0.0, 10.0], "z": [30.0] * 3, "u": [0.0] * 3,
    ...                    "v": [1.0, 5.0, 1.0]})
    >>> piv = read_piv(df, scene=scene, units={"length": "mm", "velocity": "mm s-1"})
    >>> dict(piv.sizes), float(piv["v"].max())
    ({'z': 1, 'x': 3}, 0.005)
    """
    if v_positive not in ("down", "up"):
        msg = f"v_positive must be 'down' or 'up', got {v_positive!r}"
        raise SchemaError(msg)
    cols, labels, name = _piv_table(source, columns, max_bytes)
    for axis in ("x", "z"):
        nan = ~np.isfinite(cols[axis])
        if nan.any():
            msg = f"{name} {labels[int(np.argmax(nan))]}: column {axis!r} must be a finite number"
            raise SchemaError(msg)
    if cols["x"].size == 0:
        msg = f"{name}: no grid nodes"
        raise SchemaError(msg)
    xs, ix = _lattice(cols["x"] - origin[0], "x", name)
    zs, iz = _lattice(cols["z"] - origin[1], "z", name)
    flat = iz * xs.size + ix
    order = np.argsort(flat, kind="stable")
    dup = np.flatnonzero(np.diff(flat[order]) == 0)
    if dup.size:
        a, b = order[dup[0]], order[dup[0] + 1]
        msg = f"{name} {labels[b]}: the node (x, z) of {labels[a]} is given twice"
        raise SchemaError(msg)
    grids: dict[str, np.ndarray] = {}
    for key, vals in cols.items():
        if key in ("x", "z"):
            continue
        grid = np.full(zs.size * xs.size, 0.0 if key == "count" else np.nan)
        grid[flat] = -vals if (key == "v" and v_positive == "up") else vals
        grids[key] = grid.reshape(zs.size, xs.size)
    if "count" in grids:
        n = grids["count"]
        if not np.all(np.isfinite(n) & (n == np.round(n))):
            msg = f"{name}: column 'count' must hold whole numbers of samples"
            raise SchemaError(msg)
        grids["count"] = n.astype(np.int64)
    v = grids.pop("v")
    u = grids.pop("u", None)
    ds = field_dataset(xs, zs, v, u, scene=scene, units=units, **grids)
    ds.attrs["granflow_source"] = (f"PIV grid {Path(os.fspath(source)).name}"
                                   if isinstance(source, (str, os.PathLike))
                                   else "PIV grid from a DataFrame")
    return ds
