"""What the continuum (stream-function) backends share: input, start data, plug flow.

The kinematic and nonlinear backends solve ``psi_z = F(psi)`` in a silo or
hopper with ``psi = -+Q/2`` on the walls (PHYSICS.md).  This module holds the
parts of their problem that do not depend on the model:

* :func:`check_channel`: one validation of the container, flow rate,
  heights, abscissae, tolerance and resolution cap (:class:`ChannelInput`);
  every bad value raises the caller's error class (a
  :class:`granflow.ParameterError` subclass) naming it, its value and the
  allowed range;
* :func:`orifice_profile`: the exact data at ``z = 0`` of a flat-bottom silo;
* :func:`initial_psi`: the same data on the nodes of the mapped grid
  ``eta = x / Lz`` (the start of the march);
* :func:`mirror_rows`: a symmetric scene's half-domain rows to the full
  channel (psi is odd in x);
* :func:`plug_channel`: the vertical channel (hopper at 90 degrees, or an
  orifice as wide as the silo), whose exact solution is plug flow;
* :func:`psi_dip` and :func:`monotone_enough`: the one acceptance test on a
  level whose nodal psi dips (a non-monotone psi is a negative v), relative
  to the tolerance.

Units: lengths in m, ``Q`` in m^2/s, speeds in m/s, ``psi`` in m^2/s;
heights ``z`` upward from the orifice, ``x`` centred on the silo axis.
NumPy only (importing this module does not import numba).
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from granflow.exceptions import ParameterError
from granflow.numerics.checks import finite

if TYPE_CHECKING:
    from granflow.numerics.grid import Geometry

__all__ = [
    "DIP_FRACTION",
    "MAX_NX_MIN",
    "POINT_ORIFICE",
    "SPEED_RANGE",
    "ChannelInput",
    "check_channel",
    "initial_psi",
    "mirror_rows",
    "monotone_enough",
    "orifice_profile",
    "plug_channel",
    "psi_dip",
    "unmet_reason",
]

#: Speeds (m/s) a solver represents: ``Q/L`` and ``Q/W`` must lie within.
SPEED_RANGE = (1e-100, 1e100)
#: An orifice narrower than this fraction of L is below the round-off of the
#: positions: it is the point orifice ``W = 0``.
POINT_ORIFICE = 1e-14
#: Smallest accepted cap on the cells across the half channel.
MAX_NX_MIN = 64
#: A level is accepted only if its nodal psi dips change v by at most this
#: fraction of ``tol`` (see :func:`monotone_enough`).
DIP_FRACTION = 0.1


@dataclass(frozen=True)
class ChannelInput:
    """Validated container, flow and output of a continuum solve (SI units).

    Attributes
    ----------
    L, W, xc : float
        Silo width, orifice width (0: a point orifice) and orifice centre (m).
    angle : float
        Hopper angle from the horizontal (degrees); 0 is the flat silo.
    Q : float
        Flow rate per unit depth (m^2/s).
    z, x : numpy.ndarray
        Sorted heights (>= 0) and abscissae (m), contiguous float arrays.
    tol : float
        Relative max-norm tolerance on v, ``1e-12 <= tol < 1``.
    max_nx : int
        Cap on the cells across the half channel (>= :data:`MAX_NX_MIN`).
    kind : str
        ``"silo"``, ``"hopper"`` or ``"channel"`` (vertical walls ``|x| <= W/2``).
    """

    L: float
    W: float
    xc: float
    angle: float
    Q: float
    z: np.ndarray
    x: np.ndarray
    tol: float
    max_nx: int
    kind: str


def _as_int(name: str, val: Any, error: type[Exception]) -> int:
    try:
        return operator.index(val)
    except TypeError:
        pass
    try:
        f = float(val)
    except (TypeError, ValueError):
        raise error(f"{name} must be an integer, got {val!r}") from None
    if not np.isfinite(f) or f != int(f):
        raise error(f"{name} must be an integer, got {val!r}")
    return int(f)


def _sorted_array(name: str, val: Any, error: type[Exception]) -> np.ndarray:
    try:
        a = np.ascontiguousarray(val, dtype=float)
    except (TypeError, ValueError):
        raise error(f"{name} must be a 1-D array of real numbers, got {val!r}") from None
    if a.ndim != 1 or a.size == 0:
        raise error(f"{name} must be a non-empty 1-D array, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise error(f"{name} must contain only finite values")
    if a.size > 1 and (a[1:] < a[:-1]).any():
        raise error(f"{name} must be sorted in increasing order")
    return a


def check_channel(L: Any, W: Any, xc: Any, angle: Any, Q: Any, z: Any, x: Any, tol: Any,
                  max_nx: Any, *, error: type[Exception] = ParameterError) -> ChannelInput:
    """Validate the model-independent input of a continuum solve.

    Parameters
    ----------
    L : float
        Silo width (m), > 0.
    W : float
        Orifice width (m), ``0 <= W <= L``; below ``POINT_ORIFICE L`` it is
        the point orifice ``W = 0``.
    xc : float
        Orifice centre (m), ``|xc| <= (L - W)/2``; 0 for a hopper.
    angle : float or None
        Hopper angle (degrees), ``0 <= angle <= 90``; 0 or None a flat silo.
    Q : float
        Flow rate per unit depth (m^2/s), > 0, with ``Q/L`` and ``Q/W``
        (``Q/L`` for a point orifice) inside :data:`SPEED_RANGE` (m/s).
    z, x : array_like
        Sorted heights (m, >= 0) and abscissae (m), finite, non-empty.
    tol : float
        ``1e-12 <= tol < 1``.
    max_nx : int
        Cap on cells across the half channel, ``>= MAX_NX_MIN``.
    error : type
        Exception class raised (the backend's :class:`granflow.ParameterError`
        subclass).

    Returns
    -------
    ChannelInput
    """
    L = finite("L", L, 0.0, lo_open=True, error=error)
    W = finite("W", W, 0.0, L, error=error)
    if W < POINT_ORIFICE * L:  # below round-off of the positions: a point orifice
        W = 0.0
    xc = finite("xc", xc, error=error)
    lim = 0.5 * (L - W)
    if abs(xc) > lim * (1 + 1e-12):
        raise error(f"xc = {xc!r} puts the orifice (width W = {W!r}) across a wall: need "
                    f"|xc| <= (L - W)/2 = {lim!r}")
    xc = max(-lim, min(lim, xc))
    angle = 0.0 if angle is None else finite("angle", angle, 0.0, 90.0, error=error)
    Q = finite("Q", Q, 0.0, lo_open=True, error=error)
    # the models are linear (or homogeneous) in Q: the speeds they set (Q/L in the
    # bulk, up to Q/W at the orifice) must be far inside the float range, or v, u
    # and the error control overflow or underflow (a silent wrong answer)
    slow, fast = Q / L, Q / (W if W > 0 else L)
    if not (SPEED_RANGE[0] <= slow and fast <= SPEED_RANGE[1]):
        raise error(
            f"flow_rate Q = {Q!r} m^2/s is out of range for this container: the speeds "
            f"Q/L = {slow:.3g} and Q/W = {fast:.3g} m/s must lie within "
            f"[{SPEED_RANGE[0]:g}, {SPEED_RANGE[1]:g}] m/s "
            "(the model is linear in Q: solve at a moderate Q and scale the result)")
    tol = finite("tol", tol, 1e-12, error=error)
    if tol >= 1.0:
        raise error(f"tol = {tol!r} is out of range: need 1e-12 <= tol < 1")
    max_nx = _as_int("max_nx", max_nx, error)
    if max_nx < MAX_NX_MIN:
        raise error(f"max_nx = {max_nx} is out of range: need max_nx >= {MAX_NX_MIN}")
    z = _sorted_array("z", z, error)
    x = _sorted_array("x", x, error)
    if z[0] < 0:
        raise error(f"z must be >= 0 (heights above the orifice), got min {z[0]!r}")
    if angle == 0.0:
        kind = "silo"
    else:
        if xc != 0.0:
            raise error(f"xc = {xc!r}: a hopper (angle = {angle!r}) needs a centred orifice, "
                        "xc = 0")
        if W == 0.0:
            raise error(f"W = 0 with angle = {angle!r}: a hopper needs an orifice of width "
                        "W > 0 (point-orifice wedges are not supported)")
        kind = "channel" if (angle == 90.0 or W == L) else "hopper"
    return ChannelInput(L, W, xc, angle, Q, z, x, tol, max_nx, kind)


def orifice_profile(x: np.ndarray, Q: float, W: float, xc: float = 0.0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ``(psi, v, u)`` at ``z = 0`` of a flat-bottom silo.

    ``psi = clip(Q (x - xc)/W, -Q/2, Q/2)`` (m^2/s); ``v`` is the orifice box
    ``Q/W`` (m/s; ``Q/(2W)`` exactly on an orifice edge, the mean of the
    one-sided limits); ``u = 0``.  For a point orifice (``W = 0``) psi is
    the step ``(Q/2) sign(x - xc)`` and the delta in v is not representable:
    ``v = 0`` (the flux is carried by psi).

    Parameters
    ----------
    x : array
        Abscissae (m).
    Q : float
        Flow rate per unit depth (m^2/s).
    W, xc : float
        Orifice width and centre (m).
    """
    x = np.asarray(x, dtype=float)
    y = x - xc
    if W > 0:
        psi = np.clip(Q * y / W, -0.5 * Q, 0.5 * Q)
        v = np.where(np.abs(y) < 0.5 * W, Q / W, 0.0)
        v = np.where(np.abs(y) == 0.5 * W, 0.5 * Q / W, v)
    else:
        psi = 0.5 * Q * np.sign(y)
        v = np.zeros_like(y)
    return psi, v, np.zeros_like(y)


def initial_psi(eta: np.ndarray, g: Geometry) -> np.ndarray:
    """The start of the march: psi (m^2/s) at ``z = 0`` on the mapped nodes ``eta``.

    A silo (``g.kind == 0``): :func:`orifice_profile` at ``x = eta L``; a
    hopper: ``Q eta`` (its orifice spans the bottom).  The end values are
    exact: 0 on the axis of a symmetric (half-domain) grid, ``-Q/2`` on the
    left wall otherwise, ``Q/2`` on the right wall.

    Parameters
    ----------
    eta : array
        Nodes in ``eta = x / Lz``, on ``[0, 1/2]`` if ``g.symmetric`` else
        ``[-1/2, 1/2]``.
    g : granflow.numerics.grid.Geometry
        The channel.
    """
    eta = np.asarray(eta, dtype=float)
    if g.kind == 0:
        phi0 = orifice_profile(eta * g.L, g.Q, g.W, g.xc)[0]
    else:
        phi0 = g.Q * eta
    phi0[0] = 0.0 if g.symmetric else -0.5 * g.Q
    phi0[-1] = 0.5 * g.Q
    return phi0


def mirror_rows(rows: np.ndarray, symmetric: bool) -> np.ndarray:
    """Full-channel rows of psi from the half-domain rows of a symmetric scene.

    ``rows`` is ``(R, m)`` on ``eta in [0, 1/2]`` (``rows[:, 0] = 0``); the
    result is ``(R, 2 m - 1)`` on ``[-1/2, 1/2]``, odd in eta.  A scene that
    is not symmetric is returned as a contiguous copy.
    """
    rows = np.asarray(rows, dtype=float)
    if not symmetric:
        return np.array(rows, order="C")
    m = rows.shape[1]
    full = np.empty((rows.shape[0], 2 * m - 1))
    full[:, m - 1:] = rows
    full[:, :m - 1] = -rows[:, :0:-1]
    return full


def plug_channel(x: np.ndarray, z: np.ndarray, Q: float, W: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The vertical channel ``|x| <= W/2``: exact plug flow at every height.

    Returns ``(psi, v, u, x_left, x_right)``: ``psi = Q x/W`` (exactly
    ``-+Q/2`` on the walls), ``v = Q/W``, ``u = 0``, NaN outside the walls
    (arrays ``(len(z), len(x))``), and the wall positions ``-+W/2`` per row.
    """
    x = np.asarray(x, dtype=float)
    nz, nx = np.asarray(z).size, x.size
    xl, xr = np.full(nz, -0.5 * W), np.full(nz, 0.5 * W)
    psi = np.broadcast_to(Q * x / W, (nz, nx)).copy()
    v = np.full((nz, nx), Q / W)
    u = np.zeros((nz, nx))
    out = (x < -0.5 * W) | (x > 0.5 * W)
    for a in (psi, v, u):
        a[:, out] = np.nan
    psi[:, x == -0.5 * W] = -0.5 * Q
    psi[:, x == 0.5 * W] = 0.5 * Q
    return psi, v, u, xl, xr


def psi_dip(min_delta: np.ndarray | float, eta: np.ndarray, Lz: np.ndarray,
            v: np.ndarray) -> float:
    """The largest nodal dip of psi, as a relative error of v.

    A decrease ``-min_delta`` (m^2/s) of psi between neighbouring nodes is a
    negative ``v`` of about ``-min_delta / h`` over the narrowest cell ``h =
    min(diff(eta)) Lz`` (m); the output removes it (monotone rows, ``v >=
    0``), which changes v by at most that much.  Relative to the row's
    ``max v``, maximised over the rows.

    Parameters
    ----------
    min_delta : float or (R,) array
        Most negative psi increment between nodes per row (m^2/s); a scalar
        applies to every row (a bound).
    eta : array
        The mapped nodes (dimensionless).
    Lz : (R,) array
        Channel width per row (m).
    v : (R, M) array
        The level's v at the output abscissae (m/s; NaN outside the walls).
    """
    Lz = np.atleast_1d(np.asarray(Lz, dtype=float))
    md = np.broadcast_to(np.asarray(min_delta, dtype=float), Lz.shape)
    hmin = float(np.min(np.diff(np.asarray(eta, dtype=float))))
    with np.errstate(invalid="ignore", divide="ignore"):
        vmax = np.nanmax(np.where(np.isfinite(v), v, -np.inf), axis=1) if v.size else Lz * 0
        dip = np.where((vmax > 0) & (md < 0), -md / (hmin * Lz) / vmax, 0.0)
    return float(np.max(dip)) if dip.size else 0.0


def monotone_enough(dip: float, tol: float) -> bool:
    """Whether a level whose psi dips by ``dip`` (from :func:`psi_dip`) may be accepted.

    The one criterion of both continuum backends: the dip's effect on v,
    removed from the output, must be at most ``DIP_FRACTION tol`` (so an
    estimate below ``tol/2`` plus the dip stays below tol).
    """
    return bool(dip <= DIP_FRACTION * tol)


def unmet_reason(trusted: float, why: str, diffs: list[float], *, safe_tol: float,
                 n_cells: int, n_steps: int) -> str:
    """Why the error control stopped short of tol, for a tolerance error's message.

    Only an estimate the control trusted (``trusted``, relative to max v) is
    quoted as the error reached; one below ``safe_tol`` (the acceptance
    threshold, a fraction of tol) comes with ``why`` its level was still
    refused. Without one (``trusted`` infinite), the last of ``diffs`` (the
    differences between successive levels, relative to max v) is given as
    such.
    """
    at = f"with {n_cells} cells and {n_steps} steps"
    if math.isfinite(trusted) and trusted > safe_tol:
        return f"the estimated relative error of v is {trusted:.3g} {at}"
    if math.isfinite(trusted):
        return (f"the estimated relative error of v is {trusted:.3g} {at}, but that level was "
                f"not accepted: {why}")
    last = f"{diffs[-1]:.3g}" if diffs else "none"
    return (f"no error estimate could be trusted {at}: the differences between successive "
            f"levels (last {last}, relative to max v) are not yet in an asymptotic regime")
