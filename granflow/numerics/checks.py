"""Input checks shared by the PDE solvers (error class chosen by the caller)."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["finite"]


def finite(
    name: str,
    val: Any,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    *,
    error: type[Exception] = ValueError,
) -> float:
    """``val`` as a finite float in ``[lo, hi]`` (``(lo, hi]`` if ``lo_open``), else ``error``.

    The message names the parameter, the value and the allowed range.
    """
    try:
        val = float(val)
    except (TypeError, ValueError):
        raise error(f"{name} must be a real number, got {val!r}") from None
    if not math.isfinite(val):
        raise error(f"{name} must be finite, got {val!r}")
    if lo is not None and (val < lo or (lo_open and val == lo)):
        op = ">" if lo_open else ">="
        rng = f"{name} {op} {lo:g}" + (f" and <= {hi:g}" if hi is not None else "")
        raise error(f"{name} = {val!r} is out of range: need {rng}")
    if hi is not None and val > hi:
        raise error(f"{name} = {val!r} is out of range: need {name} <= {hi:g}")
    return val
