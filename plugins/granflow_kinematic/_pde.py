"""Finite-difference solver for the Kinematic Model ``psi_z = b psi_xx``.

Units: lengths in m, ``Q`` in m^2/s, ``b`` in m, velocities in m/s.

Formulation
-----------
The channel ``|x| <= Lz(z)/2`` (silo: ``Lz = L``; hopper:
``Lz = min(L, W + 2 z cot(theta))``) is mapped onto a fixed interval by
``eta = x / Lz(z)``.  Writing ``psi(x, z) = phi(eta, z)`` and using
``d eta/dz |_x = -eta Lz'/Lz`` gives

    phi_z = psi_z + psi_x * (dx/dz)|_eta = b psi_xx + eta Lz' psi_x
          = (b / Lz^2) phi_etaeta + eta (Lz'/Lz) phi_eta,

with Dirichlet data ``phi = -Q/2, +Q/2`` at ``eta = -1/2, +1/2``.  (The sign:
the walls move outward as z grows, so a fixed-eta point moves outward in x and
sees the profile that sits at larger x, hence ``+eta Lz'/Lz phi_eta``.)  For a
symmetric scene (orifice centred) psi is odd in x and only ``eta in [0, 1/2]``
is solved, with ``phi(0) = 0``.

Discretisation: second-order finite differences on a fixed, piecewise-uniform
grid in eta whose nodes include the orifice edges (silo), Crank-Nicolson in z
with the operator taken at the step midpoint (implicit midpoint rule, second
order also for the z-dependent hopper operator), started by backward-Euler
sub-steps replacing the first step (Rannacher; ``n_be = 4`` quarter steps by
default) so the kink or jump of the orifice data does not ring; the first
step above a hopper's kink ``z_t`` is split likewise, since the wall's corner
there is a new non-smooth datum (without it the corner's high-frequency
error rang on under the large steps above and convergence was first order).
Steps are uniform in the stretched variable

    sigma(z) = ln(1 + z/z_s) + kappa ln(Lz(z)/W),

so they grow geometrically once the solution has smoothed, and shrink while a
hopper funnel widens quickly; every requested height and the kink height
``z_t`` are step end points.  One tridiagonal (Thomas) solve per step, compiled
with numba (``_kernels.march``).

Output: psi at the requested abscissae by a monotone cubic Hermite
interpolant whose nodal slopes are the second-order finite-difference
``v = psi_x`` limited to ``[0, 3 delta]`` (de Boor-Swartz box), so ``v`` (its
derivative) is >= 0, second-order accurate, and integrates to exactly
``psi(right) - psi(left) = Q``.  ``u = b psi_xx`` comes from five-point
second differences at the nodes (walls: ``u = -+ v Lz'/2``, the
wall-tangency condition) and a cubic Hermite interpolant; its accuracy is
not tolerance-controlled (typically 10-100x the error of v).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from granflow.numerics.continuum import initial_psi, mirror_rows, orifice_profile, psi_dip
from granflow.numerics.grid import (  # noqa: F401  (re-exported)
    Geometry,
    default_params,
    make_grid,
    make_steps,
)

__all__ = ["Geometry", "PDEResult", "solve_level", "make_grid", "make_steps", "default_params"]


@dataclass
class PDEResult:
    """Fields at requested heights/abscissae plus resolution data.

    ``min_delta`` is the most negative increment of the nodal psi between
    neighbouring nodes over the rows (m^2/s); ``dip`` the same as a relative
    error of v (:func:`granflow.numerics.continuum.psi_dip`, rows above z = 0).
    """

    psi: np.ndarray
    v: np.ndarray
    u: np.ndarray
    x_left: np.ndarray
    x_right: np.ndarray
    n_cells: int
    n_steps: int
    flux_rel_error: float
    min_delta: float
    dip: float = 0.0
    extra: dict = field(default_factory=dict)


def solve_level(g: Geometry, zreq: np.ndarray, x: np.ndarray, level: int, n0: int = 16,
                r0: float = 0.5, zs: float | None = None, kappa: float | None = None,
                n_be: int = 4) -> PDEResult:
    """One PDE run at a given resolution.

    Parameters
    ----------
    g : Geometry
    zreq : sorted heights (m), >= 0
    x : sorted output abscissae (m)
    level : refinement level (integer); levels s and 2s are nested in x and z
    n0 : cells across the half channel at level 1
    r0 : step in the stretched variable sigma at level 1
    zs, kappa : stretching parameters (defaults from :func:`default_params`)
    """
    from . import _kernels as K

    zs0, k0 = default_params(g)
    zs = zs0 if zs is None else zs
    kappa = k0 if kappa is None else kappa
    zreq = np.asarray(zreq, dtype=float)
    x = np.asarray(x, dtype=float)
    Q, L, W = g.Q, g.L, g.W
    eta, eta_f, phi0, w, start, w2 = _setup(g, int(level), int(n0))
    nz = zreq.size
    kind = 1 if g.kind == 1 else 0
    if K.distinct_positive(zreq):
        # the usual case: distinct positive heights, one compiled call
        psi = np.empty((nz, x.size))
        v = np.empty((nz, x.size))
        u = np.empty((nz, x.size))
        n_steps, flux, mind, Lz, dLz = K.level_run(
            zreq, int(level), float(r0), float(zs), float(kappa), int(n_be), eta, phi0, kind,
            g.b, L, W, g.cot, g.zt, g.symmetric, eta_f, w, start, w2, Q, x, psi, v, u)
    else:
        Lz, dLz = K.row_widths(zreq, g.kind, L, W, g.cot, g.zt)
        psi, v, u, flux, mind, n_steps = _level_general(
            g, zreq, x, level, r0, zs, kappa, n_be, kind, eta, eta_f, phi0, w, start, w2,
            Lz, dLz)
        flux = flux.max()
    pos = zreq > 0
    dip = psi_dip(mind[pos], eta, Lz[pos], v[pos]) if pos.any() else 0.0
    return PDEResult(psi=psi, v=v, u=u, x_left=-0.5 * Lz, x_right=0.5 * Lz,
                     n_cells=eta.size - 1, n_steps=int(n_steps),
                     flux_rel_error=float(flux), min_delta=float(mind.min()), dip=dip,
                     extra={"zs": zs, "kappa": kappa, "r0": r0, "level": level})


def _level_general(g, zreq, x, level, r0, zs, kappa, n_be, kind, eta, eta_f, phi0, w,
                   start, w2, Lz, dLz):
    """:func:`solve_level` with heights at z = 0 or repeated heights."""
    from . import _kernels as K

    Q = g.Q
    nz = zreq.size
    n_steps = 0
    has0 = bool(zreq[0] == 0.0)
    zpos = np.unique(zreq[zreq > 0])
    if zpos.size:
        zsteps, be, out_at = make_steps(g, zpos, level, r0, zs, kappa, n_be, kink_be=n_be)
        n_steps = zsteps.size - 1
        sol = K.march(eta, phi0, zsteps, be, out_at, zpos.size, kind, g.b, g.L, g.W,
                      g.cot, g.zt)
    nrow = np.empty((nz, eta.size))
    pos = np.searchsorted(zpos, zreq)
    for i in range(nz):
        nrow[i] = phi0 if zreq[i] == 0 else sol[pos[i]]
    phi_f = mirror_rows(nrow, g.symmetric)
    nx = x.size
    psi = np.empty((nz, nx))
    v = np.empty((nz, nx))
    u = np.empty((nz, nx))
    flux, mind = K.postprocess(eta_f, np.ascontiguousarray(phi_f), w, start, w2, Lz, dLz,
                               np.full(phi_f.shape, g.b), Q, x, psi, v, u)
    if has0:
        z0 = zreq == 0
        u[z0] = np.where(np.isnan(u[z0]), np.nan, 0.0)
        if g.kind == 0:
            psi[z0], v[z0], u[z0] = orifice_profile(x, Q, g.W, g.xc)
    return psi, v, u, flux, mind, n_steps


_CACHE: dict = {}


def _setup(g: Geometry, level: int, n0: int):
    """Grid, mirrored grid, initial data and derivative weights (cached).

    They depend only on the geometry and the level.
    """
    key = (g, level, n0)
    got = _CACHE.get(key)
    if got is None:
        from . import _kernels as K

        eta = make_grid(g, level, n0)
        phi0 = initial_psi(eta, g)
        eta_f = np.concatenate([-eta[:0:-1], eta]) if g.symmetric else eta
        w, start = K.deriv_weights(eta_f)
        w2 = K.deriv2_weights(eta_f, start)
        for a in (eta, eta_f, phi0, w, start, w2):
            a.flags.writeable = False
        if len(_CACHE) > 256:
            _CACHE.clear()
        got = _CACHE[key] = (eta, eta_f, phi0, w, start, w2)
    return got
