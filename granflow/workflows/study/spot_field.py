"""What the spot model's field gives for ``b``: the expectations of the study's silo b checks.

The spot backend's block moves give a field whose kinematic fit at height
``z`` recovers :func:`block_b` (the spot centres diffuse freely only above
the wall buffer, from the x variance of :func:`spot_source`, and a block move
adds a disk's ``r_s^2 / 4``); its default relaxation widens that field by the
measured :data:`SPOT_RELAX_SHIFT`. :func:`spot_b_expected` turns the two into
the centre and half-width of each check
(:func:`granflow.workflows.study.summary._checks`).
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__: list[str] = []

#: The spot backend's defaults that shape its field near the orifice (in d): the
#: vertical spot step and the wall buffer (a spot centre is held over the opening until
#: it is one buffer above the orifice plane).
SPOT_DZ_D, SPOT_BUFFER_D = 0.1, 1.0
#: Shift of the fitted b (in d) of the spot backend's default model (relax=10,
#: relax_tol=0.01, polydispersity 0.2) over :func:`block_b` (``b`` for the slope of
#: ``<x^2>_v``), and its standard error: the paper's silo, runs of 0.1 s warm-up + 0.7 s
#: (2026-12-21, after the relaxation's repair sweeps; seeds 101-104 one run each and the
#: full study's three): b at z1 1.302, z2 1.357, from <x^2>_v 1.381 d (standard
#: deviations 0.029, 0.024, 0.007 d; before the repair sweeps 1.321, 1.392, 1.424 d).
#: Block moves alone (relax=0, seeds 101-108) give 1.274, 1.308, 1.307 d (+- 0.007, 0.006,
#: 0.006), so relaxation widens the field, the more the higher: +0.03, +0.05, +0.07 d. It gives
#: back a share of each block move that depends on the packing around the spot (single
#: straight spots: 25 % at 3-8 d, 40 % at 8-20 d, 66 % at 20-40 d; the displacement
#: profile's variance 1.98, 1.64, 0.10 d^2 against a disk's r_s^2/4 = 1.56 d^2).
#: Measured at b = 1.3 d, r_s = 2.5 d only.
SPOT_RELAX_SHIFT: dict[str, tuple[float, float]] = {
    "z1": (0.018, 0.013), "z2": (0.062, 0.011), "var": (0.081, 0.003),
}


@functools.lru_cache(maxsize=8)  # deterministic, and asked again for each height
def spot_source(W_d: float, b_d: float, rs_d: float, dz_d: float = SPOT_DZ_D,
                buf_d: float = SPOT_BUFFER_D, n: int = 100_000,
                seed: int = 0) -> tuple[float, float]:
    """Where the spot centres start to diffuse freely: height ``z0`` (d) and x variance (d^2).

    A spot is born ``r_s`` under the orifice plane uniformly over the opening
    ``W`` and steps ``dz_s`` up and ``N(0, 2 b dz_s)`` sideways, each new centre
    clamped to the opening while it is below the wall buffer (the spot
    backend's ``spot_x_range``). ``n`` walkers with a fixed ``seed``
    (deterministic; the variance's standard error is ``var sqrt(2/n)``).
    """
    rng = np.random.default_rng(seed)
    half = 0.5 * W_d
    x = rng.uniform(-half, half, n)
    sig = math.sqrt(2.0 * b_d * dz_d)
    z = -rs_d
    while z + dz_d < buf_d - 1e-9:
        x = np.clip(x + sig * rng.standard_normal(n), -half, half)
        z += dz_d
    return z, float(np.var(x))


def block_b(z_d: float, b_d: float, rs_d: float, W_d: float) -> float:
    """The ``b`` (d) a kinematic fit at height ``z`` recovers from the spot block moves.

    The spot centres' x variance at ``z`` is ``var0 + 2 b (z - z0)``
    (:func:`spot_source`), the velocity profile's that plus ``r_s^2 / 4`` (a
    spot moves every grain within ``r_s``: the variance of a disk's x
    marginal), the Kinematic Model's ``W^2 / 12 + 2 b_fit z``, so
    ``b_fit = b + (var0 - W^2/12 + r_s^2/4 - 2 b z0) / (2 z)``. Measured
    (relax=0, the paper's silo, 8 runs of 0.7 s): 1.274 +- 0.007 d at z1 = 9.1 d
    (this gives 1.277 d), 1.308 +- 0.006 d at z2 = 29.1 d (1.293 d); the slope
    of ``<x^2>_v`` (z <= 30 d) 1.307 +- 0.006 d (``b``: the constants drop out).
    """
    z0, var0 = spot_source(W_d, b_d, rs_d)
    return b_d + (var0 - W_d**2 / 12.0 + 0.25 * rs_d**2 - 2.0 * b_d * z0) / (2.0 * z_d)


def spot_b_expected(which: str, b_d: float, rs_d: float, W_d: float,
                    z_d: float = math.nan) -> tuple[float, float]:
    """What the default spot model's field gives for ``b`` (d): the centre and half-width.

    ``which`` is ``"z1"``/``"z2"`` (the kinematic fit at ``z_d``: :func:`block_b`)
    or ``"var"`` (the slope of ``<x^2>_v``: ``b``). The relaxation's shift
    (:data:`SPOT_RELAX_SHIFT`) is not a fixed property of the model: it was
    measured after 0.1 s + 0.7 s of flow, and the quick study's silo (0.02 s + 0.1
    s; 8 runs, seeds 11-18, after the relaxation's repair sweeps) gives 1.275 +-
    0.021, 1.306 +- 0.018, 1.368 +- 0.010 d: the block moves' values at z1 and z2,
    about the 0.8 s shift for ``<x^2>_v`` (before the repair sweeps one quick run
    gave 1.19 +- 0.024, 1.22 +- 0.030, 1.29 +- 0.013 d); so the expectation is the
    range from the block moves' field to it plus 3 of its standard errors: centre
    ``block + shift / 2``, half-width ``shift / 2 + 3 err``.
    """
    block = b_d if which == "var" else block_b(z_d, b_d, rs_d, W_d)
    shift, err = SPOT_RELAX_SHIFT[which]
    return block + 0.5 * shift, 0.5 * shift + 3.0 * err
