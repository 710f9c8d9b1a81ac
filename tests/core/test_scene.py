from __future__ import annotations

import math

import numpy as np
import pytest

import granflow
from granflow import Hopper, Scene, SceneError, Silo
from granflow.core.presets import CHOI2005, beverloo_flow_rate, choi2005

SILO = Silo(0.2, 0.016, 0.9, depth=0.025)


def test_choi2005_presets_carry_the_paper_numbers():
    silo = choi2005()
    d = silo.grain_diameter
    assert d == 0.003
    assert silo.geometry.width / d == pytest.approx(66.67, rel=1e-3)
    assert silo.geometry.height / d == pytest.approx(300)
    assert silo.heights == pytest.approx((9.1 * d, 29.1 * d))
    assert silo.window == (-0.1, 0.1, 0.0, 0.5)
    for angle in (30, 45, 60):
        hopper = choi2005("hopper", angle=angle)
        assert isinstance(hopper.geometry, Hopper)
        assert hopper.geometry.orifice == 0.018
        assert hopper.geometry.angle == angle
    with pytest.raises(SceneError, match="kind must be"):
        choi2005("cone")


def test_preset_flow_rate_follows_the_documented_beverloo_stand_in():
    d = CHOI2005["grain_diameter"]
    q = [beverloo_flow_rate(w, d) for w in (0.012, 0.016, 0.020, 0.024)]
    slopes = np.diff(np.log(q)) / np.diff(np.log(np.array([12, 16, 20, 24]) / 3 - 0.94))
    np.testing.assert_allclose(slopes, 1.5)
    assert (beverloo_flow_rate(0.018, d, 60) / beverloo_flow_rate(0.018, d, 0)
            == pytest.approx(1.33))
    assert choi2005().flow_rate == pytest.approx(beverloo_flow_rate(0.016, d))


def test_defaults_and_derived_quantities():
    scene = Scene(SILO, 0.003, 1e-4)
    assert scene.observables == ("velocity",)
    assert scene.tol == 1e-3
    assert scene.window_or_container == (-0.1, 0.1, 0.0, 0.9)
    assert scene.top == 0.9
    assert scene.plug_speed == pytest.approx(1e-4 / 0.2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"grain_diameter": 0.0}, "grain_diameter must be > 0"),
        ({"grain_diameter": math.nan}, "grain_diameter must be finite"),
        ({"grain_diameter": 0.02}, r"grain_diameter must be <= the orifice width"),
        ({"flow_rate": -1.0}, "flow_rate must be > 0"),
        ({"flow_rate": math.inf}, "flow_rate must be finite"),
        ({"tol": 0.0}, r"tol must be in \(0, 1\)"),
        ({"tol": 1.0}, r"tol must be in \(0, 1\)"),
        ({"tol": math.nan}, "tol must be finite"),
        ({"heights": [0.1, 0.05]}, "heights must be strictly increasing"),
        ({"heights": [0.1, 0.1]}, "heights must be strictly increasing"),
        ({"heights": [-0.01]}, r"heights\[0\] must be in \[0, H"),
        ({"heights": [0.5, 1.0]}, r"heights\[1\] must be in \[0, H"),
        ({"heights": []}, "heights must not be empty"),
        ({"heights": [math.nan]}, r"heights\[0\] must be finite"),
        ({"heights": "high"}, "heights must be a sequence"),
        ({"observables": ("velocity", "pressure")}, "unknown observable 'pressure'"),
        ({"observables": ()}, "observables must not be empty"),
        ({"window": (0.0, 0.1, 0.0)}, "window must have 4 values"),
        ({"window": (-0.2, 0.1, 0.0, 0.5)}, "window x range"),
        ({"window": (-0.1, 0.1, 0.5, 0.2)}, "window z range"),
        ({"geometry": "silo"}, "geometry must be a granflow.Silo or granflow.Hopper"),
    ],
)
def test_bad_scene_values(kwargs, match):
    args = {"geometry": SILO, "grain_diameter": 0.003, "flow_rate": 1e-4, **kwargs}
    with pytest.raises(SceneError, match=match):
        Scene(**args)


SCENES = [
    Scene(SILO, 0.003, 1e-4),
    choi2005(),
    choi2005("hopper", angle=60, observables=("velocity", "stream_function"), tol=1e-5),
    Scene(Silo(0.1, 0.01, 0.3, orifice_center=-0.02), 0.002, 3.3e-5, heights=(0.0, 0.1),
          window=(-0.05, 0.04, 0.0, 0.2), observables=("tracks", "diffusion")),
]


@pytest.mark.parametrize("scene", SCENES)
def test_scene_round_trips_through_attrs(scene):
    assert Scene.from_attrs(scene.to_attrs()) == scene


@pytest.mark.parametrize("scene", SCENES)
def test_scene_round_trips_through_toml(scene, tmp_path):
    path = scene.to_toml(tmp_path / "scene.toml")
    assert Scene.from_toml(path) == scene


def test_scene_attrs_are_netcdf_safe():
    for value in choi2005().to_attrs().values():
        assert isinstance(value, str | float | int | np.ndarray)


def test_from_attrs_without_scene_says_how_to_fix():
    with pytest.raises(SceneError, match=r"missing attribute\(s\) scene_geometry.*scene.to_attrs"):
        Scene.from_attrs({})


def test_toml_errors_name_the_key_and_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(
        'grain_diameter = 0.003\nflow_rate = 1e-4\ncolour = "red"\n\n[geometry]\n'
        'kind = "silo"\nwidth = 0.2\norifice = 0.016\nheight = 0.9\n'
    )
    with pytest.raises(SceneError, match=r"bad.toml, line 3 \(colour\).*unknown scene key"):
        Scene.from_toml(path)
    path.write_text(
        'grain_diameter = 0.003\nflow_rate = 1e-4\n\n[geometry]\n'
        'kind = "silo"\nwidth = 0.2\norifice = 0.016\nheight = -0.9\n'
    )
    with pytest.raises(SceneError, match=r"line 8 \(height\).*height must be > 0"):
        Scene.from_toml(path)
    path.write_text("grain_diameter = = 3\n")
    with pytest.raises(SceneError, match=r"invalid TOML.*line 1"):
        Scene.from_toml(path)
    with pytest.raises(SceneError, match="cannot read scene file"):
        Scene.from_toml(tmp_path / "missing.toml")
    path.write_text('[geometry]\nkind = "silo"\nwidth = 0.2\norifice = 0.016\nheight = 0.9\n')
    with pytest.raises(SceneError, match="missing the required key 'grain_diameter'"):
        Scene.from_toml(path)


def test_replace_validates():
    scene = choi2005()
    assert scene.replace(tol=1e-6).tol == 1e-6
    with pytest.raises(SceneError, match="tol must be"):
        scene.replace(tol=2.0)
    with pytest.raises(SceneError, match="unknown scene field"):
        scene.replace(colour="red")


def test_public_names():
    assert granflow.Scene is Scene
    assert granflow.scenes.choi2005 is choi2005
