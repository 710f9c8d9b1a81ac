"""The backend contract: :class:`ModelBackend` and :class:`ParameterSpec`.

A backend declares its capabilities as class attributes and implements
``solve(scene, /, *, <one keyword per parameter>)`` returning a field or
tracks dataset, and ``estimate(scene, /, **params)`` returning an
:class:`Estimate` (cost in seconds, expected error) for the planner.
"""

from __future__ import annotations

import abc
import importlib.util
import json
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from granflow.exceptions import ParameterError

if TYPE_CHECKING:
    import xarray as xr

    from granflow.core.scene import Scene

__all__ = ["Estimate", "ModelBackend", "ParameterSpec"]

#: Words read as True, False and None (the backend's default) by :meth:`ParameterSpec.parse`.
_TRUE = frozenset({"1", "true", "yes", "on", "y", "t"})
_FALSE = frozenset({"0", "false", "no", "off", "n", "f"})
_NONE = frozenset({"none", "null"})



@dataclass(frozen=True, kw_only=True)
class ParameterSpec:
    """One parameter of a backend.

    Parameters
    ----------
    name : str
        Keyword of the backend's ``solve``.
    units : str
        CF units string (``"m"``, ``"1"``, ``""`` for non-physical options).
    default : Any
        Default value; ``None`` means the backend derives one from the scene.
    bounds : (low, high)
        Inclusive bounds for numbers (``None``: unbounded).
    positive : bool
        The value must be strictly greater than zero.
    type : type
        ``float``, ``int``, ``str``, ``bool`` or ``object`` (anything).
    choices : tuple, optional
        Allowed values (for ``str`` options such as ``method``).
    fit : bool
        Whether :func:`granflow.fit_b` may fit this parameter.
    description : str
        Meaning, in one line.
    """

    name: str
    units: str = ""
    default: Any = None
    bounds: tuple[float | None, float | None] = (None, None)
    positive: bool = False
    type: type = float
    choices: tuple[Any, ...] | None = None
    fit: bool = False
    description: str = ""

    def allowed(self) -> str:
        """Human description of the allowed values."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.type is object:
            return "any value"
        parts = [self.type.__name__]
        lo, hi = self.bounds
        if self.positive:
            parts.append("> 0")
        if lo is not None:
            parts.append(f">= {lo!r}")
        if hi is not None:
            parts.append(f"<= {hi!r}")
        unit = f" {self.units}" if self.units and self.units != "1" else ""
        return " ".join(parts) + unit

    def check(self, value: Any, model: str) -> Any:
        """Return ``value`` coerced to the parameter's type or raise :class:`ParameterError`."""
        where = f"parameter {self.name!r} of model {model!r}"
        if value is None and self.default is None:
            return None
        if self.choices is not None:
            if value not in self.choices:
                msg = f"{where} must be {self.allowed()}, got {value!r}"
                raise ParameterError(msg)
            return value
        if self.type is object:
            return value
        if self.type is bool:
            if not isinstance(value, bool):
                msg = f"{where} must be a bool, got {value!r}"
                raise ParameterError(msg)
            return value
        if self.type is str:
            if not isinstance(value, str):
                msg = f"{where} must be a string, got {value!r}"
                raise ParameterError(msg)
            return value
        if isinstance(value, bool) or (
            not isinstance(value, int | float) and not _is_np_number(value)
        ):
            msg = f"{where} must be {self.allowed()}, got {value!r} of type {type(value).__name__}"
            raise ParameterError(msg)
        if self.type is int:
            integral = isinstance(value, int) or _is_np_integer(value) or float(value).is_integer()
            if not integral:
                msg = f"{where} must be an integer, got {value!r}"
                raise ParameterError(msg)
            number: float | int = int(value)
        else:
            number = float(value)
            if not math.isfinite(number):
                msg = f"{where} must be finite ({self.allowed()}), got {value!r}"
                raise ParameterError(msg)
        lo, hi = self.bounds
        if (self.positive and number <= 0) or (lo is not None and number < lo) or (
            hi is not None and number > hi
        ):
            msg = f"{where} must be {self.allowed()}, got {value!r}"
            raise ParameterError(msg)
        return number

    def parse(self, text: str, model: str) -> Any:
        """Parse ``text`` (a command line or text-file value) as this parameter's type.

        ``none``/``null`` give ``None`` (the backend's default) for non-string
        parameters; booleans accept true/false, yes/no, on/off, y/n, t/f, 1/0;
        integers accept ``"3"`` and ``"3.0"``; ``object`` parameters take a JSON
        value when the text parses as one, else the text. Bounds are checked by
        :meth:`check`, not here.

        Raises
        ------
        ParameterError
            If ``text`` is not a value of the parameter's type; the message
            names the parameter, the model and what is allowed.

        Examples
        --------
        >>> ParameterSpec("n", type=int).parse("3.0", "toy")
        3
        >>> ParameterSpec("fast", type=bool).parse("Yes", "toy")
        True
        """
        kind = self.type
        where = f"parameter {self.name!r} of model {model!r}"
        low = text.strip().lower()
        if kind is not str and low in _NONE:
            return None
        if self.choices is not None:
            for choice in self.choices:
                if text == str(choice) or (isinstance(choice, str) and low == choice.lower()):
                    return choice
            msg = f"{where} must be {self.allowed()}, got {text!r}"
            raise ParameterError(msg)
        try:
            if kind is bool:
                if low in _TRUE:
                    return True
                if low in _FALSE:
                    return False
                raise ValueError(text)
            if kind is int:
                number = float(text)
                if not number.is_integer():
                    raise ValueError(text)
                return int(number)
            if kind is float:
                return float(text)
            if kind is str:
                return text
        except (ValueError, OverflowError):
            msg = f"{where} must be {self.allowed()}, got {text!r}"
            raise ParameterError(msg) from None
        try:  # object: a JSON value when it parses, else the string
            return json.loads(text)
        except ValueError:
            return text


def _is_np_number(value: Any) -> bool:
    import numpy as np

    return isinstance(value, np.integer | np.floating)


def _is_np_integer(value: Any) -> bool:
    import numpy as np

    return isinstance(value, np.integer)


@dataclass(frozen=True)
class Estimate:
    """A backend's a-priori prediction for one scene.

    Attributes
    ----------
    seconds : float
        Predicted wall time of ``solve`` (s), after JIT warm-up.
    error : float
        Predicted relative error (the scene's ``tol`` metric); not below the true one.
    method : str
        The method the backend would use.
    reason : str
        Why, in one sentence.
    """

    seconds: float
    error: float
    method: str = "default"
    reason: str = ""
    details: dict[str, Any] = field(default_factory=dict)


class ModelBackend(abc.ABC):
    """Base class of every model backend.

    Subclasses set the class attributes and implement :meth:`solve`, listing
    every parameter as an explicit keyword-only argument (no ``**kwargs``).
    """

    #: Registry key: a lowercase slug equal to the entry-point name.
    name: ClassVar[str]
    #: One-line description shown by ``granflow models``.
    description: ClassVar[str] = ""
    #: Observables the backend can produce (subset of ``granflow.OBSERVABLES``).
    observables: ClassVar[frozenset[str]] = frozenset()
    #: Geometry kinds it supports (``"silo"``, ``"hopper"``).
    geometries: ClassVar[frozenset[str]] = frozenset({"silo", "hopper"})
    #: Its parameters.
    parameters: ClassVar[tuple[ParameterSpec, ...]] = ()
    #: Modules that must be importable for the backend to run.
    requires: ClassVar[tuple[str, ...]] = ()
    #: What to install when ``requires`` is missing.
    install_hint: ClassVar[str] = ""
    #: Does the backend consume randomness (``seed`` parameter)?
    stochastic: ClassVar[bool] = False
    #: Parameters that run a program or reach a host (``dem``'s ``executable``,
    #: ``mpi_ranks``): never taken from a sweep or scene file, only from the
    #: Python API or the command line (``granflow sweep --allow-executable``).
    trusted_parameters: ClassVar[frozenset[str]] = frozenset()

    def __repr__(self) -> str:
        params = ", ".join(
            f"{p.name}" + (f" [{p.units}]" if p.units and p.units != "1" else "")
            for p in self.parameters)
        return (f"<granflow backend {getattr(self, 'name', '?')!r} ({type(self).__module__}."
                f"{type(self).__qualname__}): observables {sorted(self.observables)}, "
                f"geometries {sorted(self.geometries)}, parameters ({params or 'none'})>")

    @abc.abstractmethod
    def solve(self, scene: Scene, /) -> xr.Dataset:
        """Compute the scene's observables; return a field or tracks dataset.

        The dataset carries ``granflow_method`` and ``granflow_error_estimate``
        attributes; :func:`granflow.solve` adds the rest of the provenance.
        """

    def estimate(self, scene: Scene, /, **params: Any) -> Estimate:
        """Predicted cost and error for ``scene`` (override for the planner)."""
        return Estimate(seconds=math.inf, error=math.inf, reason="no estimate implemented")

    @classmethod
    def unavailable_reason(cls) -> str | None:
        """``None`` when the backend can run here, otherwise why not and what to install."""
        missing = [m for m in cls.requires if importlib.util.find_spec(m) is None]
        if not missing:
            return None
        hint = f"; install it with: {cls.install_hint}" if cls.install_hint else ""
        return f"model {cls.name!r} needs {', '.join(missing)}, which is not installed{hint}"

    @classmethod
    def parameter(cls, name: str) -> ParameterSpec:
        """The :class:`ParameterSpec` called ``name``."""
        for spec in cls.parameters:
            if spec.name == name:
                return spec
        msg = (
            f"model {cls.name!r} has no parameter {name!r}; its parameters: "
            f"{', '.join(p.name for p in cls.parameters) or '(none)'}"
        )
        raise ParameterError(msg)

    @classmethod
    def fit_parameters(cls) -> tuple[str, ...]:
        """Names of the parameters :func:`granflow.fit_b` may fit."""
        return tuple(p.name for p in cls.parameters if p.fit)

    @classmethod
    def check_params(cls, params: dict[str, Any]) -> dict[str, Any]:
        """Validate ``params`` against ``parameters``; return them with defaults filled."""
        known = {p.name: p for p in cls.parameters}
        unknown = [k for k in params if k not in known]
        if unknown:
            listing = "; ".join(
                f"{p.name} ({p.allowed()}, default {p.default!r})" for p in cls.parameters
            )
            msg = (
                f"unknown parameter(s) {', '.join(map(repr, unknown))} for model {cls.name!r}; "
                f"its parameters: {listing or '(none)'}"
            )
            raise ParameterError(msg)
        out: dict[str, Any] = {}
        for name, spec in known.items():
            value = params.get(name, spec.default)
            out[name] = spec.check(value, cls.name)
        return out
