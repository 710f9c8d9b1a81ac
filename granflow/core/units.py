"""Unit conversion to SI for data granflow did not make: d, tau, frames, pixels, CF strings.

granflow datasets hold SI values (m, s, m s-1) with CF ``units`` attributes.
Data from elsewhere come in other units; :func:`to_si` converts them, and the
dataset constructors and readers take the same conversions as a ``units=``
mapping (:func:`apply_units`).

Ordinary unit strings (``"mm"``, ``"cm s-1"``, ``"mm/s"``, ``"um"``) are
parsed and converted by cf-units (UDUNITS-2), never by a table of our own.
granflow adds four symbols that need a calibration:

========  ======================================  ==========================
symbol    meaning                                 needs
========  ======================================  ==========================
``d``     the grain diameter (a length)           the scene's grain diameter
                                                  (or ``grain_diameter``)
``tau``   ``sqrt(d / g)`` (a time)                ``d`` and ``g`` (default
                                                  ``9.81 m s-2``, as the
                                                  ``dem`` backend and the
                                                  presets use)
``frame`` one camera or dump frame, ``1 / frame_rate`` (a time)  ``frame_rate`` (s-1)
``px``    one image pixel (a length)              ``pixel_size`` (m px-1)
========  ======================================  ==========================

They combine with each other, with ordinary units and with integer powers
in UDUNITS syntax: ``"d tau-1"``, ``"px frame-1"``, ``"d2 tau-1"``,
``"mm/frame"``, ``"d^2/tau"``. ``d`` always means the grain diameter here,
never UDUNITS' day (write ``"day"`` for that). Conversions are scale-only:
an offset unit (``degC``) is refused.

A ``units=`` mapping names a unit per variable (``{"x": "d", "v": "mm s-1"}``)
or per kind of quantity: ``"length"`` (every variable in m), ``"velocity"``
(every variable in m s-1), ``"time"`` (s); a variable's own entry wins over
its kind's. The same mapping carries the calibration: ``"grain_diameter"``
(m, default the scene's), ``"frame_rate"`` (s-1), ``"pixel_size"`` (m px-1)
and ``"g"`` (m s-2). Converted variables keep the unit they came in as the
attribute ``granflow_original_units``; the calibration used is stored as
JSON in the dataset attribute ``granflow_unit_calibration``.

The converted values are float64 whatever the input dtype (integer and
float32 inputs are promoted before scaling, so no precision is lost).
"""

from __future__ import annotations

import json
import locale
import math
import re
import sys
import threading
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from granflow.exceptions import GranflowError, SchemaError

__all__ = [
    "CALIBRATION_KEYS",
    "G",
    "GROUPS",
    "SYMBOLS",
    "apply_units",
    "record_units",
    "scale_to_si",
    "to_si",
]

#: Standard gravity used for ``tau = sqrt(d / g)`` unless ``g`` is given (m s-2).
G = 9.81
#: granflow's own unit symbols and what each needs.
SYMBOLS = {
    "d": "the grain diameter (m): the scene's, or grain_diameter",
    "tau": "sqrt(d / g) (s): the grain diameter, and g (default 9.81 m s-2)",
    "frame": "1 / frame_rate (s): frame_rate (frames per second)",
    "px": "one pixel (m): pixel_size (m per pixel)",
}
#: Keys of a ``units=`` mapping that name a kind of quantity, and its SI unit.
GROUPS = {"length": "m", "velocity": "m s-1", "time": "s"}
#: Keys of a ``units=`` mapping that carry the calibration (numbers, SI).
CALIBRATION_KEYS = {
    "grain_diameter": "m",
    "frame_rate": "s-1",
    "pixel_size": "m px-1",
    "g": "m s-2",
}

_TOKEN = re.compile(r"(?<![A-Za-z_0-9])(d|tau|frame|px)(?:(?:\^|\*\*)?(-?\d+))?(?![A-Za-z_])")


def _calibration_value(name: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        out = math.nan
    if isinstance(value, bool) or not math.isfinite(out) or out <= 0.0:
        msg = (f"units: {name} must be a finite number > 0 ({CALIBRATION_KEYS[name]}), "
               f"got {value!r}")
        raise SchemaError(msg)
    return out


def _symbol_si(symbol: str, cal: Mapping[str, float]) -> tuple[float, str]:
    """SI value and unit of one of granflow's symbols, or a :class:`SchemaError`."""
    need = {"d": "grain_diameter", "tau": "grain_diameter", "frame": "frame_rate",
            "px": "pixel_size"}[symbol]
    if cal.get(need) is None:
        msg = (f"unit {symbol!r} is {SYMBOLS[symbol]}, but no {need} was given; "
               f"pass {need}=... (in units= as {{{need!r}: ...}})")
        raise SchemaError(msg)
    if symbol == "d":
        return float(cal["grain_diameter"]), "m"
    if symbol == "tau":
        return math.sqrt(float(cal["grain_diameter"]) / float(cal.get("g", G))), "s"
    if symbol == "frame":
        return 1.0 / float(cal["frame_rate"]), "s"
    return float(cal["pixel_size"]), "m"


def scale_to_si(
    unit: str,
    si: str,
    *,
    grain_diameter: float | None = None,
    frame_rate: float | None = None,
    pixel_size: float | None = None,
    g: float = G,
    name: str = "value",
) -> float:
    """The factor that takes a value in ``unit`` to the SI unit ``si``.

    Parameters
    ----------
    unit : str
        A UDUNITS string, possibly with granflow's symbols ``d``, ``tau``,
        ``frame``, ``px`` (see the module docstring).
    si : str
        The SI unit wanted (``"m"``, ``"s"``, ``"m s-1"``, ``"m2 s-1"``).
    grain_diameter, frame_rate, pixel_size, g : float, optional
        The calibration (m, s-1, m px-1, m s-2); needed only by the symbols used.
    name : str
        The variable converted (for the error message).

    Returns
    -------
    float
        ``value_si = value * factor``.

    Raises
    ------
    SchemaError
        For a unit string that does not parse, is not convertible to ``si``,
        has an offset, or needs calibration that is missing or not > 0.
    """
    try:
        cf_units = _import_cf_units()
    except ImportError:
        msg = ("converting units needs the cf-units package (UDUNITS-2): "
               "pip install cf-units")
        raise GranflowError(msg) from None
    if not isinstance(unit, str) or not unit.strip():
        msg = f"units of {name!r} must be a unit string such as {si!r}, got {unit!r}"
        raise SchemaError(msg)
    cal: dict[str, float] = {"g": _calibration_value("g", g)}
    for key, val in (("grain_diameter", grain_diameter), ("frame_rate", frame_rate),
                     ("pixel_size", pixel_size)):
        if val is not None:
            cal[key] = _calibration_value(key, val)

    def expand(match: re.Match[str]) -> str:
        value, base = _symbol_si(match.group(1), cal)
        power = f"^{match.group(2)}" if match.group(2) else ""
        return f"({value!r} {base}){power}"

    text = _TOKEN.sub(expand, unit)
    try:
        parsed = cf_units.Unit(text)
        target = cf_units.Unit(si)
    except ValueError:
        msg = (f"units of {name!r}: cannot parse {unit!r} (UDUNITS syntax, e.g. 'mm', "
               f"'cm s-1', or granflow's {', '.join(SYMBOLS)}: 'd tau-1', 'px frame-1')")
        raise SchemaError(msg) from None
    if not parsed.is_convertible(target):
        msg = f"units of {name!r}: {unit!r} cannot be converted to {si!r}"
        raise SchemaError(msg)
    zero = float(parsed.convert(0.0, target))
    if zero != 0.0:
        msg = f"units of {name!r}: {unit!r} has an offset from {si!r}; give a scale-only unit"
        raise SchemaError(msg)
    factor = float(parsed.convert(1.0, target))
    if not math.isfinite(factor) or factor <= 0.0:
        msg = f"units of {name!r}: {unit!r} gives the factor {factor!r} to {si!r}"
        raise SchemaError(msg)
    return factor


_LOCALE_LOCK = threading.Lock()


def _import_cf_units() -> Any:
    """``import cf_units`` in the C numeric locale.

    cf-units reads its unit database inside a context that saves the numeric
    locale with ``locale.getlocale()`` and sets it back. Where a program has
    called ``setlocale(LC_ALL, "")`` under ``LANG=C.UTF-8`` (Sphinx, IPython
    do), ``getlocale()`` names ``en_US.UTF-8``, which may not be installed,
    and the import fails with ``locale.Error``. In the C numeric locale the
    round trip works; the caller's locale is restored by its raw name.
    """
    if "cf_units" in sys.modules:
        return sys.modules["cf_units"]
    with _LOCALE_LOCK:
        saved = locale.setlocale(locale.LC_NUMERIC)  # the raw name: always settable back
        if saved != "C":
            locale.setlocale(locale.LC_NUMERIC, "C")
        try:
            import cf_units  # type: ignore[import-untyped]
        finally:
            if saved != "C":
                locale.setlocale(locale.LC_NUMERIC, saved)
    return cf_units


def to_si(
    values: npt.ArrayLike,
    unit: str,
    si: str = "m",
    *,
    grain_diameter: float | None = None,
    frame_rate: float | None = None,
    pixel_size: float | None = None,
    g: float = G,
) -> np.ndarray:
    """``values`` given in ``unit``, converted to the SI unit ``si`` (float64).

    Examples: ``to_si(x, "d", "m", grain_diameter=3e-3)``,
    ``to_si(t, "tau", "s", grain_diameter=3e-3)``,
    ``to_si(v, "px frame-1", "m s-1", pixel_size=3e-3 / 7.7, frame_rate=125)``,
    ``to_si(v, "mm s-1", "m s-1")``.

    Parameters
    ----------
    values : array_like
        Numbers in ``unit`` (any numeric dtype; promoted to float64 first).
    unit, si, grain_diameter, frame_rate, pixel_size, g
        As for ``scale_to_si``.

    Returns
    -------
    numpy.ndarray
        float64, ``values * factor``.

    Examples
    --------
    >>> to_si([1.0, 2.5], "mm")
    array([0.001 , 0.0025])
    >>> to_si([2.0], "d", grain_diameter=3e-3)
    array([0.006])
    >>> to_si([250.0], "frame", "s", frame_rate=125.0)
    array([2.])
    """
    factor = scale_to_si(unit, si, grain_diameter=grain_diameter, frame_rate=frame_rate,
                         pixel_size=pixel_size, g=g)
    arr = np.asarray(values)
    if arr.dtype.kind not in "fiu":
        msg = f"values to convert from {unit!r} must be numeric, got dtype {arr.dtype}"
        raise SchemaError(msg)
    return arr.astype(np.float64) * factor


def apply_units(
    arrays: Mapping[str, Any],
    si_units: Mapping[str, str],
    units: Mapping[str, Any] | None,
    *,
    grain_diameter: float | None,
) -> tuple[dict[str, Any], dict[str, str], dict[str, float]]:
    """Convert the named ``arrays`` to SI as a ``units=`` mapping asks.

    Parameters
    ----------
    arrays : mapping of str to array_like
        The variables (``None`` entries are passed through).
    si_units : mapping of str to str
        Each variable's SI unit (names without one are never converted).
    units : mapping or None
        The ``units=`` argument (see the module docstring); ``None`` or empty
        converts nothing.
    grain_diameter : float or None
        The scene's grain diameter (m), the default for ``d`` and ``tau``.

    Returns
    -------
    (dict, dict, dict)
        The arrays (converted ones as float64 arrays, ``xarray`` objects
        keeping their dims), the original unit of each converted name, and
        the calibration used (for ``granflow_unit_calibration``).

    Raises
    ------
    SchemaError
        For an unknown key (the message lists the allowed ones) or a bad unit.
    """
    out = dict(arrays)
    if not units:
        return out, {}, {}
    if not isinstance(units, Mapping):
        msg = (f"units must be a mapping such as {{'length': 'd', 'time': 'tau'}}, "
               f"got {units!r}")
        raise SchemaError(msg)
    names = [n for n in arrays if n in si_units]
    allowed = sorted(set(names) | set(GROUPS) | set(CALIBRATION_KEYS))
    cal: dict[str, float] = {}
    if grain_diameter is not None:
        cal["grain_diameter"] = float(grain_diameter)
    for key, value in units.items():
        if key in CALIBRATION_KEYS:
            cal[key] = _calibration_value(key, value)
        elif key not in allowed:
            msg = f"units: unknown key {key!r}; allowed: {allowed}"
            raise SchemaError(msg)
        elif not isinstance(value, str):
            msg = f"units[{key!r}] must be a unit string (e.g. 'mm' or 'd tau-1'), got {value!r}"
            raise SchemaError(msg)
    group_of = {si: group for group, si in GROUPS.items()}
    original: dict[str, str] = {}
    for name in names:
        si = si_units[name]
        unit = units.get(name, units.get(group_of.get(si, ""), None))
        if unit is None or arrays[name] is None:
            continue
        factor = scale_to_si(unit, si, name=name, **cal)
        value = arrays[name]
        if hasattr(value, "dims") and hasattr(value, "astype"):  # DataArray or Variable
            out[name] = value.astype(np.float64) * factor
        else:
            arr = np.asarray(value)
            if arr.dtype.kind not in "fiu":
                msg = f"variable {name!r} must be numeric, got dtype {arr.dtype}"
                raise SchemaError(msg)
            out[name] = arr.astype(np.float64) * factor
        original[name] = unit
    return out, original, cal


def record_units(ds: Any, original: Mapping[str, str], calibration: Mapping[str, float]) -> None:
    """Store what :func:`apply_units` did in ``ds``'s attributes (in place)."""
    if not original:
        return
    for name, unit in original.items():
        ds[name].attrs["granflow_original_units"] = unit
    cal = dict(calibration)
    cal.setdefault("g", G)
    ds.attrs["granflow_unit_calibration"] = json.dumps(cal, sort_keys=True)
