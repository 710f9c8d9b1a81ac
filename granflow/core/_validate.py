"""Small boundary-validation helpers shared by the scene, geometry and solve code."""

from __future__ import annotations

import math
from numbers import Real
from typing import Any

from granflow.exceptions import SceneError

__all__ = ["check_positive", "check_real"]


def check_real(name: str, value: Any, *, error: type[Exception] = SceneError) -> float:
    """Return ``value`` as a finite float or raise ``error`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, Real):
        msg = f"{name} must be a real number, got {value!r} of type {type(value).__name__}"
        raise error(msg)
    try:
        out = float(value)
    except OverflowError:  # an int beyond the float range
        out = math.inf
    if not math.isfinite(out):
        shown = repr(value) if len(repr(value)) <= 40 else f"{repr(value)[:20]}...(huge)"
        msg = f"{name} must be finite, got {shown}"
        raise error(msg) from None
    return out


def check_positive(
    name: str, value: Any, *, units: str = "m", error: type[Exception] = SceneError
) -> float:
    """Return ``value`` as a finite float > 0 or raise ``error`` naming ``name``."""
    out = check_real(name, value, error=error)
    if out <= 0.0:
        msg = f"{name} must be > 0 {units}, got {value!r}"
        raise error(msg)
    return out
