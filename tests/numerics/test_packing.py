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
