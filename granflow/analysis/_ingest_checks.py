"""Validation at the boundary of ``granflow.ingest``: calibration values, rows and positions.

The checks :func:`granflow.ingest.tracks_from_dataframe` and
:func:`granflow.ingest.tracks_from_arrays` share: positive calibration
values, the tolerance outside the container, arrays of numbers, the scene,
positions outside the container, and :class:`Checker`, which collects the
invalid rows per reason and either raises a
:class:`~granflow.exceptions.SchemaError` naming them or records them for
``drop_invalid=True``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from granflow.core._validate import check_positive
from granflow.core.scene import Scene
from granflow.exceptions import ParameterError, SchemaError

__all__ = ["MAX_SHOWN", "Checker", "as_scene", "check_tolerance", "float_array", "integral",
           "outside", "positive", "show_values"]

#: Offending rows or values shown in an error message.
MAX_SHOWN = 5


def positive(name: str, value: Any, units: str) -> float:
    """A calibration value: a finite number > 0 in ``units``, or a :class:`SchemaError`."""
    return check_positive(name, value, error=SchemaError, coerce=True,
                          allowed=f"a finite number > 0 {units}")


def check_tolerance(tolerance: Any, d: float) -> float:
    """The distance (m) a position may lie outside the container; default ``d / 2``."""
    if tolerance is None:
        return 0.5 * d
    return check_positive(
        "tolerance", tolerance, error=ParameterError, coerce=True, allow_zero=True,
        allowed=(f"a finite number >= 0 m (the distance a position may lie outside the "
                 f"container; default d/2 = {0.5 * d!r} m)"))


def float_array(name: str, values: Any) -> np.ndarray:
    """``values`` as a new float array, or a :class:`SchemaError` naming the array."""
    try:
        return np.array(values, dtype=float)
    except (TypeError, ValueError):
        shown = repr(values) if len(repr(values)) <= 60 else repr(values)[:57] + "..."
        units = "s" if name == "time" else "m"
        msg = f"{name} must be an array of numbers ({units}), got {shown}"
        raise SchemaError(msg) from None


def as_scene(scene: Scene | Mapping[str, Any]) -> Scene:
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Mapping):
        return Scene.from_attrs(scene)
    msg = f"scene must be a granflow.Scene, got {type(scene).__name__}"
    raise SchemaError(msg)


def outside(scene: Scene, x: np.ndarray, z: np.ndarray, tol: float) -> np.ndarray:
    """True where ``(x, z)`` is outside the container by more than ``tol`` (m)."""
    g = scene.geometry
    with np.errstate(invalid="ignore"):
        zc = np.clip(np.nan_to_num(z), 0.0, g.height)
        left, right = g.walls(zc)
        inside = (z >= -tol) & (z <= g.height + tol) & (x >= left - tol) & (x <= right + tol)
    return ~inside


def show_values(values: np.ndarray) -> str:
    vals = np.asarray(values)[:MAX_SHOWN].tolist()
    more = f" (and {values.size - MAX_SHOWN} more)" if values.size > MAX_SHOWN else ""
    return f"{vals}{more}"


class Checker:
    """Collects invalid rows per reason; raises or records them."""

    def __init__(self, n: int, drop: bool, index: pd.Index | None = None) -> None:
        self.rows = index is not None
        self.bad = np.zeros(n, dtype=bool)
        self.reasons = np.full(n, "", dtype=object)
        self.counts: dict[str, int] = {}
        self.drop = drop
        self.index = index if index is not None else pd.RangeIndex(n)

    def flag(self, mask: np.ndarray, reason: str, describe: str) -> None:
        mask = np.asarray(mask, dtype=bool) & ~self.bad
        if not mask.any():
            return
        if not self.drop:
            rows = np.asarray(self.index)[mask]
            where = f"{int(mask.sum())} row(s) {show_values(rows)}" if self.rows else (
                f"{int(mask.sum())} entr{'y' if mask.sum() == 1 else 'ies'}")
            msg = (
                f"{where}: {describe}; "
                "fix the input or pass drop_invalid=True to drop them"
            )
            raise SchemaError(msg)
        self.bad |= mask
        self.reasons[mask] = reason
        self.counts[reason] = self.counts.get(reason, 0) + int(mask.sum())


def integral(values: pd.Series) -> np.ndarray:
    """True where ``values`` is a finite whole number."""
    arr = pd.to_numeric(values, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    with np.errstate(invalid="ignore"):
        return np.isfinite(arr) & (arr == np.round(arr))
