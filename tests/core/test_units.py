"""Unit conversion to SI (granflow.core.units): d, tau, frames, pixels and CF strings."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import granflow
from granflow.core.units import G, apply_units, scale_to_si, to_si

D = 3e-3
EPS = np.finfo(float).eps


@pytest.mark.parametrize(
    ("unit", "si", "kw", "factor"),
    [
        ("d", "m", {"grain_diameter": D}, D),
        ("tau", "s", {"grain_diameter": D}, math.sqrt(D / G)),
        ("tau", "s", {"grain_diameter": D, "g": 1.62}, math.sqrt(D / 1.62)),
        ("d tau-1", "m s-1", {"grain_diameter": D}, math.sqrt(D * G)),
        ("d2 tau-1", "m2 s-1", {"grain_diameter": D}, D**2 / math.sqrt(D / G)),
        ("d^2/tau", "m2 s-1", {"grain_diameter": D}, D**2 / math.sqrt(D / G)),
        ("frame", "s", {"frame_rate": 125.0}, 1 / 125.0),
        ("px", "m", {"pixel_size": 3e-3 / 7.7}, 3e-3 / 7.7),
        ("px frame-1", "m s-1", {"pixel_size": 1e-4, "frame_rate": 500.0}, 0.05),
        ("mm/frame", "m s-1", {"frame_rate": 100.0}, 0.1),
        ("mm", "m", {}, 1e-3),
        ("cm s-1", "m s-1", {}, 1e-2),
        ("mm.s-1", "m s-1", {}, 1e-3),
        ("um", "m", {}, 1e-6),
        ("ms", "s", {}, 1e-3),
        ("m", "m", {}, 1.0),
    ],
)
def test_factors(unit, si, kw, factor):
    # cf-units composes a few products and powers: a few ulp of round-off
    assert scale_to_si(unit, si, **kw) == pytest.approx(factor, rel=16 * EPS)


def test_d_is_the_grain_diameter_not_a_day():
    with pytest.raises(granflow.SchemaError, match="'d' cannot be converted to 's'"):
        scale_to_si("d", "s", grain_diameter=D)
    assert scale_to_si("day", "s") == 86400.0


@pytest.mark.parametrize("dtype", [np.float32, np.int32, np.int64, np.float64])
def test_to_si_promotes_to_float64(dtype):
    values = np.array([0, 1, 7, 250], dtype=dtype)
    out = to_si(values, "d", "m", grain_diameter=D)
    assert out.dtype == np.float64
    # the promotion is exact, so the only error is the one multiplication
    np.testing.assert_allclose(out, values.astype(np.float64) * D, rtol=EPS, atol=0)


def test_float32_tau_times_stay_uniform():
    frames = np.arange(2000, dtype=np.float32) * np.float32(0.5)  # every 0.5 tau, float32
    t = to_si(frames, "tau", "s", grain_diameter=D)
    step = 0.5 * math.sqrt(D / G)
    # float32 multiples of 0.5 are exact: uniform to float64 round-off
    np.testing.assert_allclose(np.diff(t), step, rtol=4096 * EPS)


@pytest.mark.parametrize(
    ("unit", "si", "kw", "match"),
    [
        ("px", "m", {}, "unit 'px' is one pixel .* no pixel_size was given"),
        ("frame", "s", {}, "no frame_rate was given"),
        ("tau", "s", {}, "no grain_diameter was given"),
        ("d", "m", {"grain_diameter": -1.0}, r"grain_diameter must be a finite number > 0"),
        ("d", "m", {"grain_diameter": math.nan}, r"grain_diameter must be"),
        ("frame", "s", {"frame_rate": True}, r"frame_rate must be"),
        ("tau", "s", {"grain_diameter": D, "g": 0.0}, r"g must be"),
        ("zz", "m", {}, "cannot parse 'zz'"),
        ("kg", "m", {}, "'kg' cannot be converted to 'm'"),
        ("degC", "K", {}, "has an offset"),
        ("", "m", {}, "must be a unit string"),
        (3, "m", {}, "must be a unit string"),
    ],
)
def test_bad_units(unit, si, kw, match):
    with pytest.raises(granflow.SchemaError, match=match):
        scale_to_si(unit, si, **kw)


def test_to_si_refuses_non_numbers():
    with pytest.raises(granflow.SchemaError, match="must be numeric"):
        to_si(np.array(["a"]), "mm", "m")


def test_apply_units_groups_names_and_calibration():
    arrays = {"x": np.ones(2, dtype=np.float32), "z": np.ones(2), "time": np.arange(2),
              "v": np.ones(2), "count": np.ones(2, dtype=int)}
    si = {"x": "m", "z": "m", "time": "s", "v": "m s-1"}
    units = {"length": "d", "z": "mm", "time": "frame", "velocity": "px frame-1",
             "frame_rate": 50, "pixel_size": 2e-5}
    out, original, cal = apply_units(arrays, si, units, grain_diameter=D)
    assert original == {"x": "d", "z": "mm", "time": "frame", "v": "px frame-1"}
    np.testing.assert_allclose(out["x"], D, rtol=EPS)
    np.testing.assert_allclose(out["z"], 1e-3, rtol=EPS)
    np.testing.assert_allclose(out["time"], [0.0, 0.02], rtol=EPS)
    np.testing.assert_allclose(out["v"], 1e-3, rtol=4 * EPS)
    assert out["count"] is arrays["count"]  # not a converted quantity
    assert cal == {"grain_diameter": D, "frame_rate": 50.0, "pixel_size": 2e-5}
    with pytest.raises(granflow.SchemaError, match=r"unknown key 'lenght'; allowed: \["):
        apply_units(arrays, si, {"lenght": "d"}, grain_diameter=D)
    with pytest.raises(granflow.SchemaError, match=r"units\['x'\] must be a unit string"):
        apply_units(arrays, si, {"x": 3.0}, grain_diameter=D)
    with pytest.raises(granflow.SchemaError, match="units must be a mapping"):
        apply_units(arrays, si, "d", grain_diameter=D)  # type: ignore[arg-type]


def test_field_dataset_in_grain_units_float32():
    scene = granflow.scenes.choi2005()
    d = scene.grain_diameter
    x = np.linspace(-10, 10, 5, dtype=np.float32)
    z = np.array([4, 8], dtype=np.float32)
    v = np.full((2, 5), 0.25, dtype=np.float32)
    v[0, 0] = -0.01  # measured: slightly negative in a stagnant cell
    ds = granflow.field_dataset(x, z, v, scene=scene, v_std=np.full((2, 5), 0.1, np.float32),
                                units={"length": "d", "velocity": "d tau-1"})
    speed = math.sqrt(d * G)
    np.testing.assert_allclose(ds["x"].values, x.astype(float) * d, rtol=EPS)
    np.testing.assert_allclose(ds["v"].values, v.astype(float) * speed, rtol=4 * EPS)
    np.testing.assert_allclose(ds["v_std"].values, 0.1 * speed, rtol=1e-7)  # float32 0.1
    assert ds["v"].dtype == np.float64 and ds["x"].dtype == np.float64
    assert ds["v"].attrs["units"] == "m s-1"
    assert ds["v"].attrs["granflow_original_units"] == "d tau-1"
    assert ds["z"].attrs["granflow_original_units"] == "d"
    assert json.loads(ds.attrs["granflow_unit_calibration"]) == {"grain_diameter": d, "g": G}
    with pytest.raises(granflow.SchemaError, match="no pixel_size was given"):
        granflow.field_dataset(x, z, v, scene=scene, units={"length": "px"})


def test_tracks_from_arrays_in_frames_and_pixels():
    scene = granflow.scenes.choi2005()
    x = np.zeros((1, 3), dtype=np.float32)
    z = np.array([[100, 99, 98]], dtype=np.int32)
    tr = granflow.tracks_from_arrays(
        x, z, np.arange(3, dtype=np.float32), scene=scene,
        units={"length": "px", "time": "frame", "pixel_size": 1e-4, "frame_rate": 125})
    np.testing.assert_allclose(tr["z"].values, z * 1e-4, rtol=EPS)
    np.testing.assert_allclose(tr["time"].values, np.arange(3) / 125, rtol=EPS)
    assert tr["time"].attrs["granflow_original_units"] == "frame"


def test_units_convert_after_a_program_set_the_locale_from_the_environment():
    # Sphinx and IPython call setlocale(LC_ALL, ""); under LANG=C.UTF-8 cf-units'
    # import then failed with locale.Error (it saves the locale with getlocale())
    import subprocess
    import sys

    code = ("import locale; locale.setlocale(locale.LC_ALL, '')\n"
            "before = locale.setlocale(locale.LC_NUMERIC)\n"
            "from granflow.core.units import to_si\n"
            "print(to_si(1.0, 'mm'), locale.setlocale(locale.LC_NUMERIC) == before)\n")
    env = {**__import__("os").environ, "LANG": "C.UTF-8", "LC_ALL": ""}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    factor, kept = proc.stdout.split()
    assert float(factor) == pytest.approx(1e-3, rel=1e-12) and kept == "True"
