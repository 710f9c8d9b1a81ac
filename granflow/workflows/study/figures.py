"""The study's figures (PNG, headless: matplotlib's ``Figure`` without pyplot).

* ``figures/profiles_<geometry>.png`` -- the counterparts of the paper's
  figures 2-5: the run-averaged ``v`` field and ``v(x)`` at ``z1``, ``z2``
  with the Kinematic Model fitted at each height and the ``z2`` curve
  predicted from the ``z1`` fit;
* ``figures/flow_rate.png`` -- figure 6: flow rate against ``W/d - 1`` with
  the Beverloo fit, and against the hopper angle;
* ``figures/local_b.png`` -- figure 8: local ``b`` against ``v/v*``;
* ``figures/variance.png`` -- figure 9: ``<x^2>_v(z)`` with the
  near-orifice slope;
* ``figures/msd.png`` -- figure 7: mean squared random displacement
  against distance fallen, spots beside voids.

(The DEM section's figure, ``figures/dem_claims.png``, is drawn with its text by
:mod:`granflow.workflows.study.dem_report`.)

Lengths are in grain diameters ``d`` in every plot.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from granflow.workflows.study.config import StudyResult

__all__: list[str] = []

_LABELS = {"silo_W16": "silo, W = 16 mm", "hopper30": "hopper 30 deg, W = 18 mm",
           "hopper45": "hopper 45 deg, W = 18 mm", "hopper60": "hopper 60 deg, W = 18 mm",
           "void_silo_W16": "void model, silo W = 16 mm"}


def _figure(width: float, height: float, ncols: int = 1) -> tuple[Any, Any]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    axes = fig.subplots(1, ncols)
    return fig, axes


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _fig_profiles(res: StudyResult, key: str, path: Path) -> Path:
    from matplotlib.figure import Figure

    from granflow.viz import fields as plots

    g = res.geometries[key]
    fig = Figure(figsize=(12.5, 5.2), layout="constrained")
    a, b = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.25]})
    d = float(g["ens"].attrs["scene_grain_diameter"])
    # the bottom 60 d on an equal aspect (67 d wide): the colour scale runs from 0 to
    # the fastest cell drawn
    plots.plot_field(g["ens"], ax=a, z_max=60.0 * d)
    for z in g["profiles"]["z"].values:
        a.axhline(z / d, color="0.6", ls=":", lw=1)
    a.set_title(f"v, {_LABELS.get(key, key)} (run mean)")
    plots.plot_profiles(g["profiles"], fit=g["fit"], predict=True, ax=b)
    b.set_title("v(x) at z1, z2: data, kinematic fits, z2 predicted from z1")
    return _save(fig, path)


def _fig_flow(res: StudyResult, path: Path) -> Path:
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    W = res.results["flow_rate_vs_width"]
    A = res.results["flow_rate_vs_angle"]
    fig, (a, b) = _figure(11.0, 4.5, 2)
    w = W["W"].values / d
    a.loglog(w - 1.0, W["Q"].values, "o", label="measured (v* L)")
    a.loglog(w - 1.0, W["Q_input"].values, "x", color="0.4", label="imposed (input)")
    ww = np.linspace(w.min() * 0.95, w.max() * 1.05, 50)
    for name, style in (("beverloo_fit_k_free", "-"), ("beverloo_fit_k1", "--")):
        if name not in res.results:
            continue
        f = res.results[name]
        C, k, n = (float(f[v]) for v in ("C", "k", "n"))
        a.loglog(ww - 1.0, C * np.clip(ww - k, 1e-9, None) ** n, style,
                 label=f"fit k = {k:.2f}, n = {n:.2f}")
    a.set_xlabel("W/d - 1")
    a.set_ylabel("Q [m$^2$ s$^{-1}$]")
    a.legend(fontsize="small")
    q0 = float(A["Q"].values[0])
    b.plot(A["angle"].values, A["Q"].values / q0, "o-", label="measured / silo (Beverloo fit)")
    b.plot(A["angle"].values, A["Q_input"].values / float(A["Q_input"].values[0]), "x--",
           color="0.4", label="imposed (input)")
    b.set_xlabel("hopper angle [deg]")
    b.set_ylabel("Q / Q(flat silo, W = 18 mm)")
    b.legend(fontsize="small")
    return _save(fig, path)


def _fig_local_b(res: StudyResult, path: Path) -> Path:
    from granflow.analysis import metrics

    fig, ax = _figure(7.0, 4.5)
    for i, (key, g) in enumerate(res.geometries.items()):
        if key.startswith("void"):
            continue
        ens = g["ens"]
        d = float(ens.attrs["scene_grain_diameter"])
        vstar = float(ens.attrs["scene_flow_rate"]) / float(ens.attrs["scene_width"])
        b = metrics.local_b(ens).values.ravel()
        s = (ens["v"] / vstar).values.ravel()
        ok = np.isfinite(b) & np.isfinite(s)
        ax.plot(s[ok], b[ok] / d, ".", ms=2, alpha=0.3, color=f"C{i}")
        tab = g["local_b"]
        if tab is not None:
            ax.errorbar(tab["s"].values, tab["b_local"].values / d,
                        yerr=tab["phi_stderr"].values * tab.attrs["b_star"] / d,
                        fmt="s-", ms=4, color=f"C{i}", label=_LABELS.get(key, key))
    ax.axhline(1.3, color="k", ls=":", lw=1, label="spot b = 1.3d (input)")
    ax.set_ylim(-2, 8)
    ax.set_xlabel("v / v*")
    ax.set_ylabel("local b = u / (dv/dx) [d]")
    ax.legend(fontsize="small")
    return _save(fig, path)


def _fig_variance(res: StudyResult, path: Path) -> Path:
    from granflow.analysis import metrics

    fig, ax = _figure(7.0, 4.5)
    for i, (key, g) in enumerate(res.geometries.items()):
        if key.startswith("void"):
            continue
        ens = g["ens"]
        d = float(ens.attrs["scene_grain_diameter"])
        x2 = metrics.variance(ens)
        ax.plot(ens["z"].values / d, x2.values / d**2, "o", ms=2, color=f"C{i}",
                label=f"{_LABELS.get(key, key)}: b = {g['b_var'] / d:.2f}d")
        fitres = res.results[f"{key}_b_from_variance"]
        zz = np.linspace(0.0, float(fitres.attrs["z_max"]), 20)
        ax.plot(zz / d, (float(fitres["intercept"]) + 2 * float(fitres["b"]) * zz) / d**2,
                "-", color=f"C{i}", lw=1)
    ax.set_xlim(0, 80)
    ax.set_xlabel("z [d]")
    ax.set_ylabel("<x$^2$>$_v$ [d$^2$]")
    ax.legend(fontsize="small", title="slope 2b for z <= 30d")
    return _save(fig, path)


def _fig_msd(res: StudyResult, path: Path) -> Path:
    from granflow.viz import tracks as plots_tracks

    keys = [k for k in ("silo_W16", "void_silo_W16") if "diffusion" in res.geometries.get(k, {})]
    fig, axes = _figure(11.0, 4.5, 2)
    for ax, key in zip(np.atleast_1d(axes), ("silo_W16", "void_silo_W16"), strict=True):
        if key in keys:
            plots_tracks.plot_msd(res.geometries[key]["diffusion"], ax=ax)
            ax.set_title(f"{'spot' if key == 'silo_W16' else 'void'} model, plug region")
        else:
            ax.text(0.5, 0.5, "not measured", ha="center", transform=ax.transAxes)
    return _save(fig, path)


def _jobs(res: StudyResult) -> list[tuple[str, Any, tuple[Any, ...]]]:
    """The figures to draw: ``(name, function, arguments after res)``, costliest first."""
    figdir = res.outdir / "figures"
    jobs: list[tuple[str, Any, tuple[Any, ...]]] = [
        (f"profiles_{key}", _fig_profiles, (key, figdir / f"profiles_{key}.png"))
        for key in res.geometries if not key.startswith("void")]
    jobs += [("msd", _fig_msd, (figdir / "msd.png",)),
             ("flow_rate", _fig_flow, (figdir / "flow_rate.png",)),
             ("local_b", _fig_local_b, (figdir / "local_b.png",)),
             ("variance", _fig_variance, (figdir / "variance.png",))]
    return jobs


#: The result the forked figure processes draw from (set just before they fork).
_FORKED: StudyResult | None = None


def _draw(job: tuple[str, Any, tuple[Any, ...]]) -> tuple[str, Path]:
    """One figure from :data:`_FORKED` (a figure process's call)."""
    name, fn, args = job
    return name, fn(_FORKED, *args)


class _Pending:
    """Figures being drawn: :meth:`result` waits for them and returns their paths."""

    def __init__(self, res: StudyResult, workers: int) -> None:
        global _FORKED
        import multiprocessing as mp

        self._res = res
        self._jobs = _jobs(res)
        self._pool: Any = None
        self._async: Any = None
        n = min(int(workers), len(self._jobs))
        if n > 1 and "fork" in mp.get_all_start_methods():
            _FORKED = res  # inherited by the forked processes: nothing is pickled
            try:
                self._pool = mp.get_context("fork").Pool(n)
                self._async = self._pool.map_async(_draw, self._jobs, chunksize=1)
            finally:
                _FORKED = None

    def cancel(self) -> None:
        """Stop the figure processes (on an error or Ctrl-C elsewhere)."""
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()

    def result(self) -> dict[str, Path]:
        """The figures' paths by name, in the order of :func:`_jobs` (drawn here if not yet)."""
        if self._pool is None:
            return {name: fn(self._res, *args) for name, fn, args in self._jobs}
        try:
            out = dict(self._async.get())
            self._pool.close()
        finally:
            self._pool.terminate()
            self._pool.join()
        return {name: out[name] for name, _, _ in self._jobs}


def _start_figures(res: StudyResult, workers: int = 1) -> _Pending:
    """Start drawing the study's figures on ``workers`` forked processes (1: later, here).

    The figures are independent, so while they are drawn the caller can write
    the archives; :meth:`_Pending.result` returns their paths.
    """
    return _Pending(res, workers)


def _figures(res: StudyResult) -> dict[str, Path]:
    """Draw every figure of the study here (in this process) and return their paths."""
    return _start_figures(res, 1).result()
