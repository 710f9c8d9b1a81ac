"""Settings and scenes of the study's DEM section: :data:`DEM_SETTINGS` and the scenes.

:data:`DEM_SETTINGS` holds, per study configuration (``full``, ``quick``,
``tiny``), the containers (in grain diameters), the warm-up and recorded times
(s), the rows and windows analysed and the time step; :func:`_tasks` turns
them into the section's simulations (the silo, the hoppers, the flow-rate
series, scenes in m) with their seeds. Re-exported by
:mod:`granflow.workflows.study.dem`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["DEM_SETTINGS", "FIT_TOL"]

_BASE: dict[str, Any] = {
    # the silo (and the hopper): width, orifice, height; window top (all in d)
    "L": 40.0, "W": 8.0, "H": 70.0, "top": 56.0,
    # recorded and warm-up time of the silo and of the hopper (s)
    "duration": 1.0, "warmup": 0.3, "hopper_duration": 0.5, "angles": (60.0,),
    # the flow-rate series: orifice widths, container (width, height) and
    # window top (d), recorded and warm-up time (s)
    "widths": (6.0, 8.0, 10.0, 12.0), "series": (40.0, 40.0), "series_top": 20.0,
    "flow_duration": 0.4, "flow_warmup": 0.2,
    # rows "near the orifice" for b(z) (d), the plug window for diffusion (d),
    # time blocks for the noise of the flux, and for the noise of the joint fits'
    # misfits (each block refits both models: the nonlinear fit is the costly part)
    "near": (2.0, 20.0), "plug": (36.0, 56.0), "blocks": 8, "fit_blocks": 4,
    # the time step (tau): the contact law of PHYSICS.md (k_n = 2e5 m g/d) with
    # dt = 2e-4 tau, 1/22 of the shortest contact time (0.0045 tau; the backend
    # allows up to 1/10; Silbert et al. 2001 used 1e-4)
    "dt": 2e-4,
}

#: Relative tolerance of the model solves in the fits to the DEM field.
FIT_TOL = 1e-2

#: Settings of the DEM section by study configuration name (see ``_BASE``'s comments).
DEM_SETTINGS: dict[str, dict[str, Any]] = {
    "full": dict(_BASE),
    "quick": {**_BASE, "H": 60.0, "top": 46.0, "duration": 0.4, "warmup": 0.2,
              "hopper_duration": 0.2, "flow_duration": 0.2, "flow_warmup": 0.15,
              "widths": (6.0, 8.0, 10.0), "series": (30.0, 28.0), "series_top": 14.0,
              "plug": (30.0, 46.0), "blocks": 6, "fit_blocks": 3},
    "tiny": {**_BASE, "L": 16.0, "W": 6.0, "H": 26.0, "top": 16.0, "duration": 0.06,
             "warmup": 0.04, "hopper_duration": 0.03, "widths": (6.0, 8.0),
             "series": (16.0, 18.0), "series_top": 6.0, "flow_duration": 0.03,
             "flow_warmup": 0.03, "near": (1.0, 12.0), "plug": (8.0, 16.0), "blocks": 3,
             "fit_blocks": 3},
}


def _tasks(st: dict[str, Any], seed: int) -> list[dict[str, Any]]:
    """The simulations: the silo, the hoppers, the flow-rate series (scenes in m)."""
    from granflow.core.geometry import Hopper, Silo
    from granflow.core.presets import CHOI2005
    from granflow.core.scene import Scene

    d = CHOI2005["grain_diameter"]
    L, W, H, top = st["L"] * d, st["W"] * d, st["H"] * d, st["top"] * d
    win = (-0.5 * L, 0.5 * L, 0.0, top)
    seeds = [int(s) % 2**31 for s in np.random.SeedSequence([int(seed), 11]).generate_state(16)]
    tasks = [{"key": "silo", "scene": Scene(Silo(L, W, H), d, 1e-3, window=win,
                                            observables=("tracks",)),
              "duration": st["duration"], "warmup": st["warmup"], "tracks": True}]
    for th in st["angles"]:
        tasks.append({"key": f"hopper{th:g}", "angle": th,
                      "scene": Scene(Hopper(L, W, float(th), H), d, 1e-3, window=win,
                                     observables=("tracks",)),
                      "duration": st["hopper_duration"], "warmup": st["warmup"],
                      "tracks": False})
    Ls, Hs = st["series"][0] * d, st["series"][1] * d
    for w in st["widths"]:
        tasks.append({"key": f"W{w:g}", "width": w * d,
                      "scene": Scene(Silo(Ls, w * d, Hs), d, 1e-3,
                                     window=(-0.5 * Ls, 0.5 * Ls, 0.0, st["series_top"] * d),
                                     observables=("tracks",)),
                      "duration": st["flow_duration"], "warmup": st["flow_warmup"],
                      "tracks": False})
    for k, t in enumerate(tasks):
        t["seed"] = seeds[k]
        t["params"] = {"dt": st["dt"]}
    return tasks


def _by_key(st: dict[str, Any], key: str) -> tuple[float, float]:
    """Warm-up and recorded time (s) of the run ``key``."""
    if key == "silo":
        return st["warmup"], st["duration"]
    if key.startswith("hopper"):
        return st["warmup"], st["hopper_duration"]
    return st["flow_warmup"], st["flow_duration"]
