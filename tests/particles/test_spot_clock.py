"""The spot clock: the discharge through the orifice is the imposed Q over any record.

The clock advances time by the grain flux through the band ``0 <= z <= 20 d``
above the orifice. Until 2026-12-21 it averaged the flux over the whole column;
while the random start compacts (area fraction 0.80 -> 0.82 over about 15 d of
plug fall) a column carries more flux the higher it is, so the discharge lagged
the imposed Q (by 9-10 % in the scene below).
"""

from __future__ import annotations

import math
import warnings

import granflow
from granflow import metrics
from granflow.numerics import particles as gp

D = 3e-3
Q = 3e-3


def _tall_narrow_silo() -> granflow.Scene:
    """16 d wide, 70 d tall, orifice 4 d: a tall column over the converging flow."""
    return granflow.Scene(granflow.Silo(16 * D, 4 * D, 70 * D), D, Q, observables=("tracks",))


def test_the_discharge_is_the_imposed_q_while_the_packing_compacts() -> None:
    # 0.4 s recorded after 0.02 s of warm-up (the plug falls 0.5 d of the 15 d the
    # compaction takes): the flux integral v dx of the rows 3-20 d (the converging
    # flow above the orifice) is the discharge. Measured (seeds 1, 2, 3): 0.988 +- 0.011,
    # 0.997 +- 0.010, 1.006 +- 0.008 of Q; with the former whole-column clock 0.912,
    # 0.897, 0.912 (+- 0.009), 8-11 standard errors low. Allowed: 3 standard errors
    # plus 1 % (the band's mean packing fraction sets J, the flowing grains' sets
    # integral v dx: 1.00 +- 0.01 at 4-24 d in the paper's silo with W = 12 mm).
    # (About 11-15 s of CPU.)
    scene = _tall_narrow_silo()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", granflow.GranflowWarning)  # not steady: by design
        ds = granflow.solve(scene, model="spot", warmup=0.02, duration=0.4, seed=2)
    assert ds.attrs["spot_steady_state"] == 0
    ens = granflow.tracks.ensemble_mean(granflow.tracks.to_field(ds))
    flow = metrics.flow_rate(ens.sel(z=slice(3 * D, 20 * D)))
    ratio = float(flow["Q"]) / Q
    err = float(flow["Q_err"]) / Q
    assert 0.0 < err < 0.03
    assert abs(ratio - 1.0) <= 3.0 * err + 0.01, (ratio, err)
    # the exits counted while recording: J t within 3 Poisson standard deviations
    a = ds.attrs
    expected = a["spot_grain_rate"] * float(ds["time"].values[-1])
    assert abs(a["spot_exits"] - expected) <= 3.0 * math.sqrt(expected)


def test_the_grain_rate_follows_the_packing_fraction_of_the_clock_band() -> None:
    # J = Q phi / (pi d_eff^2 / 4) with phi the band's packing fraction, re-measured
    # at every frame: the reported J and phi are the record's means, so they obey the
    # same (linear) relation; phi starts from the initial packing's.
    scene = granflow.Scene(granflow.Silo(12 * D, 4 * D, 40 * D), D, Q, observables=("tracks",))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", granflow.GranflowWarning)
        ds = granflow.solve(scene, model="spot", warmup=0.0, duration=0.04, seed=5,
                            polydispersity=0.0)
    a = ds.attrs
    J = gp.particle_rate(Q, a["spot_packing_fraction"], D)  # monodisperse: d_eff = d
    assert math.isclose(a["spot_grain_rate"], J, rel_tol=1e-12)
    assert 0.7 < a["spot_initial_packing_fraction"] < 0.9
    assert 0.7 < a["spot_packing_fraction"] < 0.9
