"""The study's scenes and the windows it records: only the rows it reads.

:func:`_scene` is the paper's apparatus with a window of the rows ``z <=
top``; :func:`_silo_top` and :func:`_window_top` are the tops the study
records (m), :func:`_plug_window` the region of the silo's particle
diffusion. The spot backend packs and drains 12.5 d above the window, so a
lower window means fewer grains to pack and shorter spot paths.
"""

from __future__ import annotations

import math
from typing import Any

__all__: list[str] = []


def _plug_window(d: float) -> tuple[float, float, float, float]:
    """The plug region where particle diffusion is measured (m)."""
    return (-15.0 * d, 15.0 * d, 100.0 * d, 160.0 * d)


def _silo_top(d: float) -> float:
    """Top of the main spot silo's recorded window (m): one 1.6 d row above the plug region.

    Nothing the study reads lies higher (fits and variance below 30 d, the
    field map the bottom 60 d, Q below 16 d, the particle diffusion in
    100-160 d); the paper's camera window reaches 166.7 d (50 cm), and the
    spot backend packs and drains 12.5 d above the window.
    """
    return _plug_window(d)[3] + 1.6 * d


def _scene(kind: str, orifice: float | None, angle: float, top: float | None = None) -> Any:
    """The paper's apparatus; with ``top`` (m) a window of the rows ``z <= top`` only."""
    from granflow.core.presets import choi2005

    scene = choi2005(kind, orifice=orifice, angle=angle, observables=("tracks",))
    if top is not None:
        x0, x1, z0, _ = scene.window_or_container
        scene = scene.replace(window=(x0, x1, z0, top))
    return scene


def _window_top(kind: str, angle: float, d: float, analyse: str = "geometry") -> float:
    """Top of the recorded rows of a hopper or flow-rate scene (m): what the study reads.

    The fits read ``z <= 29.1 d``, the variance ``z <= 30 d``, the field map
    the bottom 60 d and the flow rate the steady rows from the funnel's top
    ``z_t`` (52.5 d at 60 degrees; the plate in a silo) to 16 d above it
    (:data:`~granflow.workflows.study.analysis.DISCHARGE_ROWS_IN_D`): so
    ``max(64 d, z_t + 16 d)``; a flow-rate scene (``analyse="flow"``: Q only)
    needs only those rows, and its window ends at ``max(32 d, z_t + 16 d)``.
    The spot backend fills the container to 12.5 d above the window, so a lower
    window means fewer grains to pack and shorter spot paths.
    """
    from granflow.core.presets import CHOI2005
    from granflow.workflows.study.analysis import DISCHARGE_ROWS_IN_D

    z_t = 0.0
    if kind == "hopper":
        z_t = 0.5 * (CHOI2005["width"] - CHOI2005["hopper_orifice"]) * math.tan(
            math.radians(angle))
    floor = 32.0 if analyse == "flow" else 64.0
    return max(floor * d, z_t + DISCHARGE_ROWS_IN_D * d)
