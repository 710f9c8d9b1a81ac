"""The Kinematic Model solver's problem: validated input, result and errors.

:func:`_check` validates the arguments of
:func:`granflow_kinematic.solver.solve_kinematic` into a :class:`_Problem`
(units: lengths in m, ``Q`` in m^2/s); :class:`KinematicSolution` is the
result; :class:`KinematicError` and :class:`KinematicToleranceError` are its
errors (a :class:`granflow.ParameterError`, and also a
:class:`granflow.ToleranceError`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

import granflow
from granflow.numerics.checks import finite

__all__ = ["KinematicError", "KinematicSolution", "KinematicToleranceError"]

_METHODS = ("auto", "series", "erf", "pde")
#: Speeds (m/s) the solver represents: Q/L and Q/W must lie within (see :func:`_check`).
_SPEEDS = (1e-100, 1e100)


class KinematicError(granflow.ParameterError):
    """Invalid input to the Kinematic Model solver."""


class KinematicToleranceError(KinematicError, granflow.ToleranceError):
    """The requested tolerance cannot be met within the resolution cap."""


@dataclass
class KinematicSolution:
    """Result of :func:`solve_kinematic`.

    Attributes
    ----------
    psi, v, u : (len(z), len(x)) arrays
        Stream function (m^2/s), downward speed (m/s), horizontal velocity
        (m/s); NaN at abscissae outside the walls at that height.
    x_left, x_right : (len(z),) arrays
        Wall positions (m) per row.
    z, x : the requested heights and abscissae (m).
    method : "series" | "erf" | "pde" | "plug" (a hopper's quasi-static limit at b >> L)
    reason : why this method was chosen.
    error_estimate : estimated (pde) or bounded (series, erf) max over rows of
        ``max|v - v_exact| / max v`` at that row.
    resolution : dict of resolution data (n_terms per row, or n_cells,
        n_steps, n_rannacher, level, ...).
    compute_seconds : wall time of the solve (s).
    """

    psi: np.ndarray
    v: np.ndarray
    u: np.ndarray
    x_left: np.ndarray
    x_right: np.ndarray
    z: np.ndarray
    x: np.ndarray
    method: str
    reason: str
    error_estimate: float
    resolution: dict = field(default_factory=dict)
    compute_seconds: float = 0.0


# ------------------------------------------------------------------ checking
def _finite(name: str, val: Any, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
    return finite(name, val, lo, hi, lo_open, error=KinematicError)


@dataclass
class _Problem:
    L: float
    W: float
    xc: float
    angle: float
    Q: float
    b: float
    z: np.ndarray
    x: np.ndarray
    tol: float
    method: str
    max_nx: int
    kind: str  # "silo" | "hopper" | "channel"


def _check(L, W, xc, angle, Q, b, z, x, tol, method, max_nx) -> _Problem:
    L = _finite("L", L, 0.0, lo_open=True)
    W = _finite("W", W, 0.0, L)
    if W < 1e-14 * L:  # below round-off of the positions: a point orifice
        W = 0.0
    xc = _finite("xc", xc)
    lim = 0.5 * (L - W)
    if abs(xc) > lim * (1 + 1e-12):
        raise KinematicError(
            f"xc = {xc!r} puts the orifice (width W = {W!r}) across a wall: need "
            f"|xc| <= (L - W)/2 = {lim!r}")
    xc = max(-lim, min(lim, xc))
    angle = 0.0 if angle is None else _finite("angle", angle, 0.0, 90.0)
    Q = _finite("Q", Q, 0.0, lo_open=True)
    # the model is linear in Q: the speeds it sets (Q/L in the bulk, up to Q/W at the
    # orifice) must be far inside the float range, or v, u and the error control
    # overflow or underflow into 0 (a silent wrong answer)
    slow, fast = Q / L, Q / (W if W > 0 else L)
    if not (_SPEEDS[0] <= slow and fast <= _SPEEDS[1]):
        raise KinematicError(
            f"flow_rate Q = {Q!r} m^2/s is out of range for this container: the speeds "
            f"Q/L = {slow:.3g} and Q/W = {fast:.3g} m/s must lie within "
            f"[{_SPEEDS[0]:g}, {_SPEEDS[1]:g}] m/s "
            "(the model is linear in Q: solve at a moderate Q and scale the result)")
    b = _finite("b", b, 0.0, lo_open=True)
    tol = _finite("tol", tol, 1e-12)
    if tol >= 1.0:
        raise KinematicError(f"tol = {tol!r} is out of range: need 1e-12 <= tol < 1")
    if not isinstance(method, str) or method not in _METHODS:
        raise KinematicError(f"method = {method!r} is not one of {_METHODS}")
    try:
        max_nx = int(max_nx)
    except (TypeError, ValueError):
        raise KinematicError(f"max_nx must be an integer, got {max_nx!r}") from None
    if max_nx < 64:
        raise KinematicError(f"max_nx = {max_nx} is out of range: need max_nx >= 64")
    z = np.asarray(z, dtype=float)
    x = np.asarray(x, dtype=float)
    for nm, a in (("z", z), ("x", x)):
        if a.ndim != 1 or a.size == 0:
            raise KinematicError(f"{nm} must be a non-empty 1-D array, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise KinematicError(f"{nm} must contain only finite values")
        if a.size > 1 and (a[1:] < a[:-1]).any():
            raise KinematicError(f"{nm} must be sorted in increasing order")
    if z[0] < 0:
        raise KinematicError(f"z must be >= 0 (heights above the orifice), got min {z[0]!r}")
    if angle == 0.0:
        kind = "silo"
    else:
        if xc != 0.0:
            raise KinematicError(
                f"xc = {xc!r}: a hopper (angle = {angle!r}) needs a centred orifice, xc = 0")
        if W == 0.0:
            raise KinematicError(
                f"W = 0 with angle = {angle!r}: a hopper needs an orifice of width W > 0 "
                "(point-orifice wedges are not supported)")
        kind = "channel" if (angle == 90.0 or W == L) else "hopper"
    return _Problem(L, W, xc, angle, Q, b, np.ascontiguousarray(z), np.ascontiguousarray(x),
                    tol, method, max_nx, kind)
