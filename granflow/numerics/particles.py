"""Shared, numpy-only helpers of the particle backends (``void``, ``spot``).

The particle backends simulate disks of diameter ``d`` in the scene's
container and return a tracks dataset. What they share lives here, so that
each plugin stays a self-contained package (their numba kernels live in the
plugins' own ``_kernels.py``):

* from :mod:`granflow.numerics.packing`: :class:`Container` (the walls as a small float
  array the kernels read), :func:`random_packing` (a disordered packing built
  by deposition), :func:`deposit` (one grain dropped onto the free surface;
  also the re-insertion), :func:`jittered_lattice`, :func:`lattice_sites`,
  :func:`bond_order`;
* :func:`fill_height` -- how high to fill (the window top plus a margin);
* :func:`particle_rate` -- the flux conversion from the scene's ``Q``;
* :func:`spawn_generators` -- ``runs`` independent streams from one seed;
* :class:`FrameRecorder` -- the in-window positions of every frame, kept in
  fixed-size numpy chunks (memory grows with what the window sees, not with
  the container), and :func:`assemble_recorded` -- those to the tracks layout;
* :func:`assemble_tracks` -- dense frames to the tracks layout (only
  trajectories seen inside the window; NaN elsewhere);
* :func:`run_parallel` -- the independent runs on a thread pool (the
  kernels release the GIL);
* :func:`velocity_error_estimate` -- the statistical-error attribute;
* :class:`Progress` -- the progress line (:class:`granflow.numerics.Progress`).

Flux convention (PHYSICS.md): the scene's ``Q`` is the *bulk* flux, the
grains' area flux divided by the packing fraction. A simulation whose
packing has area fraction ``phi`` (measured on its own initial packing) must
therefore drain ``J = Q phi / (pi d^2 / 4)`` grains per second (per unit
depth of the quasi-2-D cell); its bulk mean velocity then integrates to
``Q`` across the container, as the kinematic solution does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np

from granflow.core.interrupt import WorkerGroup
from granflow.core.progress import Progress
from granflow.exceptions import ParameterError
from granflow.numerics.packing import (  # noqa: F401  (GEO_* re-exported for the kernels)
    GEO_COS,
    GEO_COT,
    GEO_HOPPER,
    GEO_L2,
    GEO_SIN,
    GEO_W2,
    GEO_XC,
    PACKING_FRACTION,
    TRIANGULAR_FRACTION,
    Container,
    bond_order,
    deposit,
    jittered_lattice,
    lattice_sites,
    random_packing,
)
from granflow.plugin.backend import ParameterSpec

if TYPE_CHECKING:
    from granflow.core.scene import Scene

__all__ = [
    "PACKING_FRACTION",
    "TRIANGULAR_FRACTION",
    "Container",
    "FrameRecorder",
    "Progress",
    "assemble_recorded",
    "assemble_tracks",
    "bond_order",
    "check_run_params",
    "deposit",
    "fill_height",
    "frame_count",
    "jittered_lattice",
    "lattice_sites",
    "particle_rate",
    "plain",
    "random_packing",
    "run_parallel",
    "spawn_generators",
    "velocity_error_estimate",
    "workers_parameter",
]


def fill_height(scene: Scene, margin: float) -> float:
    """Height to fill with grains: the window top plus ``margin``, at most ``H`` (m).

    The backends simulate only the container up to here: the free surface,
    where grains are re-inserted, stays ``margin`` above the window.
    """
    return float(min(scene.geometry.height, scene.window_or_container[3] + margin))



def particle_rate(flow_rate: float, fraction: float, d: float) -> float:
    """Grains per second draining through the orifice: ``J = Q phi / (pi d^2 / 4)`` (s-1).

    ``Q`` is the bulk flux (m^2 s-1), ``phi`` the simulation's area fraction.
    """
    return flow_rate * fraction / (0.25 * math.pi * d * d)


def check_run_params(
    model: str, *, frame_rate: float, duration: float, warmup: float, runs: int,
    seed: int | None,
) -> None:
    """Cross-checks of the run parameters beyond their :class:`ParameterSpec` bounds."""
    n_frames = int(math.floor(duration * frame_rate + 1e-9)) + 1
    if n_frames < 2:
        msg = (
            f"parameter 'duration' of model {model!r} must cover at least one frame interval "
            f"1/frame_rate = {1.0 / frame_rate!r} s, got {duration!r}"
        )
        raise ParameterError(msg)
    if n_frames > 10_000_000:
        msg = f"parameter 'duration' of model {model!r} asks for {n_frames} frames; at most 1e7"
        raise ParameterError(msg)


def spawn_generators(seed: int | None, runs: int) -> tuple[int, list[np.random.Generator]]:
    """``runs`` independent generators from ``SeedSequence(seed).spawn(runs)``.

    ``seed=None`` draws a fresh seed from the OS, returned so it can be recorded;
    it is below ``2**53`` so that it survives a round trip through a float
    (netCDF attributes, JSON, :meth:`granflow.ParameterSpec.check`).
    """
    if seed is None:
        entropy = np.random.SeedSequence().entropy
        assert isinstance(entropy, int)  # a fresh SeedSequence draws one int
        seed = entropy % (2**53)
    children = np.random.SeedSequence(int(seed)).spawn(runs)
    return int(seed), [np.random.Generator(np.random.PCG64(c)) for c in children]


def frame_count(duration: float, frame_rate: float) -> int:
    """Number of frames ``0, 1/f, ..., <= duration`` (at least 2)."""
    return max(int(math.floor(duration * frame_rate + 1e-9)) + 1, 2)


def assemble_tracks(
    frames_x: list[np.ndarray], frames_z: list[np.ndarray], frames_id: list[np.ndarray],
    frames_alive: list[np.ndarray], window: tuple[float, float, float, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recorded frames (one preallocated ``(n_frames, n_slots)`` block per run) to tracks.

    Every slot holds one grain at a time; a grain re-inserted at the surface
    gets a new trajectory identifier, so a trajectory never jumps from the
    orifice to the top. Only trajectories seen inside ``window`` at some frame
    are kept; positions outside the window (or while a grain is not in the
    container) are NaN.

    Returns
    -------
    x, z : numpy.ndarray
        Shape ``(runs, n_trajectories, n_frames)`` (m).
    ids : numpy.ndarray
        Sorted trajectory identifiers (the ``particle`` coordinate).
    """
    x0, x1, z0, z1 = window
    masks = []
    present = []
    for fx, fz, fid, fa in zip(frames_x, frames_z, frames_id, frames_alive, strict=True):
        m = fa & (fx >= x0) & (fx <= x1) & (fz >= z0) & (fz <= z1)
        masks.append(m)
        present.append(np.unique(fid[m]))
    ids = np.unique(np.concatenate(present)) if present else np.zeros(0, np.int64)
    runs = len(frames_x)
    n_frames = frames_x[0].shape[0] if runs else 0
    x_out = np.full((runs, ids.size, n_frames), np.nan)
    z_out = np.full((runs, ids.size, n_frames), np.nan)
    if not runs:
        return x_out, z_out, ids.astype(np.int64)
    t_idx = np.broadcast_to(np.arange(n_frames)[:, None], frames_x[0].shape)
    for r in range(runs):
        m = masks[r]
        rows = np.searchsorted(ids, frames_id[r][m])
        cols = t_idx[m]
        x_out[r, rows, cols] = frames_x[r][m]
        z_out[r, rows, cols] = frames_z[r][m]
    return x_out, z_out, ids.astype(np.int64)


def velocity_error_estimate(
    x: np.ndarray, z: np.ndarray, window: tuple[float, float, float, float], d: float,
    cell: float = 1.6,
) -> float:
    """Relative statistical error of the mean velocity field from these tracks.

    ``1 / sqrt(n)``, with ``n`` the mean number of frame-to-frame displacement
    samples per averaging cell (``cell`` grain diameters square, the paper's
    1.6 d) inside the window, summed over runs. It assumes a per-sample
    relative scatter of order one (in the plug region of the spot model it is
    about 0.3, near the orifice larger): an order-of-magnitude estimate,
    treating successive displacements as independent.
    """
    x0, x1, z0, z1 = window
    ok = np.isfinite(x[..., 1:]) & np.isfinite(x[..., :-1])
    n_samples = float(np.count_nonzero(ok))
    n_cells = max((x1 - x0) * (z1 - z0) / (cell * d) ** 2, 1.0)
    per_cell = n_samples / n_cells
    return float(1.0 / math.sqrt(per_cell)) if per_cell > 0 else 1.0


def run_parallel(func: Callable[[int], Any], n: int, workers: int) -> list[Any]:
    """``[func(0), ..., func(n - 1)]``, on ``min(workers, n)`` threads.

    The particle kernels release the GIL (numba ``nogil=True``), so independent
    runs proceed in parallel in one process, sharing nothing but the progress
    line. Each run owns its generator and arrays, so the results do not depend
    on ``workers``. ``workers = 1`` runs them one after the other in this thread.
    The first exception raised by a run is re-raised.
    """
    workers = max(1, min(int(workers), n))
    if workers == 1:
        return [func(i) for i in range(n)]
    group = WorkerGroup()  # one Ctrl-C stops every run at its next progress update
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="granflow-run") as pool, \
            group.waiting():
        futures = [pool.submit(group.wrap(func), i) for i in range(n)]
        return [f.result() for f in futures]


class FrameRecorder:
    """The positions of the grains inside the window, frame after frame, in chunks.

    Each :meth:`add` appends the grains inside ``window`` to fixed-size numpy
    chunks (``chunk`` entries each: frame index, trajectory id, ``x``, ``z``);
    a chunk, once full, is never copied again. Memory therefore grows with the
    number of (grain, frame) samples the window sees, about the size of the
    tracks that are returned, and not with the container's grain count.
    """

    def __init__(self, window: tuple[float, float, float, float], chunk: int = 1 << 18) -> None:
        self.window = window
        self.chunk = int(chunk)
        self._chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._fill = self.chunk  # no open chunk yet
        self.n_frames = 0

    def _open(self) -> None:
        c = self.chunk
        self._chunks.append((np.empty(c, np.int32), np.empty(c, np.int64), np.empty(c),
                             np.empty(c)))
        self._fill = 0

    def add(self, x: np.ndarray, z: np.ndarray, ids: np.ndarray, alive: np.ndarray) -> None:
        """Record one frame: grains with ``alive`` and their centre inside the window."""
        x0, x1, z0, z1 = self.window
        sel = np.flatnonzero(alive & (x >= x0) & (x <= x1) & (z >= z0) & (z <= z1))
        k = self.n_frames
        self.n_frames += 1
        start = 0
        while start < sel.size:
            if self._fill >= self.chunk:
                self._open()
            f, t, cx, cz = self._chunks[-1]
            m = min(sel.size - start, self.chunk - self._fill)
            part = sel[start:start + m]
            a, b = self._fill, self._fill + m
            f[a:b] = k
            t[a:b] = ids[part]
            cx[a:b] = x[part]
            cz[a:b] = z[part]
            self._fill = b
            start += m

    @property
    def samples(self) -> int:
        """Number of (grain, frame) samples recorded."""
        if not self._chunks:
            return 0
        return (len(self._chunks) - 1) * self.chunk + self._fill

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """All samples: ``(frame, id, x, z)`` (one concatenation, at assembly)."""
        if not self._chunks:
            return (np.zeros(0, np.int32), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        parts = [tuple(a[: self.chunk] for a in c) for c in self._chunks[:-1]]
        parts.append(tuple(a[: self._fill] for a in self._chunks[-1]))
        out = tuple(np.concatenate([p[i] for p in parts]) for i in range(4))
        return out  # type: ignore[return-value]


def assemble_recorded(
    recorders: Sequence[FrameRecorder], n_frames: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recorded window samples (one :class:`FrameRecorder` per run) to the tracks layout.

    Returns
    -------
    x, z : numpy.ndarray
        Shape ``(runs, n_trajectories, n_frames)`` (m), NaN where a trajectory
        is not inside the window.
    ids : numpy.ndarray
        Sorted trajectory identifiers (the ``particle`` coordinate): every
        trajectory seen inside the window in some frame of some run.
    """
    data = [r.arrays() for r in recorders]
    ids = (np.unique(np.concatenate([d[1] for d in data])) if data
           else np.zeros(0, np.int64))
    x_out = np.full((len(data), ids.size, n_frames), np.nan)
    z_out = np.full((len(data), ids.size, n_frames), np.nan)
    for r, (f, t, x, z) in enumerate(data):
        rows = np.searchsorted(ids, t)
        x_out[r, rows, f] = x
        z_out[r, rows, f] = z
    return x_out, z_out, ids.astype(np.int64)


def plain(value: Any) -> Any:
    """A value made JSON/netCDF friendly (numpy scalars to Python)."""
    if isinstance(value, np.generic):
        return value.item()
    return value


def workers_parameter() -> ParameterSpec:
    """The ``workers`` parameter of the particle backends (threads for the runs)."""
    return ParameterSpec(
        name="workers", type=int, units="1", default=1, bounds=(1, 256),
        description="threads simulating the runs in parallel (the result does not depend "
                    "on it; 1: one after the other)")


def recording_parameters(*, duration: float, warmup: float) -> tuple[ParameterSpec, ...]:
    """The recording parameters every particle backend shares.

    ``frame_rate`` (s-1), ``duration`` and ``warmup`` (physical s), ``runs``
    and ``seed``; the two durations' defaults are the backend's own.
    """
    return (
        ParameterSpec(name="frame_rate", units="s-1", default=125.0, positive=True,
                      bounds=(None, 1e6), description="frames per second of the tracks"),
        ParameterSpec(name="duration", units="s", default=duration, positive=True,
                      description="physical time recorded after the warm-up"),
        ParameterSpec(name="warmup", units="s", default=warmup, bounds=(0.0, None),
                      description="physical time simulated before recording"),
        ParameterSpec(name="runs", type=int, units="1", default=1, bounds=(1, 10_000),
                      description="independent runs (SeedSequence(seed).spawn(runs))"),
        ParameterSpec(name="seed", type=int, units="1", default=None, bounds=(0, 2**63 - 1),
                      description="random seed; None draws one (recorded as granflow_seed)"),
    )
