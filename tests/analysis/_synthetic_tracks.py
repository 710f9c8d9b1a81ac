"""Synthetic camera tracks with known diffusion, written without granflow (test helper).

Plain numpy. Grains of a jittered square packing fall through a camera
window in a mean flow ``v(x)`` (downward speed, m/s; ``u = 0``, so the flow
is incompressible and the packing's density stays uniform) and take
independent Gaussian steps of variance ``2 D dt`` per axis:

    x[k+1] = x[k] + sqrt(2 D_x dt) xi
    z[k+1] = z[k] - v((x[k] + x[k+1]) / 2) dt + sqrt(2 D_z dt) eta

so the random displacement about the mean flow taken at each step's
midpoint (granflow's definition, PHYSICS.md "Random displacement") is
exactly Brownian: ``<dx^2> = 2 D_x lag``, ``<dz^2> = 2 D_z lag``. A grain is
seen only inside the window (NaN elsewhere): grains enter at the top and
leave at the bottom and the sides, as in a camera record; the packing is
wider than the window so that grains diffuse in through the sides as well
as out.

The truth, as granflow defines it (``granflow/analysis/_peclet.py``:
``Pe = 2 V d lag / <dx^2>`` with ``V`` the mean downward speed of the steps
that start in the window): the density is uniform, so ``V`` is the mean of
``v(x)`` over the window's width, and ``Pe_x = V d / D_x``,
``Pe_z = V d / D_z``. The lattice has a random offset per seed, so the
grains sample the profile without a fixed phase.

Flows: :func:`plug` (``v = V``) and :func:`gaussian` (a silo-like profile
``v = v_edge + (v_centre - v_edge) exp(-x^2 / (2 sigma^2))``). A
non-stationary flow, :func:`draining`, scales the profile with time.

Linking: :func:`shuffled_frames` drops the ids and shuffles the detections of
every frame; :func:`link_trackpy` links them with ``trackpy.link`` and
returns a pandas DataFrame in trackpy's convention (pixels of ``d``, ``y``
downward).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: ``v(x, t) -> downward speed`` (m/s) at positions x (m) and times t (s).
Profile = Callable[[np.ndarray, float], np.ndarray]


@dataclass(frozen=True)
class Flow:
    """A mean flow ``v(x, t)`` (downward, m/s) with its window-mean speed."""

    name: str
    profile: Profile
    v_max: float

    def v(self, x: np.ndarray, t: float = 0.0) -> np.ndarray:
        return self.profile(np.asarray(x, dtype=float), t)

    def mean_speed(self, x0: float, x1: float, t: float = 0.0) -> float:
        """Mean of ``v`` over ``[x0, x1]`` (m/s): the ``V`` of uniformly dense grains."""
        xs = np.linspace(x0, x1, 20001)
        return float(np.trapezoid(self.v(xs, t), xs) / (x1 - x0))


def plug(v: float) -> Flow:
    """Uniform downward speed ``v`` (m/s)."""
    return Flow("plug", lambda x, t: np.full(np.shape(x), v), v)


def gaussian(v_centre: float, v_edge: float, sigma: float) -> Flow:
    """A silo-like profile: ``v_edge + (v_centre - v_edge) exp(-x^2 / (2 sigma^2))`` (m/s)."""
    def prof(x: np.ndarray, t: float) -> np.ndarray:
        return v_edge + (v_centre - v_edge) * np.exp(-0.5 * (x / sigma) ** 2)

    return Flow(f"gaussian(sigma={sigma:g})", prof, max(v_centre, v_edge))


def draining(flow: Flow, rate: float) -> Flow:
    """``flow`` slowing down in time: ``v(x, t) = flow.v(x) (1 - rate t)`` (rate in 1/s)."""
    return Flow(f"{flow.name} draining", lambda x, t: flow.v(x) * (1.0 - rate * t), flow.v_max)


@dataclass(frozen=True)
class Record:
    """Positions (particle, frame) in m, NaN where unseen; frame times; the truth."""

    x: np.ndarray
    z: np.ndarray
    t: np.ndarray
    V: float
    Pe_x: float
    Pe_z: float


def simulate(flow: Flow, *, d: float, pe_x: float, pe_z: float,
             window: tuple[float, float, float, float], frames: int, dt: float,
             spacing: float = 1.4, packing: str = "lattice", seed: int = 0) -> Record:
    """Tracks of a jittered packing falling through ``window`` (see the module docstring).

    ``pe_x``, ``pe_z`` set the diffusivities ``D = V d / Pe`` with ``V`` the
    window-mean speed at ``t = 0``; ``spacing`` is the lattice pitch in ``d``.
    ``packing="poisson"``: the same number of grains at independent uniform
    positions instead (no lattice columns; grains may overlap, so only for
    tracks given with their ids).
    """
    rng = np.random.default_rng(seed)
    x0, x1, z0, z1 = window
    V = flow.mean_speed(x0, x1)
    dx, dz = V * d / pe_x, V * d / pe_z
    a = spacing * d
    margin = 4.0 * math.sqrt(2.0 * dx * frames * dt) + a
    ox, oz = rng.uniform(0.0, a, 2)
    xs = np.arange(x0 - margin + ox, x1 + margin, a)
    zs = np.arange(z0 - a + oz, z1 + flow.v_max * frames * dt + margin, a)
    X, Z = np.meshgrid(xs, zs)
    X = X.ravel() + rng.uniform(-0.15, 0.15, X.size) * a
    Z = Z.ravel() + rng.uniform(-0.15, 0.15, X.size) * a
    if packing == "poisson":
        X = rng.uniform(xs[0] - 0.5 * a, xs[-1] + 0.5 * a, X.size)
        Z = rng.uniform(zs[0] - 0.5 * a, zs[-1] + 0.5 * a, X.size)
    n = X.size
    x = np.empty((n, frames))
    z = np.empty((n, frames))
    x[:, 0], z[:, 0] = X, Z
    sx, sz = math.sqrt(2.0 * dx * dt), math.sqrt(2.0 * dz * dt)
    for k in range(frames - 1):
        x[:, k + 1] = x[:, k] + sx * rng.standard_normal(n)
        xm = 0.5 * (x[:, k] + x[:, k + 1])
        z[:, k + 1] = z[:, k] - flow.v(xm, (k + 0.5) * dt) * dt + sz * rng.standard_normal(n)
    seen = (x > x0) & (x < x1) & (z > z0) & (z < z1)
    x[~seen] = np.nan
    z[~seen] = np.nan
    keep = seen.sum(axis=1) > 1
    return Record(x[keep], z[keep], np.arange(frames) * dt, V, pe_x, pe_z)


def shuffled_frames(rec: Record, seed: int = 0) -> list[np.ndarray]:
    """The detections ``(n, 2)`` (x, z in m) of every frame, without ids, in random order."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(rec.t.size):
        ok = np.isfinite(rec.x[:, k])
        pos = np.column_stack([rec.x[ok, k], rec.z[ok, k]])
        out.append(pos[rng.permutation(pos.shape[0])])
    return out


def link_trackpy(frames: list[np.ndarray], *, d: float, search_range_d: float = 0.66):
    """Link shuffled detections with ``trackpy.link`` (no memory: gaps end a track).

    Returns trackpy's DataFrame: ``x``, ``y`` in pixels of one grain
    diameter with ``y`` pointing down (``y = -z / d``), ``frame``, ``particle``.
    """
    import pandas as pd
    import trackpy

    trackpy.quiet()
    df = pd.DataFrame({
        "x": np.concatenate([f[:, 0] for f in frames]) / d,
        "y": -np.concatenate([f[:, 1] for f in frames]) / d,
        "frame": np.repeat(np.arange(len(frames)), [f.shape[0] for f in frames]),
    })
    return trackpy.link(df, search_range=search_range_d, memory=0)
