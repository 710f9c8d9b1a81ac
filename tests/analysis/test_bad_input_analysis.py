"""Bad-input catalogue, analysis (accessor methods, metrics, ingestion, linking).

See ``tests/bad_input_helpers.py``: every case must raise a granflow error that
names the cause, under a watchdog (no hang).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from bad_input_helpers import (
    _T,
    _X,
    _Z,
    FIELD_METHODS,
    INF,
    NAN,
    TRACKS_METHODS,
    D,
    _wrong_units_v,
    _wrong_units_x,
    expect,
    tracks_scene,
)

import granflow
import granflow.cli

pytestmark = pytest.mark.usefixtures("watchdog")


# ------------------------------------------------------------------ accessor




def _all_nan(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy(deep=True)
    for name in ("v", "u", "psi"):
        out[name][:] = NAN
    return out


def _empty(ds: xr.Dataset) -> xr.Dataset:
    return ds.isel(z=slice(0, 0))




@pytest.mark.parametrize("method", sorted(FIELD_METHODS))
def test_field_methods_on_tracks_say_which_kind_they_need(tracks: xr.Dataset, method: str) -> None:
    expect(lambda: FIELD_METHODS[method](tracks), "needs a granflow field dataset",
           exc=granflow.SchemaError)


@pytest.mark.parametrize("method", sorted(TRACKS_METHODS))
def test_tracks_methods_on_a_field_say_which_kind_they_need(field: xr.Dataset,
                                                            method: str) -> None:
    expect(lambda: TRACKS_METHODS[method](field), "needs a granflow tracks dataset",
           exc=granflow.SchemaError)


@pytest.mark.parametrize("method", sorted(FIELD_METHODS) + sorted(TRACKS_METHODS))
@pytest.mark.parametrize("ds", [xr.Dataset(), xr.Dataset({"v": ("x", [1.0])})],
                         ids=["empty", "plain"])
def test_methods_on_non_granflow_datasets(ds: xr.Dataset, method: str) -> None:
    call = {**FIELD_METHODS, **TRACKS_METHODS}[method]
    expect(lambda: call(ds), "granflow_kind=None", exc=granflow.SchemaError)


@pytest.mark.parametrize("method", sorted(FIELD_METHODS))
@pytest.mark.parametrize(("mangle", "unit"), [(_wrong_units_v, "cm s-1"), (_wrong_units_x, "mm")],
                         ids=["v-cm-s-1", "x-mm"])
def test_field_methods_reject_wrong_units(field: xr.Dataset, method: str,
                                          mangle: Callable[[xr.Dataset], xr.Dataset],
                                          unit: str) -> None:
    bad = mangle(field)
    expect(lambda: FIELD_METHODS[method](bad), f"units .*{unit}|{unit}.*units",
           exc=granflow.SchemaError)


@pytest.mark.parametrize(("mangle", "unit"), [(_wrong_units_v, "cm s-1"), (_wrong_units_x, "mm")],
                         ids=["v-cm-s-1", "x-mm"])
def test_to_netcdf_rejects_wrong_units(field: xr.Dataset, tmp_path: Path,
                                       mangle: Callable[[xr.Dataset], xr.Dataset],
                                       unit: str) -> None:
    target = tmp_path / "out.nc"
    expect(lambda: mangle(field).granflow.to_netcdf(target), f"units 'm.*got '{unit}'",
           exc=granflow.SchemaError)
    assert list(tmp_path.iterdir()) == []  # no partial file, no temporary file


EMPTY_FIELD_CASES = [
    pytest.param("fit_b", "not a row of the data", id="fit_b"),
    pytest.param("phi_estimate", "found no cell", id="phi_estimate"),
    pytest.param("flow_rate", "empty|no rows|no data", id="flow_rate"),
    pytest.param("compare", "empty|no rows|no data|no common", id="compare"),
    pytest.param("plot", "empty|no rows|no data", id="plot"),
]


@pytest.mark.parametrize(("method", "match"), EMPTY_FIELD_CASES)
def test_field_methods_on_an_empty_field(field: xr.Dataset, method: str, match: str) -> None:
    bad = _empty(field)
    expect(lambda: FIELD_METHODS[method](bad), match, value=False)


ALL_NAN_CASES = [
    pytest.param("fit_b", "no flow", id="fit_b"),
    pytest.param("phi_estimate", "found no cell", id="phi_estimate"),
    pytest.param("variance", "NaN|no flow|no finite", id="variance"),
    pytest.param("flow_rate", "NaN|no flow|no finite", id="flow_rate"),
    pytest.param("compare", "NaN|no flow|no finite", id="compare"),
]


@pytest.mark.parametrize(("method", "match"), ALL_NAN_CASES)
def test_field_methods_on_an_all_nan_field(field: xr.Dataset, method: str, match: str) -> None:
    bad = _all_nan(field)
    expect(lambda: FIELD_METHODS[method](bad), match, value=False)


ACCESSOR_ARG_CASES = [
    pytest.param(lambda ds: ds.granflow.fit_b(z=NAN), "z=nan m is not a row", id="fit_b-z-nan"),
    pytest.param(lambda ds: ds.granflow.fit_b(z=5.0), "z=5.0 m is not a row",
                 id="fit_b-z-outside"),
    pytest.param(lambda ds: ds.granflow.fit_b(z=10 * D, bounds=(-1, 1)), "bounds for 'b'",
                 id="fit_b-bounds-neg"),
    pytest.param(lambda ds: ds.granflow.fit_b(z=10 * D, bounds="ab"), "bounds must be",
                 id="fit_b-bounds-str"),
    pytest.param(lambda ds: ds.granflow.local_b(NAN), "threshold must be >= 0", id="local_b-nan"),
    pytest.param(lambda ds: ds.granflow.local_b(-1), "threshold must be >= 0", id="local_b-neg"),
    pytest.param(lambda ds: ds.granflow.local_b("a"), "threshold", id="local_b-str"),
    pytest.param(lambda ds: ds.granflow.phi_estimate(0), "bins must be", id="phi-bins-0"),
    pytest.param(lambda ds: ds.granflow.phi_estimate(-3), "bins must be", id="phi-bins-neg"),
    pytest.param(lambda ds: ds.granflow.phi_estimate("a"), "bins", id="phi-bins-str"),
    pytest.param(lambda ds: ds.granflow.phi_estimate([0.0, NAN, 1.0]), "bins", id="phi-bins-nan"),
    pytest.param(lambda ds: ds.granflow.flow_rate(0), "rows >= 1", id="flow_rate-0"),
    pytest.param(lambda ds: ds.granflow.flow_rate("a"), "rows", id="flow_rate-str"),
    pytest.param(lambda ds: ds.granflow.compare(ds, var="bogus"), "has no variable 'bogus'",
                 id="compare-var"),
    pytest.param(lambda ds: ds.granflow.compare(None), "argument b needs a granflow field",
                 id="compare-None"),
    pytest.param(lambda ds: ds.granflow.plot("bogus"), "plot kind must be one of", id="plot-kind"),
    pytest.param(lambda ds: ds.granflow.fit_b(z=10 * D, model="bogus"), "no model called 'bogus'",
                 id="fit_b-model"),
]


@pytest.mark.parametrize(("call", "match"), ACCESSOR_ARG_CASES)
def test_field_accessor_rejects_bad_arguments(field: xr.Dataset, call: Callable[[xr.Dataset], Any],
                                              match: str) -> None:
    expect(lambda: call(field), match, value=False)


TRACKS_ARG_CASES = [
    pytest.param(lambda ds: ds.granflow.to_field(NAN), "cell must be", id="cell-nan"),
    pytest.param(lambda ds: ds.granflow.to_field(0.0), "cell must be", id="cell-0"),
    pytest.param(lambda ds: ds.granflow.to_field(-1.0), "cell must be", id="cell-neg"),
    pytest.param(lambda ds: ds.granflow.to_field("a"), "cell must be", id="cell-str"),
    pytest.param(lambda ds: ds.granflow.to_field(1e-12), "cell", id="cell-tiny"),
    pytest.param(lambda ds: ds.granflow.diffusion(max_lag=0), "max_lag must be", id="max_lag-0"),
    pytest.param(lambda ds: ds.granflow.diffusion(max_lag=-1), "max_lag must be",
                 id="max_lag-neg"),
    pytest.param(lambda ds: ds.granflow.peclet(b=NAN), "b must be a diffusion length",
                 id="pe-b-nan"),
    pytest.param(lambda ds: ds.granflow.peclet(b=-1.0), "b must be a diffusion length",
                 id="pe-b-neg"),
]


@pytest.mark.parametrize(("call", "match"), TRACKS_ARG_CASES)
@pytest.mark.filterwarnings("ignore::RuntimeWarning", "ignore::granflow.GranflowWarning")
def test_tracks_accessor_rejects_bad_arguments(tracks: xr.Dataset,
                                               call: Callable[[xr.Dataset], Any],
                                               match: str) -> None:
    expect(lambda: call(tracks), match, value=False)


@pytest.mark.parametrize(
    "target",
    [
        pytest.param("dir", id="directory"),
        pytest.param(None, id="None"),
    ],
)
def test_to_netcdf_rejects_bad_targets(field: xr.Dataset, tmp_path: Path, target: Any) -> None:
    path = tmp_path / "existing_dir" if target == "dir" else target
    if target == "dir":
        path.mkdir()
    expect(lambda: field.granflow.to_netcdf(path), "director|path", value=False)
    assert [p.name for p in tmp_path.iterdir()] in ([], ["existing_dir"])


# ------------------------------------------------------------------ ingestion
PX = D / 7.7


def _frame(**cols: Any) -> pd.DataFrame:
    base: dict[str, Any] = {"x": [100.0, 100.0, 101.0, 101.0], "y": [50.0, 52.0, 50.0, 52.0],
                            "frame": [0, 1, 0, 1], "particle": [0, 0, 1, 1]}
    base.update(cols)
    return pd.DataFrame(base)


def _df_kw(**kw: Any) -> dict[str, Any]:
    return {"pixel_size": PX, "frame_rate": 125.0, "orifice_px": (100.0, 400.0),
            "scene": tracks_scene(), **kw}


DF_CASES = [
    pytest.param(_frame(frame=[0, 0, 0, 1]), {}, "each \\(particle, frame\\) must appear once",
                 id="duplicate-ids"),
    pytest.param(_frame(x=[NAN, 100, 101, 101]), {}, "column 'x' must be finite", id="nan-x"),
    pytest.param(_frame(y=[INF, 52, 50, 52]), {}, "column 'y' must be finite", id="inf-y"),
    pytest.param(_frame(x=["a", 100, 101, 101]), {}, "column 'x' must be finite", id="str-x"),
    pytest.param(_frame(x=[1e6, 100, 101, 101]), {}, "lie outside the silo", id="outside"),
    pytest.param(_frame(y=[1000.0, 52, 50, 52]), {}, "lie outside the silo", id="below-orifice"),
    pytest.param(_frame(frame=[0.5, 1, 0, 1]), {}, "column 'frame' must hold whole numbers",
                 id="fractional-frame"),
    pytest.param(_frame(frame=[NAN, 1, 0, 1]), {}, "column 'frame' must hold whole numbers",
                 id="nan-frame"),
    pytest.param(_frame(particle=[0.5, 0, 1, 1]), {}, "column 'particle' must hold whole numbers",
                 id="fractional-particle"),
    pytest.param(_frame().iloc[:0], {}, "no valid rows", id="empty"),
    pytest.param(_frame().drop(columns="frame"), {}, "missing column", id="missing-column"),
    pytest.param({"x": [1.0]}, {}, "df must be a pandas.DataFrame", id="not-a-frame"),
    pytest.param(_frame(frame=[0, 10**12, 0, 1]), {}, "frame", id="huge-frame"),
    pytest.param(_frame(), {"pixel_size": NAN}, "pixel_size must be", id="pixel-nan"),
    pytest.param(_frame(), {"pixel_size": 0.0}, "pixel_size must be", id="pixel-0"),
    pytest.param(_frame(), {"pixel_size": -1.0}, "pixel_size must be", id="pixel-neg"),
    pytest.param(_frame(), {"pixel_size": "a"}, "pixel_size must be", id="pixel-str"),
    pytest.param(_frame(), {"pixel_size": None}, "pixel_size must be", id="pixel-None"),
    pytest.param(_frame(), {"frame_rate": INF}, "frame_rate must be", id="fps-inf"),
    pytest.param(_frame(), {"frame_rate": 0}, "frame_rate must be", id="fps-0"),
    pytest.param(_frame(), {"orifice_px": None}, "orifice_px must be", id="orifice-None"),
    pytest.param(_frame(), {"orifice_px": (NAN, 0)}, "orifice_px must be finite",
                 id="orifice-nan"),
    pytest.param(_frame(), {"orifice_px": 5}, "orifice_px must be", id="orifice-int"),
    pytest.param(_frame(), {"scene": None}, "scene must be a granflow.Scene", id="scene-None"),
    pytest.param(_frame(), {"scene": {"a": 1}}, "dataset has no scene", id="scene-dict"),
    pytest.param(_frame(), {"tolerance": "a"}, "tolerance", id="tolerance-str"),
    pytest.param(_frame(), {"tolerance": NAN}, "tolerance must", id="tolerance-nan"),
    pytest.param(_frame(), {"tolerance": -1.0}, "tolerance must", id="tolerance-neg"),
]


@pytest.mark.parametrize(("df", "kw", "match"), DF_CASES)
def test_tracks_from_dataframe_rejects_bad_input(df: Any, kw: dict[str, Any], match: str) -> None:
    expect(lambda: granflow.tracks_from_dataframe(df, **_df_kw(**kw)), match)


def test_tracks_from_dataframe_sorts_frames_given_out_of_order() -> None:
    ordered = granflow.tracks_from_dataframe(_frame(), **_df_kw())
    shuffled = granflow.tracks_from_dataframe(
        _frame(frame=[1, 0, 1, 0], y=[52.0, 50.0, 52.0, 50.0]), **_df_kw())
    xr.testing.assert_equal(ordered[["x", "z"]], shuffled[["x", "z"]])



ARRAY_CASES = [
    pytest.param((_X, _Z, _T), {"particle": [1, 1]}, "particle' has duplicate",
                 id="duplicate-ids"),
    pytest.param((_X, _Z, _T), {"particle": [2, 1]}, "particle' has duplicate or unsorted",
                 id="unsorted-ids"),
    pytest.param((_X, _Z, [0.0, 0.02, 0.01]), {}, "time must be finite and strictly increasing",
                 id="frames-out-of-order"),
    pytest.param((_X, _Z, [0.0, NAN, 0.02]), {}, "time must be finite", id="time-nan"),
    pytest.param((_X + 1.0, _Z, _T), {}, "outside the silo", id="outside-x"),
    pytest.param((_X, _Z - 1.0, _T), {}, "outside the silo", id="below-orifice"),
    pytest.param((_X + INF, _Z, _T), {}, "array 'x' must be finite or NaN", id="inf"),
    pytest.param((np.where([[1, 0, 0], [0, 0, 0]], NAN, _X), _Z, _T), {},
                 "x and z must be NaN together", id="half-nan"),
    pytest.param((_X, _Z[:, :2], _T), {}, "x and z must have the same shape", id="shape"),
    pytest.param(([0.0], [0.05], [0.0]), {}, "x must be 2-D", id="1-D"),
    pytest.param((_X, _Z, _T), {"particle": [0.5, 1.5]}, "'particle' must hold integers",
                 id="float-ids"),
    pytest.param((_X, _Z, _T), {"scene": None}, "scene must be a granflow.Scene", id="scene-None"),
    pytest.param(("abc", _Z, _T), {}, "'x'|x must", id="str-x"),
    pytest.param((_X, _Z, _T), {"tolerance": "a"}, "tolerance", id="tolerance-str"),
]


@pytest.mark.parametrize(("args", "kw", "match"), ARRAY_CASES)
def test_tracks_from_arrays_rejects_bad_input(args: tuple[Any, ...], kw: dict[str, Any],
                                              match: str) -> None:
    kw = {"scene": tracks_scene(), **kw}
    expect(lambda: granflow.tracks_from_arrays(*args, **kw), match)


_FRAMES = [np.array([[0.0, 0.05], [0.01, 0.05]]), np.array([[0.0, 0.049], [0.01, 0.049]])]

LINK_CASES = [
    pytest.param(_FRAMES, {"search_radius": NAN}, "search_radius must be", id="radius-nan"),
    pytest.param(_FRAMES, {"search_radius": 0.0}, "search_radius must be", id="radius-0"),
    pytest.param(_FRAMES, {"search_radius": -1.0}, "search_radius must be", id="radius-neg"),
    pytest.param(_FRAMES, {"search_radius": INF}, "search_radius must be", id="radius-inf"),
    pytest.param([np.array([[NAN, 0.05]]), _FRAMES[1]], {}, "NaN or infinite positions",
                 id="nan-position"),
    pytest.param([np.zeros((2, 3)), _FRAMES[1]], {}, r"must be an \(n, 2\) array", id="shape"),
    pytest.param([], {}, "positions_per_frame is empty", id="no-frames"),
    pytest.param(_FRAMES, {"method": "bogus"}, "method must be 'greedy' or 'mutual'", id="method"),
    pytest.param(_FRAMES, {"scene": tracks_scene()}, "needs frame_rate", id="scene-no-fps"),
    pytest.param(_FRAMES, {"scene": tracks_scene(), "frame_rate": NAN}, "frame_rate must be",
                 id="fps-nan"),
    pytest.param([f + 1.0 for f in _FRAMES], {"scene": tracks_scene(), "frame_rate": 125.0},
                 "outside the silo", id="outside"),
    pytest.param(_FRAMES, {"scene": tracks_scene(), "frame_rate": 125.0, "start_time": NAN},
                 "time must be finite", id="start-nan"),
    pytest.param(_FRAMES, {"predict": 5}, "predict must be", id="predict-int"),
    pytest.param(_FRAMES, {"search_radius": "a"}, "search_radius", id="radius-str"),
    pytest.param("abc", {}, "positions_per_frame", id="frames-str"),
    pytest.param(None, {}, "positions_per_frame", id="frames-None"),
]


@pytest.mark.parametrize(("frames", "kw", "match"), LINK_CASES)
def test_link_rejects_bad_input(frames: Any, kw: dict[str, Any], match: str) -> None:
    kw = {"search_radius": 0.66 * D, **kw}
    expect(lambda: granflow.link(frames, **kw), match)


# ------------------------------------------------ metrics and diffusion arguments (issue 17, 19)
def _one_column(ds: xr.Dataset) -> xr.Dataset:
    return ds.isel(x=[ds.sizes["x"] // 2])


METRIC_ARG_CASES = [
    pytest.param(lambda ds: granflow.metrics.variance(_one_column(ds)),
                 "variance.*at least two x points", id="variance-one-x"),
    pytest.param(lambda ds: granflow.metrics.flux(_one_column(ds)),
                 "flux.*at least two x points", id="flux-one-x"),
    pytest.param(lambda ds: granflow.metrics.b_from_variance(_one_column(ds), 10 * D),
                 "at least two x points", id="b_from_variance-one-x"),
    pytest.param(lambda ds: granflow.metrics.flow_rate(ds, rows=2.5), "rows must be",
                 id="flow_rate-rows-fraction"),
    pytest.param(lambda ds: granflow.metrics.flow_rate(ds, rtol=-1.0), "rtol must be",
                 id="flow_rate-rtol-neg"),
    pytest.param(lambda ds: granflow.metrics.flow_rate(ds, rtol="a"), "rtol must be",
                 id="flow_rate-rtol-str"),
    pytest.param(lambda ds: granflow.metrics.b_from_variance(ds, 10 * D, weights="bogus"),
                 "weights must be 'auto' or 'none'", id="b_from_variance-weights"),
    pytest.param(lambda ds: granflow.metrics.b_from_variance(ds, NAN), "z_max must be",
                 id="b_from_variance-z_max-nan"),
]


@pytest.mark.parametrize(("call", "match"), METRIC_ARG_CASES)
def test_metrics_reject_bad_arguments(field: xr.Dataset, call: Callable[[xr.Dataset], Any],
                                      match: str) -> None:
    expect(lambda: call(field), match)


BEVERLOO_ERR_CASES = [
    pytest.param([0.01, 0.01, 0.0, 0.01], id="zero"),
    pytest.param([0.01, NAN, 0.01, 0.01], id="nan"),
    pytest.param([0.01, 0.01], id="length"),
    pytest.param([0.01, -0.01, 0.01, 0.01], id="negative"),
]


@pytest.mark.parametrize("q_err", BEVERLOO_ERR_CASES)
def test_beverloo_fit_rejects_errors_that_would_get_infinite_weight(q_err: list[float]) -> None:
    w = np.array([4.0, 6.0, 8.0, 10.0]) * D
    q = 0.02 * (w / D - 1.0) ** 1.5
    expect(lambda: granflow.metrics.beverloo_fit(q, w, D, Q_err=q_err),
           "Q_err must hold one finite standard error > 0")


def _walk(n_frames: int = 40, time: Any = None) -> xr.Dataset:
    rng = np.random.default_rng(0)
    x = 0.01 * rng.standard_normal((20, 1)) + np.cumsum(1e-5 * rng.standard_normal((20, n_frames)),
                                                        axis=1)
    z = 0.05 + 0.01 * rng.random((20, 1)) - 1e-4 * np.arange(n_frames)
    t = np.arange(n_frames) * 0.008 if time is None else time
    return granflow.tracks_dataset(x, z, t, scene=tracks_scene())


TRACK_ARG_CASES = [
    pytest.param(lambda: granflow.tracks.diffusion(_walk(), resample="bogus"),
                 "resample must be 'particle' or 'run'", id="resample-bogus"),
    pytest.param(lambda: granflow.tracks.diffusion(_walk(), resample="run"),
                 "resample='run' needs at least 3 runs", id="resample-run-without-runs"),
    pytest.param(lambda: granflow.tracks.peclet(_walk(), alpha_band=0.0), "alpha_band must be",
                 id="alpha_band-0"),
    pytest.param(lambda: granflow.tracks.peclet(_walk(), alpha_band=NAN), "alpha_band must be",
                 id="alpha_band-nan"),
    pytest.param(lambda: granflow.tracks.peclet(_walk(), alpha_band="a"), "alpha_band must be",
                 id="alpha_band-str"),
    pytest.param(lambda: granflow.tracks.diffusion(
        _walk(time=np.delete(np.arange(41), 20).astype(np.float32) * np.float32(0.008))),
        "uniformly spaced frames.*missing frame", id="float32-missing-frame"),
    pytest.param(lambda: granflow.tracks.diffusion(
        _walk(time=(1e4 + np.arange(40) * 0.008).astype(np.float32))),
        "cannot resolve the frames", id="float32-huge-t0"),
]


@pytest.mark.parametrize(("call", "match"), TRACK_ARG_CASES)
@pytest.mark.filterwarnings("ignore::granflow.GranflowWarning")
def test_diffusion_rejects_bad_arguments(call: Callable[[], Any], match: str) -> None:
    expect(call, match)
