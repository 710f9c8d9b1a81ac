"""The mass-coordinate paths of :func:`granflow_nonlinear.solver.solve_nonlinear`.

Degenerate power closures ``Phi = c s**n`` in a silo (n a ratio of small
integers, a start profile or an orifice of width W > 0) are solved instead in
the mass coordinate, ``X(psi, z)``, where the fronts are fixed
(:mod:`granflow_nonlinear._mass`), while both fronts stay inside the walls;
when a front reaches a wall the grid in x takes over (level-1 cells
``_N0``, or 8 for ``tol >= 5e-3`` as in the kinematic backend).  Cap: ``_MASS_MAX_N``
= 4096 cells across the stream-function range; measured reachable tol for the
Barenblatt benchmark (walls far; the max-norm error over all x): 1e-6 for
n = 0.5 and 1, 1e-5 for n = 2, 3e-4 for n = 3 (the conditioning limit: a
front known to ``e`` relative gives ``v`` to about ``e**(1/n)``).  From an
orifice (top-hat start, fronts at the orifice edges) the mass path's steps
are uniform in ``2 asinh(sqrt(z / z_s))`` (level-1 step
:func:`_r0_orifice`;
:func:`granflow_nonlinear._mass.orifice_steps`): the fronts leave the edges
like ``sqrt(z)``, and steps uniform in ``ln(1 + z/z_s)`` left a z-error of
order 1.5; and for n = 0.5 and 1 the grading exponent is doubled
(:func:`granflow_nonlinear._mass.orifice_grading`), which turns the fronts'
``h**2 log h`` error into a smooth expansion.  Measured on the paper's silo
with s**0.5 at tol 1e-5: levels 1..32 and 7.6x the kinematic PDE path's time
before, 1..16 and 2.8x with the steps alone, 1..8 and 1.6x with both.

In a hopper a degenerate power closure is solved in the mass coordinate too
(:func:`_try_mass_hopper`, setting ``SolverSettings.hopper_mass``): at the orifice psi spans
the whole bottom, so both ends of the psi range start on the walls; the
walls hold them while ``v > 0`` there (the closure is not degenerate at a
wall where the flow touches it, and the velocity is tangent to the wall),
and release them as free fronts (a stagnant zone between front and wall) when the wall
would have to pull them (the implied outer flux ``F(v_wall)`` would be
negative; the release height is located within its step), and take them
back when they reach it again (``_mass_walls_kernels.march_mass_walls``, TR-BDF2
steps, L-stable: the held ends' almost massless cells rang under the
midpoint rule).  Grading: :func:`granflow_nonlinear._mass.grading_exponent`
alone (``SolverSettings.hopper_grading`` False; the doubled grading made the held end
cells narrower than the rounding of X from 1024 cells for s**0.5).  The
estimate uses the observed order of the extrapolations clipped to [1, 3]
and a safety factor 2 (``_mass_plan._wall_bound_factor``).  Measured
(``benchmarks/nonlinear.py --only hopper``) on the paper's hoppers (30, 45,
60 degrees, heights 9.1d and 29.1d) against the mass coordinate at 4096
cells from 8192 (beyond the cap; within 1e-7 of 2048 cells): s**0.5 and
s**1 meet tol 1e-2 .. 1e-5 with estimate / error 1.4 .. 10.8, in 1 ms ..
0.2 s (1.3 s for s**1 at 45 degrees, tol 1e-5); s**2 meets 1e-2 and 1e-3 at
30 and 60 degrees (1024 cells, about 1 s; the front term, the
conditioning, puts the estimate 1.5e3 .. 5e3 above the error at the
abscissae) and 1e-2 at 45 degrees; s**3 only 1e-2 at 45 degrees (within
3e-5 of the grid in x at 16384 cells).  On the 5d narrow hopper (ends held
throughout) s**0.5 .. s**2 meet 1e-2 .. 1e-5 with estimate / error 1.7 ..
2.4 (2 .. 280 ms); s**3 does not.  Where the mass coordinate cannot meet tol (its
cap, or a march that does not converge: s**3, and s**2 from 2048 cells,
where a released end strands its outermost node) the grid in x answers or
raises its :class:`NonlinearToleranceError`, which then also says why the
mass coordinate declined (``granflow_resolution`` records it as
``mass_coordinate_declined`` when the grid in x answers).

The choice of grading and level-1 step are :func:`_mass_grading`,
:func:`_mass_n0` and :func:`_r0_orifice` here; the Newton limits and the cap
(``maxit``, ``max_split``, ``mass_max_n``) are read from the problem's
:class:`~granflow_nonlinear._problem.SolverSettings`.
"""
from __future__ import annotations

import time

import numpy as np

from granflow.numerics.continuum import orifice_profile
from granflow_nonlinear._problem import (
    _LOOSE_TOL,
    _N0,
    _N0_LOOSE,
    _N_BE,
    _R0_MASS,
    _R0_ORIFICE,
    _R0_ORIFICE_LOOSE,
    NonlinearConvergenceError,
    NonlinearSolution,
    NonlinearToleranceError,
    _Problem,
)


def _mass_grading(p: _Problem) -> float | None:
    """Grading exponent of the mass-coordinate path, or None where it does not apply."""
    from granflow_nonlinear._mass import grading_exponent

    if not p.settings.mass_coordinate:
        return None
    d = p.closure.to_dict()
    if d.get("family") != "power":
        return None
    if p.kind == "hopper":
        if not p.settings.hopper_mass:
            return None
        n = float(d["params"]["n"])
        k = grading_exponent(n)
        if k is not None and p.settings.hopper_grading:
            from granflow_nonlinear._mass import orifice_grading

            k = orifice_grading(k, n)
        return k
    if p.kind != "silo":
        return None
    if p.start is None and p.W <= 0.0:
        return None  # a point orifice has no finite start in the mass coordinate
    n = float(d["params"]["n"])
    k = grading_exponent(n)
    if k is not None and p.start is None and p.settings.orifice_grading:
        from granflow_nonlinear._mass import orifice_grading

        k = orifice_grading(k, n)
    return k


def _mass_n0(tol: float) -> int:
    """Level-1 cells (half of the stream-function range) of the mass-coordinate path.

    ``_N0``, or ``_N0_LOOSE`` for ``tol >= _LOOSE_TOL``: the three levels its
    error bound needs at least would otherwise all be far finer than tol asks
    (as in the kinematic backend).
    """
    return _N0_LOOSE if tol >= _LOOSE_TOL else _N0


def _r0_orifice(tol: float, n: float) -> float:
    """Level-1 step (in ``2 asinh(sqrt(z/zs))``) of the mass path from an orifice.

    ``_R0_ORIFICE_LOOSE`` for ``tol >= _LOOSE_TOL``, and for ``tol >= 1e-3``
    where ``n <= 1`` (the fronts' conditioning does not amplify their z-error
    in v); else ``_R0_ORIFICE`` (measurements at the constants).
    """
    if tol >= _LOOSE_TOL or (tol >= 1e-3 and n <= 1.0):
        return _R0_ORIFICE_LOOSE
    return _R0_ORIFICE


def _try_mass(p: _Problem, g, t0: float) -> NonlinearSolution | str | None:
    """The mass-coordinate path for ``Phi = c s**n`` in a silo or a hopper.

    None where it does not apply; in a hopper :func:`_try_mass_hopper` (a
    str: why it declined).  In a silo, used while both fronts stay inside the
    walls at the highest requested height (the march reports a front meeting
    a wall, and the grid in x takes over); see :mod:`granflow_nonlinear._mass`.
    """
    from granflow.numerics.grid import default_params, make_steps
    from granflow_nonlinear._mass import orifice_steps
    from granflow_nonlinear._mass_plan import plan_mass

    k = _mass_grading(p)
    if k is None:
        return None
    if p.kind == "hopper":
        return _try_mass_hopper(p, g, t0, k)
    d = p.closure.to_dict()["params"]
    z0 = p.start[0] if p.start is not None else 0.0
    rows = p.z > z0
    if not rows.any():
        return None
    zpos = p.z[rows] - z0
    zs, kappa = default_params(g)

    def steps(level: int):
        if p.start is None:  # orifice start: steps graded like sqrt(z) near it
            return orifice_steps(zpos, level, _r0_orifice(p.tol, float(d["n"])), zs, _N_BE)
        return make_steps(g, zpos, level, _R0_MASS, zs, kappa, _N_BE)

    max_n = min(p.settings.mass_max_n, 2 * p.max_nx)
    res = plan_mass(L=p.L, W=p.W, xc=p.xc, Q=p.Q, b_star=p.b_star, v_star=p.v_star,
                    c=float(d["scale"]), n=float(d["n"]), k=k, z0=z0,
                    psi0=None if p.start is None else p.start[1], x=p.x, tol=p.tol,
                    steps=steps, n0=_mass_n0(p.tol), max_n=max_n, maxit=p.settings.maxit,
                    max_split=p.settings.max_split,
                    closure=p.closure)
    if res is None:
        return None
    if res.get("converge_fail"):
        st = res["stats"]
        raise NonlinearConvergenceError(
            f"Newton iteration did not converge at z = {st[5] + z0:.6g} m even with the step "
            f"split into {p.settings.max_split} sub-steps of {st[6]:.3g} m (mass coordinate, "
            f"{res['n_cells']} cells); closure {p.closure!r}")
    if res.get("failed"):
        raise NonlinearToleranceError(
            f"tol = {p.tol:g} cannot be met within the mass-coordinate cap of {max_n} cells "
            f"(Phi = s**{d['n']:g}, fronts inside the walls): the estimated relative error of v "
            f"reached {res['reached']:.3g} (levels {res['levels']}); near a front "
            f"v ~ (x_f - x)**(1/n), so an error e in v needs the front to about e**n")
    nz, nx = p.z.size, p.x.size
    psi = np.empty((nz, nx))
    v = np.empty((nz, nx))
    u = np.empty((nz, nx))
    psi[rows], v[rows], u[rows] = res["psi"], res["v"], res["u"]
    if not rows.all():  # z = 0: the orifice profile
        psi[~rows], v[~rows], u[~rows] = orifice_profile(p.x, p.Q, p.W, p.xc)
    xl = np.full(nz, -0.5 * p.L)
    xr = np.full(nz, 0.5 * p.L)
    psi[p.x[None, :] <= xl[:, None]] = -0.5 * p.Q
    psi[p.x[None, :] >= xr[:, None]] = 0.5 * p.Q
    fronts = np.full((nz, 2), np.nan)
    fronts[rows] = res["X"][:, [0, -1]]
    if not rows.all():
        fronts[~rows] = [p.xc - 0.5 * p.W, p.xc + 0.5 * p.W]
    reason = ("silo, degenerate power closure with the fronts inside the walls: "
              "X(psi, z) in the mass coordinate (fronts at fixed psi = +-Q/2), "
              "Newton-implicit midpoint rule with a Rannacher start, Richardson-extrapolated")
    r0 = _R0_MASS if p.start is not None else _r0_orifice(p.tol, float(d["n"]))
    return _solution(p, res, k, r0, psi, v, u, xl, xr, fronts, reason, t0)


def _try_mass_hopper(p: _Problem, g, t0: float, k: float) -> NonlinearSolution | str:
    """The mass coordinate for ``Phi = c s**n`` in a hopper (see :func:`_try_mass`).

    At the orifice the stream function spans the whole bottom (both ends of
    the psi range on the walls).  The walls hold the ends while ``v > 0``
    there; an end leaves its wall (a front, with a stagnant zone between it
    and the wall) when the wall would have to pull it, and returns to it
    when it reaches it again (``_mass_walls_kernels.march_mass_walls``).  Steps
    as from a silo's orifice, with one ending on the kink ``z_t``.  Returns
    a reason (str) instead where the mass coordinate cannot meet tol (its cap,
    or a march that does not converge: measured for s**3, and s**2 from 2048
    cells, where an end leaving its wall strands its outermost node); the
    grid in x then answers or raises.
    """
    from granflow.numerics.grid import default_params
    from granflow_nonlinear._mass import hopper_steps
    from granflow_nonlinear._mass_plan import plan_mass

    d = p.closure.to_dict()["params"]
    n = float(d["n"])
    rows = p.z > 0.0
    nz, nx = p.z.size, p.x.size
    xl = -0.5 * g.width(p.z)
    xr = 0.5 * g.width(p.z)
    psi = np.full((nz, nx), np.nan)
    v = np.full((nz, nx), np.nan)
    u = np.full((nz, nx), np.nan)
    res: dict = {"levels": [], "n_cells": 0, "n_steps": 0, "level": 0, "est": 0.0,
                 "front_term": 0.0, "front_estimate": 0.0, "stats": np.zeros(8),
                 "n_steps_total": 0, "X": np.zeros((0, 2))}
    if rows.any():
        zpos = p.z[rows]
        zs, _ = default_params(g)
        r0 = _r0_orifice(p.tol, n)

        def steps(level: int):
            return hopper_steps(zpos, level, r0, zs, _N_BE, g.zt)

        max_n = min(p.settings.mass_max_n, 2 * p.max_nx)
        res = plan_mass(L=p.L, W=p.W, xc=0.0, Q=p.Q, b_star=p.b_star, v_star=p.v_star,
                        c=float(d["scale"]), n=n, k=k, z0=0.0, psi0=None, x=p.x, tol=p.tol,
                        steps=steps, n0=_mass_n0(p.tol), max_n=max_n, maxit=p.settings.maxit,
                        max_split=p.settings.max_split, closure=p.closure,
                        walls=(p.L, p.W, g.cot), zrows=zpos)
        if res.get("converge_fail") or res.get("failed"):
            # the grid in x answers (or raises its ToleranceError), told why
            if res.get("converge_fail"):
                st = res["stats"]
                why = (f"the mass-coordinate march did not converge at z = {st[5]:.6g} m "
                       f"({res['n_cells']} cells)")
            else:
                why = (f"the mass coordinate reached an estimated error {res['reached']:.3g} "
                       f"within its cap of {max_n} cells (levels {res['levels']}; near a front "
                       f"v ~ (x_f - x)**(1/n), so an error e in v needs the front to about e**n)")
            return why
        psi[rows], v[rows], u[rows] = res["psi"], res["v"], res["u"]
    if not rows.all():  # z = 0: the orifice spans the bottom
        psi[~rows] = p.Q * p.x / p.W
        v[~rows] = p.Q / p.W
        u[~rows] = 0.0
    out = (p.x[None, :] < xl[:, None] * (1 + 1e-12)) | (p.x[None, :] > xr[:, None] * (1 + 1e-12))
    psi[out] = v[out] = u[out] = np.nan
    fronts = np.column_stack((xl, xr))
    if rows.any():
        fronts[rows] = res["X"][:, [0, -1]]
    reason = ("hopper, degenerate power closure: X(psi, z) in the mass coordinate, the walls "
              "holding the ends of the psi range while v > 0 there (fronts free elsewhere), "
              "Newton-implicit midpoint rule with a Rannacher start, Richardson-extrapolated")
    return _solution(p, res, k, _r0_orifice(p.tol, n), psi, v, u, xl, xr, fronts, reason, t0,
                     zt=g.zt)


def _solution(p: _Problem, res: dict, k: float, r0: float, psi, v, u, xl, xr, fronts,
              reason: str, t0: float, zt: float | None = None) -> NonlinearSolution:
    """The solution of a mass-coordinate path with its ``resolution`` record.

    ``res`` the result of :func:`granflow_nonlinear._mass_plan.plan_mass`, ``k``
    the grading exponent, ``r0`` the level-1 step, ``fronts`` (rows, 2) the
    ends of the psi range (m); ``zt`` the hopper's kink (m), which also
    records the ends on their walls and their switches (None: a silo).
    """
    st = res["stats"]
    resd = {"n_cells": int(res["n_cells"]), "n_steps": int(res["n_steps"]),
            "n_rannacher": _N_BE, "coordinate": "mass", "grading_k": k,
            "level": res["level"], "levels": res["levels"], "extrapolated": True,
            "front_term": float(res["front_term"]),
            "front_error_estimate": float(res["front_estimate"]),
            "fronts": fronts.tolist()}
    if zt is not None:
        resd["on_wall"] = (np.abs(fronts) >= np.abs(np.column_stack((xl, xr)))).tolist()
    resd["newton_iterations"] = int(st[0])
    resd["n_steps_total"] = int(res["n_steps_total"])
    resd["refined_steps"] = int(st[1])
    if zt is not None:
        resd["wall_switches"] = int(st[2])
    resd.update({"max_substeps": int(max(st[7], 1)), "closure": p.closure.to_dict(),
                 "r0": r0, "n0": _mass_n0(p.tol), "symmetric": False})
    if zt is not None:
        resd["z_t"] = zt
    if p.start is not None:
        resd["start_z0"] = p.start[0]
    return NonlinearSolution(psi, v, u, xl, xr, p.z, p.x, "pde", reason, float(res["est"]),
                               p.v_star, resd, time.perf_counter() - t0)
