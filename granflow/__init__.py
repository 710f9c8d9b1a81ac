"""granflow: dense granular drainage in silos and hoppers.

One labelled xarray data model for experiments and simulations, model
backends registered through pluggy, shared comparison metrics, an xarray
accessor (``ds.granflow``) and CF-compliant netCDF archives.
"""

from __future__ import annotations

from granflow import accessor as _accessor  # registers ds.granflow
from granflow import closures, ingest, linking, metrics, plots, plots_tracks, scenes, tracks
from granflow._hooks import hookimpl
from granflow._version import __version__
from granflow.compare import compare
from granflow.exceptions import (
    ConvergenceError,
    FitError,
    GranflowError,
    GranflowPluginWarning,
    GranflowWarning,
    ModelNotFoundError,
    ParameterError,
    PluginConflictError,
    PluginError,
    SceneError,
    SchemaError,
    ToleranceError,
)
from granflow.fitting import fit_b, predict
from granflow.geometry import Geometry, Hopper, Silo
from granflow.ingest import tracks_from_arrays, tracks_from_dataframe, tracks_to_dataframe
from granflow.io import open_dataset, to_netcdf
from granflow.linking import link
from granflow.model import Estimate, ModelBackend, ParameterSpec
from granflow.plugin_manager import refresh_models
from granflow.scene import OBSERVABLES, Scene
from granflow.schema import field_dataset, tracks_dataset, validate
from granflow.solve import models, solve
from granflow.sweep import SweepError, sweep

del _accessor

__all__ = [
    "OBSERVABLES",
    "ConvergenceError",
    "Estimate",
    "FitError",
    "Geometry",
    "GranflowError",
    "GranflowPluginWarning",
    "GranflowWarning",
    "Hopper",
    "ModelBackend",
    "ModelNotFoundError",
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
