"""The mean flow of particle tracks on cells: binning, interpolation, held-out fields.

* :func:`bin_kernel`: the compiled per-cell sums of frame-to-frame velocities
  behind :func:`granflow.tracks.to_field` and the fields below.
* :func:`grid`: the cells of a scene (edges on the left wall and at ``z = 0``).
* :func:`interpolate`: bilinear interpolation of cell means that skips empty
  cells (the numerics of :func:`granflow.tracks.mean_flow_at`).
* :func:`ensemble_mean`: a per-run field averaged over runs
  (:func:`granflow.tracks.ensemble_mean`).
* :func:`block_field`: the tracks' own mean flow, pooled over runs, in
  three blocks of time (:class:`BlockField`), and for each step the two
  *held-out* flows of the other two blocks, without the step's own track
  and without the part of a neighbouring block next to the step's
  (:meth:`BlockField.held_out`). :func:`granflow.tracks.diffusion`
  multiplies the random displacements about the two, which removes the
  self-bias of a mean flow made from the same tracks (see its notes).

Heavy imports (numba) happen on first use.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import xarray as xr

from granflow.analysis.checks import require_kind
from granflow.core.scene import Scene
from granflow.core.schema import field_dataset

__all__ = ["BlockField", "bin_kernel", "block_field", "combine", "corners", "ensemble_mean",
           "grid", "interpolate"]

_KERNELS: dict[str, Any] = {}


def _bin_steps_py(  # type: ignore[no-untyped-def]
    x, z, t, x0, z0, cell, nx, nz, uref, vref, cnt, su, sv, suu, svv
):
    """Accumulate per-cell sums of one (particle, time) chunk (numba kernel body)."""
    n_p, n_t = x.shape
    inv_cell = 1.0 / cell
    for p in range(n_p):
        for k in range(n_t - 1):
            xa = x[p, k]
            xb = x[p, k + 1]
            za = z[p, k]
            zb = z[p, k + 1]
            if not (math.isfinite(xa) and math.isfinite(xb) and math.isfinite(za)
                    and math.isfinite(zb)):
                continue
            i = int(math.floor((0.5 * (xa + xb) - x0) * inv_cell))
            j = int(math.floor((0.5 * (za + zb) - z0) * inv_cell))
            if i < 0 or i >= nx or j < 0 or j >= nz:
                continue
            dt = t[k + 1] - t[k]
            u = (xb - xa) / dt - uref
            v = (za - zb) / dt - vref
            c = j * nx + i
            cnt[c] += 1
            su[c] += u
            sv[c] += v
            suu[c] += u * u
            svv[c] += v * v


def bin_kernel() -> Any:
    """The compiled :func:`_bin_steps_py` (numba, compiled on first use and cached)."""
    if "bin" not in _KERNELS:
        import numba

        _KERNELS["bin"] = numba.njit(cache=True, nogil=True)(_bin_steps_py)
    return _KERNELS["bin"]


def grid(scene: Scene, cell: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Cell centres ``(x, z)`` (m) covering the window, edges on the left wall and ``z = 0``.

    Returns the centres and the lower-left corner ``(x0, z0)`` of the grid.
    """
    wx0, wx1, wz0, wz1 = scene.window_or_container
    xl = -0.5 * scene.geometry.width
    eps = 1e-9
    i0 = math.floor((wx0 - xl) / cell + eps)
    i1 = math.ceil((wx1 - xl) / cell - eps)
    j0 = math.floor(wz0 / cell + eps)
    j1 = math.ceil(wz1 / cell - eps)
    x0 = xl + i0 * cell
    z0 = j0 * cell
    xc = x0 + (np.arange(i1 - i0) + 0.5) * cell
    zc = z0 + (np.arange(j1 - j0) + 0.5) * cell
    return xc, zc, x0, z0


def reference_velocity(xs: np.ndarray, zs: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Mean ``(u, v)`` (m s-1) over the first 64 steps: the reference the sums are taken about."""
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        m = min(xs.shape[1], 65)
        dt = np.diff(t[:m])
        uref = float(np.nan_to_num(np.nanmean(np.diff(xs[:, :m], axis=1) / dt)))
        vref = float(np.nan_to_num(np.nanmean(-np.diff(zs[:, :m], axis=1) / dt)))
    return uref, vref


def corners(xs: np.ndarray, zs: np.ndarray, x: np.ndarray,
            z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The four cell centres around each position and their bilinear weights.

    Returns flat cell indices ``j * nx + i`` and weights, each ``(4, n)``;
    positions beyond the outer centres take the edge values.
    """
    x = np.asarray(x, dtype=float).ravel()
    z = np.asarray(z, dtype=float).ravel()

    def locate(g: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if g.size == 1:
            return np.zeros(q.shape, dtype=np.intp), np.zeros(q.shape)
        qc = np.clip(np.nan_to_num(q), g[0], g[-1])
        i = np.clip(np.searchsorted(g, qc, side="right") - 1, 0, g.size - 2)
        return i, (qc - g[i]) / (g[i + 1] - g[i])

    ix, fx = locate(xs, x)
    iz, fz = locate(zs, z)
    ix1 = np.minimum(ix + 1, xs.size - 1)
    iz1 = np.minimum(iz + 1, zs.size - 1)
    nx = xs.size
    idx = np.stack([iz * nx + ix, iz * nx + ix1, iz1 * nx + ix, iz1 * nx + ix1])
    w = np.stack([(1 - fz) * (1 - fx), (1 - fz) * fx, fz * (1 - fx), fz * fx])
    return idx, w


def combine(values: np.ndarray, has: np.ndarray, w: np.ndarray, empty: float) -> np.ndarray:
    """Bilinear combination of corner ``values`` (4, n) where ``has`` data, weights ``w``.

    Where all the weight falls on corners without data, the mean of those
    with data; ``empty`` where no corner has data.
    """
    v0 = np.where(has, values, 0.0)
    den = (w * has).sum(0)
    den4 = has.sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean4 = np.where(den4 > 0, v0.sum(0) / np.where(den4 > 0, den4, 1), empty)
        return np.where(den > 1e-12, (w * v0).sum(0) / np.where(den > 1e-12, den, 1.0), mean4)


def interpolate(xs: np.ndarray, zs: np.ndarray, arrays: list[np.ndarray | None],
                x: np.ndarray, z: np.ndarray, empty: float = 0.0) -> list[np.ndarray]:
    """Bilinear interpolation of cell values ``arrays`` (each ``(nz, nx)``) at ``(x, z)``.

    Empty (NaN) cells are skipped: where all the weight falls on empty cells,
    the mean of the non-empty ones among the four neighbours; positions
    beyond the outer centres take the edge values; ``empty`` where none of
    the four neighbouring cells has data. A ``None`` array gives zeros.
    """
    shape = np.shape(x)
    idx, w = corners(xs, zs, x, z)
    res = []
    for a in arrays:
        if a is None:
            res.append(np.zeros(shape))
            continue
        vals = np.asarray(a, dtype=float).ravel()[idx]
        res.append(combine(vals, np.isfinite(vals), w, empty).reshape(shape))
    return res


def block_edges(n_steps: int, n_blocks: int) -> np.ndarray:
    """First step of each time block and the end: step ``k`` is in block ``k * B // n_steps``."""
    return np.array([-(-b * n_steps // n_blocks) for b in range(n_blocks + 1)], dtype=np.int64)


#: The three time blocks of the held-out flows: (block, other block) -> the parts of the
#: other block used (0 head, 1 body, 2 tail): the part next to the step's block is left out
_PARTS = {(b, o): tuple(p for p in range(3)
                        if not ((o == b + 1 and p == 0) or (o == b - 1 and p == 2)))
          for b in range(3) for o in range(3) if o != b}
#: The other block of flow 1 (the lower) and of flow 2 (the higher), for each block
_OTHERS = {0: (1, 2), 1: (0, 2), 2: (0, 1)}


@dataclass
class BlockField:
    """The tracks' own mean flow and its held-out versions (from :func:`block_field`).

    Sums are pooled over runs (all steps of a cell weigh the same) and taken
    about the reference velocity ``(uref, vref)``; cells are flattened
    ``j * nx + i``. ``count``, ``sum_u``, ``sum_v`` have one row per part of
    a time block (``3 b + p``: head, body, tail; ``edges`` the first step of
    each part, and the end); the head and the tail are ``gap`` steps long.
    """

    xc: np.ndarray
    zc: np.ndarray
    x0: float
    z0: float
    cell: float
    uref: float
    vref: float
    count: np.ndarray
    sum_u: np.ndarray
    sum_v: np.ndarray
    edges: np.ndarray
    gap: int
    #: steps looked up by :meth:`held_out`, and of them those that fell back to the pooled field
    lookups: int = 0
    fallbacks: int = 0

    def __post_init__(self) -> None:
        n = self.count.sum(0).astype(float)
        shape = (self.zc.size, self.xc.size)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.u = (np.where(n > 0, self.sum_u.sum(0) / n, np.nan) + self.uref).reshape(shape)
            self.v = (np.where(n > 0, self.sum_v.sum(0) / n, np.nan) + self.vref).reshape(shape)
        # the sums each (block, other block) pair uses, row 3 b + o
        self.pair = [np.zeros((9, n.size)) for _ in range(3)]
        for (b, o), parts in _PARTS.items():
            for arr, tot in zip(self.pair, (self.count, self.sum_u, self.sum_v)):
                arr[3 * b + o] = tot[[3 * o + p for p in parts]].sum(0)

    def pooled(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pooled mean ``(u, v)`` (m s-1) at ``(x, z)`` (m), bilinear between centres."""
        u, v = interpolate(self.xc, self.zc, [self.u, self.v], x, z)
        return u, v

    def held_out(self, x: np.ndarray, z: np.ndarray, step: np.ndarray, row: np.ndarray,
                 u: np.ndarray, v: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """Two held-out mean flows ``((u1, v1), (u2, v2))`` (m s-1) at each step.

        For a step (midpoint ``(x, z)``, index ``step`` = frame ``k`` to
        ``k + 1``, of track ``row`` with velocity ``(u, v)``) in time block
        ``b`` of three, flow 1 is the mean of the lower of the other two
        blocks alone, flow 2 of the higher, leaving out the ``gap`` steps of
        a neighbouring block next to ``b`` and every step of the step's own
        track, bilinear between cell centres (cells left empty are skipped);
        the given steps must be *all* the steps of the tracks in ``row``.
        Where no neighbouring cell has data, the pooled field (counted in
        :attr:`fallbacks`).
        """
        n_cells = self.count.shape[1]
        x = np.asarray(x, dtype=float)
        z = np.asarray(z, dtype=float)
        part = np.clip(np.searchsorted(self.edges, np.asarray(step), side="right") - 1, 0, 8)
        b = (part // 3).astype(np.int64)
        _, track = np.unique(np.asarray(row), return_inverse=True)
        track = track.astype(np.int64)
        # the tracks' own sums per (track, block pair, cell) for the binning cell of each step:
        # a step of block o, part p counts for the pairs (b, o) that use part p of o
        nx, nz = self.xc.size, self.zc.size
        i = np.floor((x - self.x0) / self.cell)
        j = np.floor((z - self.z0) / self.cell)
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < nz)
        cell = (j * nx + i).astype(np.int64)
        keys_l, w_l = [], []
        du = np.asarray(u, dtype=float) - self.uref
        dv = np.asarray(v, dtype=float) - self.vref
        for (bb, o), parts in _PARTS.items():
            sel = inside & (b == o) & np.isin(part % 3, parts)
            keys_l.append((track[sel] * 9 + 3 * bb + o) * n_cells + cell[sel])
            w_l.append(np.stack([np.ones(int(sel.sum())), du[sel], dv[sel]]))
        keys, inv = np.unique(np.concatenate(keys_l), return_inverse=True)
        wts = np.concatenate(w_l, axis=1)
        own = [np.bincount(inv, weights=wts[q], minlength=keys.size) for q in range(3)]
        idx, w = corners(self.xc, self.zc, x, z)
        out = []
        for flow in range(2):
            other = np.where(b == 0, _OTHERS[0][flow], np.where(b == 1, _OTHERS[1][flow],
                                                                _OTHERS[2][flow]))
            pair = (3 * b + other)[None, :]
            key = (track[None, :] * 9 + pair) * n_cells + idx
            pos = np.minimum(np.searchsorted(keys, key), max(keys.size - 1, 0))
            found = (keys[pos] == key) if keys.size else np.zeros(key.shape, dtype=bool)
            n = self.pair[0][pair, idx] - np.where(found, own[0][pos], 0.0)
            has = n > 0.5
            with np.errstate(invalid="ignore", divide="ignore"):
                mu = (self.pair[1][pair, idx] - np.where(found, own[1][pos], 0.0)) / n
                mv = (self.pair[2][pair, idx] - np.where(found, own[2][pos], 0.0)) / n
            hu = combine(mu, has, w, math.nan) + self.uref
            hv = combine(mv, has, w, math.nan) + self.vref
            miss = ~np.isfinite(hu)
            self.lookups += int(miss.size)
            if miss.any():
                self.fallbacks += int(miss.sum())
                hu[miss], hv[miss] = self.pooled(x[miss], z[miss])
            out.append((hu, hv))
        return tuple(out)


def block_field(tracks: xr.Dataset, cell: float, time: np.ndarray, chunk_elements: int,
                gap_cells: float = 3.0) -> BlockField:
    """Bin ``tracks`` on cells of size ``cell`` (m) in three time blocks; see :class:`BlockField`.

    Steps ``k -> k + 1`` are split into three contiguous blocks of the
    record (:func:`block_edges`), each into a head, a body and a tail; the
    head and tail last the time to fall ``gap_cells`` cells at the mean
    downward speed of the first steps, at most a third of a block. Runs are
    pooled. ``time`` holds the frame times (s); memory is bounded by
    ``chunk_elements`` positions per chunk.
    """
    scene = Scene.from_attrs(tracks.attrs)
    xc, zc, x0, z0 = grid(scene, cell)
    nx, nz = xc.size, zc.size
    n_steps = max(time.size - 1, 1)
    edges3 = block_edges(n_steps, 3)
    has_run = "run" in tracks.dims
    n_runs = tracks.sizes["run"] if has_run else 1
    n_p = tracks.sizes["particle"]
    first = tracks.isel(run=0) if has_run else tracks
    m = min(time.size, 65)
    uref, vref = reference_velocity(
        np.asarray(first["x"].transpose("particle", "time")[:, :m].values, dtype=float),
        np.asarray(first["z"].transpose("particle", "time")[:, :m].values, dtype=float),
        time[:m])
    dt = float(time[1] - time[0]) if time.size > 1 else 1.0
    shortest = int(np.min(np.diff(edges3)))
    fall = gap_cells * cell / max(abs(vref) * dt, 1e-300)
    gap = int(min(math.ceil(fall), shortest // 3))
    edges = np.array([e for b in range(3) for e in (edges3[b], edges3[b] + gap,
                                                     edges3[b + 1] - gap)] + [edges3[3]],
                     dtype=np.int64)
    cnt = np.zeros((9, nz * nx), dtype=np.int64)
    su = np.zeros((9, nz * nx))
    sv = np.zeros((9, nz * nx))
    scratch = [np.zeros(nz * nx), np.zeros(nz * nx)]
    kernel = bin_kernel()
    step = max(2, chunk_elements // max(n_p, 1))
    for r in range(n_runs):
        sel = tracks.isel(run=r) if has_run else tracks
        xs_all = sel["x"].transpose("particle", "time")
        zs_all = sel["z"].transpose("particle", "time")
        for q in range(9):
            for a in range(int(edges[q]), int(edges[q + 1]), step - 1):
                e = min(a + step, int(edges[q + 1]) + 1)
                xs = np.asarray(xs_all[:, a:e].values, dtype=float)
                zs = np.asarray(zs_all[:, a:e].values, dtype=float)
                kernel(xs, zs, time[a:e], x0, z0, cell, nx, nz, uref, vref, cnt[q], su[q], sv[q],
                       *scratch)
    return BlockField(xc, zc, x0, z0, cell, float(np.nan_to_num(uref)),
                      float(np.nan_to_num(vref)), cnt, su, sv, edges, gap)


def ensemble_mean(field: xr.Dataset) -> xr.Dataset:
    """Average a per-run field over its ``run`` dimension.

    Returns
    -------
    xarray.Dataset
        A field without ``run``: ``v``, ``u`` the mean of the run values
        (runs with no samples in a cell are skipped), ``v_sem``, ``u_sem``
        their standard error ``std(ddof=1) / sqrt(n_runs)`` (NaN with one
        run), ``count`` the total samples, ``v_std``, ``u_std`` the pooled
        per-sample spread (when the runs have ``v_std`` and ``count``) and
        ``n_runs`` the runs with data.
        A field without ``run`` is returned unchanged.
    """
    require_kind(field, "field", "ensemble_mean()")
    if "run" not in field.dims:
        return field
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        n_runs = field["v"].notnull().sum("run")
        out: dict[str, Any] = {}
        for name in ("v", "u"):
            if name not in field:
                continue
            da = field[name]
            out[name] = da.mean("run", skipna=True)
            sem = da.std("run", ddof=1, skipna=True) / np.sqrt(n_runs.where(n_runs > 0))
            out[f"{name}_sem"] = sem.assign_attrs(
                units="m s-1", long_name=f"standard error over runs of {name}")
        if "count" in field:
            # pooled per-sample spread (weights: each run's degrees of freedom),
            # so that v_std / sqrt(count) is the standard error of the pooled
            # mean, as for a single run's field
            dof = (field["count"] - 1).clip(min=0)
            for name in ("v_std", "u_std"):
                if name in field:
                    var = (field[name] ** 2 * dof).sum("run", skipna=True) / dof.sum("run")
                    out[name] = np.sqrt(var).assign_attrs(field[name].attrs)
    extra = {k: out[k] for k in ("v_sem", "u_sem", "v_std", "u_std") if k in out}
    if "count" in field:
        extra["count"] = field["count"].sum("run").values
    extra["n_runs"] = n_runs.astype(np.int64).assign_attrs(units="1", long_name="runs with data")
    dims = [d for d in field["v"].dims if d != "run"]
    ens = field_dataset(
        field["x"].values, field["z"].values, out["v"].transpose(*dims).values,
        out["u"].transpose(*dims).values if "u" in out else None,
        time=field["time"].values if "time" in field.dims else None,
        scene=field.attrs, **extra,
    )
    for k, val in field.attrs.items():
        ens.attrs.setdefault(k, val)
    return ens
