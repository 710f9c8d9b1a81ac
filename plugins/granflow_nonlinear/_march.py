"""One level of the grid-in-x path of :func:`granflow_nonlinear.solver.solve_nonlinear`.

:func:`_run` marches level ``s`` (``_N0 s`` cells across the half channel,
``s`` times the level-1 steps) in the mapped coordinate ``eta = x / Lz(z)``
and returns the fields at the requested heights and abscissae as a
:class:`granflow_nonlinear._problem._Level`; the Newton limits are read from
the problem's :class:`~granflow_nonlinear._problem.SolverSettings`.
"""
from __future__ import annotations

import numpy as np

import granflow as gx
from granflow.numerics.continuum import initial_psi, mirror_rows, orifice_profile, psi_dip
from granflow_nonlinear._problem import (
    _N0,
    _N_BE,
    _R0,
    NonlinearConvergenceError,
    _Level,
    _Problem,
)


def _run(p: _Problem, g, spec, level: int) -> _Level:
    from granflow.numerics import kernels as KS
    from granflow.numerics.grid import default_params, make_steps

    from . import _kernels as K

    code, prm, xb, cb, gb = spec
    eta, eta_f, w, st, w2, idx = _setup(g, level)
    Q, L, W = p.Q, p.L, p.W
    if p.start is not None:
        z0 = p.start[0]
        phi0 = np.clip(np.asarray(p.start[1](eta * L), dtype=float), -0.5 * Q, 0.5 * Q)
        phi0[0] = 0.0 if g.symmetric else -0.5 * Q
        phi0[-1] = 0.5 * Q
    else:
        z0 = 0.0
        phi0 = initial_psi(eta, g)
    zreq = p.z
    nz = zreq.size
    zpos = zreq[zreq > z0] - z0
    zs, kappa = default_params(g)
    cfg = p.settings
    eps = max(1e-14, min(cfg.newton_cap, cfg.newton_rel * p.tol / (_N0 * level)))
    if zpos.size == nz and K.distinct_positive(zpos):
        # the usual case (distinct heights above the start): one compiled call
        x = p.x
        psi = np.empty((nz, x.size))
        v = np.empty((nz, x.size))
        u = np.empty((nz, x.size))
        n_steps, status, stats, dip = K.level_nl(
            zpos, zreq, level, _R0, zs, kappa, _N_BE, eta, phi0, 1 if g.kind == 1 else 0,
            p.b_star, p.v_star, L, W, g.cot, g.zt, code, prm, xb, cb, gb, eps * Q, cfg.maxit,
            cfg.max_split, g.symmetric, eta_f, w, st, w2, Q, x, psi, v, u)
        _raise_status(p, status, stats, z0, level, eta.size - 1)
        Lz = g.width(zreq)
        return _Level(psi, v, u, -0.5 * Lz, 0.5 * Lz, int(eta.size - 1), int(n_steps),
                      float(dip), stats)
    n_steps = 0
    stats = np.zeros(8)
    nrow = np.empty((nz, eta.size))
    if zpos.size:
        zsteps, be, out_at = make_steps(g, zpos, level, _R0, zs, kappa, _N_BE, kink_be=_N_BE)
        n_steps = zsteps.size - 1
        sol, status, stats = K.march_nl(eta, phi0, zsteps, be, out_at, zpos.size,
                                        1 if g.kind == 1 else 0, p.b_star, p.v_star, L, W,
                                        g.cot, g.zt, code, prm, xb, cb, gb, eps * Q,
                                        cfg.maxit, cfg.max_split)
        _raise_status(p, status, stats, z0, level, eta.size - 1)
        pos = np.searchsorted(zpos, zreq - z0)
        for i in range(nz):
            nrow[i] = phi0 if zreq[i] <= z0 else sol[pos[i]]
    else:
        nrow[:] = phi0
    phi_f = mirror_rows(nrow, g.symmetric)
    Lz = g.width(zreq)
    dLz = g.dwidth(zreq)
    vn = np.maximum(np.einsum("jk,rjk->rj", w, phi_f[:, idx]), 0.0) / Lz[:, None]
    bn = p.b_star * p.closure(vn / p.v_star)
    x = p.x
    psi = np.empty((nz, x.size))
    v = np.empty((nz, x.size))
    u = np.empty((nz, x.size))
    _, mind = KS.postprocess(eta_f, phi_f, w, st, w2, Lz, dLz, np.ascontiguousarray(bn), Q,
                             x, psi, v, u)
    if p.start is None and np.any(zreq == 0.0):
        z0m = zreq == 0.0
        u[z0m] = np.where(np.isnan(u[z0m]), np.nan, 0.0)
        if g.kind == 0:
            psi[z0m], v[z0m], _ = orifice_profile(x, Q, W, p.xc)
    # nodal dips of psi (where Phi vanishes the midpoint rule is not
    # positivity-preserving) as an error of v (the compiled path computes the same)
    up = zreq > z0
    dip = psi_dip(mind[up], eta, Lz[up], v[up]) if up.any() else 0.0
    return _Level(psi, v, u, -0.5 * Lz, 0.5 * Lz, int(eta.size - 1), int(n_steps), dip, stats)


def _raise_status(p: _Problem, status: int, stats: np.ndarray, z0: float, level: int,
                  cells: int) -> None:
    """The march's status as an exception (0: nothing)."""
    if status == 2:
        raise gx.ParameterError(
            f"closure phi = {p.closure!r} returned {stats[3]!r} at s = v/v* = "
            f"{stats[2]:.6g}; Phi must be finite and non-negative")
    if status != 0:
        raise NonlinearConvergenceError(
            f"Newton iteration did not converge at z = {stats[5] + z0:.6g} m even "
            f"with the step split into {p.settings.max_split} sub-steps of {stats[6]:.3g} m "
            f"(level {level}, {cells} cells); closure {p.closure!r}")


_CACHE: dict = {}


def _setup(g, level: int):
    """Grid, mirrored grid and derivative weights (cached per geometry and level)."""
    key = (g, level)
    got = _CACHE.get(key)
    if got is None:
        from granflow.numerics import kernels as KS
        from granflow.numerics.grid import make_grid

        eta = make_grid(g, level, _N0)
        eta_f = np.concatenate([-eta[:0:-1], eta]) if g.symmetric else eta
        w, st = KS.deriv_weights(eta_f)
        w2 = KS.deriv2_weights(eta_f, st)
        idx = st[:, None] + np.arange(5)[None, :]
        got = (eta, eta_f, w, st, w2, idx)
        for a in got:
            a.flags.writeable = False
        if len(_CACHE) > 256:
            _CACHE.clear()
        _CACHE[key] = got
    return got
