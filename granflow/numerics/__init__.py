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
:mod:`granflow.numerics.continuum`
    What the continuum (stream-function) backends share: one input check
    (:func:`~granflow.numerics.continuum.check_channel`), the z = 0 data
    (``orifice_profile``, ``initial_psi``), the half-domain mirroring, the
    plug-flow channel and the one acceptance test on nodal psi dips
    (``psi_dip``, ``monotone_enough``, relative to tol) (NumPy).
:mod:`granflow.numerics.packing`
    The container walls (:class:`Container`), random packings by deposition
    (:func:`random_packing`), one grain dropped onto the pile (:func:`deposit`),
    lattices.
:mod:`granflow.numerics.walls`
    The one wall geometry of the particle backends and the packing: the legal
    centre nearest a point (:func:`~granflow.numerics.walls.clamp`), the legal
    range at a height, the lowest legal height, and the exit test (grains
    leave only through the orifice; its edges are corners); numpy functions
    that :func:`~granflow.numerics.walls.jitted` compiles with numba for the
    kernels.
:mod:`granflow.numerics.particles`
    What the particle backends share: fill height, the flux conversion,
    per-run generators, frame recording, tracks assembly, threaded runs.

Also re-exported here: the provenance helpers (:func:`to_json`,
:func:`params_to_json`, :func:`history_line`, :func:`append_history`), the
progress reporter (:class:`Progress`), :func:`finite`, and the cooperative
Ctrl-C of threaded work (:func:`check_interrupt`, :class:`WorkerGroup`: call
``check_interrupt()`` between chunks of a loop that does not report progress;
``Progress.update`` calls it for you).

Stability
---------
The names listed in each module's ``__all__`` are public from granflow 0.2:
they change only with a deprecation period of one release, announced in
CHANGELOG.md under "Plugin API". Names with a leading underscore are not
part of it.
"""

from __future__ import annotations

from granflow.core.interrupt import WorkerGroup, check_interrupt
from granflow.core.progress import Progress
from granflow.core.provenance import append_history, history_line, params_to_json, to_json
from granflow.numerics.checks import finite
from granflow.numerics.grid import Geometry as ChannelGeometry
from granflow.numerics.grid import default_params, make_grid, make_steps, output_grid

__all__ = [
    "ChannelGeometry",
    "Progress",
    "WorkerGroup",
    "append_history",
    "check_interrupt",
    "default_params",
    "finite",
    "history_line",
    "make_grid",
    "make_steps",
    "output_grid",
    "params_to_json",
    "to_json",
]
