"""Track plots: the artists they draw (granflow.plots_tracks)."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

import granflow
from granflow import plots_tracks, tracks
from granflow.analysis.ingest import tracks_from_arrays

FPS = 125.0


@pytest.fixture
def walk(silo_scene):
    rng = np.random.default_rng(5)
    n, frames = 60, 40
    x = rng.uniform(-0.08, 0.08, (n, 1)) + np.cumsum(rng.normal(0, 5e-5, (n, frames)), axis=1)
    z = rng.uniform(0.2, 0.4, (n, 1)) - 0.02 * np.arange(frames) / FPS
    return tracks_from_arrays(x, z, np.arange(frames) / FPS, scene=silo_scene)


def test_msd_plot(walk):
    diff = tracks.diffusion(walk, max_lag=15)
    fig = plots_tracks.plot_msd(diff)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    labels = [line.get_label() for line in ax.get_lines()]
    assert {"slope 1", "slope 1.5"} <= set(labels)
    assert any("delta x" in lab for lab in labels) and any("delta z" in lab for lab in labels)
    assert "distance fallen" in ax.get_xlabel()
    guide = next(line for line in ax.get_lines() if line.get_label() == "slope 1.5")
    gx, gy = guide.get_data()
    slope = np.log(gy[-1] / gy[0]) / np.log(gx[-1] / gx[0])
    assert slope == pytest.approx(1.5)
    fig.savefig(__import__("io").BytesIO(), format="png")  # renders headless


def test_trajectories_plot(walk, silo_scene):
    fig = plots_tracks.plot_trajectories(walk, max_particles=25)
    ax = fig.axes[0]
    lines = ax.get_lines()
    walls = [line for line in lines if line.get_label() == "walls"]
    assert len(walls) == 1
    d = silo_scene.grain_diameter
    np.testing.assert_allclose(walls[0].get_xdata(), -0.1 / d)
    assert len(lines) == 4 + 25  # two walls, two bottom pieces, trajectories
    assert ax.get_xlabel() == "$x / d$" and ax.get_ylabel() == "$z / d$"


def test_trajectories_over_a_hopper(hopper_scene):
    t = np.arange(3) / FPS
    tr = tracks_from_arrays(np.zeros((1, 3)), np.array([[0.2, 0.199, 0.198]]), t,
                            scene=hopper_scene)
    ax = plots_tracks.plot_trajectories(tr).axes[0]
    wall = next(line for line in ax.get_lines() if line.get_label() == "walls")
    x = np.asarray(wall.get_xdata())
    d = hopper_scene.grain_diameter
    assert x[0] == pytest.approx(-hopper_scene.geometry.orifice / 2 / d)  # funnel at z = 0
    assert x[-1] == pytest.approx(-0.1 / d)


def test_wrong_inputs(walk, silo_scene):
    with pytest.raises(granflow.SchemaError, match="needs the output of granflow.tracks.diff"):
        plots_tracks.plot_msd(walk)
    field = granflow.field_dataset([0.0], [0.1], [[1.0]], scene=silo_scene)
    with pytest.raises(granflow.SchemaError, match="needs a granflow tracks dataset"):
        plots_tracks.plot_trajectories(field)
