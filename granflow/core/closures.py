"""Closures ``Phi(s)`` of the nonlinear Kinematic Model, ``b = b* Phi(v / v*)``.

``s = v / v*`` is the downward speed in units of the plug speed ``v* = Q / L``
(dimensionless) and ``Phi`` is a non-negative dimensionless function, so that
``b* Phi(s)`` is the local diffusion length (m).  Forms accepted wherever a
closure is asked for (:func:`resolve`):

* a :class:`Closure` made here: :func:`constant`, :func:`power`,
  :func:`rise_fall`, :func:`table`;
* the name of a parameter-free one: ``"constant"`` (``Phi = 1``),
  ``"linear"`` (``s``), ``"quadratic"`` (``s**2``), ``"rise_fall"`` (its
  defaults);
* a table Dataset as returned by :func:`granflow.metrics.phi_estimate`
  (coordinate ``s``, variable ``phi``);
* a plain vectorised callable ``Phi(s) -> array`` (recorded by name only, not
  reproducible from the archive);
* a dictionary made by :meth:`Closure.to_dict` (or its JSON text).

Every closure is evaluated with calling it (``closure(s)``) and checked: a value
that is NaN, infinite or negative raises :class:`granflow.ParameterError`
naming the ``s`` where it occurred.  Closures are JSON-serialisable through
:meth:`Closure.to_dict` / :func:`granflow.closures.from_dict`, which is how a result's
``granflow_params`` attribute stores them.

SciPy is imported only when a table is interpolated.
"""

from __future__ import annotations

import abc
import json
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from granflow.exceptions import ParameterError

__all__ = [
    "Closure",
    "constant",
    "from_dict",
    "power",
    "resolve",
    "rise_fall",
    "table",
]

# kernel codes understood by the nonlinear backend's compiled Phi evaluator
KERNEL_CONSTANT = 0
KERNEL_POWER = 1
KERNEL_PPOLY = 3
KERNEL_SAMPLED = 4


def _real(name: str, value: Any, *, low: float | None = None, strict: bool = False) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        msg = f"closure parameter {name!r} must be a real number, got {value!r}"
        raise ParameterError(msg) from None
    if not math.isfinite(out):
        msg = f"closure parameter {name!r} must be finite, got {value!r}"
        raise ParameterError(msg)
    if low is not None and (out < low or (strict and out == low)):
        op = ">" if strict else ">="
        msg = f"closure parameter {name!r} must be {op} {low:g}, got {value!r}"
        raise ParameterError(msg)
    return out


def check_values(s: np.ndarray, values: np.ndarray, name: str | Callable[[], str],
                 ) -> np.ndarray:
    """Raise :class:`ParameterError` unless ``values = Phi(s)`` are finite and >= 0.

    ``name`` names the closure in the message (a callable is called only then).
    """
    values = np.asarray(values, dtype=float)
    if np.isfinite(values).all() and not (values < 0).any():
        return values
    bad = ~np.isfinite(values) | (values < 0)
    if np.any(bad):
        if callable(name):
            name = name()
        i = int(np.flatnonzero(bad.ravel())[0])
        sv = float(np.broadcast_to(s, values.shape).ravel()[i])
        msg = (
            f"closure phi = {name} returned {values.ravel()[i]!r} at s = v/v* = {sv:.6g}; "
            "Phi must be finite and non-negative for every s >= 0"
        )
        raise ParameterError(msg)
    return values


#: What :meth:`Closure.kernel_spec` returns: ``(code, params, breaks, coefs, integrals)``.
KernelSpec = tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]

class Closure(abc.ABC):
    """A closure ``Phi(s)`` (dimensionless), ``s = v/v* >= 0``.

    Subclasses implement ``_eval``, :meth:`derivative`, :meth:`to_dict` and
    :meth:`kernel_spec`.
    """

    family: str = "closure"
    #: Relative error of the sampled interpolant used by the solver (NaN: exact form).
    sample_error: float = math.nan

    def __call__(self, s: Any) -> np.ndarray:
        """``Phi(s)`` (checked: finite and non-negative)."""
        s = np.asarray(s, dtype=float)
        return check_values(s, self._eval(np.maximum(s, 0.0)), self.__repr__)

    @abc.abstractmethod
    def _eval(self, s: np.ndarray) -> np.ndarray:
        """``Phi(s)`` for ``s >= 0`` (unchecked)."""

    @abc.abstractmethod
    def derivative(self, s: Any) -> np.ndarray:
        """``dPhi/ds`` (one-sided at 0)."""

    @abc.abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """JSON-able description, inverted by :func:`granflow.closures.from_dict`."""

    def kernel_spec(self, s_top: float, rtol: float = 1e-9) -> KernelSpec:
        """``(code, params, breaks, coefs, integrals)`` for a compiled evaluator.

        Codes: 0 constant (``params[0]``), 1 power (``params[0] s**params[1]``),
        3 piecewise cubic (SciPy PPoly ``breaks``/``coefs``, constant beyond
        the ends; ``integrals[i] = integral_0^breaks[i] Phi``), 4 the same on
        the breaks ``params[0] t**2``, t uniform with ``params[1]`` cells.  This default
        samples the closure on ``[0, s_top]`` (``s_top`` the largest ``s``
        expected; points crowded towards 0) and interpolates it with PCHIP,
        doubling the points (up to 65537) until the interpolant agrees with
        the closure at the midpoints within ``rtol`` relative to its maximum
        (the agreement reached is ``sample_error``).
        """
        from granflow.core.ppoly import ppoly_eval

        s_top = max(float(s_top), 1.0)
        cache = self.__dict__.setdefault("_spec_cache", {})
        if (s_top, rtol) in cache:
            return cache[(s_top, rtol)]
        spec = self._hermite_spec(s_top, rtol) if self._exact_derivative else None
        if spec is None:
            for npts in (1025, 4097, 16385, 65537):
                t = np.linspace(0.0, 1.0, npts)
                s = s_top * t * t
                phi = self(s)
                x, c = _pchip(s, phi)
                sm = 0.5 * (s[1:] + s[:-1])
                err = float(np.max(np.abs(ppoly_eval(x, c, sm)[0] - self(sm))))
                self.sample_error = err / max(float(np.max(phi)), 1e-300)
                if self.sample_error <= rtol:
                    break
            spec = (KERNEL_SAMPLED, np.array([s_top, npts - 1.0, 0.0, 0.0]), x, c,
                    _ppoly_integrals(x, c))
        if len(cache) > 8:
            cache.clear()
        cache[(s_top, rtol)] = spec
        return spec

    #: whether :meth:`derivative` is exact (then :meth:`kernel_spec` samples a
    #: cubic Hermite interpolant with exact slopes: fourth order, so far fewer
    #: points, a table that stays in the processor's cache)
    _exact_derivative: bool = False

    def _hermite_spec(self, s_top: float, rtol: float) -> KernelSpec | None:
        """:meth:`kernel_spec` by cubic Hermite interpolation with exact slopes, or None.

        None when a slope is not finite, an interpolated value is negative, or
        65537 points do not reach ``rtol`` (the caller then uses PCHIP).
        """
        from granflow.core.ppoly import ppoly_eval

        for npts in (1025, 4097, 16385, 65537):
            t = np.linspace(0.0, 1.0, npts)
            s = s_top * t * t
            phi = self(s)
            dphi = np.asarray(self.derivative(s), dtype=float)
            if not np.all(np.isfinite(dphi)):
                return None
            x, c = _hermite(s, phi, dphi)
            # checked at three points per interval (the error of a cubic Hermite
            # peaks near the quarter points)
            frac = np.array([0.25, 0.5, 0.75])[None, :]
            sm = (s[:-1, None] + frac * np.diff(s)[:, None]).ravel()
            got = ppoly_eval(x, c, sm)[0]
            if np.any(got < 0):
                return None
            err = float(np.max(np.abs(got - self(sm)))) / max(float(np.max(phi)), 1e-300)
            if err <= rtol:
                self.sample_error = err
                return (KERNEL_SAMPLED, np.array([s_top, npts - 1.0, 0.0, 0.0]), x, c,
                        _ppoly_integrals(x, c))
        return None

    @property
    def degenerate(self) -> bool:
        """Whether ``Phi(0) = 0`` (finite-speed fronts)."""
        return bool(self._eval(np.zeros(1))[0] == 0.0)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Closure) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_dict(), sort_keys=True))

    def __repr__(self) -> str:
        d = self.to_dict()
        args = ", ".join(f"{k}={v!r}" for k, v in d.get("params", {}).items())
        return f"{self.family}({args})"


_EMPTY1 = np.zeros(1)
_EMPTY2 = np.zeros((4, 1))


def _hermite(s: np.ndarray, f: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite through ``(s, f)`` with slopes ``d``, in SciPy's PPoly layout."""
    h = np.diff(s)
    delta = np.diff(f) / h
    c = np.empty((4, h.size))
    c[0] = (d[:-1] + d[1:] - 2.0 * delta) / (h * h)
    c[1] = (3.0 * delta - 2.0 * d[:-1] - d[1:]) / h
    c[2] = d[:-1]
    c[3] = f[:-1]
    return np.ascontiguousarray(s, dtype=float), c


def _ppoly_integrals(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``integral_0^x[i] Phi`` for a piecewise cubic extended by constants below ``x[0]``."""
    h = np.diff(x)
    piece = ((0.25 * c[0] * h + c[1] / 3.0) * h + 0.5 * c[2]) * h * h + c[3] * h
    return np.concatenate(([c[3, 0] * x[0]], c[3, 0] * x[0] + np.cumsum(piece)))


class _Constant(Closure):
    family = "constant"

    def __init__(self, value: float = 1.0) -> None:
        self.value = _real("value", value, low=0.0, strict=True)

    def _eval(self, s: np.ndarray) -> np.ndarray:
        return np.full(np.shape(s), self.value)

    def derivative(self, s: Any) -> np.ndarray:
        return np.zeros(np.shape(s))

    def to_dict(self) -> dict[str, Any]:
        return {"family": "constant", "params": {"value": self.value}}

    def kernel_spec(self, s_top: float, rtol: float = 1e-9) -> KernelSpec:
        return KERNEL_CONSTANT, np.array([self.value, 0.0, 0.0, 0.0]), _EMPTY1, _EMPTY2, _EMPTY1


class _Power(Closure):
    family = "power"

    def __init__(self, n: float, scale: float = 1.0) -> None:
        self.n = _real("n", n, low=0.0)
        self.scale = _real("scale", scale, low=0.0, strict=True)

    def _eval(self, s: np.ndarray) -> np.ndarray:
        return self.scale * np.power(s, self.n)

    def derivative(self, s: Any) -> np.ndarray:
        s = np.maximum(np.asarray(s, dtype=float), 0.0)
        if self.n == 0:
            return np.zeros(s.shape)
        with np.errstate(divide="ignore"):
            return self.scale * self.n * np.power(s, self.n - 1.0)

    def to_dict(self) -> dict[str, Any]:
        return {"family": "power", "params": {"n": self.n, "scale": self.scale}}

    def kernel_spec(self, s_top: float, rtol: float = 1e-9) -> KernelSpec:
        return KERNEL_POWER, np.array([self.scale, self.n, 0.0, 0.0]), _EMPTY1, _EMPTY2, _EMPTY1


class _RiseFall(Closure):
    r"""``Phi(s) = low + (peak - low) r^k exp(k (1 - r))``, ``r = s / s_peak``."""

    family = "rise_fall"
    _exact_derivative = True

    def __init__(self, low: float = 1.0, peak: float = 3.4, s_peak: float = 2.0,
                 sharpness: float = 2.0) -> None:
        self.low = _real("low", low, low=0.0, strict=True)
        self.peak = _real("peak", peak, low=0.0, strict=True)
        self.s_peak = _real("s_peak", s_peak, low=0.0, strict=True)
        self.sharpness = _real("sharpness", sharpness, low=0.0, strict=True)

    def _eval(self, s: np.ndarray) -> np.ndarray:
        r = s / self.s_peak
        k = self.sharpness
        return self.low + (self.peak - self.low) * np.power(r, k) * np.exp(k * (1.0 - r))

    def derivative(self, s: Any) -> np.ndarray:
        r = np.maximum(np.asarray(s, dtype=float), 0.0) / self.s_peak
        k = self.sharpness
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.power(r, k - 1.0) * np.exp(k * (1.0 - r)) * (1.0 - r) * k / self.s_peak
        # at s = 0: 0 for k > 1, k e^k / s_peak for k = 1, infinite for k < 1
        at0 = 0.0 if k > 1 else (k * math.exp(k) / self.s_peak if k == 1 else np.inf)
        return (self.peak - self.low) * np.where(r > 0, g, at0)

    def to_dict(self) -> dict[str, Any]:
        return {"family": "rise_fall", "params": {"low": self.low, "peak": self.peak,
                                                  "s_peak": self.s_peak,
                                                  "sharpness": self.sharpness}}


class _PPolyClosure(Closure):
    """Shared evaluation of piecewise cubics (scipy PPoly layout), constant beyond the ends."""

    _x: np.ndarray
    _c: np.ndarray

    def _eval(self, s: np.ndarray) -> np.ndarray:
        from granflow.core.ppoly import ppoly_eval

        return ppoly_eval(self._x, self._c, s)[0]

    def derivative(self, s: Any) -> np.ndarray:
        from granflow.core.ppoly import ppoly_eval

        return ppoly_eval(self._x, self._c, np.maximum(np.asarray(s, dtype=float), 0.0))[1]

    def kernel_spec(self, s_top: float, rtol: float = 1e-9) -> KernelSpec:
        return KERNEL_PPOLY, np.zeros(4), self._x, self._c, _ppoly_integrals(self._x, self._c)


def _pchip(s: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.interpolate import PchipInterpolator

    if s.size == 1:
        return np.array([s[0], s[0] + 1.0]), np.array([[0.0], [0.0], [0.0], [phi[0]]])
    p = PchipInterpolator(s, phi, extrapolate=False)
    return np.ascontiguousarray(p.x, dtype=float), np.ascontiguousarray(p.c, dtype=float)


class _Table(_PPolyClosure):
    family = "table"

    def __init__(self, s: Any, phi: Any) -> None:
        s = np.asarray(s, dtype=float).ravel()
        phi = np.asarray(phi, dtype=float).ravel()
        if s.size == 0 or s.size != phi.size:
            msg = (f"closure table needs s and phi of equal, non-zero length, got "
                   f"{s.size} and {phi.size}")
            raise ParameterError(msg)
        if not np.all(np.isfinite(s)) or np.any(s < 0):
            msg = f"closure table s must be finite and >= 0, got {s.tolist()!r}"
            raise ParameterError(msg)
        if s.size > 1 and np.any(np.diff(s) <= 0):
            msg = f"closure table s must be strictly increasing, got {s.tolist()!r}"
            raise ParameterError(msg)
        check_values(s, phi, "table(s, phi)")
        self.s, self.phi = s, phi
        self._x, self._c = _pchip(s, phi)

    def to_dict(self) -> dict[str, Any]:
        return {"family": "table", "s": self.s.tolist(), "phi": self.phi.tolist()}

    def __repr__(self) -> str:
        return f"table(<{self.s.size} points, s in [{self.s[0]:g}, {self.s[-1]:g}]>)"


class _Callable(Closure):
    """A user function; the solver samples it (see :meth:`Closure.kernel_spec`)."""

    family = "callable"

    def __init__(self, func: Callable[[np.ndarray], Any]) -> None:
        self.func = func
        mod = getattr(func, "__module__", "?")
        self.name = f"{mod}.{getattr(func, '__qualname__', type(func).__name__)}"

    def __call__(self, s: Any) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        try:
            out = np.asarray(self.func(np.maximum(s, 0.0)), dtype=float)
        except ParameterError:
            raise
        except Exception as exc:
            msg = f"closure phi = {self.name} failed on an array of s: {exc!r}"
            raise ParameterError(msg) from None
        out = np.broadcast_to(out, s.shape) if out.shape != s.shape else out
        return check_values(s, out, self.name)

    def _eval(self, s: np.ndarray) -> np.ndarray:
        return self(s)

    def derivative(self, s: Any) -> np.ndarray:
        s = np.maximum(np.asarray(s, dtype=float), 0.0)
        h = 1e-6 * np.maximum(s, 1.0)
        return (self(s + h) - self(np.maximum(s - h, 0.0))) / (s + h - np.maximum(s - h, 0.0))

    def to_dict(self) -> dict[str, Any]:
        return {"family": "callable", "callable": self.name, "reproducible": False}

    def __repr__(self) -> str:
        return self.name


def constant(value: float = 1.0) -> Closure:
    """``Phi(s) = value`` (> 0): the linear Kinematic Model with ``b = b* value``."""
    return _Constant(value)


def power(n: float, scale: float = 1.0) -> Closure:
    """``Phi(s) = scale * s**n`` (``n >= 0``, ``scale > 0``).

    Degenerate (``Phi(0) = 0``) for ``n > 0``: the porous-medium equation,
    whose solutions have finite-speed fronts.
    """
    return _Power(n, scale)


def rise_fall(low: float = 1.0, peak: float = 3.4, s_peak: float = 2.0,
              sharpness: float = 2.0) -> Closure:
    r"""A smooth closure shaped like the paper's local-b data.

    .. math:: \Phi(s) = \mathrm{low} + (\mathrm{peak} - \mathrm{low})\,
              r^k e^{k (1 - r)}, \qquad r = s / s_\mathrm{peak}, \; k = \mathrm{sharpness}

    ``Phi(0) = low``, it rises to its maximum ``peak`` at ``s = s_peak`` and
    falls back towards ``low`` in the fastest flow (``s >> s_peak``).  With
    ``b* = d`` and the defaults (low 1, peak 3.4, s_peak 2, sharpness 2) the
    local ``b = b* Phi`` runs from ``d`` in slow flow up to ``3.4 d`` at
    ``v = 2 v*`` and falls again near the orifice, as in the measured local b
    (scattered ``d .. 3d``, peaking near ``3.4 d``).

    Parameters
    ----------
    low : float
        Value at ``s = 0`` and far above the peak (> 0, dimensionless).
    peak : float
        Maximum (> 0, dimensionless).
    s_peak : float
        Position of the maximum in units of ``v*`` (> 0).
    sharpness : float
        Exponent ``k`` (> 0): larger is a narrower peak.
    """
    return _RiseFall(low, peak, s_peak, sharpness)


def table(s: Any, phi: Any = None) -> Closure:
    """A tabulated closure, interpolated monotonically (scipy PCHIP).

    Parameters
    ----------
    s : array-like or Dataset
        Strictly increasing ``v/v*`` (>= 0); or a Dataset with coordinate or
        variable ``s`` and variable ``phi`` (what
        :func:`granflow.metrics.phi_estimate` returns), with ``phi`` omitted.
    phi : array-like
        Values of ``Phi`` (finite, >= 0) at ``s``.

    Beyond the ends the table is extended by its end values (constant).
    """
    if phi is None:
        if _is_table_dataset(s):
            return _Table(np.asarray(s["s"].values), np.asarray(s["phi"].values))
        msg = "table(s, phi) needs phi, or a Dataset with 's' and 'phi' (phi_estimate's table)"
        raise ParameterError(msg)
    return _Table(s, phi)


def _is_table_dataset(obj: Any) -> bool:
    try:
        import xarray as xr
    except ImportError:  # pragma: no cover
        return False
    return isinstance(obj, xr.Dataset) and "phi" in obj.variables and "s" in obj.variables


_NAMED: dict[str, Callable[[], Closure]] = {
    "constant": constant,
    "linear": lambda: power(1.0),
    "quadratic": lambda: power(2.0),
    "rise_fall": rise_fall,
}


def from_dict(data: Mapping[str, Any] | str) -> Closure:
    """Rebuild a closure from :meth:`Closure.to_dict` output (or its JSON text).

    Also accepts a parameter-free closure's name and the dictionary
    ``xarray.Dataset.to_dict()`` makes of a ``phi_estimate`` table.

    Raises
    ------
    ParameterError
        For a bare callable (recorded by name only, ``reproducible = False``)
        or an unknown family.
    """
    if isinstance(data, str):
        if data in _NAMED:
            return _NAMED[data]()
        try:
            data = json.loads(data)
        except json.JSONDecodeError:
            msg = f"unknown closure name {data!r}; allowed: {', '.join(sorted(_NAMED))}"
            raise ParameterError(msg) from None
    if not isinstance(data, Mapping):
        msg = f"a closure dictionary must be a mapping, got {data!r}"
        raise ParameterError(msg)
    if "data_vars" in data and "coords" in data:  # xarray Dataset.to_dict()
        variables = {**data.get("coords", {}), **data.get("data_vars", {})}
        if "s" in variables and "phi" in variables:
            return _Table(variables["s"]["data"], variables["phi"]["data"])
    family = data.get("family")
    if family == "table":
        return _Table(data["s"], data["phi"])
    if family == "callable" or "callable" in data:
        msg = (f"closure {data.get('callable')!r} was a plain callable, recorded by name only "
               "(reproducible = False); pass the function itself")
        raise ParameterError(msg)
    makers = {"constant": _Constant, "power": _Power, "rise_fall": _RiseFall}
    if family not in makers:
        msg = f"unknown closure family {family!r}; allowed: {', '.join(sorted(makers))}, table"
        raise ParameterError(msg)
    params = data.get("params", {})
    try:
        return makers[family](**params)
    except TypeError as exc:
        msg = f"closure family {family!r}: bad parameters {dict(params)!r} ({exc})"
        raise ParameterError(msg) from None


def resolve(phi: Any) -> Closure:
    """Turn any accepted form of a closure into a :class:`Closure`.

    Parameters
    ----------
    phi : Closure, str, Dataset, mapping or callable
        See the module docstring.

    Raises
    ------
    ParameterError
        Naming the value and the accepted forms.
    """
    if isinstance(phi, Closure):
        return phi
    if phi is None:
        return constant()
    if isinstance(phi, str):
        if phi in _NAMED:
            return _NAMED[phi]()
        msg = (f"parameter 'phi' = {phi!r} is not a known closure name; allowed names: "
               f"{', '.join(sorted(_NAMED))} (or a closure, a table Dataset, a callable)")
        raise ParameterError(msg)
    if _is_table_dataset(phi):
        return table(phi)
    if isinstance(phi, Mapping):
        return from_dict(phi)
    if callable(phi):
        return _Callable(phi)
    msg = (f"parameter 'phi' = {phi!r} is not a closure; allowed: a granflow.closures "
           "closure, a name (constant, linear, quadratic, rise_fall), a phi_estimate table "
           "Dataset, a to_dict() mapping or a vectorised callable Phi(s)")
    raise ParameterError(msg)
