"""Pe against synthetic tracks of known diffusion, plug and sheared, linked or not (issue 17).

The tracks come from ``tests/analysis/_synthetic_tracks.py`` (plain numpy,
independent of granflow): a jittered packing falls through a camera window
in a mean flow ``v(x)`` with independent Gaussian steps of known ``D_x``,
``D_z``. The truth is granflow's definition (``Pe = 2 V d lag / <dx^2>``,
``V`` the mean downward speed of the steps in the window): ``Pe = V d / D``
with ``V`` the mean of ``v(x)`` across the window (the packing is uniformly
dense). Flows: a plug (0.02 m/s) and a silo-like Gaussian profile, 0.04 m/s
at the centre falling to 0.005 m/s at the sides (sigma = 6 d; about a tenth
of the steps are in the slow flanks). Tracks: given with their ids, or the
detections of every frame without ids and shuffled, linked by granflow's
linker (:func:`granflow.link`) or by ``trackpy.link``.

Tolerances. The stated error of ``Pe`` is a bootstrap over particles of a
smooth function of about 1e5 segment sums, close to Gaussian: ``|Pe -
truth| < 3 err`` fails with probability 0.3 % per check; the seeds are
fixed. The issue's 5 % is checked as well. Whether the errors mean what
they say is checked over independent records: the fraction of records whose
1- and 2-sigma intervals hold the truth, against 68.3 % and 95.4 % within 3
binomial standard deviations of the number of intervals. With a lattice
packing in a sheared flow the particle bootstrap overstates the error of
``V`` (it treats the grains as independent samples of the profile; a
lattice samples it far more evenly), so the coverage of the sheared flow is
measured on grains at independent uniform positions (``packing="poisson"``),
where that model holds.

Measured on this machine (40 records of 200 frames each, ``bias`` =
mean Pe / truth - 1): plug Pe_x -0.1 +- 0.3 %, Pe_z -0.7 +- 0.2 %; the
Gaussian profile Pe_x +0.2 +- 0.4 %, Pe_z -1.0 +- 0.3 % (lattice; -1.4 +-
0.3 % against the same tracks with the exact field removed) and Pe_x +0.9
+- 0.7 %, Pe_z -2.0 +- 0.6 % (grains at random positions). Coverage over
80 records (160 intervals, the slow run): plug 67.5 % / 95.6 %, Gaussian
66.9 % / 95.6 %. The Pe_z bias in shear comes from the slow flanks: grains
there stay in the same cells for the whole record, so the two held-out
flows (other thirds of the record) are means over the same few neighbours
and share their sampling error; it is well inside the 5 % asked, and grows
with the lag (<dz^2> +5 to +11 % at the longest lag, 100 frames).
"""

from __future__ import annotations

import importlib.util
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import granflow
from granflow import tracks as gt
from granflow.analysis.ingest import tracks_from_arrays


def _helper():
    name = "_synthetic_tracks"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


st = _helper()

FPS = 125.0
DT = 1.0 / FPS
PE_X, PE_Z = 100.0, 50.0
OBS = (-0.09, 0.09, 0.10, 0.22)  # the camera window (m)
#: a shorter window and record for the coverage runs
OBS_SHORT = (-0.09, 0.09, 0.10, 0.16)


@pytest.fixture(scope="module")
def scene() -> granflow.Scene:
    return granflow.scenes.choi2005()


def flows(d: float) -> dict[str, st.Flow]:
    return {"plug": st.plug(0.02), "shear": st.gaussian(0.04, 0.005, 6 * d)}


def tracks_of(rec: st.Record, scene: granflow.Scene, linking: str, seed: int = 0):
    """The record as granflow tracks: with ids, or linked from shuffled detections."""
    d = scene.grain_diameter
    if linking == "ids":
        return tracks_from_arrays(rec.x, rec.z, rec.t, scene=scene)
    frames = st.shuffled_frames(rec, seed=seed + 1000)
    if linking == "granflow":
        return granflow.link(frames, search_radius=0.66 * d, scene=scene, frame_rate=FPS)
    pytest.importorskip("trackpy")
    df = st.link_trackpy(frames, d=d)
    # trackpy's pixels are grain diameters with y down; z = -(y - 0) * d
    return granflow.tracks_from_dataframe(df, pixel_size=d, frame_rate=FPS,
                                          orifice_px=(0.0, 0.0), scene=scene)


def check_pe(pe, rec: st.Record, *, rel: float = 0.05, n_err: float = 3.0) -> None:
    for ax, truth in (("x", rec.Pe_x), ("z", rec.Pe_z)):
        got, err = pe[f"Pe_{ax}"].item(), pe[f"Pe_{ax}_err"].item()
        assert abs(got / truth - 1) < rel, (ax, got, err, truth)
        assert abs(got - truth) < n_err * err, (ax, got, err, truth)
        assert 0 < err < 0.05 * truth
        # the regime check passes through: diffusive, no bound
        assert int(pe[f"diffusive_{ax}"]) == 1 and "bound" not in pe[f"Pe_{ax}"].attrs
        assert abs(pe[f"alpha_{ax}"].item() - 1) < float(pe.attrs["granflow_alpha_band"])


def _recovers(scene, flow: str, linking: str, *, window=OBS, frames: int = 300) -> None:
    d = scene.grain_diameter
    rec = st.simulate(flows(d)[flow], d=d, pe_x=PE_X, pe_z=PE_Z, window=window, frames=frames,
                      dt=DT, seed=11)
    tr = tracks_of(rec, scene, linking, seed=11)
    with warnings.catch_warnings():
        warnings.simplefilter("error", granflow.GranflowWarning)  # steady and diffusive: silent
        diff = gt.diffusion(tr, window=window, max_lag=frames // 2)
        pe = gt.peclet(diff)
    assert diff.attrs["granflow_stationary"] == 1
    assert diff.attrs["granflow_held_out_fallback"] < 0.02
    assert diff["V"].item() == pytest.approx(rec.V, abs=4 * diff["V_err"].item())
    print(f"{linking}: " + ", ".join(
        f"Pe_{ax} {pe[f'Pe_{ax}'].item():.2f} +- {pe[f'Pe_{ax}_err'].item():.2f} (truth "
        f"{getattr(rec, f'Pe_{ax}'):.0f})" for ax in "xz"))
    check_pe(pe, rec)


@pytest.mark.parametrize("linking", ["ids", "granflow"])
@pytest.mark.parametrize("flow", ["plug", "shear"])
def test_peclet_recovers_the_known_diffusion(scene, flow, linking):
    _recovers(scene, flow, linking)


@pytest.mark.parametrize("flow", ["shear", pytest.param("plug", marks=pytest.mark.slow)])
def test_peclet_recovers_the_known_diffusion_linked_by_trackpy(scene, flow):
    """trackpy links about 13,000 detections a second here: a shorter record by default."""
    _recovers(scene, flow, "trackpy", window=OBS_SHORT, frames=200)


@pytest.mark.slow
@pytest.mark.parametrize("flow", ["plug", "shear"])
def test_peclet_recovers_the_known_diffusion_linked_by_trackpy_long(scene, flow):
    _recovers(scene, flow, "trackpy")


#: the short records of the coverage checks: (flow, packing) -> seeds
SHORT = {("plug", "lattice"): range(10), ("shear", "poisson"): range(10)}


def _short_records(scene, flow: str, packing: str, seeds: range) -> list[tuple]:
    """(record, diffusion, peclet, stationarity warnings) of short steady records."""
    d = scene.grain_diameter
    out = []
    for seed in seeds:
        rec = st.simulate(flows(d)[flow], d=d, pe_x=PE_X, pe_z=PE_Z, window=OBS_SHORT,
                          frames=200, dt=DT, packing=packing, seed=500 + seed)
        tr = tracks_from_arrays(rec.x, rec.z, rec.t, scene=scene)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", granflow.GranflowWarning)
            diff = gt.diffusion(tr, window=OBS_SHORT, max_lag=100, n_boot=100)
        alarms = [w for w in caught if "not stationary" in str(w.message)]
        out.append((rec, diff, gt.peclet(diff), alarms))
    return out


@pytest.fixture(scope="module")
def short_records(scene) -> dict[tuple[str, str], list[tuple]]:
    return {key: _short_records(scene, *key, seeds) for key, seeds in SHORT.items()}


def _coverage(records: list[tuple]) -> tuple[int, int, int]:
    hits1 = hits2 = total = 0
    for rec, _, pe, _ in records:
        for ax, truth in (("x", rec.Pe_x), ("z", rec.Pe_z)):
            dev = abs(pe[f"Pe_{ax}"].item() - truth) / pe[f"Pe_{ax}_err"].item()
            hits1 += dev < 1
            hits2 += dev < 2
            total += 1
    return hits1, hits2, total


def _assert_coverage(hits1: int, hits2: int, total: int) -> None:
    print(f"coverage {hits1}/{total} = {hits1 / total:.3f} (1 sigma), "
          f"{hits2}/{total} = {hits2 / total:.3f} (2 sigma)")
    for hits, p in ((hits1, 0.683), (hits2, 0.954)):
        assert abs(hits / total - p) < 3 * math.sqrt(p * (1 - p) / total), (hits, total, p)


@pytest.mark.parametrize("key", list(SHORT), ids=["plug-lattice", "shear-poisson"])
def test_stated_errors_cover_the_truth(short_records, key):
    """Coverage of the 1- and 2-sigma intervals of Pe_x, Pe_z over 10 short records (20).

    The fast version: 3 binomial standard deviations of 20 intervals (0.31
    and 0.14) still fail an error understated by a factor of two (its
    2-sigma intervals cover 68 %); the slow version below also fails one
    overstated by a factor of 1.5 (1-sigma coverage 87 %).
    """
    _assert_coverage(*_coverage(short_records[key]))


@pytest.mark.slow
@pytest.mark.parametrize(("flow", "packing"), [("plug", "lattice"), ("shear", "poisson")])
def test_stated_errors_cover_the_truth_many_records(scene, flow, packing):
    """As above over 80 records (160 intervals: tolerances 0.11 and 0.05)."""
    _assert_coverage(*_coverage(_short_records(scene, flow, packing, range(10, 90))))


def test_the_stationarity_check_is_calibrated_on_steady_records(short_records):
    """On steady records the block contrast over its error is a standard normal deviate.

    Over the 20 short records (plug and shear) x 2 axes the fraction of
    ``|z| < 1`` and ``< 2`` must match 68.3 % and 95.4 % within 3 binomial
    standard deviations, and no record may be flagged: a false alarm has
    probability 0.27 % per axis at the 3-sigma criterion, 10 % for any of
    the 40 (the seeds are fixed; over 160 more in the slow run: one, at
    3.1 sigma).
    """
    zs = []
    for _, diff, _, alarms in (r for recs in short_records.values() for r in recs):
        assert not alarms and diff.attrs["granflow_stationary"] == 1
        assert diff.attrs["granflow_stationarity_lag_frames"] <= (200 - 1) // 6
        zs += [diff[f"block_contrast_{ax}"].item() / diff[f"block_contrast_{ax}_err"].item()
               for ax in "xz"]
    z = np.abs(np.array(zs))
    _assert_coverage(int((z < 1).sum()), int((z < 2).sum()), z.size)


@pytest.mark.parametrize("flow", ["plug", "shear"])
def test_a_draining_flow_is_flagged_as_not_stationary(scene, flow):
    """The mean flow slows by 24 % over the record: the MSD is biased, and diffusion() says so.

    ``v(x, t) = v(x) (1 - 0.15 t / s)`` over 1.6 s, the diffusivities fixed.
    Any stationary mean flow then leaves a drift in the random displacement
    that grows like the lag squared, so ``<dz^2>`` comes out above
    ``2 D_z lag``. For a drift linear in time the middle third of the
    record, measured against the first and last, sees it cancel and the
    outer thirds see it add: the block contrast of ``<dz^2>`` is about 0.5,
    ten of its errors (0.05); at half that drift (0.1 / s) it is about 0.25
    and the 3-error criterion is passed in about 9 records of 10.
    """
    d = scene.grain_diameter
    rec = st.simulate(st.draining(flows(d)[flow], 0.15), d=d, pe_x=PE_X, pe_z=PE_Z,
                      window=OBS_SHORT, frames=200, dt=DT, seed=77)
    tr = tracks_from_arrays(rec.x, rec.z, rec.t, scene=scene)
    with pytest.warns(granflow.GranflowWarning, match="not stationary"):
        diff = gt.diffusion(tr, window=OBS_SHORT, max_lag=100, n_boot=100)
    assert diff.attrs["granflow_stationary"] == 0
    c, e = diff["block_contrast_z"].item(), diff["block_contrast_z_err"].item()
    assert c / e > 3.0
    # the flag is about a real bias: <dz^2> at the test lag is above its truth
    lag = diff.attrs["granflow_stationarity_lag_frames"]
    at = diff.sel(lag=diff["lag"][diff["lag_frames"] == lag]).squeeze("lag")
    truth = 2.0 * (rec.V * d / rec.Pe_z) * lag * DT
    assert at["msd_z"].item() - truth > 3.0 * at["msd_z_err"].item()


def test_a_record_too_short_for_the_check_says_untested(scene):
    """Lags longer than the last third of the record: no segment starts there, no test.

    With 200 frames the last third starts at step 133; a lag of 150 frames
    leaves it empty, so the contrast is NaN, ``granflow_stationary = -1``
    and nothing is warned.
    """
    d = scene.grain_diameter
    rec = st.simulate(flows(d)["plug"], d=d, pe_x=PE_X, pe_z=PE_Z, window=OBS_SHORT,
                      frames=200, dt=DT, seed=3)
    tr = tracks_from_arrays(rec.x, rec.z, rec.t, scene=scene)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", "diffusion.*not stationary", granflow.GranflowWarning)
        diff = gt.diffusion(tr, window=OBS_SHORT, lags=[150], n_boot=20)
    assert diff.attrs["granflow_stationary"] == -1
    assert diff.attrs["granflow_stationarity_lag_frames"] == 150
    assert np.isnan(diff["block_contrast_x"].item()) and np.isnan(diff["msd_x_block"][2, 0])
    assert np.isfinite(diff["msd_x"].item())
