"""``granflow.core._validate``: the shared finite-number checks and their messages."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from granflow.core._validate import check_positive, check_real
from granflow.exceptions import ParameterError, SceneError, SchemaError


def test_check_real_default_messages_name_the_parameter_and_the_value() -> None:
    assert check_real("width", 3) == 3.0 and isinstance(check_real("width", 3), float)
    with pytest.raises(SceneError, match=r"^width must be a real number, got 'a' of type str$"):
        check_real("width", "a")
    with pytest.raises(SceneError, match=r"^width must be a real number, got True of type bool$"):
        check_real("width", True)
    with pytest.raises(SceneError, match=r"^width must be finite, got nan$"):
        check_real("width", math.nan)
    with pytest.raises(SceneError, match=r"^width must be finite, got 1000.*\.\.\.\(huge\)$"):
        check_real("width", 10**400)  # beyond the float range: not an OverflowError


def test_check_positive_default_messages_and_allow_zero() -> None:
    assert check_positive("flow_rate", np.float32(0.5), units="m2 s-1") == 0.5
    with pytest.raises(SceneError, match=r"^flow_rate must be > 0 m2 s-1, got 0.0$"):
        check_positive("flow_rate", 0.0, units="m2 s-1")
    assert check_positive("gap", 0.0, allow_zero=True) == 0.0
    with pytest.raises(SceneError, match=r"^gap must be >= 0 m, got -1.0$"):
        check_positive("gap", -1.0, allow_zero=True)


@pytest.mark.parametrize("value", ["a", None, True, np.True_, math.nan, -math.inf, -1.0, 0.0,
                                   [1.0, 2.0], 10**400])
def test_allowed_gives_one_message_in_the_callers_words(value: object) -> None:
    with pytest.raises(ParameterError) as info:
        check_positive("cell", value, error=ParameterError, coerce=True,
                       allowed="a cell size > 0 m (default 4.8 mm)")
    msg = str(info.value)
    assert msg.startswith("cell must be a cell size > 0 m (default 4.8 mm), got ")
    assert len(msg) < 120  # a huge value is cut short


def test_coerce_accepts_what_float_converts_but_never_a_bool() -> None:
    for value in (np.array(2.5), xr.DataArray(2.5), "2.5", np.float64(2.5)):
        assert check_positive("b", value, error=SchemaError, coerce=True) == 2.5
    with pytest.raises(SchemaError, match="b must be a real number"):
        check_positive("b", np.array(2.5), error=SchemaError)  # not a Real without coerce
    with pytest.raises(SchemaError, match="b must be a real number"):
        check_positive("b", np.True_, error=SchemaError, coerce=True)
    with pytest.raises(SchemaError, match=r"b must be finite, got 'inf'"):
        check_positive("b", "inf", error=SchemaError, coerce=True)
