"""Extreme ``b`` and ``Q`` in the Kinematic Model (issue 19, item 1).

``b = 1e40`` or ``flow_rate = 1e308`` used to hang the compiled image count
(an unbounded ``while True`` holding the GIL, so neither Ctrl-C nor the
SIGALRM ``watchdog`` could stop it). Now every series loop is bounded and free
of Q, a huge ``b`` is the exact plug-flow limit (silo: no cosine term left;
hopper: the quasi-static limit ``v = Q/L(z)`` when its bound meets tol), and
what cannot be represented is a :class:`granflow.ParameterError` naming the
value and the allowed range.

The compiled kernels are exercised in a child process with a timeout: a
regression would hang inside numba, where the in-process watchdog cannot fire.
The in-process tests (pure-Python twins, hoppers, errors) run under the watchdog.
"""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest

import granflow
from granflow_kinematic import _series as S
from granflow_kinematic.solver import KinematicError, estimate_kinematic, solve_kinematic

L = 0.2
W = 0.016

#: Run in a child: the compiled kernels and whole solves at huge b and Q.
_CHILD = r"""
import json, math
import granflow
from granflow_kinematic import _kernels as K

out = {"images": [K.image_count_nb(1e-13, z, 0.2, b, 100000)
                  for b, z in [(1e40, 0.03), (1.7e308, 0.9), (1e30, 0.03), (5e-324, 1e-300),
                               (0.0039, 0.03)]],
       "terms": [list(K.cosine_terms_nb(1e-13, 0.03, 0.2, b, 0.016, 10**7))
                 for b in (1e40, 1.7e308)]}
s = granflow.scenes.choi2005()
for b in (1e30, 1e40, 1e300, 1.7e308):
    ds = granflow.solve(s, model="kinematic", b=b)
    out[repr(b)] = [ds.attrs["granflow_method"], float(ds.v.min()), float(ds.v.max()),
                    float(abs(ds.u).max()), ds.attrs["granflow_error_estimate"]]
for q in (1e308, 5e-324):
    try:  # the scene itself may refuse such a flow rate, else the backend does
        granflow.solve(s.replace(flow_rate=q), model="kinematic")
        out[repr(q)] = "no error"
    except (granflow.SceneError, granflow.ParameterError) as exc:
        out[repr(q)] = str(exc)
out["Q/L"] = s.flow_rate / s.geometry.width
import sys, tempfile
from granflow.cli import main
with tempfile.TemporaryDirectory() as tmp:  # the issue's command line
    out["cli"] = main(["run", "-m", "kinematic", "-p", "b=1e40", "-o", tmp, "-q"])
    out["cli_v"] = float(granflow.open_dataset(tmp + "/result.nc").v.max())
print(json.dumps(out))
"""


def test_huge_b_and_q_neither_hang_nor_give_nan_in_the_compiled_series() -> None:
    # the timeout is a hang guard for compiled code, not a speed requirement
    proc = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    # a spread of 1e20 m (or inf) needs more images than are ever worth it: the cap + 1
    assert out["images"][:3] == [100001, 100001, 100001]
    assert out["images"][3] == 1  # no spread at all (b z underflows): the first image is enough
    assert 1 <= out["images"][4] <= 10  # the paper's b: a few images, as before
    assert [n for n, _ in out["terms"]] == [0, 0]  # plug flow: no cosine term left
    assert all(0.0 <= t <= 1e-13 for _, t in out["terms"])
    plug = out["Q/L"]
    for b in ("1e+30", "1e+40", "1e+300", "1.7e+308"):
        method, vmin, vmax, umax, bound = out[b]
        assert method == "series"
        # every term is gone: v = Q/L to the reported tail bound (plus one rounding)
        assert abs(vmin - plug) <= (bound + 4e-16) * plug
        assert abs(vmax - plug) <= (bound + 4e-16) * plug
        assert umax <= (bound + 4e-16) * plug
    assert out["cli"] == 0
    assert abs(out["cli_v"] - plug) <= 1e-12 * plug
    for q in ("1e+308", "5e-324"):
        assert "flow_rate" in out[q] and q in out[q] and "\n" not in out[q], out[q]


# ---------------------------------------------------------- pure-Python twins
watched = pytest.mark.usefixtures("watchdog")


@watched
@pytest.mark.parametrize(("b", "z", "expected"), [(1e40, 0.03, S._MAX_IMAGES + 1),
                                                   (1.7e308, 0.9, S._MAX_IMAGES + 1),
                                                   (5e-324, 1e-300, 1)])
def test_image_count_is_bounded_whatever_b(b: float, z: float, expected: int) -> None:
    for q in (1e-4, 1e308, 5e-324):  # Q scales out of the count
        assert S.image_count(1e-13, z, L, q, b) == expected


@watched
def test_image_count_gives_up_at_its_cap() -> None:
    # a cap below the images the bound needs: "not worth it", not a longer search
    assert S.image_count(1e-13, 0.03, L, 1e-4, 10.0, max_images=3) == 4


@watched
@pytest.mark.parametrize("b", [1e40, 1e300, 1.7e308])
def test_cosine_terms_at_huge_b_are_none(b: float) -> None:
    N, tail = S.cosine_terms(1e-13, 0.03, L, 1e-4, b, W)
    assert N == 0 and 0.0 <= tail <= 1e-13 * 1e-4 / L
    assert S.cosine_tail(0, 0.03, L, 1e-4, b, W) <= 1e-13 * 1e-4 / L


@watched
def test_python_series_at_huge_b_is_plug_flow() -> None:
    x = np.linspace(-L / 2, L / 2, 33)
    z = np.array([0.0, 0.03, 0.3])
    psi, v, u, rows = S.silo_exact(x, z, 1e-4, 1e40, L, W, fast=False)
    assert [r.form for r in rows] == ["initial", "cosine", "cosine"]
    assert [r.terms for r in rows[1:]] == [0, 0]
    plug = 1e-4 / L
    np.testing.assert_allclose(v[1:], plug, rtol=4e-16)
    np.testing.assert_allclose(u[1:], 0.0, atol=4e-16 * plug)
    # psi = -Q/2 + Q (x + L/2)/L: a few roundings of Q/2
    np.testing.assert_allclose(psi[1:], np.broadcast_to(1e-4 * x / L, psi[1:].shape), rtol=0,
                               atol=4 * np.finfo(float).eps * 1e-4)


@watched
def test_no_spread_rows_are_the_orifice_data() -> None:
    # 4 b z underflows to 0: the exact solution there is the orifice box (to round-off)
    x = np.linspace(-L / 2, L / 2, 33)
    z = np.array([1e-300])
    for fast in (False, True):
        psi, v, _, rows = S.silo_exact(x, z, 1e-4, 5e-324, L, W, fast=fast)
        assert rows[0].form == "initial"
        ref = S.initial_data(x, 1e-4, W)
        np.testing.assert_array_equal(v[0], ref[1])  # the same function: identical
    assert S.free_wall_effect(1e-300, L, 1e-4, 5e-324, W, 0.0) == (0.0, 0.0)
    assert S.free_wall_effect(0.9, L, 1e-4, 1.7e308, W, 0.0) == (math.inf, 1.0)


# ------------------------------------------------------------------ hoppers
def _hopper(angle: float = 45.0, tol: float = 1e-3) -> granflow.Scene:
    return granflow.scenes.choi2005("hopper", angle=angle).replace(tol=tol)


def _plug_rows(ds) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    g = ds.attrs
    cot = 1.0 / math.tan(math.radians(g["scene_angle"]))
    z = ds.z.values
    lz = np.minimum(g["scene_width"], g["scene_orifice"] + 2.0 * z * cot)
    dlz = np.where(g["scene_orifice"] + 2.0 * z * cot < g["scene_width"], 2.0 * cot, 0.0)
    return lz, dlz


@watched
@pytest.mark.parametrize("angle", [30.0, 45.0, 60.0])
@pytest.mark.parametrize("tol", [1e-3, 1e-12])
def test_hopper_at_huge_b_is_the_quasi_static_plug_flow(angle: float, tol: float) -> None:
    scene = _hopper(angle, tol)
    ds = granflow.solve(scene, model="kinematic", b=1e40)
    assert ds.attrs["granflow_method"] == "plug"
    assert "quasi-static" in ds.attrs["granflow_method_reason"]
    bound = ds.attrs["granflow_error_estimate"]
    assert bound <= 0.5 * tol
    lz, dlz = _plug_rows(ds)
    q = scene.flow_rate
    v = ds.v.values
    x = ds.x.values[None, :]
    inside = np.abs(x) < 0.5 * lz[:, None]
    assert np.isnan(v[~inside & (np.abs(x) > 0.5 * lz[:, None])]).all()
    vr = (q / lz)[:, None] * np.ones_like(v)
    np.testing.assert_allclose(v[inside], vr[inside], rtol=4e-16)
    ur = -q * x * dlz[:, None] / lz[:, None] ** 2 * np.ones_like(v)
    np.testing.assert_allclose(ds.u.values[inside], ur[inside], rtol=0, atol=4e-16 * vr.max())
    psir = q * x / lz[:, None] * np.ones_like(v)
    np.testing.assert_allclose(ds.psi.values[inside], psir[inside], rtol=0, atol=4e-16 * q)


@watched
def test_plug_limit_agrees_with_the_pde_within_its_bound() -> None:
    # b = 2000 L: plug is chosen at tol 1e-3 (bound L cot/(3b) = 1.7e-4), the PDE still runs
    z = np.array([0.01, 0.03, 0.0873, 0.2])
    x = np.linspace(-L / 2, L / 2, 81)
    kw = {"L": L, "W": 0.018, "angle": 45.0, "Q": 1e-4, "b": 2000 * L, "z": z, "x": x,
          "tol": 1e-3}
    plug = solve_kinematic(**kw)
    pde = solve_kinematic(**{**kw, "method": "pde", "tol": 1e-6})
    assert plug.method == "plug" and pde.method == "pde"
    assert estimate_kinematic(**kw)[0] == "plug"
    err = np.nanmax(np.abs(plug.v - pde.v), axis=1) / np.nanmax(pde.v, axis=1)
    assert err.max() <= plug.error_estimate + pde.error_estimate
    # and the bound is not vacuous: the first-order deviation is half of it
    assert err.max() >= 0.25 * plug.error_estimate


@watched
@pytest.mark.parametrize(("kw", "match"), [
    ({"method": "pde"}, r"b = 1e\+40 m is out of range for the PDE path \(method 'pde'\): "
                        r"need b <= 1e\+06 L = 200000 m"),
    ({"angle": 45.0, "W": 0.018, "method": "pde"}, r"plug-flow limit \(method 'auto'\) meets "
                                                   r"tol = 0.001 from b >= 133 m"),
])
def test_pde_refuses_a_b_beyond_its_range(kw: dict, match: str) -> None:
    args = {"L": L, "W": W, "Q": 1e-4, "b": 1e40, "z": np.array([0.03]),
            "x": np.linspace(-L / 2, L / 2, 9), "tol": 1e-3, **kw}
    with pytest.raises(KinematicError, match=match):
        solve_kinematic(**args)


@watched
def test_tight_tol_hopper_between_the_pde_and_plug_ranges_is_a_clear_error() -> None:
    with pytest.raises(granflow.ParameterError, match=r"b = 10000000.0 m is out of range .*"
                       r"\(hoppers\).*meets tol = 1e-12 from b >= 1.33e\+11 m"):
        granflow.solve(_hopper(tol=1e-12), model="kinematic", b=1e7)


@watched
@pytest.mark.parametrize("q", [1e308, 1e120, 1e-120, 5e-324])
def test_flow_rate_out_of_the_represented_range(q: float) -> None:
    with pytest.raises(granflow.ParameterError, match=re.escape(f"flow_rate Q = {q!r} m^2/s") +
                       r" is out of "
                       r"range for this container: the speeds Q/L = .* and Q/W = .* m/s must lie "
                       r"within \[1e-100, 1e\+100\] m/s"):
        solve_kinematic(L=L, W=W, Q=q, b=0.004, z=np.array([0.03]),
                        x=np.linspace(-L / 2, L / 2, 9))
