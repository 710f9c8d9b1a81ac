"""The ``.granflow`` dataset accessor: thin wrappers over granflow's functions."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import xarray as xr

__all__ = ["GranflowAccessor"]


@xr.register_dataset_accessor("granflow")
class GranflowAccessor:
    """granflow methods on a field or tracks dataset (``ds.granflow``)."""

    def __init__(self, ds: xr.Dataset) -> None:
        self._ds = ds

    @property
    def kind(self) -> str | None:
        """``"field"``, ``"tracks"`` or ``None`` for a non-granflow dataset."""
        return self._ds.attrs.get("granflow_kind")

    def validate(self) -> xr.Dataset:
        """Check the data model (:func:`granflow.validate`); returns the dataset."""
        from granflow.core.schema import validate

        return validate(self._ds)

    def scene(self):  # type: ignore[no-untyped-def]
        """The :class:`granflow.Scene` stored in the attributes."""
        from granflow.core.scene import Scene

        return Scene.from_attrs(self._ds.attrs)

    def to_netcdf(self, path: str | os.PathLike[str]) -> Path:
        """Write a CF netCDF archive atomically (:func:`granflow.to_netcdf`)."""
        from granflow.core.io import to_netcdf

        return to_netcdf(self._ds, path)

    def flux(self) -> xr.DataArray:
        """``integral v dx`` per height (:func:`granflow.metrics.flux`)."""
        from granflow.analysis.metrics import flux

        return flux(self._ds)

    def variance(self) -> xr.DataArray:
        """``<x^2>_v(z)`` (:func:`granflow.metrics.variance`)."""
        from granflow.analysis.metrics import variance

        return variance(self._ds)

    def fit_b(
        self, z: Any = None, *, model: str = "kinematic", joint: bool = False,
        bounds: tuple[float, float] | None = None, **fixed_params: Any,
    ) -> xr.Dataset:
        """Fit a model's parameter per height (:func:`granflow.fit_b`)."""
        from granflow.analysis.fitting import fit_b

        return fit_b(self._ds, z, model=model, joint=joint, bounds=bounds, **fixed_params)

    def predict(self, z_from: float, z_to: float, *, model: str = "kinematic",
                **kwargs: Any) -> xr.Dataset:
        """Profile at ``z_to`` with the parameter fitted at ``z_from``.

        See :func:`granflow.predict`.
        """
        from granflow.analysis.fitting import predict

        return predict(self._ds, z_from, z_to, model=model, **kwargs)

    def b_from_variance(self, z_max: float) -> xr.Dataset:
        """B from the slope of ``<x^2>_v`` (:func:`granflow.metrics.b_from_variance`)."""
        from granflow.analysis.metrics import b_from_variance

        return b_from_variance(self._ds, z_max)

    def local_b(self, threshold: float = 0.05) -> xr.DataArray:
        """``u / (dv/dx)`` per cell (:func:`granflow.metrics.local_b`)."""
        from granflow.analysis.metrics import local_b

        return local_b(self._ds, threshold)

    def phi_estimate(self, bins: Any = 10, **kwargs: Any) -> xr.Dataset:
        """Binned local b against ``v/v*`` (:func:`granflow.metrics.phi_estimate`)."""
        from granflow.analysis.metrics import phi_estimate

        return phi_estimate(self._ds, bins, **kwargs)

    def flow_rate(self, rows: int | None = None) -> xr.Dataset:
        """``Q`` and ``v*`` from the steady rows of the data (:func:`granflow.metrics.flow_rate`).

        ``rows``: use only the highest ``rows`` rows of the steady region.
        """
        from granflow.analysis.metrics import flow_rate

        return flow_rate(self._ds, rows)

    def shocks(self) -> xr.Dataset:
        """Largest relative jump of ``v`` between neighbours (:func:`granflow.metrics.shocks`)."""
        from granflow.analysis.metrics import shocks

        return shocks(self._ds)

    def compare(self, other: xr.Dataset, *, var: str = "v", z: Any = None) -> xr.Dataset:
        """Per-height errors against another field, optionally at heights ``z`` (m).

        See :func:`granflow.compare`.
        """
        from granflow.analysis.compare import compare

        return compare(self._ds, other, var=var, z=z)

    def plot(self, kind: str = "field", **kwargs: Any) -> Any:
        """A figure: ``kind`` in ``field``, ``profiles``, ``variance``, ``local_b``."""
        from granflow.viz import fields as plots

        kinds = ("field", "profiles", "variance", "local_b")
        if kind not in kinds:
            from granflow.exceptions import ParameterError

            msg = f"plot kind must be one of {', '.join(kinds)}, got {kind!r}"
            raise ParameterError(msg)
        return getattr(plots, f"plot_{kind}")(self._ds, **kwargs)

    # -- tracks (granflow.tracks, granflow.ingest, granflow.plots_tracks) ----------
    def to_field(self, cell: float | None = None) -> xr.Dataset:
        """Bin the tracks into a mean-flow field (:func:`granflow.tracks.to_field`)."""
        from granflow.analysis.tracks import to_field

        return to_field(self._ds, cell)

    def ensemble_mean(self) -> xr.Dataset:
        """Average a per-run field over runs (:func:`granflow.tracks.ensemble_mean`)."""
        from granflow.analysis.tracks import ensemble_mean

        return ensemble_mean(self._ds)

    def diffusion(self, **kwargs: Any) -> xr.Dataset:
        """Random-displacement MSD vs lag and distance fallen.

        See :func:`granflow.tracks.diffusion`.
        """
        from granflow.analysis.tracks import diffusion

        return diffusion(self._ds, **kwargs)

    def peclet(self, *, b: float | None = None, fallen_min: float | None = None,
               alpha_band: float | None = None, **diffusion_kwargs: Any) -> xr.Dataset:
        """Pe, b_p and w (:func:`granflow.tracks.peclet`); on tracks, runs diffusion() first."""
        from granflow.analysis.tracks import diffusion, peclet

        ds = self._ds
        if ds.attrs.get("granflow_result") != "diffusion":
            ds = diffusion(ds, **diffusion_kwargs)
        extra = {} if alpha_band is None else {"alpha_band": alpha_band}
        return peclet(ds, b=b, fallen_min=fallen_min, **extra)

    def to_trackpy(self, **kwargs: Any) -> Any:
        """The tracks as a trackpy DataFrame (:func:`granflow.ingest.tracks_to_dataframe`)."""
        from granflow.analysis.ingest import tracks_to_dataframe

        return tracks_to_dataframe(self._ds, **kwargs)

    def plot_trajectories(self, **kwargs: Any):  # type: ignore[no-untyped-def]
        """Trajectories over the container (:func:`granflow.plots_tracks.plot_trajectories`)."""
        from granflow.viz.tracks import plot_trajectories

        return plot_trajectories(self._ds, **kwargs)

    def plot_msd(self, **kwargs: Any):  # type: ignore[no-untyped-def]
        """MSD vs distance fallen of a diffusion() result.

        See :func:`granflow.plots_tracks.plot_msd`.
        """
        from granflow.viz.tracks import plot_msd

        return plot_msd(self._ds, **kwargs)
