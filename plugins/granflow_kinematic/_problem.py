"""The Kinematic Model solver's problem: validated input, result and errors.

:func:`_check` validates the arguments of
:func:`granflow_kinematic.solver.solve_kinematic` into a :class:`_Problem`
(the model-independent part by :func:`granflow.numerics.continuum.check_channel`,
shared with the nonlinear backend)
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
from granflow.numerics.continuum import SPEED_RANGE, check_channel

__all__ = ["KinematicError", "KinematicSolution", "KinematicToleranceError"]

_METHODS = ("auto", "series", "erf", "pde")
#: Speeds (m/s) the solver represents: Q/L and Q/W must lie within (see :func:`_check`).
_SPEEDS = SPEED_RANGE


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
    """Validate the solver's arguments (the shared part by :func:`check_channel`)."""
    c = check_channel(L, W, xc, angle, Q, z, x, tol, max_nx, error=KinematicError)
    b = _finite("b", b, 0.0, lo_open=True)
    if not isinstance(method, str) or method not in _METHODS:
        raise KinematicError(f"method = {method!r} is not one of {_METHODS}")
    return _Problem(c.L, c.W, c.xc, c.angle, c.Q, b, c.z, c.x, c.tol, method, c.max_nx, c.kind)
