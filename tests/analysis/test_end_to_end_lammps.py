"""End to end on data granflow did not make: a LAMMPS silo, read, binned, fitted, diffused.

A 2-D granular silo (about 600 disks, 20 d wide, a 6 d slit) is run by the
``dem`` backend's own LAMMPS engine (``tests/analysis/_lammps_silo.py``: the
backend's parameters, container, contact law, walls, fill and
:class:`granflow_dem._lammps.PythonEngine`), and LAMMPS writes the frames
itself with ``dump ... custom ... id type x y``. Grains that leave are
deleted, not re-inserted, so each atom id is one grain's whole track (checked
below). granflow reads that file (:func:`granflow.read_lammps_dump`), bins
it, fits ``b`` and measures the particle diffusion; each number is checked
against an independent analysis written here in plain numpy/scipy on the raw
dump text:

* the cell-mean downward speed of frame-to-frame steps, binned by hand;
* ``b`` from a scipy least-squares fit of the exact silo series
  (PHYSICS.md) scaled to each row's measured flux;
* the lateral mean-squared random displacement by hand, the mean flow removed
  with a field binned from the *other* half of the grains (so it holds none
  of the grain's own steps), with a bootstrap error over grains;
* (with trackpy) the same positions without ids, linked by ``trackpy.link``,
  through :func:`granflow.tracks_from_dataframe`, against the id-based result;
* the stationarity check of :func:`granflow.tracks.diffusion` against the
  same statistic by hand (the held-out MSD per third of the record): the
  column drains, and the window up to the final free surface is flagged.

Tolerances come from the data: the sampling errors each side states
(bootstrap or least-squares), never tuned constants; identical statistics
of identical samples are compared to round-off.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import least_squares

import granflow

#: SI grain diameter (m) and gravity (m s-2, the dem backend's) that d and tau stand for.
D, G = 1e-3, 9.81
TAU = math.sqrt(D / G)
#: Cell size (m): 2 d, so that the 20 d silo holds a whole number of cells.
CELL = 2 * D
#: Fitted heights (m): cell-row centres in the converging flow.
HEIGHTS = (5 * D, 9 * D)
#: Lags (frames) at which the MSDs are compared.
LAGS = (10, 40)
#: Start windows of the diffusion segments (m): the body of the flow up to the
#: final free surface (about 17 d), and the converging region above the orifice.
WINDOW = (-8 * D, 8 * D, 4 * D, 20 * D)
WINDOW_LOW = (-8 * D, 8 * D, 2 * D, 10 * D)
#: Bootstrap resamples of the hand MSD.
N_BOOT = 200


def _helper() -> Any:
    spec = importlib.util.spec_from_file_location(
        "_lammps_silo", Path(__file__).with_name("_lammps_silo.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


SILO = _helper()
#: The LAMMPS time step (tau), a dem backend parameter.
DT = SILO.PARAMS["dt"]


@pytest.fixture(scope="module")
def scene() -> granflow.Scene:
    """The LAMMPS silo in SI (Q a rough Beverloo guess: the fits use each row's flux)."""
    return SILO.scene(D, 8.0 * D * D / TAU)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory,
        scene: granflow.Scene) -> tuple[Path, dict[str, float]]:
    """The dump LAMMPS writes (frames every 0.1 tau, 30 tau of drainage) and the run's numbers."""
    pytest.importorskip("lammps")
    dem = pytest.importorskip("granflow_dem._lammps")
    try:
        dem.load_lammps()
    except granflow.GranflowError as exc:
        pytest.skip(str(exc))
    path = tmp_path_factory.mktemp("lammps_silo") / "silo.dump"
    diag = SILO.run(path, scene)
    assert diag["left"] < 0.8 * diag["n"], diag  # it drained: a flow, not a jammed pile
    return path, diag


@pytest.fixture(scope="module")
def dump(run: tuple[Path, dict[str, float]]) -> Path:
    return run[0]


@pytest.fixture(scope="module")
def raw(dump: Path) -> dict[str, np.ndarray]:
    """The dump parsed by hand (:func:`parse_dump`)."""
    return parse_dump(dump)


def parse_dump(dump: Path) -> dict[str, np.ndarray]:
    """The dump parsed by hand: dense (atom, frame) positions in SI, NaN where absent."""
    lines = dump.read_text().split("\n")
    starts = [k for k, ln in enumerate(lines) if ln == "ITEM: TIMESTEP"]
    frames = []
    for k in starts:
        n = int(lines[k + 3])
        assert lines[k + 8].split()[2:] == ["id", "type", "x", "y"]
        frames.append((int(lines[k + 1]),
                       np.array([ln.split() for ln in lines[k + 9: k + 9 + n]], dtype=float)))
    ids = np.unique(np.concatenate([f[:, 0] for _, f in frames])).astype(np.int64)
    x = np.full((ids.size, len(frames)), np.nan)
    z = np.full_like(x, np.nan)
    for j, (_, f) in enumerate(frames):
        rows = np.searchsorted(ids, f[:, 0].astype(np.int64))
        x[rows, j] = f[:, 2] * D
        z[rows, j] = f[:, 3] * D
    steps = np.array([s for s, _ in frames])
    return {"id": ids, "x": x, "z": z, "steps": steps, "t": steps * DT * TAU}


@pytest.fixture(scope="module")
def tracks(dump: Path, scene: granflow.Scene) -> Any:
    return granflow.read_lammps_dump(dump, scene=scene, dt=DT,
                                     units={"length": "d", "time": "tau"})


@pytest.fixture(scope="module")
def field(tracks: Any) -> Any:
    return tracks.granflow.to_field(cell=CELL)


def _cells(xm: np.ndarray, zm: np.ndarray, nx: int, nz: int) -> np.ndarray:
    """Flat cell index of step midpoints (-1 outside); edges at -L/2 and z = 0."""
    ix = np.floor((xm + SILO.WIDTH * D / 2) / CELL).astype(np.int64)
    iz = np.floor(zm / CELL).astype(np.int64)
    ok = (ix >= 0) & (ix < nx) & (iz >= 0) & (iz < nz)
    return np.where(ok, iz * nx + ix, -1)


def _steps(raw: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    dt = np.diff(raw["t"])
    dx, dz = np.diff(raw["x"], axis=1), np.diff(raw["z"], axis=1)
    xm = 0.5 * (raw["x"][:, 1:] + raw["x"][:, :-1])
    zm = 0.5 * (raw["z"][:, 1:] + raw["z"][:, :-1])
    return dx, dz, xm, zm, dt


def _hand_field(raw: dict[str, np.ndarray], nx: int, nz: int,
                rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell means of u, v (v = -dz/dt) and counts, optionally from some atoms only."""
    dx, dz, xm, zm, dt = _steps(raw)
    if rows is not None:
        dx, dz, xm, zm = dx[rows], dz[rows], xm[rows], zm[rows]
    ok = np.isfinite(dx) & np.isfinite(dz)
    cell = _cells(np.where(ok, xm, -1.0), np.where(ok, zm, -1.0), nx, nz)
    use = ok & (cell >= 0)
    c = cell[use]
    cnt = np.bincount(c, minlength=nx * nz)
    u = np.bincount(c, (dx / dt)[use], minlength=nx * nz)
    v = np.bincount(c, (-dz / dt)[use], minlength=nx * nz)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (u / cnt).reshape(nz, nx), (v / cnt).reshape(nz, nx), cnt.reshape(nz, nx)


def test_the_dump_is_the_engine_run_with_one_track_per_atom(run, raw):
    """LAMMPS's frames: every 0.1 tau from the warm-up's end; an atom id never comes back.

    The backend would re-insert a leaving grain under its LAMMPS tag (a jump
    from the orifice to the pile top); here leaving grains are deleted, so
    each id is seen on one unbroken run of frames, ending either at the
    record's end or just above the orifice plane (where it left the dump).
    """
    _, diag = run
    steps = round(SILO.FRAME_TAU / DT)
    assert raw["steps"].size == SILO.FRAMES
    np.testing.assert_array_equal(raw["steps"], diag["first_step"] + steps * np.arange(
        SILO.FRAMES))
    seen = np.isfinite(raw["x"])
    first = np.argmax(seen, axis=1)
    last = seen.shape[1] - 1 - np.argmax(seen[:, ::-1], axis=1)
    np.testing.assert_array_equal(seen.sum(axis=1), last - first + 1)  # no gap, no return
    assert np.all(first == 0)  # no grain is created during the record
    gone = last < seen.shape[1] - 1
    z_last = raw["z"][np.flatnonzero(gone), last[gone]]
    # a grain leaves the dump below EXIT: its last frame is within one step of it
    step = np.nanmax(np.abs(np.diff(raw["z"], axis=1)))
    assert np.all(z_last < (SILO.EXIT * D) + step), z_last.max() / D
    assert gone.sum() > 0.2 * raw["id"].size  # the column drains during the record
    # the grains left in LAMMPS: those in the last frame and some of the jet below EXIT
    assert seen[:, -1].sum() <= diag["left"] <= seen[:, -1].sum() + gone.sum()
    # the ids are the fill's LAMMPS tags 1..n (those not yet gone in the warm-up)
    assert raw["id"][0] >= 1 and raw["id"][-1] <= diag["n"]


def test_reader_matches_the_raw_dump(tracks, raw):
    """Atom ids, times and SI positions are the dump's, converted from d and tau."""
    np.testing.assert_array_equal(tracks["particle"].values, raw["id"])
    np.testing.assert_array_equal(tracks["timestep"].values, raw["steps"])
    np.testing.assert_allclose(tracks["time"].values, raw["t"], rtol=1e-12)
    x = tracks["x"].transpose("particle", "time").values
    np.testing.assert_array_equal(np.isnan(x), np.isnan(raw["x"]))
    # both parse the same %g text; only the unit product may round differently
    np.testing.assert_allclose(x, raw["x"], rtol=1e-12, atol=1e-18)


def test_field_v_is_the_hand_binned_mean_speed(field, raw):
    """(a) Each cell's v is the mean of -dz/dt over the steps whose midpoint lies in it."""
    nz, nx = field.sizes["z"], field.sizes["x"]
    u, v, cnt = _hand_field(raw, nx, nz)
    np.testing.assert_allclose(field["x"].values, -SILO.WIDTH * D / 2 + CELL * (np.arange(nx)
                                                                              + 0.5), rtol=1e-9)
    gv = field["v"].transpose("z", "x").values
    gc = field["count"].transpose("z", "x").values
    np.testing.assert_array_equal(gc, cnt)
    seen = cnt > 0
    assert seen.sum() > 100
    # same samples, same statistic: round-off of sums about a reference velocity
    scale = float(np.nanmax(np.abs(v)))
    np.testing.assert_allclose(gv[seen], v[seen], rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(field["u"].transpose("z", "x").values[seen], u[seen], rtol=0,
                               atol=1e-10 * scale)
    assert np.all(np.isnan(gv[~seen]))


def _series(x: np.ndarray, z: float, b: float, width: float, orifice: float,
            m_max: int = 400) -> np.ndarray:
    """Exact flat-bottom silo profile for Q = 1 (PHYSICS.md), centred orifice."""
    m = np.arange(1, m_max + 1)[:, None]
    k = 2 * np.pi * m / width
    s = np.pi * m * orifice / width
    a = (2 / width) * np.sin(s) / s
    return 1 / width + np.sum(a * np.cos(k * x[None, :]) * np.exp(-b * k**2 * z), axis=0)


def _numpy_fit(field: Any, z: float) -> tuple[float, float, float]:
    """b, its Jacobian error scaled by sqrt(chi2_red), and chi2_red, by scipy least squares.

    The model row is the exact series scaled so its trapezoid over the row's
    cells equals the data's (``flow_rate="rows"``); weights ``sqrt(count) / v_std``.
    """
    row = field.sel(z=z, method="nearest")
    assert abs(float(row["z"]) - z) < 1e-9 * D
    x = row["x"].values
    v = row["v"].values
    se = row["v_std"].values / np.sqrt(row["count"].values)
    flux = np.trapezoid(v, x)
    w, orifice = SILO.WIDTH * D, SILO.ORIFICE * D

    def resid(p: np.ndarray) -> np.ndarray:
        prof = _series(x, z, p[0] * D, w, orifice)
        return (flux * prof / np.trapezoid(prof, x) - v) / se

    fit = least_squares(resid, x0=[1.5], bounds=([0.01], [100.0]), x_scale=[1.0],
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    dof = x.size - 2  # b and the row's flux, taken from the same data
    chi2 = float(np.sum(fit.fun**2) / dof)
    jac = fit.jac[:, 0]
    err = math.sqrt(1.0 / float(jac @ jac)) * math.sqrt(max(chi2, 1.0))
    return float(fit.x[0]) * D, err * D, chi2


def test_fit_b_agrees_with_numpy_least_squares_on_the_exact_series(field):
    """(b) fit_b(flow_rate="rows") against a scipy fit of the exact series, row by row."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", granflow.GranflowWarning)  # an honest fit: no warning
        fb = granflow.fit_b(field, z=list(HEIGHTS), flow_rate="rows")
    for z in HEIGHTS:
        got = fb.sel(z=z, method="nearest")
        b_np, err_np, chi2_np = _numpy_fit(field, z)
        stderr = float(got["b_stderr"])
        print(f"z = {z / D:.0f} d: fit_b b = {float(got['b']) / D:.4f} +- {stderr / D:.4f} d "
              f"(chi2 {float(got['chi2_reduced']):.3g}); numpy b = {b_np / D:.4f} "
              f"+- {err_np / D:.4f} d (chi2 {chi2_np:.3g})")
        assert int(got["converged"]) == 1 and int(got["at_bound"]) == 0
        assert 0.3 * D < b_np < 5 * D  # a physical diffusion length, not a bound
        # the same data and model: they differ by far less than the statistical error
        assert abs(float(got["b"]) - b_np) <= 0.5 * min(stderr, err_np)
        # fit_b's error is at least the misfit-scaled Jacobian one (it may add x correlation)
        assert stderr >= 0.9 * err_np
        np.testing.assert_allclose(float(got["chi2_reduced"]), chi2_np, rtol=0.05)
        np.testing.assert_allclose(float(got["flux"]),
                                   np.trapezoid(field["v"].sel(z=z, method="nearest").values,
                                                field["x"].values), rtol=1e-9)


def _interpolant(u: np.ndarray) -> Any:
    """Bilinear u between cell centres, edge values beyond them, empty cells as 0."""
    nz, nx = u.shape
    xc = -SILO.WIDTH * D / 2 + CELL * (np.arange(nx) + 0.5)
    zc = CELL * (np.arange(nz) + 0.5)
    f = RegularGridInterpolator((zc, xc), np.nan_to_num(u))
    lo, hi = np.array([zc[0], xc[0]]), np.array([zc[-1], xc[-1]])
    return lambda pts: f(np.clip(pts, lo, hi))


def _random_paths(raw: dict[str, np.ndarray], nx: int, nz: int,
                  held_out: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative random displacements ``sum(dx - u dt)``, ``sum(dz + v dt)`` per atom (m).

    ``u``, ``v`` at each step's midpoint: with ``held_out``, from the cells
    binned from the other half of the atoms (even against odd ids), so the
    field holds none of the atom's own steps; else from all atoms (the own field).
    """
    dx, dz, xm, zm, dt = _steps(raw)
    u = np.full_like(dx, np.nan)
    v = np.full_like(dx, np.nan)
    halves = [raw["id"] % 2 == 0, raw["id"] % 2 == 1] if held_out else [raw["id"] >= 0]
    for k, rows in enumerate(halves):
        src = halves[1 - k] if held_out else rows
        hu, hv, _ = _hand_field(raw, nx, nz, rows=src)
        pts = np.column_stack([zm[rows].ravel(), xm[rows].ravel()])
        good = np.all(np.isfinite(pts), axis=1)
        for flow, out in ((_interpolant(hu), u), (_interpolant(hv), v)):
            vals = np.full(pts.shape[0], np.nan)
            vals[good] = flow(pts[good])
            out[rows] = vals.reshape(zm[rows].shape)
    zero = np.zeros((dx.shape[0], 1))
    return (np.concatenate([zero, np.cumsum(dx - u * dt, axis=1)], axis=1),
            np.concatenate([zero, np.cumsum(dz + v * dt, axis=1)], axis=1))


def _segment_sums(raw: dict[str, np.ndarray], r: np.ndarray, lag: int,
                  window: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Per atom and third of the record (by start frame): sum of squared segments, count."""
    x0, x1, z0, z1 = window
    inside = ((raw["x"] >= x0) & (raw["x"] <= x1) & (raw["z"] >= z0) & (raw["z"] <= z1))
    seg = r[:, lag:] - r[:, :-lag]  # NaN unless seen at every frame of the segment
    use = inside[:, :-lag] & np.isfinite(seg)
    n = r.shape[1] - 1  # steps; a segment starting at step k is in third 3 k // n
    third = np.minimum(3 * np.arange(seg.shape[1]) // n, 2)
    sq = np.where(use, seg**2, 0.0)
    sums = np.stack([sq[:, third == b].sum(1) for b in range(3)], axis=1)
    cnts = np.stack([use[:, third == b].sum(1) for b in range(3)], axis=1)
    return sums, cnts


def _boot_rows(n: int) -> np.ndarray:
    return np.random.default_rng(1).integers(0, n, size=(N_BOOT, n))


def _hand_msd(raw: dict[str, np.ndarray], nx: int, nz: int, lags: tuple[int, ...],
              window: tuple[float, float, float, float], held_out: bool = True,
              axis: str = "x") -> tuple[np.ndarray, np.ndarray]:
    """<dx^2> (or <dz^2>) of the random displacements with a bootstrap error over atoms."""
    r = _random_paths(raw, nx, nz, held_out)["xz".index(axis)]
    boot = _boot_rows(r.shape[0])
    msd, err = [], []
    for lag in lags:
        sums, cnts = (a.sum(1) for a in _segment_sums(raw, r, lag, window))
        msd.append(sums.sum() / cnts.sum())
        reps = sums[boot].sum(axis=1) / cnts[boot].sum(axis=1)
        err.append(reps.std(ddof=1))
    return np.array(msd), np.array(err)


def _hand_block_contrast(raw: dict[str, np.ndarray], nx: int, nz: int, lag: int,
                         window: tuple[float, float, float, float]) -> tuple[np.ndarray, ...]:
    """``((M_0 + M_2) / 2 - M_1) / M`` of the held-out MSD per third, x and z, and errors.

    ``M_b`` is the MSD of the segments starting in third ``b`` of the record,
    ``M`` the pooled one; the error is a bootstrap over atoms.
    """
    paths = _random_paths(raw, nx, nz, held_out=True)
    boot = _boot_rows(paths[0].shape[0])

    def contrast(sums: np.ndarray, cnts: np.ndarray) -> np.ndarray:
        m = sums / cnts
        return (0.5 * (m[..., 0] + m[..., 2]) - m[..., 1]) / (sums.sum(-1) / cnts.sum(-1))

    c, e = np.zeros(2), np.zeros(2)
    for i, r in enumerate(paths):
        sums, cnts = _segment_sums(raw, r, lag, window)
        c[i] = contrast(sums.sum(0), cnts.sum(0))
        e[i] = contrast(sums[boot].sum(1), cnts[boot].sum(1)).std(ddof=1)
    return c, e


def _at(diff: Any, lag: int, name: str) -> float:
    return float(diff[name].sel(lag=diff["lag"][diff["lag_frames"] == lag]).item())


def test_diffusion_with_a_given_field_is_the_hand_msd(tracks, field, raw):
    """(c) With the tracks' own field given, diffusion()'s <dx^2> is the hand sum exactly."""
    diff = tracks.granflow.diffusion(window=WINDOW, lags=list(LAGS), cell=CELL, field=field)
    msd, _ = _hand_msd(raw, field.sizes["x"], field.sizes["z"], LAGS, WINDOW, held_out=False)
    for k, lag in enumerate(LAGS):
        # the same segments and mean flow: only the summation order differs
        np.testing.assert_allclose(_at(diff, lag, "msd_x"), msd[k], rtol=1e-9)


def test_default_diffusion_agrees_with_a_held_out_hand_msd(tracks, field, raw):
    """(c) diffusion()'s default <dx^2> against a hand MSD whose mean flow excludes the atom.

    The hand field is binned from the other half of the atoms (even/odd ids),
    so it holds none of the atom's own steps; granflow's default holds out
    time blocks instead. Both are free of the self-bias (the own field is
    1-2 % lower here), so they must agree within their sampling errors:
    they resample the same atoms, so 2x the larger error bounds the gap.
    The column drains during the record, so diffusion() may flag this
    window as not stationary; when it does, the same statistic computed by
    hand (the held-out MSD per third of the record, middle against outer
    thirds, :func:`_hand_block_contrast`) must show the change beyond 3 of
    its bootstrap errors. (The two contrasts need not agree within errors in
    a window whose flow changes: each mean-flow removal is biased there in
    its own way, time blocks held out against atoms held out.)
    """
    window = WINDOW_LOW
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        diff = tracks.granflow.diffusion(window=window, lags=list(LAGS), cell=CELL)
    warned = any("not stationary" in str(w.message) for w in caught)
    assert diff.attrs["granflow_stationary"] == (0 if warned else 1)
    lag = diff.attrs["granflow_stationarity_lag_frames"]
    hc, he = _hand_block_contrast(raw, field.sizes["x"], field.sizes["z"], lag, window)
    for i, ax in enumerate("xz"):
        gc, ge = diff[f"block_contrast_{ax}"].item(), diff[f"block_contrast_{ax}_err"].item()
        print(f"window z 2-10 d, lag {lag}: block contrast {ax} diffusion {gc:+.3f} +- "
              f"{ge:.3f}, hand {hc[i]:+.3f} +- {he[i]:.3f}")
    if warned:
        assert np.max(np.abs(hc) / he) > 3.0, (hc, he)
    msd, err = _hand_msd(raw, field.sizes["x"], field.sizes["z"], LAGS, window)
    for k, lag in enumerate(LAGS):
        g, ge = _at(diff, lag, "msd_x"), _at(diff, lag, "msd_x_err")
        print(f"window z {window[2] / D:.0f}-{window[3] / D:.0f} d, lag {lag} frames "
              f"({_at(diff, lag, 'fallen_d'):.2f} d fallen): diffusion <dx^2> = "
              f"{g / D**2:.5f} +- {ge / D**2:.5f} d^2; hand {msd[k] / D**2:.5f} +- "
              f"{err[k] / D**2:.5f} d^2")
        assert abs(g - msd[k]) <= 2.0 * max(ge, err[k])
    # the speed V used for Pe: the mean of -dz/dt over the steps starting in the window,
    # of the atoms with a segment there (an atom, once deleted, never comes back)
    _, dz, _, _, dt = _steps(raw)
    x0, x1, z0, z1 = window
    zz, xx, lag = raw["z"], raw["x"], min(LAGS)
    inside = (xx >= x0) & (xx <= x1) & (zz >= z0) & (zz <= z1)
    has_seg = np.any(inside[:, :-lag] & np.isfinite(zz[:, lag:]), axis=1)
    start = inside[:, :-1] & np.isfinite(dz) & has_seg[:, None]
    np.testing.assert_allclose(float(diff["V"]), float(np.mean((-dz / dt)[start])), rtol=1e-9)


def test_peclet_runs_on_the_dem_tracks_and_flags_its_regime(tracks):
    """peclet() gives Pe with an error and says whether the lags used are diffusive."""
    with warnings.catch_warnings():  # the column drains (see the tests below)
        warnings.filterwarnings("ignore", "diffusion.*not stationary", granflow.GranflowWarning)
        diff = tracks.granflow.diffusion(window=WINDOW, max_lag=200, cell=CELL)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pe = granflow.tracks.peclet(diff)
    flagged = int(pe["diffusive_x"]) == 0
    print(f"Pe_x = {float(pe['Pe_x']):.4g} +- {float(pe['Pe_x_err']):.2g}, exponent "
          f"{float(pe['alpha_x']):.3g}, diffusive_x = {int(pe['diffusive_x'])}")
    assert np.isfinite(float(pe["Pe_x"])) and float(pe["Pe_x_err"]) > 0
    # a regime outside the band is flagged and warned about, never silently reported
    assert flagged == any("Pe_x" in str(w.message) for w in caught)
    assert flagged == (abs(float(pe["alpha_x"]) - 1) > 0.1)


def test_trackpy_linking_agrees_with_the_atom_ids(tracks, raw, scene):
    """Positions without ids, linked by trackpy, give the id-based MSD and Pe within errors."""
    trackpy = pytest.importorskip("trackpy")
    import pandas as pd

    frame0 = int(raw["steps"][0]) // round(SILO.FRAME_TAU / DT)
    seen = np.isfinite(raw["x"])
    pid, k = np.nonzero(seen)
    rng = np.random.default_rng(3)
    order = rng.permutation(pid.size)  # no id, no order: only positions and frames
    df = pd.DataFrame({"x": raw["x"][pid, k][order] / D, "y": -raw["z"][pid, k][order] / D,
                       "frame": (k + frame0)[order]})
    # steps are below 0.45 d per frame everywhere above the exit, grains 0.9-1.1 d apart
    step = np.hypot(np.diff(raw["x"], axis=1), np.diff(raw["z"], axis=1))
    assert np.nanmax(step) < 0.45 * D
    trackpy.quiet()
    linked = trackpy.link(df, search_range=0.45, memory=0)
    # the hidden truth (not a trackpy input): how many tracks are one atom's whole track
    truth = pd.Series(raw["id"][pid][order], index=df.index).loc[linked.index].to_numpy()
    per_track = pd.Series(truth).groupby(linked["particle"].to_numpy()).nunique()
    mixed = int((per_track > 1).sum())
    print(f"trackpy: {per_track.size} tracks for {raw['id'].size} atoms, {mixed} mixing atoms")
    linked_tracks = granflow.tracks_from_dataframe(
        linked, pixel_size=D, frame_rate=1 / (SILO.FRAME_TAU * TAU), orifice_px=(0.0, 0.0),
        scene=scene)
    np.testing.assert_allclose(linked_tracks["time"].values, raw["t"], rtol=1e-9)
    with warnings.catch_warnings():  # the column drains: both are flagged alike
        warnings.filterwarnings("ignore", "diffusion.*not stationary", granflow.GranflowWarning)
        a = tracks.granflow.diffusion(window=WINDOW, lags=list(LAGS), cell=CELL)
        b = linked_tracks.granflow.diffusion(window=WINDOW, lags=list(LAGS), cell=CELL)
    assert a.attrs["granflow_stationary"] == b.attrs["granflow_stationary"]
    for lag in LAGS:
        ga = a.sel(lag=a["lag"][a["lag_frames"] == lag])
        gb = b.sel(lag=b["lag"][b["lag_frames"] == lag])
        va, ea = float(ga["msd_x"].item()), float(ga["msd_x_err"].item())
        vb, eb = float(gb["msd_x"].item()), float(gb["msd_x_err"].item())
        print(f"lag {lag}: ids {va / D**2:.5f} +- {ea / D**2:.5f} d^2, trackpy "
              f"{vb / D**2:.5f} +- {eb / D**2:.5f} d^2")
        assert abs(va - vb) <= 2.0 * max(ea, eb)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", granflow.GranflowWarning)
        pa = granflow.tracks.peclet(tracks.granflow.diffusion(window=WINDOW, max_lag=200,
                                                              cell=CELL))
        pb = granflow.tracks.peclet(linked_tracks.granflow.diffusion(window=WINDOW, max_lag=200,
                                                                     cell=CELL))
    print(f"Pe_x ids {float(pa['Pe_x']):.4g} +- {float(pa['Pe_x_err']):.2g}, trackpy "
          f"{float(pb['Pe_x']):.4g} +- {float(pb['Pe_x_err']):.2g}")
    assert abs(float(pa["Pe_x"]) - float(pb["Pe_x"])) <= 2.0 * max(float(pa["Pe_x_err"]),
                                                                  float(pb["Pe_x_err"]))


def _hand_speed_per_third(raw: dict[str, np.ndarray],
                          window: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Mean -dz/dt of the steps starting in ``window`` in each third of the record, and errors.

    The error is the standard error over atoms (each atom's steps summed).
    """
    _, dz, _, _, dt = _steps(raw)
    x0, x1, z0, z1 = window
    xx, zz = raw["x"][:, :-1], raw["z"][:, :-1]
    inside = (xx >= x0) & (xx <= x1) & (zz >= z0) & (zz <= z1) & np.isfinite(dz)
    n = dz.shape[1]
    v, e = np.zeros(3), np.zeros(3)
    for b in range(3):
        sl = slice(-(-b * n // 3), -(-(b + 1) * n // 3))
        use = inside[:, sl]
        s = np.where(use, -dz[:, sl] / dt[sl], 0.0).sum(1)
        c = use.sum(1)
        keep = c > 0
        v[b] = s[keep].sum() / c[keep].sum()
        resid = s[keep] - v[b] * c[keep]  # ratio estimator's per-atom residuals
        e[b] = math.sqrt(np.sum(resid**2)) / c[keep].sum()
    return v, e


def test_a_draining_window_is_flagged_as_not_stationary(tracks, field, raw):
    """The body of the column up to the final free surface drains during the record.

    The free surface falls from about 28 d to 15 d and crosses this window
    in the last third of the record: the segments there are not those of
    the first two thirds, so any stationary mean flow (the default's time
    blocks, or a field over the whole record) is not the flow of the
    moment. diffusion() must say so: the segments starting in the middle
    third do not have the mean MSD of the outer thirds, by more than 3
    bootstrap errors, so a GranflowWarning and
    ``attrs["granflow_stationary"] = 0``. The independent evidence is the
    same contrast by hand (:func:`_hand_block_contrast`: atoms held out,
    not time blocks), beyond 3 of its errors on one axis at least. (The
    mean downward speed in the window, by hand per third, is printed: here
    it stays within its errors, so it is no evidence either way.)
    """
    with pytest.warns(granflow.GranflowWarning, match="not stationary"):
        diff = tracks.granflow.diffusion(window=WINDOW, lags=list(LAGS), cell=CELL)
    assert diff.attrs["granflow_stationary"] == 0
    lag = diff.attrs["granflow_stationarity_lag_frames"]
    assert lag == max(LAGS)
    c, e = diff["block_contrast_x"].item(), diff["block_contrast_x_err"].item()
    cz, ez = diff["block_contrast_z"].item(), diff["block_contrast_z_err"].item()
    blocks = diff["msd_x_block"].sel(lag=diff["lag"][diff["lag_frames"] == lag]).values.ravel()
    print(f"window z 4-20 d, lag {lag}: <dx^2> per third {blocks / D**2} d^2, contrast x "
          f"{c:+.3f} +- {e:.3f}, z {cz:+.3f} +- {ez:.3f}")
    assert max(abs(c) / e, abs(cz) / ez) > 3.0
    hc, he = _hand_block_contrast(raw, field.sizes["x"], field.sizes["z"], lag, WINDOW)
    print(f"hand contrast x {hc[0]:+.3f} +- {he[0]:.3f}, z {hc[1]:+.3f} +- {he[1]:.3f}")
    assert np.max(np.abs(hc) / he) > 3.0
    v, ev = _hand_speed_per_third(raw, WINDOW)
    print(f"hand V per third {v * TAU / D} d/tau +- {ev * TAU / D}")
    msd, err = _hand_msd(raw, field.sizes["x"], field.sizes["z"], LAGS, WINDOW)
    for k, lag in enumerate(LAGS):
        print(f"lag {lag}: diffusion {_at(diff, lag, 'msd_x') / D**2:.5f} +- "
              f"{_at(diff, lag, 'msd_x_err') / D**2:.5f} d^2, hand {msd[k] / D**2:.5f} +- "
              f"{err[k] / D**2:.5f} d^2")
