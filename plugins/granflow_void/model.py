"""The ``void`` backend: the Void Model (Mullins 1972; Caram & Hong 1991), 2-D tracks.

Voids enter at the orifice and take directed random walks upward; a grain
moves down (and sideways) into the place a void leaves. Two variants
(parameter ``variant``):

``"lattice"`` (Caram & Hong)
    Grains fill the sites of a triangular lattice of spacing ``a`` (default
    ``d``; rows horizontal, the bottom row ``a/2`` above the floor, sites
    closer than ``a/2`` to a wall left out). A void is born at a bottom-row
    site over the orifice (that grain leaves) and moves to one of the two
    sites above (``dx = +-a/2``, ``dz = a sqrt(3)/2``), with probability 1/2
    each, or to the open one where a wall or the hopper wedge blocks the
    other, exchanging with that grain. ``b = a / (4 sqrt 3)``.
``"offlattice"``
    Grains sit on the slots of a dense random packing
    (:func:`granflow.numerics.particles.random_packing`, deposited grain by grain,
    area fraction about 0.80). A void
    aims ``dz_v`` up and ``dx ~ N(0, 2 b dz_v)`` sideways and moves into the
    place of the grain nearest its aim among those above it; that grain moves
    into the void's place. Snapping the aim to grain positions adds variance,
    so the aim's spread is calibrated first (three rounds of 400 voids on a
    scratch copy) to make the realised ``Var(dx)/(2 dz)`` equal ``b``; the
    value realised in the run is reported as ``void_b_measured``.

In both, the void leaves when nothing is above it, and the grain that left
through the orifice is re-inserted there, so the packing is only permuted:
grain number is conserved exactly and grains never overlap. Voids are
processed one after the other (non-interacting, instantaneous on the frame
scale). Each void drains exactly one grain, so the void rate is the grain
flux ``J = Q phi / (pi d^2 / 4)``, ``phi`` the packing's measured area
fraction (:func:`granflow.numerics.particles.particle_rate`): the bulk mean velocity
then integrates to ``Q``. The container is simulated up to ``5 d`` above the
window top.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import xarray as xr

import granflow
from granflow import Estimate, ModelBackend, ParameterError, ParameterSpec
from granflow.numerics import check_interrupt
from granflow.numerics import particles as gp
from granflow.numerics.packing import GEO_L2, GEO_W2, GEO_XC

if TYPE_CHECKING:
    from granflow import Scene

__all__ = ["VoidModel"]

_B_IN_D = 1.3
_DZ_IN_D = 1.0
_MARGIN_IN_D = 5.0
_SECONDS_PER_STEP = 3e-8


class VoidModel(ModelBackend):
    """Void Model: grains fall into the places of upward-walking voids (tracks)."""

    name: ClassVar[str] = "void"
    description: ClassVar[str] = (
        "Void Model (Mullins; Caram-Hong lattice or off-lattice with tunable b): "
        "2-D particle tracks"
    )
    observables: ClassVar[frozenset[str]] = frozenset({"tracks", "diffusion"})
    geometries: ClassVar[frozenset[str]] = frozenset({"silo", "hopper"})
    requires: ClassVar[tuple[str, ...]] = ("numba",)
    install_hint: ClassVar[str] = "pip install numba"
    stochastic: ClassVar[bool] = True
    parameters: ClassVar[tuple[ParameterSpec, ...]] = (
        ParameterSpec(name="variant", type=str, default="lattice",
                      choices=("lattice", "offlattice"),
                      description="Caram-Hong triangular lattice, or off-lattice walk "
                                  "with tunable b"),
        ParameterSpec(name="a", units="m", default=None, positive=True,
                      description="lattice spacing (variant 'lattice'), >= d; default d"),
        ParameterSpec(name="b", units="m", default=None, positive=True,
                      description=f"void diffusion length (variant 'offlattice'); "
                                  f"default {_B_IN_D} d"),
        ParameterSpec(name="dz_v", units="m", default=None, positive=True,
                      description=f"void step height aimed at (variant 'offlattice'); "
                                  f"default {_DZ_IN_D} d"),
        *gp.recording_parameters(duration=1.0, warmup=0.2),
        gp.workers_parameter(),
    )

    def _config(self, scene: Scene, params: dict[str, Any]) -> dict[str, Any]:
        d = scene.grain_diameter
        cfg = dict(params)
        if cfg["variant"] == "lattice":
            for name in ("b", "dz_v"):
                if params[name] is not None:
                    msg = (f"parameter {name!r} of model 'void' applies to variant "
                           "'offlattice' only; "
                           "the lattice's b = a / (4 sqrt 3) is set by its spacing 'a'")
                    raise ParameterError(msg)
            a = d if params["a"] is None else float(params["a"])
            if a < d * (1.0 - 1e-12):
                msg = (f"parameter 'a' of model 'void' must be >= d = {d!r} m "
                       f"(grains must not overlap), got {a!r}")
                raise ParameterError(msg)
            if a > 0.5 * scene.geometry.width:
                half = 0.5 * scene.geometry.width
                msg = (f"parameter 'a' of model 'void' must be <= L/2 = {half!r} m, "
                       f"got {a!r}")
                raise ParameterError(msg)
            cfg["a"] = a
            cfg["b"] = a / (4.0 * math.sqrt(3.0))
            cfg["dz_v"] = a * math.sqrt(3.0) / 2.0
        else:
            if params["a"] is not None:
                msg = "parameter 'a' of model 'void' applies to variant 'lattice' only"
                raise ParameterError(msg)
            cfg["b"] = _B_IN_D * d if params["b"] is None else float(params["b"])
            cfg["dz_v"] = _DZ_IN_D * d if params["dz_v"] is None else float(params["dz_v"])
            if cfg["b"] > 1000.0 * d:
                msg = (f"parameter 'b' of model 'void' must be <= 1000 d = {1000 * d!r} m, "
                       f"got {cfg['b']!r}")
                raise ParameterError(msg)
            if not 0.25 * d <= cfg["dz_v"] <= 10.0 * d:
                msg = (f"parameter 'dz_v' of model 'void' must be in [d/4, 10 d] = "
                       f"[{0.25 * d!r}, {10 * d!r}] m, got {cfg['dz_v']!r}")
                raise ParameterError(msg)
        gp.check_run_params("void", frame_rate=cfg["frame_rate"], duration=cfg["duration"],
                            warmup=cfg["warmup"], runs=cfg["runs"], seed=cfg["seed"])
        cfg["top"] = gp.fill_height(scene, _MARGIN_IN_D * d)
        cfg["n_frames"] = gp.frame_count(cfg["duration"], cfg["frame_rate"])
        return cfg

    def solve(
        self, scene: Scene, /, *, variant: str = "lattice", a: float | None = None,
        b: float | None = None, dz_v: float | None = None, frame_rate: float = 125.0,
        duration: float = 1.0, warmup: float = 0.2, runs: int = 1, seed: int | None = None,
        workers: int = 1,
    ) -> xr.Dataset:
        """Simulate the Void Model in ``scene``'s container; return tracks in its window.

        Parameters
        ----------
        scene : Scene
            Container, grain diameter ``d`` (m), bulk flow rate ``Q`` (m^2 s-1), window.
        variant : {"lattice", "offlattice"}
            Caram-Hong lattice (``b = a/(4 sqrt 3)``) or off-lattice walk with ``b``.
        a : float, optional
            Lattice spacing (m), ``>= d``; default ``d``. Lattice only.
        b : float, optional
            Void diffusion length (m); default ``1.3 d``. Off-lattice only.
        dz_v : float, optional
            Height a void step aims at (m), in ``[d/4, 10 d]``; default ``d``. Off-lattice only.
        frame_rate : float
            Frames per second (s-1); default 125.
        duration : float
            Recorded physical time (s) after the warm-up.
        warmup : float
            Physical time (s) simulated before the first frame.
        runs : int
            Independent runs along ``run`` (the dimension is present when ``runs > 1``).
        seed : int, optional
            Seed of ``numpy.random.SeedSequence``; same seed, same result, bit for bit.
        workers : int
            Threads simulating the runs in parallel (default 1); the result does not
            depend on it.

        Returns
        -------
        xarray.Dataset
            Tracks (``x``, ``z`` in m, NaN outside the window) on
            ``(run?, particle, time)``; ``time`` from the first frame (s).
        """
        params = self.check_params({
            "variant": variant, "a": a, "b": b, "dz_v": dz_v, "frame_rate": frame_rate,
            "duration": duration, "warmup": warmup, "runs": runs, "seed": seed,
            "workers": workers,
        })
        cfg = self._config(scene, params)
        from granflow_void import _kernels as K  # noqa: N812 - lazy numba import

        container = gp.Container.from_scene(scene)
        used_seed, rngs = gp.spawn_generators(cfg["seed"], cfg["runs"])
        progress = gp.Progress("void", cfg["runs"] * (cfg["warmup"] + cfg["duration"]),
                               unit="s simulated")
        t0 = time.perf_counter()
        window = scene.window_or_container
        results = gp.run_parallel(
            lambda r: _simulate(K, scene, container, cfg, rngs[r], progress, r, window),
            cfg["runs"], cfg["workers"])
        progress.close()
        diags = [res[1] for res in results]
        x, z, ids = gp.assemble_recorded([res[0] for res in results], cfg["n_frames"])
        times = np.arange(cfg["n_frames"]) / cfg["frame_rate"]
        if cfg["runs"] == 1:
            ds = granflow.tracks_dataset(x[0], z[0], times, particle=ids, scene=scene)
        else:
            ds = granflow.tracks_dataset(x, z, times, particle=ids, run=np.arange(cfg["runs"]),
                                         scene=scene)
        d = scene.grain_diameter
        steps = sum(g["steps"] for g in diags)
        sum_dx = sum(g["dx"] for g in diags)
        sum_dz = max(sum(g["dz"] for g in diags), 1e-300)
        b_meas = (sum(g["dx2"] for g in diags) - sum_dx**2 / max(steps, 1.0)) / (2.0 * sum_dz)
        method = ("Caram-Hong triangular lattice" if cfg["variant"] == "lattice"
                  else "off-lattice directed void walk")
        ds.attrs.update({
            "granflow_method": method,
            "granflow_error_estimate": gp.velocity_error_estimate(x, z, window, d),
            "granflow_seed": used_seed,
            "granflow_compute_s": time.perf_counter() - t0,
            "void_variant": cfg["variant"],
            "void_b": cfg["b"],
            "void_b_measured": float(b_meas),
            "void_dz_v": cfg["dz_v"],
            "void_fill_height": cfg["top"],
            "void_packing_fraction": float(np.mean([g["phi"] for g in diags])),
            "void_grain_rate": float(np.mean([g["J"] for g in diags])),
            "void_count": float(sum(g["voids"] for g in diags)),
            "void_recorded": float(sum(g["recorded"] for g in diags)),
        })
        if cfg["variant"] == "lattice":
            ds.attrs["void_a"] = cfg["a"]
        return ds

    def estimate(self, scene: Scene, /, **params: Any) -> Estimate:
        """Predicted wall time (s) and statistical error."""
        full = self.check_params(params)
        cfg = self._config(scene, full)
        d = scene.grain_diameter
        container = gp.Container.from_scene(scene)
        phi = gp.TRIANGULAR_FRACTION if cfg["variant"] == "lattice" else gp.PACKING_FRACTION
        J = gp.particle_rate(scene.flow_rate, phi, d)
        voids = J * (cfg["warmup"] + cfg["duration"]) * cfg["runs"]
        steps = voids * cfg["top"] / cfg["dz_v"]
        n = phi * container.area(cfg["top"]) / (0.25 * math.pi * d * d)
        seconds = steps * _SECONDS_PER_STEP * (4.0 if cfg["variant"] == "offlattice" else 1.0)
        seconds += cfg["n_frames"] * cfg["runs"] * n * 3e-8 + 0.05
        seconds /= min(cfg["workers"], cfg["runs"])
        x0, x1, z0, z1 = scene.window_or_container
        cells = max((x1 - x0) * (z1 - z0) / (1.6 * d) ** 2, 1.0)
        n_in = phi * container.area(min(z1, cfg["top"])) / (0.25 * math.pi * d * d)
        samples = n_in * (cfg["n_frames"] - 1) * cfg["runs"] / cells
        return Estimate(seconds=seconds, error=1.0 / math.sqrt(max(samples, 1e-300)),
                        method=cfg["variant"], reason=f"{voids:.3g} voids")


def _lattice(container: gp.Container, a: float, top: float, xc: float) -> dict[str, np.ndarray]:
    sites = gp.lattice_sites(container, a, top - 0.5 * a, 0.5 * a)
    x, z, j = sites[:, 0], sites[:, 1], sites[:, 2].astype(np.int64)
    k = np.rint((x - xc) / (0.5 * a)).astype(np.int64)
    kmin, kmax = int(k.min()) - 1, int(k.max()) + 1
    nrow = int(j.max()) + 2
    index = np.full((nrow, kmax - kmin + 1), -1, dtype=np.int64)
    index[j, k - kmin] = np.arange(x.size)
    up_left = index[j + 1, k - 1 - kmin]
    up_right = index[j + 1, k + 1 - kmin]
    bottom = np.flatnonzero(j == 0)
    W2 = container.array[GEO_W2]
    orifice = bottom[np.abs(x[bottom] - xc) < W2]
    if orifice.size == 0:
        orifice = bottom[np.argsort(np.abs(x[bottom] - xc))[:1]]
    return {"x": x, "z": z, "up_left": up_left, "up_right": up_right, "orifice": orifice}


def _static_cells(
    x: np.ndarray, z: np.ndarray, h: float, L2: float, top: float
) -> tuple[np.ndarray, ...]:
    ncx = int(math.ceil((2 * L2 + 2 * h) / h)) + 1
    ncz = int(math.ceil((top + 2 * h) / h)) + 1
    grid = np.array([-L2 - h, -h, h, ncx, ncz], dtype=np.float64)
    ix = np.clip(np.floor((x - grid[0]) / h).astype(np.int64), 0, ncx - 1)
    iz = np.clip(np.floor((z - grid[1]) / h).astype(np.int64), 0, ncz - 1)
    cell = iz * ncx + ix
    items = np.argsort(cell, kind="stable").astype(np.int64)
    counts = np.bincount(cell, minlength=ncx * ncz)
    start = np.zeros(ncx * ncz + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    return grid, start, items


def _simulate(
    K: Any, scene: Scene, container: gp.Container, cfg: dict[str, Any],
    rng: np.random.Generator, progress: gp.Progress, part: int,
    window: tuple[float, float, float, float],
) -> tuple[gp.FrameRecorder, dict[str, float]]:
    """One run: lattice or packing, warm up, record the window (in chunks)."""
    d = scene.grain_diameter
    top = cfg["top"]
    geo = container.array
    lattice = cfg["variant"] == "lattice"
    if lattice:
        lat = _lattice(container, cfg["a"], top, float(geo[GEO_XC]))
        sx, sz = lat["x"], lat["z"]
    else:
        sx, sz, _ = gp.random_packing(container, d, top, rng)
        grid, start, items = _static_cells(sx, sz, 1.0000001 * d, float(geo[GEO_L2]), top)
    n = sx.size
    occ = np.arange(n, dtype=np.int64)
    slot_of = np.arange(n, dtype=np.int64)
    tid = np.arange(n, dtype=np.int64)
    phi = n * 0.25 * math.pi * d * d / container.area(top)
    J = gp.particle_rate(scene.flow_rate, phi, d)
    stats = np.zeros(5)
    next_id = n
    sig = 0.0
    if not lattice:
        sig = _calibrate_sigma(K, occ, slot_of, sx, sz, grid, start, items, geo, d, cfg, rng)

    def advance(n_voids: int) -> None:
        nonlocal next_id
        if n_voids <= 0:
            return
        if lattice:
            next_id = K.run_lattice_voids(occ, slot_of, sx, sz, lat["up_left"], lat["up_right"],
                                          lat["orifice"], n_voids, rng, tid, next_id, stats)
        else:
            next_id = K.run_offlattice_voids(occ, slot_of, sx, sz, grid, start, items, geo, d,
                                             sig, cfg["dz_v"], n_voids, rng, tid, next_id, stats)

    n_warm = int(round(cfg["warmup"] * J))
    done = 0
    while done < n_warm:
        check_interrupt()  # Ctrl-C stops a run on any thread
        step = min(4096, n_warm - done)
        advance(step)
        done += step
        progress.update_part(part, done / J)
    n_frames = cfg["n_frames"]
    rec = gp.FrameRecorder(window)
    alive = np.ones(n, dtype=np.bool_)
    voids_before = float(stats[4])
    done = 0
    for k in range(n_frames):
        target = int(round(k / cfg["frame_rate"] * J))
        advance(target - done)
        done = max(done, target)
        rec.add(sx[slot_of], sz[slot_of], tid, alive)
        progress.update_part(part, cfg["warmup"] + k / cfg["frame_rate"])
    diag = {"sig": sig, "phi": phi, "J": J, "dx2": stats[0], "dz": stats[1], "dx": stats[2],
            "steps": stats[3], "voids": stats[4], "recorded": float(stats[4]) - voids_before}
    return rec, diag


def _calibrate_sigma(
    K: Any, occ: np.ndarray, slot_of: np.ndarray, sx: np.ndarray, sz: np.ndarray,
    grid: np.ndarray, start: np.ndarray, items: np.ndarray, geo: np.ndarray, d: float,
    cfg: dict[str, Any], rng: np.random.Generator,
) -> float:
    """Spread of the aimed step that realises ``Var(dx) / (2 dz) = b`` (m).

    Snapping the aim to grain positions adds variance; three rounds of 400
    voids on a scratch copy of the packing correct the aim's variance by the
    measured excess (deterministic: they draw from the run's generator).
    """
    b, dzv = cfg["b"], cfg["dz_v"]
    sig2 = 2.0 * b * dzv
    for _ in range(3):
        o, so = occ.copy(), slot_of.copy()
        t = np.zeros(o.size, dtype=np.int64)
        st = np.zeros(5)
        K.run_offlattice_voids(o, so, sx, sz, grid, start, items, geo, d, math.sqrt(sig2), dzv,
                               400, rng, t, 0, st)
        steps = max(st[3], 1.0)
        if st[1] <= 0:
            break
        b_meas = (st[0] - st[2] ** 2 / steps) / (2.0 * st[1])
        sig2 = max(sig2 + 2.0 * (b - b_meas) * st[1] / steps, 0.0)
    return math.sqrt(sig2)
