"""The container walls of the particle backends: one implementation, numpy and numba.

A grain centre of radius ``r`` (any margin ``m``) is *legal* when it keeps
``m`` from every wall and lies on the container's side of them. The walls,
for the wall array of :class:`granflow.numerics.packing.Container`
(``[L/2, W/2, x_c, cot, sin, cos, is_hopper]``):

* two vertical side walls ``x = +-L/2``;
* two bottom walls, mirror images about the orifice axis ``x = a`` (``a = x_c``
  in a silo, 0 in a hopper), each a straight wall starting at an orifice
  edge ``(a +- W/2, 0)`` and going outwards at the angle ``theta`` from the
  horizontal: the silo's bottom plate (``theta = 0``), a hopper's funnel
  (up to the side wall; ``theta = 90``: a vertical channel of width ``W``).

The orifice edges are **corners**: near ``z = 0`` the nearest wall point of
a centre over the orifice is the edge itself (distance to a segment, not to
an infinite line), so at ``z = 0`` legal centres reach ``|x - a| <= W/2 - m``
in a silo and in a hopper alike (not ``W/2 - m / sin(theta)``). The plate
has no thickness: below ``z = 0`` the only constraint is the corners. The
container without the orifice is convex, so away from the corners the legal
region is the intersection of half-planes offset by ``m``.

Grains leave **only through the orifice**: a move from a legal centre
``(x0, z0)`` to ``(x1, z1)`` leaves when it crosses ``z = 0`` at
``|x - a| <= W/2 - r`` (:func:`exits`; a centre crossing closer to an edge
would overlap the corner). Any other move is clamped (:func:`clamp`): a centre
below the plate or the funnel (a move that would tunnel) goes back up.

One source for both: every function here is written with numpy ufuncs that
numba also compiles for scalars (``np.sqrt``, ``np.abs``; ``np.where``,
``np.maximum`` and ``np.minimum`` through small wrappers that numba compiles
as scalar selects, so no 0-d arrays are made), and
branches only on the wall array; what the functions share (the frame of the
bottom walls, ``_frame``) is one helper that numba compiles from the same
source (``numba.extending.register_jitable``). Called with numpy arrays, they work
element-wise (the reference, :class:`Container` and the tests); :func:`jitted`
compiles the very same functions with numba (``cache=True``, ``nogil``) for
the kernels, imported lazily, so importing this module does not import
numba. (Numba's cache of a kernel that calls these is keyed on the kernel's
own file: after editing this module, clear the plugins' ``__pycache__``.)

All lengths in m (or any consistent unit).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = ["clamp", "exits", "floor", "inside", "jitted", "x_range"]

# the wall array's entries (granflow.numerics.packing.GEO_*)
_L2, _W2, _XC, _COT, _SIN, _COS, _HOP = range(7)
_TINY = 1e-300


def _where(cond: Any, a: Any, b: Any) -> Any:
    """``numpy.where``; compiled by numba as a scalar select (no 0-d arrays)."""
    return np.where(cond, a, b)


def _max(a: Any, b: Any) -> Any:
    """``numpy.maximum``; compiled by numba as a scalar comparison."""
    return np.maximum(a, b)


def _min(a: Any, b: Any) -> Any:
    """``numpy.minimum``; compiled by numba as a scalar comparison."""
    return np.minimum(a, b)


def _frame(geo: np.ndarray) -> tuple[Any, Any, Any]:
    """The frame of the bottom walls: ``(a, sin, cos)``.

    ``a`` the orifice axis (``x_c`` in a silo, 0 in a hopper), ``sin`` and
    ``cos`` of the near bottom wall's angle from the horizontal (a silo's
    plate: 0 and 1). Compiled for the kernels like the wrappers above.
    """
    if geo[_HOP] > 0.5:
        return 0.0, geo[_SIN], geo[_COS]
    return geo[_XC], 0.0, 1.0


def clamp(x: Any, z: Any, geo: np.ndarray, m: Any) -> tuple[Any, Any]:
    """The legal centre nearest ``(x, z)`` for margin ``m`` (projection onto the legal region).

    A legal centre is returned unchanged. Side walls are enforced first; a
    centre below ``z = 0`` (a move that does not leave, :func:`exits`) is
    lifted to ``z = 0`` and then pushed off the bottom wall or the orifice
    corner nearest to it: along the wall's normal to ``m`` from it, or radially
    to ``m`` from the corner. Where the region is narrower than the margin (an
    orifice narrower than ``2 m`` at the height reached) the centre goes to the
    axis at the lowest legal height there.

    Parameters
    ----------
    x, z : float or numpy.ndarray
        Centres (m).
    geo : numpy.ndarray
        The wall array (``Container.array``).
    m : float or numpy.ndarray
        Margin (m): the grain's radius.

    Returns
    -------
    (x, z) : floats or numpy.ndarray
        Legal centres (m).
    """
    half = geo[_L2] - m
    w2 = geo[_W2]
    ax, s, c = _frame(geo)
    x = _min(_max(x, -half), half)
    z = _max(z, 0.0)
    dx = x - ax
    sg = _where(dx < 0.0, -1.0, 1.0)
    u = np.abs(dx)  # mirrored: the near bottom wall is the one at u = +W/2
    t = (u - w2) * c + z * s  # along the wall from the corner
    sd = (w2 - u) * s + z * c  # signed distance from the wall's line (inside > 0)
    on_wall = (t >= 0.0) & (sd < m)
    k = m - sd
    du = u - w2
    dist = np.sqrt(du * du + z * z)
    at_corner = (t < 0.0) & (dist < m)
    f = m / _max(dist, _TINY)
    un = _where(on_wall, u - k * s, _where(at_corner, w2 + du * f, u))
    zn = _where(on_wall, z + k * c, _where(at_corner, z * f, z))
    # pushed across the axis: the region is narrower than 2 m here; the axis at the
    # lowest legal height there (the floor of u = 0)
    narrow = un < 0.0
    z_axis_corner = np.sqrt(_max(m * m - w2 * w2, 0.0))
    z_axis_line = (m - w2 * s) / _max(c, _TINY)
    z_axis = _where(w2 >= m, 0.0, _where(w2 >= m * s, z_axis_corner, z_axis_line))
    zn = _where(narrow, _max(zn, z_axis), zn)
    un = _where(narrow, 0.0, un)
    xn = _where(un == u, x, ax + sg * un)  # unmoved: exactly as given
    xn = _min(_max(xn, -half), half)
    return xn, zn


def exits(x0: Any, z0: Any, x1: Any, z1: Any, geo: np.ndarray, r: Any) -> Any:
    """Whether the move ``(x0, z0) -> (x1, z1)`` of a legal centre leaves through the orifice.

    True when the move crosses the orifice plane ``z = 0`` downwards at
    ``|x - a| <= W/2 - r`` (``a`` the orifice axis, ``r`` the grain radius):
    the straight path of a centre from inside the (convex) container to that
    crossing stays inside, so a grain can leave no other way. A move that ends
    below ``z = 0`` elsewhere does not leave (:func:`clamp` lifts it back).
    """
    w2 = geo[_W2]
    ax = _frame(geo)[0]
    below = z1 < 0.0
    den = _where(below, z0 - z1, 1.0)
    frac = _min(_max(z0 / _max(den, _TINY), 0.0), 1.0)
    xc = x0 + (x1 - x0) * frac
    return below & (np.abs(xc - ax) <= w2 - r)


def x_range(z: Any, geo: np.ndarray, m: Any) -> tuple[Any, Any]:
    """The legal range ``[lo, hi]`` of a centre with margin ``m`` at height ``z`` (m).

    Side walls, the bottom walls' offset lines and the orifice corners (below
    ``z = 0``: the orifice less the corners). Where no centre fits, both ends
    are the middle of the (empty) range.
    """
    half = geo[_L2] - m
    w2 = geo[_W2]
    ax, s, c = _frame(geo)
    corner = w2 - np.sqrt(_max(m * m - z * z, 0.0))
    line = w2 + (z * c - m) / s if s > 0.0 else z * 0.0 + np.inf
    umax = _where(z >= m * c, line, corner)
    lo = _max(-half, ax - umax)
    hi = _min(half, ax + umax)
    mid = 0.5 * (lo + hi)
    empty = lo > hi
    return _where(empty, mid, lo), _where(empty, mid, hi)


def floor(x: Any, geo: np.ndarray, m: Any) -> Any:
    """Lowest legal height of a centre with margin ``m`` at ``x``, side walls aside (m).

    0 over the orifice (less the corners: a grain there falls through); on
    the bottom plate ``m``; on a funnel the height of its offset line; about a
    corner the height ``m`` from it. Huge (``~m / 1e-300``) where no height is
    legal (beside a vertical channel).
    """
    w2 = geo[_W2]
    ax, s, c = _frame(geo)
    u = np.abs(x - ax)
    g = w2 - u
    corner = np.sqrt(_max(m * m - g * g, 0.0))
    line = (m - g * s) / _max(c, _TINY)
    return _where(u <= w2 - m, 0.0, _where(u <= w2 - m * s, corner, line))


def inside(x: Any, z: Any, geo: np.ndarray, m: Any, tol: float = 0.0) -> Any:
    """True where a centre is legal for margin ``m``, within ``tol`` (m), and ``z >= -tol``.

    The legal range widens upwards, so a centre within ``tol`` of a legal one
    lies within ``tol`` of :func:`x_range` at ``z + tol``; with ``tol = 0`` the
    test is exact.
    """
    lo, hi = x_range(z + tol, geo, m)
    return (z >= -tol) & (x >= lo - tol) & (x <= hi + tol)


_JIT: dict[str, Any] = {}


def jitted() -> SimpleNamespace:
    """The functions of this module compiled by numba (``cache=True, nogil=True``).

    Imports numba on the first call; the same Python functions as the numpy
    ones, so kernels and references share one geometry. Attributes:
    ``clamp``, ``exits``, ``x_range``, ``floor`` (:func:`inside` calls
    :func:`x_range` and stays numpy-only).
    """
    if not _JIT:
        from numba import njit
        from numba.extending import overload, register_jitable

        @overload(_where)
        def _where_scalar(cond, a, b):
            def impl(cond, a, b):
                return a if cond else b

            return impl

        @overload(_max)
        def _max_scalar(a, b):
            def impl(a, b):
                return a if a > b else b

            return impl

        @overload(_min)
        def _min_scalar(a, b):
            def impl(a, b):
                return a if a < b else b

            return impl

        # the shared helpers, compiled from the same source wherever a function calls them
        register_jitable(inline="always")(_frame)
        for func in (clamp, exits, x_range, floor):
            _JIT[func.__name__] = njit(cache=True, nogil=True, inline="always")(func)
    return SimpleNamespace(**_JIT)
