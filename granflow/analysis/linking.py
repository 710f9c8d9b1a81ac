"""Link particle detections frame to frame into trajectories.

The paper's rule: a particle is linked to the detection within
``search_radius = 0.66 d`` of it in the next frame. Links are one-to-one: with
``method="greedy"`` (default) every candidate pair within the radius is taken
in order of increasing distance, skipping detections already linked (an
exact greedy matching; candidates found on a grid of cell ``search_radius``
in a compiled kernel, or with :class:`scipy.spatial.cKDTree` when the
detections are too spread out for a grid); ``method="mutual"`` keeps only mutual nearest
neighbours. A ``predict`` (mean field or callable) shifts each detection by its
expected displacement before the search, so fast regions near the orifice,
where a grain moves a sizeable fraction of ``d`` per frame, still link
correctly. Unlinked detections start new tracks; gaps are not bridged.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import xarray as xr

from granflow.core.scene import Scene
from granflow.exceptions import ParameterError, SchemaError

__all__ = ["link", "link_ids_to_tracks"]

Predict = Callable[[np.ndarray, np.ndarray], tuple[npt.ArrayLike, npt.ArrayLike]]

_GREEDY: Any = None
_K_CANDIDATES = 6


def _match_py(p, b, r, match):  # type: ignore[no-untyped-def]
    """Greedy one-to-one matching of sources ``p`` to targets ``b`` within ``r``.

    numba kernel body: targets are bucketed on a grid of cell ``r`` (a
    counting sort), every pair within ``r`` is collected, pairs are taken in
    order of increasing distance skipping used sources and targets.
    ``match[j]`` receives the source of target ``j`` (or stays -1).
    Returns False (doing nothing) when the grid would be too large.
    """
    n_s = p.shape[0]
    n_t = b.shape[0]
    x0 = b[0, 0]
    z0 = b[0, 1]
    x1 = x0
    z1 = z0
    for j in range(n_t):
        x0 = min(x0, b[j, 0])
        x1 = max(x1, b[j, 0])
        z0 = min(z0, b[j, 1])
        z1 = max(z1, b[j, 1])
    nx = int((x1 - x0) / r) + 1
    nz = int((z1 - z0) / r) + 1
    if nx * nz > 8 * n_t + 1_000_000:
        return False
    cell = np.empty(n_t, dtype=np.int64)
    start = np.zeros(nx * nz + 1, dtype=np.int64)
    for j in range(n_t):
        c = int((b[j, 1] - z0) / r) * nx + int((b[j, 0] - x0) / r)
        cell[j] = c
        start[c + 1] += 1
    for c in range(nx * nz):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n_t, dtype=np.int64)
    for j in range(n_t):
        order[fill[cell[j]]] = j
        fill[cell[j]] += 1
    r2 = r * r
    n_pairs = 0
    src = np.empty(0, dtype=np.int64)
    dst = np.empty(0, dtype=np.int64)
    dd = np.empty(0)
    for sweep in range(2):  # count, then fill
        if sweep == 1:
            src = np.empty(n_pairs, dtype=np.int64)
            dst = np.empty(n_pairs, dtype=np.int64)
            dd = np.empty(n_pairs)
        n_pairs = 0
        for i in range(n_s):
            px = p[i, 0]
            pz = p[i, 1]
            ci = int(np.floor((px - x0) / r))
            cj = int(np.floor((pz - z0) / r))
            for jj in range(max(cj - 1, 0), min(cj + 2, nz)):
                for ii in range(max(ci - 1, 0), min(ci + 2, nx)):
                    c = jj * nx + ii
                    for m in range(start[c], start[c + 1]):
                        j = order[m]
                        d2 = (b[j, 0] - px) ** 2 + (b[j, 1] - pz) ** 2
                        if d2 <= r2:
                            if sweep == 1:
                                src[n_pairs] = i
                                dst[n_pairs] = j
                                dd[n_pairs] = d2
                            n_pairs += 1
    used_s = np.zeros(n_s, dtype=np.bool_)
    used_t = np.zeros(n_t, dtype=np.bool_)
    for e in np.argsort(dd, kind="mergesort"):
        i = src[e]
        j = dst[e]
        if used_s[i] or used_t[j]:
            continue
        used_s[i] = True
        used_t[j] = True
        match[j] = i
    return True


def _greedy_py(src, dst, order, n_src, n_dst, out):  # type: ignore[no-untyped-def]
    """Greedy matching over candidate pairs already sorted (numba kernel body)."""
    used_s = np.zeros(n_src, dtype=np.bool_)
    used_d = np.zeros(n_dst, dtype=np.bool_)
    for m in range(order.size):
        e = order[m]
        i = src[e]
        j = dst[e]
        if used_s[i] or used_d[j]:
            continue
        used_s[i] = True
        used_d[j] = True
        out[j] = i


def _kernels() -> tuple[Any, Any]:
    global _GREEDY
    if _GREEDY is None:
        import numba

        jit = numba.njit(cache=True, nogil=True)
        _GREEDY = (jit(_match_py), numba.njit(cache=True, nogil=True)(_greedy_py))
    return _GREEDY


def _as_frames(positions_per_frame: Sequence[npt.ArrayLike]) -> list[np.ndarray]:
    if isinstance(positions_per_frame, str | bytes | xr.Dataset) or not isinstance(
            positions_per_frame, Iterable):
        msg = ("positions_per_frame must be a sequence with one (n, 2) array of (x, z) in m per "
               f"frame, got {type(positions_per_frame).__name__}")
        raise SchemaError(msg)
    frames = []
    for k, p in enumerate(positions_per_frame):
        try:
            a = np.asarray(p, dtype=float)
        except (TypeError, ValueError):
            shown = repr(p) if len(repr(p)) <= 60 else repr(p)[:57] + "..."
            msg = (f"positions_per_frame[{k}] must be an (n, 2) array of (x, z) in m, "
                   f"got {shown}")
            raise SchemaError(msg) from None
        if a.size == 0:
            a = a.reshape(0, 2)
        if a.ndim != 2 or a.shape[1] != 2:
            msg = (f"positions_per_frame[{k}] must be an (n, 2) array of (x, z) in m, "
                   f"got shape {a.shape}")
            raise SchemaError(msg)
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))[:5]
            msg = f"positions_per_frame[{k}] has NaN or infinite positions at rows {bad.tolist()}"
            raise SchemaError(msg)
        frames.append(a)
    if not frames:
        msg = "positions_per_frame is empty; give one (n, 2) array per frame"
        raise SchemaError(msg)
    return frames


def _predictor(predict: xr.Dataset | Predict | None, frame_rate: float | None) -> Predict | None:
    if predict is None:
        return None
    if isinstance(predict, xr.Dataset):
        from granflow.analysis.checks import require_kind
        from granflow.analysis.tracks import mean_flow_at

        require_kind(predict, "field", "link(predict=...)")
        if frame_rate is None:
            msg = "link(predict=<field>) needs frame_rate (s-1) to turn u, v into displacements"
            raise SchemaError(msg)
        from granflow.analysis.tracks import ensemble_mean

        field = ensemble_mean(predict) if "run" in predict.dims else predict
        fps = float(frame_rate)

        def from_field(x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            u, v = mean_flow_at(field, x, z)
            return u / fps, -v / fps

        return from_field
    if callable(predict):
        return predict
    msg = ("predict must be a field dataset, a callable (x, z) -> (dx, dz) or None, "
           f"got {type(predict).__name__}")
    raise SchemaError(msg)


def link(
    positions_per_frame: Sequence[npt.ArrayLike],
    *,
    search_radius: float,
    predict: xr.Dataset | Predict | None = None,
    frame_rate: float | None = None,
    scene: Scene | None = None,
    method: str = "greedy",
    start_time: float = 0.0,
) -> list[np.ndarray] | xr.Dataset:
    """Link per-frame detections into particle tracks.

    Parameters
    ----------
    positions_per_frame : sequence of (n_i, 2) array_like
        Detections ``(x, z)`` (m) in each frame, in any order.
    search_radius : float
        Largest distance (m) between a (predicted) position and its match in
        the next frame; the paper's is ``0.66 d``.
    predict : field dataset or callable, optional
        Expected displacement per frame added before the search: a field
        dataset with mean ``u``, ``v`` (interpolated, needs ``frame_rate``)
        or a callable ``(x, z) -> (dx, dz)`` returning metres per frame.
    frame_rate : float, optional
        Frames per second; needed with a field ``predict`` or a ``scene``.
    scene : Scene, optional
        If given, return a validated tracks dataset instead of ids.
    method : {"greedy", "mutual"}
        One-to-one rule (see the module docstring).
    start_time : float
        Time of the first frame (s) for the tracks dataset.

    Returns
    -------
    list of numpy.ndarray or xarray.Dataset
        Without ``scene``: one int64 array per frame giving the track id of
        each detection (ids ``0, 1, ...`` in order of first appearance).
        With ``scene``: the tracks dataset (``particle`` = track id, time
        ``start_time + frame / frame_rate``), validated by
        :func:`granflow.ingest.tracks_from_arrays`.

    Raises
    ------
    SchemaError
        Malformed frames, non-positive radius, unknown method.
    """
    from scipy.spatial import cKDTree

    frames = _as_frames(positions_per_frame)
    try:
        r = float(search_radius)
    except (TypeError, ValueError):
        msg = (f"search_radius must be a distance > 0 m (the paper's is 0.66 d), "
               f"got {search_radius!r}")
        raise ParameterError(msg) from None
    if not math.isfinite(r) or r <= 0.0:
        msg = (f"search_radius must be a distance > 0 m (the paper's is 0.66 d), "
               f"got {search_radius!r}")
        raise SchemaError(msg)
    if method not in ("greedy", "mutual"):
        msg = f"method must be 'greedy' or 'mutual', got {method!r}"
        raise SchemaError(msg)
    if frame_rate is not None and not (math.isfinite(float(frame_rate)) and float(frame_rate) > 0):
        msg = f"frame_rate must be > 0 frames per second, got {frame_rate!r}"
        raise SchemaError(msg)
    pred = _predictor(predict, frame_rate)
    match_grid, greedy = _kernels() if method == "greedy" else (None, None)
    ids = [np.arange(frames[0].shape[0], dtype=np.int64)]
    next_id = frames[0].shape[0]
    for k in range(len(frames) - 1):
        a, b = frames[k], frames[k + 1]
        match = np.full(b.shape[0], -1, dtype=np.int64)
        if a.shape[0] and b.shape[0]:
            p = a
            if pred is not None:
                dx, dz = pred(a[:, 0], a[:, 1])
                p = a + np.column_stack([np.broadcast_to(dx, a.shape[:1]),
                                         np.broadcast_to(dz, a.shape[:1])])
            if match_grid is not None:
                done = match_grid(np.ascontiguousarray(p), b, r, match)
                if not done:  # detections spread too thinly for a grid: use a tree
                    tree = cKDTree(b)
                    kk = min(_K_CANDIDATES, b.shape[0])
                    dist, j = tree.query(p, k=kk, distance_upper_bound=r)
                    dist = dist.reshape(p.shape[0], kk)
                    j = j.reshape(p.shape[0], kk)
                    hit = np.isfinite(dist)
                    order = np.argsort(dist[hit], kind="stable")
                    greedy(np.nonzero(hit)[0], j[hit], order, a.shape[0], b.shape[0], match)
            else:
                tree = cKDTree(b)
                dist, j = tree.query(p, k=1, distance_upper_bound=r)
                back_d, back_i = cKDTree(p).query(b, k=1, distance_upper_bound=r)
                ok = np.isfinite(dist)
                src = np.nonzero(ok)[0]
                tgt = j[ok]
                mutual = back_i[tgt] == src
                match[tgt[mutual]] = src[mutual]
        new = match < 0
        out = np.empty(b.shape[0], dtype=np.int64)
        out[~new] = ids[k][match[~new]]
        out[new] = np.arange(next_id, next_id + int(new.sum()))
        next_id += int(new.sum())
        ids.append(out)
    if scene is None:
        return ids
    if frame_rate is None:
        msg = "link(scene=...) needs frame_rate (s-1) to give the tracks a time coordinate"
        raise SchemaError(msg)
    return link_ids_to_tracks(frames, ids, frame_rate=float(frame_rate), scene=scene,
                              start_time=start_time)


def link_ids_to_tracks(
    positions_per_frame: Sequence[npt.ArrayLike],
    ids: Sequence[npt.ArrayLike],
    *,
    frame_rate: float,
    scene: Scene,
    start_time: float = 0.0,
) -> xr.Dataset:
    """Scatter per-frame detections with track ids into a tracks dataset.

    Parameters
    ----------
    positions_per_frame : sequence of (n_i, 2) array_like
        Detections ``(x, z)`` (m) per frame.
    ids : sequence of int arrays
        Track id of each detection (as returned by :func:`link`).
    frame_rate : float
        Frames per second.
    scene : Scene
        The scene (positions are checked against its container).
    start_time : float
        Time of the first frame (s).
    """
    from granflow.analysis.ingest import tracks_from_arrays

    frames = _as_frames(positions_per_frame)
    all_ids = np.concatenate([np.asarray(i, dtype=np.int64) for i in ids])
    particles, inv = np.unique(all_ids, return_inverse=True)
    t_idx = np.concatenate([np.full(f.shape[0], k) for k, f in enumerate(frames)])
    pos = np.concatenate(frames)
    x = np.full((particles.size, len(frames)), np.nan)
    z = np.full_like(x, np.nan)
    x[inv, t_idx] = pos[:, 0]
    z[inv, t_idx] = pos[:, 1]
    time = start_time + np.arange(len(frames)) / frame_rate
    return tracks_from_arrays(x, z, time, particle=particles, scene=scene)
