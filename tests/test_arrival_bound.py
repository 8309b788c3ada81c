"""The per-wheel arrival bound from a moving state (core/bounds.py) against brute force.

The brute force is a linear program: piecewise-constant accelerations on a fine grid
over a horizon T, exact double-integrator steps, ``|a| <= A``, ``|v| <= Ω`` at every
grid point (between them v is linear), and the end state in the arrival set. The
closed form must be infeasible a little below it and feasible a little above it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from icrsync_cli.core.bounds import arrival_bounds, time_into_band, time_to_reach
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import rover_from_dict, sequence_from_dict
from icrsync_cli.report.reporting import arrival_ratios, run_table, too_short, unreached

STEPS = 300


def _reachable(T, d, v0, om, acc, band, eps, slack):
    """Whether some control on the grid reaches ``{|x - d| <= band, |v| <= eps}`` at T.

    ``slack`` widens the target set, to absorb the grid's resolution. A grid control
    is a continuous control, so "unreachable on the grid with no slack" does not
    prove unreachable; "reachable" with no slack proves reachable.
    """
    n = STEPS
    dt = T / n
    # v_k = v0 + dt * sum_{j<k} a_j ; x_n = v0 T + dt² sum_j (n - j - 1/2) a_j
    L = np.tril(np.ones((n, n))) * dt  # row k-1: v_k - v0
    xrow = dt * dt * (n - np.arange(n) - 0.5)
    A_ub = np.vstack([L, -L, xrow, -xrow, L[-1], -L[-1]])
    b_ub = np.concatenate(
        [
            np.full(n, om - v0),
            np.full(n, om + v0),
            [d + band + slack - v0 * T, -(d - band - slack) + v0 * T],
            [eps + slack - v0, eps + slack + v0],
        ]
    )
    res = linprog(np.zeros(n), A_ub=A_ub, b_ub=b_ub, bounds=[(-acc, acc)] * n, method="highs")
    return res.status == 0


@settings(max_examples=60, deadline=None)
@given(
    d=st.floats(-2.0, 2.0),
    v_frac=st.floats(-1.0, 1.0),
    om=st.floats(0.05, 0.5),
    acc=st.floats(0.02, 0.3),
    band=st.sampled_from([0.0, math.radians(0.5), 0.05]),
    eps_frac=st.sampled_from([0.0, 0.03, 0.2]),
)
# A subnormal distance: A d underflows to 0, which once gave t = 0 off the target.
@example(d=5e-324, v_frac=0.0, om=0.5, acc=0.25, band=0.0, eps_frac=0.0)
def test_closed_form_matches_a_time_optimal_lp(d, v_frac, om, acc, band, eps_frac):
    """Feasible on the grid 1% above the closed form (widened by the grid's
    resolution): the bound is that tight. Not feasible 1% below it, exactly: no
    grid control beats it (the continuous optimum is bang-bang, which the grid
    approximates from above, so this tests the bound where it matters)."""
    v0 = v_frac * om
    eps = eps_frac * om
    t = float(time_into_band(d, v0, om, acc, band, eps))
    assert t >= 0.0 and math.isfinite(t)
    if t == 0.0:
        assert abs(d) <= band and abs(v0) <= eps
        return
    assume(t > 0.05)
    grid = acc * (t / STEPS) ** 2  # position resolution of the grid
    lo = t * 0.99
    assert not _reachable(lo, d, v0, om, acc, band, eps, 0.0), (t, lo)
    hi = t * 1.01
    assert _reachable(hi, d, v0, om, acc, band, eps, 2 * grid), (t, hi)


@pytest.mark.parametrize("delta", [0.01, 0.3, 1.0, 3.0])
def test_from_rest_into_a_point_is_the_rest_to_rest_time(delta):
    """docs/theory.md §11 from rest, zero band: ``2 sqrt(d / A)`` or ``d / Ω + Ω / A``."""
    om, acc = 0.16, 0.0302
    want = 2 * math.sqrt(delta / acc) if delta <= om * om / acc else delta / om + om / acc
    assert float(time_into_band(delta, 0.0, om, acc, 0.0, 0.0)) == pytest.approx(want, rel=1e-12)


def test_moving_toward_the_target_is_faster_than_from_rest_and_away_slower():
    """The issue's case: a wheel already moving toward the target needs less than the
    rest-to-rest time (the old bound was beaten), one moving away more."""
    om, acc = 0.16, 0.0302
    rest = float(time_into_band(0.5, 0.0, om, acc, 0.0, 0.0))
    toward = float(time_into_band(0.5, 0.1, om, acc, 0.0, 0.0))
    away = float(time_into_band(0.5, -0.1, om, acc, 0.0, 0.0))
    assert toward < rest < away


def test_either_representative_and_the_stop():
    """A wheel at 80° whose target axis is -80°: the nearer representative (+100°)
    lies past the stop, so only -80° counts; at 0° both are allowed and the nearer
    one (the plain difference) is taken."""
    om, acc = 0.16, 0.0302
    lo, hi = -math.pi / 2, math.pi / 2
    a, g = math.radians(80), math.radians(-80)
    t = arrival_bounds(np.array([a]), np.zeros(1), np.array([g]), om, acc, lo, hi, 0.0, 0.0)
    assert float(t[0]) == pytest.approx(float(time_into_band(g - a, 0.0, om, acc, 0.0, 0.0)))
    t0 = arrival_bounds(np.array([0.0]), np.zeros(1), np.array([g]), om, acc, lo, hi, 0.0, 0.0)
    assert float(t0[0]) == pytest.approx(float(time_into_band(g, 0.0, om, acc, 0.0, 0.0)))


@settings(max_examples=60, deadline=None)
@given(
    d=st.floats(-2.0, 2.0),
    v_frac=st.floats(-1.0, 1.0),
    om=st.floats(0.05, 0.5),
    acc=st.floats(0.02, 0.3),
)
@example(d=0.0, v_frac=-0.5, om=0.16, acc=0.0302)  # inside a band already: 0, not 2|v|/A
@example(d=-0.0, v_frac=-0.5, om=0.16, acc=0.0302)
def test_time_to_reach_is_the_band_time_with_any_end_speed(d, v_frac, om, acc):
    """``time_to_reach`` (a stop, a fault) is ``time_into_band`` with rest rate Ω."""
    v0 = v_frac * om
    assert float(time_to_reach(d, v0, om, acc)) == pytest.approx(
        float(time_into_band(d, v0, om, acc, 0.0, om)), rel=1e-9, abs=1e-12
    )


# ---------------------------------------------------------------------------
# In the loop: no arrival beats its bound, and the counts add up
# ---------------------------------------------------------------------------


def _four_wheels(plant=None, noise=0.0):
    data = {
        "name": "four",
        "wheels": [
            {"name": "FL", "x": 0.5, "y": 0.4},
            {"name": "FR", "x": 0.5, "y": -0.4},
            {"name": "RL", "x": -0.5, "y": 0.4},
            {"name": "RR", "x": -0.5, "y": -0.4},
        ],
        "steering": {"max_rate": 0.3, "max_accel": 0.1},
        "sensors": {"angle_noise": noise, "rate_noise": noise},
    }
    if plant:
        data["plant"] = plant
    return rover_from_dict(data, "four.yaml")


@pytest.mark.parametrize("controller", ["sm", "nm", "to"])
@pytest.mark.parametrize(
    "plant, noise",
    [(None, 0.0), ({"max_rate_scale": 1.3, "max_accel_scale": [1.5, 1, 1, 0.8]}, 0.005)],
    ids=["ideal", "faster-plant-noise"],
)
def test_no_arrival_beats_its_bound_and_the_counts_add_up(controller, plant, noise):
    """Events that interrupt moving wheels (the bound from a moving state), on a
    4-wheel rover whose true units are faster than its datasheet, with noise."""
    rover = _four_wheels(plant, noise)
    icrs = [(0.0, 0.0), (1.5, 0.0), (-1.0, 0.2), (0.5, -0.2), (0.0, 0.0)]
    times = [1.0, 2.0, 6.0, 9.0, 25.0]
    events = [{"t": t, "icr": list(i), "speed": 0.0} for t, i in zip(times, icrs, strict=True)]
    data = {"name": "hops", "mode": "point_turn", "duration": 45.0, "events": events}
    sequence = sequence_from_dict(data, "hops.yaml", rover)
    ctrl = make_controller(controller, rover, sequence.mode)
    s = simulate(rover, sequence, ctrl, np.random.default_rng(3)).summary
    for a in s["arrivals"]:
        if a["arrival_s"] is not None:
            assert a["arrival_s"] >= a["lower_bound_s"] - 1e-6
    assert len(arrival_ratios(s)) + unreached(s) + too_short(s) == len(events)
    assert "= 5 events" in run_table(s)
