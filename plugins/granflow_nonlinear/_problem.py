"""The nonlinear solver's problem: validated input, settings, results and errors.

Shared by the paths of :func:`granflow_nonlinear.solver.solve_nonlinear`
(the grid in x, :mod:`granflow_nonlinear._march` and
:mod:`granflow_nonlinear._levels`; the mass coordinate,
:mod:`granflow_nonlinear._mass_solve`): :func:`_check` validates the
arguments into a :class:`_Problem` (the model-independent part by
:func:`granflow.numerics.continuum.check_channel`, as in the kinematic backend), which carries the
:class:`SolverSettings` the paths read (the Newton iteration's limits, the
acceptance factor, the choice of the mass coordinate); the discretisation's
constants (``_N0``, ``_R0``, ...) are module constants here.  Units: lengths
in m, ``Q`` in m^2/s, velocities in m/s.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import granflow as gx
from granflow.closures import Closure, resolve
from granflow.numerics.checks import finite
from granflow.numerics.continuum import check_channel

__all__ = [
    "DEFAULT_SETTINGS",
    "NonlinearConvergenceError",
    "NonlinearError",
    "NonlinearSolution",
    "NonlinearToleranceError",
    "SolverSettings",
]

_N0 = 16
#: level-1 step in the stretched height sigma (grid in x).  Half the kinematic
#: backend's: for non-constant closures the z-error dominates there (measured on
#: the paper's silo: rise_fall at tol 1e-5 needs 256 cells instead of 1024)
_R0 = 0.25
#: the same for the mass coordinate (its space error dominates)
_R0_MASS = 0.5
#: the mass coordinate's level-1 step from an orifice (steps uniform in 2 asinh(sqrt(z/zs)),
#: see ``_mass.orifice_steps``), and the looser one of :func:`_r0_orifice`.  Measured on
#: the paper's silo: s**0.5 (grading k = 6) at tol 1e-4..1e-6 meets tol with levels
#: 1..4 / 1..8 / 1..8 at 0.5, where 1.0 needs 1..8 / 1..8 / 1..16 (its z-error brings the
#: v estimate near tol/2); at tol 1e-2 and 1e-3 both need 1..4, and 1.0 costs 15 % less.
#: s**2 at tol 1e-3 needs 1..8 at 0.5, 1..16 at 1.0 (the front term, which the
#: conditioning amplifies for n > 1), at tol 1e-2 1..8 at 0.5 and 1..4 at 1.0
_R0_ORIFICE = 0.5
_R0_ORIFICE_LOOSE = 1.0
#: level-1 cells of the mass coordinate (half range) for tol >= _LOOSE_TOL
_N0_LOOSE = 8
_LOOSE_TOL = 5e-3
_N_BE = 4
_MAX_NX = 16384


@dataclass(frozen=True)
class SolverSettings:
    """Tunables of :func:`granflow_nonlinear.solver.solve_nonlinear` (frozen).

    The default instance, :data:`DEFAULT_SETTINGS`, is what the backend
    uses; a modified copy (``dataclasses.replace(DEFAULT_SETTINGS,
    maxit=1)``) is passed as ``solve_nonlinear(..., settings=...)``, e.g. by
    tests and benchmarks.

    Attributes
    ----------
    maxit : int
        Newton updates per step before the step is split.
    max_split : int
        Most sub-steps a step is split into before
        :class:`NonlinearConvergenceError`.
    newton_rel, newton_cap : float
        Newton tolerance on psi: ``min(newton_rel tol / cells, newton_cap)``
        of Q (so about ``newton_rel tol`` in v).
    safe : float
        A level is accepted when its estimate is <= ``safe tol``.
    undershoot : float
        Largest undershoot below 0 of the extrapolated v (relative to max v
        per row, in units of tol) still accepted (and set to 0).
    mass_coordinate : bool
        Solve degenerate power closures in the mass coordinate where it
        applies (False: always the grid in x).
    mass_max_n : int
        Cap on the cells (across the whole stream-function range) of the
        mass-coordinate path.
    orifice_grading : bool
        From an orifice, grade the mass coordinate so that the fronts' speed
        is smooth in sigma (:func:`granflow_nonlinear._mass.orifice_grading`).
    hopper_mass : bool
        Degenerate power closures in a hopper: the mass coordinate with the
        walls holding the fronts (``_mass_walls_kernels.march_mass_walls``).
    hopper_grading : bool
        The grading of ``orifice_grading`` in a hopper too.
    """

    maxit: int = 60
    max_split: int = 64
    newton_rel: float = 1e-2
    newton_cap: float = 1e-6
    safe: float = 0.5
    undershoot: float = 1e-3
    mass_coordinate: bool = True
    mass_max_n: int = 4096
    orifice_grading: bool = True
    hopper_mass: bool = True
    hopper_grading: bool = False


#: The settings :func:`granflow_nonlinear.solver.solve_nonlinear` uses by default.
DEFAULT_SETTINGS = SolverSettings()


class NonlinearError(gx.ParameterError):
    """Invalid input to the nonlinear solver (names the parameter and its range)."""


class NonlinearToleranceError(NonlinearError, gx.ToleranceError):
    """``tol`` cannot be met within ``max_nx``."""


class NonlinearConvergenceError(gx.ConvergenceError):
    """Newton did not converge on a step even after splitting it into sub-steps."""


@dataclass
class NonlinearSolution:
    """Result of :func:`solve_nonlinear` (arrays ``(len(z), len(x))``, NaN outside walls)."""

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
    v_star: float
    resolution: dict = field(default_factory=dict)
    compute_seconds: float = 0.0


@dataclass
class _Problem:
    L: float
    W: float
    xc: float
    angle: float
    Q: float
    b_star: float
    closure: Closure
    z: np.ndarray
    x: np.ndarray
    tol: float
    max_nx: int
    kind: str
    start: tuple[float, Callable[[np.ndarray], np.ndarray]] | None
    settings: SolverSettings = DEFAULT_SETTINGS

    @property
    def v_star(self) -> float:
        return self.Q / self.L


def _finite(name: str, val: Any, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
    return finite(name, val, lo, hi, lo_open, error=NonlinearError)


def _check(L, W, xc, angle, Q, b_star, phi, z, x, tol, max_nx, start,
           settings: SolverSettings = DEFAULT_SETTINGS) -> _Problem:
    if not isinstance(settings, SolverSettings):
        raise NonlinearError(f"settings must be a SolverSettings, got {settings!r}")
    c = check_channel(L, W, xc, angle, Q, z, x, tol, max_nx, error=NonlinearError)
    b_star = _finite("b_star", b_star, 0.0, lo_open=True)
    closure = resolve(phi)
    L, W, xc, angle, Q, z, x, tol, max_nx, kind = (c.L, c.W, c.xc, c.angle, c.Q, c.z, c.x,
                                                   c.tol, c.max_nx, c.kind)
    if start is not None:
        if not isinstance(start, tuple | list) or len(start) != 2:
            raise NonlinearError(f"start must be a pair (z0, psi0), got {start!r}")
        z0 = _finite("start z0", start[0], 0.0, lo_open=True)
        if kind != "silo" or not callable(start[1]):
            raise NonlinearError("start = (z0, psi0) needs a silo and a callable psi0(x)")
        if z[0] <= z0:
            raise NonlinearError(f"with start z0 = {z0!r} every height must be > z0")
        start = (z0, start[1])
    return _Problem(L, W, xc, angle, Q, b_star, closure, z, x, tol, max_nx, kind, start,
                    settings)


def _geometry(p: _Problem, b_eff: float):
    from granflow.numerics.grid import Geometry

    if p.kind == "silo":
        return Geometry(0, p.L, p.W, p.xc, b_eff, p.Q)
    th = math.radians(p.angle)
    cot = math.cos(th) / math.sin(th)
    return Geometry(1, p.L, p.W, 0.0, b_eff, p.Q, cot, 0.5 * (p.L - p.W) / cot)


def _s_top(p: _Problem) -> float:
    """Largest v/v* expected: the orifice speed Q/W (a point orifice: 4 cells)."""
    w = p.W if p.W > 0 else p.L / (4.0 * p.max_nx)
    return 2.0 * p.L / w


_PHI_MAX: dict = {}


def _b_eff(p: _Problem) -> float:
    """Diffusion length scale (m) for the step stretching: b* max Phi on [1, L/W]."""
    top = max(2.0, min(_s_top(p), 1e4))
    d = p.closure.to_dict()
    key = None
    if d.get("family") != "callable":
        import json

        key = (json.dumps(d, sort_keys=True), top)
        got = _PHI_MAX.get(key)
        if got is not None:
            return p.b_star * got
    ph = max(float(np.max(p.closure(np.geomspace(1.0, top, 33)))), 1e-3)
    if key is not None:
        if len(_PHI_MAX) > 64:
            _PHI_MAX.clear()
        _PHI_MAX[key] = ph
    return p.b_star * ph


@dataclass
class _Level:
    psi: np.ndarray
    v: np.ndarray
    u: np.ndarray
    x_left: np.ndarray
    x_right: np.ndarray
    n_cells: int
    n_steps: int
    dip: float  # largest nodal dip of psi, as a relative error of v (continuum.psi_dip)
    stats: np.ndarray


_SPECS: dict = {}


def _kernel_spec(closure: Closure, s_top: float):
    """The closure's compiled form (cached by its JSON description when reproducible)."""
    d = closure.to_dict()
    if d.get("family") == "callable":
        return closure.kernel_spec(s_top)
    import json

    key = (json.dumps(d, sort_keys=True), s_top)
    got = _SPECS.get(key)
    if got is None:
        got = closure.kernel_spec(s_top)
        if len(_SPECS) > 64:
            _SPECS.clear()
        _SPECS[key] = got
    return got
