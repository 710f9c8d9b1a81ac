"""Fits on profiles and flow rates with honest errors (``granflow.metrics``).

:func:`b_from_variance` (``b`` from the growth of ``<x^2>_v``) and
:func:`beverloo_fit` (``Q = C (W/d - k)^n``) are public in
:mod:`granflow.analysis.metrics`. Their stated errors include the misfit:
a weighted fit's formal error is multiplied by ``sqrt(chi2_reduced)`` when
that exceeds 1, an unweighted one takes its scale from the residuals.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import numpy.typing as npt
import xarray as xr

from granflow.analysis._flow import cell_noise
from granflow.analysis._profiles import variance
from granflow.analysis.checks import require_field as _field
from granflow.analysis.checks import require_scene
from granflow.exceptions import FitError, GranflowWarning, ParameterError

__all__ = ["b_from_variance", "beverloo_fit"]

#: residual lag-1 correlations above ``RHO_MIN / sqrt(n)`` (one standard error of
#: white residuals' correlation) inflate the error; 2 missed too many correlated sets
RHO_MIN = 1.0


def _variance_sigma(ds: xr.DataArray | xr.Dataset, x2: xr.DataArray) -> np.ndarray | None:
    """Standard error of ``<x^2>_v`` per row (m^2), shaped like ``x2`` with ``z`` last, or None.

    Linear propagation of the cells' standard errors (``v_sem``, else
    ``v_std / sqrt(count)``; empty cells contribute nothing) through
    ``<x^2>_v = sum w x^2 v / sum w v`` (``w`` the trapezoid weights).
    """
    s = cell_noise(ds)
    if s is None:
        return None
    extra = [dim for dim in x2.dims if dim != "z"]
    v = np.nan_to_num(np.asarray(ds["v"].transpose(*extra, "z", "x").values, dtype=float))
    sv = np.nan_to_num(np.asarray(s.transpose(*extra, "z", "x").values, dtype=float))
    x = np.asarray(ds["x"].values, dtype=float)
    gaps = np.diff(x)
    w = np.zeros(x.size)
    w[:-1] += 0.5 * gaps
    w[1:] += 0.5 * gaps
    xc = float(require_scene(ds, "b_from_variance()").geometry.orifice_center)
    y = np.asarray(x2.transpose(*extra, "z").values, dtype=float)[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        deriv = w * ((x - xc) ** 2 - y) / (v * w).sum(-1, keepdims=True)
        return np.sqrt(((deriv * sv) ** 2).sum(-1))


def _line(z: np.ndarray, y: np.ndarray, s: np.ndarray | None) -> tuple[float, ...]:
    """Straight line ``y = a + m z``: ``(m, a, m_err, chi2_reduced, rho, scale, dof)``.

    Weighted by ``1 / s^2`` when ``s`` is given: ``m_err`` the formal error
    times ``sqrt(chi2_reduced)`` where that exceeds 1; unweighted: from the
    residuals. Then, where the residuals' lag-1 correlation along ``z``
    ``rho`` exceeds ``RHO_MIN / sqrt(n)`` (one standard error; four rows or more), the
    variance is multiplied by ``(1 + r) / (1 - r)`` with
    ``r = rho + (1 + 3 rho) / n`` (the estimate's small-sample bias removed,
    ``r <= 0.9``), the effective-sample-size correction of AR(1) residuals. ``scale`` is
    the total factor on the formal (or residual) error; ``dof`` the error's
    effective degrees of freedom (``inf`` for stated errors not scaled up,
    ``n - 2`` when scaled by the residuals, ``n (1 - r)/(1 + r) - 2`` (at
    least 1) for correlated residuals), so that ``m +- t(dof) m_err`` is the
    interval to quote.
    """
    n = z.size
    w = np.ones(n) if s is None else 1.0 / s**2
    W = w.sum()
    zb, yb = float(np.sum(w * z) / W), float(np.sum(w * y) / W)
    sxx = float(np.sum(w * (z - zb) ** 2))
    m = float(np.sum(w * (z - zb) * (y - yb)) / sxx)
    a = yb - m * zb
    r = y - a - m * z
    dof = n - 2
    chi2 = float(np.sum(w * r**2) / dof) if dof > 0 else math.nan
    if s is None:
        var, scale2 = (chi2 / sxx if dof > 0 else math.nan), 1.0
    else:
        var, scale2 = 1.0 / sxx, max(1.0, chi2) if dof > 0 else 1.0
    e = r * np.sqrt(w)
    rho = 0.0
    if n >= 4 and float(np.sum(e * e)) > 0:
        rho = float(np.sum(e[1:] * e[:-1]) / np.sum(e * e))
    infl = 1.0
    if rho > RHO_MIN / math.sqrt(n):
        rc = min(rho + (1.0 + 3.0 * rho) / n, 0.9)  # the estimate's small-sample bias removed
        infl = (1.0 + rc) / (1.0 - rc)
    if infl > 1.0:  # AR(1) residuals: n (1 - r) / (1 + r) effective rows
        dof = max(1.0, n / infl - 2.0)
    elif s is not None and not chi2 > 1.0:  # the stated errors, not scaled: known
        dof = math.inf
    else:  # scaled by the residuals' chi2 of dof degrees of freedom
        dof = float(max(dof, 1))
    return (m, a, math.sqrt(var * scale2 * infl), chi2 if s is not None else math.nan, rho,
            math.sqrt(scale2 * infl), dof)


def b_from_variance(ds: xr.Dataset, z_max: float, *, weights: str = "auto") -> xr.Dataset:
    """Diffusion length from the growth of ``<x^2>_v`` near the orifice.

    In the Kinematic Model without walls ``<x^2>_v = 2 b z + W^2/12``, so
    ``b`` is half the slope of :func:`variance` against ``z``, a
    least-squares line through the rows ``0 < z <= z_max`` with flow (the
    near-orifice regime, before the walls are felt).

    Errors: with ``weights="auto"`` and cell errors in the field (``v_sem``,
    or ``v_std`` and ``count``), each row's ``<x^2>_v`` gets its standard
    error by propagation, floored at 0.2 times the rows' median (no row gets
    more than 25 times a typical weight); the fit is weighted and its error
    is the formal one times ``sqrt(chi2_reduced)`` when that exceeds 1 (the
    misfit, or cell errors that ignore correlated frames). Otherwise the
    line is unweighted and its error comes from the residuals. Either way,
    residuals correlated from row to row (a smooth misfit; rows that share
    grains) inflate the variance by ``(1 + rho) / (1 - rho)`` (``rho`` their
    lag-1 correlation, where it exceeds its standard error ``1/sqrt(n)``)
    and cut the error's degrees of freedom to the effective row count
    (``stderr_dof``): quote ``b +- t(stderr_dof) b_stderr``.

    Parameters
    ----------
    ds : Dataset
        Field dataset (any extra dims such as ``run`` are kept).
    z_max : float
        Highest height of the linear regime (m); at least two rows must lie
        in ``(0, z_max]``.
    weights : {"auto", "none"}
        Weight the rows by their errors when the field has them (default),
        or never.

    Returns
    -------
    Dataset
        ``b`` (m), ``b_stderr`` (m; NaN for an unweighted line through two
        rows), ``intercept`` (m^2, ``<x^2>_v`` at ``z = 0``), ``n_rows``,
        ``chi2_reduced`` (weighted fits; NaN when unweighted), ``residual_rho``
        ``error_scale`` (the factor applied to the formal error) and
        ``stderr_dof`` (the error's effective degrees of freedom: quote
        ``b +- t(stderr_dof) b_stderr``; few when the rows are correlated);
        attribute ``granflow_weights`` (how the rows were weighted).
    """
    _field(ds, "b_from_variance()")
    if weights not in ("auto", "none"):
        msg = f"weights must be 'auto' or 'none', got {weights!r}"
        raise ParameterError(msg)
    x2 = variance(ds)
    try:
        z_max = float(z_max)
    except (TypeError, ValueError):
        z_max = math.nan
    if not math.isfinite(z_max):
        msg = f"z_max must be a height in m (finite), got {z_max!r}"
        raise ParameterError(msg)
    sig = _variance_sigma(ds, x2) if weights == "auto" else None
    zv = np.asarray(x2["z"].values, dtype=float)
    inrange = (zv > 0.0) & (zv <= z_max)
    extra = [dim for dim in x2.dims if dim != "z"]
    Y = np.asarray(x2.transpose(*extra, "z").values, dtype=float)
    S = sig if sig is not None else np.full(Y.shape, np.nan)
    shape = Y.shape[:-1]
    res = np.full(shape + (8,), np.nan)
    how = set()
    for idx in np.ndindex(*shape):
        ok = inrange & np.isfinite(Y[idx])
        if ok.sum() < 2:
            msg = (
                f"b_from_variance needs at least two rows with flow in 0 < z <= z_max, got "
                f"{int(ok.sum())} with z_max={z_max!r} m (rows: {np.round(zv, 6).tolist()})"
            )
            raise FitError(msg)
        s = S[idx][ok]
        use_w = sig is not None and bool(np.all(np.isfinite(s) & (s > 0)))
        if use_w:
            s = np.maximum(s, 0.2 * float(np.median(s)))
            how.add("rows weighted by the propagated cell errors")
        else:
            how.add("unweighted" + ("" if sig is None or weights == "none"
                                    else " (some rows have no cell errors)"))
        m, a, me, chi2, rho, scale, dof = _line(zv[ok], Y[idx][ok], s if use_w else None)
        res[idx] = (m, a, me, ok.sum(), chi2, rho, scale, dof)
    coords = {dim: x2[dim] for dim in extra if dim in x2.coords}

    def var(col: int, units: str, long_name: str, dtype: type = float) -> xr.DataArray:
        return xr.DataArray(res[..., col].astype(dtype), dims=extra, coords=coords,
                            attrs={"units": units, "long_name": long_name})

    out = xr.Dataset(
        {
            "b": 0.5 * var(0, "m", "diffusion length from d<x^2>_v/dz / 2"),
            "b_stderr": 0.5 * var(2, "m", "standard error of b"),
            "intercept": var(1, "m2", "<x^2>_v extrapolated to z = 0"),
            "n_rows": var(3, "1", "rows in the linear fit", np.int64),
            "chi2_reduced": var(4, "1", "reduced chi-squared of the weighted line"),
            "residual_rho": var(5, "1", "lag-1 correlation of the residuals along z"),
            "error_scale": var(6, "1", "factor applied to the formal error"),
            "stderr_dof": var(7, "1", "effective degrees of freedom of b_stderr (inf: a "
                                      "known error); interval b +- t(stderr_dof) b_stderr"),
        }
    )
    for name in ("b", "b_stderr"):
        out[name].attrs = {"units": "m", "long_name": "diffusion length from d<x^2>_v/dz / 2"
                           if name == "b" else "standard error of b"}
    out.attrs = {"z_max": z_max, "z_max_units": "m", "granflow_weights": "; ".join(sorted(how))}
    return out


def beverloo_fit(
    Q: npt.ArrayLike,
    W: npt.ArrayLike,
    d: float,
    dim: int = 2,
    *,
    k: float | None = None,
    Q_err: npt.ArrayLike | None = None,
) -> xr.Dataset:
    """Fit the Beverloo law ``Q = C (W/d - k)^n`` to flow rates.

    Parameters
    ----------
    Q : array_like
        Flow rates (any units; ``C`` takes them).
    W : array_like
        Orifice widths (m).
    d : float
        Grain diameter (m).
    dim : {2, 3}
        Dimension of the flow; sets the starting exponent ``dim - 1/2``.
    k : float, optional
        Hold ``k`` fixed (the paper: ``k = 1`` gives ``n = 1.48``); otherwise it
        is fitted (needs at least four widths).
    Q_err : array_like, optional
        Standard errors of ``Q`` (absolute, finite and > 0). The stated
        errors are those of a weighted fit, multiplied by
        ``sqrt(chi2_reduced)`` when that exceeds 1 (the misfit or scatter
        is larger than ``Q_err`` says). Without ``Q_err`` the errors are
        taken as proportional to ``Q`` with the scale from the residuals
        (``sqrt(chi2_reduced)`` of the relative residuals, in both directions).

    Returns
    -------
    Dataset
        Scalars ``n``, ``n_stderr``, ``k``, ``k_stderr`` (0 when fixed), ``C``,
        ``C_stderr`` (units of ``Q``), ``rmse`` (relative), ``chi2_reduced``,
        ``error_scale`` (the factor applied to the formal errors) and
        ``at_bound`` (1 when a parameter ends on its bound: then a
        :class:`~granflow.exceptions.GranflowWarning` is given too).
    """
    from scipy.optimize import curve_fit

    q = np.asarray(Q, dtype=float).ravel()
    w = np.asarray(W, dtype=float).ravel() / float(d)
    if q.shape != w.shape or q.size < 2 or not (np.all(np.isfinite(q)) and np.all(q > 0)):
        msg = (
            "Q and W must be equal-length arrays of positive flow rates and widths, "
            f"got Q={Q!r}, W={W!r}"
        )
        raise FitError(msg)
    if dim not in (2, 3):
        msg = f"dim must be 2 or 3, got {dim!r}"
        raise FitError(msg)
    need = 4 if k is None else 2
    if q.size < need:
        msg = (
            f"beverloo_fit needs at least {need} widths to fit "
            f"{'C, k and n' if k is None else 'C and n'}, got {q.size}; pass k= to hold k fixed"
        )
        raise FitError(msg)
    absolute = Q_err is not None
    if Q_err is not None:
        sigma = np.asarray(Q_err, dtype=float).ravel()
        if sigma.shape != q.shape or not np.all(np.isfinite(sigma) & (sigma > 0)):
            msg = (f"Q_err must hold one finite standard error > 0 per flow rate ({q.size}), "
                   f"got {Q_err!r}; a rate without a known error cannot get infinite weight")
            raise ParameterError(msg)
    else:
        sigma = q.copy()
    n0 = dim - 0.5
    wmin = float(w.min())
    if k is None:
        def model(wd: np.ndarray, C: float, kk: float, n: float) -> np.ndarray:
            return C * np.clip(wd - kk, 1e-12, None) ** n

        k0 = min(1.0, 0.5 * wmin)
        C0 = float(np.exp(np.mean(np.log(q) - n0 * np.log(w - k0))))
        p0 = [C0, k0, n0]
        lower, upper = [0.0, -np.inf, 0.1], [np.inf, wmin * (1 - 1e-9), 10.0]
    else:
        kk = float(k)
        if kk >= wmin:
            msg = f"k must be below the smallest W/d = {wmin!r}, got {k!r}"
            raise FitError(msg)

        def model(wd: np.ndarray, C: float, n: float) -> np.ndarray:  # type: ignore[misc]
            return C * (wd - kk) ** n

        C0 = float(np.exp(np.mean(np.log(q) - n0 * np.log(w - kk))))
        p0, lower, upper = [C0, n0], [0.0, 0.1], [np.inf, 10.0]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # OptimizeWarning with no dof: handled below
            popt, pcov = curve_fit(model, w, q, p0=p0, sigma=sigma, absolute_sigma=True,
                                   bounds=(lower, upper), maxfev=20000)
    except (RuntimeError, ValueError) as exc:
        msg = f"beverloo_fit did not converge: {exc}"
        raise FitError(msg) from None
    dof = q.size - len(popt)
    chi2 = float(np.sum(((model(w, *popt) - q) / sigma) ** 2))
    chi2_red = chi2 / dof if dof > 0 else math.nan
    if absolute:
        scale2 = max(1.0, chi2_red) if dof > 0 else 1.0
    else:
        scale2 = chi2_red
    if not math.isfinite(scale2):
        warnings.warn(
            f"beverloo_fit(): {q.size} widths for {len(popt)} parameters leave no degree of "
            "freedom to estimate the errors from the residuals; pass Q_err or more widths "
            "(the errors are NaN)", GranflowWarning, stacklevel=2)
    err = np.sqrt(np.clip(np.diag(pcov), 0.0, None) * scale2)
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    span = np.where(np.isfinite(hi - lo), hi - lo, np.abs(popt) + 1.0)
    at_lo = np.isfinite(lo) & (popt - lo <= 1e-6 * span) & (lo != 0.0)
    at_hi = np.isfinite(hi) & (hi - popt <= 1e-6 * span)
    at_bound = bool(np.any(at_lo | at_hi))
    names = ["C", "k", "n"] if k is None else ["C", "n"]
    if at_bound:
        which = [f"{nm} = {popt[i]:.4g}" for i, nm in enumerate(names) if at_lo[i] or at_hi[i]]
        warnings.warn(
            f"beverloo_fit(): the fit ends on a bound ({', '.join(which)}; bounds "
            f"{dict(zip(names, zip(lower, upper, strict=True), strict=True))}): the law does not "
            "describe these rates, or k should be held fixed (k=); its errors are not "
            "meaningful (at_bound = 1)", GranflowWarning, stacklevel=2)
    if k is None:
        C, kfit, n = popt
        Ce, ke, ne = err
    else:
        (C, n), (Ce, ne) = popt, err
        kfit, ke = float(k), 0.0
    rel = float(np.sqrt(np.mean((model(w, *popt) / q - 1.0) ** 2)))

    def scalar(value: float, units: str, name: str) -> xr.DataArray:
        return xr.DataArray(value, attrs={"units": units, "long_name": name})

    out = xr.Dataset(
        {
            "n": scalar(float(n), "1", "Beverloo exponent"),
            "n_stderr": scalar(float(ne), "1", "standard error of n"),
            "k": scalar(float(kfit), "1", "Beverloo k (grain diameters)"),
            "k_stderr": scalar(float(ke), "1", "standard error of k"),
            "C": scalar(float(C), "same as Q", "Beverloo prefactor"),
            "C_stderr": scalar(float(Ce), "same as Q", "standard error of C"),
            "rmse": scalar(rel, "1", "relative rms residual"),
            "chi2_reduced": scalar(chi2_red, "1", "reduced chi-squared (of relative residuals "
                                                  "without Q_err)"),
            "error_scale": scalar(math.sqrt(scale2) if math.isfinite(scale2) else math.nan, "1",
                                  "factor applied to the formal errors"),
            "at_bound": xr.DataArray(np.int8(at_bound), attrs={
                "units": "1", "long_name": "1 if a parameter ends on its bound"}),
        }
    )
    out.attrs = {"law": "Q = C (W/d - k)^n", "dim": int(dim), "k_fixed": int(k is not None),
                 "errors": ("weighted by Q_err, scaled by sqrt(chi2_reduced) when above 1"
                            if absolute else "relative, scaled by the residuals")}
    return out
