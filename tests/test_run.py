"""End-to-end behaviour of the simulated runs on the paper's Table I sequences.

These are the foundation issue's acceptance criteria: SM keeps the wheels
synchronized within the actuator limits, NM does not, and the Ackermann sequence
crosses the ICR through infinity.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import load_sequence


def _run(path, controller, seed=0, **options):
    sequence, rover, _ = load_sequence(path)
    ctrl = make_controller(controller, rover, sequence.mode, **options)
    return simulate(rover, sequence, ctrl, np.random.default_rng(seed), keep_records=True)


@pytest.fixture(scope="module")
def runs(point_turn_file, ackermann_file):
    return {
        (name, ctrl): _run(path, ctrl)
        for name, path in (("point_turn", point_turn_file), ("ackermann", ackermann_file))
        for ctrl in ("sm", "nm")
    }


@pytest.mark.parametrize("sequence", ["point_turn", "ackermann"])
def test_sm_stays_synchronized_within_limits(runs, sequence):
    """Paper §II with docs/theory.md §4: SM's true steering RMSE (Fig. 9 metric) stays
    at or below 0.05° on average, no command is clipped by the actuator, the actual
    rates and accelerations never exceed Omega_max and A_max (Table II), and the run
    ends within 0.5° of the last target."""
    s = runs[(sequence, "sm")].summary
    assert s["steering_rmse_deg"]["mean"] <= 0.05
    assert s["commands_saturated"] == 0
    assert s["limits"]["max_rate_ratio"] <= 1.0 + 1e-9
    assert s["limits"]["max_accel_ratio"] <= 1.0 + 1e-9
    assert s["final_error_deg"] <= 0.5


def test_naive_method_is_far_less_synchronized_in_point_turn(runs):
    """Paper §IV, eq. 15: NM's mean RMSE on the point-turn sequence is at least ten
    times SM's."""
    sm = runs[("point_turn", "sm")].summary["steering_rmse_deg"]["mean"]
    nm = runs[("point_turn", "nm")].summary["steering_rmse_deg"]["mean"]
    assert nm >= 10.0 * sm
    assert nm > 0.5  # NM really is desynchronized, not just SM being perfect


def test_naive_method_still_reaches_its_targets(runs):
    """docs/theory.md §7: the braking cap makes NM stop on target instead of overshooting."""
    for sequence in ("point_turn", "ackermann"):
        assert runs[(sequence, "nm")].summary["final_error_deg"] <= 0.5


def test_ackermann_crosses_infinity_with_parallel_wheels(runs):
    """docs/theory.md §2 and paper Fig. 10: from ICR (0, +0.7) to (0, -0.7) the ICR passes
    through infinity with every wheel parallel, and never enters the rover strip
    |y| < 0.6 m."""
    records = [r for r in runs[("ackermann", "sm")].records if 20.0 <= r.t < 40.0]
    ys = []
    spreads = []
    for r in records:
        x, y = kin.n_to_xy(r.fit_n)
        if y is not None:
            ys.append(y)
            assert abs(y) > 0.6, f"fitted ICR entered the rover strip at t={r.t}: y={y}"
        spreads.append(float(np.ptp(r.actual_angle)))
    assert max(ys) > 0.6 and min(ys) < -0.6  # it went from the left side to the right
    # At the crossing all wheels point the same way (within one period's motion).
    assert min(spreads) < math.radians(1.0)
    # ...and they were far from parallel at the start of the segment.
    assert spreads[0] > math.radians(20.0)


def test_paper_saturation_variant_is_selectable_and_worse_in_ackermann(ackermann_file, runs):
    """docs/theory.md §4, the measured pitfall: the paper's scale-after-integrating rule
    lets the planned angles outrun the ramped drives in Ackermann mode (clipped
    commands, RMSE peaks); the polygon variant (default) does not."""
    paper = _run(ackermann_file, "sm", saturation="paper").summary
    polygon = runs[("ackermann", "sm")].summary
    assert paper["commands_saturated"] > 0 and polygon["commands_saturated"] == 0
    assert paper["steering_rmse_deg"]["max"] > 10 * polygon["steering_rmse_deg"]["max"]


def test_arrivals_and_lower_bounds(runs):
    """docs/theory.md §11: no arrival is faster than the rest-to-rest lower bound of a
    transition that starts from rest, and every event gets an entry."""
    for (sequence, _ctrl), result in runs.items():
        arrivals = result.summary["arrivals"]
        assert len(arrivals) == {"point_turn": 7, "ackermann": 11}[sequence]
        first = arrivals[1]  # starts from rest: the wheels wait aligned until then
        if first["arrival_s"] is not None:
            assert first["arrival_s"] >= first["lower_bound_s"] - 0.2


def test_same_seed_same_result_different_seed_different_noise(point_turn_file):
    """One explicit Generator drives all noise: equal seeds give equal runs."""
    import dataclasses

    from icrsync_cli.core.model import SensorNoise

    sequence, rover, _ = load_sequence(point_turn_file)
    rover = dataclasses.replace(rover, sensors=SensorNoise(0.0087, 0.005))
    short = dataclasses.replace(sequence, duration=20.0)

    def once(seed):
        ctrl = make_controller("nm", rover, sequence.mode)
        res = simulate(rover, short, ctrl, np.random.default_rng(seed), keep_records=True)
        return np.array([r.measured_angle for r in res.records])

    np.testing.assert_array_equal(once(3), once(3))
    assert not np.array_equal(once(3), once(4))
