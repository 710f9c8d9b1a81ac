"""granflow.packing: the random packing is disordered, dense, overlap-free and inside the walls."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

import granflow
from granflow.numerics import particles as gp

D = 3e-3


def _container(kind: str) -> gp.Container:
    g = (granflow.Silo(30 * D, 5.33 * D, 60 * D) if kind == "silo"
         else granflow.Hopper(30 * D, 6 * D, 45.0, 60 * D))
    return gp.Container.from_scene(granflow.Scene(g, D, 3e-3, observables=("tracks",)))


def _bulk_fraction(c: gp.Container, x, z, r, z0: float, z1: float) -> float:
    """Area fraction covered by the disks between z0 and z1 (Monte Carlo, 2e5 points)."""
    rng = np.random.default_rng(0)
    half = float(c.array[gp.GEO_L2])
    p = np.c_[rng.uniform(-half, half, 200_000), rng.uniform(z0, z1, 200_000)]
    p = p[c.inside(p[:, 0], p[:, 1])]
    dist, idx = cKDTree(np.c_[x, z]).query(p, k=4)
    return float(np.mean(np.any(dist < r[idx], axis=1)))


@pytest.mark.parametrize("kind", ["silo", "hopper"])
@pytest.mark.parametrize("poly", [0.0, 0.2])
def test_random_packing_is_dense_disordered_overlap_free_and_inside(kind: str,
                                                                    poly: float) -> None:
    c = _container(kind)
    x, z, r = gp.random_packing(c, D, 50 * D, np.random.default_rng(3), polydispersity=poly)
    x2, z2, r2 = gp.random_packing(c, D, 50 * D, np.random.default_rng(3), polydispersity=poly)
    assert np.array_equal(x, x2) and np.array_equal(z, z2) and np.array_equal(r, r2)
    assert np.all(c.inside(x, z, r * (1 - 1e-9), tol=1e-12 * D))
    assert np.all(np.abs(r - 0.5 * D) <= 0.5 * D * poly + 1e-15)
    pairs = cKDTree(np.c_[x, z]).query_pairs(2.0 * float(r.max()), output_type="ndarray")
    gap = np.hypot(*(np.c_[x, z][pairs[:, 0]] - np.c_[x, z][pairs[:, 1]]).T)
    assert np.min(gap / (r[pairs[:, 0]] + r[pairs[:, 1]])) >= 1 - 1e-6  # deposit's guard
    # measured 0.79-0.80 over three seeds in each case (Monte Carlo error 0.001)
    assert 0.77 < _bulk_fraction(c, x, z, r, 10 * D, 40 * D) < 0.83
    # disordered: mean |psi_6| measured 0.40-0.55, a jittered lattice's is above 0.95
    assert np.nanmean(gp.bond_order(x, z, r)) < 0.65
    xl, zl = gp.jittered_lattice(c, D, 50 * D, np.random.default_rng(3))
    assert np.nanmean(gp.bond_order(xl, zl, np.full(xl.size, 0.5 * D))) > 0.95
    assert 47 * D < z.max() < 58 * D  # the free surface ends near the nominal height


def test_random_packing_fills_the_paper_silo_without_overlap() -> None:
    # 12,000 grains in the paper's 67 d silo up to 179 d (about 2 s). Before the
    # orifice was closed while filling and the neighbours re-gathered after long
    # rolls, grains piled into a pocket at the orifice edge and a column rose to 930 d.
    scene = granflow.scenes.choi2005("silo", observables=("tracks",))
    c = gp.Container.from_scene(scene)
    d = scene.grain_diameter
    x, z, r = gp.random_packing(c, d, 179 * d, np.random.default_rng(1), polydispersity=0.2)
    pairs = cKDTree(np.c_[x, z]).query_pairs(2.0 * float(r.max()), output_type="ndarray")
    gap = np.hypot(*(np.c_[x, z][pairs[:, 0]] - np.c_[x, z][pairs[:, 1]]).T)
    assert np.min(gap / (r[pairs[:, 0]] + r[pairs[:, 1]])) >= 1 - 1e-6
    assert np.all(z >= r * (1 - 1e-9))  # the orifice was closed while filling
    assert 176 * d < z.max() < 186 * d
    assert 0.77 < _bulk_fraction(c, x, z, r, 20 * d, 160 * d) < 0.83


def test_random_packing_stops_at_the_lid() -> None:
    c = _container("silo")
    x, z, _ = gp.random_packing(c, D, 50 * D, np.random.default_rng(1), lid=30 * D)
    assert z.max() <= 30 * D
    assert x.size < 0.8 * c.area(50 * D) / (0.25 * math.pi * D * D)  # filling stopped


@pytest.mark.parametrize(("kwargs", "word"), [
    ({"polydispersity": -0.1}, "polydispersity"),
    ({"polydispersity": float("nan")}, "polydispersity"),
    ({"fraction": 0.95}, "fraction"), ({"fraction": float("nan")}, "fraction"),
])
def test_random_packing_rejects_bad_parameters(kwargs, word) -> None:
    with pytest.raises(granflow.ParameterError, match=word):
        gp.random_packing(_container("silo"), D, 10 * D, np.random.default_rng(0), **kwargs)


def test_bond_order_is_one_on_a_triangular_lattice() -> None:
    c = _container("silo")
    sites = gp.lattice_sites(c, D, 20 * D, 0.5 * D)
    psi = gp.bond_order(sites[:, 0], sites[:, 1], np.full(sites.shape[0], 0.5 * D))
    inner = (np.abs(sites[:, 0]) < 10 * D) & (sites[:, 1] > 2 * D) & (sites[:, 1] < 18 * D)
    assert np.allclose(psi[inner], 1.0)


# ------------------------------------------------- the kernels against the numpy code
def _band_fraction(c: gp.Container, x, z, r, z0: float, z1: float) -> float:
    """Area of the disks centred in ``z0 < z < z1``, 2 d from the walls, over that region's."""
    sel = (z > z0) & (z < z1) & c.inside(x, z, 2 * D)
    zz = np.linspace(z0, z1, 401)
    lo, hi = c.x_bounds(zz, 2 * D)
    return float(np.sum(np.pi * r[sel] ** 2) / np.trapezoid(np.maximum(hi - lo, 0.0), zz))


def _short_container(kind: str) -> gp.Container:
    g = (granflow.Silo(30 * D, 5.33 * D, 40 * D) if kind == "silo"
         else granflow.Hopper(30 * D, 6 * D, 45.0, 40 * D))
    return gp.Container.from_scene(granflow.Scene(g, D, 3e-3, observables=("tracks",)))


@pytest.mark.parametrize("kind", ["silo", "hopper"])
@pytest.mark.parametrize("poly", [0.0, 0.2])
def test_random_packing_has_the_statistics_of_the_numpy_code(kind: str, poly: float) -> None:
    # The kernel and the former numpy code (tests/packing_reference.py), four seeds each:
    # bulk area fraction, mean |psi_6|, free-surface height and grain count agree within
    # 4 standard errors of their difference (from the seed-to-seed spread, measured over
    # six seeds: fraction 0.003-0.011, |psi_6| 0.005-0.09, surface 0.3-0.6 d). Same seeds:
    # identical packings give a difference of 0; packings that part after a round-off
    # difference are independent samples, still within the tolerance.
    from packing_reference import random_packing as reference

    c = _short_container(kind)
    stats = {}
    for name, fn in (("kernel", gp.random_packing), ("numpy", reference)):
        rows = []
        for seed in range(4):
            x, z, r = fn(c, D, 30 * D, np.random.default_rng(seed), polydispersity=poly)
            pairs = cKDTree(np.c_[x, z]).query_pairs(2.0 * float(r.max()), output_type="ndarray")
            gap = np.hypot(x[pairs[:, 0]] - x[pairs[:, 1]], z[pairs[:, 0]] - z[pairs[:, 1]])
            assert np.min(gap / (r[pairs[:, 0]] + r[pairs[:, 1]])) >= 1 - 1e-6  # no overlap
            assert np.all(c.inside(x, z, r * (1 - 1e-9), tol=1e-12 * D))
            rows.append((_band_fraction(c, x, z, r, 5 * D, 25 * D),
                         float(np.nanmean(gp.bond_order(x, z, r))), float(z.max() / D), x.size))
        stats[name] = np.array(rows)
    a, b = stats["kernel"], stats["numpy"]
    sd = np.sqrt(0.5 * (a.var(axis=0, ddof=1) + b.var(axis=0, ddof=1)))
    se = sd * math.sqrt(2.0 / a.shape[0])
    assert np.all(np.abs(a.mean(axis=0) - b.mean(axis=0)) <= 4.0 * se + 1e-12), (a, b)


@pytest.mark.parametrize("poly", [0.0, 0.2])
@pytest.mark.parametrize("closed", [False, True])
def test_deposit_comes_to_rest_where_the_numpy_code_does(poly: float, closed: bool) -> None:
    # One grain dropped at given points onto a pile (over the orifice too): the same
    # rest position within round-off (1e-9 d) as the former numpy code.
    from packing_reference import deposit as reference

    c = _short_container("silo")
    x, z, r = gp.random_packing(c, D, 12 * D, np.random.default_rng(5), polydispersity=poly)
    alive = np.ones(x.size, dtype=bool)
    alive[::7] = False  # grains that left are skipped
    radii = r if poly > 0 else None
    r0 = 0.5 * D * (1 + 0.5 * poly)
    for x0 in np.linspace(-15 * D, 15 * D, 41):
        new = gp.deposit(x, z, alive, c, D, np.random.default_rng(1), x0=float(x0),
                         radii=radii, radius=r0, closed=closed)
        old = reference(x, z, alive, c, D, np.random.default_rng(1), x0=float(x0),
                        radii=radii, radius=r0, closed=closed)
        assert np.hypot(new[0] - old[0], new[1] - old[1]) <= 1e-9 * D, (x0, new, old)
    # a random drop point: one uniform draw from rng, as before
    new = gp.deposit(x, z, alive, c, D, np.random.default_rng(9), radii=radii, radius=r0)
    old = reference(x, z, alive, c, D, np.random.default_rng(9), radii=radii, radius=r0)
    assert np.hypot(new[0] - old[0], new[1] - old[1]) <= 1e-9 * D


def test_deposit_refuses_mismatched_arrays_and_other_generators() -> None:
    c = _short_container("silo")
    x = np.zeros(3)
    with pytest.raises(granflow.ParameterError, match="alive"):
        gp.deposit(x, x, np.ones(2, dtype=bool), c, D, np.random.default_rng(0))
    with pytest.raises(granflow.ParameterError, match="radii"):
        gp.deposit(x, x, np.ones(3, dtype=bool), c, D, np.random.default_rng(0),
                   radii=np.ones(4))
    with pytest.raises(granflow.ParameterError, match="Generator"):
        gp.random_packing(c, D, 10 * D, np.random.RandomState(0))  # noqa: NPY002


def test_importing_the_packing_does_not_import_numba() -> None:
    import subprocess
    import sys

    code = "import granflow.numerics.packing, sys; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
