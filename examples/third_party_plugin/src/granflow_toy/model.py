"""The ``toy`` backend: the point-source similarity solution of the Kinematic Model.

With ``z`` upward from the orifice plane and ``v`` the downward speed, the
Kinematic Model ``u = b dv/dx``, ``dv/dz = b d2v/dx2`` has, for a point
orifice and no walls, the exact solution

.. math::

    v = \\frac{Q}{\\sqrt{4 \\pi b z}} e^{-x^2 / (4 b z)}, \\qquad
    u = b \\frac{\\partial v}{\\partial x} = -\\frac{x}{2 z} v, \\qquad
    \\psi = \\frac{Q}{2} \\operatorname{erf}\\frac{x}{\\sqrt{4 b z}},

with ``x`` measured from the orifice centre. It is singular at ``z = 0``.

Its error against the silo it stands for (vertical walls at ``x = +-L/2``,
an orifice of width ``W``) is bounded, relative to the peak of the true
``v`` at each height, by two computed terms (:func:`error_bound`):

* the orifice width: ``max |v_W - v_0| / max v_W`` where ``v_W`` is the
  free-space solution of the ``W``-wide orifice (a difference of two erf),
  evaluated on a fine grid;
* the walls: the reflecting walls add mirror images of the source at
  ``2 n L +- (L/2 + xc)`` (shifted coordinates); their sum over the silo is
  at most ``sum_k exp(-(d_k - W/2)^2 / (4 b z))`` times ``max v_0 / max v_W``,
  ``d_k`` the distance of image ``k`` from the silo, with the far images
  bounded by an integral (the Gaussian tail beyond the walls, folded back).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, ClassVar

import numpy as np

import granflow
from granflow.numerics import to_json

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["ToyModel", "error_bound", "similarity_solution"]

#: Default diffusion length in grain diameters (the paper's best fit at z1).
B_OVER_D = 1.3
_NZ_DEFAULT = 64


def similarity_solution(
    x: np.ndarray, z: np.ndarray, Q: float, b: float, xc: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``v, u, psi`` of the point source on the grid ``z`` x ``x`` (shape ``(nz, nx)``).

    Parameters
    ----------
    x, z : ndarray
        Abscissae and heights (m); every ``z > 0``.
    Q : float
        Flow rate per unit depth (m2 s-1).
    b : float
        Diffusion length (m).
    xc : float
        Position of the point orifice (m).
    """
    from scipy.special import erf

    xx = np.asarray(x, dtype=float)[None, :] - xc
    zz = np.asarray(z, dtype=float)[:, None]
    s = np.sqrt(4.0 * b * zz)
    v = Q / (math.sqrt(math.pi) * s) * np.exp(-((xx / s) ** 2))
    u = -xx / (2.0 * zz) * v
    psi = 0.5 * Q * erf(xx / s)
    return v, u, psi


def _orifice_error(s: float, W: float) -> float:
    """``max |v_W - v_0| / max v_W`` for the free orifice of width ``W`` at spread ``s``."""
    from scipy.special import erf

    if W <= 0.0:
        return 0.0
    half = 0.5 * W
    xi = np.linspace(0.0, half + 8.0 * s, 4001)
    v0 = np.exp(-((xi / s) ** 2)) / (math.sqrt(math.pi) * s)
    vw = (erf((xi + half) / s) - erf((xi - half) / s)) / (2.0 * W)
    peak_w = math.erf(half / s) / W
    # the grid resolves the difference to far better than 1 %; pad the maximum by 1 %
    return 1.01 * float(np.max(np.abs(vw - v0))) / peak_w


def _wall_error(s: float, L: float, W: float, xc: float) -> float:
    """Bound on the mirror images' contribution to ``v`` in the silo, relative to max ``v``."""
    p0 = 0.5 * L + xc  # source position with the walls at 0 and L
    n_max = int(math.ceil(4.0 * s / L)) + 2
    n = np.arange(-n_max, n_max + 1, dtype=float)
    images = np.concatenate([2.0 * n * L + p0, 2.0 * n * L - p0])
    images = images[~np.isclose(images, p0, rtol=0.0, atol=1e-12 * L)]
    dist = np.maximum(np.maximum(-images, images - L), 0.0)
    gap = np.maximum(dist - 0.5 * W, 0.0)
    total = float(np.sum(np.exp(-((gap / s) ** 2))))
    # images with |n| > n_max are at least 2 (n_max - 1) L - W/2 away: integral bound
    start = max(2.0 * (n_max - 1) * L - 0.5 * W, 0.0)
    total += 2.0 * s * math.sqrt(math.pi) / L * math.erfc(start / s)
    ratio = 1.0 if W <= 0.0 else (0.5 * W / s) / (0.5 * math.sqrt(math.pi) * math.erf(0.5 * W / s))
    return ratio * total


def error_bound(z: np.ndarray, b: float, L: float, W: float, xc: float = 0.0) -> np.ndarray:
    """Relative error bound of ``v`` at each height ``z`` (m) against the silo.

    The sum of the orifice-width and wall terms described in the module
    docstring, relative to the peak of the silo's true ``v`` at that height.
    """
    out = np.empty(len(z))
    for i, zi in enumerate(np.asarray(z, dtype=float)):
        s = math.sqrt(4.0 * b * zi)
        out[i] = _orifice_error(s, W) + _wall_error(s, L, W, xc)
    return out


class ToyModel(granflow.ModelBackend):
    """The point-source similarity solution of the Kinematic Model (no walls)."""

    name: ClassVar[str] = "toy"
    description: ClassVar[str] = (
        "point-source similarity solution of the Kinematic Model, no walls "
        "(an example third-party plugin)"
    )
    observables: ClassVar[frozenset[str]] = frozenset({"velocity", "stream_function"})
    geometries: ClassVar[frozenset[str]] = frozenset({"silo"})
    parameters: ClassVar[tuple[granflow.ParameterSpec, ...]] = (
        granflow.ParameterSpec(
            name="b",
            units="m",
            default=None,
            positive=True,
            fit=True,
            description=f"diffusion length (default {B_OVER_D} grain diameters)",
        ),
    )
    requires: ClassVar[tuple[str, ...]] = ("scipy",)
    install_hint: ClassVar[str] = "pip install scipy"

    # -- helpers -----------------------------------------------------------
    @staticmethod
    def grid(scene: granflow.Scene) -> tuple[np.ndarray, np.ndarray]:
        """The ``x`` and ``z`` the toy model answers on (m).

        ``z`` is ``scene.heights`` or, when unset, 64 rows up to the top of
        the window; ``x`` spans the window at a quarter grain diameter.

        Raises
        ------
        SceneError
            If a requested height is 0 (the point source is singular there).
        """
        x0, x1, z0, z1 = scene.window_or_container
        if scene.heights is not None:
            z = np.asarray(scene.heights, dtype=float)
            if np.any(z <= 0.0):
                msg = (
                    f"model 'toy' cannot answer at heights <= 0: the point source is singular "
                    f"at z = 0; got heights {list(scene.heights)!r} (use heights > 0)"
                )
                raise granflow.SceneError(msg)
        elif z0 > 0.0:
            z = np.linspace(z0, z1, _NZ_DEFAULT)
        else:
            z = np.linspace(z0, z1, _NZ_DEFAULT + 1)[1:]
        nx = int(min(max(math.ceil((x1 - x0) / (0.25 * scene.grain_diameter)) + 1, 41), 4001))
        return np.linspace(x0, x1, nx), z

    @staticmethod
    def resolve_b(scene: granflow.Scene, b: float | None) -> float:
        """``b`` or its default ``1.3 d`` (m)."""
        return B_OVER_D * scene.grain_diameter if b is None else float(b)

    def _check_scene(self, scene: granflow.Scene) -> None:
        if scene.geometry.kind not in self.geometries:
            msg = f"model 'toy' supports only the silo geometry, got {scene.geometry.kind!r}"
            raise granflow.SceneError(msg)

    # -- the backend contract ----------------------------------------------
    def solve(self, scene: granflow.Scene, /, *, b: float | None = None) -> xr.Dataset:
        """The similarity solution at the scene's heights.

        Parameters
        ----------
        scene : granflow.Scene
            A flat-bottom silo; heights, if given, must be > 0.
        b : float, optional
            Diffusion length (m); default ``1.3 * scene.grain_diameter``.

        Returns
        -------
        xarray.Dataset
            A field with ``v``, ``u`` and ``psi``; ``granflow_method =
            "similarity"``, ``granflow_error_estimate`` the largest
            relative error bound over the heights (:func:`error_bound`) and
            ``granflow_resolution`` the grid, as JSON (written with
            :func:`granflow.numerics.to_json`, the toolkit's provenance helper).
        """
        self._check_scene(scene)
        bb = self.resolve_b(scene, b)
        x, z = self.grid(scene)
        g = scene.geometry
        v, u, psi = similarity_solution(x, z, scene.flow_rate, bb, g.orifice_center)
        ds = granflow.field_dataset(x, z, v, u, scene=scene, psi=psi)
        error = float(np.max(error_bound(z, bb, g.width, g.orifice, g.orifice_center)))
        ds.attrs["granflow_method"] = "similarity"
        ds.attrs["granflow_error_estimate"] = error
        ds.attrs["granflow_resolution"] = to_json({"nx": x.size, "nz": z.size})
        return ds

    def estimate(self, scene: granflow.Scene, /, *, b: float | None = None) -> granflow.Estimate:
        """Cost (a few closed-form evaluations per grid point) and the error bound."""
        self._check_scene(scene)
        bb = self.resolve_b(scene, b)
        x, z = self.grid(scene)
        g = scene.geometry
        error = float(np.max(error_bound(z, bb, g.width, g.orifice, g.orifice_center)))
        # measured: ~2 ms of dataset building and validation, ~0.35 ms per row of
        # error bound, and the closed form itself at ~20 ns a point
        seconds = 2e-3 + 3.5e-4 * z.size + 2e-8 * x.size * z.size
        return granflow.Estimate(
            seconds=seconds,
            error=error,
            method="similarity",
            reason="closed form; its error is the orifice width and the walls it ignores",
        )
