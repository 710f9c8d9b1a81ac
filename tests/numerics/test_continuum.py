"""granflow.numerics.continuum: the input check, start data, plug flow and dip test
shared by the kinematic and nonlinear backends (and both backends use them)."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

import granflow
from granflow.numerics import continuum as C
from granflow.numerics.grid import Geometry, make_grid

L, W, Q = 0.2, 0.016, 1e-4
Z = np.array([0.0, 0.03])
X = np.linspace(-0.1, 0.1, 11)


def _ok(**kw):
    args = dict(L=L, W=W, xc=0.0, angle=0.0, Q=Q, z=Z, x=X, tol=1e-3, max_nx=1024)
    args.update(kw)
    return C.check_channel(**args, error=granflow.ParameterError)


def test_check_channel_returns_the_validated_input() -> None:
    c = _ok(angle=None, max_nx=np.int64(512), z=[0.0, 0.01])
    assert (c.kind, c.angle, c.max_nx) == ("silo", 0.0, 512)
    assert c.z.dtype == float and c.z.flags.c_contiguous
    assert _ok(angle=45.0, W=0.018).kind == "hopper"
    assert _ok(angle=90.0, W=0.018).kind == "channel" and _ok(angle=30.0, W=L).kind == "channel"
    # an orifice below round-off of the positions is the point orifice
    assert _ok(W=1e-300).W == 0.0 and _ok(W=2e-17).W == 0.0


@pytest.mark.parametrize("kw, name", [
    (dict(L=0.0), "L"), (dict(W=0.3), "W"), (dict(W=-1e-3), "W"), (dict(xc=0.1), "xc"),
    (dict(angle=95.0), "angle"), (dict(Q=0.0), "Q"), (dict(Q=1e-200), "Q"),
    (dict(Q=1e120), "Q"), (dict(tol=1.0), "tol"), (dict(tol=1e-13), "tol"),
    (dict(max_nx="many"), "max_nx"), (dict(max_nx=100.5), "max_nx"),
    (dict(max_nx=float("nan")), "max_nx"), (dict(max_nx=32), "max_nx"),
    (dict(max_nx=None), "max_nx"), (dict(z=[]), "z"), (dict(z=[0.1, 0.0]), "z"),
    (dict(z=[-1.0]), "z"), (dict(x=[0.0, np.inf]), "x"), (dict(x="abc"), "x"),
    (dict(angle=30.0, xc=0.01), "xc"), (dict(angle=30.0, W=0.0), "W"),
])
def test_check_channel_names_the_bad_value(kw, name) -> None:
    class Mine(granflow.ParameterError):
        pass

    args = dict(L=L, W=W, xc=0.0, angle=0.0, Q=Q, z=Z, x=X, tol=1e-3, max_nx=1024)
    args.update(kw)
    with pytest.raises(Mine) as e:
        C.check_channel(**args, error=Mine)
    assert name in str(e.value)


@pytest.mark.parametrize("solver", ["kinematic", "nonlinear"])
@pytest.mark.parametrize("kw, name", [(dict(max_nx="many"), "max_nx"),
                                      (dict(max_nx=None), "max_nx"),
                                      (dict(Q=1e-4, W=1e-300, angle=30.0), "W"),
                                      (dict(Q=1e120), "Q")])
def test_both_solvers_refuse_the_same_input(solver, kw, name) -> None:
    """The nonlinear check let int(max_nx) errors and a 1e-300 hopper orifice through
    (TypeError, ZeroDivisionError); both now raise their ParameterError naming it."""
    args = dict(L=L, W=W, Q=Q, z=np.array([0.03]), x=X, tol=1e-2)
    args.update(kw)
    if solver == "kinematic":
        from granflow_kinematic.solver import solve_kinematic as solve
        args["b"] = 3.9e-3
    else:
        from granflow_nonlinear.solver import solve_nonlinear as solve
        args["b_star"] = 3.9e-3
    with pytest.raises(granflow.ParameterError) as e:
        solve(**args)
    assert isinstance(e.value, ValueError) and name in str(e.value)


def test_a_sub_round_off_orifice_is_a_point_orifice_in_both_solvers() -> None:
    """W = 2e-17 m: the kinematic solver returned v = 0 at z = 0 (a point orifice),
    the nonlinear one 5e12 m/s; both now treat it as the point orifice."""
    from granflow_kinematic.solver import solve_kinematic
    from granflow_nonlinear.solver import solve_nonlinear

    z = np.array([0.0, 0.03])
    k = solve_kinematic(L=L, W=2e-17, Q=Q, b=3.9e-3, z=z, x=X, tol=1e-3)
    n = solve_nonlinear(L=L, W=2e-17, Q=Q, b_star=3.9e-3, z=z, x=X, tol=1e-3)
    for s in (k, n):
        assert np.all(s.v[0] == 0.0) and np.nanmax(s.v) < 10 * Q / L
        assert np.array_equal(s.psi[0], 0.5 * Q * np.sign(X))


def test_orifice_profile_is_the_box_and_the_step() -> None:
    x = np.array([-0.1, -0.008, -0.004, 0.0, 0.008, 0.1])
    psi, v, u = C.orifice_profile(x, Q, W)
    assert np.array_equal(psi, np.clip(Q * x / W, -Q / 2, Q / 2))
    assert np.array_equal(v, [0.0, Q / (2 * W), Q / W, Q / W, Q / (2 * W), 0.0])
    assert np.all(u == 0.0)
    psi0, v0, _ = C.orifice_profile(x, Q, 0.0, xc=0.004)
    assert np.array_equal(psi0, 0.5 * Q * np.sign(x - 0.004)) and np.all(v0 == 0.0)


@pytest.mark.parametrize("g", [Geometry(0, L, W, 0.0, 3.9e-3, Q),
                               Geometry(0, L, W, 0.03, 3.9e-3, Q),
                               Geometry(1, L, 0.018, 0.0, 3.9e-3, Q, 1.0, 0.091)])
def test_initial_psi_on_the_mapped_nodes(g) -> None:
    eta = make_grid(g, 2)
    phi0 = C.initial_psi(eta, g)
    assert phi0[-1] == 0.5 * Q and phi0[0] == (0.0 if g.symmetric else -0.5 * Q)
    expect = (C.orifice_profile(eta * L, Q, g.W, g.xc)[0] if g.kind == 0 else Q * eta)
    assert np.allclose(phi0[1:-1], expect[1:-1], rtol=0, atol=1e-15 * Q)


def test_mirror_rows_is_odd() -> None:
    half = np.array([[0.0, 1.0, 2.0], [0.0, 0.5, 3.0]])
    full = C.mirror_rows(half, True)
    assert np.array_equal(full, [[-2.0, -1.0, 0.0, 1.0, 2.0], [-3.0, -0.5, 0.0, 0.5, 3.0]])
    same = C.mirror_rows(half, False)
    assert np.array_equal(same, half) and same is not half


def test_plug_channel() -> None:
    x = np.array([-0.02, -0.009, 0.0, 0.003, 0.009, 0.02])
    psi, v, u, xl, xr = C.plug_channel(x, np.array([0.01, 0.02]), Q, 0.018)
    assert np.all(np.isnan(psi[:, [0, -1]])) and np.all(np.isnan(v[:, [0, -1]]))
    assert np.all(psi[:, 1] == -Q / 2) and np.all(psi[:, 4] == Q / 2)
    assert np.allclose(v[:, 1:-1], Q / 0.018) and np.all(u[:, 1:-1] == 0.0)
    assert np.all(xl == -0.009) and np.all(xr == 0.009)


def test_psi_dip_is_the_dip_over_the_narrowest_cell_relative_to_max_v() -> None:
    eta = np.array([0.0, 0.1, 0.25, 0.5])
    Lz = np.array([0.2, 0.1])
    v = np.array([[1.0, 2.0], [4.0, np.nan]])
    got = C.psi_dip(np.array([-1e-6, -3e-6]), eta, Lz, v)
    assert got == pytest.approx(max(1e-6 / (0.1 * 0.2) / 2.0, 3e-6 / (0.1 * 0.1) / 4.0))
    assert C.psi_dip(np.array([0.0, 1e-9]), eta, Lz, v) == 0.0
    # a scalar applies to every row
    assert C.psi_dip(-1e-6, eta, Lz, v) == pytest.approx(1e-6 / (0.1 * 0.2) / 2.0)
    assert C.monotone_enough(0.1 * 1e-3, 1e-3) and not C.monotone_enough(1.01e-4, 1e-3)
    assert C.DIP_FRACTION == 0.1 and math.isfinite(C.SPEED_RANGE[1])


def test_importing_continuum_does_not_import_numba() -> None:
    code = "import granflow.numerics.continuum, sys; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_every_public_name_is_documented_and_typed() -> None:
    import inspect

    assert C.__doc__
    for name in C.__all__:
        obj = getattr(C, name)
        if callable(obj):
            assert obj.__doc__, name
            if inspect.isfunction(obj):
                ann = inspect.signature(obj)
                assert ann.return_annotation is not inspect.Signature.empty, name
