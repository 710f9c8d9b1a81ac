"""An independent reference solver for the Kinematic Model in a hopper (tests only).

Written apart from the backend: it shares no code with ``granflow_kinematic``
or ``granflow.numerics`` (numpy and scipy only) and uses a different
discretisation throughout, so that agreement with the backend is evidence and
not the solver compared with itself:

* the channel ``|x| <= Lz(z)/2``, ``Lz = min(L, W + 2 z cot(theta))``, is mapped
  to ``xi = x / Lz`` (a derivation of the same PDE, checked here in the test of
  the reference itself): ``phi_z = (b/Lz^2) phi_xixi + xi (Lz'/Lz) phi_xi``;
* a *uniform* grid in ``xi`` on the half channel ``[0, 1/2]`` (psi odd in x),
  *fourth-order* finite differences (centred five-point stencils, a
  six-point one-sided stencil next to the wall; weights from the Taylor
  (Vandermonde) system), the method of lines;
* the ODEs integrated by scipy's adaptive ``solve_ivp`` (BDF, variable order
  and step, ``rtol`` 1e-10 on the deviation from the plug, ``atol`` 1e-12 Q)
  with the exact sparse Jacobian, in two pieces
  split at the kink ``z_t`` where ``Lz'`` jumps;
* ``v = phi_xi / Lz`` at the nodes by fourth-order differences, interpolated to
  the output abscissae by a cubic spline (error O(h^4)).

Units: lengths in m, Q in m^2/s, v in m/s.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import sparse
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline


def _weights(offsets: np.ndarray, order: int) -> np.ndarray:
    """Finite-difference weights (unit spacing) for the ``order``-th derivative at 0."""
    n = offsets.size
    A = np.vander(offsets.astype(float), n, increasing=True).T  # A[k, i] = offsets[i]**k
    rhs = np.zeros(n)
    rhs[order] = math.factorial(order)
    return np.linalg.solve(A, rhs)


def _operators(N: int) -> tuple[sparse.csr_matrix, sparse.csr_matrix, np.ndarray, np.ndarray,
                                sparse.csr_matrix]:
    """Interior D2, diag(xi) D1 (columns: unknowns 1..N-1), their wall columns, and D1 on nodes.

    Node j is at ``xi = j h``, ``h = 1/(2N)``; phi_0 = 0 and phi_{-k} = -phi_k (odd);
    node N is the wall.
    """
    h = 0.5 / N
    rows2, cols2, vals2 = [], [], []
    rows1, cols1, vals1 = [], [], []
    wall2 = np.zeros(N - 1)
    wall1 = np.zeros(N - 1)

    def put(rows, cols, vals, wall, r, j, offs, w, scale):
        for o, c in zip(offs, w, strict=True):
            k = j + o
            if k == N:
                wall[r] += c * scale
            elif k == 0:
                continue
            elif k < 0:  # odd extension
                rows.append(r)
                cols.append(-k - 1)
                vals.append(-c * scale)
            else:
                rows.append(r)
                cols.append(k - 1)
                vals.append(c * scale)

    cen = np.arange(-2, 3)
    side = np.arange(-4, 2)  # next to the wall: nodes j-4 .. j+1 = N
    w2c, w1c = _weights(cen, 2), _weights(cen, 1)
    w2s, w1s = _weights(side, 2), _weights(side, 1)
    for r, j in enumerate(range(1, N)):
        offs, w2, w1 = (cen, w2c, w1c) if j + 2 <= N else (side, w2s, w1s)
        put(rows2, cols2, vals2, wall2, r, j, offs, w2, 1.0 / (h * h))
        put(rows1, cols1, vals1, wall1, r, j, offs, w1, j * h / h)  # xi_j * d/dxi
    D2 = sparse.csr_matrix((vals2, (rows2, cols2)), shape=(N - 1, N - 1))
    E = sparse.csr_matrix((vals1, (rows1, cols1)), shape=(N - 1, N - 1))
    # D1 on all nodes 0..N of the full vector (phi_0 .. phi_N)
    rr, cc, vv = [], [], []
    for j in range(N + 1):
        offs = cen if j + 2 <= N else np.arange(-4, 1) + (N - j)
        w = _weights(offs, 1) / h
        for o, c in zip(offs, w, strict=True):
            k = j + o
            sgn = 1.0
            if k < 0:
                k, sgn = -k, -1.0
            rr.append(j)
            cc.append(k)
            vv.append(sgn * c)
    D1 = sparse.csr_matrix((vv, (rr, cc)), shape=(N + 1, N + 1))
    return D2, E, wall2, wall1, D1


def hopper_v(L: float, W: float, angle: float, b: float, Q: float, z: np.ndarray,
             x: np.ndarray, N: int = 1024, rtol: float = 1e-10) -> np.ndarray:
    """v (m/s) of the Kinematic Model in a symmetric hopper at heights z and abscissae x.

    NaN outside the walls; rows at ``z = 0`` are the plug ``Q/W``.
    """
    z = np.asarray(z, dtype=float)
    x = np.asarray(x, dtype=float)
    cot = 1.0 / math.tan(math.radians(angle))
    zt = 0.5 * (L - W) / cot

    def width(zz: float) -> tuple[float, float]:
        if zz < zt:
            return W + 2.0 * zz * cot, 2.0 * cot
        return L, 0.0

    D2, E, _, _, D1 = _operators(N)

    def rates(zz: float) -> tuple[float, float]:
        Lz, dLz = width(zz)
        return b / (Lz * Lz), dLz / Lz

    # unknowns: the deviation y = phi - Q xi from the plug (exact in both stencils:
    # D2 of the linear plug is 0 and xi D1 of it is Q xi), so that the
    # integrator's relative tolerance measures the flow's change, not psi itself
    xi_in = np.arange(1, N) * (0.5 / N)

    def fun(zz, y):
        a, c = rates(zz)
        return a * (D2 @ y) + c * (E @ y + Q * xi_in)

    def jac(zz, y):
        a, c = rates(zz)
        return (a * D2 + c * E).tocsc()

    xi = np.arange(N + 1) * (0.5 / N)
    y = np.zeros(N - 1)  # plug at the orifice
    out = np.full((z.size, x.size), np.nan)
    pos = np.unique(z[z > 0])
    sols: dict[float, np.ndarray] = {}
    z_from, top = 0.0, float(pos.max(initial=0.0))
    for hi in (min(zt, top), top):  # the funnel, then the vertical walls above z_t
        if hi <= z_from:
            continue
        ev = np.union1d(pos[(pos > z_from) & (pos <= hi)], [hi])
        res = solve_ivp(fun, (z_from, hi), y, method="BDF", t_eval=ev, jac=jac, rtol=rtol,
                        atol=1e-12 * Q)
        if not res.success:  # pragma: no cover - a broken reference is a test failure
            raise RuntimeError(res.message)
        for k, zz in enumerate(ev):
            sols[float(zz)] = res.y[:, k]
        y, z_from = res.y[:, -1], hi
    for i, zz in enumerate(z):
        Lz = width(float(zz))[0] if zz > 0 else W
        inside = np.abs(x) <= 0.5 * Lz * (1 + 1e-12)
        if zz == 0:
            out[i, inside] = Q / W
            continue
        phi = Q * xi + np.concatenate([[0.0], sols[float(zz)], [0.0]])
        vn = (D1 @ phi) / Lz
        full_xi = np.concatenate([-xi[:0:-1], xi])
        full_v = np.concatenate([vn[:0:-1], vn])
        out[i, inside] = CubicSpline(full_xi, full_v)(np.clip(x[inside] / Lz, -0.5, 0.5))
    return out
