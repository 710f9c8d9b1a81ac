"""Solver of the nonlinear Kinematic Model: :func:`solve_nonlinear`.

``u = b dv/dx`` with ``b = b* Phi(v / v*)``, ``v* = Q / L``, so

    psi_z = b* Phi(psi_x / v*) psi_xx,   psi(walls) = -+ Q/2.

Units: lengths in m (L, W, xc, b*, z, x), ``Q`` in m^2/s, velocities in m/s,
psi in m^2/s.  Conventions of PHYSICS.md (x centred on the axis, z up from the
orifice, ``v = psi_x >= 0`` downward, ``u = psi_z``).

Numerics (shared with the kinematic backend through ``granflow.numerics``:
the mapped coordinate ``eta = x / Lz(z)``, the half domain for a symmetric
scene, the graded nested grids with the orifice edges on nodes, the growing
steps landing on the requested heights and the hopper kink, the Rannacher
start, the Thomas solves and the monotone Hermite output):

* second-order finite differences in eta in flux form,
  ``psi_z = d/dx F(psi_x)`` with ``F(v) = b* v* integral_0^(v/v*) Phi``
  taken on the cell slopes (exact in psi, conservative in v; the integral
  is exact for constant and power closures, and from the piecewise cubic for
  tables and sampled closures, see ``Closure.kernel_spec``: ``rise_fall``
  and plain callables are sampled on ``[0, 2 L/W]`` and interpolated by
  PCHIP to a relative accuracy of 1e-9 (recorded as
  ``closure_sample_error``), constant beyond);
* per step the theta-scheme (4 backward-Euler quarter steps first, then the
  implicit midpoint rule) solved by Newton's method on the tridiagonal
  Jacobian (an M-matrix); convergence is checked at every step; a
  step that does not converge is split (up to 64 sub-steps), and then
  :class:`NonlinearConvergenceError` (a :class:`granflow.ConvergenceError`)
  names the height and the step; no result is returned silently;
* exact mass conservation: psi is held at ``+-Q/2`` on the walls, so
  ``integral v dx = Q`` at every height (the output interpolant integrates
  exactly to the nodal difference); ``v >= 0`` by the limited Hermite slopes;
* degenerate ``Phi(0) = 0`` (power law, finite-speed fronts) needs no floor:
  a node whose two cells are both flat has ``Phi = 0`` and its Jacobian row
  is the identity; the front advances when the neighbouring cell steepens.

Accuracy control (Richardson between nested levels, as in the kinematic
backend, but with the observed order): at level ``s`` (``16 s`` cells across
the half channel, ``s`` times the level-1 steps, ``_R0`` = 0.25 in the
stretched height: half the kinematic backend's, since the z-error dominates
for non-constant closures) the difference
``d_s = max_rows max|v_s - v_{s/2}| / max v`` and the observed order
``p = log2(d_{s/2} / d_s)`` (clipped to [0.5, 2]; to [0.2, min(1, 1/n)]
for a degenerate closure, ``Phi(0) = 0`` with ``Phi ~ s**n`` at small s,
whose fronts limit the max-norm convergence to order ``min(1, 1/n)``) give
the estimate ``d_s / (2^p - 1)`` of the level-s error.  For a non-constant
smooth closure that estimate is used only once two successive observed
orders agree within 0.3 (strongly varying closures converge erratically on
coarse levels, where a single observed order underestimated the error up
to 3x), and only once the thinnest diffusive layer, ``sqrt(4 b* min Phi
z1)`` at the lowest height, spans 8 cells (before that the level
differences can fall at order 2 and then jump: b* = 1e-3 d with Phi from
0.1 to 10 was accepted with an estimate 27x below its error).  Where the
observed order is near 2 the extrapolation ``R_s = v_s + (v_s - v_{s/2})/3``
is used with its own estimate, as the kinematic backend does: from level 8,
``|R_s - R_{s/2}| / (2^q - 1)`` with ``q`` the observed order of the
extrapolations (clipped to [2, 3]), valid while the plain levels are second
order (the last observed order >= 1.7, the last two within 2 +- 1/2); at
level 4, where one plain ratio exists, only if it is within 2^(2 +- 0.3),
with the lowest order ``q = 2`` (the extrapolations converge at order 3 on
the paper's silo: the estimate is then 2x to 10x above the true error).  An
undershoot of the extrapolated ``v`` below 0 up to ``1e-3 tol`` (stagnant
corners) is set to 0.  A level is accepted only if its nodal psi dips change
v by at most 0.1 tol (:func:`granflow.numerics.continuum.monotone_enough`,
the one criterion of both continuum backends).  The input is validated by
:func:`granflow.numerics.continuum.check_channel`, as in the kinematic
backend (a sub-round-off orifice is the point orifice).
:class:`NonlinearToleranceError` quotes only an estimate the control
trusted (or says that none was).  It is raised when the
observed convergence predicts that ``max_nx`` cannot reach ``tol`` (even
at the best order the method allows: 3 for the extrapolated smooth case,
``min(1, 1/n)`` for fronts) or when the cap is reached.  Newton stops when
its update is below ``min(newton_rel tol / cells, newton_cap)`` of Q (so at
most about ``1e-2 tol`` in v), or after one update when the
quadratic-convergence constant measured on the previous steps predicts the
next one below that; the predictor extrapolates the last three states
(quadratic in z).

Cost: one level (step plan, march, ``b = b* Phi`` at the nodes and the
monotone Hermite output) is one compiled call
(:func:`granflow_nonlinear._kernels.level_nl`) for distinct heights above
the start; the closure is evaluated inside the kernel from its family code
(constant, power, PCHIP table, or a sampled cubic: ``rise_fall`` as a
cubic Hermite with its exact slopes, 1025 points for 1e-9; a plain callable
as PCHIP, up to 65537 points, so it may be slower).

Degenerate power closures ``Phi = c s**n`` are solved instead in the mass
coordinate, ``X(psi, z)``, where the fronts are fixed: in a silo while both
fronts stay inside the walls, in a hopper with the walls holding the ends of
the psi range (:mod:`granflow_nonlinear._mass_solve`, which describes both
paths, their caps and measurements; ``SolverSettings.hopper_mass`` enables
the hopper's).
Where the mass coordinate cannot meet tol the grid in x answers or raises its
:class:`NonlinearToleranceError`, which then also says why the mass
coordinate declined (``granflow_resolution`` records it as
``mass_coordinate_declined`` when the grid in x answers).  The level control
of the grid in x is :func:`granflow_nonlinear._levels._plan`, one level
:func:`granflow_nonlinear._march._run`.

Tunables (the Newton limits, the acceptance factor, the choice of the mass
coordinate) are the fields of :class:`SolverSettings`, passed as
``settings`` (default :data:`DEFAULT_SETTINGS`); the problem, the result and
the errors are defined in :mod:`granflow_nonlinear._problem`.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from granflow.numerics.continuum import plug_channel
from granflow_nonlinear._levels import _plan
from granflow_nonlinear._mass_solve import _try_mass
from granflow_nonlinear._problem import (
    _MAX_NX,
    _N0,
    _N_BE,
    _R0,
    DEFAULT_SETTINGS,
    NonlinearConvergenceError,
    NonlinearError,
    NonlinearSolution,
    NonlinearToleranceError,
    SolverSettings,
    _b_eff,
    _check,
    _geometry,
    _kernel_spec,
    _s_top,
)

__all__ = [
    "DEFAULT_SETTINGS",
    "NonlinearConvergenceError",
    "NonlinearError",
    "NonlinearSolution",
    "NonlinearToleranceError",
    "SolverSettings",
    "solve_nonlinear",
]


def solve_nonlinear(*, L: float, W: float, xc: float = 0.0, angle: float | None = 0.0,
                    Q: float, b_star: float, phi: Any = "constant", z: np.ndarray,
                    x: np.ndarray, tol: float = 1e-3, max_nx: int = _MAX_NX,
                    start: tuple[float, Callable[[np.ndarray], np.ndarray]] | None = None,
                    settings: SolverSettings = DEFAULT_SETTINGS,
                    ) -> NonlinearSolution:
    """Solve the nonlinear Kinematic Model for a silo or hopper.

    Parameters
    ----------
    L, W, xc, angle, Q, z, x, tol, max_nx
        As for the kinematic backend's solver: silo width (m), orifice width
        (m), orifice centre (m), hopper angle from the horizontal (degrees; 0
        or None a flat silo), flow rate per unit depth (m^2/s), sorted heights
        (m) and abscissae (m), max-norm tolerance on v relative to max v per
        row, cap on cells across the half channel.
    b_star : float
        Diffusion length scale b* (m), > 0.
    phi : closure
        Anything :func:`granflow.closures.resolve` accepts.
    start : (z0, psi0), optional
        Start from the stream function ``psi0(x)`` (m^2/s) at height ``z0``
        (m) instead of the orifice (silo only; every height must exceed z0).
        Used for similarity solutions whose point-source start is singular.
    settings : SolverSettings, optional
        The solver's tunables (Newton limits, acceptance factor, the choice
        of the mass coordinate); default :data:`DEFAULT_SETTINGS`.  Pass a
        modified copy, ``dataclasses.replace(DEFAULT_SETTINGS, maxit=1)``.

    Returns
    -------
    NonlinearSolution

    Raises
    ------
    NonlinearError
        Invalid input (a :class:`granflow.ParameterError`), including a Phi
        that is NaN, infinite or negative at some ``s``.
    NonlinearToleranceError
        tol cannot be met within ``max_nx``.
    NonlinearConvergenceError
        A step did not converge even after splitting it into
        ``settings.max_split`` (64) sub-steps.
    """
    t0 = time.perf_counter()
    p = _check(L, W, xc, angle, Q, b_star, phi, z, x, tol, max_nx, start, settings)
    if p.kind == "channel":
        nz = p.z.size
        psi, v, u, xl, xr = plug_channel(p.x, p.z, p.Q, p.W)
        p.closure(np.array([p.L / p.W]))
        return NonlinearSolution(psi, v, u, xl, xr, p.z, p.x, "series",
                                 "vertical channel: exact plug flow v = Q/W (psi_xx = 0)",
                                 0.0, p.v_star, {"forms": ["plug"] * nz},
                                 time.perf_counter() - t0)
    g = _geometry(p, _b_eff(p))
    got = _try_mass(p, g, t0)
    mass_why = None
    if isinstance(got, str):
        mass_why = got
    elif got is not None:
        return got
    spec = _kernel_spec(p.closure, _s_top(p))
    try:
        r, psi, v, u, est, extrap, order, levels = _plan(p, g, spec)
    except NonlinearToleranceError as exc:
        if mass_why is None:
            raise
        raise NonlinearToleranceError(f"{exc} (before that, {mass_why})") from None
    xl, xr = r.x_left, r.x_right
    psi[p.x[None, :] == xl[:, None]] = -0.5 * p.Q
    psi[p.x[None, :] == xr[:, None]] = 0.5 * p.Q
    what = "hopper" if p.kind == "hopper" else "silo"
    reason = (f"{what}: nonlinear psi_z = b* Phi(psi_x/v*) psi_xx has no closed form; "
              "Newton-implicit midpoint rule with a Rannacher start in mapped coordinates")
    res = {"n_cells": r.n_cells, "n_steps": r.n_steps, "n_rannacher": _N_BE,
           "level": levels[-1], "levels": levels, "extrapolated": extrap,
           "observed_order": order, "symmetric": g.symmetric,
           "newton_iterations": int(r.stats[0]), "refined_steps": int(r.stats[1]),
           "max_substeps": int(max(r.stats[7], 1)),
           "closure": p.closure.to_dict(), "r0": _R0, "n0": _N0}
    if g.kind == 1:
        res["z_t"] = g.zt
    if mass_why is not None:
        res["mass_coordinate_declined"] = mass_why
    if p.start is not None:
        res["start_z0"] = p.start[0]
    sample = getattr(p.closure, "sample_error", None)
    if sample is not None:
        res["closure_sample_error"] = float(sample)
    return NonlinearSolution(psi, v, u, xl, xr, p.z, p.x, "pde", reason, float(est),
                             p.v_star, res, time.perf_counter() - t0)
