"""Limits of the Kinematic Model's methods in ``b`` and in float range.

* :func:`plug_bound`, :func:`solve_plug`: a hopper with ``b >> L`` is
  plug flow ``v = Q/L(z)`` (the quasi-static limit) within a bound ~ ``1/b``;
  ``method="auto"`` uses it once that bound is below tol/2.
* :func:`pde_allows_b`: the PDE path computes ``u = b psi_xx``, whose
  round-off grows like ``1e-10 b/L`` (measured): it is refused beyond
  ``b = 1e6 L`` (:data:`PDE_B_MAX`), naming the range and the alternative.
* :func:`check_finite`: a result with an overflow inside the walls is a
  :class:`KinematicError`, never a silent inf or NaN.

Units: lengths in m, ``Q`` in m^2/s, velocities in m/s.
"""
from __future__ import annotations

import math

import numpy as np

from granflow_kinematic._control import _SAFE
from granflow_kinematic._problem import KinematicError, KinematicSolution, _Problem

__all__ = ["PDE_B_MAX", "check_finite", "pde_allows_b", "plug_bound", "solve_plug"]

#: Largest b / L the PDE path accepts (its u = b psi_xx keeps about 3 digits there).
PDE_B_MAX = 1e6


def plug_bound(p: _Problem) -> float:
    """Bound on the plug limit's error of v (relative to max v) in a hopper.

    For ``b >> L`` the mapped stream function relaxes at once to its quasi-static
    profile ``Q eta - (Lz Lz' Q / b)(eta^3/6 - eta/24)``: plug flow ``v = Q/Lz``
    is off by at most ``Lz Lz'/(12 b)`` (first order in ``Lz Lz'/b``; the factor
    2 taken here covers the higher orders for a bound up to 0.1).  Above the
    kink the deviation only decays (maximum principle), and the hopper's
    orifice data are already plug flow, so ``L cot(theta)/(3 b)`` bounds every row.
    """
    cot = 1.0 / math.tan(math.radians(p.angle))
    return p.L * cot / (3.0 * p.b)


def pde_allows_b(p: _Problem, why: str) -> None:
    """The PDE's ``u = b psi_xx`` keeps 3 digits only for ``b <= PDE_B_MAX L``."""
    if p.b <= PDE_B_MAX * p.L:
        return
    if p.kind == "hopper":
        b_plug = p.b * plug_bound(p) / (_SAFE * p.tol)  # the plug limit's bound is ~ 1/b
        hint = (f"; the plug-flow limit (method 'auto') meets tol = {p.tol:g} from "
                f"b >= {b_plug:.3g} m")
    else:
        hint = "; use method 'auto' or 'series'"
    raise KinematicError(
        f"b = {p.b!r} m is out of range for the PDE path ({why}): need b <= "
        f"{PDE_B_MAX:g} L = {PDE_B_MAX * p.L:g} m (beyond, u = b psi_xx is round-off){hint}")


def solve_plug(p: _Problem, reason: str) -> KinematicSolution:
    """The hopper's plug-flow limit ``psi = Q x/Lz``, ``v = Q/Lz``, ``u = -Q x Lz'/Lz^2``."""
    from granflow.numerics.kernels import row_widths, wall_values

    cot = 1.0 / math.tan(math.radians(p.angle))
    Lz, dLz = row_widths(p.z, 1, p.L, p.W, cot, 0.5 * (p.L - p.W) / cot)
    x = p.x[None, :]
    psi = p.Q * x / Lz[:, None]
    v = np.broadcast_to(p.Q / Lz[:, None], psi.shape).copy()
    u = -psi * (dLz / Lz)[:, None]
    xl, xr = -0.5 * Lz, 0.5 * Lz
    outside = (x < xl[:, None]) | (x > xr[:, None])
    for a in (psi, v, u):
        a[outside] = np.nan
    wall_values(p.x, xl, xr, psi, p.Q)
    nz = p.z.size
    return KinematicSolution(psi, v, u, xl, xr, p.z, p.x, "plug", reason, plug_bound(p),
                             {"forms": ["plug"] * nz, "n_terms": [0] * nz})


def check_finite(p: _Problem, sol: KinematicSolution) -> None:
    """No overflow inside the walls (NaN only outside them, by design)."""
    inside = None
    for name, a in (("v", sol.v), ("u", sol.u), ("psi", sol.psi)):
        bad = ~np.isfinite(a)
        if not bad.any():
            continue
        if inside is None:
            inside = (p.x[None, :] > sol.x_left[:, None]) & (p.x[None, :] < sol.x_right[:, None])
        if (bad & inside).any():
            raise KinematicError(
                f"the solution for Q = {p.Q!r} m^2/s and b = {p.b!r} m in a container of "
                f"width L = {p.L!r} m is not representable: {name} is not finite inside the "
                "walls; use a b and Q nearer the container's scale")
