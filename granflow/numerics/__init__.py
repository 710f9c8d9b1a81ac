"""The public backend toolkit: what granflow's own backends are built from.

Built-in and third-party backends import only :mod:`granflow`, this package
and :mod:`granflow.testing`; everything a built-in backend uses is here, so a
third-party author has the same doors. Importing this package does not import
numba: the compiled kernels are in :mod:`granflow.numerics.kernels`, imported
only by the modules (or inside the functions) that need them.

Modules
-------
:mod:`granflow.numerics.grid`
    The mapped-coordinate channel (:class:`~granflow.numerics.grid.Geometry`),
    graded grids in ``eta = x / Lz(z)``, z-step sequences landing on the
    requested heights and the hopper kink, and :func:`output_grid`, the
    ``x`` abscissae of a scene's result (NumPy).
:mod:`granflow.numerics.kernels`
    numba kernels (``cache=True``): Thomas tridiagonal solves (``thomas``,
    ``thomas2``), derivative weights, the step builder, monotone Hermite
    output (``monotone_rows``, ``wall_values``), ``rel_diff``.
:mod:`granflow.numerics.checks`
    :func:`finite`: refuse a non-finite input or result with a clear error.
:mod:`granflow.numerics.packing`
    The container walls (:class:`Container`), random packings by deposition
    (:func:`random_packing`), one grain dropped onto the pile (:func:`deposit`),
    lattices.
:mod:`granflow.numerics.particles`
    What the particle backends share: fill height, the flux conversion,
    per-run generators, frame recording, tracks assembly, threaded runs.

Also re-exported here: the provenance helpers (:func:`to_json`,
:func:`params_to_json`, :func:`history_line`, :func:`append_history`), the
progress reporter (:class:`Progress`) and :func:`finite`.

Stability
---------
The names listed in each module's ``__all__`` are public from granflow 0.2:
they change only with a deprecation period of one release, announced in
CHANGELOG.md under "Plugin API". Names with a leading underscore are not
part of it.
"""

from __future__ import annotations

from granflow.core.progress import Progress
from granflow.core.provenance import append_history, history_line, params_to_json, to_json
from granflow.numerics.checks import finite
from granflow.numerics.grid import Geometry as ChannelGeometry
from granflow.numerics.grid import default_params, make_grid, make_steps, output_grid

__all__ = [
    "ChannelGeometry",
    "Progress",
    "append_history",
    "default_params",
    "finite",
    "history_line",
    "make_grid",
    "make_steps",
    "output_grid",
    "params_to_json",
    "to_json",
]
