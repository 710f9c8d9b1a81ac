"""Built-in granflow plugin ``dem``: discrete-element simulation of 2-D disks through LAMMPS.

Registered through the ``granflow`` entry-point group exactly like a
third-party plugin. The backend class is imported when the hook runs; LAMMPS
itself only inside ``solve`` (importing this package, listing the models or
planning does not load LAMMPS). Without LAMMPS the model is listed as
unavailable, with the hint ``pip install granflow[dem]``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from granflow import hookimpl

if TYPE_CHECKING:
    from granflow import ModelRegistry


@hookimpl
def granflow_register_models(registry: ModelRegistry) -> None:
    """Register :class:`granflow_dem.model.DemModel`."""
    from granflow_dem.model import DemModel

    registry.add(DemModel)
