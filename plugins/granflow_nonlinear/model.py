"""The ``nonlinear`` backend: ``u = b dv/dx`` with ``b = b* Phi(v/v*)``.

So ``psi_z = b* Phi(psi_x / v*) psi_xx`` with ``v* = Q / L`` (the plug speed,
recorded in the result as the attribute ``nonlinear_v_star``, m/s).  The
closure ``phi`` is anything :func:`granflow.closures.resolve` accepts: a
closure (``granflow.closures.power(2)``, ``rise_fall()``, ``table(s, phi)``),
a name (``"constant"``), a ``phi_estimate`` table Dataset or a vectorised
callable.

Method ``pde`` (the only one; ``auto`` selects it): Newton-implicit midpoint
rule with a Rannacher start, growing steps landing on the requested heights
and the hopper kink, in coordinates mapped onto the moving walls, with
Richardson error control between nested levels (see
:mod:`granflow_nonlinear.solver`).  A degenerate power closure in a silo is
solved in the mass coordinate while its fronts stay inside the walls, and in
a hopper with the walls holding the ends of the psi range while ``v > 0``
there and releasing them as fronts (:mod:`granflow_nonlinear._mass`;
``granflow_resolution`` then records ``"coordinate": "mass"``, the fronts,
and for a hopper ``on_wall``).  A vertical channel (angle 90, or
W = L) is plug flow for every closure.

Output exactly like the kinematic backend: ``psi``, ``v``,
``u = b dv/dx`` (with the local ``b = b* Phi(v/v*)``), ``x_left``/``x_right``,
``granflow_method``, ``granflow_error_estimate``, ``granflow_resolution``;
NaN outside a hopper's walls; rows at the scene's heights (default every
grain diameter up to the top of the window), columns ``nx`` (default
spacing ``d/4``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, ClassVar

import xarray as xr

import granflow
from granflow import Estimate, ModelBackend, ParameterSpec
from granflow.closures import resolve
from granflow.numerics import output_grid, to_json

if TYPE_CHECKING:
    from granflow import Scene

__all__ = ["NonlinearModel", "output_grid"]

_DEFAULT_B_IN_D = 1.3


class NonlinearModel(ModelBackend):
    """The nonlinear Kinematic Model (the paper's proposed improvement)."""

    name: ClassVar[str] = "nonlinear"
    description: ClassVar[str] = (
        "nonlinear Kinematic Model u = b* Phi(v/v*) dv/dx: Newton-implicit PDE in mapped "
        "coordinates (silos, hoppers), any closure Phi (power, table, callable)"
    )
    observables: ClassVar[frozenset[str]] = frozenset({"velocity", "stream_function"})
    geometries: ClassVar[frozenset[str]] = frozenset({"silo", "hopper"})
    parameters: ClassVar[tuple[ParameterSpec, ...]] = (
        ParameterSpec(
            name="b_star", units="m", default=None, positive=True, fit=True,
            description=f"diffusion length scale b*; default {_DEFAULT_B_IN_D} grain diameters",
        ),
        ParameterSpec(
            name="phi", type=object, units="1", default="constant",
            description="closure Phi(v/v*): granflow.closures object, name, table or callable",
        ),
        ParameterSpec(
            name="method", type=str, default="auto", choices=("auto", "pde"),
            description="solution method (the PDE is the only one)",
        ),
        ParameterSpec(
            name="nx", type=int, units="1", default=None, bounds=(3, 1_000_001),
            description="output columns across the container; default spacing d/4",
        ),
    )

    def _args(self, scene: Scene, b_star: float | None, phi: Any,
              nx: int | None) -> dict[str, Any]:
        g = scene.geometry
        x, z = output_grid(scene, nx)
        return {
            "L": g.width,
            "W": g.orifice,
            "xc": g.orifice_center,
            "angle": g.angle,
            "Q": scene.flow_rate,
            "b_star": _DEFAULT_B_IN_D * scene.grain_diameter if b_star is None else b_star,
            "phi": resolve(phi),
            "z": z,
            "x": x,
            "tol": scene.tol,
        }

    def solve(
        self, scene: Scene, /, *, b_star: float | None = None, phi: Any = "constant",
        method: str = "auto", nx: int | None = None,
    ) -> xr.Dataset:
        """Solve the nonlinear Kinematic Model for ``scene``; see the module docstring."""
        from granflow_nonlinear.solver import solve_nonlinear

        args = self._args(scene, b_star, phi, nx)
        sol = solve_nonlinear(**args)
        walls = {
            name: xr.DataArray(values, dims=("z",),
                               attrs={"units": "m", "long_name": f"{side} wall position"})
            for name, side, values in (("x_left", "left", sol.x_left),
                                       ("x_right", "right", sol.x_right))
        }
        ds = granflow.field_dataset(
            args["x"], args["z"], sol.v, sol.u, scene=scene, psi=sol.psi, **walls
        )
        ds.attrs.update(
            {
                "granflow_method": sol.method,
                "granflow_method_reason": sol.reason,
                "granflow_error_estimate": float(sol.error_estimate),
                "granflow_resolution": to_json(sol.resolution),
                "granflow_compute_s": float(sol.compute_seconds),
                "nonlinear_b_star": float(args["b_star"]),
                "nonlinear_v_star": float(sol.v_star),
                "nonlinear_phi": to_json(args["phi"].to_dict()),
            }
        )
        return ds

    def estimate(
        self, scene: Scene, /, *, b_star: float | None = None, phi: Any = "constant",
        method: str = "auto", nx: int | None = None,
    ) -> Estimate:
        """Predicted cost (s) and error for ``scene``.

        A pilot solve at ``tol = max(scene.tol, 1e-2)`` measures the cost per
        level and the error estimate there; when the pilot is the solve
        (``scene.tol >= 1e-2``) its estimate is the error returned.  Otherwise
        the levels the requested tol needs are extrapolated at second order
        (first for a degenerate closure on the grid in x), whole levels at a
        time, with the cost growing 4x per level: the error returned is the
        estimate predicted at the level the solve would stop at (at most
        ``tol/2``), or, when that level is beyond the cells' cap, the error
        predicted at the cap (above tol) with an infinite cost.
        """
        import time

        from granflow_nonlinear._problem import _MAX_NX
        from granflow_nonlinear.solver import solve_nonlinear

        args = self._args(scene, b_star, phi, nx)
        if (args["angle"] or 0.0) >= 90.0 or args["W"] == args["L"]:
            return Estimate(seconds=1e-4, error=0.0, method="series", reason="plug flow")
        pilot = dict(args, tol=max(args["tol"], 1e-2))
        t = time.perf_counter()
        try:
            sol = solve_nonlinear(**pilot)
        except granflow.GranflowError:
            return Estimate(seconds=math.inf, error=math.inf, method="pde",
                            reason="the pilot solve failed")
        secs = time.perf_counter() - t
        est = max(sol.error_estimate, 1e-16)
        if pilot["tol"] == args["tol"]:
            return Estimate(seconds=float(secs + 2e-4), error=float(sol.error_estimate),
                            method="pde", reason="nonlinear pde (the pilot is the solve)")
        if sol.resolution.get("coordinate") == "mass":
            order = 2.0  # extrapolated fronts: about 4/n in v; 2 is a middle value
        else:
            order = 1.0 if args["phi"].degenerate else 2.0
        extra = math.ceil(max(0.0, math.log2(max(est / (0.5 * args["tol"]), 1.0)) / order))
        cells = int(sol.resolution.get("n_cells", 16))
        room = max(0, int(math.floor(math.log2(max(_MAX_NX / max(cells, 1), 1.0)))))
        if extra > room:
            return Estimate(seconds=math.inf, error=float(est / 2.0 ** (order * room)),
                            method="pde", reason="nonlinear pde: tol beyond the cap")
        error = est / 2.0 ** (order * extra)
        secs *= 4.0 ** extra
        return Estimate(seconds=float(secs + 2e-4), error=float(error), method="pde",
                        reason="nonlinear pde")
