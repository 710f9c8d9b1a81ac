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
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from granflow.core._validate import check_positive, check_real
from granflow.core.geometry import Geometry, geometry_from_dict
from granflow.exceptions import SceneError

__all__ = ["OBSERVABLES", "SCENE_ATTRS", "Scene", "locate_toml_error"]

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
        Mean grain diameter ``d`` (m); ``d <= W``.
    flow_rate : float
        Bulk flow rate per unit depth ``Q`` (m^2 s-1), ``> 0``.
    heights : sequence of float, optional
        Heights above the orifice where answers are needed (m), strictly
        increasing, in ``[0, H]``. ``None``: the backend chooses rows up to
        the top of the window.
    window : (x_min, x_max, z_min, z_max), optional
        The observed region (m); default the whole container
        ``(-L/2, L/2, 0, H)``.
    observables : sequence of str
        Any of ``"velocity"``, ``"stream_function"``, ``"tracks"``,
        ``"diffusion"``.
    tol : float
        Requested relative accuracy, in ``(0, 1)``.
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
                f"got {geom!r} of type {type(geom).__name__}"
            )
            raise SceneError(msg)
        d = check_positive("grain_diameter", self.grain_diameter)
        if d > geom.orifice:
            msg = (
                f"grain_diameter must be <= the orifice width W = {geom.orifice!r} m "
                f"(grains must fit through), got {self.grain_diameter!r}"
            )
            raise SceneError(msg)
        q = check_positive("flow_rate", self.flow_rate, units="m2 s-1")
        tol = check_real("tol", self.tol)
        if not 0.0 < tol < 1.0:
            msg = f"tol must be in (0, 1), got {self.tol!r}"
            raise SceneError(msg)
        object.__setattr__(self, "grain_diameter", d)
        object.__setattr__(self, "flow_rate", q)
        object.__setattr__(self, "tol", tol)
        object.__setattr__(self, "heights", self._check_heights(self.heights))
        object.__setattr__(self, "window", self._check_window(self.window))
        object.__setattr__(self, "observables", self._check_observables(self.observables))

    # -- validation --------------------------------------------------------
    def _check_heights(self, heights: Iterable[float] | None) -> tuple[float, ...] | None:
        if heights is None:
            return None
        if isinstance(heights, str | bytes) or not isinstance(heights, Iterable | np.ndarray):
            msg = f"heights must be a sequence of heights in m, got {heights!r}"
            raise SceneError(msg)
        values = tuple(check_real(f"heights[{i}]", h) for i, h in enumerate(heights))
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
        return values

    def _check_window(
        self, window: Iterable[float] | None
    ) -> tuple[float, float, float, float] | None:
        if window is None:
            return None
        if isinstance(window, str | bytes) or not isinstance(window, Iterable | np.ndarray):
            msg = f"window must be (x_min, x_max, z_min, z_max) in m, got {window!r}"
            raise SceneError(msg)
        names = ("x_min", "x_max", "z_min", "z_max")
        values = list(window)
        if len(values) != 4:
            msg = f"window must have 4 values (x_min, x_max, z_min, z_max), got {window!r}"
            raise SceneError(msg)
        x0, x1, z0, z1 = (check_real(f"window.{n}", v) for n, v in zip(names, values, strict=True))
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
                f"got {observables!r}"
            )
            raise SceneError(msg) from None
        if not values:
            msg = f"observables must not be empty; choose from {OBSERVABLES}"
            raise SceneError(msg)
        for name in values:
            if name not in OBSERVABLES:
                msg = f"unknown observable {name!r}; allowed: {', '.join(OBSERVABLES)}"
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
            msg = f"geometry must be a table, got {geometry!r}"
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

        def get(key: str) -> Any:
            value = attrs[SCENE_ATTRS[key]]
            return value.item() if isinstance(value, np.generic) else value

        kind = get("kind")
        geometry: dict[str, Any] = {
            "kind": kind,
            "width": float(get("width")),
            "orifice": float(get("orifice")),
            "height": float(get("height")),
        }
        if kind == "hopper":
            geometry["angle"] = float(get("angle"))
        elif SCENE_ATTRS["orifice_center"] in attrs:
            geometry["orifice_center"] = float(get("orifice_center"))
        if SCENE_ATTRS["depth"] in attrs:
            geometry["depth"] = float(get("depth"))
        data: dict[str, Any] = {
            "geometry": geometry,
            "grain_diameter": float(get("grain_diameter")),
            "flow_rate": float(get("flow_rate")),
        }
        if SCENE_ATTRS["observables"] in attrs:
            data["observables"] = str(get("observables")).split()
        if SCENE_ATTRS["tol"] in attrs:
            data["tol"] = float(get("tol"))
        for key in ("heights", "window"):
            if SCENE_ATTRS[key] in attrs:
                data[key] = [float(v) for v in np.atleast_1d(attrs[SCENE_ATTRS[key]])]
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

        Errors name the offending key and its line in the file.
        """
        if not isinstance(path, str | os.PathLike):
            msg = f"scene file path must be a string or path, got {path!r}"
            raise SceneError(msg)
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            msg = f"cannot read scene file {str(path)!r}: {exc.strerror or exc}"
            raise SceneError(msg) from None
        except UnicodeDecodeError:
            msg = f"scene file {str(path)!r} is not UTF-8 text (a TOML scene is expected)"
            raise SceneError(msg) from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            msg = f"{path}: invalid TOML: {exc}"
            raise SceneError(msg) from None
        try:
            return cls.from_dict(data)
        except SceneError as exc:
            raise SceneError(locate_toml_error(str(exc), text, path)) from None


def locate_toml_error(message: str, text: str, path: Path) -> str:
    """Prefix ``message`` with the file and the line of the first key it names."""
    names = re.findall(r"'([A-Za-z_][\w]*)'|\b([a-z_]+)(?:\[\d+\])?\b must", message)
    for quoted, bare in names:
        key = quoted or bare
        for lineno, line in enumerate(text.splitlines(), start=1):
            if re.match(rf"\s*{re.escape(key)}\s*=", line):
                return f"{path}, line {lineno} ({key}): {message}"
    return f"{path}: {message}"

