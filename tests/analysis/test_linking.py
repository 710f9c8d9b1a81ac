"""Frame-to-frame linking (granflow.linking.link) on synthetic packings."""

from __future__ import annotations

import numpy as np
import pytest

import granflow
from granflow.analysis.linking import link

D = 3.0e-3  # grain diameter (m)
FPS = 125.0
V_PLUG = 0.02  # m/s: 0.16 mm = 0.053 d per frame at 125 frames/s


def packing(width: float, height: float, z0: float) -> np.ndarray:
    """Lattice sites at area fraction 0.82 for disks of D (vertical columns, m)."""
    a = D * np.sqrt((np.pi / (2 * np.sqrt(3))) / 0.82)
    h = a * np.sqrt(3) / 2
    ncol, nrow = int(width / h), int(height / a)
    i, j = np.divmod(np.arange(ncol * nrow), nrow)
    return np.column_stack([-0.5 * width + (i + 0.5) * h, z0 + (j + 0.25 + 0.5 * (i % 2)) * a])


def synthetic(n_frames: int, speed, *, jitter: float = 0.02, seed: int = 3):
    """Shuffled detections per frame and their true ids.

    Sites fall with ``speed(x)`` (m/s, divergence-free: depends on x only);
    each grain jitters about its site with an AR(1) process of ``jitter * d``
    per frame (stationary spread ``4 jitter d``), so grains do not overlap.
    """
    rng = np.random.default_rng(seed)
    site = packing(0.06, 0.10, 0.25)
    xi = rng.normal(0.0, 4 * jitter * D, site.shape)
    phi = np.sqrt(1 - 1 / 16)
    frames, truth = [], []
    for _ in range(n_frames):
        perm = rng.permutation(site.shape[0])
        frames.append((site + xi)[perm])
        truth.append(perm)
        xi = phi * xi + rng.normal(0.0, jitter * D, site.shape)
        site[:, 1] -= speed(site[:, 0]) / FPS
    return frames, truth


def fraction_correct(ids, truth) -> float:
    good = total = 0
    for k in range(len(ids) - 1):
        a = np.empty(ids[k].size, dtype=np.int64)
        b = np.empty_like(a)
        a[truth[k]] = ids[k]
        b[truth[k + 1]] = ids[k + 1]
        good += int(np.sum(a == b))
        total += a.size
    return good / total


def channel(factor: float):
    """Plug speed far from the centre line, ``factor`` times faster on it."""
    return lambda x: V_PLUG * (1.0 + (factor - 1.0) * np.exp(-((x / 0.01) ** 2)))


@pytest.mark.parametrize("method", ["greedy", "mutual"])
def test_plug_flow_links_are_recovered(method):
    frames, truth = synthetic(30, channel(6.0))  # up to 0.32 d per frame in the channel
    assert frames[0].shape[0] > 500
    ids = link(frames, search_radius=0.66 * D, method=method)
    assert fraction_correct(ids, truth) >= 0.99


def test_fast_flow_needs_prediction():
    """At 0.6 d per frame the nearest detection is often a neighbour's: predict fixes it."""
    speed = channel(1.0)
    fast = lambda x: 11.3 * speed(x)  # noqa: E731  0.6 d per frame everywhere
    frames, truth = synthetic(12, fast)
    plain = fraction_correct(link(frames, search_radius=0.66 * D), truth)
    guided = link(frames, search_radius=0.66 * D,
                  predict=lambda x, z: (np.zeros_like(x), -fast(x) / FPS))
    assert plain < 0.9
    assert fraction_correct(guided, truth) >= 0.99


def test_predict_from_field():
    fast = lambda x: np.full_like(x, 0.6 * D * FPS)  # noqa: E731
    frames, truth = synthetic(10, fast)
    scene = granflow.scenes.choi2005()
    xs = np.linspace(-0.1, 0.1, 5)
    zs = np.linspace(0.0, 0.5, 6)
    field = granflow.field_dataset(xs, zs, np.full((6, 5), 0.6 * D * FPS),
                                   np.zeros((6, 5)), scene=scene)
    ids = link(frames, search_radius=0.66 * D, predict=field, frame_rate=FPS)
    assert fraction_correct(ids, truth) >= 0.99
    with pytest.raises(granflow.SchemaError, match="needs frame_rate"):
        link(frames, search_radius=0.66 * D, predict=field)


def test_tracks_dataset_output():
    frames, truth = synthetic(8, channel(1.0))
    scene = granflow.scenes.choi2005()
    tr = link(frames, search_radius=0.66 * D, scene=scene, frame_rate=FPS)
    assert tr.attrs["granflow_kind"] == "tracks"
    assert tr.sizes["time"] == 8
    assert tr.sizes["particle"] == frames[0].shape[0]  # no broken tracks
    np.testing.assert_allclose(tr["time"].values, np.arange(8) / FPS)
    # each track holds one grain: its positions are those of a single true id
    first = np.sort(tr["x"].isel(time=0).values)
    np.testing.assert_allclose(first, np.sort(frames[0][:, 0]))


def test_unmatched_start_new_tracks():
    frames = [np.array([[0.0, 0.1], [0.01, 0.1]]), np.array([[0.0, 0.0999], [0.05, 0.2]]),
              np.empty((0, 2)), np.array([[0.0, 0.0998]])]
    ids = link(frames, search_radius=0.66 * D)
    assert [i.tolist() for i in ids] == [[0, 1], [0, 2], [], [3]]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"search_radius": 0.0}, "search_radius must be a distance > 0"),
     ({"search_radius": 1e-3, "method": "hungarian"}, "method must be 'greedy' or 'mutual'"),
     ({"search_radius": 1e-3, "predict": 3.0}, "predict must be a field dataset")],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(granflow.SchemaError, match=match):
        link([np.zeros((1, 2)), np.zeros((1, 2))], **kwargs)


def test_bad_frames():
    with pytest.raises(granflow.SchemaError, match=r"positions_per_frame\[1\] must be an \(n, 2"):
        link([np.zeros((2, 2)), np.zeros((2, 3))], search_radius=1e-3)
    with pytest.raises(granflow.SchemaError, match=r"NaN or infinite positions at rows \[1\]"):
        link([np.zeros((2, 2)), np.array([[0, 0], [np.nan, 0]])], search_radius=1e-3)
    with pytest.raises(granflow.SchemaError, match="needs frame_rate"):
        link([np.zeros((1, 2)) + 0.1], search_radius=1e-3, scene=granflow.scenes.choi2005())
