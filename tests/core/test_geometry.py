from __future__ import annotations

import math

import numpy as np
import pytest

from granflow import Hopper, SceneError, Silo
from granflow.core.geometry import geometry_from_dict


def test_silo_walls_and_normals():
    silo = Silo(0.2, 0.016, 0.9)
    left, right = silo.walls(np.array([0.0, 0.1, 0.5]))
    np.testing.assert_array_equal(left, -0.1)
    np.testing.assert_array_equal(right, 0.1)
    nl, nr = silo.wall_normals([0.0, 0.3])
    np.testing.assert_array_equal(nl, [[-1, 0], [-1, 0]])
    np.testing.assert_array_equal(nr, [[1, 0], [1, 0]])


@pytest.mark.parametrize("angle", [0.5, 30.0, 45.0, 60.0, 89.9])
def test_hopper_walls_follow_the_funnel_then_the_vertical_walls(angle):
    hopper = Hopper(0.2, 0.018, angle, 0.9)
    zt = hopper.kink_height
    assert zt == pytest.approx(0.5 * (0.2 - 0.018) * math.tan(math.radians(angle)))
    z = np.array([0.0, 0.5 * zt, zt, 2 * zt])
    z = z[z <= 0.9]
    left, right = hopper.walls(z)
    expected = np.minimum(0.2, 0.018 + 2 * z / math.tan(math.radians(angle)))
    np.testing.assert_allclose(right - left, expected)
    np.testing.assert_allclose(left, -right)
    # normals are unit vectors, perpendicular to the wall direction on the funnel
    nl, nr = hopper.wall_normals(z)
    np.testing.assert_allclose(np.hypot(nr[..., 0], nr[..., 1]), 1.0)
    tangent = np.array([1.0 / math.tan(math.radians(angle)), 1.0])
    assert nr[0] @ tangent == pytest.approx(0.0, abs=1e-12)
    assert nl[0][0] < 0 < nr[0][0]
    above = nr[z >= zt]
    np.testing.assert_allclose(above, np.tile([1.0, 0.0], (len(above), 1)))


def test_vertical_channel():
    channel = Hopper(0.2, 0.01, 90, 0.5)
    assert math.isinf(channel.kink_height)
    np.testing.assert_allclose(channel.width_at([0.0, 0.4]), 0.01)


def test_contains():
    hopper = Hopper(0.2, 0.018, 45, 0.9)
    assert hopper.contains(0.0, 0.0)
    assert not hopper.contains(0.05, 0.01)
    assert hopper.contains(0.05, 0.1)
    assert not hopper.contains(0.0, 1.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"width": 0.0}, "width must be > 0"),
        ({"width": -1.0}, "width must be > 0"),
        ({"width": math.nan}, "width must be finite"),
        ({"orifice": math.inf}, "orifice must be finite"),
        ({"orifice": 0.3}, r"orifice must be <= width"),
        ({"height": 0.0}, "height must be > 0"),
        ({"depth": -0.01}, "depth must be > 0"),
        ({"orifice_center": 0.095}, "orifice_center must lie in"),
        ({"width": "wide"}, "width must be a real number"),
    ],
)
def test_bad_silo(kwargs, match):
    args = {"width": 0.2, "orifice": 0.016, "height": 0.9, **kwargs}
    with pytest.raises(SceneError, match=match):
        Silo(**args)


@pytest.mark.parametrize("angle", [0.0, -10.0, 90.0001, math.nan, 180.0])
def test_bad_hopper_angle(angle):
    with pytest.raises(SceneError, match="angle"):
        Hopper(0.2, 0.018, angle, 0.9)


def test_scene_error_is_a_value_error():
    with pytest.raises(ValueError):
        Silo(0.2, 0.3, 0.9)


@pytest.mark.parametrize(
    "geometry",
    [Silo(0.2, 0.016, 0.9, depth=0.025, orifice_center=0.03), Hopper(0.2, 0.018, 30, 0.9)],
)
def test_geometry_dict_round_trip(geometry):
    assert geometry_from_dict(geometry.to_dict()) == geometry


def test_geometry_from_dict_errors():
    with pytest.raises(SceneError, match="kind must be one of"):
        geometry_from_dict({"kind": "cone"})
    with pytest.raises(SceneError, match=r"unknown silo field\(s\) \['angle'\]"):
        geometry_from_dict({"kind": "silo", "width": 1, "orifice": 0.1, "height": 1, "angle": 3})
