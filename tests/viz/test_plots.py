"""Plots run headless, return a Figure, and draw what they claim (artists checked)."""

from __future__ import annotations

import io
import math

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.figure import Figure

import granflow
from granflow import metrics, plots

D = 3.0e-3
B = 1.3 * D


def silo_field(z_d=(2.0, 4.0, 6.0, 9.1, 29.1), nx=269, b=B, noise=None, rng=None):
    scene = granflow.scenes.choi2005()
    g = scene.geometry
    L, W, Q = g.width, g.orifice, scene.flow_rate
    x = np.linspace(-L / 2, L / 2, nx)
    z = np.asarray(z_d) * D
    m = np.arange(1, 401)
    k = 2.0 * math.pi * m / L
    E = np.exp(-b * np.outer(z, k**2)) * (2.0 * Q / L) * np.sinc(m * W / L)
    v = Q / L + E @ np.cos(np.outer(k, x))
    u = -b * (E * k) @ np.sin(np.outer(k, x))
    extra = {}
    if noise is not None:
        sig = noise * scene.plug_speed
        v = v + sig * np.clip(rng.standard_normal(v.shape), -2.9, 2.9)
        extra = {"v_std": np.full(v.shape, 3 * sig), "count": np.full(v.shape, 9)}
    return granflow.field_dataset(x, z, v, u, scene=scene, **extra)


def labels(ax):
    return [line.get_label() for line in ax.get_lines()]


def draws(fig):
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.tell() > 1000


def test_plot_field_draws_contours_and_walls():
    fig = plots.plot_field(silo_field())
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert len(fig.axes) == 2  # the plot and its colorbar
    assert ax.collections, "no contour set"
    walls = [line for line in ax.get_lines() if line.get_label() == "wall"]
    assert len(walls) == 4  # two side walls, the bottom plate either side of the orifice
    assert np.allclose(walls[0].get_xdata(), -100 / 3)  # lengths in d: L/2 = 33.3 d
    assert "[d]" in ax.get_xlabel() and "[d]" in ax.get_ylabel()
    assert draws(fig)


def test_plot_field_v_is_on_a_sequential_scale_from_zero():
    ds = silo_field()
    ds["v"] = ds["v"].clip(min=0.0)  # the truncated series rings slightly below 0
    cs = plots.plot_field(ds).axes[0].collections[0]
    assert cs.levels[0] == 0.0
    assert cs.levels[-1] == pytest.approx(float(ds["v"].max()))
    assert cs.cmap.name == "viridis" and cs.extend == "neither"
    # a few slightly negative (noisy) cells stay below the scale, which still starts at 0
    noisy = ds.copy()
    noisy["v"] = ds["v"].where(ds["v"] > 0.02 * float(ds["v"].max()), -1e-4)
    cs = plots.plot_field(noisy).axes[0].collections[0]
    assert cs.levels[0] == 0.0 and cs.extend == "min" and cs.cmap.name == "viridis"


def test_plot_field_u_is_on_a_diverging_scale_about_zero():
    cs = plots.plot_field(silo_field(), "u").axes[0].collections[0]
    assert cs.levels[0] == pytest.approx(-cs.levels[-1])
    assert cs.cmap.name == "RdBu_r"


def test_plot_field_z_max_draws_the_bottom_rows_only():
    ds = silo_field(z_d=np.arange(0.8, 170.0, 1.6))
    fig = plots.plot_field(ds, z_max=60 * D)
    ax = fig.axes[0]
    top = ds["z"].values[ds["z"].values <= 60 * D].max() / D
    assert ax.get_ylim() == pytest.approx((0.0, top))
    cs = ax.collections[0]
    bottom = ds.sel(z=slice(None, 60 * D))
    assert cs.levels[-1] == pytest.approx(float(bottom["v"].max()))  # scale of the rows drawn
    assert fig.axes[1].get_ylabel() == "v [m s-1]"  # the colour bar
    assert draws(fig)
    with pytest.raises(granflow.SchemaError, match="z_max"):
        plots.plot_field(ds, z_max=-1.0)
    with pytest.raises(granflow.SchemaError, match="z_max"):
        plots.plot_field(ds, z_max=0.1 * D)  # no two rows below it


def test_plot_field_hopper_walls_follow_the_funnel():
    scene = granflow.scenes.choi2005("hopper", angle=45, heights=None)
    ds = granflow.solve(scene.replace(window=(-0.1, 0.1, 0.0, 0.06)), model="kinematic")
    fig = plots.plot_field(ds)
    walls = [line for line in fig.axes[0].get_lines() if line.get_label() == "wall"]
    assert len(walls) == 2
    right = walls[1]
    assert right.get_xdata()[0] == pytest.approx(3.0)  # W/2 = 3 d at the orifice
    assert right.get_xdata()[-1] > right.get_xdata()[0]
    assert draws(fig)


def test_plot_profiles_draws_data_fit_and_prediction(rng):
    ds = silo_field(z_d=(9.1, 29.1), noise=0.02, rng=rng)
    fig = plots.plot_profiles(ds)
    ax = fig.axes[0]
    names = labels(ax)
    assert sum(n.startswith("fit z = ") for n in names) == 2
    assert sum(n.startswith("prediction z = 29.1d from z = 9.1d") for n in names) == 1
    assert any("b = 1.3" in n for n in names if n.startswith("fit z = 9.1d"))
    assert len(ax.containers) == 2  # error bars on the two data rows
    assert {c.get_label() for c in ax.containers} == {"data z = 9.1d", "data z = 29.1d"}
    fit_line = next(line for line in ax.get_lines() if line.get_label().startswith("fit z = 9.1d"))
    assert fit_line.get_xdata().min() == pytest.approx(-100 / 3)
    assert draws(fig)


def test_plot_profiles_without_model():
    fig = plots.plot_profiles(silo_field(), z=[9.1 * D], fit=False)
    assert labels(fig.axes[0]) == ["data z = 9.1d"]


def test_plot_variance_with_the_linear_regime():
    ds = silo_field()
    fig = plots.plot_variance(ds, z_max=6.5 * D)
    ax = fig.axes[0]
    data = next(line for line in ax.get_lines() if line.get_label() == "<x^2>_v")
    assert np.allclose(data.get_ydata(), metrics.variance(ds).values / D**2)
    assert np.allclose(data.get_xdata(), ds["z"].values / D)
    slope = next(line for line in ax.get_lines() if line.get_label().startswith("slope 2b"))
    assert "b = 1.30d" in slope.get_label()
    assert draws(fig)


def test_plot_local_b_points_and_bins():
    ds = silo_field()
    fig = plots.plot_local_b(ds, bins=5)
    ax = fig.axes[0]
    cells = next(line for line in ax.get_lines() if line.get_label() == "cells")
    assert cells.get_xdata().size == int(metrics.local_b(ds).notnull().sum())
    # local b in d (2nd-order error at z = 2 d)
    assert np.allclose(cells.get_ydata(), 1.3, rtol=2e-2)
    assert [c.get_label() for c in ax.containers] == ["bin mean"]
    assert ax.get_ylabel() == "local b [d]"
    assert draws(fig)


def test_plots_use_a_given_axes_and_no_pyplot_state():
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    fig = Figure()
    ax = fig.add_subplot()
    assert plots.plot_variance(silo_field(), ax=ax) is fig
    assert plt.get_fignums() == before


@pytest.mark.parametrize("func", [plots.plot_field, plots.plot_profiles, plots.plot_variance,
                                  plots.plot_local_b])
def test_plots_reject_tracks(func):
    tracks = granflow.tracks_dataset(np.zeros((2, 3)), np.zeros((2, 3)), np.arange(3.0),
                                     scene=granflow.scenes.choi2005())
    with pytest.raises(granflow.SchemaError, match="needs a granflow field dataset"):
        func(tracks)
