"""Benchmark: linking, tracks-to-field binning and diffusion at the paper's scale.

Run ``python benchmarks/tracks.py`` (add ``--quick`` for a smaller case).
Synthetic data: 5,000 disks of d = 3 mm at packing density (jittered
triangular lattice, area fraction 0.82) in the paper's silo, moving down at
the plug speed 2 cm/s (0.16 mm per frame at 125 frames/s) and up to 6 times
faster in a central channel (divergence-free), plus a jitter about the lattice sites of
0.02 d per frame; 2,048 frames; a grain leaving the bottom of the block
re-enters at the top. Reports the wall time of :func:`granflow.linking.link`
(target: under 30 s), its link accuracy, the binning throughput of
:func:`granflow.tracks.to_field` (target: at least 5e7 positions per second)
and the time of :func:`granflow.tracks.diffusion`.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

import granflow  # noqa: E402
from granflow import linking, tracks  # noqa: E402


def packing(n: int, d: float, width: float, z0: float,
            rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """About ``n`` lattice sites at area fraction 0.82 (m), and the block height.

    A triangular lattice with vertical columns (column spacing ``a sqrt(3)/2``,
    neighbouring columns offset by ``a/2``), so columns sheared past each
    other never come closer than about ``0.9 d``; periodic in z.
    """
    a = d * np.sqrt((np.pi / (2 * np.sqrt(3))) / 0.82)  # lattice spacing for phi = 0.82
    h = a * np.sqrt(3) / 2
    ncol = int(width / h)
    nrow = int(np.ceil(n / ncol))
    i, j = np.divmod(np.arange(nrow * ncol), nrow)
    x = -0.5 * width + (i + 0.5) * h
    z = z0 + (j + 0.25 + 0.5 * (i % 2)) * a
    return np.column_stack([x, z]), nrow * a


def synthetic(
    n: int, n_frames: int, seed: int = 1, *, fast: float = 5.0, jitter: float = 0.02,
) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    """Per-frame shuffled positions, the true identity of each detection, the frame rate.

    Lattice sites fall with the divergence-free flow
    ``v(x) = v_plug (1 + fast exp(-(x / 2 cm)^2))`` (a central channel up to
    ``1 + fast`` times the plug speed of 2 cm/s); each grain moves about its
    site with an AR(1) jitter of ``jitter * d`` per frame (stationary spread
    ``4 jitter d``), so grains do not overlap. The block is periodic in z: a
    grain leaving the bottom re-enters at the top as a new grain.
    """
    scene = granflow.scenes.choi2005()
    d, fps, v_plug = scene.grain_diameter, 125.0, 0.02
    rng = np.random.default_rng(seed)
    z0 = 0.05
    site, span = packing(n, d, 0.18, z0, rng)
    m = site.shape[0]
    spread = 4.0 * jitter * d
    phi = np.sqrt(1.0 - 1.0 / 16.0)
    xi = rng.normal(0.0, spread, site.shape)
    true_id = np.arange(m)
    next_id = m
    frames, truth = [], []
    speed = v_plug * (1.0 + fast * np.exp(-((site[:, 0] / 0.02) ** 2)))
    for _ in range(n_frames):
        perm = rng.permutation(m)
        frames.append((site + xi)[perm])
        truth.append(true_id[perm].copy())
        xi = phi * xi + rng.normal(0.0, jitter * d, site.shape)
        site[:, 1] -= speed / fps
        out = site[:, 1] < z0
        site[out, 1] += span
        true_id[out] = np.arange(next_id, next_id + int(out.sum()))
        next_id += int(out.sum())
    return frames, truth, fps


def link_accuracy(ids: list[np.ndarray], truth: list[np.ndarray]) -> float:
    """Fraction of true frame-to-frame links (same grain in both frames) recovered."""
    good = total = 0
    for k in range(len(ids) - 1):
        a = dict(zip(truth[k].tolist(), ids[k].tolist(), strict=True))
        b = dict(zip(truth[k + 1].tolist(), ids[k + 1].tolist(), strict=True))
        common = a.keys() & b.keys()
        good += sum(a[g] == b[g] for g in common)
        total += len(common)
    return good / total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1,000 particles, 256 frames")
    args = parser.parse_args()
    n, n_frames = (1000, 256) if args.quick else (5000, 2048)
    scene = granflow.scenes.choi2005()
    d = scene.grain_diameter
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {sys.version.split()[0]}, numpy {np.__version__}")
    t0 = time.perf_counter()
    frames, truth, fps = synthetic(n, n_frames)
    print(f"synthetic data: {n} particles x {n_frames} frames in {time.perf_counter() - t0:.1f} s")
    linking.link(frames[:3], search_radius=0.66 * d)  # compile the matching kernel
    t0 = time.perf_counter()
    ids = linking.link(frames, search_radius=0.66 * d)
    t_link = time.perf_counter() - t0
    acc = link_accuracy(ids, truth)
    n_tracks = int(max(i.max() for i in ids)) + 1
    print(f"link: {t_link:.2f} s ({'OK' if t_link < 30 else 'SLOW'}: target < 30 s), "
          f"accuracy {acc:.5f}, {n_tracks} tracks for {n} particles")
    tr = linking.link_ids_to_tracks(frames, ids, frame_rate=fps, scene=scene)
    tracks.to_field(tr)  # compile the binning kernel
    t0 = time.perf_counter()
    field = tracks.to_field(tr)
    t_bin = time.perf_counter() - t0
    n_pos = tr.sizes["particle"] * tr.sizes["time"]
    rate = n_pos / t_bin
    print(f"to_field: {n_pos:.3g} positions in {t_bin:.3f} s = {rate:.3g} positions/s "
          f"({'OK' if rate >= 5e7 else 'SLOW'}: target >= 5e7); "
          f"{int(field['count'].sum())} steps binned")
    t0 = time.perf_counter()
    diff = tracks.diffusion(tr, field=field, max_lag=min(256, n_frames // 2))
    t_diff = time.perf_counter() - t0
    print(f"diffusion: {t_diff:.2f} s for {diff.sizes['lag']} lags "
          f"up to {int(diff.lag_frames[-1])} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
