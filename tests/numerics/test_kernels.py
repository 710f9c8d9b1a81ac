"""The kernels of ``granflow.numerics.kernels``: weights and step plans against references.

The kernels are written as plain element loops (closed-form weights, no
``np.linalg``, no slice assignment or ``searchsorted``) to keep numba's
compile time short; these tests hold them to the definitions they replace.
"""

from __future__ import annotations

from fractions import Fraction
from itertools import combinations

import numpy as np
import pytest

from granflow.numerics import kernels as K
from granflow.numerics.grid import Geometry, default_params

EPS = np.finfo(float).eps


def _grid(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(-0.5, 0.5, n))
    x[0], x[-1] = -0.5, 0.5
    return x


def _exact_w2(x: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Second derivative of the Lagrange basis at each node, in exact rationals.

    Also returns the same sum with every product in absolute value (the scale
    that bounds the floating-point error of the closed form).
    """
    n = x.size
    w = np.empty((n, 5))
    scale = np.empty((n, 5))
    for j in range(n):
        xs = [Fraction(float(x[start[j] + k])) for k in range(5)]
        xj = Fraction(float(x[j]))
        for k in range(5):
            others = [m for m in range(5) if m != k]
            den = np.prod([xs[k] - xs[m] for m in others])
            acc = Fraction(0)
            mag = Fraction(0)
            for a, c in combinations(others, 2):
                p = np.prod([xj - xs[m] for m in others if m not in (a, c)])
                acc += p
                mag += abs(p)
            w[j, k] = float(2 * acc / den)
            scale[j, k] = float(2 * mag / abs(den))
    return w, scale


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_deriv2_weights_are_the_lagrange_second_derivative_to_round_off(seed: int) -> None:
    x = _grid(23, seed)
    _, start = K.deriv_weights(x)
    w2 = K.deriv2_weights(x, start)
    exact, scale = _exact_w2(x, start)
    # each product of <= 4 rounded differences and the division carry <= ~10 eps;
    # the sum of six such terms at most its absolute-value scale times that
    np.testing.assert_array_less(np.abs(w2 - exact), 16 * EPS * scale + 1e-300)


def test_deriv2_weights_differentiate_quartics_exactly() -> None:
    x = _grid(30, 5)
    _, start = K.deriv_weights(x)
    w2 = K.deriv2_weights(x, start)
    c = np.array([0.3, -1.1, 0.7, 2.0, -0.9])  # p(x) = sum c_q x^q, degree 4
    p = np.polynomial.polynomial.polyval(x, c)
    d2 = np.polynomial.polynomial.polyval(x, np.polynomial.polynomial.polyder(c, 2))
    stencil = start[:, None] + np.arange(5)
    got = np.sum(w2 * p[stencil], axis=1)
    # round-off: the weights' absolute sum times the values' size
    bound = 64 * EPS * np.sum(np.abs(w2), axis=1) * np.max(np.abs(p))
    np.testing.assert_array_less(np.abs(got - d2), bound)


def _hopper(angle: float) -> Geometry:
    L, W = 0.2, 0.018
    cot = 1.0 / np.tan(np.radians(angle))
    return Geometry(1, L, W, 0.0, 3.9e-3, 1e-4, cot, 0.5 * (L - W) / cot)


@pytest.mark.parametrize(("angle", "kink_be"), [(30.0, 0), (30.0, 4), (60.0, 4), (60.0, 1)])
def test_step_plan_flags_and_output_map_match_their_definitions(angle: float,
                                                                kink_be: int) -> None:
    g = _hopper(angle)
    zs, kappa = default_params(g)
    zout = np.array([0.3 * g.zt, 1.7 * g.zt, 3.0 * g.zt])
    n_be = 4
    zsteps, be, out_at = K.step_plan(zout, 2, 0.5, zs, kappa, 1, g.W, g.cot, g.L, g.zt, n_be,
                                     kink_be)
    ns = zsteps.size - 1
    # the reference definitions the loops replace
    kk = int(np.flatnonzero(zsteps == g.zt)[0]) if kink_be > 1 else -1
    ref_be = np.zeros(ns, dtype=bool)
    ref_be[:n_be] = True
    if kk >= 0:
        ref_be[kk:kk + kink_be] = True
    ref_out = np.full(ns, -1)
    ref_out[np.searchsorted(zsteps, zout) - 1] = np.arange(zout.size)
    np.testing.assert_array_equal(be, ref_be)
    np.testing.assert_array_equal(out_at, ref_out)
    if kink_be > 1:  # the sub-steps split the first step above the kink evenly
        dz = np.diff(zsteps[kk:kk + kink_be + 1])
        np.testing.assert_allclose(dz, dz[0], rtol=64 * EPS * zsteps[-1] / dz[0])
