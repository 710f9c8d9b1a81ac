"""granflow: dense granular drainage in silos and hoppers.

One labelled xarray data model for experiments and simulations, model
backends registered through pluggy, shared comparison metrics, an xarray
accessor (``ds.granflow``) and CF-compliant netCDF archives.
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
from granflow.core import closures
from granflow.core import presets as scenes
from granflow.core.closures import Closure
from granflow.core.geometry import Geometry, Hopper, Silo
from granflow.core.io import open_dataset, to_netcdf
from granflow.core.scene import OBSERVABLES, Scene
from granflow.core.schema import field_dataset, tracks_dataset, validate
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
for _cls in (Closure, ConvergenceError, Estimate, FitError, Geometry, GranflowError,
             GranflowPluginWarning, GranflowWarning, Hopper, MetricNotFoundError,
             MetricRegistry, ModelBackend, ModelNotFoundError, ModelRegistry, ParameterError,
             ParameterSpec, PluginConflictError, PluginError, Scene, SceneError, SchemaError,
             Silo, SweepError, ToleranceError):
    _cls.__module__ = "granflow"
del _cls

del _accessor, _aliases

__all__ = [
    "OBSERVABLES",
    "Closure",
    "ConvergenceError",
    "Estimate",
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
    "refresh_models",
    "scenes",
    "solve",
    "sweep",
    "to_netcdf",
    "tracks",
    "tracks_dataset",
    "tracks_from_arrays",
    "tracks_from_dataframe",
    "tracks_to_dataframe",
    "validate",
]
