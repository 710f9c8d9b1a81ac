"""The DEM section's figure ``figures/dem_claims.png``.

Four panels from ``res.dem``: b(z) near the orifice, the flux at every height
over its reference, Q against the orifice width (with the k = 1 Beverloo
fit), and the silo's flux against time. Written atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from granflow.workflows.study._dem_verdicts import _flux_ref

__all__: list[str] = []


def _figure(g: dict[str, Any], path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from granflow.core._files import atomic_path

    d = g["d"]
    fig, ax = plt.subplots(2, 2, figsize=(10.0, 7.5), layout="constrained")
    a, b, c, e = ax.ravel()
    a.errorbar(g["rows"] / d, g["b"] / d, g["b_err"] / d, fmt="o")
    a.set(xlabel="z / d", ylabel="kinematic b / d", title="b(z) near the orifice")
    z = g["flux_z"] / d
    ref, _ = _flux_ref(g)
    unit = "J" if g.get("flux_kind") == "number" else "Q"
    b.fill_between(z, (g["flux_mean"] - 2 * g["flux_err"]) / ref,
                   (g["flux_mean"] + 2 * g["flux_err"]) / ref, alpha=0.3, label="+- 2 SE")
    b.plot(z, g["flux_mean"] / ref, "-",
           label="grains crossing / J" if unit == "J" else "integral v dx / Q")
    b.axhline(1.0, color="0.4", ls="--")
    b.set(xlabel="z / d", ylabel=f"flux / {unit}", title="steady at every height?")
    b.legend(fontsize="small")
    ok = np.asarray(g["flowing"], dtype=bool)
    c.errorbar(g["W"][ok] / d, g["Q_W"][ok], g["Q_W_err"][ok], fmt="o", label="DEM")
    bev = g.get("beverloo_k1")
    if bev is not None and ok.any():
        ww = np.linspace(g["W"][ok].min() / d, g["W"][ok].max() / d, 50)
        n = float(bev["n"])
        c.plot(ww, float(bev["C"]) * np.clip(ww - 1.0, 1e-9, None) ** n, "-",
               label=f"k = 1, n = {n:.2f}")
    c.set(xlabel="W / d", ylabel="Q [m$^2$ s$^{-1}$]", title="flow rate against orifice")
    c.legend(fontsize="small")
    a_s = g["silo_attrs"]
    t = np.asarray(a_s.get("dem_flux_time", []), dtype=float)
    if t.size:
        e.plot(t, np.asarray(a_s["dem_flux_history"]), "o-")
        e.axvline(float(a_s["dem_flux_time"][-1]) - float(g["settings"]["duration"])
                  + 0.5 * (t[1] - t[0]) if t.size > 1 else 0.0, color="0.5", ls=":",
                  label="recording starts")
        e.legend(fontsize="small")
    e.set(xlabel="time since the orifice opened [s]", ylabel="grains per s",
          title="silo discharge against time")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
