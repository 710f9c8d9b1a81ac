"""The ``spot`` backend: kernels against the numpy reference, physics, contract."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.special import erf

import granflow
from granflow.numerics import particles as gp

D = 3e-3
Q = 3e-3
W = 5.33 * D
B = 1.3 * D


def _silo(L: float = 30 * D, H: float = 60 * D, window=None) -> granflow.Scene:
    return granflow.Scene(granflow.Silo(L, W, H), D, Q, window=window, observables=("tracks",))


def _hopper() -> granflow.Scene:
    return granflow.Scene(granflow.Hopper(30 * D, 6 * D, 45.0, 40 * D), D, Q,
                          observables=("tracks",))


# -- kernels against the numpy reference ------------------------------------------------
def _state(scene: granflow.Scene, seed: int, top: float = 20 * D, squeeze: float = 0.985):
    from granflow_spot import _kernels as K

    c = gp.Container.from_scene(scene)
    rng = np.random.default_rng(seed)
    px, pz = gp.jittered_lattice(c, D, top, rng)
    # squeeze the packing a little so that relaxation has overlaps to remove
    px *= squeeze
    pz *= squeeze
    n = px.size
    g = K.Grains(px, pz, np.full(n, 0.5 * D), np.ones(n, bool))
    return K, g, _cells(K, g, c.array, top + 12 * D), c.array, K.work_arrays(n), rng


def _cells(K, g, geo: np.ndarray, height: float):
    """A cell list of the grains ``g`` over the container's width and ``height`` (m)."""
    n = g.px.size
    h = 1.25 * D  # >= the largest contact distance, 1.2 d at polydispersity 0.2 (as the model)
    L2 = geo[gp.GEO_L2]
    ncx = int(math.ceil((2 * L2 + 2 * D) / h)) + 1
    ncz = int(math.ceil(height / h)) + 1
    cells = K.Cells(np.array([-L2 - D, -D, h, ncx, ncz]), np.full(ncx * ncz, -1, np.int64),
                    np.full(n, -1, np.int64), np.full(n, -1, np.int64), np.full(n, -1, np.int64))
    K.build_cells(g, cells)
    return cells


def _params(K, w: float, rs: float = 2.5 * D, alpha: float = 0.8, z_meas: float = 1.0,
            dzs: float = 0.1 * D, relax: int = 1, relax_tol: float = 0.0):
    return K.SpotParams(D, 1.3 * D, w, rs, dzs, D, relax, alpha, relax_tol, z_meas)


@pytest.mark.parametrize(("scene", "poly"), [(_silo(), 0.0), (_hopper(), 0.0), (_silo(), 0.2)],
                         ids=["silo", "hopper", "silo-polydisperse"])
def test_numba_spot_move_and_relaxation_agree_with_the_numpy_reference(scene, poly) -> None:
    from granflow_spot._reference import relax_np, spot_move_np

    K, g, cells, geo, work, rng = _state(scene, 4)
    if poly:  # diameters uniform in d (1 +- poly), each centre then kept inside
        from granflow.numerics import walls

        g.rad[:] = 0.5 * D * (1 + poly * (2 * rng.random(g.rad.size) - 1))
        g.px[:], g.pz[:] = walls.clamp(g.px, g.pz, geo, g.rad)
        K.build_cells(g, cells)
    rad = g.rad
    x, z, alive = g.px.copy(), g.pz.copy(), g.alive.copy()
    w, rs, alpha = 0.05, 2.5 * D, 0.8  # a large w makes every difference visible
    n_exit = 0
    # spots near the orifice (exits, floor and corners), at a wall, and in the bulk
    # (w = 3: strong pushes at the orifice, so that grains leave); w = 1 with a step of
    # d over the plate: no grain may tunnel through it
    centres = [(0.0, 0.5 * D, 3.0), (1.5 * D, 1.0 * D, 3.0), (-0.5 * D, 0.2 * D, 3.0),
               (8.0 * D, 1.0 * D, 1.0), (-13.5 * D, 8 * D, w), (2 * D, 10 * D, w)]
    centres += [(rng.uniform(-12, 12) * D, rng.uniform(0, 18) * D, w) for _ in range(20)]
    moved_any = False
    pairs = K.pair_arrays(g.px.size)  # the sweeps' neighbour lists, kept across the loop
    for mx, mz, w in centres:
        dx, dz = rng.normal(0, 0.5) * D, (1.0 if w == 1.0 else 0.1) * D
        p = _params(K, w, rs, alpha)
        n_exit = K.spot_move(g, cells, geo, work, p, K.Move(mx, mz, dx, dz), n_exit)
        x, z, alive = spot_move_np(x, z, rad, alive, geo, w, rs, mx, mz, dx, dz)
        np.testing.assert_allclose(g.px, x, rtol=0, atol=1e-12 * D)
        np.testing.assert_allclose(g.pz, z, rtol=0, atol=1e-12 * D)
        assert np.array_equal(g.alive, alive)
        before = g.px.copy()
        n_exit = K.relax_step(g, cells, geo, work, pairs, p, K.Region(mx, mz, rs + D), n_exit)
        x, z, alive = relax_np(x, z, rad, alive, geo, alpha, mx, mz, rs + D)
        moved_any |= bool(np.any(before != g.px))
        np.testing.assert_allclose(g.px, x, rtol=0, atol=1e-12 * D)
        np.testing.assert_allclose(g.pz, z, rtol=0, atol=1e-12 * D)
        assert np.array_equal(g.alive, alive)
    assert moved_any
    assert n_exit == np.count_nonzero(~alive)
    assert work.stats[K.ST_EXITS] == n_exit
    if scene.geometry.kind == "silo":
        assert n_exit > 0  # the spots at the orifice drained some grains
    _assert_legal(g.px[g.alive], g.pz[g.alive], rad[g.alive], geo)


def _assert_legal(x, z, rad, geo, tol: float = 1e-9 * D) -> None:
    """Every centre inside, its distance to every wall segment >= its radius - tol."""
    from numerics.test_walls import _interior, _wall_distance

    assert np.all(_interior(x, z, geo))
    gap = _wall_distance(x, z, geo) - rad
    assert gap.min() >= -tol, gap.min()


@pytest.mark.parametrize("scene", [_silo(), _hopper()], ids=["silo", "hopper"])
def test_no_grain_tunnels_through_the_plate_or_the_funnel_at_w_1(scene) -> None:
    # The reproducer: w = 1, dz_s = d (both the largest legal values), a spot
    # centred over the plate (silo) or the funnel (hopper) at x = 8 d: before the fix,
    # clamp_inside left any centre below z = 0 alone whatever its x, and every such grain
    # counted as an exit (5 of 5 at |x| = 6.3-10.3 d against an orifice |x| < 2.67 d).
    # Straight-down moves: an exit's position is where it crossed the orifice plane.
    K, g, cells, geo, work, rng = _state(scene, 5, squeeze=1.0)
    p = _params(K, 1.0, dzs=D)
    n_exit = 0
    W2 = 0.5 * scene.geometry.orifice
    for mx in (8.0, -8.0, 4.0, 3.0, 1.0, 0.0):
        for mz in (0.5, 1.0, 2.0, 3.0):
            start = n_exit
            x_before = g.px.copy()
            n_exit = K.spot_move(g, cells, geo, work, p, K.Move(mx * D, mz * D, 0.0, D), n_exit)
            left = work.exitq[start:n_exit]
            assert np.all(np.abs(x_before[left]) <= W2 - g.rad[left] + 1e-12 * D)
    assert n_exit > 0  # the spots over the orifice drained grains
    assert np.all(np.abs(g.px[~g.alive]) < W2)
    _assert_legal(g.px[g.alive], g.pz[g.alive], g.rad[g.alive], geo)
    # with sideways steps too: every exit crossed the orifice plane inside the orifice
    for _ in range(300):
        mx, mz = rng.uniform(-12, 12) * D, rng.uniform(0, 4) * D
        start = n_exit
        x0, z0 = g.px.copy(), g.pz.copy()
        dx = rng.normal(0, 1.6) * D
        n_exit = K.spot_move(g, cells, geo, work, p, K.Move(mx, mz, dx, D), n_exit)
        left = work.exitq[start:n_exit]
        cross = x0[left] - dx * z0[left] / D  # the straight path crosses z = 0 there
        assert np.all(np.abs(cross) <= W2 - g.rad[left] + 1e-12 * D)
    _assert_legal(g.px[g.alive], g.pz[g.alive], g.rad[g.alive], geo)


@pytest.mark.parametrize("scene", [_silo(), _hopper()], ids=["silo", "hopper"])
def test_spot_centres_cover_the_whole_orifice_below_the_buffer_height(scene) -> None:
    # The Kinematic Model's source is a uniform speed over the whole orifice, so a spot
    # centre may be anywhere over it near z = 0; keeping the 1 d buffer from the orifice
    # corners narrowed the source to W - 2 d there and lowered the fitted b near the
    # orifice by about 0.1 d. Above the buffer height it keeps the buffer from the walls.
    from granflow.numerics import walls
    from granflow_spot import _kernels as K

    geo = gp.Container.from_scene(scene).array
    buf = D
    W2 = 0.5 * scene.geometry.orifice
    L2 = 0.5 * scene.geometry.width
    for z in (-2.5 * D, -0.5 * D, 0.0, 0.3 * D, 0.99 * D):
        lo, hi = K.spot_x_range(z, geo, buf)
        assert lo <= -W2 + 1e-12 * D and hi >= W2 - 1e-12 * D, (z / D, lo / D, hi / D)
        assert lo >= -L2 + buf - 1e-12 * D and hi <= L2 - buf + 1e-12 * D
    for z in (1.01 * D, 3 * D, 10 * D):  # the walls' range with the buffer, unchanged
        lo, hi = K.spot_x_range(z, geo, buf)
        wlo, whi = walls.x_range(z, geo, buf)
        assert math.isclose(lo, float(wlo), abs_tol=1e-12 * D)
        assert math.isclose(hi, float(whi), abs_tol=1e-12 * D)


def test_cell_lists_stay_consistent_through_moves() -> None:
    K, g, cells, geo, work, rng = _state(_silo(), 9)
    p = _params(K, 0.3)
    for _ in range(200):
        K.spot_move(g, cells, geo, work, p, K.Move(rng.uniform(-10, 10) * D,
                                                   rng.uniform(0, 15) * D, rng.normal() * D,
                                                   0.1 * D), 0)
    for i in np.flatnonzero(g.alive):
        assert cells.pcell[i] == K.cell_of(g.px[i], g.pz[i], cells.grid)


def test_a_swapped_kernel_argument_does_not_compile() -> None:
    # the kernels take named records: the cells where the grains belong is a typing error
    from numba.core.errors import TypingError

    K, g, cells, geo, work, _ = _state(_silo(), 3)
    with pytest.raises(TypingError):
        K.spot_move(cells, g, geo, work, _params(K, 0.1), K.Move(0.0, D, 0.0, 0.1 * D), 0)


def _compress(K, g, cells, geo, reg, factor: float) -> None:
    """Pull the grains of the region ``reg`` towards its centre by ``factor`` (kept inside)."""
    from granflow.numerics import walls

    inside = g.alive & ((g.px - reg.cx) ** 2 + (g.pz - reg.cz) ** 2 < reg.radius ** 2)
    x = reg.cx + factor * (g.px[inside] - reg.cx)
    z = reg.cz + factor * (g.pz[inside] - reg.cz)
    g.px[inside], g.pz[inside] = walls.clamp(x, z, geo, g.rad[inside])
    K.build_cells(g, cells)


@pytest.mark.parametrize(("squeeze", "factor"), [(0.97, 1.0), (1.0, 0.9)],
                         ids=["squeezed-3%", "region-compressed-10%"])
def test_restricted_sweeps_relax_as_full_sweeps_do(squeeze: float, factor: float) -> None:
    # relax_region sweeps every movable grain once, then, unless a check finds no pair
    # above relax_tol, makes repair sweeps in which only the pairs overlapping by more
    # than relax_tol push, over only the grains the sweep before pushed and the movable
    # grains around them, reading the neighbour lists (made again once a grain has moved
    # more than half their margin, 0.1 d: the compressed region, whose edge grains move
    # back by up to 0.4 d; squeezed by 3 % no grain moved 0.1 d): the same displacements as one
    # full sweep and then repair sweeps of every movable grain with brute-force
    # neighbours (the numpy reference), so the two end in the same state
    scene = _silo()
    K, g, cells, geo, work, _ = _state(scene, 6, squeeze=squeeze)
    p = _params(K, 0.05, relax_tol=1e-4)
    reg = K.Region(1.0 * D, 8.0 * D, 4.0 * D)
    _compress(K, g, cells, geo, reg, factor)
    x, z, alive = g.px.copy(), g.pz.copy(), g.alive.copy()
    movable = alive & ((x - reg.cx) ** 2 + (z - reg.cz) ** 2 < reg.radius ** 2)
    K.relax_region(g, cells, geo, work, K.pair_arrays(x.size), p, reg, 0)
    sweeps = int(work.stats[K.ST_SWEEPS])
    assert sweeps > 3
    if factor < 1.0:
        assert work.stats[K.ST_REBUILDS] > 0  # the lists were made again
    # the same number of sweeps of the movable set (fixed when the relaxation starts)
    for k in range(sweeps):
        x, z, alive = _relax_with_fixed(x, z, g.rad, alive, geo, 0.8, movable,
                                        0.0 if k == 0 else 1e-4)
    np.testing.assert_allclose(g.px, x, rtol=0, atol=1e-10 * D)
    np.testing.assert_allclose(g.pz, z, rtol=0, atol=1e-10 * D)
    assert work.stats[K.ST_WORST] <= 1e-4
    assert work.stats[K.ST_STALLS] == 0


def _worst_pair_with(x, z, rad, alive, movable) -> float:
    """Brute force: the worst overlap of a pair with a movable grain, over its contact distance."""
    idx = np.flatnonzero(movable & alive)
    others = np.flatnonzero(alive)
    r = np.hypot(x[idx, None] - x[None, others], z[idx, None] - z[None, others])
    c = rad[idx, None] + rad[None, others]
    rel = np.where(idx[:, None] != others[None, :], (c - r) / c, -np.inf)
    return float(rel.max())


@pytest.mark.parametrize(("factor", "poly"), [(0.95, 0.0), (0.93, 0.2), (0.9, 0.2)],
                         ids=["compressed-5%", "compressed-7%-polydisperse",
                              "compressed-10%-polydisperse"])
def test_relaxation_leaves_no_pair_overlapping_above_its_tolerance(factor, poly) -> None:
    # The guarantee, pair by pair against brute force: after relax_region with
    # relax_tol = 1 %, no pair with a movable grain overlaps by more than 1 % of its
    # contact distance (the check that ends a relaxation reads the pair lists of its
    # first sweep, so a pair missing from them would show here), and the grains
    # outside the region did not move. Regions in the bulk, at the walls and at the
    # orifice, each first compressed towards its centre by 5-10 % (overlaps above 1.2 %,
    # so the test can fail; at 10 % edge grains move back by more than half the lists'
    # margin, so the lists are made again).
    K, g, cells, geo, work, rng = _state(_silo(), 11, squeeze=1.0)
    if poly:
        from granflow.numerics import walls

        g.rad[:] = 0.5 * D * (1 + 0.5 * poly * (2 * rng.random(g.rad.size) - 1))
        g.rad[:] = np.minimum(g.rad, 0.5 * D)  # no overlap before the compression
        g.px[:], g.pz[:] = walls.clamp(g.px, g.pz, geo, g.rad)
        K.build_cells(g, cells)
    pairs = K.pair_arrays(g.px.size)
    p = _params(K, 0.05, relax_tol=0.01)
    centres = [(0.0, 1.0), (-13.0, 6.0), (13.5, 12.0)]
    centres += [(rng.uniform(-12, 12), rng.uniform(2, 16)) for _ in range(6)]
    n_exit = 0
    for cx, cz in centres:
        reg = K.Region(cx * D, cz * D, rng.uniform(2.5, 5.0) * D)
        _compress(K, g, cells, geo, reg, factor)
        x, z, alive = g.px.copy(), g.pz.copy(), g.alive.copy()
        movable = alive & ((x - reg.cx) ** 2 + (z - reg.cz) ** 2 < reg.radius ** 2)
        assert _worst_pair_with(x, z, g.rad, alive, movable) > 0.012
        stalls = work.stats[K.ST_STALLS]
        n_exit = K.relax_region(g, cells, geo, work, pairs, p, reg, n_exit)
        assert work.stats[K.ST_STALLS] == stalls
        # the check's worst overlap is the brute-force one (to round-off), within 1 %
        worst = _worst_pair_with(g.px, g.pz, g.rad, g.alive, movable)
        assert worst <= 0.01 + 1e-12
        assert work.stats[K.ST_WORST] == pytest.approx(worst, abs=1e-12)
        fixed = ~movable & alive
        assert np.array_equal(g.px[fixed], x[fixed]) and np.array_equal(g.pz[fixed], z[fixed])
    assert work.stats[K.ST_CHECKS] == len(centres)
    if factor < 0.95:
        assert work.stats[K.ST_REBUILDS] > 0
    _assert_legal(g.px[g.alive], g.pz[g.alive], g.rad[g.alive], geo)


def test_cached_kernels_older_than_a_kernel_source_are_dropped(tmp_path) -> None:
    # numba's cache checks only the file of the function it compiled: run_spots inlines
    # _relax, _pairs, _cells and toolkit modules, so an index older than any of them is
    # stale (a git pull changing only _relax kept the old relaxation running). Found:
    # the older index and its data file; kept: an index written after the sources.
    import os

    from granflow_spot import _kernels as K

    src = tmp_path / "_relax.py"
    src.write_text("# a kernel source\n")
    t = os.stat(src).st_mtime
    files = {name: tmp_path / name for name in (
        "_relax.f-10.py311.nbi", "_relax.f-10.py311.1.nbc", "_relax.f-10.py311.2.nbc",
        "_cells.g-20.py311.nbi", "_cells.g-20.py311.1.nbc")}
    for name, f in files.items():
        f.write_bytes(b"")
        age = -100 if name.startswith("_relax") else 100
        os.utime(f, (t + age, t + age))
    stale = sorted(K._stale_files(str(tmp_path), [str(src)]))
    assert stale == sorted(str(files[n]) for n in files if n.startswith("_relax"))
    assert K._stale_files(str(tmp_path / "missing"), [str(src)]) == []
    # the package's own cache holds no stale kernel once the kernels have run
    granflow.solve(_silo(10 * D, 25 * D), model="spot", duration=0.01, seed=2)
    here = os.path.dirname(K.__file__)
    sources = [os.path.join(here, f) for f in ("_cells.py", "_kernels.py", "_pairs.py",
                                                 "_relax.py")]
    assert K._stale_files(K.run_spots._cache._cache_path, sources) == []


def test_a_pair_at_the_tolerance_to_rounding_ends_the_relaxation_at_its_check() -> None:
    # One movable grain pinched symmetrically between two fixed ones, each pair at an
    # overlap that exceeds relax_tol by a rounding of the square root but not in squares
    # (the test that lists and pushes pairs): the first sweep moves nothing (symmetric),
    # the check finds "worst > tol" and no pair to repair. It must end there, counted as
    # a check; before, the repair loop ran 399 empty sweeps and counted nothing (review
    # of the repair sweeps, 2026-12-22).
    from granflow_spot import _kernels as K

    tol = 0.01
    q_tol = (1 - tol) ** 2
    a0 = (1 - tol) * D
    gaps = [a0 + k * np.spacing(a0) for k in range(-40, 41)]
    gap = next(a for a in gaps
               if 1.0 - math.sqrt(a * a / (D * D)) > tol and not a * a < q_tol * D * D)
    scene = _silo(30 * D, 60 * D)
    geo = gp.Container.from_scene(scene).array
    z0 = 10 * D
    px, pz = np.array([0.0, -gap, gap]), np.full(3, z0)
    g = K.Grains(px, pz, np.full(3, 0.5 * D), np.ones(3, bool))
    cells = _cells(K, g, geo, 30 * D)
    work = K.work_arrays(3)
    p = _params(K, 0.0, relax=10, relax_tol=tol)
    K.relax_region(g, cells, geo, work, K.pair_arrays(3), p, K.Region(0.0, z0, 0.3 * D), 0)
    assert work.stats[K.ST_CHECKS] == 1 and work.stats[K.ST_STALLS] == 0
    assert work.stats[K.ST_SWEEPS] == 1  # the first sweep only
    assert work.stats[K.ST_WORST] == pytest.approx(tol, abs=1e-12)


def test_the_relaxation_region_follows_the_spot_path() -> None:
    # run_spots relaxes the union of the disks of radius rs + d around the midpoints of the
    # steps since the last relaxation (relax_path), not a disk around the whole path: ten
    # zigzag steps of block moves (w = 0.05, so that they overlap), then the relaxation.
    # A grain outside every disk never moves; grains inside one, outside every spot
    # (no block move shifted them), do; and the 1 % guarantee holds pair by pair.
    K, g, cells, geo, work, rng = _state(_silo(), 17, squeeze=1.0)
    rs = 2.5 * D
    p = _params(K, 0.05, rs=rs, relax=10, relax_tol=0.01)
    pairs = K.pair_arrays(g.px.size)
    assert K.ensure_pairs(g, cells, work, pairs, p)
    sx, sz, mids = 0.5 * D, 6.0 * D, []
    for _ in range(10):
        dx = float(np.clip(rng.normal(0.0, 0.5), -1.0, 1.0)) * D
        mids.append((sx + 0.5 * dx, sz + 0.05 * D))
        K.spot_move(g, cells, geo, work, p, K.Move(*mids[-1], dx, 0.1 * D), 0)
        sx, sz = sx + dx, sz + 0.1 * D
    mx, mz = np.array(mids).T
    x, z, alive = g.px.copy(), g.pz.copy(), g.alive.copy()
    dist = np.hypot(x[:, None] - mx[None, :], z[:, None] - mz[None, :]).min(axis=1)
    movable = alive & (dist < rs + D)
    assert _worst_pair_with(x, z, g.rad, alive, movable) > 0.012  # the moves overlap
    path = K.Path(mx, mz, np.full(mx.size, rs + D), mx.size)
    K.relax_path(g, cells, geo, work, pairs, p, path, 0)
    assert work.stats[K.ST_MOVABLE] == np.count_nonzero(movable)
    # the old region, rs + d + l/2 around the chord's midpoint, held about 1.9 times more
    chord = 0.5 * (mx[0] + mx[-1]), 0.5 * (mz[0] + mz[-1])
    length = np.hypot(np.diff(mx), np.diff(mz)).sum() + 0.1 * D
    in_disk = np.hypot(x - chord[0], z - chord[1]) < rs + D + 0.5 * length
    assert np.count_nonzero(in_disk & alive & ~movable) > 0.2 * np.count_nonzero(movable)
    moved = (g.px != x) | (g.pz != z)
    assert not np.any(moved & ~movable)
    assert np.any(moved & movable & (dist > rs))  # a grain no block move shifted
    assert _worst_pair_with(g.px, g.pz, g.rad, g.alive, movable) <= 0.01 + 1e-12
    assert work.stats[K.ST_STALLS] == 0
    _assert_legal(g.px[g.alive], g.pz[g.alive], g.rad[g.alive], geo)


def test_neighbour_lists_hold_every_pair_within_the_margin() -> None:
    # The relaxation's lists (kept across relaxations) against brute force, in a packing
    # of diameters 0.8-1.2 d: every live pair closer than its contact distance plus the
    # margin is listed, from both sides, and no other. Two 1.2 d grains 1.3 d apart can
    # be two 1.25 d cells apart, so a search of the 3x3 cells alone misses them.
    from granflow.numerics import walls

    K, g, cells, geo, work, rng = _state(_silo(), 13, squeeze=1.0)
    g.rad[:] = 0.5 * D * (1 + 0.2 * (2 * rng.random(g.rad.size) - 1))
    g.px[:], g.pz[:] = walls.clamp(g.px + rng.normal(0, 0.05 * D, g.px.size), g.pz, geo, g.rad)
    g.alive[rng.random(g.alive.size) < 0.05] = False  # some grains have left
    # two 1.2 d grains 1.3 d apart, in cells two apart (the grid starts at x0, cells of h)
    x0, h = cells.grid[0], cells.grid[2]
    i0, i1 = np.flatnonzero(g.alive)[[10, 20]]
    g.rad[[i0, i1]] = 0.6 * D
    xa = x0 + 11 * h - 0.02 * D
    g.px[[i0, i1]] = xa, xa + 1.3 * D
    g.pz[[i0, i1]] = 10 * D
    K.build_cells(g, cells)
    assert cells.pcell[i1] - cells.pcell[i0] == 2
    pairs = K.pair_arrays(g.px.size)
    p = _params(K, 0.05, relax_tol=0.01)
    assert K.ensure_pairs(g, cells, work, pairs, p)
    margin = K.PAIR_MARGIN * D
    live = np.flatnonzero(g.alive)
    tree = cKDTree(np.c_[g.px[live], g.pz[live]])
    near = tree.query_pairs(1.2 * D + margin, output_type="ndarray")
    a, b = live[near[:, 0]], live[near[:, 1]]
    keep = np.hypot(g.px[a] - g.px[b], g.pz[a] - g.pz[b]) < g.rad[a] + g.rad[b] + margin
    expected = {(int(i), int(j)) for i, j in zip(a[keep], b[keep])}
    expected |= {(j, i) for i, j in expected}
    listed = {(int(i), int(j)) for i in live
              for j in pairs.j[pairs.at[i]:pairs.at[i] + pairs.n[i]]}
    assert listed == expected
    far = np.hypot(g.px[a] - g.px[b], g.pz[a] - g.pz[b]) >= 1.25 * D  # beyond one cell
    assert np.any(keep & far)  # the test has pairs a 3x3 search can miss
    assert np.all(pairs.n[~g.alive] == 0)


def _relax_with_fixed(x, z, rad, alive, geo, alpha, movable, above=0.0):
    """One numpy sweep (``_reference.relax_set_np``) of a given movable set."""
    from granflow_spot._reference import relax_set_np

    return relax_set_np(x, z, rad, alive, geo, alpha, movable, above)


# -- model runs -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def relaxed_run():
    scene = _silo(30 * D, 45 * D)
    ds = granflow.solve(scene, model="spot", duration=0.12, warmup=0.03, relax=1, seed=21)
    return scene, ds


def test_result_is_a_valid_tracks_dataset_with_provenance(relaxed_run) -> None:
    scene, ds = relaxed_run
    granflow.validate(ds)
    assert ds["x"].dims == ("particle", "time")
    assert ds.sizes["time"] == math.floor(0.12 * 125) + 1
    assert ds.attrs["granflow_seed"] == 21
    assert 0 < ds.attrs["granflow_error_estimate"] < 1
    assert "relaxation every 1" in ds.attrs["granflow_method"]
    assert ds.attrs["spot_b"] == pytest.approx(1.3 * D)
    assert ds.attrs["spot_r_s"] == pytest.approx(2.5 * D)
    assert ds.attrs["spot_dz_s"] == pytest.approx(0.1 * D)
    assert granflow.Scene.from_attrs(ds.attrs) == scene


def _worst_relative_overlap(x: np.ndarray, z: np.ndarray, diam: np.ndarray) -> float:
    """Largest overlap of any pair in any frame, relative to the pair's mean diameter."""
    seen = np.isfinite(x)
    worst = 0.0
    reach = float(np.nanmax(diam))
    for k in range(x.shape[1]):
        p = np.c_[x[seen[:, k], k], z[seen[:, k], k]]
        dk = diam[seen[:, k]]
        pairs = cKDTree(p).query_pairs(reach, output_type="ndarray")
        if pairs.size:
            r = np.hypot(*(p[pairs[:, 0]] - p[pairs[:, 1]]).T)
            contact = 0.5 * (dk[pairs[:, 0]] + dk[pairs[:, 1]])
            worst = max(worst, float(np.max((contact - r) / contact)))
    return worst


def _assert_conserved_inside_without_overlap(scene: granflow.Scene, ds) -> None:
    """Window = container: exits and insertions balance, grains inside, no overlap > 1 %.

    Every grain that left through the orifice during the recording was
    re-inserted with a new trajectory identifier, so the trajectories are those
    of the first frame plus the re-inserted ones; every centre keeps its own
    radius (less 1e-9 d of round-off) from every wall segment.
    """
    x = ds["x"].values
    z = ds["z"].values
    a = ds.attrs
    assert a["spot_exits"] > 0
    assert a["spot_reinserted"] == a["spot_exits"]
    assert ds.sizes["particle"] == np.isfinite(x[:, 0]).sum() + a["spot_exits"]
    geo = gp.Container.from_scene(scene).array
    rad = np.broadcast_to(0.5 * ds["diameter"].values[:, None], x.shape)
    seen = np.isfinite(x)
    _assert_legal(x[seen], z[seen], rad[seen], geo)
    assert _worst_relative_overlap(x, z, ds["diameter"].values) < 0.01
    assert a["spot_max_overlap"] < 0.01


def test_grain_number_conserved_inside_walls_no_overlap_after_relaxation(relaxed_run) -> None:
    # default grains (diameters uniform in 0.8-1.2 d), relax=1: an overlap is judged
    # against the pair's mean diameter (the dataset's ``diameter``)
    scene, ds = relaxed_run
    diam = ds["diameter"].values
    assert np.all(np.isfinite(diam))  # one run: every identifier has its diameter
    assert 0.8 * D - 1e-12 <= diam.min() and diam.max() <= 1.2 * D + 1e-12
    assert diam.std() > 0.05 * D  # polydisperse by default
    _assert_conserved_inside_without_overlap(scene, ds)


def test_monodisperse_grains_conserved_without_overlap() -> None:
    # polydispersity=0 (all diameters d), relax=1
    scene = _silo(20 * D, 30 * D)
    ds = granflow.solve(scene, model="spot", duration=0.04, warmup=0.01, relax=1, seed=12,
                        polydispersity=0.0)
    assert np.all(ds["diameter"].values == D)
    _assert_conserved_inside_without_overlap(scene, ds)


def test_polydisperse_grains_stay_inside_without_overlap() -> None:
    # diameters uniform in d (1 +- 0.1), deposited with each pair's own contact
    # distance, then relax=1; the kernel's pair check uses rad_i + rad_j
    scene = _silo(20 * D, 30 * D)
    ds = granflow.solve(scene, model="spot", duration=0.04, warmup=0.01, relax=1, seed=12,
                        polydispersity=0.1)
    _assert_conserved_inside_without_overlap(scene, ds)
    assert ds.attrs["spot_polydispersity"] == 0.1
    assert 0.7 < ds.attrs["spot_packing_fraction"] < 0.87


def test_default_relaxation_leaves_no_overlap_above_one_percent_in_any_frame() -> None:
    # The default model (relax=10, relax_tol=0.01): each relaxation sweeps (then
    # repairs) until no pair in its region overlaps by more than 1 % of its contact
    # distance, and a leaving spot relaxes its last steps, so no frame holds a larger
    # overlap. Measured (seed 3): worst 0.998 % over 38 frames (0.9994 % after the repair
    # sweeps). With one sweep per relaxation
    # (relax_tol=0) frames showed up to 1.5-4 %. (About 5 s.)
    scene = _silo(30 * D, 48 * D)
    ds = granflow.solve(scene, model="spot", duration=0.3, warmup=0.05, seed=3)
    x, z = ds["x"].values, ds["z"].values
    assert ds.attrs["spot_relax"] == 10 and ds.attrs["spot_relax_tol"] == 0.01
    assert _worst_relative_overlap(x, z, ds["diameter"].values) <= 0.01
    assert ds.attrs["spot_max_overlap"] <= 0.012  # in d; contact distances are <= 1.2 d


def test_a_jammed_packing_says_so_and_one_sweep_per_relaxation_runs() -> None:
    # A silo 3 d wide with a 1.15 d orifice: relaxing to 1 % gives back all of the
    # block moves (measured: 0.0 % progress over 2,048 spots, 2,870 relaxations
    # stalled; with a 1.2 d orifice it drains with this seed, slowly: giveback 0.87;
    # seed 7 jams there), so the clock
    # would never advance; a clear error names the way out. One sweep per relaxation
    # runs (it jams at 1.1 d).
    scene = granflow.Scene(granflow.Silo(3 * D, 1.15 * D, 20 * D), D, 1e-3,
                           observables=("tracks",))
    with pytest.raises(granflow.ConvergenceError, match="jams.*relax_tol=0"):
        granflow.solve(scene, model="spot", duration=0.05, warmup=0.01, seed=1)
    ds = granflow.solve(scene, model="spot", duration=0.05, warmup=0.01, seed=1, relax_tol=0.0)
    _assert_drains_at_the_clock_rate(ds)


def _assert_drains_at_the_clock_rate(ds) -> None:
    """Exits during the recording: re-inserted one for one, as many as the clock's grain
    rate J predicts within 3 Poisson standard deviations (at least one)."""
    a = ds.attrs
    t_rec = float(ds["time"].values[-1])
    expected = a["spot_grain_rate"] * t_rec
    assert a["spot_exits"] >= 1 and a["spot_reinserted"] == a["spot_exits"]
    assert abs(a["spot_exits"] - expected) <= 3 * math.sqrt(expected)
    assert a["spot_flux_check"] == pytest.approx(a["spot_exits"] / expected, rel=1e-12)


def test_a_short_warmup_says_the_flow_is_not_steady() -> None:
    # the default warm-up (0.02 s) lets the plug of this 10 d silo fall 0.7 d, far from
    # the 15 d after which the random start has compacted: an attribute and a warning
    scene = _silo(10 * D, 25 * D)
    with pytest.warns(granflow.GranflowWarning, match="not steady|steady"):
        ds = granflow.solve(scene, model="spot", duration=0.01, seed=2)
    assert ds.attrs["spot_steady_state"] == 0
    assert ds.attrs["spot_warmup_fall"] == pytest.approx(Q / (10 * D) * 0.02 / D)
    backend = granflow.models()["spot"]
    t_steady = 15 * D * 10 * D / Q  # 15 d of plug fall
    est_relaxed = backend.estimate(scene, **backend.check_params({"warmup": t_steady}))
    est_blocks = backend.estimate(scene, **backend.check_params({"warmup": t_steady,
                                                                   "relax": 0}))
    assert est_relaxed.seconds > est_blocks.seconds  # more spots, and relaxation


def test_a_long_enough_warmup_is_steady() -> None:
    scene = _silo(10 * D, 25 * D)
    ds = granflow.solve(scene, model="spot", duration=0.01, warmup=15 * D * 10 * D / Q * 1.01,
                        seed=2, relax_tol=0.0)
    assert ds.attrs["spot_steady_state"] == 1


def test_the_initial_packing_is_disordered() -> None:
    # granflow.numerics.particles.random_packing: |psi_6| about 0.55 (a jittered lattice: 1)
    scene = _silo(20 * D, 40 * D)
    ds = granflow.solve(scene, model="spot", duration=0.01, warmup=0.0, seed=2)
    first = np.isfinite(ds["x"].values[:, 0])  # grains present at the first frame
    x, z = ds["x"].values[first, 0], ds["z"].values[first, 0]
    psi = gp.bond_order(x, z, 0.5 * ds["diameter"].values[first])
    assert np.nanmean(psi) < 0.65


def test_block_moves_alone_run_for_seconds_in_a_silo_filled_to_its_top() -> None:
    # relax=0 in a 75 d silo whose window is the whole container: the fill stops 5 d
    # under the lid. With 2 d of headroom the free surface reached the lid within
    # 3 s and re-insertion failed (ConvergenceError). (About 10 s.)
    scene = _silo(20 * D, 75 * D)
    ds = granflow.solve(scene, model="spot", duration=3.0, warmup=0.0, seed=3, relax=0,
                        frame_rate=5.0)
    assert ds.attrs["spot_fill_height"] <= 70 * D + 1e-12
    _assert_drains_at_the_clock_rate(ds)
    assert ds.sizes["particle"] == np.isfinite(ds["x"].values[:, 0]).sum() + ds.attrs["spot_exits"]
    assert np.nanmax(ds["z"].values) < 75 * D


def test_polydisperse_reinsertion_keeps_the_free_surface_level() -> None:
    # Re-inserted grains are deposited with each pair's own contact distance. When
    # they were deposited as if all of the largest size (1.2 d), the free surface of
    # this 75 d silo climbed by about 2 d and reached the lid within 0.5 s
    # (ConvergenceError). Measured with the sized deposition (seed 4, filled to
    # 70 d, after 1 s of warm-up, in which relaxation compacts the random start
    # from an area fraction of 0.796 to about 0.818): the top grain goes from 68.86 d
    # to 68.65 d in 0.5 s and the exit flux is 0.993 of the clock's (0.95 with 0.05 s
    # of warm-up, while the packing still compacts). Bound: no climb beyond 0.5 d.
    # (About 15 s.)
    L = 20 * D
    scene = _silo(L, 75 * D)
    ds = granflow.solve(scene, model="spot", duration=0.5, warmup=1.0, seed=4,
                        frame_rate=10.0)
    z = ds["z"].values
    top0, top1 = np.nanmax(z[:, 0]), np.nanmax(z[:, -1])
    assert top1 < top0 + 0.5 * D
    assert 0.95 < ds.attrs["spot_flux_check"] < 1.05
    assert _worst_relative_overlap(ds["x"].values[:, -1:], z[:, -1:],
                                   ds["diameter"].values) <= 0.01


def test_sized_deposition_never_overlaps() -> None:
    scene = _silo(12 * D, 40 * D)
    c = gp.Container.from_scene(scene)
    rng = np.random.default_rng(3)
    n = 250
    x = np.zeros(n)
    z = np.zeros(n)
    rad = 0.5 * D * (1 + 0.2 * (2 * rng.random(n) - 1))
    alive = np.zeros(n, bool)
    for i in range(n):
        x[i], z[i] = gp.deposit(x, z, alive, c, D, rng, radii=rad, radius=float(rad[i]))
        alive[i] = True
    p = np.c_[x, z]
    pairs = cKDTree(p).query_pairs(1.2 * D, output_type="ndarray")
    r = np.hypot(*(p[pairs[:, 0]] - p[pairs[:, 1]]).T)
    contact = rad[pairs[:, 0]] + rad[pairs[:, 1]]
    assert np.all(r >= contact * (1 - 1e-9))
    assert np.all(c.inside(x, z, margin=0.0))
    assert np.all(np.abs(x) <= 6 * D - rad + 1e-12)  # side walls, each grain's own radius
    # a dense deposit: area fraction of the bottom 10 d (random deposition ~0.8)
    below = z < 10 * D
    phi = np.sum(np.pi * rad[below] ** 2) / (12 * D * 10 * D)
    assert 0.72 < phi < 0.9


def test_same_seed_same_result_different_seed_different_result() -> None:
    scene = _silo(20 * D, 25 * D)
    kw = {"duration": 0.03, "warmup": 0.0}
    a = granflow.solve(scene, model="spot", seed=8, **kw)
    b = granflow.solve(scene, model="spot", seed=8, **kw)
    c = granflow.solve(scene, model="spot", seed=9, **kw)
    assert np.array_equal(a["x"].values, b["x"].values, equal_nan=True)
    assert np.array_equal(a["z"].values, b["z"].values, equal_nan=True)
    same = a.sizes == c.sizes and np.array_equal(a["z"].values, c["z"].values, equal_nan=True)
    assert not same
    r = granflow.solve(scene, model="spot", seed=8, runs=2, **kw)
    assert r["x"].dims == ("run", "particle", "time")
    assert not np.array_equal(r["z"].values[0], r["z"].values[1], equal_nan=True)


def test_hopper_runs_with_grains_inside_the_funnel() -> None:
    scene = _hopper()
    ds = granflow.solve(scene, model="spot", duration=0.05, warmup=0.01, seed=3)
    x = ds["x"].values
    z = ds["z"].values
    seen = np.isfinite(x)
    rad = np.broadcast_to(0.5 * ds["diameter"].values[:, None], x.shape)
    _assert_legal(x[seen], z[seen], rad[seen], gp.Container.from_scene(scene).array)
    _assert_drains_at_the_clock_rate(ds)
    assert ds.sizes["particle"] == seen[:, 0].sum() + ds.attrs["spot_exits"]


def test_window_selects_grains_and_the_fill_stops_above_it() -> None:
    scene = _silo(20 * D, 200 * D, window=(-5 * D, 5 * D, 0.0, 15 * D))
    ds = granflow.solve(scene, model="spot", duration=0.02, warmup=0.0, seed=1)
    x = ds["x"].values
    z = ds["z"].values
    seen = np.isfinite(x)
    assert np.all(np.abs(x[seen]) <= 5 * D) and np.all(z[seen] <= 15 * D)
    assert np.all(seen.any(axis=1))  # only grains seen in the window are kept
    assert ds.attrs["spot_fill_height"] < 30 * D  # not the whole 200 d silo


# -- physics ------------------------------------------------------------------------------
# Particle diffusion protocol. b_p = <dx^2> / (2 V lag) in the diffusive regime,
# measured by the library's own metrics (granflow.tracks.diffusion, then peclet with
# fallen_min = 3 d) in the plug of a 20 d silo (segments starting at |x| < 7 d,
# z = 35-65 d, where the lowest cosine mode of the mean flow has decayed by
# exp(-b (2 pi / L)^2 z) < 0.01), runs of 0.6 s after 0.1 s of warm-up; lags up to
# 0.4 s, about 7 d of fall. The mean flow removed along the paths is the Kinematic
# Model's (u = 0 in the plug), not the runs' own cell means: in this model grains
# move in blocks of about 20, so a cell mean shares most of a grain's own random
# displacement, and subtracting the tracks' own field lowered b_p by 22 % with
# 0.6 s records (12 % with 1 s) -- see diffusion()'s notes.
#
# The start is a random packing (|psi_6| about 0.55): with the old jittered lattice
# the plug stayed crystalline for seconds and short warm-ups measured its
# break-up. From the random start the warm-up does not matter: 0.05 s, 0.5 s and
# 1.5 s of warm-up gave the same plateau within noise (4 runs each, measured with
# one sweep per relaxation).
#
# Noise, measured with the default model (relax=10, relax_tol=0.01, p=0.2; seeds
# 1, 2, 3, four runs each): per-run b_p / (w b) 0.53-0.84, mean 0.702, standard
# deviation 0.101 (standard error of 12 runs 0.029). The local exponent is above 1
# at short lags: b_p / (w b) is about 0.52 over one frame (0.14 d of fall) and
# reaches its plateau after about 3 d, as the experiment's crossover after about d.
# The relaxation sets the plateau: 0.85 with relax_tol=0.005 (12 runs), 0.78 with
# one sweep per relaxation (both measured before the fill's orifice-edge fix).
#
# Expected value: b_p = w b for a point-like spot (PHYSICS.md). For a spot of
# radius r_s = 2.5 d with b = 1.3 d the spot wanders sqrt(4 b r_s) ~ 3.6 d sideways
# while crossing a grain; an independent-passage Monte Carlo of block moves alone
# gives 0.607 +- 0.003; relaxation correlates successive displacements and raises
# the long-time value.
_DIFFUSION_SD_PER_RUN = 0.101


def _diffusion_ratio(runs: int, seed: int) -> np.ndarray:
    """Per-run b_p / (w b) of the default model (protocol above)."""
    from granflow.analysis.tracks import diffusion, peclet

    L = 20 * D
    scene = _silo(L, 75 * D, window=(-L / 2, L / 2, 30 * D, 70 * D))
    ds = granflow.solve(scene, model="spot", duration=0.6, warmup=0.1, seed=seed, runs=runs,
                        workers=2)
    b, w = ds.attrs["spot_b"], ds.attrs["spot_w"]
    kin = granflow.Scene(scene.geometry, D, Q, window=scene.window, observables=("velocity",))
    field = granflow.solve(kin, model="kinematic", b=b)
    out = []
    for r in range(runs):
        diff = diffusion(ds.isel(run=r), window=(-7 * D, 7 * D, 35 * D, 65 * D), max_lag=50,
                         field=field, n_boot=20)
        assert float(diff["fallen_d"].max()) > 6.5  # the lags reach well into the plateau
        out.append(float(peclet(diff, b=b, fallen_min=3.0)["w_x"]) / w)
    return np.array(out)


def test_particle_diffusion_matches_its_calibration() -> None:
    # Four runs of the default model on two threads: the mean b_p / (w b) against the
    # calibrated 0.702 (12 runs, standard error 0.029) within 3 combined standard
    # errors (the estimate's: the larger of the runs' own and the calibrated 0.101 / 2),
    # about +-0.17: a tight version of the slow twelve-run check below, where the
    # former band [0.5, 2] accepted a b_p off by a factor of 2.8.
    ratio = _diffusion_ratio(4, 4)
    se = max(float(ratio.std(ddof=1)), _DIFFUSION_SD_PER_RUN) / math.sqrt(ratio.size)
    assert abs(ratio.mean() - 0.702) < 3 * math.hypot(se, 0.029)


@pytest.mark.slow
def test_particle_diffusion_matches_its_calibration_with_twelve_runs() -> None:
    # Twelve fresh runs (seed 2006, about 2 min): the band at 2 standard errors from
    # the runs' own scatter, and agreement with the calibrated 0.702 within 3
    # standard errors (so a change to the kernels that moves b_p shows here).
    ratio = _diffusion_ratio(12, 2006)
    se = float(ratio.std(ddof=1)) / math.sqrt(ratio.size)
    assert 0.5 * _DIFFUSION_SD_PER_RUN < ratio.std(ddof=1) < 2 * _DIFFUSION_SD_PER_RUN
    assert ratio.mean() - 2 * se >= 0.5 and ratio.mean() + 2 * se <= 2.0
    assert abs(ratio.mean() - 0.702) < 3 * math.hypot(se, 0.029)


def _kinematic_silo(x: np.ndarray, z: float, L: float, b: float) -> np.ndarray:
    """Exact Kinematic Model in a flat silo (cosine series) and its free-space erf form."""
    m = np.arange(1, 400)[:, None]
    a = (2 * Q / L) * np.sin(np.pi * m * W / L) / (np.pi * m * W / L)
    decay = np.exp(-b * (2 * np.pi * m / L) ** 2 * z)
    series = Q / L + np.sum(a * np.cos(2 * np.pi * m * x / L) * decay, axis=0)
    s4 = np.sqrt(4 * b * z)
    free = (Q / (2 * W)) * (erf((x + W / 2) / s4) - erf((x - W / 2) / s4))
    # far from the walls (|x| < L/4) the two agree to the series' wall correction
    centre = np.abs(x) < L / 4
    assert np.allclose(series[centre], free[centre], rtol=0.25)
    return series


def _binned_speed(ds, z0: float, half: float, edges: np.ndarray) -> np.ndarray:
    x = ds["x"].values
    z = ds["z"].values
    if x.ndim == 2:
        x, z = x[None], z[None]
    dt = float(np.diff(ds["time"].values[:2])[0])
    xm = 0.5 * (x[..., 1:] + x[..., :-1])
    zm = 0.5 * (z[..., 1:] + z[..., :-1])
    v = -(z[..., 1:] - z[..., :-1]) / dt
    ok = np.isfinite(v) & (np.abs(zm - z0) < half)
    idx = np.digitize(xm[ok], edges) - 1
    return np.array([v[ok][idx == i].mean() for i in range(edges.size - 1)])


def _mean_flow_errors(duration: float, runs: int, n_bins: int, seed: int = 2005,
                      heights: tuple[float, ...] = (20.0,), factors: tuple[float, ...] = (1.0,),
                      **model) -> dict:
    """Relative L2 of the spot model's mean speed against the kinematic one, and its flux.

    30 d silo, 0.1 s warm-up; ``model``: spot parameters (default: the default
    model). Keys ``(z in d, b factor)``: the error against the exact series with
    ``factor * b`` at ``z``; keys ``(z, "flux")``: ``integral v dx / Q`` there; key
    ``"stalls"``: the share of the relaxations that stalled.
    """
    L = 30 * D
    scene = _silo(L, 80 * D, window=(-L / 2, L / 2, 0.0, 25 * D))
    ds = granflow.solve(scene, model="spot", duration=duration, warmup=0.1, seed=seed,
                        runs=runs, **model)
    edges = np.linspace(-L / 2, L / 2, n_bins + 1)
    xc = 0.5 * (edges[1:] + edges[:-1])
    out: dict = {"stalls": ds.attrs["spot_relax_stalls"] / max(ds.attrs["spot_relaxations"], 1)}
    for zd in heights:
        v = _binned_speed(ds, zd * D, 2 * D, edges)
        out[zd, "flux"] = float(np.sum(v) * (edges[1] - edges[0]) / Q)
        for fac in factors:
            vk = _kinematic_silo(xc, zd * D, L, fac * B)
            out[zd, fac] = float(np.sqrt(np.sum((v - vk) ** 2) / np.sum(vk**2)))
    return out


def _mean_flow_error(duration: float, runs: int, n_bins: int, seed: int = 2005,
                     **model) -> float:
    """Relative L2 of the mean speed at z = 20 d against the kinematic one (see above)."""
    return _mean_flow_errors(duration, runs, n_bins, seed, **model)[20.0, 1.0]


def test_mean_flow_matches_the_kinematic_model_at_two_heights() -> None:
    # The default model (relax=10, relax_tol=0.01, diameters 0.8-1.2 d): the mean
    # downward speed at z = 10 d and 20 d (bins of 2 d, rows +-2 d) against the exact
    # silo cosine series with the same b, and with 0.8 b and 1.25 b. Two runs of 1.5 s
    # on two threads. Measured after issue #20's fixes (seeds 2005, 1): relative L2
    # 0.026, 0.016 at 10 d and 0.057, 0.061 at 20 d against b; against 0.8 b 0.10,
    # 0.094 (10 d) and 0.13, 0.14 (20 d); against 1.25 b 0.084, 0.088 (10 d) and 0.095,
    # 0.088 (20 d). The bounds 0.05 (10 d) and 0.08 (20 d) reject a b off by 20-25 % at
    # both heights (the former single bound 0.10 at 20 d accepted 0.8-1.25 b).
    # integral v dx / Q: 0.986-0.989 at both heights (0.97-0.98 before the packing
    # fraction left the wall layers out). After spot centres were allowed over the whole
    # orifice (seed 2005): 0.033 (10 d), 0.071 (20 d) against b; 0.113 / 0.149 against
    # 0.8 b; 0.069 / 0.087 against 1.25 b; integral v dx / Q 0.984, 0.990.
    # After the clock followed the flux above the orifice (seed 2005): 0.034, 0.060
    # against b; 0.114 / 0.136 against 0.8 b; 0.071 / 0.093 against 1.25 b; flux 0.992, 0.996.
    # After the repair sweeps of the 1 % relaxation (seeds 2005, 1): 0.019, 0.028 (10 d)
    # and 0.060, 0.058 (20 d) against b; 0.100, 0.108 / 0.137, 0.139 against 0.8 b; 0.080,
    # 0.074 / 0.091, 0.083 against 1.25 b; flux 0.993, 0.988 (10 d), 0.995, 0.990 (20 d).
    # Stalled relaxations (issue #20, item 6): 95 and 89 of about 1.19 million (8e-5)
    # with repair sweeps, 995 and 1,202 (8.4e-4, 1.0e-3) with the full sweeps before them;
    # the bound 3e-4 separates the two.
    err = _mean_flow_errors(1.5, 2, 15, heights=(10.0, 20.0), factors=(0.8, 1.0, 1.25),
                            workers=2)
    assert err[10.0, 1.0] < 0.05
    assert err[20.0, 1.0] < 0.08
    for zd in (10.0, 20.0):
        assert err[zd, 1.0] < min(err[zd, 0.8], err[zd, 1.25])
        assert 0.98 < err[zd, "flux"] < 1.02
    assert err["stalls"] < 3e-4


@pytest.mark.slow
def test_mean_flow_of_the_default_model_with_three_runs() -> None:
    # As above with 3 runs x 1.5 s (about 45 s): measured 0.066 (seed 2005).
    assert _mean_flow_error(1.5, 3, 15, workers=2) < 0.10


def test_mean_flow_of_block_moves_matches_the_kinematic_model() -> None:
    # The simple spot model (relax=0, monodisperse): one 1.5 s run gives relative L2
    # 0.049 from the random start (seed 2005; 0.041-0.044 from the former lattice
    # start); the spot-count noise is about 0.02-0.04 of it. Bound 0.10, the issue's.
    # (About 3 s.)
    assert _mean_flow_error(1.5, 1, 15, relax=0, polydispersity=0.0) < 0.10


@pytest.mark.slow
def test_mean_flow_of_relaxed_monodisperse_grains_is_flatter_but_close() -> None:
    # A finding, not a target (about 25 s): with relaxation, equal disks give a
    # profile at z = 20 d flatter than the kinematic one with the same b (relative
    # L2 0.129 for these 2 runs x 1.0 s with the default relaxation; 0.106-0.111
    # with one sweep per relaxation from the former lattice start): they
    # crystallise in the fast centre (|psi_6| 0.77-0.88 against 0.4-0.6 with block
    # moves) and pack denser there, where relaxation gives back more of each block
    # move. Hence the default polydispersity. The bound 0.25 guards against
    # regressions.
    assert _mean_flow_error(1.0, 2, 15, relax=10, polydispersity=0.0, workers=2) < 0.25


# -- parameters ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"w": -0.1}, "'w'"),
        ({"w": 2.0}, "'w'"),
        ({"w": float("nan")}, "'w'"),
        ({"r_s": 0.3 * D}, "'r_s'"),
        ({"r_s": float("nan")}, "'r_s'"),
        ({"b": -D}, "'b'"),
        ({"b": float("inf")}, "'b'"),
        ({"dz_s": 3 * D}, "'dz_s'"),
        ({"relax": -1}, "'relax'"),
        ({"relax": 1.5}, "'relax'"),
        ({"alpha": 0.0}, "'alpha'"),
        ({"alpha": 1.5}, "'alpha'"),
        ({"relax_tol": -0.1}, "'relax_tol'"),
        ({"relax_tol": 2.0}, "'relax_tol'"),
        ({"relax_tol": float("nan")}, "'relax_tol'"),
        ({"polydispersity": -0.1}, "'polydispersity'"),
        ({"polydispersity": 0.3}, "'polydispersity'"),
        ({"polydispersity": float("nan")}, "'polydispersity'"),
        ({"workers": 0}, "'workers'"),
        ({"duration": -1.0}, "'duration'"),
        ({"runs": 0}, "'runs'"),
        ({"seed": "x"}, "'seed'"),
    ],
)
def test_bad_parameters_are_rejected_by_name(params: dict, match: str) -> None:
    scene = _silo(20 * D, 25 * D)
    with pytest.raises(granflow.ParameterError, match=match):
        granflow.solve(scene, model="spot", **params)
    with pytest.raises(granflow.ParameterError, match=match):
        granflow.models()["spot"].solve(scene, **params)


def test_estimate_is_positive_and_finite() -> None:
    backend = granflow.models()["spot"]
    scene = granflow.scenes.choi2005("silo", observables=("tracks",))
    est = backend.estimate(scene, **backend.check_params({}))
    assert 0 < est.seconds < 3600
    assert 0 < est.error < 1
