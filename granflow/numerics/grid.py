"""Mapped-coordinate channel, graded grid and growing z-steps (model-agnostic).

Units: lengths in m.  A channel ``|x| <= Lz(z)/2`` (silo: ``Lz = L``;
hopper: ``Lz = min(L, W + 2 z cot(theta))`` with a kink at ``z_t``) is mapped
onto a fixed interval by ``eta = x / Lz(z)``; for a symmetric scene only
``eta in [0, 1/2]`` is solved.  :func:`make_grid` builds the smoothly graded,
nested grids in eta (orifice edges on nodes); :func:`make_steps` the step
sequence uniform in ``sigma(z) = ln(1 + z/z_s) + kappa ln(Lz(z)/W)`` that
lands on every requested height and on the kink, with the first step split
into backward-Euler sub-steps (Rannacher start).  The compiled pieces are in
:mod:`granflow.numerics.kernels`, imported lazily.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from granflow.exceptions import ParameterError

if TYPE_CHECKING:
    from granflow.core.scene import Scene

__all__ = ["Geometry", "default_params", "make_grid", "make_steps", "output_grid"]


@dataclass(frozen=True)
class Geometry:
    """Scene for the PDE.

    kind: 0 flat silo, 1 hopper (funnel then vertical walls), 2 vertical
    channel of width W (hopper at 90 degrees; handled by the caller).
    L, W, xc, b, Q in SI units; cot = 1/tan(theta); zt kink height (m).
    ``b`` (m) sets the stretching of the step sequence (:func:`default_params`):
    the diffusion length of the kinematic model, an effective ``b* max Phi``
    for the nonlinear one.
    """

    kind: int
    L: float
    W: float
    xc: float
    b: float
    Q: float
    cot: float = 0.0
    zt: float = math.inf

    @property
    def symmetric(self) -> bool:
        """Whether the orifice is centred (``xc == 0``), so only ``eta in [0, 1/2]`` is solved."""
        return self.xc == 0.0

    def width(self, z: np.ndarray | float, below: bool = True) -> np.ndarray:
        """Channel width Lz (m) at z."""
        z = np.asarray(z, dtype=float)
        if self.kind == 0:
            return np.full(z.shape, self.L)
        return np.minimum(self.L, self.W + 2.0 * z * self.cot)

    def dwidth(self, z: np.ndarray | float) -> np.ndarray:
        """dLz/dz on the lower side of z (funnel side at z = zt)."""
        z = np.asarray(z, dtype=float)
        if self.kind == 0:
            return np.zeros(z.shape)
        return np.where(z <= self.zt, 2.0 * self.cot, 0.0)


def make_grid(g: Geometry, level: int, n0: int = 16) -> np.ndarray:
    """Nodes in eta (dimensionless); half interval [0, 1/2] if symmetric.

    For a silo the orifice edges are nodes.  Each segment between break
    points gets ``c = max(1, round(length / h0))`` base cells (``h0`` =
    half-width / ``n0``).  The nodes are the images of a uniform grid (``c *
    level`` cells per segment) under a smooth monotone map (C1 cubic Hermite
    through the break points, slopes the harmonic means of the neighbouring
    base spacings): the spacing varies smoothly, so the three-point scheme
    keeps its second-order truncation error also at the break points, and
    levels s and 2s are nested.
    """
    lo = 0.0 if g.symmetric else -0.5
    if g.kind == 0:
        breaks = [lo, 0.5]
        for e in ((g.xc - 0.5 * g.W) / g.L, (g.xc + 0.5 * g.W) / g.L):
            if lo < e < 0.5:
                breaks.append(e)
        pts = np.unique(np.array(breaks))
        # merge break points closer than 1e-6 base cells (a near-point orifice)
        # (the two edges become the orifice centre, where the data take the
        # mean of their one-sided limits)
        tiny = 1e-6 * 0.5 / n0
        inner = list(pts[1:-1])
        if len(inner) == 2 and inner[1] - inner[0] <= tiny:
            inner = [0.5 * (inner[0] + inner[1])]
        inner = [e for e in inner if e - pts[0] > tiny and 0.5 - e > tiny]
        pts = np.array([pts[0]] + inner + [0.5])
    else:
        pts = np.array([lo, 0.5])
    h0 = 0.5 / n0
    lens = np.diff(pts)
    cells = np.maximum(1, np.round(lens / h0)).astype(int)
    hseg = lens / cells  # base spacing per segment
    # slopes d eta / d xi (xi in base cells) at the break points
    sl = np.empty(pts.size)
    sl[0], sl[-1] = hseg[0], hseg[-1]
    sl[1:-1] = 2.0 * hseg[:-1] * hseg[1:] / (hseg[:-1] + hseg[1:])
    parts = []
    for i in range(lens.size):
        m = int(cells[i]) * int(level)
        t = np.arange(m) / m
        c = cells[i]
        h00 = (1 + 2 * t) * (1 - t) ** 2
        h10 = t * (1 - t) ** 2
        h01 = t * t * (3 - 2 * t)
        h11 = t * t * (t - 1)
        parts.append(h00 * pts[i] + h10 * c * sl[i] + h01 * pts[i + 1] + h11 * c * sl[i + 1])
    parts.append(np.array([0.5]))
    return np.concatenate(parts)


def make_steps(g: Geometry, zout: np.ndarray, level: int, r0: float, zs: float,
               kappa: float, n_be: int = 4, kink_be: int = 0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step end points (m), backward-Euler flags and output map.

    ``zout``: sorted unique positive heights.  Steps are uniform in sigma on
    each segment between consecutive break points (requested heights and the
    kink): ``ceil(dsigma / r0)`` steps at level 1, ``level`` times as many at
    higher levels (nested).  The first step is replaced by ``n_be``
    backward-Euler sub-steps (Rannacher start-up); with ``kink_be > 1`` so is
    the first step above a hopper's kink.
    """
    from granflow.numerics import kernels as K

    return K.step_plan(np.ascontiguousarray(zout, dtype=float), int(level), float(r0),
                       float(zs), float(kappa), int(g.kind == 1), float(g.W), float(g.cot),
                       float(g.L), float(g.zt), int(n_be), int(kink_be))


def default_params(g: Geometry) -> tuple[float, float]:
    """(z_s, kappa): stretching scales of the step sequence (m, -)."""
    ell = g.W if g.W > 0 else g.L / 64.0
    ell = min(ell, g.L)
    zs = 0.2 * ell * ell / g.b
    kappa = 1.0 if g.kind == 1 else 0.0
    return zs, kappa


#: Most x points :func:`output_grid` chooses by itself (d/4 spacing); more need ``nx``.
MAX_DEFAULT_NX = 1_000_000


def output_grid(scene: Scene, nx: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The ``(x, z)`` columns and rows a continuum backend reports (m).

    ``x``: ``nx`` points spanning the container (default spacing ``d/4``,
    at least 65); ``z``: the scene's heights, or every grain diameter from
    the orifice to the top of the scene's window.
    """
    g = scene.geometry
    d = scene.grain_diameter
    if nx is None:
        n_default = g.width / (0.25 * d)
        if not n_default <= MAX_DEFAULT_NX:
            msg = (f"the default x grid (spacing d/4) of a {g.width / d:.3g} d wide container "
                   f"would need {n_default:.3g} points, over {MAX_DEFAULT_NX}; pass nx "
                   "(the number of x points) explicitly")
            raise ParameterError(msg)
        nx = max(65, int(round(n_default)) + 1)
    x = np.linspace(-0.5 * g.width, 0.5 * g.width, nx)
    if scene.heights is not None:
        z = np.asarray(scene.heights, dtype=float)
    else:
        top = scene.window_or_container[3]
        z = np.arange(0.0, top + 0.5 * d, d)
        z = z[z <= top]
    return x, z
