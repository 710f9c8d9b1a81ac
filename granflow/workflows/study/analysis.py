"""The study's measurements: fitted ``b``, ``b`` from the variance, local ``b``, Q, Peclet.

Each main geometry's run-averaged field gives the profiles at ``z1`` and
``z2`` (interpolated between cell rows), the kinematic fit at each height and
the prediction of ``z2`` from ``z1``, ``b`` from the slope of ``<x^2>_v``,
the local-``b`` table and the flow rate (:func:`_analyse_geometry`). Then the
flow rate against ``W`` with the Beverloo fits and against the hopper angle
(:func:`_flow_rate_series`), and diffusion with Peclet numbers for spots and
voids (:func:`_peclet_numbers`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import xarray as xr

from granflow.core.progress import Progress
from granflow.exceptions import GranflowError, GranflowWarning
from granflow.workflows.study.config import StudyConfig, StudyResult

__all__: list[str] = []


def _rows_at(ens: xr.Dataset, heights: tuple[float, ...]) -> xr.Dataset:
    """A field with the rows ``heights`` (m), linear in ``z`` between cell rows."""
    from granflow.core.schema import field_dataset

    z = np.asarray(heights, dtype=float)
    v = ens["v"].interp(z=z).transpose("z", "x").values
    u = ens["u"].interp(z=z).transpose("z", "x").values
    out = field_dataset(ens["x"].values, z, np.where(np.isfinite(v), np.maximum(v, 0.0), np.nan),
                        u, scene=ens.attrs)
    out.attrs["granflow_rows_note"] = (
        "rows interpolated linearly in z between the two neighbouring 1.6 d cell rows "
        "of the run-averaged field (negative interpolated v clipped to 0)"
    )
    return out


def _f(ds: xr.Dataset, name: str) -> float:
    return float(np.asarray(ds[name].values).mean())


#: Rows read for the discharge Q (in d): the steady rows are found among those from
#: the funnel's top (the plate in a silo) to ``DISCHARGE_ROWS_IN_D`` above it, at least
#: up to ``DISCHARGE_TOP_IN_D`` -- inside the 20 d above the orifice whose grain flux
#: drives the spot clock. Higher, a spot column after a short warm-up is still
#: compacting and carries more than the discharge (the paper silo after 0.1 s: up to
#: 1.18 Q at 116-167 d; ``spot_steady_state``). A quick study (0.02 s + 0.05 s) read
#: 1.235 +- 0.020 Q from the rows 21.6-47.2 d of the 12 mm silo, 0.975 +- 0.035 Q
#: from those below 16 d.
DISCHARGE_ROWS_IN_D = 16.0
DISCHARGE_TOP_IN_D = 16.0


def _discharge_rows(ens: xr.Dataset, d: float) -> xr.Dataset:
    """The rows of ``ens`` from which the study reads the discharge (see above)."""
    from granflow.core.scene import Scene

    z_t = float(getattr(Scene.from_attrs(ens.attrs).geometry, "kink_height", 0.0))
    top = max(z_t + DISCHARGE_ROWS_IN_D * d, DISCHARGE_TOP_IN_D * d)
    return ens.sel(z=slice(None, top))


def _analyse_geometry(name: str, fld: xr.Dataset, d: float, z1: float,
                      z2: float) -> dict[str, Any]:
    """Fits, ``b`` from the variance, local ``b`` and Q of one geometry's field.

    Runs in the simulation's worker process (:func:`~granflow.workflows.study.running._solve_task`)
    so that the fits of one geometry overlap the simulations of the others.
    Returns the summary numbers with ``datasets`` and ``results`` (the
    archives this geometry adds to :class:`StudyResult`).
    """
    from granflow.analysis import metrics
    from granflow.analysis import tracks as gt
    from granflow.analysis.fitting import fit_b, predict

    ens = gt.ensemble_mean(fld)
    prof = _rows_at(ens, (z1, z2))  # the profiles shown and archived
    # fit_b takes heights between cell rows itself; each row's own measured flux
    # (flow_rate="rows"): the particle models' bulk flux is not exactly the
    # scene's Q (flux_ratio records by how much), and b is a property of the
    # profile's shape
    fit = fit_b(ens, [z1, z2], model="kinematic", flow_rate="rows")
    pred = predict(ens, z1, z2, fit=fit)
    var_fit = metrics.b_from_variance(ens, 30.0 * d)
    x2 = metrics.variance(ens)
    try:
        table = metrics.phi_estimate(ens, bins=10)
    except GranflowError:
        table = None
    flow = metrics.flow_rate(_discharge_rows(ens, d))
    datasets = {f"{name}_field": fld, f"{name}_profiles": prof, f"{name}_prediction": pred}
    results = {f"{name}_fit_b": fit, f"{name}_b_from_variance": var_fit.assign(x2_v=x2),
               f"{name}_flow_rate": flow}
    if table is not None:
        results[f"{name}_local_b"] = table
    b = fit["b"].values
    return {
        "ens": ens, "profiles": prof, "fit": fit, "prediction": pred,
        "b_z1": float(b[0]), "b_z2": float(b[1]),
        "b_z1_err": float(fit["b_stderr"].values[0]), "b_z2_err": float(fit["b_stderr"].values[1]),
        "b_pred_value": float(np.mean(pred.attrs["granflow_fit_value"])),
        "b_var": _f(var_fit, "b"), "b_var_err": _f(var_fit, "b_stderr"),
        "local_b": table, "Q": _f(flow, "Q"), "Q_err": _f(flow, "Q_err"),
        "v_star": _f(flow, "v_star"), "datasets": datasets, "results": results,
    }


def _analyse_flow(name: str, fld: xr.Dataset) -> dict[str, Any]:
    """The flow rate of one flow-rate scene (the only thing the study reads from it)."""
    from granflow.analysis import metrics
    from granflow.analysis import tracks as gt

    ens = gt.ensemble_mean(fld)
    flow = metrics.flow_rate(_discharge_rows(ens, float(ens.attrs["scene_grain_diameter"])))
    return {"Q": _f(flow, "Q"), "Q_err": _f(flow, "Q_err"),
            "datasets": {f"{name}_field": fld}, "results": {f"{name}_flow_rate": flow}}


def _local_b_cells(ens: xr.Dataset) -> np.ndarray:
    from granflow.analysis import metrics

    b = metrics.local_b(ens).values.ravel()
    return b[np.isfinite(b)]


def _fit_geometries(res: StudyResult, cfg: StudyConfig, done: dict[str, dict[str, Any]],
                    say: Callable[[str], None], bar: Progress | None = None) -> None:
    """Stage 2: the silo, the hoppers and the void silo, analysed in the workers, into ``res``."""
    from granflow.core.presets import CHOI2005

    d = CHOI2005["grain_diameter"]
    main_keys = ["silo_W16"] + [f"hopper{a:g}" for a in cfg.angles]
    for key in main_keys + ["void_silo_W16"]:
        kind = "silo" if key.startswith(("silo", "void")) else "hopper"
        angle = 0.0 if kind == "silo" else float(key.removeprefix("hopper"))
        info = dict(done[key]["analysis"])
        res.datasets.update(info.pop("datasets"))
        res.results.update(info.pop("results"))
        info.update({"kind": kind, "angle": angle, "model": done[key]["attrs"]["granflow_model"],
                     "W": float(done[key]["attrs"]["scene_orifice"]),
                     "Q_input": float(done[key]["attrs"]["scene_flow_rate"]),
                     "solve_attrs": done[key]["attrs"]})
        res.geometries[key] = info
        say(f"{key}: b = {info['b_z1'] / d:.2f} d at z1, {info['b_z2'] / d:.2f} d at z2; "
            f"b from <x^2>_v = {info['b_var'] / d:.2f} d")
        if bar is not None:
            bar.advance()


def _flow_rate_series(res: StudyResult, cfg: StudyConfig, done: dict[str, dict[str, Any]],
                      say: Callable[[str], None]) -> tuple[xr.Dataset | None, xr.Dataset, float]:
    """Stage 3: the flow rate against ``W`` (Beverloo fits) and against the hopper angle.

    Returns the Beverloo fit with ``k`` free (``None`` with fewer than 4
    widths), the fit with ``k = 1``, and the flat silo's flow rate at
    ``W = 18 mm`` from the fitted law.
    """
    from granflow.analysis import metrics
    from granflow.core.presets import CHOI2005, beverloo_flow_rate

    d = CHOI2005["grain_diameter"]
    widths: list[float] = []
    rates: list[float] = []
    errors: list[float] = []
    inputs: list[float] = []
    for W in cfg.flow_orifices:
        key = "silo_W16" if abs(W - CHOI2005["silo_orifice"]) < 1e-9 else f"silo_W{W * 1e3:g}"
        if key == "silo_W16":
            Q, Q_err = res.geometries[key]["Q"], res.geometries[key]["Q_err"]
        else:
            info = done[key]["analysis"]
            res.datasets.update(info["datasets"])
            res.results.update(info["results"])
            Q, Q_err = info["Q"], info["Q_err"]
        widths.append(W)
        rates.append(Q)
        errors.append(Q_err)
        inputs.append(beverloo_flow_rate(W, d))
    Wa, Qa, Qin = np.array(widths), np.array(rates), np.array(inputs)
    Qe = np.array(errors)
    err = {"Q_err": Qe} if np.all(np.isfinite(Qe) & (Qe > 0)) else {}
    bev_free = metrics.beverloo_fit(Qa, Wa, d, **err) if Wa.size >= 4 else None
    bev_k1 = metrics.beverloo_fit(Qa, Wa, d, k=1.0, **err)
    flow_table = xr.Dataset(
        {"Q": ("W", Qa, {"units": "m2 s-1", "long_name": "measured bulk flow rate v* L"}),
         "Q_err": ("W", Qe, {"units": "m2 s-1",
                             "long_name": "standard error of Q (granflow.metrics.flow_rate)"}),
         "Q_input": ("W", Qin, {"units": "m2 s-1",
                                "long_name": "imposed flow rate "
                                             "(granflow.scenes.beverloo_flow_rate)"})},
        coords={"W": ("W", Wa, {"units": "m", "long_name": "orifice width"})},
        attrs={"Conventions": "CF-1.10", "granflow_result": "flow_rate_vs_width"},
    )
    res.results["flow_rate_vs_width"] = flow_table
    if bev_free is not None:
        res.results["beverloo_fit_k_free"] = bev_free
    res.results["beverloo_fit_k1"] = bev_k1
    # the flat silo at W = 18 mm from the fitted law (the paper interpolates too)
    W18 = CHOI2005["hopper_orifice"]
    bev = bev_free if bev_free is not None else bev_k1
    Q18 = _f(bev, "C") * (W18 / d - _f(bev, "k")) ** _f(bev, "n")
    angles = np.array([0.0] + [float(a) for a in cfg.angles])
    Qang = np.array([Q18] + [res.geometries[f"hopper{a:g}"]["Q"] for a in cfg.angles])
    Qang_in = np.array([beverloo_flow_rate(W18, d, a) for a in angles])
    res.results["flow_rate_vs_angle"] = xr.Dataset(
        {"Q": ("angle", Qang, {"units": "m2 s-1",
                               "long_name": "measured flow rate "
                                            "(angle 0: Beverloo fit at 18 mm)"}),
         "Q_input": ("angle", Qang_in, {"units": "m2 s-1", "long_name": "imposed flow rate"})},
        coords={"angle": ("angle", angles, {"units": "degree",
                                            "long_name": "hopper angle from the horizontal"})},
        attrs={"Conventions": "CF-1.10", "granflow_result": "flow_rate_vs_angle",
               "W": W18, "W_units": "m"},
    )
    say(f"flow rate: Beverloo n = {_f(bev_k1, 'n'):.2f} with k = 1"
        + (f"; fitted k = {_f(bev_free, 'k'):.2f}, n = {_f(bev_free, 'n'):.2f}"
           if bev_free is not None else ""))
    return bev_free, bev_k1, Q18


def _peclet_numbers(res: StudyResult, done: dict[str, dict[str, Any]],
                    say: Callable[[str], None]) -> None:
    """Stage 4: the tracks, diffusion and Peclet numbers of the spot and void silos."""
    from granflow.analysis import tracks as gt

    for key, label in (("silo_W16", "spot"), ("void_silo_W16", "void")):
        res.datasets[f"{key}_tracks"] = done[key]["tracks"]
        diff = done[key]["diffusion"]
        if diff is None:
            say(f"{label} diffusion: not measured ({done[key].get('diffusion_error')})")
            continue
        g = res.geometries[key]
        b_mean = 0.5 * (g["b_z1"] + g["b_z2"])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", GranflowWarning)
            try:
                pe = gt.peclet(diff, b=b_mean)
            except GranflowError as exc:
                pe = None
                g["peclet_error"] = str(exc)
        g["peclet_warnings"] = [str(w.message) for w in caught]
        res.results[f"{key}_diffusion"] = diff
        if pe is not None:
            pe.attrs["b_used"] = b_mean
            res.results[f"{key}_peclet"] = pe
            g["peclet"] = pe
            say(f"{label} diffusion: Pe_x = {_f(pe, 'Pe_x'):.3g}, Pe_z = {_f(pe, 'Pe_z'):.3g}, "
                f"w_x = b_p/b = {_f(pe, 'w_x'):.3g}")
        g["diffusion"] = diff
