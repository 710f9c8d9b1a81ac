"""The parser behind :func:`granflow.analysis.readers.read_lammps_dump`.

A LAMMPS text dump is a sequence of frames, each ``[ITEM: UNITS / ITEM:
TIME]``, ``ITEM: TIMESTEP``, ``ITEM: NUMBER OF ATOMS``, ``ITEM: BOX BOUNDS
...`` (three lines of two or, triclinic, three numbers) and ``ITEM: ATOMS
<columns>`` followed by one line per atom. Errors are one line naming the
file, the line and the column.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from granflow.exceptions import SchemaError

__all__ = ["Frame", "number", "parse_frames"]

#: One frame: timestep, ITEM: TIME (or None), atom ids, positions along the two axes.
Frame = tuple[int, float | None, np.ndarray, np.ndarray, np.ndarray]


def number(text: str, where: str, what: str, integer: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not np.isfinite(value) or (integer and value != round(value)):
        kind = "an integer" if integer else "a finite number"
        msg = f"{where}: {what} must be {kind}, got {text.strip()!r}"
        raise SchemaError(msg)
    return value


class _Dump:
    """Line-by-line reading of a LAMMPS text dump, errors naming file and line."""

    def __init__(self, name: str, text: str) -> None:
        self.name = name
        self.lines = text.split("\n")
        self.i = 0

    def at(self, k: int = 0) -> str:
        """Line ``i + k`` (stripped); ``""`` past the end."""
        j = self.i + k
        return self.lines[j].strip() if j < len(self.lines) else ""

    def where(self, k: int = 0) -> str:
        return f"{self.name} line {self.i + k + 1}"

    def item(self, prefix: str) -> str:
        """Consume an ``ITEM:`` line starting with ``prefix``; the rest of the line."""
        text = self.at()
        if not text.startswith(prefix):
            shown = text[:60] if self.i < len(self.lines) else "(end of file)"
            msg = f"{self.where()}: expected {prefix!r}, got {shown!r}"
            raise SchemaError(msg)
        self.i += 1
        return text[len(prefix):].strip()

    def value(self, what: str, integer: bool = False) -> float:
        """Consume a line holding one number."""
        out = number(self.at(), self.where(), what, integer)
        self.i += 1
        return out

    def bounds(self) -> np.ndarray:
        """Consume the three box-bound lines: ``(3, 2)`` lo/hi."""
        out = np.empty((3, 2))
        for r in range(3):
            fields = self.at().split()
            if len(fields) not in (2, 3):
                msg = f"{self.where()}: a box bound line needs 2 or 3 numbers, got {self.at()!r}"
                raise SchemaError(msg)
            out[r] = [number(t, self.where(), "a box bound") for t in fields[:2]]
            self.i += 1
        return out

    def atoms(self, n: int, names: list[str]) -> np.ndarray:
        """Consume ``n`` atom lines of ``len(names)`` numbers: an ``(n, k)`` array."""
        rows = self.lines[self.i:self.i + n]
        k = len(names)
        if len(rows) < n or (n and not rows[-1].strip()):
            got = next((j for j, r in enumerate(rows) if not r.strip()), len(rows))
            msg = (f"{self.where(got)}: the frame ends after {got} of {n} atoms "
                   "(a truncated dump, or a wrong NUMBER OF ATOMS?)")
            raise SchemaError(msg)
        tokens = " ".join(rows).split()
        if len(tokens) == n * k:
            try:
                data = np.array(tokens, dtype=float).reshape(n, k)
                self.i += n
                return data
            except ValueError:
                pass
        for j, row in enumerate(rows):  # find the bad line
            fields = row.split()
            if row.strip().startswith("ITEM:"):
                msg = (f"{self.where(j)}: the frame ends after {j} of {n} atoms "
                       "(a wrong NUMBER OF ATOMS?)")
                raise SchemaError(msg)
            if len(fields) != k:
                msg = f"{self.where(j)}: {len(fields)} values, expected {k} ({' '.join(names)})"
                raise SchemaError(msg)
            for col, text in zip(names, fields):
                try:
                    float(text)
                except ValueError:
                    msg = f"{self.where(j)}, column {col!r}: {text!r} is not a number"
                    raise SchemaError(msg) from None
        raise AssertionError("unreachable")  # pragma: no cover


def _positions(cols: Mapping[str, int], data: np.ndarray, axis: str, bounds: np.ndarray,
               triclinic: bool, where: str) -> np.ndarray:
    """The unscaled coordinate ``axis`` of every atom (dump length units)."""
    for col in (axis, f"{axis}u"):
        if col in cols:
            return data[:, cols[col]]
    for col in (f"{axis}s", f"{axis}su"):
        if col in cols:
            if triclinic:
                msg = (f"{where}: scaled column {col!r} in a triclinic box is not supported; "
                       f"dump unscaled '{axis}' instead")
                raise SchemaError(msg)
            lo, hi = bounds["xyz".index(axis)]
            return lo + data[:, cols[col]] * (hi - lo)
    msg = (f"{where}: no position column for {axis!r} (need one of {axis}, {axis}u, "
           f"{axis}s, {axis}su); columns are {list(cols)}")
    raise SchemaError(msg)


def parse_frames(name: str, text: str, axes: tuple[str, str],
                 types: Sequence[int] | None) -> list[Frame]:
    """The frames of the dump ``text`` (``name`` for messages); atoms of ``types`` only."""
    dump = _Dump(name, text)
    frames: list[Frame] = []
    while dump.i < len(dump.lines):
        if not dump.at():
            dump.i += 1
            continue
        elapsed = None
        while dump.at() in ("ITEM: TIME", "ITEM: UNITS"):  # dump_modify time/units yes
            if dump.item("ITEM: ") == "TIME":
                elapsed = dump.value("the time")
            else:
                dump.i += 1
        dump.item("ITEM: TIMESTEP")
        where = dump.where()
        step = int(dump.value("the timestep", integer=True))
        if frames and step <= frames[-1][0]:
            msg = (f"{where}: timestep {step} does not follow the previous one "
                   f"({frames[-1][0]}); duplicate frames from a restart? keep one of each")
            raise SchemaError(msg)
        dump.item("ITEM: NUMBER OF ATOMS")
        n_where = dump.where()
        n = int(dump.value("the number of atoms", integer=True))
        if n < 0:
            msg = f"{n_where}: the number of atoms must be >= 0, got {n}"
            raise SchemaError(msg)
        triclinic = dump.item("ITEM: BOX BOUNDS").split()[:3] == ["xy", "xz", "yz"]
        bounds = dump.bounds()
        header = dump.where()
        names = dump.item("ITEM: ATOMS").split()
        cols = {c: k for k, c in enumerate(names)}
        need = ["id"] + (["type"] if types is not None else [])
        if any(c not in cols for c in need) or len(cols) != len(names):
            msg = (f"{header}: the ATOMS columns {names} must be distinct and include "
                   f"{need}" + (" (types= needs 'type')" if types is not None else ""))
            raise SchemaError(msg)
        data = dump.atoms(n, names)
        where = f"{header} (timestep {step})"
        pos = [_positions(cols, data, axis, bounds, triclinic, where) for axis in axes]
        ids = data[:, cols["id"]]
        if not np.all(ids == np.round(ids)):
            msg = f"{where}: column 'id' must hold integers, got {ids[ids != np.round(ids)][0]!r}"
            raise SchemaError(msg)
        ids = ids.astype(np.int64)
        uniq, counts = np.unique(ids, return_counts=True)
        if (counts > 1).any():
            msg = f"{where}: atom id {int(uniq[counts > 1][0])} appears more than once"
            raise SchemaError(msg)
        keep = slice(None) if types is None else np.isin(data[:, cols["type"]], list(types))
        frames.append((step, elapsed, ids[keep], pos[0][keep], pos[1][keep]))
    return frames
