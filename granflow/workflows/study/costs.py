"""Estimated CPU seconds of the study's tasks: the order in which the workers take them.

:func:`_task_cost` is measured CPU per simulated second for the study's own
spot tasks (:data:`_MEASURED_S_PER_SIM_S`), else the grain-and-step model
:func:`_cost`; the void silo costs :data:`_VOID_S_PER_SIM_S`. Only the order
matters: the tasks run longest first, which balances the worker processes.
"""

from __future__ import annotations

import math

__all__: list[str] = []


#: CPU seconds per unit of :func:`_cost`'s two terms on the development machine
#: (spot; fitted to the quick study's seven spot tasks by benchmarks/study.py, load 4-6,
#: within 1.1 s of each): per grain in the container (packing, cell lists, recording),
#: and per spot step. Only their ratio to :data:`_VOID_S_PER_SIM_S` matters (the order).
_PACK_S_PER_GRAIN = 2.9e-4
_SPOT_S_PER_STEP = 4.1e-6


#: Measured CPU seconds per run and simulated second of the study's own spot tasks
#: (``granflow study``, 2026-12-21 23:45 UTC, after the relaxation's repair sweeps, the
#: idle 2-core development machine, load 1.0-1.7: silo 152.9 s, hoppers 96.1 / 89.6 /
#: 96.6 s (30 / 45 / 60 degrees) for 3 x 0.8 s; flow-rate silos 18.5 / 13.1 / 7.5 s
#: (W = 24 / 20 / 12 mm) for 0.6 s). The model below ranks the tasks by grains and spot
#: steps only, and ranked the hoppers the wrong way round before.
_MEASURED_S_PER_SIM_S: dict[str, float] = {
    "silo_W16": 63.7, "hopper30": 40.0, "hopper45": 37.3, "hopper60": 40.3,
    "silo_W24": 30.8, "silo_W20": 21.8, "silo_W12": 12.5,
}


def _task_cost(key: str, kind: str, W: float, angle: float, top: float, runs: int,
               t_sim: float, measured: bool = True) -> float:
    """Estimated CPU seconds of a spot task: measured for the study's own, else :func:`_cost`.

    ``measured=False`` (windows other than the study's short ones): always the model.
    """
    if measured and key in _MEASURED_S_PER_SIM_S:
        return runs * t_sim * _MEASURED_S_PER_SIM_S[key]
    return _cost(kind, W, angle, top, runs, t_sim)


def _cost(kind: str, W: float, angle: float, top: float, runs: int, t_sim: float) -> float:
    """Estimated CPU seconds of a spot task: per grain plus per spot step (longest first)."""
    from granflow.core.presets import CHOI2005, beverloo_flow_rate

    d = CHOI2005["grain_diameter"]
    fill = top + 12.5 * d
    area = CHOI2005["width"] * fill
    if kind == "hopper":
        z_t = 0.5 * (CHOI2005["width"] - W) * math.tan(math.radians(angle))
        area -= 0.5 * (CHOI2005["width"] - W) * min(z_t, fill)
    grains = 0.8 * area / (0.25 * math.pi * d * d)
    q = beverloo_flow_rate(W, d, angle)
    spots = q * 0.8 / (0.25 * math.pi * d * d) / (0.0024 * 0.8 * (2.5 / 0.5) ** 2) * t_sim
    steps = spots * (fill + 2.5 * d) / (0.1 * d)
    return runs * (grains * _PACK_S_PER_GRAIN + steps * _SPOT_S_PER_STEP)


#: CPU seconds per simulated second of the void silo, its fits and diffusion included
#: (``granflow study``, 2026-12-21: 8.4 s for 4.5 s; 7.6-7.9 s after the repair sweeps).
_VOID_S_PER_SIM_S = 1.9
