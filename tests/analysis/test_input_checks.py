"""The analysis layer's scalar input checks, all on ``granflow.core._validate.check_positive``.

Each keeps its error class and its message (the parameter, the value, what is
allowed, the default where there is one).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from granflow.analysis._binning import check_cell
from granflow.analysis._ingest_checks import check_tolerance, positive
from granflow.analysis._peclet import _check_b, _check_band
from granflow.exceptions import ParameterError, SchemaError

D = 3e-3
BAD = ["a", True, math.nan, math.inf, -1.0, 0.0]


def test_check_cell() -> None:
    assert check_cell(None, D) == pytest.approx(1.6 * D, rel=1e-15)
    assert check_cell(np.float32(0.5), D) == 0.5
    assert check_cell(xr.DataArray(0.01), D) == 0.01
    for value in BAD:
        with pytest.raises(SchemaError) as info:
            check_cell(value, D)  # type: ignore[arg-type]
        assert str(info.value) == (f"cell must be a cell size > 0 m (default 1.6 d = "
                                   f"{1.6 * D!r} m), got {value!r}")


def test_check_b_and_alpha_band() -> None:
    assert _check_b(None) is None
    assert _check_b(np.array(2e-3)) == 2e-3
    for value in BAD:
        with pytest.raises(SchemaError, match=r"^b must be a diffusion length > 0 m, got "):
            _check_b(value)
    assert _check_band(0.2) == 0.2
    for value in [*BAD, 1.0]:
        with pytest.raises(ParameterError, match=r"^alpha_band must be a number in \(0, 1\) "
                                                 r"\(default 0.1\), got "):
            _check_band(value)


def test_check_tolerance_allows_zero() -> None:
    assert check_tolerance(None, D) == 0.5 * D
    assert check_tolerance(0, D) == 0.0
    assert check_tolerance("0.002", D) == 0.002
    for value in ["a", True, math.nan, math.inf, -1.0]:
        with pytest.raises(ParameterError) as info:
            check_tolerance(value, D)
        assert str(info.value) == (
            "tolerance must be a finite number >= 0 m (the distance a position may lie outside "
            f"the container; default d/2 = {0.5 * D!r} m), got {value!r}")


def test_positive_calibration_values() -> None:
    assert positive("frame_rate", 125, "frames per second") == 125.0
    for value in [*BAD, None]:
        with pytest.raises(SchemaError, match=r"^frame_rate must be a finite number > 0 frames "
                                              r"per second, got "):
            positive("frame_rate", value, "frames per second")
