"""Piecewise cubics in SciPy's ``PPoly`` layout, evaluated with NumPy.

``c[k, i]`` multiplies ``(s - x[i])**(3 - k)`` on ``[x[i], x[i+1]]``; beyond
the ends the end values are extended as constants (derivative 0).
"""
from __future__ import annotations

import numpy as np

__all__ = ["ppoly_eval"]


def ppoly_eval(x: np.ndarray, c: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values and derivatives of the piecewise cubic at ``s`` (constant extension).

    Parameters
    ----------
    x : (m+1,) break points, increasing
    c : (4, m) coefficients
    s : array of abscissae

    Returns
    -------
    (values, derivatives), each of the shape of ``s``.
    """
    s = np.asarray(s, dtype=float)
    m = c.shape[1]
    i = np.clip(np.searchsorted(x, s, side="right") - 1, 0, m - 1)
    t = np.clip(s, x[0], x[-1]) - x[i]
    a3, a2, a1, a0 = c[0, i], c[1, i], c[2, i], c[3, i]
    val = ((a3 * t + a2) * t + a1) * t + a0
    der = (3.0 * a3 * t + 2.0 * a2) * t + a1
    der = np.where((s < x[0]) | (s > x[-1]), 0.0, der)
    return val, der
