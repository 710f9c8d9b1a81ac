"""Preset scenes reproducing the experiments of Choi, Kudrolli & Bazant (2005).

The paper's apparatus: glass beads of ``d = 3 mm`` in a quasi-2-D cell of
width ``L = 20 cm`` (67 d), height ``H = 90 cm`` and depth ``D = 2.5 cm``;
a flat-bottom silo with slit orifices ``W = 12, 16, 20 mm`` and hoppers of
``W = 18 mm`` at 30, 45 and 60 degrees; a camera window of 20 x 50 cm above
the orifice; fields averaged on 1.6 d cells at ``z1 = 9.1 d``, ``z2 = 29.1 d``.

The paper reports no absolute flow rate, so the presets use a documented
stand-in (:func:`beverloo_flow_rate`): the 2-D Beverloo law
``Q = C sqrt(g) (W - k d)**1.5`` with the paper's ``k = 0.94`` (the value for
which its data give exactly the exponent 1.5) and an order-one prefactor
``C = 1``; for hoppers a rise with the angle matching the paper's
observation that the 60 degree funnel drains about 33 % faster than the flat
silo, interpolated linearly in angle and held constant above 60 degrees.
Results of the linear models scale with ``Q``, so set ``flow_rate`` from a
measurement when one exists.
"""

from __future__ import annotations

import math

from granflow.core.geometry import Hopper, Silo, check_finite, show
from granflow.core.scene import Scene
from granflow.exceptions import SceneError

__all__ = [
    "BEVERLOO_C",
    "BEVERLOO_K",
    "CHOI2005",
    "beverloo_flow_rate",
    "choi2005",
]

#: The paper's numbers (SI units).
CHOI2005: dict[str, float] = {
    "grain_diameter": 3.0e-3,
    "width": 0.200,
    "height": 0.900,
    "depth": 0.025,
    "window_height": 0.500,
    "silo_orifice": 0.016,
    "hopper_orifice": 0.018,
    "z1": 9.1 * 3.0e-3,
    "z2": 29.1 * 3.0e-3,
    "cell": 1.6 * 3.0e-3,
    "frame_rate": 125.0,
}

#: Beverloo constant ``k`` used for the preset flow rates (the paper's 0.94).
BEVERLOO_K = 0.94
#: Order-one Beverloo prefactor ``C`` of the preset flow rates (a stand-in).
BEVERLOO_C = 1.0
_G = 9.81
_HOPPER_GAIN_AT_60 = 0.33


def beverloo_flow_rate(orifice: float, grain_diameter: float, angle: float = 0.0) -> float:
    """Stand-in bulk flow rate per unit depth (m^2 s-1) for the presets.

    ``Q = C sqrt(g) (W - k d)**1.5 * (1 + 0.33 min(angle, 60) / 60)`` with
    ``C = 1``, ``k = 0.94``, ``g = 9.81 m s-2``; ``angle = 0`` is the flat silo.

    Parameters
    ----------
    orifice : float
        Orifice width ``W`` (m).
    grain_diameter : float
        Grain diameter ``d`` (m).
    angle : float
        Hopper angle from the horizontal (degrees); 0 for a flat-bottom silo.
    """
    orifice = check_finite("orifice", orifice)
    grain_diameter = check_finite("grain_diameter", grain_diameter)
    angle = check_finite("angle", angle)
    eff = orifice - BEVERLOO_K * grain_diameter
    if not eff > 0.0:
        msg = (
            f"orifice must exceed k d = {BEVERLOO_K * grain_diameter!r} m for the "
            f"Beverloo flow rate, got {orifice!r}"
        )
        raise SceneError(msg)
    gain = 1.0 + _HOPPER_GAIN_AT_60 * min(max(angle, 0.0), 60.0) / 60.0
    return BEVERLOO_C * math.sqrt(_G) * eff**1.5 * gain


def choi2005(
    kind: str = "silo",
    *,
    orifice: float | None = None,
    angle: float = 30.0,
    flow_rate: float | None = None,
    heights: tuple[float, ...] | None = (CHOI2005["z1"], CHOI2005["z2"]),
    observables: tuple[str, ...] = ("velocity",),
    tol: float = 1e-3,
) -> Scene:
    """A scene of the paper's apparatus.

    Parameters
    ----------
    kind : {"silo", "hopper"}
        Flat-bottom silo or hopper.
    orifice : float, optional
        Orifice width (m); default 16 mm for the silo, 18 mm for hoppers.
    angle : float
        Hopper angle from the horizontal (degrees); ignored for the silo.
    flow_rate : float, optional
        Bulk flow rate per unit depth (m^2 s-1); default
        :func:`beverloo_flow_rate`.
    heights : tuple of float, optional
        Requested heights (m); default the paper's ``z1 = 9.1 d``, ``z2 = 29.1 d``.
    observables, tol
        As for :class:`~granflow.Scene`.

    Examples
    --------
    >>> import granflow
    >>> scene = granflow.scenes.choi2005("hopper", angle=45)
    >>> round(scene.geometry.orifice / scene.grain_diameter, 1)
    6.0
    """
    p = CHOI2005
    d = p["grain_diameter"]
    if kind == "silo":
        W = p["silo_orifice"] if orifice is None else orifice
        geometry: Silo | Hopper = Silo(p["width"], W, p["height"], depth=p["depth"])
        theta = 0.0
    elif kind == "hopper":
        W = p["hopper_orifice"] if orifice is None else orifice
        geometry = Hopper(p["width"], W, angle, p["height"], depth=p["depth"])
        theta = geometry.angle
    else:
        msg = f"kind must be 'silo' or 'hopper', got {show(kind)}"
        raise SceneError(msg)
    Q = beverloo_flow_rate(geometry.orifice, d, theta) if flow_rate is None else flow_rate
    window = (-0.5 * p["width"], 0.5 * p["width"], 0.0, p["window_height"])
    return Scene(
        geometry,
        d,
        Q,
        heights=heights,
        window=window,
        observables=observables,
        tol=tol,
    )
