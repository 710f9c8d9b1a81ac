"""The planner's inputs are honest: each backend's estimate against what it does.

For the deterministic backends, the predicted error is not below the true one,
and every backend's predicted cost is a finite, positive number of seconds for
the scenes it can answer. The predicted cost against the *measured* wall time
depends on the CPU and its load, so it is checked by ``benchmarks/planner.py``
(a table and a figure), not here.
"""

from __future__ import annotations

import numpy as np
import pytest

import granflow

D = 3e-3
SMALL_SILO = granflow.Scene(granflow.Silo(30 * D, 6 * D, 60 * D), D, 2e-4, observables=("tracks",))

CASES = [
    ("kinematic", granflow.scenes.choi2005(), {}),
    ("kinematic", granflow.scenes.choi2005("hopper", angle=45, tol=1e-5), {}),
    ("nonlinear", granflow.scenes.choi2005(), {}),
    ("spot", SMALL_SILO, {"duration": 0.1, "warmup": 0.02, "seed": 1}),
    ("void", SMALL_SILO, {"duration": 0.5, "warmup": 0.1, "seed": 1}),
]


def test_predicted_error_is_not_below_the_true_error():
    silo = granflow.scenes.choi2005(tol=1e-4)
    est = granflow.models()["kinematic"].estimate(silo, b=None, method="pde", nx=None)
    pde = granflow.solve(silo, model="kinematic", method="pde")
    exact = granflow.solve(silo.replace(tol=1e-10), model="kinematic", method="series")
    true = float(np.max(np.abs(pde["v"] - exact["v"]).max("x") / exact["v"].max("x")))
    assert est.method == "pde"
    assert est.error >= true
    hopper = granflow.scenes.choi2005("hopper", angle=30, tol=1e-3)
    est = granflow.models()["kinematic"].estimate(hopper, b=None, method="auto", nx=None)
    coarse = granflow.solve(hopper, model="kinematic")
    fine = granflow.solve(hopper.replace(tol=1e-7), model="kinematic")
    true = float(np.nanmax(np.abs(coarse["v"] - fine["v"]).max("x") / fine["v"].max("x")))
    assert est.error >= true


@pytest.mark.parametrize(("model", "scene", "params"), CASES,
                         ids=[f"{m}-{s.geometry.kind}" for m, s, _ in CASES])
def test_predicted_cost_is_a_positive_number_of_seconds(model, scene, params):
    backend = granflow.models()[model]
    est = backend.estimate(scene, **backend.check_params(params))
    assert np.isfinite(est.seconds) and est.seconds > 0.0
    assert np.isfinite(est.error) and est.error >= 0.0
