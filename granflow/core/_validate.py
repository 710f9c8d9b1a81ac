"""Small boundary-validation helpers shared by the scene, geometry, solve and analysis code.

:func:`check_real` returns a finite float, :func:`check_positive` a finite
float above 0 (or at least 0); both raise the error class the caller names,
with a message that names the parameter, the value and what is allowed (by
default ``"must be a real number"``, ``"must be finite"``, ``"must be > 0
m"``; with ``allowed=`` one message of the caller's words for every failure).
"""

from __future__ import annotations

import math
from numbers import Real
from typing import Any

import numpy as np

from granflow.exceptions import SceneError

__all__ = ["check_positive", "check_real"]


def _shown(value: Any) -> str:
    """``repr(value)``, cut short when it is long (a huge integer)."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}...(huge)"


def _as_float(value: Any, coerce: bool) -> float | None:
    """``value`` as a float (``inf`` beyond the float range), or None when it is not a number."""
    if isinstance(value, (bool, np.bool_)):
        return None
    if not isinstance(value, Real):
        if not coerce:
            return None
        try:
            return float(value)
        except OverflowError:
            return math.inf
        except (TypeError, ValueError):
            return None
    try:
        return float(value)
    except OverflowError:  # an int beyond the float range
        return math.inf


def check_real(
    name: str,
    value: Any,
    *,
    error: type[Exception] = SceneError,
    allowed: str | None = None,
    coerce: bool = False,
) -> float:
    """Return ``value`` as a finite float or raise ``error`` naming ``name``.

    Parameters
    ----------
    name : str
        The parameter's name, as the message states it.
    value : object
        A real number (``bool`` is not one).
    error : type
        The exception raised (a granflow error, a ``ValueError`` subclass).
    allowed : str, optional
        What is allowed, in the caller's words (``"a cell size > 0 m"``):
        every failure then says ``"{name} must be {allowed}, got {value!r}"``.
    coerce : bool
        Also accept what ``float()`` converts that is not a
        :class:`numbers.Real` (a 0-d array, a one-element ``DataArray``, a
        numeric string); ``bool`` never.
    """
    out = _as_float(value, coerce)
    if out is None:
        msg = (f"{name} must be {allowed}, got {_shown(value)}" if allowed is not None else
               f"{name} must be a real number, got {value!r} of type {type(value).__name__}")
        raise error(msg)
    if not math.isfinite(out):
        msg = (f"{name} must be {allowed}, got {_shown(value)}" if allowed is not None else
               f"{name} must be finite, got {_shown(value)}")
        raise error(msg) from None
    return out


def check_positive(
    name: str,
    value: Any,
    *,
    units: str = "m",
    error: type[Exception] = SceneError,
    allowed: str | None = None,
    coerce: bool = False,
    allow_zero: bool = False,
) -> float:
    """Return ``value`` as a finite float > 0 (``>= 0`` with ``allow_zero``) or raise ``error``.

    ``units`` names the unit in the default message (``"{name} must be > 0
    {units}"``); ``error``, ``allowed`` and ``coerce`` as in :func:`check_real`.
    """
    out = check_real(name, value, error=error, allowed=allowed, coerce=coerce)
    if out < 0.0 or (out == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        msg = (f"{name} must be {allowed}, got {_shown(value)}" if allowed is not None else
               f"{name} must be {bound} {units}, got {value!r}")
        raise error(msg)
    return out
