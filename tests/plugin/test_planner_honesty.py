"""The planner's inputs are honest: each backend's estimate against what it does.

Predicted cost within 5x of the measured wall time of the whole
``granflow.solve`` call (after JIT warm-up), and, for the deterministic
backends, a predicted error not below the true one.
"""

from __future__ import annotations

import time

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


def _best_of(n, call):  # type: ignore[no-untyped-def]
    best = np.inf
    for _ in range(n):
        t = time.perf_counter()
        out = call()
        best = min(best, time.perf_counter() - t)
    return best, out


@pytest.mark.parametrize(("model", "scene", "params"), CASES,
                         ids=[f"{m}-{s.geometry.kind}" for m, s, _ in CASES])
def test_predicted_cost_is_within_5x_of_the_measured(model, scene, params):
    backend = granflow.models()[model]
    granflow.solve(scene, model=model, **params)  # JIT warm-up
    # wall times: a load change between estimate and measurement is re-measured
    for _attempt in range(3):
        est = backend.estimate(scene, **backend.check_params(params))
        seconds, _ = _best_of(3, lambda: granflow.solve(scene, model=model, **params))
        if 0.2 <= est.seconds / seconds <= 5.0:
            break
    assert 0.2 <= est.seconds / seconds <= 5.0, (est.seconds, seconds)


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
