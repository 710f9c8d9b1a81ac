"""The ``dem`` backend without LAMMPS: listed as unavailable, one-line errors, lazy imports.

None of these tests needs LAMMPS: its absence is simulated by monkeypatching.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest

import granflow
from granflow import cli
from granflow.testing.conformance import ModelBackendConformance

D = 3e-3


def _scene() -> granflow.Scene:
    return granflow.Scene(granflow.Silo(16 * D, 4.5 * D, 40 * D), D, 1e-3,
                          window=(-8 * D, 8 * D, 0.0, 12 * D), observables=("tracks",))


@pytest.fixture
def no_lammps(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make ``lammps`` look uninstalled (``importlib.util.find_spec`` finds nothing)."""
    real = importlib.util.find_spec

    def find_spec(name: str, *args, **kwargs):  # type: ignore[no-untyped-def]
        if name == "lammps" or name.startswith("lammps."):
            return None
        return real(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


def test_dem_is_registered_through_its_entry_point() -> None:
    assert "dem" in granflow.models()
    backend = granflow.models()["dem"]
    assert type(backend).__module__ == "granflow_dem.model"


def test_models_lists_dem_unavailable_with_the_install_hint(
    no_lammps: None, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["models", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["dem"]["available"] is False
    assert "pip install granflow[dem]" in rows["dem"]["unavailable_reason"]
    assert cli.main(["models"]) == 0
    out = capsys.readouterr().out
    block = ("\n" + out).split("\ndem")[1].split("\n\n")[0]
    assert "unavailable" in block and "pip install granflow[dem]" in block


def test_solve_without_lammps_raises_one_line(no_lammps: None) -> None:
    with pytest.raises(granflow.ModelNotFoundError) as info:
        granflow.solve(_scene(), model="dem", seed=1)
    message = str(info.value.args[0])
    assert "\n" not in message
    assert "lammps" in message and "pip install granflow[dem]" in message


def test_missing_mpi_library_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    if importlib.util.find_spec("lammps") is None:
        pytest.skip("lammps not installed: the MPI check is not reached")
    import granflow_dem._lammps as L

    monkeypatch.setattr(L, "mpi_library", lambda: None)
    reason = granflow.models()["dem"].unavailable_reason()
    assert reason is not None and "libmpi.so.12" in reason and "granflow[dem]" in reason
    with pytest.raises(L.DemError, match="libmpi"):
        L.load_lammps()


def test_planner_never_needs_lammps(no_lammps: None) -> None:
    from granflow.plugin.planner import plan

    scene = _scene()
    choice = plan(scene)
    assert choice.model != "dem"


def test_import_and_listing_do_not_import_lammps() -> None:
    code = (
        "import sys, granflow\n"
        "models = granflow.models(); assert 'dem' in models\n"
        "models['dem'].unavailable_reason()\n"
        "from granflow.plugin.planner import plan\n"
        "assert 'lammps' not in sys.modules, 'lammps imported'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr


# -- parameter validation happens before LAMMPS is loaded -------------------------
@pytest.mark.parametrize(
    ("params", "name", "allowed"),
    [
        ({"polydispersity": 0.7}, "polydispersity", "<= 0.5"),
        ({"polydispersity": -0.1}, "polydispersity", ">= 0.0"),
        ({"k_n": -1.0}, "k_n", "> 0"),
        ({"k_t": -1.0}, "k_t", ">= 0.0"),
        ({"gamma_n": float("nan")}, "gamma_n", "finite"),
        ({"friction": 11.0}, "friction", "<= 10.0"),
        ({"wall_friction": -0.5}, "wall_friction", ">= 0.0"),
        ({"dt": 0.0}, "dt", "> 0"),
        ({"dt": 0.005}, "dt", "contact time"),
        ({"k_n": 1e9, "dt": 1e-4}, "dt", "contact time"),
        ({"settle": -1.0}, "settle", "> 0"),
        ({"duration": 0.0}, "duration", "> 0"),
        ({"duration": 1e-4}, "duration", "frame interval"),
        ({"warmup": -1.0}, "warmup", ">= 0.0"),
        ({"frame_rate": 1e6}, "frame_rate", "one frame per time step"),
        ({"runs": 0}, "runs", ">= 1"),
        ({"seed": -3}, "seed", ">= 0"),
        ({"seed": 1.5}, "seed", "integer"),
        ({"mpi_ranks": 4}, "mpi_ranks", "executable"),
        ({"mpi_ranks": 0}, "mpi_ranks", ">= 1"),
        ({"executable": 3}, "executable", "string"),
    ],
)
def test_bad_parameters_name_the_parameter_value_and_range(params, name, allowed) -> None:
    backend = granflow.models()["dem"]
    with pytest.raises(granflow.ParameterError) as info:
        backend.solve(_scene(), **params)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert name in message and allowed in message, message
    value = next(iter(params.values())) if name not in ("dt",) or "k_n" not in params else 1e-4
    assert repr(value) in message or str(value) in message, message


def test_too_narrow_or_too_low_containers_are_rejected() -> None:
    backend = granflow.models()["dem"]
    narrow = granflow.Scene(granflow.Silo(2.0 * D, 1.5 * D, 40 * D), D, 1e-3,
                            observables=("tracks",))
    with pytest.raises(granflow.ParameterError, match="largest grains"):
        backend.solve(narrow)
    low = granflow.Scene(granflow.Silo(16 * D, 4 * D, 4 * D), D, 1e-3, observables=("tracks",))
    with pytest.raises(granflow.ParameterError, match="no room to fill"):
        backend.solve(low)


def test_estimate_is_finite_and_grows_with_duration() -> None:
    backend = granflow.models()["dem"]
    scene = _scene()
    short = backend.estimate(scene, **backend.check_params({"duration": 0.05}))
    long = backend.estimate(scene, **backend.check_params({"duration": 0.5}))
    assert 0 < short.seconds < long.seconds
    assert long.error < short.error


class TestDemConformance(ModelBackendConformance):
    """The shared suite's cheap checks for dem (its solve check is slow: tests/models, -m slow)."""

    model_name = "dem"

    @pytest.mark.slow
    def test_solves_its_scenes_with_a_valid_result(  # type: ignore[override]
        self, backend, conformance_params
    ):
        super().test_solves_its_scenes_with_a_valid_result(backend, conformance_params)


@pytest.mark.parametrize("kind", ["silo", "hopper"])
def test_outside_check_knows_the_walls_and_the_orifice_edges(kind) -> None:
    import numpy as np

    from granflow_dem._fill import _reduced_container
    from granflow_dem._measure import count_outside

    geom = (granflow.Silo(16 * D, 6 * D, 26 * D) if kind == "silo"
            else granflow.Hopper(16 * D, 6 * D, 60.0, 26 * D))
    c = _reduced_container(granflow.Scene(geom, D, 1e-3))
    # (x, z) in d, radius 0.46 d; True: outside (overlaps a wall by more than 0.01 d)
    cases = [((0.0, 10.0), False), ((7.5, 20.0), False), ((7.6, 20.0), True),
             ((2.539, 0.042), False),  # in the orifice, just clear of its edge
             ((2.7, 0.1), True),  # overlaps the orifice edge
             ((3.3, 0.3), True),  # in the plate / funnel wall near its edge
             ((0.0, -0.5), False),  # leaving through the slit
             ((3.4, -0.3), True),  # inside the plate / under the funnel
             ((9.0, 20.0), True)]  # beyond the side wall
    for (x, z), outside in cases:
        got = count_outside(np.array([[x]]), np.array([[z]]), np.array([0.92]), c)
        assert got == int(outside), (kind, x, z)
