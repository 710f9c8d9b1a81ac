"""The study's verdicts: every finding of the report is computed here from numbers.

A sentence of ``report.md`` that states a result (rises, falls, agrees,
differs, within errors, PASS, FAIL) is built from one of these functions, so
it follows the run's values and states its criterion:

:class:`Check`
    A pipeline check: a measured value against an imposed one, with its
    criterion (within ``k`` standard errors, optionally widened by a stated
    systematic band with its reason) and ``PASS`` / ``FAIL``
    (:func:`check_value`).
:class:`Trend`
    A weighted straight-line fit of ``y(x)`` and its word: ``"rises"``,
    ``"falls"`` or ``"shows no significant trend"`` (slope beyond ``k``
    standard errors, :func:`trend`); :func:`shape` also finds a rise then a
    fall (an interior maximum significantly above both ends).
:class:`Comparison`
    Two values with errors: ``"larger than"``, ``"smaller than"`` or
    ``"agrees within errors with"`` (difference beyond ``k`` combined standard
    errors, :func:`compare`).

:func:`fmt_pm` prints ``value +- error`` with the error to two significant
digits and the value to the same decimal place (never ``1.41 +- 0.00``);
:func:`fmt_sig` prints a number to two (or more) significant digits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Check",
    "Comparison",
    "Trend",
    "check_value",
    "compare",
    "count_failed",
    "fmt_pm",
    "fmt_sig",
    "shape",
    "trend",
]


# ------------------------------------------------------------------ formats
def _decimals(err: float, digits: int = 2) -> int:
    """Decimal places that show ``err`` to ``digits`` significant digits."""
    return max(digits - 1 - math.floor(math.log10(abs(err))), 0)


def fmt_sig(value: float, digits: int = 2) -> str:
    """``value`` to ``digits`` significant digits (``'n/a'`` when not finite).

    Integers parts are never cut: 554.3 with 2 digits is ``'554'``.
    """
    if value is None or not math.isfinite(value):
        return "n/a"
    if value == 0:
        return "0"
    dec = _decimals(value, digits)
    return f"{value:.{dec}f}"


def fmt_pm(value: float, err: float | None, unit: str = "") -> str:
    """``'value +- error'`` with the error to 2 significant digits, the value to the same place.

    ``fmt_pm(1.4123, 0.0012)`` is ``'1.4123 +- 0.0012'``, ``fmt_pm(554.3, 4.2)``
    ``'554.3 +- 4.2'``; without a finite positive error the value is printed to
    three significant digits and ``'(no error estimate)'`` is said. ``unit``
    is appended to both numbers (``'d'``).
    """
    if value is None or not math.isfinite(value):
        return "n/a"
    if err is None or not math.isfinite(err) or err <= 0:
        return f"{fmt_sig(value, 3)}{unit} (no error estimate)"
    dec = _decimals(err)
    return f"{value:.{dec}f}{unit} +- {err:.{dec}f}{unit}"


# ------------------------------------------------------------------- checks
@dataclass(frozen=True)
class Check:
    """A measured value against an imposed (or implied) one, with criterion and verdict.

    Attributes
    ----------
    name : str
        What is checked (``"silo b from <x^2>_v"``).
    value, error : float
        The measured value and its standard error.
    target : float
        The value it should recover.
    k : float
        Allowed distance in standard errors.
    band : float
        Allowed systematic deviation (same units as ``value``), added to
        ``k * error``; 0 when none.
    reason : str
        Why the band is there (empty when ``band == 0``).
    unit : str
        Printed after the numbers.
    """

    name: str
    value: float
    error: float
    target: float
    k: float = 3.0
    band: float = 0.0
    reason: str = ""
    unit: str = ""

    @property
    def allowed(self) -> float:
        """The largest ``|value - target|`` that passes."""
        err = self.error if math.isfinite(self.error) and self.error > 0 else 0.0
        return self.k * err + abs(self.band)

    @property
    def deviation(self) -> float:
        """``|value - target|``."""
        return abs(self.value - self.target)

    @property
    def passed(self) -> bool:
        """Whether the value is within the allowed distance (False when not finite)."""
        if not (math.isfinite(self.value) and math.isfinite(self.target)):
            return False
        return self.deviation <= self.allowed

    @property
    def verdict(self) -> str:
        """``'PASS'`` or ``'FAIL'``."""
        return "PASS" if self.passed else "FAIL"

    @property
    def criterion(self) -> str:
        """The criterion in words, with the numbers it uses."""
        text = (f"|measured - {fmt_sig(self.target, 3)}{self.unit}| <= {self.k:g} standard "
                "errors")
        if self.band:
            text += f" + {fmt_sig(abs(self.band), 2)}{self.unit} ({self.reason})"
        return text

    def sentence(self) -> str:
        """One sentence: the value, the target, the distance and the verdict."""
        return (f"{self.name}: {fmt_pm(self.value, self.error, self.unit)} against "
                f"{fmt_sig(self.target, 3)}{self.unit}, off by {fmt_sig(self.deviation, 2)}"
                f"{self.unit} where {fmt_sig(self.allowed, 2)}{self.unit} is allowed "
                f"({self.criterion}): {self.verdict}")


def check_value(name: str, value: float, error: float, target: float, *, k: float = 3.0,
                band: float = 0.0, reason: str = "", unit: str = "") -> Check:
    """A :class:`Check` of ``value +- error`` against ``target`` (``k`` errors, plus ``band``).

    Raises
    ------
    ValueError
        If a band is given without its reason, or ``k`` is not positive.
    """
    if band and not reason:
        msg = f"check {name!r}: a systematic band ({band!r}) needs its reason"
        raise ValueError(msg)
    if not k > 0:
        msg = f"check {name!r}: k must be a positive number of standard errors, got {k!r}"
        raise ValueError(msg)
    return Check(name, float(value), float(error), float(target), float(k), float(band),
                 reason, unit)


def count_failed(checks: Sequence[Check]) -> int:
    """How many of ``checks`` failed."""
    return sum(not c.passed for c in checks)


# ------------------------------------------------------------------- trends
@dataclass(frozen=True)
class Trend:
    """A weighted straight line through ``y(x)`` and the word it earns.

    Attributes
    ----------
    slope, slope_err : float
        Least-squares slope (units of ``y`` per unit of ``x``) and its
        standard error (from the given errors, scaled up by the reduced
        chi-square when that exceeds 1, so scatter beyond the errors widens it).
    k : float
        Standard errors the slope must exceed to count.
    n : int
        Points used.
    """

    slope: float
    slope_err: float
    k: float
    n: int

    @property
    def word(self) -> str:
        """``'rises'``, ``'falls'``, ``'shows no significant trend'`` or ``'not resolved'``."""
        if self.n < 2 or not (math.isfinite(self.slope) and math.isfinite(self.slope_err)):
            return "not resolved"
        if self.slope > self.k * self.slope_err:
            return "rises"
        if self.slope < -self.k * self.slope_err:
            return "falls"
        return "shows no significant trend"

    @property
    def criterion(self) -> str:
        """The test in words."""
        return (f"weighted linear slope {fmt_pm(self.slope, self.slope_err)} over {self.n} "
                f"points; rises/falls when |slope| > {self.k:g} standard errors")


def _line(x: np.ndarray, y: np.ndarray, e: np.ndarray | None) -> tuple[float, float]:
    n = x.size
    w = np.ones(n) if e is None else 1.0 / e**2
    xm = np.sum(w * x) / np.sum(w)
    sxx = np.sum(w * (x - xm) ** 2)
    if not sxx > 0:
        return math.nan, math.nan
    slope = float(np.sum(w * (x - xm) * y) / sxx)
    icpt = float(np.sum(w * y) / np.sum(w) - slope * xm)
    chi2 = float(np.sum(w * (y - icpt - slope * x) ** 2))
    dof = n - 2
    if e is None:
        if dof < 1:
            return slope, math.nan
        return slope, math.sqrt(chi2 / dof / sxx)
    scale = max(chi2 / dof, 1.0) if dof >= 1 else 1.0
    return slope, math.sqrt(scale / sxx)


def trend(x: Sequence[float], y: Sequence[float], err: Sequence[float] | None = None, *,
          k: float = 2.0) -> Trend:
    """Fit a straight line to ``y(x)`` (weights ``1/err^2``) and test its slope.

    Points with a non-finite value or a non-positive error are left out.
    Without errors the slope's error comes from the scatter about the line
    (at least 3 points needed).
    """
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    ok = np.isfinite(xa) & np.isfinite(ya)
    ea = None
    if err is not None:
        ea = np.asarray(err, dtype=float)
        ok &= np.isfinite(ea) & (ea > 0)
        ea = ea[ok]
    xa, ya = xa[ok], ya[ok]
    if xa.size < 2:
        return Trend(math.nan, math.nan, k, int(xa.size))
    slope, se = _line(xa, ya, ea)
    return Trend(slope, se, k, int(xa.size))


def shape(x: Sequence[float], y: Sequence[float], err: Sequence[float], *,
          k: float = 2.0) -> tuple[str, str]:
    """The shape of ``y(x)``: a rise then a fall, a fall then a rise, or the linear trend.

    An interior maximum counts as *rises then falls* when it exceeds the
    first and the last point each by more than ``k`` combined standard
    errors (likewise a minimum); otherwise the word of :func:`trend`.

    Returns
    -------
    (word, criterion)
    """
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    ea = np.asarray(err, dtype=float)
    ok = np.isfinite(xa) & np.isfinite(ya) & np.isfinite(ea) & (ea > 0)
    xa, ya, ea = xa[ok], ya[ok], ea[ok]
    if xa.size >= 3:
        order = np.argsort(xa)
        xa, ya, ea = xa[order], ya[order], ea[order]
        for sign, word in ((1.0, "rises then falls"), (-1.0, "falls then rises")):
            i = int(np.argmax(sign * ya))
            if 0 < i < xa.size - 1:
                up = sign * (ya[i] - ya[0]) / math.hypot(ea[i], ea[0])
                down = sign * (ya[i] - ya[-1]) / math.hypot(ea[i], ea[-1])
                if up > k and down > k:
                    kind = "maximum" if sign > 0 else "minimum"
                    return word, (f"interior {kind} {fmt_pm(ya[i], ea[i])} at {fmt_sig(xa[i])} "
                                  f"differs from the first point by {fmt_sig(up)} and from the "
                                  f"last by {fmt_sig(down)} combined standard errors "
                                  f"(> {k:g} each)")
    t = trend(xa, ya, ea, k=k)
    return t.word, t.criterion


# -------------------------------------------------------------- comparisons
@dataclass(frozen=True)
class Comparison:
    """``a +- a_err`` against ``b +- b_err``: their difference in combined standard errors."""

    a: float
    a_err: float
    b: float
    b_err: float
    k: float = 2.0

    @property
    def sigma(self) -> float:
        """``(a - b) / sqrt(a_err^2 + b_err^2)`` (``nan`` without errors)."""
        s = math.hypot(self.a_err if math.isfinite(self.a_err) else math.nan,
                       self.b_err if math.isfinite(self.b_err) else math.nan)
        return (self.a - self.b) / s if s > 0 else math.nan

    @property
    def word(self) -> str:
        """``'larger than'``, ``'smaller than'``, ``'agrees within errors with'`` or unresolved."""
        z = self.sigma
        if not math.isfinite(z):
            return "not resolved"
        if z > self.k:
            return "larger than"
        if z < -self.k:
            return "smaller than"
        return "agrees within errors with"

    @property
    def phrase(self) -> str:
        """:attr:`word` as the verb of ``"a <phrase> b"``: ``'is larger than'``, ..."""
        return {"larger than": "is larger than", "smaller than": "is smaller than",
                "agrees within errors with": "agrees within errors with"}.get(
                    self.word, "is not resolved against")

    @property
    def criterion(self) -> str:
        """The test in words."""
        return (f"difference {fmt_sig(self.sigma)} combined standard errors; differs when "
                f"beyond {self.k:g}")


def compare(a: float, a_err: float, b: float, b_err: float, *, k: float = 2.0) -> Comparison:
    """A :class:`Comparison` of two values with their standard errors."""
    return Comparison(float(a), float(a_err), float(b), float(b_err), float(k))
