"""Readers for data granflow did not make: LAMMPS dumps (written by LAMMPS) and PIV grids."""

from __future__ import annotations

import gzip
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import granflow
from granflow.analysis.readers import read_lammps_dump, read_piv, read_text

D = 3e-3  # grain diameter (m): the LAMMPS length unit below
G = 9.81
TAU = np.sqrt(D / G)
DT = 1e-3  # LAMMPS time step (tau)
#: The bodies start at rest at these heights (d) above the box floor; x in d.
START = {1: (-2.0, 5.0), 2: (0.0, 8.0), 3: (2.0, 11.0)}
#: LAMMPS writes custom-dump floats with %g: 6 significant digits.
PRINTED = 5e-6


@pytest.fixture(scope="module")
def scene() -> granflow.Scene:
    """A 10 d wide, 20 d tall silo: LAMMPS's box, the orifice plane at its floor."""
    return granflow.Scene(granflow.Silo(10 * D, 2 * D, 20 * D), D, 1e-4,
                          observables=("tracks",))


@pytest.fixture(scope="module")
def dumps(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three disks falling freely under g = 1 (units lj), dumped by LAMMPS itself.

    ``a.dump``: id type x y vx vy; ``b.dump``: scaled xs ys id with ITEM: TIME
    and ITEM: UNITS; ``c.dump``: y type x id. The disk above 9 d is deleted
    after 500 steps (an atom that leaves the dumps).
    """
    lammps_mod = pytest.importorskip("lammps")
    del lammps_mod
    dem = pytest.importorskip("granflow_dem._lammps")
    try:
        lammps = dem.load_lammps()
    except granflow.GranflowError as exc:
        pytest.skip(str(exc))
    out = tmp_path_factory.mktemp("lammps")
    lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    atoms = [f"create_atoms {1 if k < 3 else 2} single {x!r} {y!r} 0"
             for k, (x, y) in START.items()]
    lmp.commands_list([
        "units lj", "dimension 2", "boundary f f p", "atom_style sphere",
        "region box block -5 5 0 20 -0.5 0.5", "create_box 2 box", "comm_modify vel yes",
        "pair_style gran/hooke 2000 NULL 50 NULL 0.5 0", "pair_coeff * *",
        *atoms, "set group all diameter 1.0", "set group all density 1.27324",
        f"timestep {DT!r}", "fix g all gravity 1.0 vector 0 -1 0",
        "fix i all nve/sphere disc", "fix e all enforce2d",
        f"dump 1 all custom 100 {out / 'a.dump'} id type x y vx vy",
        f"dump 2 all custom 100 {out / 'b.dump'} xs ys id",
        "dump_modify 2 time yes units yes",
        f"dump 3 all custom 100 {out / 'c.dump'} y type x id",
        "run 500",
        "region top block EDGE EDGE 9 EDGE EDGE EDGE", "delete_atoms region top",
        "run 500",
    ])
    lmp.close()
    return out


def free_fall(t_tau: np.ndarray, pid: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact (x, z) in m of body ``pid`` at times t (tau): z = z0 - g t^2 / 2."""
    x0, z0 = START[pid]
    t = t_tau * TAU
    return np.full_like(t, x0 * D), z0 * D - 0.5 * G * t**2


def test_lammps_dump_reads_as_si_free_fall(dumps, scene):
    ds = read_lammps_dump(dumps / "a.dump", scene=scene, dt=DT,
                          units={"length": "d", "time": "tau"})
    assert ds.attrs["granflow_kind"] == "tracks"
    assert ds["particle"].values.tolist() == [1, 2, 3]
    np.testing.assert_array_equal(ds["timestep"].values, np.arange(0, 1001, 100))
    np.testing.assert_allclose(ds["time"].values, ds["timestep"].values * DT * TAU,
                               rtol=4 * np.finfo(float).eps)
    t_tau = ds["timestep"].values * DT
    seen = np.isfinite(ds["z"].values)
    # body 3 (above 9 d) was deleted after step 500: NaN from then on
    np.testing.assert_array_equal(seen[2], ds["timestep"].values <= 500)
    assert seen[:2].all()
    for k, pid in enumerate(ds["particle"].values):
        x, z = free_fall(t_tau, int(pid))
        # the dump prints 6 digits; velocity Verlet is exact for constant g
        s = seen[k]
        np.testing.assert_allclose(ds["z"].values[k, s], z[s], rtol=PRINTED, atol=1e-12)
        np.testing.assert_allclose(ds["x"].values[k, s], x[s], rtol=PRINTED, atol=1e-12)
    assert ds["x"].attrs["granflow_original_units"] == "d"
    assert ds["time"].attrs["granflow_original_units"] == "tau"
    assert ds["x"].dtype == np.float64
    assert "a.dump" in ds.attrs["granflow_source"]
    granflow.validate(ds)


def test_scaled_columns_and_item_time(dumps, scene):
    a = read_lammps_dump(dumps / "a.dump", scene=scene, dt=DT,
                         units={"length": "d", "time": "tau"})
    b = read_lammps_dump(dumps / "b.dump", scene=scene, units={"length": "d", "time": "tau"})
    np.testing.assert_allclose(b["time"].values, a["time"].values, rtol=PRINTED)
    # xs, ys are printed to 6 digits of the box fraction: box 10 d and 20 d
    np.testing.assert_allclose(b["x"].values, a["x"].values, rtol=0, atol=10 * D * PRINTED)
    np.testing.assert_allclose(b["z"].values, a["z"].values, rtol=0, atol=20 * D * PRINTED)


def test_any_column_order_types_and_atoms_that_leave(dumps, scene):
    c = read_lammps_dump(dumps / "c.dump", scene=scene, dt=DT,
                         units={"length": "d", "time": "tau"})
    a = read_lammps_dump(dumps / "a.dump", scene=scene, dt=DT,
                         units={"length": "d", "time": "tau"})
    np.testing.assert_array_equal(c["particle"].values, a["particle"].values)
    for name in ("x", "z"):  # the same 6 printed digits, NaN where deleted
        np.testing.assert_array_equal(c[name].values, a[name].values)
    t1 = read_lammps_dump(dumps / "c.dump", scene=scene, dt=DT, types=[1],
                          units={"length": "d", "time": "tau"})
    assert t1["particle"].values.tolist() == [1, 2]


HEADER = """ITEM: TIMESTEP
{step}
ITEM: NUMBER OF ATOMS
{n}
ITEM: BOX BOUNDS {bounds}
-5 5{tilt}
0 20{tilt}
-0.5 0.5{tilt}
ITEM: ATOMS {cols}
"""


def frame(step: int, rows: list[str], cols: str = "id type x y", n: int | None = None,
          bounds: str = "ff ff pp", tilt: str = "") -> str:
    head = HEADER.format(step=step, n=len(rows) if n is None else n, cols=cols,
                         bounds=bounds, tilt=tilt)
    return head + "\n".join(rows) + "\n"


GOOD = frame(0, ["1 1 0.0 5.0", "2 1 1.0 6.0"]) + frame(10, ["2 1 1.0 5.9", "1 1 0.0 4.9"])


def write(tmp_path: Path, text: str, name: str = "d.dump") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_hand_written_dump(tmp_path, scene):
    ds = read_lammps_dump(write(tmp_path, GOOD), scene=scene, dt=0.5,
                          units={"length": "mm", "time": "ms"})
    np.testing.assert_allclose(ds["time"].values, [0.0, 5e-3])
    np.testing.assert_allclose(ds["z"].values, [[5e-3, 4.9e-3], [6e-3, 5.9e-3]], rtol=1e-15)
    shifted = read_lammps_dump(write(tmp_path, GOOD), scene=scene, dt=0.5, origin=(1.0, 2.0),
                               units={"length": "mm", "time": "ms"})
    np.testing.assert_allclose(shifted["x"].values[:, 0], [-1e-3, 0.0], atol=1e-18)
    np.testing.assert_allclose(shifted["z"].values[:, 0], [3e-3, 4e-3], rtol=1e-15)
    # a triclinic box with unscaled positions is fine
    tri = frame(0, ["1 1 0.0 5.0"], bounds="xy xz yz ff ff pp", tilt=" 0")
    assert read_lammps_dump(write(tmp_path, tri), scene=scene, dt=1.0,
                            units={"length": "mm"})["particle"].size == 1


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "no frames"),
        ("ITEM: TIMESTEP\n0\nITEM: BOX BOUNDS ff ff pp\n", r"line 3: expected 'ITEM: NUMBER OF"),
        ("ITEM: TIMESTEP\nzero\n", r"line 2: the timestep must be an integer, got 'zero'"),
        (frame(0, ["1 1 0.0 5.0"], n=2), r"line 11: the frame ends after 1 of 2 atoms"),
        (frame(0, ["1 1 0.0 5.0"], n=2) + frame(5, ["1 1 0 5"]), r"ends after 1 of 2 atoms"),
        (frame(0, ["1 1 0.0 abc"]), r"line 10, column 'y': 'abc' is not a number"),
        (frame(0, ["1 1 0.0"]), r"line 10: 3 values, expected 4 \(id type x y\)"),
        (frame(0, ["1 1 0 5", "1 1 1 6"]), "atom id 1 appears more than once"),
        (frame(0, ["1.5 1 0 5"]), "column 'id' must hold integers"),
        (frame(0, ["1 0 5"], cols="type x y"), r"line 9: the ATOMS columns .* include \['id'\]"),
        (frame(0, ["1 1 0"], cols="id type x"), "no position column for 'y'"),
        (frame(5, ["1 1 0 5"]) + frame(5, ["1 1 0 5"]), "timestep 5 does not follow"),
        (frame(0, ["1 1 0 5"], bounds="xy xz yz ff ff pp", tilt=" 0", cols="id type xs ys"),
         "scaled column 'xs' in a triclinic box"),
        (frame(0, ["1 1 0 5"]).replace("-5 5", "-5"), r"line 6: a box bound line needs 2 or 3"),
        (frame(0, ["1 1 90.0 5.0"]), "outside the silo"),
    ],
)
def test_malformed_dumps_name_the_line(tmp_path, scene, text, match):
    with pytest.raises(granflow.SchemaError, match=match) as info:
        read_lammps_dump(write(tmp_path, text), scene=scene, dt=1.0, units={"length": "mm"})
    assert "\n" not in str(info.value)


def test_dump_needs_dt_without_item_time(tmp_path, scene):
    with pytest.raises(granflow.SchemaError, match="pass dt="):
        read_lammps_dump(write(tmp_path, GOOD), scene=scene, units={"length": "mm"})
    with pytest.raises(granflow.SchemaError, match="dt must be a time step > 0"):
        read_lammps_dump(write(tmp_path, GOOD), scene=scene, dt=-1.0, units={"length": "mm"})
    with pytest.raises(granflow.SchemaError, match="types= needs"):
        read_lammps_dump(write(tmp_path, GOOD.replace("id type x y", "id x y")
                               .replace("1 1 ", "1 ").replace("2 1 ", "2 ")),
                         scene=scene, dt=1.0, types=[1], units={"length": "mm"})


def test_only_regular_files_of_bounded_size(tmp_path, scene):
    with pytest.raises(granflow.SchemaError, match="not a regular file"):
        read_text(tmp_path)
    with pytest.raises(granflow.SchemaError, match="not a regular file"):
        read_text("/dev/zero")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(granflow.SchemaError, match="not a regular file"):
        read_lammps_dump(fifo, scene=scene, dt=1.0)  # returns at once, no writer needed
    with pytest.raises(granflow.SchemaError, match="a FIFO"):
        read_piv(fifo, scene=scene)
    with pytest.raises(granflow.SchemaError, match="more than the 10-byte limit"):
        read_lammps_dump(write(tmp_path, GOOD), scene=scene, dt=1.0, max_bytes=10)
    with pytest.raises(granflow.SchemaError, match="no such file"):
        read_text(tmp_path / "missing.dump")
    gz = tmp_path / "d.dump.gz"
    gz.write_bytes(gzip.compress(GOOD.encode()))
    with pytest.raises(granflow.SchemaError, match="gzip-compressed"):
        read_text(gz)
    bad = tmp_path / "latin1.txt"
    bad.write_bytes(b"x,z,u,v\n0,1,0,\xff\n")
    with pytest.raises(granflow.SchemaError, match=r"line 2: not UTF-8"):
        read_piv(bad, scene=scene)


# ---------------------------------------------------------------- PIV grids
def piv_grid(scene: granflow.Scene) -> dict[str, np.ndarray]:
    """A 6 x 4 grid in mm and mm/s with negative (measured) v in a stagnant corner."""
    xs = np.linspace(-4.0, 4.0, 6)
    zs = np.linspace(2.0, 14.0, 4)
    zz, xx = np.meshgrid(zs, xs, indexing="ij")
    v = 10.0 * np.exp(-(xx**2) / 8.0) - 1.5
    return {"x": xx, "z": zz, "u": 0.1 * xx, "v": v, "v_std": np.full(v.shape, 0.5),
            "count": np.full(v.shape, 40)}


def test_piv_csv_with_header_round_trips_to_si(tmp_path, scene, rng):
    g = piv_grid(scene)
    flat = {k: a.ravel() for k, a in g.items()}
    order = rng.permutation(flat["x"].size)[:-2]  # shuffled, two nodes masked out
    lines = ["# exported by some PIV tool", "x [mm], z [mm], u [mm/s], v [mm/s], v_std, count"]
    lines += [", ".join(repr(float(flat[k][i])) if k != "count" else str(flat[k][i])
                        for k in ("x", "z", "u", "v", "v_std", "count")) for i in order]
    path = write(tmp_path, "\n".join(lines) + "\n", "piv.csv")
    ds = read_piv(path, scene=scene, units={"length": "mm", "velocity": "mm s-1"})
    np.testing.assert_allclose(ds["x"].values, g["x"][0] * 1e-3, rtol=1e-14)
    np.testing.assert_allclose(ds["z"].values, g["z"][:, 0] * 1e-3, rtol=1e-14)
    seen = np.zeros(g["v"].size, dtype=bool)
    seen[order] = True
    seen = seen.reshape(g["v"].shape)
    np.testing.assert_allclose(ds["v"].values[seen], g["v"][seen] * 1e-3, rtol=1e-14)
    np.testing.assert_allclose(ds["u"].values[seen], g["u"][seen] * 1e-3, rtol=1e-14,
                               atol=1e-18)
    assert np.isnan(ds["v"].values[~seen]).all()
    assert (ds["count"].values[~seen] == 0).all() and (ds["count"].values[seen] == 40).all()
    assert (ds["v"].values < 0).any()  # measured backflow is kept
    assert ds["v"].attrs["granflow_original_units"] == "mm s-1"
    assert "piv.csv" in ds.attrs["granflow_source"]


def test_piv_whitespace_without_header_and_dataframe(tmp_path, scene):
    g = piv_grid(scene)
    rows = [f"{x} {z} {u} {v}" for x, z, u, v in
            zip(*(g[k].ravel() for k in ("x", "z", "u", "v")))]
    ds = read_piv(write(tmp_path, "\n".join(rows), "piv.txt"), scene=scene,
                  units={"length": "mm", "velocity": "mm s-1"})
    assert "count" not in ds and ds["v"].shape == (4, 6)
    df = pd.DataFrame({"X": g["x"].ravel(), "Y": g["z"].ravel(),
                       "v": -g["v"].ravel().astype(np.float32), "flag": 1})
    up = read_piv(df, scene=scene, columns={"x": "X", "z": "Y"}, v_positive="up",
                  units={"length": "mm", "velocity": "mm s-1"})
    # float32 input, promoted: the float32 value of v, exactly, times 1e-3
    want = -(-g["v"].astype(np.float32)).astype(np.float64) * 1e-3
    np.testing.assert_allclose(up["v"].values, want, rtol=4 * np.finfo(float).eps)
    assert up["v"].dtype == np.float64 and "u" not in up


def test_piv_in_pixels_and_frames(tmp_path, scene):
    g = piv_grid(scene)
    px, fps = 1e-4, 500.0
    df = pd.DataFrame({k: g[k].ravel() for k in ("x", "z", "v")})
    ds = read_piv(df, scene=scene, units={"length": "px", "velocity": "px frame-1",
                                          "pixel_size": px, "frame_rate": fps})
    np.testing.assert_allclose(ds["v"].values, g["v"] * px * fps, rtol=1e-14)
    np.testing.assert_allclose(ds["x"].values, g["x"][0] * px, rtol=1e-14)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("x,z,u,v\n0,1,0,1\n1,1,0,abc\n", r"line 3, column 'v': 'abc' is not a number"),
        ("x,z,u,v\n0,1,0,1\n1,1,0\n", r"line 3: 3 values, expected 4 \(x, z, u, v\)"),
        ("x,z,u,v\n0,1,0,1\n0,1,0,2\n", r"line 3: the node \(x, z\) of line 2 is given twice"),
        ("x,z,v\n0,1,1\n1,1,1\n2.5,1,1\n", "x values are not on a regular grid"),
        ("x,y,u,v\n0,1,0,1\n", r"no column 'z' \(z\); columns are \['x', 'y', 'u', 'v'\]"),
        ("x,z,v\n0,nan,1\n", r"line 2: column 'z' must be a finite number"),
        ("x,z,v,count\n0,1,1,2.5\n", "column 'count' must hold whole numbers"),
        ("x,z,v,v_std\n0,1,1,-2\n", "variable 'v_std' .* negative"),
        ("# nothing\n\n", "no data lines"),
    ],
)
def test_malformed_piv_names_line_and_column(tmp_path, scene, text, match):
    with pytest.raises(granflow.SchemaError, match=match) as info:
        read_piv(write(tmp_path, text, "bad.csv"), scene=scene,
                 units={"length": "mm", "velocity": "mm s-1"})
    assert "\n" not in str(info.value) or "problem(s)" in str(info.value)


def test_piv_bad_options(scene):
    df = pd.DataFrame({"x": [0.0], "z": [0.01], "v": [1.0]})
    with pytest.raises(granflow.SchemaError, match="v_positive must be 'down' or 'up'"):
        read_piv(df, scene=scene, v_positive="sideways")  # type: ignore[arg-type]
    with pytest.raises(granflow.SchemaError, match=r"no column 'h' \(z\)"):
        read_piv(df, scene=scene, columns={"z": "h"})
