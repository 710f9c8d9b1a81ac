"""The study's configuration and result: :class:`StudyConfig`, its presets, :class:`StudyResult`.

:data:`FULL` is ``granflow study``, :data:`QUICK` is ``granflow study --quick`` and
:data:`TINY` is for the test suite; :data:`STATUS` labels the rows of the
summary table (what was imposed on the synthetic experiment, what measured).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import xarray as xr

__all__ = ["FULL", "QUICK", "STATUS", "TINY", "StudyConfig", "StudyResult", "config_dict"]

#: Row status labels of the summary table.
STATUS: dict[str, str] = {
    "input": "input (imposed)",
    "check": "measured; recovers an input (pipeline check)",
    "measured": "measured",
    "n/a": "not applicable",
}

D_GRAIN = 3.0e-3  # the paper's grain diameter (m), as in granflow.scenes.CHOI2005


@dataclass(frozen=True)
class StudyConfig:
    """How much simulation the study runs (physical times in s, lengths in m).

    Parameters
    ----------
    name : str
        Label recorded in the report.
    runs : int
        Independent runs of each main geometry (silo and hoppers).
    duration, warmup : float
        Recorded and warm-up physical time per run of the main geometries (s).
    flow_orifices : tuple of float
        Silo orifice widths of the flow-rate series (m); the main silo width
        (16 mm) is reused from the main runs.
    flow_runs : int
        Runs per extra flow-rate width.
    flow_duration : float
        Recorded time per flow-rate run (s) (warm-up as ``warmup``).
    angles : tuple of float
        Hopper angles (degrees from the horizontal).
    void_duration, void_warmup : float
        Recorded and warm-up time of the void run (s).
    workers : int
        Simulation worker processes; 1 runs everything in this process.
    frame_rate : float
        Frames per second (the paper's camera: 125).
    max_track_elements : int
        Largest ``run x particle x time`` stored per tracks archive; larger
        tracks are thinned to every k-th particle (recorded in the file).
    short_windows : bool
        Record the hoppers and the flow-rate silos only up to the rows the
        study reads (``max(64 d, z_t + 16 d)``, ``z_t`` the funnel top; the
        flow-rate silos, read for Q only, ``32 d``), so the spot backend packs
        and drains a column 12.5 d above that instead of 179 d; the main spot
        silo records up to 161.6 d, one row above its plug region (100-160 d,
        the particle diffusion), the void silo the paper's 50 cm (166.7 d).
        ``False``: every scene records the 50 cm window.
    """

    name: str = "full"
    runs: int = 3
    duration: float = 0.7
    warmup: float = 0.1
    flow_orifices: tuple[float, ...] = (0.012, 0.016, 0.020, 0.024)
    flow_runs: int = 1
    flow_duration: float = 0.5
    angles: tuple[float, ...] = (30.0, 45.0, 60.0)
    void_duration: float = 4.0
    void_warmup: float = 0.5
    workers: int = 2
    frame_rate: float = 125.0
    max_track_elements: int = 2_500_000
    short_windows: bool = True


#: The default study (about 7-8 minutes on 2 cores).
FULL = StudyConfig()
#: ``--quick``: one run per geometry, short records (under a minute on 2 cores).
QUICK = StudyConfig(name="quick", runs=1, duration=0.1, warmup=0.02, flow_duration=0.05,
                    void_duration=1.0, void_warmup=0.1)
#: For the test suite: the shortest records that still exercise every stage.
TINY = StudyConfig(name="tiny", runs=1, duration=0.04, warmup=0.0, flow_duration=0.03,
                   void_duration=0.1, void_warmup=0.0, workers=1,
                   max_track_elements=200_000)


@dataclass
class StudyResult:
    """Everything :func:`run_study` produced.

    Attributes
    ----------
    outdir : Path
        The output folder.
    config : StudyConfig
        The configuration run.
    seed : int
        The study's seed (each simulation's own seed is in its dataset).
    datasets : dict of str to Dataset
        Granflow field and tracks datasets by name (archived with
        :func:`granflow.to_netcdf`).
    results : dict of str to Dataset
        Derived results (fits, variance fits, local-b tables, flow rates,
        Beverloo fits, diffusion and Peclet results), archived as plain CF
        netCDF under ``results/``.
    summary : list of dict
        The summary table: ``quantity``, ``paper``, ``granflow``, ``status``
        (a value of :data:`STATUS`), ``note``.
    paths : dict of str to Path
        Every file written, by name.
    timings : dict of str to float
        Wall time of each stage (s).
    cpu : dict of str to float
        CPU time of each stage (s; a simulation's own process), beside ``timings``.
    inputs : dict of str to float
        The synthetic experiment's imposed parameters.
    """

    outdir: Path
    config: StudyConfig
    seed: int
    datasets: dict[str, xr.Dataset] = field(default_factory=dict)
    results: dict[str, xr.Dataset] = field(default_factory=dict)
    summary: list[dict[str, str]] = field(default_factory=list)
    paths: dict[str, Path] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    cpu: dict[str, float] = field(default_factory=dict)
    inputs: dict[str, Any] = field(default_factory=dict)
    geometries: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: The DEM section (``granflow study --dem``): measured numbers, or ``{"skipped": why}``.
    dem: dict[str, Any] = field(default_factory=dict)
    #: The pipeline checks (``verdicts.Check``) behind the
    #: summary's check rows, each with its criterion and verdict.
    checks: list[Any] = field(default_factory=list)
    #: Warnings raised in each simulation task (recorded there, listed in the report).
    warnings: dict[str, list[str]] = field(default_factory=dict)

    @property
    def failed_checks(self) -> list[Any]:
        """The checks that failed."""
        return [c for c in self.checks if not c.passed]

    def summary_frame(self) -> Any:
        """The summary table as a :class:`pandas.DataFrame`."""
        import pandas as pd

        return pd.DataFrame(self.summary)


def config_dict(cfg: StudyConfig) -> dict[str, Any]:
    """``cfg`` as a plain dict (for the report)."""
    return asdict(cfg)
