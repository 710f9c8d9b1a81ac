"""Scenes: what is modelled (geometry, grain, flow) and what is asked of it.

A :class:`Scene` is immutable and validated at construction; invalid values
raise :class:`~granflow.exceptions.SceneError` naming the field and the
allowed range. A scene round-trips exactly through flat dataset attributes
(:meth:`Scene.to_attrs`, :meth:`Scene.from_attrs`) and through TOML
(:meth:`Scene.to_toml`, :meth:`Scene.from_toml`).
"""

from __future__ import annotations

import os
import re
import tomllib
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from granflow.core._files import INPUT_CAP_BYTES, read_input
from granflow.core.geometry import (
    Geometry,
    check_finite,
    check_length,
    check_length_ratios,
    geometry_from_dict,
    show,
)
from granflow.exceptions import GranflowWarning, SceneError

__all__ = ["FLOW_RATE_RANGE", "OBSERVABLES", "SCENE_ATTRS", "Scene", "locate_toml_error",
           "read_toml"]

#: Flow rates per unit depth (m2 s-1) a scene accepts: far beyond any granular
#: flow on both sides, and far inside the float range for every model's speeds.
FLOW_RATE_RANGE: tuple[float, float] = (1e-30, 1e30)

#: Observables a scene may ask for.
OBSERVABLES: tuple[str, ...] = ("velocity", "stream_function", "tracks", "diffusion")

#: Global attribute names under which a scene is stored in a dataset.
SCENE_ATTRS: dict[str, str] = {
    "kind": "scene_geometry",
    "width": "scene_width",
    "orifice": "scene_orifice",
    "orifice_center": "scene_orifice_center",
    "angle": "scene_angle",
    "height": "scene_height",
    "depth": "scene_depth",
    "grain_diameter": "scene_grain_diameter",
    "flow_rate": "scene_flow_rate",
    "heights": "scene_heights",
    "window": "scene_window",
    "observables": "scene_observables",
    "tol": "scene_tol",
}

_SCENE_KEYS = {"grain_diameter", "flow_rate", "heights", "window", "observables", "tol"}


@dataclass(frozen=True)
class Scene:
    """A container, its grains and flow, and the answers asked for.

    Parameters
    ----------
    geometry : Silo or Hopper
        The container.
    grain_diameter : float
        Mean grain diameter ``d`` (m); ``d <= W``, and within a factor 1e12 of
        the container's lengths (see :class:`granflow.Silo` and :class:`granflow.Hopper`).
    flow_rate : float
        Bulk flow rate per unit depth ``Q`` (m^2 s-1), in
        ``FLOW_RATE_RANGE`` (1e-30 to 1e30).
    heights : sequence of float, optional
        Heights above the orifice where answers are needed (m): a list,
        tuple or 1-D array of numbers (a dict or set is refused), strictly
        increasing, in ``[0, H]``. ``None``: the backend chooses rows up to
        the top of the window. Heights outside the window's ``[z_min,
        z_max]`` are answered (a model may be asked beyond the observed
        region, and archives holding such scenes stay readable) with a
        :class:`~granflow.GranflowWarning`, since that is usually a slip.
    window : (x_min, x_max, z_min, z_max), optional
        The observed region (m); default the whole container
        ``(-L/2, L/2, 0, H)``.
    observables : sequence of str
        Any of ``"velocity"``, ``"stream_function"``, ``"tracks"``,
        ``"diffusion"``.
    tol : float
        Requested relative accuracy, in ``(0, 1)``.

    Examples
    --------
    >>> import granflow
    >>> d = 3e-3
    >>> scene = granflow.Scene(granflow.Silo(20 * d, 4 * d, 200 * d), d, 1e-4, heights=(10 * d,))
    >>> scene.geometry.kind, scene.observables, scene.tol
    ('silo', ('velocity',), 0.001)
    """

    geometry: Geometry
    grain_diameter: float
    flow_rate: float
    heights: tuple[float, ...] | None = None
    window: tuple[float, float, float, float] | None = None
    observables: tuple[str, ...] = ("velocity",)
    tol: float = 1e-3

    def __post_init__(self) -> None:
        geom = self.geometry
        if not isinstance(geom, Geometry):
            msg = (
                "geometry must be a granflow.Silo or granflow.Hopper, "
                f"got {show(geom)} of type {type(geom).__name__}"
            )
            raise SceneError(msg)
        d = check_length("grain_diameter", self.grain_diameter)
        if d > geom.orifice:
            msg = (
                f"grain_diameter must be <= the orifice width W = {geom.orifice!r} m "
                f"(grains must fit through), got {self.grain_diameter!r}"
            )
            raise SceneError(msg)
        check_length_ratios({"width": geom.width, "height": geom.height, "depth": geom.depth,
                             "grain_diameter": d})
        q = check_finite("flow_rate", self.flow_rate)
        lo, hi = FLOW_RATE_RANGE
        if q <= 0.0:
            msg = f"flow_rate must be > 0 m2 s-1, got {self.flow_rate!r}"
            raise SceneError(msg)
        if not lo <= q <= hi:
            msg = (
                f"flow_rate must be in [{lo:g}, {hi:g}] m2 s-1 (far beyond any granular flow; "
                f"the linear models scale with Q: solve at a moderate Q and scale), "
                f"got {self.flow_rate!r}"
            )
            raise SceneError(msg)
        tol = check_finite("tol", self.tol)
        if not 0.0 < tol < 1.0:
            msg = f"tol must be in (0, 1), got {self.tol!r}"
            raise SceneError(msg)
        object.__setattr__(self, "grain_diameter", d)
        object.__setattr__(self, "flow_rate", q)
        object.__setattr__(self, "tol", tol)
        object.__setattr__(self, "window", self._check_window(self.window))
        object.__setattr__(self, "heights", self._check_heights(self.heights))
        object.__setattr__(self, "observables", self._check_observables(self.observables))

    # -- validation --------------------------------------------------------
    def _check_heights(self, heights: Iterable[float] | None) -> tuple[float, ...] | None:
        if heights is None:
            return None
        if isinstance(heights, np.ndarray) and heights.ndim != 1:
            msg = f"heights must be a 1-D sequence of heights in m, got an array of shape " \
                  f"{heights.shape}"
            raise SceneError(msg)
        if (isinstance(heights, str | bytes | Mapping | set | frozenset)
                or not isinstance(heights, Iterable | np.ndarray)):
            msg = (
                "heights must be a sequence of heights in m (a list, tuple or 1-D array), "
                f"got {show(heights)} of type {type(heights).__name__}"
            )
            raise SceneError(msg)
        values = tuple(check_finite(f"heights[{i}]", h) for i, h in enumerate(heights))
        if not values:
            msg = "heights must not be empty (use None to let the backend choose)"
            raise SceneError(msg)
        H = self.geometry.height
        for i, h in enumerate(values):
            if not 0.0 <= h <= H:
                msg = f"heights[{i}] must be in [0, H = {H!r}] m, got {h!r}"
                raise SceneError(msg)
        if any(b <= a for a, b in zip(values, values[1:], strict=False)):
            msg = f"heights must be strictly increasing, got {list(values)!r}"
            raise SceneError(msg)
        if self.window is not None:
            z0, z1 = self.window[2], self.window[3]
            outside = [h for h in values if not z0 <= h <= z1]
            if outside:
                msg = (
                    f"heights {outside!r} m lie outside the window's z range [{z0!r}, {z1!r}] m: "
                    "they are answered, but the observed region does not cover them; widen "
                    "the window or set window=None if that is not meant"
                )
                warnings.warn(msg, GranflowWarning, stacklevel=4)
        return values

    def _check_window(
        self, window: Iterable[float] | None
    ) -> tuple[float, float, float, float] | None:
        if window is None:
            return None
        if (isinstance(window, str | bytes | Mapping | set | frozenset)
                or not isinstance(window, Iterable | np.ndarray)):
            msg = f"window must be (x_min, x_max, z_min, z_max) in m, got {show(window)}"
            raise SceneError(msg)
        names = ("x_min", "x_max", "z_min", "z_max")
        values = list(window)
        if len(values) != 4:
            msg = f"window must have 4 values (x_min, x_max, z_min, z_max), got {show(window)}"
            raise SceneError(msg)
        x0, x1, z0, z1 = (check_finite(f"window.{n}", v)
                          for n, v in zip(names, values, strict=True))
        half = 0.5 * self.geometry.width
        H = self.geometry.height
        if not -half <= x0 < x1 <= half:
            msg = (
                f"window x range must satisfy -L/2 <= x_min < x_max <= L/2 with L/2 = {half!r} m, "
                f"got x_min={x0!r}, x_max={x1!r}"
            )
            raise SceneError(msg)
        if not 0.0 <= z0 < z1 <= H:
            msg = (
                f"window z range must satisfy 0 <= z_min < z_max <= H = {H!r} m, "
                f"got z_min={z0!r}, z_max={z1!r}"
            )
            raise SceneError(msg)
        return (x0, x1, z0, z1)

    @staticmethod
    def _check_observables(observables: Iterable[str]) -> tuple[str, ...]:
        if isinstance(observables, str):
            observables = (observables,)
        try:
            values = tuple(observables)
        except TypeError:
            msg = (
                f"observables must be a sequence of names from {OBSERVABLES}, "
                f"got {show(observables)}"
            )
            raise SceneError(msg) from None
        if not values:
            msg = f"observables must not be empty; choose from {OBSERVABLES}"
            raise SceneError(msg)
        for name in values:
            if name not in OBSERVABLES:
                msg = f"unknown observable {show(name)}; allowed: {', '.join(OBSERVABLES)}"
                raise SceneError(msg)
        return tuple(dict.fromkeys(values))

    # -- derived quantities ------------------------------------------------
    @property
    def plug_speed(self) -> float:
        """Mean speed far above the orifice ``v* = Q / L`` (m s-1)."""
        return self.flow_rate / self.geometry.width

    @property
    def window_or_container(self) -> tuple[float, float, float, float]:
        """The window, or the whole container when none is set (m)."""
        if self.window is not None:
            return self.window
        half = 0.5 * self.geometry.width
        return (-half, half, 0.0, self.geometry.height)

    @property
    def top(self) -> float:
        """Highest height the scene asks about (m)."""
        if self.heights is not None:
            return self.heights[-1]
        return self.window_or_container[3]

    def replace(self, **changes: Any) -> Scene:
        """A copy with some fields changed (validated again)."""
        data: dict[str, Any] = {
            "geometry": self.geometry,
            "grain_diameter": self.grain_diameter,
            "flow_rate": self.flow_rate,
            "heights": self.heights,
            "window": self.window,
            "observables": self.observables,
            "tol": self.tol,
        }
        unknown = set(changes) - set(data)
        if unknown:
            msg = f"unknown scene field(s) {sorted(unknown)}; allowed: {sorted(data)}"
            raise SceneError(msg)
        data.update(changes)
        return Scene(**data)

    # -- serialisation -----------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Nested dict of plain values: ``{"geometry": {...}, "grain_diameter": ...}``."""
        out: dict[str, Any] = {
            "geometry": self.geometry.to_dict(),
            "grain_diameter": self.grain_diameter,
            "flow_rate": self.flow_rate,
            "observables": list(self.observables),
            "tol": self.tol,
        }
        if self.heights is not None:
            out["heights"] = list(self.heights)
        if self.window is not None:
            out["window"] = list(self.window)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scene:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`SceneError`."""
        if not isinstance(data, Mapping):
            msg = f"a scene must be a mapping, got {type(data).__name__}"
            raise SceneError(msg)
        items = dict(data)
        if "geometry" not in items:
            msg = "scene is missing the 'geometry' table (kind = 'silo' or 'hopper', ...)"
            raise SceneError(msg)
        geometry = items.pop("geometry")
        if not isinstance(geometry, Mapping):
            msg = f"geometry must be a table, got {show(geometry)}"
            raise SceneError(msg)
        unknown = set(items) - _SCENE_KEYS
        if unknown:
            msg = (
                f"unknown scene key(s) {sorted(unknown)}; "
                f"allowed: {sorted(_SCENE_KEYS | {'geometry'})}"
            )
            raise SceneError(msg)
        for key in ("grain_diameter", "flow_rate"):
            if key not in items:
                msg = f"scene is missing the required key {key!r}"
                raise SceneError(msg)
        return cls(geometry_from_dict(dict(geometry)), **items)

    def to_attrs(self) -> dict[str, Any]:
        """Flat, netCDF-safe global attributes describing the scene (SI units)."""
        g = self.geometry
        attrs: dict[str, Any] = {
            SCENE_ATTRS["kind"]: g.kind,
            SCENE_ATTRS["width"]: g.width,
            SCENE_ATTRS["orifice"]: g.orifice,
            SCENE_ATTRS["orifice_center"]: g.orifice_center,
            SCENE_ATTRS["angle"]: g.angle,
            SCENE_ATTRS["height"]: g.height,
            SCENE_ATTRS["grain_diameter"]: self.grain_diameter,
            SCENE_ATTRS["flow_rate"]: self.flow_rate,
            SCENE_ATTRS["observables"]: " ".join(self.observables),
            SCENE_ATTRS["tol"]: self.tol,
        }
        if g.depth is not None:
            attrs[SCENE_ATTRS["depth"]] = g.depth
        if self.heights is not None:
            attrs[SCENE_ATTRS["heights"]] = np.asarray(self.heights, dtype=float)
        if self.window is not None:
            attrs[SCENE_ATTRS["window"]] = np.asarray(self.window, dtype=float)
        return attrs

    @classmethod
    def from_attrs(cls, attrs: Mapping[str, Any]) -> Scene:
        """Rebuild a scene from :meth:`to_attrs` output (for instance ``ds.attrs``).

        Raises
        ------
        SceneError
            Naming the missing attribute when the dataset carries no scene.
        """
        required = ("kind", "width", "orifice", "height", "grain_diameter", "flow_rate")
        missing = [SCENE_ATTRS[k] for k in required if SCENE_ATTRS[k] not in attrs]
        if missing:
            msg = (
                f"dataset has no scene: missing attribute(s) {', '.join(missing)}; "
                "build it with granflow.field_dataset(..., scene=...) or set "
                "ds.attrs.update(scene.to_attrs())"
            )
            raise SceneError(msg)

        def number(key: str) -> Any:
            return _attr_number(SCENE_ATTRS[key], attrs[SCENE_ATTRS[key]])

        kind = attrs[SCENE_ATTRS["kind"]]
        if isinstance(kind, np.generic | np.ndarray) and np.ndim(kind) == 0:
            kind = np.asarray(kind).item()
        if not isinstance(kind, str) or kind not in ("silo", "hopper"):
            msg = (f"geometry kind must be one of ['hopper', 'silo'] (dataset attribute "
                   f"{SCENE_ATTRS['kind']!r}), got {show(kind)} of type {type(kind).__name__}")
            raise SceneError(msg)
        geometry: dict[str, Any] = {
            "kind": kind,
            "width": number("width"),
            "orifice": number("orifice"),
            "height": number("height"),
        }
        if kind == "hopper":
            geometry["angle"] = number("angle")
        elif SCENE_ATTRS["orifice_center"] in attrs:
            geometry["orifice_center"] = number("orifice_center")
        if SCENE_ATTRS["depth"] in attrs:
            geometry["depth"] = number("depth")
        data: dict[str, Any] = {
            "geometry": geometry,
            "grain_diameter": number("grain_diameter"),
            "flow_rate": number("flow_rate"),
        }
        if SCENE_ATTRS["observables"] in attrs:
            names = attrs[SCENE_ATTRS["observables"]]
            data["observables"] = names if isinstance(names, list | tuple) else str(names).split()
        if SCENE_ATTRS["tol"] in attrs:
            data["tol"] = number("tol")
        for key in ("heights", "window"):
            if SCENE_ATTRS[key] in attrs:
                data[key] = _attr_numbers(SCENE_ATTRS[key], attrs[SCENE_ATTRS[key]])
        return cls.from_dict(data)

    def to_toml(self, path: str | os.PathLike[str]) -> Path:
        """Write the scene as TOML (atomically) and return the path."""
        import tomli_w

        from granflow.core._files import atomic_write_bytes

        data = self.to_dict()
        text = "# granflow scene (SI units: m, m2 s-1; angle in degrees)\n" + tomli_w.dumps(data)
        return atomic_write_bytes(Path(path), text.encode())

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> Scene:
        """Read a scene written by :meth:`to_toml` (or by hand).

        Errors name the offending key and its line in the file. The file must
        be a regular file of at most 1 MiB of UTF-8 text (a byte-order mark
        is allowed), see ``read_toml``.
        """
        data, text = read_toml(path, "scene file", SceneError)
        path = Path(path)
        try:
            return cls.from_dict(data)
        except SceneError as exc:
            raise SceneError(locate_toml_error(str(exc), text, path)) from None


def _attr_number(name: str, value: Any) -> Any:
    """A scene attribute's number (a plain int or float; a numeric string is read)."""
    if isinstance(value, np.ndarray | np.generic) and value.size == 1:
        if value.dtype.kind in "iuf":
            return np.asarray(value).reshape(()).item()
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    elif isinstance(value, int | float) and not isinstance(value, bool):
        return value
    msg = (f"dataset attribute {name!r} must be a number, got {show(value)} of type "
           f"{type(value).__name__}")
    raise SceneError(msg)


def _attr_numbers(name: str, value: Any) -> list[float]:
    """A scene attribute's 1-D list of numbers (heights, window)."""
    try:
        arr = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError, RecursionError, OverflowError):
        arr = None
    if arr is None or arr.ndim != 1:
        msg = f"dataset attribute {name!r} must be a list of numbers (m), got {show(value)}"
        raise SceneError(msg)
    return [float(v) for v in arr]


def read_toml(path: str | os.PathLike[str], what: str = "scene file",
              error: type[Exception] = SceneError,
              cap: int = INPUT_CAP_BYTES) -> tuple[dict[str, Any], str]:
    """Parse a TOML input file; return ``(data, text)`` (``text`` for :func:`locate_toml_error`).

    The file is read only if it is a regular file of at most ``cap`` bytes
    (default 1 MiB): a FIFO does not block, a link to ``/dev/zero`` is not
    read (:func:`granflow.core._files.read_input`). A UTF-8 byte-order mark
    (written by some Windows editors) is skipped. ``error`` (naming ``what``
    and the file) is raised for an unreadable file, text that is not UTF-8,
    invalid TOML (with tomllib's line and column) or nesting too deep to parse.
    """
    if not isinstance(path, str | os.PathLike):
        msg = f"{what} path must be a string or path, got {show(path)}"
        raise error(msg)
    raw = read_input(path, what, error, cap)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        msg = (f"{what} {str(path)!r} is not UTF-8 text (byte {exc.start}); "
               "a TOML file is expected")
        raise error(msg) from None
    text = text.removeprefix("\ufeff")  # a UTF-8 byte-order mark
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = f"{path}: invalid TOML: {exc}"
        raise error(msg) from None
    except RecursionError:
        msg = f"{path}: invalid TOML: arrays or tables nested too deeply to parse"
        raise error(msg) from None
    return data, text


_GEOMETRY_KEYS = frozenset({"kind", "width", "orifice", "height", "depth", "orifice_center",
                            "angle"})
_KEY_PART = r"""(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|'[^']*')"""
_KEY = rf"{_KEY_PART}(?:\s*\.\s*{_KEY_PART})*"
_HEADER_RE = re.compile(rf"\s*\[\[?\s*({_KEY})\s*\]\]?")
_ASSIGN_RE = re.compile(rf"\s*({_KEY})\s*=")


def _key_path(key: str) -> tuple[str, ...]:
    parts = re.findall(_KEY_PART, key)
    out = []
    for part in parts:
        if part[0] in "\"'":
            try:
                part = tomllib.loads(f"k = {part}")["k"]
            except tomllib.TOMLDecodeError:
                part = part[1:-1]
        out.append(part)
    return tuple(out)


def _scan_value(text: str, depth: int) -> tuple[int, str | None]:
    """Bracket depth after ``text`` (strings and comments skipped), and an open ``\"\"\"``."""
    i = 0
    while i < len(text):
        c = text[i]
        if c == "#":
            break
        if text.startswith(('"""', "'''"), i):
            delim = text[i:i + 3]
            close = text.find(delim, i + 3)
            if close < 0:
                return depth, delim
            i = close + 3
            continue
        if c in "\"'":
            j = i + 1
            while j < len(text) and text[j] != c:
                j += 2 if c == '"' and text[j] == "\\" else 1
            i = j + 1
            continue
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(c, 0)
        i += 1
    return max(depth, 0), None


def toml_key_lines(text: str) -> dict[tuple[str, ...], int]:
    """The first line of every table header and key (as a full key path) in TOML ``text``."""
    lines: dict[tuple[str, ...], int] = {}
    table: tuple[str, ...] = ()
    depth, open_string = 0, None
    for lineno, line in enumerate(text.splitlines(), start=1):
        if open_string is not None:
            end = line.find(open_string)
            if end < 0:
                continue
            depth, open_string = _scan_value(line[end + 3:], depth)
            continue
        if depth > 0:
            depth, open_string = _scan_value(line, depth)
            continue
        header = _HEADER_RE.match(line)
        if header:
            table = _key_path(header.group(1))
            lines.setdefault(table, lineno)
            continue
        assign = _ASSIGN_RE.match(line)
        if assign:
            lines.setdefault(table + _key_path(assign.group(1)), lineno)
            depth, open_string = _scan_value(line[assign.end():], 0)
    return lines


def _message_key(message: str) -> tuple[str, ...] | None:
    """The TOML key path a scene or geometry error is about, from its wording."""
    unknown = re.match(r"unknown (\w+) (?:key|field)\(s\) \[(['\"])(.*?)\2", message)
    if unknown:
        table = () if unknown.group(1) == "scene" else ("geometry",)
        return (*table, unknown.group(3))
    if re.match(r"\w+ geometry is missing|geometry (?:kind )?must", message):
        return ("geometry", "kind") if "kind" in message.split(" must")[0] else ("geometry",)
    if message.startswith("unknown observable"):
        return ("observables",)
    lead = re.match(r"([A-Za-z_]\w*)(?:\[\d+\]|\.\w+)?\b", message)
    if lead is None:
        return None
    key = lead.group(1)
    return ("geometry", key) if key in _GEOMETRY_KEYS else (key,)


def locate_toml_error(message: str, text: str, path: Path) -> str:
    """Prefix a scene error ``message`` with the file, and the line of the key it is about.

    The key is found from the message's wording (its leading field name, or
    the key an "unknown key" message names) and looked up as a full key path
    in the file's tables, so a key of the same name in another table, a
    quoted (non-ASCII) key or a name in the message's list of allowed keys
    cannot mislead it. A missing key gets its table's line, or none.
    """
    key = _message_key(message)
    if key:
        lines = toml_key_lines(text)
        for n in range(len(key), 0, -1):
            if key[:n] in lines:
                return f"{path}, line {lines[key[:n]]} ({key[n - 1]}): {message}"
    return f"{path}: {message}"
