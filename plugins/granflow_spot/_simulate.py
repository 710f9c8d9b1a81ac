"""One run of the ``spot`` backend: pack, warm up, record (numpy driver of the kernels).

:func:`simulate` drives :mod:`granflow_spot._kernels` for one run: the random
start, the clock (time advances by the grain flux the spots carry, divided by
the grain rate ``J``), the re-insertion of grains that left, the recording of
the window, and the run's diagnostics. See :mod:`granflow_spot.model` for the
model and its measured behaviour.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

import granflow
from granflow import ParameterError
from granflow.numerics import check_interrupt
from granflow.numerics import particles as gp
from granflow.numerics.packing import GEO_L2

if TYPE_CHECKING:
    from granflow import Scene

__all__ = ["bulk_area", "bulk_fraction", "cell_lists", "simulate"]

_CELL_IN_D = 1.25
#: Wall layers left out of the packing fraction that sets the grain rate (in d).
_WALL_LAYER_IN_D = 1.5
#: Plug fall (in d) a warm-up needs before the flow is steady (see ``simulate``).
STEADY_FALL_IN_D = 15.0
#: Height (in d) of the band above the orifice whose grain flux drives the clock.
CLOCK_BAND_IN_D = 20.0


def _lowest_column(
    px: np.ndarray, pz: np.ndarray, alive: np.ndarray, container: gp.Container, d: float,
    rng: np.random.Generator,
) -> float:
    """A drop point over the lowest column (``d`` wide) of the free surface (m)."""
    zmax = float(np.max(pz[alive])) if np.any(alive) else 0.0
    lo, hi = container.x_bounds(np.array(zmax), 0.5 * d)
    lo, hi = float(lo), float(hi)
    if hi <= lo:
        return 0.5 * (lo + hi)
    n_col = max(int((hi - lo) / d), 1)
    width = (hi - lo) / n_col
    near = alive & (pz > zmax - 30.0 * d)
    col = np.clip(((px[near] - lo) / width).astype(np.int64), 0, n_col - 1)
    surface = np.full(n_col, -np.inf)
    np.maximum.at(surface, col, pz[near])
    low = np.flatnonzero(surface <= surface.min() + 1e-9 * d)
    k = int(low[rng.integers(low.size)]) if low.size > 1 else int(low[0])
    return lo + (k + rng.random()) * width


def _reinsert(
    px: np.ndarray, pz: np.ndarray, alive: np.ndarray, container: gp.Container, d: float,
    rng: np.random.Generator, lid: float, rad: np.ndarray | None = None, r0: float = 0.0,
) -> tuple[float, float]:
    """Where a grain that left through the orifice is re-inserted: at rest under the lid.

    A grain is dropped over the lowest column of the free surface (columns ``d``
    wide; ties broken at random; the drop point uniform in the column) and comes
    to rest there by steepest descent (:func:`granflow.numerics.particles.deposit`). Filling
    the lowest column first keeps the surface level: the flow drains the centre
    far faster than the sides, and grains dropped at random ``x`` would let a
    crater grow down into the window (in the paper's silo filled to 44 d it
    reached z = 29 d after about 1.7 s). One that would come to rest above the lid
    ``H - d/2`` (outside the container) is dropped again elsewhere, up to 16 times,
    the lowest kept. If all of those rest above the lid (a rough surface of a narrow
    container, e.g. grains stacked against a wall up to the top), the whole surface
    is scanned (drops every d/4, the lowest kept). A grain is never placed outside
    the container: if no drop comes to rest under the lid, the container is full and
    a :class:`granflow.ConvergenceError` is raised.

    With ``rad`` (polydisperse grains) the grain, of radius ``r0``, is deposited with
    each pair's own contact distance (:func:`granflow.numerics.particles.deposit` with ``radii``);
    without, every grain is a disk of diameter ``d``.
    """
    if rad is None:
        def drop(x0: float | None = None) -> tuple[float, float]:
            return gp.deposit(px, pz, alive, container, d, rng, x0=x0)
    else:
        def drop(x0: float | None = None) -> tuple[float, float]:
            return gp.deposit(px, pz, alive, container, d, rng, x0=x0, radii=rad, radius=r0)
    x_new, z_new = drop(_lowest_column(px, pz, alive, container, d, rng))
    for _ in range(16):  # under the lid: drop again elsewhere, keep the lowest
        if z_new <= lid:
            return x_new, z_new
        x_try, z_try = drop()
        if z_try < z_new:
            x_new, z_new = x_try, z_try
    if z_new <= lid:
        return x_new, z_new
    # every random drop came to rest above the lid: scan the surface (deterministic,
    # so same seed, same result)
    zmax = float(np.max(pz[alive])) if np.any(alive) else 0.0
    lo, hi = container.x_bounds(np.array(zmax), 0.5 * d)
    lo, hi = float(lo), float(hi)
    n_drop = max(int(math.ceil((hi - lo) / (0.25 * d))), 1) + 1
    for x0 in np.linspace(lo, hi, n_drop):
        x_try, z_try = drop(float(x0))
        if z_try < z_new:
            x_new, z_new = x_try, z_try
            if z_new <= lid:
                break
    if z_new > lid:
        msg = (f"model 'spot': no room to re-insert a grain under the container top: the "
               f"packing reached the lid H - d/2 = {lid!r} m everywhere (lowest rest "
               f"{z_new!r} m); use a taller container or a lower window")
        raise granflow.ConvergenceError(msg)
    return x_new, z_new


def cell_lists(K: Any, g: Any, geo: np.ndarray, d: float, top: float) -> Any:
    """The cell list of the grains ``g`` (a ``K.Cells`` record).

    Square cells of side 1.25 d (>= the largest contact distance, 1.2 d at
    polydispersity 0.2, so a 3x3 block holds every contact; a little above d is
    also measurably faster for the spot queries), covering the container from
    below the floor to 12 d above the fill height ``top`` (m).
    """
    h = _CELL_IN_D * d
    L2 = geo[GEO_L2]
    ncx = int(math.ceil((2 * L2 + 2 * d) / h)) + 1
    ncz = int(math.ceil((top + 12 * d) / h)) + 1
    grid = np.array([-L2 - d, -d, h, ncx, ncz], dtype=np.float64)
    n = g.px.size
    c = K.Cells(grid, np.full(ncx * ncz, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64),
                np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64))
    K.build_cells(g, c)
    return c


def bulk_area(container: gp.Container, z_top: float, d: float) -> float:
    """Area (m2) of the flowing bulk below ``z_top``: the container less its 1.5 d wall layers."""
    return container.area(z_top, n=2001, margin=_WALL_LAYER_IN_D * d)


def bulk_fraction(
    px: np.ndarray, pz: np.ndarray, rad: np.ndarray, alive: np.ndarray,
    container: gp.Container, z_top: float, d: float, area: float | None = None,
) -> float:
    """Area fraction of the flowing bulk below ``z_top``, the wall layers left out (1).

    Grains whose centre keeps ``1.5 d`` from every wall (walls, plate or
    funnel, orifice corners: :meth:`granflow.numerics.packing.Container.inside`)
    and lies below ``z_top``, counted with their whole area, over the area of
    that region (:func:`bulk_area`; pass it as ``area`` when measuring again and
    again; unbiased for a homogeneous packing). The thin layers along
    the walls are looser; counting them lowered the grain rate, so that
    ``integral v dx`` came out at 0.97-0.98 of ``Q``.
    """
    m = _WALL_LAYER_IN_D * d
    if area is None:
        area = bulk_area(container, z_top, d)
    sel = alive & (pz <= z_top) & container.inside(px, pz, m, tol=0.0)
    if area <= 0.0 or not np.any(sel):  # a container too narrow for a bulk: all of it
        return float(np.sum(np.pi * rad[alive & (pz <= z_top)] ** 2)) / container.area(z_top)
    return float(np.sum(np.pi * rad[sel] ** 2)) / area


def simulate(
    K: Any, scene: Scene, container: gp.Container, cfg: dict[str, Any],
    rng: np.random.Generator, progress: gp.Progress, part: int,
    window: tuple[float, float, float, float],
) -> tuple[gp.FrameRecorder, dict[str, Any]]:
    """One run: pack, warm up, record the window. Returns the recording and diagnostics."""
    d = scene.grain_diameter
    top = cfg["top"]
    poly = cfg["polydispersity"]
    # a disordered start, deposited grain by grain (granflow.numerics.particles.random_packing):
    # a jittered lattice keeps its order (|psi_6| ~ 1) in the plug for seconds of flow
    lid = scene.geometry.height - 0.5 * d * (1.0 + poly)  # the largest grain stays inside
    px, pz, rad = gp.random_packing(container, d, top, rng, polydispersity=poly, lid=lid)
    n = px.size
    if n == 0:
        msg = (f"model 'spot': no grain of diameter d = {d!r} m fits in the container "
               f"(width L = {scene.geometry.width!r} m, filled to {top!r} m); the container "
               "must be wider and taller than a few grain diameters")
        raise ParameterError(msg)
    alive = np.ones(n, dtype=np.bool_)
    tid = np.arange(n, dtype=np.int64)
    next_id = n
    # diameter of every trajectory id (a re-inserted grain keeps its size, gets a new id)
    diam_of_id = [2.0 * rad]
    # polydisperse grains are re-inserted with each pair's own contact distance
    # (granflow.numerics.particles.deposit with radii)
    sized = rad if poly > 0.0 else None
    geo = container.array
    g = K.Grains(px, pz, rad, alive)
    c = cell_lists(K, g, geo, d, top)
    work = K.work_arrays(n)
    pairs = K.pair_arrays(n)
    stats = work.stats
    # The clock: t = (grain flux carried so far) / J, the grain flux measured as the
    # summed downward displacement of the grains in the band 0 <= z <= z_clock above
    # the orifice divided by z_clock, and J = Q phi / (pi d_eff^2 / 4) with phi the
    # bulk packing fraction below z_meas (wall layers left out: the plug's, whose
    # integral v dx is the bulk flux Q), re-measured at every frame (and every
    # 0.02 s of warm-up) as the packing compacts. In a steady flow every height
    # carries the same grain flux; while the random start compacts (0.80 -> 0.82),
    # the column above the converging flow carries more than the orifice, by its
    # compaction, so a clock averaged over the whole column (before 2026-12-21) let
    # the discharge lag the imposed Q: by 8 % over the first 0.6 s of a 70 d column,
    # by 5-12 % over 0.8 s of the paper's 173 d one. Below 20 d it is flat.
    z_meas = max(top - cfg["r_s"] - 4.0 * d, 0.5 * top)
    z_clock = min(CLOCK_BAND_IN_D * d, z_meas)
    p = K.SpotParams(float(d), float(cfg["b"]), float(cfg["w"]), float(cfg["r_s"]),
                     float(cfg["dz_s"]), float(cfg["buffer"]), int(cfg["relax"]),
                     float(cfg["alpha"]), float(cfg["relax_tol"]), float(z_clock))
    d_eff = 2.0 * math.sqrt(float(np.mean(rad * rad)))  # mean grain area pi d_eff^2 / 4

    area = bulk_area(container, z_meas, d)  # measured again at every frame: computed once

    def grain_rate() -> tuple[float, float]:
        f = bulk_fraction(px, pz, rad, alive, container, z_meas, d, area)
        return f, gp.particle_rate(scene.flow_rate, f, d_eff)

    phi, J = grain_rate()
    clock = {"t0": 0.0, "disp0": 0.0, "rate": J * z_clock}

    def retime(t_now: float) -> None:
        """Re-measure phi and J at ``t_now`` (s); the clock runs on from there."""
        nonlocal phi, J
        disp_now = clock["disp0"] + (t_now - clock["t0"]) * clock["rate"]
        phi, J = grain_rate()
        clock.update(t0=t_now, disp0=disp_now, rate=J * z_clock)

    # downward grain displacement (m) that one spot's block moves carry below z_clock
    spot_disp = cfg["w"] * phi * cfg["r_s"] ** 2 / (0.25 * d * d) * z_clock
    jam = {"spots": 0.0, "disp": 0.0, "stalls": 0.0}

    def advance(t_target: float) -> None:
        nonlocal next_id
        target = clock["disp0"] + (t_target - clock["t0"]) * clock["rate"]
        while stats[K.ST_DISP] < target:
            check_interrupt()  # 256 spots at a time: Ctrl-C stops a run on any thread
            z_delete = float(np.max(pz[alive])) + cfg["r_s"]
            n_exit = K.run_spots(g, c, geo, work, pairs, p, z_delete, 256, target, rng, 0)
            if n_exit:
                for i in work.exitq[:n_exit]:
                    x_new, z_new = _reinsert(px, pz, alive, container, d, rng, lid,
                                             sized, float(rad[i]))
                    px[i] = x_new
                    pz[i] = z_new
                    alive[i] = True
                    tid[i] = next_id
                    next_id += 1
                diam_of_id.append(2.0 * rad[work.exitq[:n_exit]])
                K.build_cells(g, c)
            if stats[K.ST_SPOTS] > 64 and stats[K.ST_DISP] <= 0.0:
                msg = "model 'spot': no grain moved (is the orifice blocked?)"
                raise granflow.ConvergenceError(msg)
            # a jammed packing: relaxation gives back (nearly) all of the spots' block
            # moves, so the clock stops; block moves alone carry spot_disp per spot
            window_spots = stats[K.ST_SPOTS] - jam["spots"]
            if window_spots >= 2048:
                moved = stats[K.ST_DISP] - jam["disp"]
                if moved < 0.02 * window_spots * spot_disp:
                    share = moved / (window_spots * spot_disp)
                    msg = (f"model 'spot': the packing jams: over {window_spots:.0f} spots the "
                           f"grains moved {share:.1%}"
                           f" of what the block moves carry (relaxation gives it back: "
                           f"{stats[K.ST_STALLS] - jam['stalls']:.0f} relaxations stalled, "
                           f"relax_tol = {cfg['relax_tol']!r}); a container this narrow (L = "
                           f"{scene.geometry.width / d:.3g} d) needs relax_tol=0 or relax=0")
                    raise granflow.ConvergenceError(msg)
                jam.update(spots=stats[K.ST_SPOTS], disp=stats[K.ST_DISP],
                           stalls=stats[K.ST_STALLS])

    t_warm = cfg["warmup"]
    t = 0.0
    phi_initial = phi
    while t < t_warm:
        t = min(t + 0.02, t_warm)
        advance(t)
        retime(t)
        progress.update_part(part, t)
    spots_warm = stats[K.ST_SPOTS]
    before = stats.copy()
    ids_before = next_id
    # recording: only the grains inside the window, in chunks
    n_frames = cfg["n_frames"]
    rec = gp.FrameRecorder(window)
    phis, rates = [], []
    for k in range(n_frames):
        t_k = t_warm + k / cfg["frame_rate"]
        advance(t_k)
        rec.add(px, pz, tid, alive)
        if k < n_frames - 1:
            retime(t_k)
            phis.append(phi)
            rates.append(J)
        progress.update_part(part, t_k)
    t_rec = (n_frames - 1) / cfg["frame_rate"]
    # the record's mean packing fraction and grain rate (J held over each frame)
    phi, J = float(np.mean(phis)), float(np.mean(rates))
    spots_rec = stats[K.ST_SPOTS] - spots_warm
    per_spot = t_rec / spots_rec if spots_rec > 0 else float("nan")
    exits = stats[K.ST_EXITS] - before[K.ST_EXITS]
    flux_check = exits / (J * t_rec) if t_rec > 0 else float("nan")
    block = stats[K.ST_BLOCK] - before[K.ST_BLOCK]
    giveback = 1.0 - (stats[K.ST_DISP] - before[K.ST_DISP]) / block if block > 0 else 0.0
    over = float(K.max_overlap(g, c))
    plug_fall = scene.flow_rate / scene.geometry.width * t_warm
    diag = {"phi": phi, "phi_initial": phi_initial, "J": J, "seconds_per_spot": per_spot,
            "moves": stats[K.ST_MOVES], "sweeps": stats[K.ST_SWEEPS],
            "relaxations": stats[K.ST_RELAXATIONS], "checks": stats[K.ST_CHECKS],
            "stalls": stats[K.ST_STALLS], "flux_check": flux_check, "exits": exits,
            "reinserted": float(next_id - ids_before), "giveback": giveback,
            "warmup_fall": plug_fall / d, "max_overlap": max(over, 0.0) / d,
            "diameter": np.concatenate(diam_of_id)}
    return rec, diag
