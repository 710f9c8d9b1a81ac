"""The archives pass the IOOS compliance checker's CF 1.10 test with no errors.

The checker runs offline (the CF standard-name table ships with it) and takes
well under a second per file. Its text report lists high-priority failures
as "Errors" and medium ones as "Warnings"; "no errors" here means every
high-priority (``weight == 3``) result scores full marks. The remaining
warnings are reported, not failed: no ``history`` on non-simulated data, and
the checker guessing that ``x`` (axis X) is a longitude.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import granflow

runner = pytest.importorskip("compliance_checker.runner")

# loading every registered checker imports the deprecated ioos_sos one
pytestmark = pytest.mark.filterwarnings(
    "ignore:The ioos_sos checker is deprecated:DeprecationWarning"
)

CF_TEST = "cf:1.10"


def _results(path: Path) -> list:  # type: ignore[type-arg]
    suite = runner.CheckSuite()
    suite.load_all_available_checkers()
    assert CF_TEST in suite.checkers, sorted(suite.checkers)
    dataset = suite.load_dataset(str(path))
    groups = suite.run_all(dataset, [CF_TEST], skip_checks=[])
    results, errors = groups[CF_TEST]
    assert not errors, f"checker crashed on {path}: {errors}"
    return list(results)


def _failed(results: list, weight: int) -> list[str]:  # type: ignore[type-arg]
    out = []
    for r in results:
        score = r.value
        ok = bool(score) if isinstance(score, bool) else score[0] == score[1]
        if r.weight == weight and not ok:
            out.append(f"{r.name}: {r.msgs}")
    return out


@pytest.fixture
def field(silo_scene: granflow.Scene) -> xr.Dataset:
    x = np.linspace(-0.1, 0.1, 9)
    z = np.linspace(0.0, 0.4, 7)
    v = np.exp(-np.subtract.outer(np.ones(7), x) ** 2)[None, None].repeat(2, 0).repeat(3, 1)
    v[0, 0, 0, 0] = np.nan
    ds = granflow.field_dataset(
        x, z, v, 0.0 * v, run=[0, 1], time=[0.0, 1.0, 2.0], scene=silo_scene,
        psi=0.5 * v, count=np.ones(v.shape, dtype=np.int32),
    )
    ds.attrs.update(granflow_params='{"b": 0.002}', granflow_seed=1, flag=True, options={"a": [1]})
    return ds


def _tracks(scene: granflow.Scene, runs: bool) -> xr.Dataset:
    rng = np.random.default_rng(5)
    shape = (2, 5, 8) if runs else (5, 8)
    x = rng.uniform(-0.1, 0.1, shape)
    x[..., 0, :2] = np.nan
    z = rng.uniform(0.1, 0.5, shape)  # above the 45 deg kink: inside
    z[..., 0, :2] = np.nan
    return granflow.tracks_dataset(
        x, z, np.arange(8) / 125.0, run=[0, 1] if runs else None, scene=scene
    )


def test_field_file_has_no_cf_errors(field: xr.Dataset, tmp_path: Path) -> None:
    results = _results(granflow.to_netcdf(field, tmp_path / "field.nc"))
    assert _failed(results, 3) == []
    names = {r.name for r in results}
    assert ("§4.4 Time Coordinate" in names
            and "§2.5.1. Missing data, valid and actual range of data" in names)


@pytest.mark.parametrize("runs", [False, True], ids=["tracks", "tracks-with-runs"])
def test_tracks_file_has_no_cf_errors(hopper_scene: granflow.Scene, tmp_path: Path,
                                      runs: bool) -> None:
    results = _results(granflow.to_netcdf(_tracks(hopper_scene, runs), tmp_path / "tracks.nc"))
    assert _failed(results, 3) == []
    names = {r.name for r in results}
    # the discrete-sampling-geometry checks ran: featureType valid, cf_role valid
    assert "§9.1 Dataset contains a valid featureType" in names
    assert "§9.5 Coordinates and metadata" in names


def test_only_known_warnings(field: xr.Dataset, tmp_path: Path) -> None:
    warnings = _failed(_results(granflow.to_netcdf(field, tmp_path / "f.nc")), 2)
    unexpected = [w for w in warnings if "history" not in w and "longitude" not in w]
    assert unexpected == []
