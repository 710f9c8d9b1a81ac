"""The ``kinematic`` backend: ``u = b dv/dx``, so ``psi_z = b psi_xx``.

Methods (``method="auto"`` picks by what the scene needs; the choice and the
reason are recorded in the result's attributes):

``series``
    the exact Neumann cosine series of a flat-bottom silo, evaluated only at
    the requested heights, with the number of terms chosen from ``tol``;
``erf``
    the unbounded box-orifice solution, when the walls cannot matter at the
    requested heights within ``tol``;
``pde``
    Crank-Nicolson with a Rannacher start, growing steps landing on the
    requested heights and the hopper kink, in coordinates mapped onto the
    moving walls, with Richardson error control;
``plug``
    (chosen by ``auto`` only) a hopper with ``b >> L``: the quasi-static limit
    ``v = Q/L(z)``, when its error bound ``L cot(theta)/(3 b)`` is below tol/2.

Output grid: ``x`` spans the container, ``nx`` columns (default: spacing
``d/4``, at least 65); outside a hopper's walls ``v``, ``u`` and ``psi`` are
NaN; the wall positions per row are the variables ``x_left`` and ``x_right``.
Rows are the scene's ``heights``, or when none are given, every grain
diameter ``d`` from the orifice to the top of the scene's window.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import xarray as xr

import granflow
from granflow import Estimate, ModelBackend, ParameterSpec
from granflow.numerics import output_grid, to_json

if TYPE_CHECKING:
    from granflow import Scene

__all__ = ["KinematicModel", "output_grid"]

_DEFAULT_B_IN_D = 1.3


class KinematicModel(ModelBackend):
    """The Kinematic Model of Nedderman & Tuzun (the paper's continuum reference)."""

    name: ClassVar[str] = "kinematic"
    description: ClassVar[str] = (
        "Kinematic Model u = b dv/dx: exact cosine series (silo), erf box (far walls), "
        "robust Crank-Nicolson in mapped coordinates (hoppers)"
    )
    observables: ClassVar[frozenset[str]] = frozenset({"velocity", "stream_function"})
    geometries: ClassVar[frozenset[str]] = frozenset({"silo", "hopper"})
    parameters: ClassVar[tuple[ParameterSpec, ...]] = (
        ParameterSpec(
            name="b", units="m", default=None, positive=True, fit=True,
            description=f"diffusion length; default {_DEFAULT_B_IN_D} grain diameters",
        ),
        ParameterSpec(
            name="method", type=str, default="auto", choices=("auto", "series", "erf", "pde"),
            description="solution method; auto picks the cheapest exact-enough one",
        ),
        ParameterSpec(
            name="nx", type=int, units="1", default=None, bounds=(3, 1_000_001),
            description="output columns across the container; default spacing d/4",
        ),
    )

    def _args(self, scene: Scene, b: float | None, method: str, nx: int | None) -> dict[str, Any]:
        g = scene.geometry
        x, z = output_grid(scene, nx)
        return {
            "L": g.width,
            "W": g.orifice,
            "xc": g.orifice_center,
            "angle": g.angle,
            "Q": scene.flow_rate,
            "b": _DEFAULT_B_IN_D * scene.grain_diameter if b is None else b,
            "z": z,
            "x": x,
            "tol": scene.tol,
            "method": method,
        }

    def solve(
        self, scene: Scene, /, *, b: float | None = None, method: str = "auto",
        nx: int | None = None,
    ) -> xr.Dataset:
        """Solve the Kinematic Model for ``scene``; see the module docstring."""
        from granflow_kinematic.solver import solve_kinematic

        args = self._args(scene, b, method, nx)
        sol = solve_kinematic(**args)
        walls = {
            name: xr.Variable(("z",), values,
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
                "kinematic_b": float(args["b"]),
            }
        )
        return ds

    def estimate(
        self, scene: Scene, /, *, b: float | None = None, method: str = "auto",
        nx: int | None = None,
    ) -> Estimate:
        """Predicted method, cost (s) and error for ``scene``."""
        from granflow_kinematic.solver import estimate_kinematic

        args = self._args(scene, b, method, nx)
        chosen, seconds, error = estimate_kinematic(**args)
        overhead = 7e-4 + 2e-8 * args["x"].size * args["z"].size  # dataset assembly, validation
        return Estimate(seconds=seconds + overhead, error=error, method=chosen,
                        reason=f"kinematic {chosen}")
