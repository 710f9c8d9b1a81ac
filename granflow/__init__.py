"""granflow: dense granular drainage in silos and hoppers.

One labelled xarray data model for experiments and simulations, model
backends registered through pluggy, shared comparison metrics, an xarray
accessor (``ds.granflow``) and CF-compliant netCDF archives.

Layout
------
The package is built in layers; a module imports only from its own layer
and the layers before it, never from a later one and never from this
package root (``tests/test_architecture.py`` walks every import)::

    granflow/exceptions.py   the error tree (and _version.py)
    granflow/core/           data model: geometry, scene, presets, schema and
                             validation, dataset constructors, provenance,
                             closures, netCDF io, env flags, progress
    granflow/plugin/         plugin host: hook specs, registry, manager,
                             ModelBackend/ParameterSpec, solve/models, planner
    granflow/numerics/       the PUBLIC backend toolkit: channel grids,
                             tridiagonal kernels, range checks, packing,
                             deposition, particle helpers
    granflow/analysis/       metrics, compare, fitting, tracks, diffusion,
                             linking, readers (ingest); built-in metrics
    granflow/viz/            figures
    granflow/workflows/      the paper study, sweeps, benchmarks runner
                             (and granflow/testing/: conformance suite,
                             hypothesis strategies)
    granflow/cli/, accessor.py   the command line and ``ds.granflow``

Backends (``plugins/granflow_*`` and third-party ones) import only
:mod:`granflow`, its public namespaces (``granflow.scenes``,
``granflow.closures``, ``granflow.metrics``, ``granflow.tracks``, ...),
:mod:`granflow.numerics` and :mod:`granflow.testing`.
"""

from __future__ import annotations

from granflow import _aliases
from granflow import accessor as _accessor  # registers ds.granflow
from granflow._version import __version__
from granflow.analysis import ingest, linking, metrics, tracks
from granflow.analysis.compare import compare
from granflow.analysis.fitting import fit_b, predict
from granflow.analysis.ingest import tracks_from_arrays, tracks_from_dataframe, tracks_to_dataframe
from granflow.analysis.linking import link
from granflow.analysis.readers import read_lammps_dump, read_piv
from granflow.core import closures
from granflow.core import presets as scenes
from granflow.core._files import FileWriteError
from granflow.core.closures import Closure
from granflow.core.geometry import Geometry, Hopper, Silo
from granflow.core.io import open_dataset, to_netcdf
from granflow.core.scene import OBSERVABLES, Scene
from granflow.core.schema import field_dataset, tracks_dataset, validate
from granflow.core.units import to_si
from granflow.exceptions import (
    ConvergenceError,
    FitError,
    GranflowError,
    GranflowPluginWarning,
    GranflowWarning,
    MetricNotFoundError,
    ModelNotFoundError,
    ParameterError,
    PluginConflictError,
    PluginError,
    SceneError,
    SchemaError,
    SweepError,
    ToleranceError,
)
from granflow.plugin._hooks import hookimpl
from granflow.plugin.backend import Estimate, ModelBackend, ParameterSpec
from granflow.plugin.manager import refresh_models
from granflow.plugin.registry import MetricRegistry, ModelRegistry
from granflow.plugin.solve import models, solve
from granflow.viz import fields as plots
from granflow.viz import tracks as plots_tracks
from granflow.workflows.sweep import sweep

_aliases.install()

#: Public classes report ``granflow.<Name>`` in reprs, docs and pickles.
for _cls in (Closure, ConvergenceError, Estimate, FileWriteError, FitError, Geometry,
             GranflowError,
             GranflowPluginWarning, GranflowWarning, Hopper, MetricNotFoundError,
             MetricRegistry, ModelBackend, ModelNotFoundError, ModelRegistry, ParameterError,
             ParameterSpec, PluginConflictError, PluginError, Scene, SceneError, SchemaError,
             Silo, SweepError, ToleranceError):
    _cls.__module__ = "granflow"
del _cls


def __getattr__(name: str) -> object:
    """Old module paths as attributes (``granflow.schema``): see :mod:`granflow._aliases`."""
    import importlib

    from granflow._aliases import ALIASES

    if f"granflow.{name}" in ALIASES:
        return importlib.import_module(f"granflow.{name}")
    msg = f"module 'granflow' has no attribute {name!r}"
    raise AttributeError(msg)

del _accessor, _aliases

__all__ = [
    "OBSERVABLES",
    "Closure",
    "ConvergenceError",
    "Estimate",
    "FileWriteError",
    "FitError",
    "Geometry",
    "GranflowError",
    "GranflowPluginWarning",
    "GranflowWarning",
    "Hopper",
    "MetricNotFoundError",
    "MetricRegistry",
    "ModelBackend",
    "ModelNotFoundError",
    "ModelRegistry",
    "ParameterError",
    "ParameterSpec",
    "PluginConflictError",
    "PluginError",
    "Scene",
    "SceneError",
    "SchemaError",
    "SweepError",
    "Silo",
    "ToleranceError",
    "__version__",
    "closures",
    "compare",
    "field_dataset",
    "fit_b",
    "hookimpl",
    "ingest",
    "link",
    "linking",
    "metrics",
    "models",
    "open_dataset",
    "plots",
    "plots_tracks",
    "predict",
    "read_lammps_dump",
    "read_piv",
    "refresh_models",
    "scenes",
    "solve",
    "sweep",
    "to_netcdf",
    "to_si",
    "tracks",
    "tracks_dataset",
    "tracks_from_arrays",
    "tracks_from_dataframe",
    "tracks_to_dataframe",
    "validate",
]
