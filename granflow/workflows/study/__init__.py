"""The paper study on a synthetic experiment: ``granflow study``.

:func:`run_study` repeats the measurements of Choi, Kudrolli & Bazant (2005)
on particle tracks simulated with the ``spot`` backend (the paper's silo,
``W = 16 mm``, and the three hoppers, ``W = 18 mm`` at 30, 45 and 60 degrees,
several runs each), plus silo runs at other orifice widths for the flow
rate, and the ``void`` backend on the silo for the diffusion contrast:

1. fields on ``1.6 d`` cells (:func:`granflow.tracks.to_field`), averaged
   over runs (:func:`granflow.tracks.ensemble_mean`);
2. the profiles ``v(x)`` at ``z1 = 9.1 d`` and ``z2 = 29.1 d`` (linear
   interpolation between the two neighbouring cell rows, since the cell
   rows of a grid starting at ``z = 0`` are at ``0.8 d + 1.6 d k``), ``b``
   fitted at each with the Kinematic Model (:func:`granflow.fit_b`) and
   ``z2`` predicted from the fit at ``z1`` (:func:`granflow.predict`);
3. ``<x^2>_v(z)`` and ``b`` from its slope (:func:`~granflow.metrics.b_from_variance`);
4. local ``b`` against ``v/v*`` (:func:`~granflow.metrics.phi_estimate`);
5. the flow rate against ``W`` with the Beverloo fit and against the hopper
   angle (:func:`~granflow.metrics.flow_rate`, :func:`~granflow.metrics.beverloo_fit`);
6. particle diffusion in the plug region, Peclet numbers and ``w = b_p / b``
   (:func:`granflow.tracks.diffusion`, :func:`granflow.tracks.peclet`), for
   spots and for voids.

What is an input and what is measured
-------------------------------------
The synthetic experiment's flow rate, and how it depends on ``W`` and on the
angle, is imposed (:func:`granflow.scenes.beverloo_flow_rate`), and so are
the spot model's ``b``, ``w`` and ``r_s`` (and the void model's ``b``).
Measuring them back is a check of the measurement pipeline, never a
prediction; the summary table marks every row accordingly
(:data:`STATUS`).

The simulations run in worker processes (``StudyConfig.workers``, two on
the 2-core development machine); everything else runs in the calling process.
:func:`write_report` turns the :class:`StudyResult` into ``report.md`` and PNG
figures.

The modules, in the order they depend on each other:

=============  ===============================================================
``config``     :class:`StudyConfig`, :data:`FULL`, :data:`QUICK`, :data:`TINY`,
               :class:`StudyResult`, :data:`STATUS`
``running``    the simulation tasks, their worker processes, thinned tracks,
               the stage lines and live progress
``analysis``   fits, ``b`` from the variance, local ``b``, flow rates, Peclet
``summary``    the summary table and ``summary.csv``
``dem``        the opt-in DEM section (:func:`run_dem`)
``archive``    the netCDF archives
``figures``    the PNG figures
``report``     ``report.md`` (:func:`write_report`, :func:`markdown_table`)
``pipeline``   :func:`run_study`
=============  ===============================================================
"""

from granflow.workflows.study.config import (
    D_GRAIN,
    FULL,
    QUICK,
    STATUS,
    TINY,
    StudyConfig,
    StudyResult,
    config_dict,
)
from granflow.workflows.study.dem import DEM_SETTINGS, dem_b_trend, run_dem
from granflow.workflows.study.pipeline import run_study
from granflow.workflows.study.report import DEM_SECTION, SECTIONS, markdown_table, write_report

__all__ = [
    "D_GRAIN",
    "DEM_SECTION",
    "DEM_SETTINGS",
    "FULL",
    "QUICK",
    "SECTIONS",
    "STATUS",
    "TINY",
    "StudyConfig",
    "StudyResult",
    "config_dict",
    "dem_b_trend",
    "markdown_table",
    "run_dem",
    "run_study",
    "write_report",
]
