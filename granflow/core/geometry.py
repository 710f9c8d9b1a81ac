"""Container geometries: the flat-bottom :class:`Silo` and the :class:`Hopper`.

Conventions (PHYSICS.md): ``x`` horizontal, centred on the orifice; ``z``
vertical, upward, ``z = 0`` at the orifice plane. All lengths in metres,
angles in degrees measured from the horizontal.

Valid lengths: every length lies in :data:`LENGTH_RANGE` (1e-12 to 1e12 m,
far beyond any granular system on both sides, and far inside the float range
so that products of lengths stay finite), and the lengths of one container
(and its scene's grain) lie within a factor ``1 / MIN_LENGTH_RATIO = 1e12``
of each other, so that floating point resolves the smallest next to the
largest (``orifice / width >= 1e-12``, ...).
"""

from __future__ import annotations

import abc
import math
import reprlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from granflow.core._validate import check_real
from granflow.exceptions import SceneError

__all__ = [
    "LENGTH_RANGE",
    "MIN_LENGTH_RATIO",
    "Geometry",
    "Hopper",
    "Silo",
    "check_finite",
    "check_length",
    "check_length_ratios",
    "geometry_from_dict",
    "show",
]

ArrayLike = npt.ArrayLike

#: Lengths (m) a geometry or a scene accepts.
LENGTH_RANGE: tuple[float, float] = (1e-12, 1e12)
#: Smallest ratio of two lengths of one scene (orifice / width, grain / height ...).
MIN_LENGTH_RATIO = 1e-12


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother = 3, 60, 60


def show(value: Any) -> str:
    """A short ``repr`` for messages: deep or long values are abbreviated, never recursed."""
    try:
        return _REPR.repr(value)
    except Exception:  # a broken __repr__
        return f"<{type(value).__name__}>"


def check_finite(name: str, value: Any, *, error: type[Exception] = SceneError) -> float:
    """``value`` as a finite float, or ``error`` naming ``name`` (an integer too large too)."""
    if isinstance(value, list | tuple | dict | set | frozenset | str | bytes):
        msg = f"{name} must be a real number, got {show(value)} of type {type(value).__name__}"
        raise error(msg)
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 1023:
        digits = int(value.bit_length() * math.log10(2))
        msg = f"{name} must be finite, got an integer of about 10^{digits}"
        raise error(msg)
    return check_real(name, value, error=error)


def check_length(name: str, value: Any) -> float:
    """``value`` as a float in :data:`LENGTH_RANGE` (m), or a :class:`SceneError` naming it."""
    out = check_finite(name, value)
    if out <= 0.0:
        msg = f"{name} must be > 0 m, got {value!r}"
        raise SceneError(msg)
    lo, hi = LENGTH_RANGE
    if not lo <= out <= hi:
        msg = (
            f"{name} must be in [{lo:g}, {hi:g}] m (lengths are in metres), got {value!r}"
        )
        raise SceneError(msg)
    return out


def check_length_ratios(lengths: dict[str, float | None]) -> None:
    """Raise :class:`SceneError` unless every length is >= ``MIN_LENGTH_RATIO`` x the largest."""
    given = {k: v for k, v in lengths.items() if v is not None}
    big_name, big = max(given.items(), key=lambda kv: kv[1])
    for name, value in given.items():
        if value < MIN_LENGTH_RATIO * big:
            msg = (
                f"{name} = {value!r} m is too small next to {big_name} = {big!r} m: the lengths "
                f"of a scene must lie within a factor {1 / MIN_LENGTH_RATIO:g} of each other "
                f"({name}/{big_name} >= {MIN_LENGTH_RATIO:g}) for floating point to resolve them"
            )
            raise SceneError(msg)


def _as_z(z: ArrayLike) -> np.ndarray:
    arr = np.asarray(z, dtype=float)
    if not np.all(np.isfinite(arr)):
        msg = f"z must be finite heights in m, got {z!r}"
        raise SceneError(msg)
    return arr


class Geometry(abc.ABC):
    """Common base of the container geometries (not instantiated directly)."""

    kind: ClassVar[str] = ""
    width: float
    orifice: float
    height: float
    depth: float | None
    orifice_center: float
    angle: float

    def width_at(self, z: ArrayLike) -> np.ndarray:
        """Distance between the walls at height ``z`` (m)."""
        left, right = self.walls(z)
        return right - left

    @abc.abstractmethod
    def walls(self, z: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Wall positions ``(x_left, x_right)`` at heights ``z`` (m), vectorised."""

    @abc.abstractmethod
    def wall_normals(self, z: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Outward unit normals ``(n_left, n_right)``, each of shape ``z.shape + (2,)``.

        Components are ``(n_x, n_z)``; a velocity ``(u, -v)`` is tangent to a
        wall when ``u n_x - v n_z = 0``.
        """

    def contains(self, x: ArrayLike, z: ArrayLike) -> np.ndarray:
        """True where ``(x, z)`` lies inside the container (walls included)."""
        x = np.asarray(x, dtype=float)
        z = np.asarray(z, dtype=float)
        left, right = self.walls(np.clip(z, 0.0, self.height))
        return (z >= 0.0) & (z <= self.height) & (x >= left) & (x <= right)

    @abc.abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """The geometry as a flat dict of plain values (for attributes and TOML)."""


@dataclass(frozen=True)
class Silo(Geometry):
    """Flat-bottom silo with vertical walls and a slit orifice.

    Parameters
    ----------
    width : float
        Distance ``L`` between the vertical walls (m).
    orifice : float
        Orifice width ``W`` (m), ``0 < W <= L``.
    height : float
        Height ``H`` of the container above the orifice plane (m).
    depth : float, optional
        Gap between the front and back plates (m), for quasi-2-D cells.
    orifice_center : float
        Horizontal position of the orifice centre (m). ``x = 0`` is the middle
        of the container; the orifice spans ``|x - orifice_center| < W/2`` and
        must lie between the walls.
    """

    kind: ClassVar[str] = "silo"

    width: float
    orifice: float
    height: float
    depth: float | None = None
    orifice_center: float = 0.0
    angle: ClassVar[float] = 0.0  # type: ignore[misc]  # a silo's walls are vertical

    def __post_init__(self) -> None:
        L = check_length("width", self.width)
        W = check_length("orifice", self.orifice)
        H = check_length("height", self.height)
        if W > L:
            msg = f"orifice must be <= width = {L!r} m, got {self.orifice!r}"
            raise SceneError(msg)
        D = None if self.depth is None else check_length("depth", self.depth)
        check_length_ratios({"width": L, "height": H, "depth": D, "orifice": W})
        xc = check_finite("orifice_center", self.orifice_center)
        limit = (L - W) / 2.0
        if abs(xc) > limit + 1e-12 * L:  # round-off allowance relative to the width
            msg = (
                f"orifice_center must lie in [{-limit!r}, {limit!r}] m so the orifice "
                f"stays between the walls, got {self.orifice_center!r}"
            )
            raise SceneError(msg)
        xc = math.copysign(min(abs(xc), limit), xc)  # round-off overshoot: onto the wall
        for name, value in (("width", L), ("orifice", W), ("height", H), ("depth", D),
                            ("orifice_center", xc)):
            object.__setattr__(self, name, value)

    def walls(self, z: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Wall positions ``(x_left, x_right) = (-L/2, L/2)`` at every height (m)."""
        z = _as_z(z)
        half = 0.5 * self.width
        return np.full(z.shape, -half), np.full(z.shape, half)

    def wall_normals(self, z: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Outward unit normals: ``(-1, 0)`` on the left wall, ``(1, 0)`` on the right."""
        z = _as_z(z)
        left = np.zeros(z.shape + (2,))
        right = np.zeros(z.shape + (2,))
        left[..., 0] = -1.0
        right[..., 0] = 1.0
        return left, right

    def to_dict(self) -> dict[str, Any]:
        """Flat dict of the geometry's fields (SI units)."""
        out: dict[str, Any] = {
            "kind": self.kind,
            "width": self.width,
            "orifice": self.orifice,
            "height": self.height,
            "orifice_center": self.orifice_center,
        }
        if self.depth is not None:
            out["depth"] = self.depth
        return out


@dataclass(frozen=True)
class Hopper(Geometry):
    """Hopper: a funnel of angle ``theta`` from the horizontal below vertical walls.

    The walls are at ``x = +-L(z)/2`` with ``L(z) = min(L, W + 2 z / tan(theta))``;
    the funnel meets the vertical walls at ``z_t = (L - W) tan(theta) / 2``
    (:attr:`kink_height`). ``theta = 90`` is a vertical channel of width ``W``.

    Parameters
    ----------
    width : float
        Distance ``L`` between the vertical walls (m).
    orifice : float
        Orifice width ``W`` at ``z = 0`` (m), ``0 < W <= L``; centred.
    angle : float
        Funnel angle ``theta`` from the horizontal (degrees), ``0 < theta <= 90``.
    height : float
        Height of the container above the orifice plane (m).
    depth : float, optional
        Gap between the front and back plates (m).
    """

    kind: ClassVar[str] = "hopper"

    width: float
    orifice: float
    angle: float
    height: float
    depth: float | None = None
    orifice_center: ClassVar[float] = 0.0  # type: ignore[misc]  # hoppers are centred

    def __post_init__(self) -> None:
        L = check_length("width", self.width)
        W = check_length("orifice", self.orifice)
        if W > L:
            msg = f"orifice must be <= width = {L!r} m, got {self.orifice!r}"
            raise SceneError(msg)
        theta = check_finite("angle", self.angle)
        if not 0.0 < theta <= 90.0:
            msg = f"angle must be in (0, 90] degrees from the horizontal, got {self.angle!r}"
            raise SceneError(msg)
        H = check_length("height", self.height)
        D = None if self.depth is None else check_length("depth", self.depth)
        check_length_ratios({"width": L, "height": H, "depth": D, "orifice": W})
        for name, value in (("width", L), ("orifice", W), ("angle", theta), ("height", H),
                            ("depth", D)):
            object.__setattr__(self, name, value)

    @property
    def kink_height(self) -> float:
        """Height ``z_t`` where the funnel meets the vertical walls (m); inf at 90 deg."""
        if self.angle >= 90.0:
            return math.inf
        return 0.5 * (self.width - self.orifice) * math.tan(math.radians(self.angle))

    def _cot(self) -> float:
        return 0.0 if self.angle >= 90.0 else 1.0 / math.tan(math.radians(self.angle))

    def walls(self, z: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Wall positions ``(-L(z)/2, L(z)/2)`` at heights ``z`` (m)."""
        z = _as_z(z)
        half = 0.5 * np.minimum(self.width, self.orifice + 2.0 * z * self._cot())
        return -half, half

    def wall_normals(self, z: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Outward unit normals.

        ``(+-sin theta, -cos theta)`` on the funnel, ``(+-1, 0)`` above.
        """
        z = _as_z(z)
        theta = math.radians(self.angle)
        funnel = z < self.kink_height
        nx = np.where(funnel, math.sin(theta), 1.0)
        nz = np.where(funnel, -math.cos(theta), 0.0) if self.angle < 90.0 else np.zeros(z.shape)
        right = np.stack([nx, nz], axis=-1)
        left = np.stack([-nx, nz], axis=-1)
        return left, right

    def to_dict(self) -> dict[str, Any]:
        """Flat dict of the geometry's fields (SI units, angle in degrees)."""
        out: dict[str, Any] = {
            "kind": self.kind,
            "width": self.width,
            "orifice": self.orifice,
            "angle": self.angle,
            "height": self.height,
        }
        if self.depth is not None:
            out["depth"] = self.depth
        return out


_GEOMETRIES: dict[str, type[Geometry]] = {"silo": Silo, "hopper": Hopper}
_FIELDS = {
    "silo": {"width", "orifice", "height", "depth", "orifice_center"},
    "hopper": {"width", "orifice", "angle", "height", "depth"},
}
_REQUIRED = {
    "silo": ("width", "orifice", "height"),
    "hopper": ("width", "orifice", "angle", "height"),
}
_UNITS = {"angle": "degrees from the horizontal"}


def geometry_from_dict(data: Mapping[str, Any]) -> Geometry:
    """Build a geometry from :meth:`Geometry.to_dict` output.

    Raises
    ------
    SceneError
        If ``kind`` is unknown (or not a string), a required field is missing
        (naming it) or a key is unknown.
    """
    if not isinstance(data, Mapping):
        msg = f"geometry must be a table (kind = 'silo' or 'hopper', ...), got {show(data)}"
        raise SceneError(msg)
    fields = dict(data)
    kind = fields.pop("kind", None)
    if not isinstance(kind, str) or kind not in _GEOMETRIES:
        msg = f"geometry kind must be one of {sorted(_GEOMETRIES)}, got {show(kind)}"
        raise SceneError(msg)
    unknown = sorted(str(k) for k in fields if k not in _FIELDS[kind])
    if unknown:
        msg = f"unknown {kind} field(s) {unknown}; allowed: {sorted(_FIELDS[kind])}"
        raise SceneError(msg)
    missing = [k for k in _REQUIRED[kind] if k not in fields]
    if missing:
        what = ", ".join(f"{k} ({_UNITS.get(k, 'm')})" for k in missing)
        msg = f"{kind} geometry is missing the required field(s) {what}"
        raise SceneError(msg)
    return _GEOMETRIES[kind](**fields)
