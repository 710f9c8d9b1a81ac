"""Provenance helpers: JSON attributes and the CF ``history`` line.

Every granflow result records how it was made. :func:`to_json` encodes
parameters for a netCDF attribute; :func:`history_line` and
:func:`append_history` write the one CF ``history`` line that every
operation (``solve``, ``fit_b``, ``to_field``, ...) appends.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from datetime import UTC, datetime
from typing import Any

import numpy as np

from granflow._version import __version__

__all__ = ["append_history", "history_line", "params_to_json", "to_json", "utc_stamp"]


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if value is None or isinstance(value, bool | int | float | str):
        if isinstance(value, float) and not math.isfinite(value):
            return repr(value)
        return value
    to_dict = getattr(value, "to_dict", None)
    if callable(to_dict):
        return _jsonable(to_dict())
    if callable(value):
        name = getattr(value, "__qualname__", None) or type(value).__name__
        return {"callable": f"{getattr(value, '__module__', '?')}.{name}", "reproducible": False}
    return repr(value)


def to_json(value: Any) -> str:
    """``value`` as a JSON string for a netCDF attribute.

    numpy scalars and arrays become numbers and lists, non-finite floats
    their ``repr``, objects with ``to_dict()`` that dict, and bare callables
    ``{"callable": name, "reproducible": false}``.

    Examples
    --------
    >>> to_json({"b": np.float64(1.5e-3), "n": np.arange(2)})
    '{"b": 0.0015, "n": [0, 1]}'
    """
    return json.dumps(_jsonable(value), sort_keys=True)


def params_to_json(params: Mapping[str, Any]) -> str:
    """Model parameters as a JSON string (netCDF-safe provenance)."""
    return to_json(dict(params))


def utc_stamp() -> str:
    """The current UTC time as ``YYYY-MM-DDTHH:MM:SSZ`` (ISO 8601, as CF ``history`` uses)."""
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def history_line(call: str) -> str:
    """One CF ``history`` line: ``"<UTC time> granflow <version>: <call>"``."""
    return f"{utc_stamp()} granflow {__version__}: {call}"


def append_history(attrs: Mapping[str, Any], call: str) -> str:
    """``attrs["history"]`` with the line for ``call`` appended (a new string).

    Examples
    --------
    >>> text = append_history({"history": "made by hand"}, "solve(model='kinematic')")
    >>> text.splitlines()[0], text.endswith("solve(model='kinematic')")
    ('made by hand', True)
    """
    old = str(attrs.get("history", "") or "").strip()
    line = history_line(call)
    return f"{old}\n{line}" if old else line
