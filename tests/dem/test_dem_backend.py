"""The ``dem`` backend with LAMMPS: a tiny silo drains steadily, stays inside, is reproducible.

The tiny silo: L = 16 d, W = 6 d (narrower 2-D orifices clog by arching), H = 26 d
(filled to 22 d: about 370 disks),
3 tau of warm-up and 8.6 tau of recording; one simulation (module fixture)
serves most tests (``tests/dem/conftest.py``), a few seconds of LAMMPS on one core.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("lammps")

import granflow
from granflow.numerics import particles as gp

D = 3e-3
L, W, H = 16 * D, 6 * D, 26 * D
TAU = math.sqrt(D / 9.81)


def _silo(**kw) -> granflow.Scene:
    return granflow.Scene(granflow.Silo(L, W, H, **kw), D, 1e-3, observables=("tracks",))


@pytest.fixture(scope="module")
def silo_tracks(dem_silo):
    """The session's tiny silo (tests/dem/conftest.py: L = 16 d, W = 6 d, H = 26 d)."""
    return dem_silo


def test_result_is_a_valid_tracks_dataset_with_provenance(silo_tracks) -> None:
    ds = silo_tracks
    granflow.validate(ds)
    assert ds.attrs["granflow_kind"] == "tracks"
    assert ds.attrs["granflow_model"] == "dem"
    assert ds.attrs["granflow_seed"] == 7
    assert ds.sizes["time"] == gp.frame_count(0.15, 125.0)
    # frame interval: a whole number of time steps, within half a step of 1/125 s
    assert abs(ds.attrs["dem_frame_interval"] - 1 / 125) <= 0.5 * 1e-4 * TAU
    assert 300 < ds.attrs["dem_grains"] < 450
    # the pile settled before the orifice opened
    assert ds.attrs["dem_settled_kinetic_energy"] < 1e-5


def test_grains_drain(silo_tracks) -> None:
    ds = silo_tracks
    assert ds.attrs["dem_reinserted"] > 10
    z = ds["z"].values
    both = np.isfinite(z[:, 0]) & np.isfinite(z[:, -1])
    fall = z[both, 0] - z[both, -1]
    # the mean fall must exceed 4 standard errors of its own scatter
    assert fall.mean() > 4 * fall.std(ddof=1) / math.sqrt(fall.size)


def test_discharge_is_positive_and_steady_within_its_block_noise(silo_tracks) -> None:
    a = silo_tracks.attrs
    J, J_err = a["dem_number_flux"], a["dem_number_flux_err"]
    assert J > 0 and 0 < J_err < 0.5 * J
    blocks = np.asarray(a["dem_number_flux_blocks"])
    assert blocks.size == 8
    # steady: the first and second halves of the record agree within 4 standard
    # errors of their difference, estimated from the spread of the 8 block rates
    # (sigma * sqrt(1/4 + 1/4)); for Gaussian block means this fails by chance
    # with probability 6e-5
    sigma = blocks.std(ddof=1)
    diff = blocks[:4].mean() - blocks[4:].mean()
    assert abs(diff) <= 4 * sigma * math.sqrt(0.5), (blocks, diff, sigma)
    # Q = grain-area flux / bulk packing fraction, errors propagated
    phi = a["dem_packing_fraction"]
    assert 0.78 < phi < 0.88  # dense random packing of bidisperse-like disks
    assert a["dem_flow_rate"] == pytest.approx(a["dem_area_flux"] / phi)
    assert a["dem_flow_rate_err"] >= a["dem_area_flux_err"] / phi
    # grain area per grain lies between the smallest and the largest grain's
    per = a["dem_area_flux"] / J
    assert math.pi / 4 * (0.9 * D) ** 2 <= per <= math.pi / 4 * (1.1 * D) ** 2


def test_no_grain_leaves_the_container_except_through_the_orifice(silo_tracks) -> None:
    ds = silo_tracks
    assert ds.attrs["dem_outside"] == 0
    x = ds["x"].values
    z = ds["z"].values
    seen = np.isfinite(x)
    # every tracked centre keeps the smallest radius (less 1 % d of contact overlap)
    # from the side walls and the floor, except over the orifice
    r_min = 0.45 * D
    assert np.all(np.abs(x[seen]) <= L / 2 - r_min + 0.01 * D)
    over_plate = seen & (np.abs(x) >= W / 2)
    assert np.all(z[over_plate] >= r_min - 0.01 * D)


def test_reinsertion_creates_no_overlap(silo_tracks) -> None:
    assert silo_tracks.attrs["dem_insert_overlap_max"] <= 1e-9


def test_reinsert_places_grains_on_the_pile_without_overlap() -> None:
    from granflow_dem._fill import _reduced_container, initial_fill, reinsert

    rng = np.random.default_rng(3)
    c = _reduced_container(_silo())
    x, z, dia = initial_fill(c, 15.0, (0.8, 1.2), rng)
    n = x.size
    slots = np.arange(0, n, max(n // 12, 1))
    alive = np.ones(n, bool)
    alive[slots] = False
    xn, zn, worst = reinsert(x.copy(), z.copy(), dia, alive, slots, c, 60.0, rng)
    assert worst <= 1e-9
    x2, z2 = x.copy(), z.copy()
    x2[slots], z2[slots] = xn, zn
    i, j = np.triu_indices(n, 1)
    gap = np.hypot(x2[i] - x2[j], z2[i] - z2[j]) - 0.5 * (dia[i] + dia[j])
    assert gap.min() >= -1e-9
    assert np.all(c.inside(xn, zn, 0.5 * dia[slots] - 1e-9))
    # deposited on top: above the median height of the others
    assert np.all(zn > np.median(np.delete(z, slots)))


def test_to_field_and_metrics_work_on_dem_tracks(silo_tracks) -> None:
    f = silo_tracks.granflow.to_field()
    granflow.validate(f)
    flux = f.granflow.flux()
    # the bulk flux integral v dx in the rows 4 d .. 16 d above the orifice
    rows = flux.sel(z=slice(4 * D, 16 * D))
    assert np.isfinite(rows).all() and float(rows.mean()) > 0
    x2 = f.granflow.variance()
    assert np.isfinite(x2.sel(z=slice(2 * D, 16 * D))).any()




def _tiny_run(seed: int):
    scene = granflow.Scene(granflow.Silo(10 * D, 5 * D, 16 * D), D, 1e-3,
                           observables=("tracks",))
    return granflow.solve(scene, model="dem", seed=seed, settle=0.05, warmup=0.02,
                          duration=0.024)


def test_same_seed_same_result_and_another_seed_differs() -> None:
    a = _tiny_run(11)
    b = _tiny_run(11)
    c = _tiny_run(12)
    np.testing.assert_array_equal(a["x"].values, b["x"].values)
    np.testing.assert_array_equal(a["z"].values, b["z"].values)
    np.testing.assert_array_equal(a["particle"].values, b["particle"].values)
    for key in ("dem_number_flux", "dem_area_flux", "dem_packing_fraction"):
        assert a.attrs[key] == b.attrs[key] or (
            math.isnan(a.attrs[key]) and math.isnan(b.attrs[key]))
    assert a["x"].shape != c["x"].shape or not np.array_equal(
        np.nan_to_num(a["x"].values), np.nan_to_num(c["x"].values))


def test_hopper_drains_and_keeps_grains_inside_the_funnel() -> None:
    scene = granflow.Scene(granflow.Hopper(16 * D, 6 * D, 60.0, 26 * D), D, 1e-3,
                           observables=("tracks",))
    ds = granflow.solve(scene, model="dem", seed=5, warmup=0.03, duration=0.05)
    granflow.validate(ds)
    assert ds.attrs["dem_outside"] == 0
    assert ds.attrs["dem_number_flux"] > 0
    x = ds["x"].values
    z = ds["z"].values
    seen = np.isfinite(x)
    th = math.radians(60.0)
    z_t = (L - W) / 2 * math.tan(th)
    xs, zs = np.abs(x[seen]), z[seen]
    # centre at least r_min from the side walls and from the funnel wall, the
    # segment from the orifice edge (W/2, 0) to (L/2, z_t) (mirrored: both sides)
    ex, ez = L / 2 - W / 2, z_t
    t = np.clip(((xs - W / 2) * ex + zs * ez) / (ex**2 + ez**2), 0.0, 1.0)
    to_funnel = np.hypot(xs - W / 2 - t * ex, zs - t * ez)
    above = zs * ex - (xs - W / 2) * ez > 0  # on the container's side of the funnel
    assert np.all(above | (zs >= z_t))
    dist = np.minimum(L / 2 - xs, to_funnel)
    assert np.all(dist >= 0.45 * D - 0.01 * D)


def test_lammps_errors_become_one_line_granflow_errors() -> None:
    from granflow_dem._lammps import DemError, PythonEngine
    from granflow_dem.model import DemModel

    backend = DemModel()
    scene = _silo()
    cfg = backend._config(scene, backend.check_params({}))
    lay = backend._layout(scene, cfg)
    engine = PythonEngine(lay, np.array([0.0, 2.0]), np.array([1.0, 1.0]), np.ones(2))
    try:
        with pytest.raises(DemError) as info:
            engine.command_list(["no_such_lammps_command 1"])
        assert "\n" not in str(info.value) and "no_such_lammps_command" in str(info.value)
        assert isinstance(info.value, granflow.GranflowError)
        engine.place(np.array([1]), np.array([1e6]), np.array([1.0]))  # outside the box
        with pytest.raises(DemError) as info:
            engine.run(10)
        assert "\n" not in str(info.value)
    finally:
        engine.close()


# -- the external-executable engine ------------------------------------------------
def _lmp() -> str | None:
    import shutil
    import sys
    from pathlib import Path

    found = shutil.which("lmp")
    if found:
        return found
    venv = Path(sys.executable).parent / "lmp"  # pip's lammps wheel installs it here
    return str(venv) if venv.exists() else None


def test_input_script_holds_the_physics_and_the_protocol(tmp_path) -> None:
    from granflow_dem._external import input_files
    from granflow_dem._fill import _reduced_container, initial_fill
    from granflow_dem.model import DemModel

    backend = DemModel()
    scene = _silo()
    cfg = backend._config(scene, backend.check_params({"seed": 1}))
    lay = backend._layout(scene, cfg)
    c = _reduced_container(scene)
    x, z, dia = initial_fill(c, cfg["top"], cfg["d_range"], np.random.default_rng(1))
    script = input_files(lay, cfg, x, z, dia, c, 99, tmp_path).read_text()
    assert "dimension 2" in script and "atom_style sphere" in script
    k_t = 2.0 / 7.0 * 2e5
    assert f"pair_style gran/hooke/history 200000.0 {k_t!r} 50.0 25.0 0.5 1" in script
    assert "fix side all wall/gran hooke/history" in script
    assert "timestep 0.0001" in script
    assert "fix cover all wall/gran/region" in script and "unfix cover" in script
    assert "region plateL block" in script and "region plateR block" in script
    assert "overlap 1.1" in script and "create_atoms 1 random" in script
    assert f"dump frames all custom {cfg['steps_frame']} dem.dump id x y radius" in script
    data = (tmp_path / "dem.data").read_text().splitlines()
    assert f"{x.size} atoms" in data


def test_hopper_script_has_funnel_wedges(tmp_path) -> None:
    from granflow_dem._external import input_files
    from granflow_dem._fill import _reduced_container, initial_fill
    from granflow_dem.model import DemModel

    backend = DemModel()
    scene = granflow.Scene(granflow.Hopper(16 * D, 6 * D, 45.0, 26 * D), D, 1e-3,
                           observables=("tracks",))
    cfg = backend._config(scene, backend.check_params({"seed": 1}))
    lay = backend._layout(scene, cfg)
    c = _reduced_container(scene)
    x, z, dia = initial_fill(c, cfg["top"], cfg["d_range"], np.random.default_rng(1))
    script = input_files(lay, cfg, x, z, dia, c, 99, tmp_path).read_text()
    assert "region wedgeR prism 3.0" in script and "region wedgeL prism" in script
    assert "region plateL" not in script  # a hopper has no flat bottom plate


def test_bad_executable_is_a_parameter_error() -> None:
    with pytest.raises(granflow.ParameterError, match="executable"):
        _tiny(executable="/no/such/lmp")


def test_failing_executable_gives_a_one_line_error(tmp_path) -> None:
    fake = tmp_path / "lmp"
    fake.write_text("#!/bin/sh\necho 'ERROR: something broke (src/x.cpp:1)' >&2\nexit 1\n")
    fake.chmod(0o755)
    from granflow_dem._lammps import DemError

    with pytest.raises(DemError) as info:
        _tiny(executable=str(fake))
    assert "\n" not in str(info.value) and "something broke" in str(info.value)


def _tiny(**kw):
    scene = granflow.Scene(granflow.Silo(10 * D, 5 * D, 16 * D), D, 1e-3,
                           observables=("tracks",))
    return granflow.solve(scene, model="dem", seed=11, settle=0.05, warmup=0.02,
                          duration=0.024, **kw)


@pytest.mark.parametrize("ranks", [1, 2])
def test_external_lmp_runs_the_same_protocol(ranks) -> None:
    import shutil

    lmp = _lmp()
    if lmp is None:
        pytest.skip("no lmp executable")
    if ranks > 1 and not (shutil.which("mpirun") or shutil.which("mpiexec")):
        pytest.skip("no mpirun")
    ds = _tiny(executable=lmp, mpi_ranks=ranks)
    granflow.validate(ds)
    assert f"{ranks} MPI rank(s)" in ds.attrs["granflow_method"]
    assert ds.attrs["dem_outside"] == 0
    assert ds.sizes["time"] == gp.frame_count(0.024, 125.0)
    assert 0.75 < ds.attrs["dem_packing_fraction"] < 0.9


def test_dem_tracks_archive_round_trip(silo_tracks, tmp_path) -> None:
    path = granflow.to_netcdf(silo_tracks, tmp_path / "dem.nc")
    back = granflow.open_dataset(path)
    granflow.validate(back)
    for key in ("dem_flow_rate", "dem_flow_rate_err", "dem_number_flux", "dem_k_n"):
        assert float(back.attrs[key]) == pytest.approx(float(silo_tracks.attrs[key]))
    np.testing.assert_allclose(back.attrs["dem_number_flux_blocks"],
                               silo_tracks.attrs["dem_number_flux_blocks"])
    np.testing.assert_array_equal(back["x"].values, silo_tracks["x"].values)


@pytest.mark.parametrize(
    "geometry",
    [granflow.Hopper(16 * D, 6 * D, 90.0, 26 * D), granflow.Silo(16 * D, 6 * D, 26 * D,
                                                               orifice_center=4 * D)],
    ids=["vertical-channel", "off-centre-orifice"],
)
def test_hard_geometries_drain_and_stay_inside(geometry) -> None:
    scene = granflow.Scene(geometry, D, 1e-3, observables=("tracks",))
    ds = granflow.solve(scene, model="dem", seed=2, settle=0.1, warmup=0.03, duration=0.03)
    granflow.validate(ds)
    a = ds.attrs
    assert a["dem_outside"] == 0 and a["dem_reinserted"] > 0
    assert a["dem_insert_overlap_max"] <= 1e-9
    # no grain above the lid: the pile never overflows the container
    assert np.nanmax(ds["z"].values) <= geometry.height - 0.45 * D


def test_trimming_deletes_grains_but_keeps_the_others_motion() -> None:
    from granflow_dem._fill import _reduced_container, initial_fill
    from granflow_dem._lammps import PythonEngine
    from granflow_dem.model import DemModel

    backend = DemModel()
    scene = _silo()
    cfg = backend._config(scene, backend.check_params({}))
    lay = backend._layout(scene, cfg)
    x0, z0, dia = initial_fill(_reduced_container(scene), 12.0, cfg["d_range"],
                               np.random.default_rng(2))
    engine = PythonEngine(lay, x0, z0, dia)
    try:
        engine.run(3000)  # falling and colliding: velocities and contact histories set
        x, z, vx, vz = engine.state()
        top = np.argsort(z)[-10:]
        keep = np.setdiff1d(np.arange(x.size), top)
        engine.delete(top)
        assert engine.n == x.size - 10
        x2, z2, vx2, vz2 = engine.state()
        # the same grains, in the same order, with their positions and velocities
        for before, after in ((x, x2), (z, z2), (vx, vx2), (vz, vz2)):
            np.testing.assert_array_equal(after, before[keep])
        assert np.any(vz2 != 0.0)
        radius = engine.lmp.numpy.extract_atom("radius")[: engine.n]
        tags = engine.lmp.numpy.extract_atom("id")[: engine.n]
        np.testing.assert_array_equal(2 * radius[np.argsort(tags)], dia[keep])
        engine.run(100)  # the simulation goes on with the remaining grains
        assert np.all(np.isfinite(engine.state()[1]))
    finally:
        engine.close()
