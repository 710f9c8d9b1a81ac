"""The Barenblatt solution of the degenerate nonlinear model (``Phi = s**n``).

Units: lengths in m, ``Q`` in m^2/s, speeds in m/s.

With ``Phi(s) = s**n`` the flux ``b* Phi(v/v*) v_x = kappa (v^m)_x`` with
``m = n + 1`` and ``kappa = b* / (m v*^n)`` (units m (m/s)^-n), so
``v_z = kappa (v^m)_xx``: the porous-medium equation in ``t = kappa z``.
Its point-source solution (no walls) is

    v = t^-a [C - k xi^2]_+^(1/(m-1)),   xi = x t^-a,
    a = 1/(m+1),   k = a (m-1) / (2m),

with C fixed by ``integral v dx = Q``: writing ``g = 1/(m-1)`` and
``R = sqrt(C/k)`` (the front at ``x_f = R t^a``),
``Q = C^g R B(1/2, g+1)`` so ``C = (Q sqrt(k) / B(1/2, g+1))^(1/(g+1/2))``.
The stream function (odd in x, zero on the axis) is
``psi = sign(x) (Q/2) I_y(1/2, g+1)`` with ``y = min(xi^2/R^2, 1)`` and
``I`` the regularised incomplete beta function.  That this v satisfies the
PDE is checked numerically in the tests (finite differences in x and z).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["barenblatt", "barenblatt_front"]


def _consts(Q: float, n: float) -> tuple[float, float, float, float]:
    from scipy.special import beta

    m = n + 1.0
    a = 1.0 / (m + 1.0)
    k = a * (m - 1.0) / (2.0 * m)
    g = 1.0 / (m - 1.0)
    C = (Q * math.sqrt(k) / beta(0.5, g + 1.0)) ** (1.0 / (g + 0.5))
    return a, k, g, C


def _t(z: float, b_star: float, v_star: float, n: float) -> float:
    return b_star / ((n + 1.0) * v_star ** n) * z


def barenblatt(x: np.ndarray, z: float, Q: float, b_star: float, v_star: float, n: float,
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(psi, v)`` of the point-source solution at height ``z`` (m), ``n > 0``.

    Parameters
    ----------
    x : abscissae (m)
    z : height above the point source (m), > 0
    Q : flux (m^2/s); b_star (m); v_star (m/s); n : exponent of ``Phi = s**n``
    """
    from scipy.special import betainc

    x = np.asarray(x, dtype=float)
    a, k, g, C = _consts(Q, n)
    t = _t(z, b_star, v_star, n)
    xi = x * t ** (-a)
    v = t ** (-a) * np.maximum(C - k * xi * xi, 0.0) ** g
    R = math.sqrt(C / k)
    y = np.minimum(xi * xi / (R * R), 1.0)
    psi = np.sign(x) * 0.5 * Q * betainc(0.5, g + 1.0, y)
    return psi, v


def barenblatt_front(z: float, Q: float, b_star: float, v_star: float, n: float) -> float:
    """Front position ``x_f`` (m): ``v = 0`` for ``|x| >= x_f``."""
    a, k, g, C = _consts(Q, n)
    return math.sqrt(C / k) * _t(z, b_star, v_star, n) ** a
