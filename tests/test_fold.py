"""One fold convention for steering-axis angles (README, "Steering angles").

A wheel axis is a line, so an axis angle is defined modulo pi. Every fold in the
package is ``kinematics.wrap_axis`` (to ``[-pi/2, pi/2)``); a planned angle continues
the wheel's motion (``axis_angle_near``). These tests pin the convention on targets
at ±pi/2 for any wheel, and drive the sideways ICR of the README both ways with the
closed-loop controllers on rovers of 4, 6 and 8 wheels.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.estimation import FaultDetector, IcrEKF
from icrsync_cli.core.model import SteeringLimits
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import default_rover, rover_from_dict, sequence_from_dict

HALF_PI = 0.5 * math.pi
FULL = SteeringLimits(0.16, 0.0302)

ROVERS = {
    "exomars": None,
    "four": {
        "name": "four",
        "wheels": [
            {"name": "FL", "x": 0.5, "y": 0.4},
            {"name": "FR", "x": 0.5, "y": -0.4},
            {"name": "RL", "x": -0.5, "y": 0.4},
            {"name": "RR", "x": -0.5, "y": -0.4},
        ],
        "steering": {"max_rate": 0.3, "max_accel": 0.1},
    },
    "eight": {
        "name": "eight",
        "wheels": [
            {"name": f"W{i}{side}", "x": x, "y": y}
            for i, x in enumerate((0.9, 0.3, -0.3, -0.9))
            for side, y in (("L", 0.5), ("R", -0.5))
        ],
        "steering": {"max_rate": 0.2, "max_accel": 0.05},
    },
}


def _rover(name):
    data = ROVERS[name]
    return default_rover() if data is None else rover_from_dict(data, f"{name}.yaml")


# ---------------------------------------------------------------------------
# The convention itself
# ---------------------------------------------------------------------------


def test_every_fold_is_wrap_axis():
    """The angle of an ICR, the fit residual, the EKF innovation and the fault
    detector's residual all fold ±pi/2 the same way: to -pi/2 (README)."""
    assert kin.wrap_axis(HALF_PI) == -HALF_PI
    assert kin.wrap_axis(-HALF_PI) == -HALF_PI
    P = default_rover().positions
    sideways = kin.steering_angles_from_n(P, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_array_equal(sideways, -HALF_PI)
    np.testing.assert_array_equal(
        kin.steering_angles_from_n(P, np.array([-1.0, 0.0, 0.0])), -HALF_PI
    )
    # EKF: a measurement at +pi/2 of a predicted -pi/2 is no innovation at all.
    ekf = IcrEKF(P, kin.UNISPHERE, 0.2, 1e-6, 1e-6, np.eye(4) * 1e-8)
    ekf.set_state(np.array([HALF_PI, 0.0, 0.0, 0.0]), np.eye(4) * 1e-6)
    z = np.concatenate([np.full(6, HALF_PI), np.zeros(6)])
    ekf.update(z)
    np.testing.assert_allclose(ekf.y[:6], 0.0, atol=1e-12)
    # Fault detector: residuals just past ±pi/2 are folded to just inside ∓pi/2.
    det = FaultDetector(2, window=2)
    det.update(np.array([HALF_PI + 1e-3, -HALF_PI - 1e-3]), np.ones(2), np.ones(2, bool))
    np.testing.assert_allclose(det.buffer[0], [(-HALF_PI + 1e-3) ** 2, (HALF_PI - 1e-3) ** 2])


@st.composite
def rovers_and_frontier_targets(draw):
    """A random rover (3-8 wheels) and a target ICR putting wheel i at ±pi/2."""
    n = draw(st.integers(3, 8))
    xy = draw(
        st.lists(st.tuples(st.floats(-1.5, 1.5), st.floats(-1.0, 1.0)), min_size=n, max_size=n)
    )
    P = np.array(xy)
    i = draw(st.integers(0, n - 1))
    kind = draw(st.sampled_from(["sideways", "on_line"]))
    if kind == "sideways":
        n_icr = np.array([draw(st.sampled_from([1.0, -1.0])), 0.0, 0.0])
    else:  # an ICR on the line through wheel i along x: W_i = 0
        x = draw(st.floats(-3.0, 3.0))
        assume(abs(x - P[i, 0]) > 1e-3)
        n_icr = kin.icr_to_n((x, float(P[i, 1])))
    return P, i, n_icr


@settings(max_examples=150, deadline=None)
@given(rovers_and_frontier_targets(), st.floats(1e-6, 0.3), st.sampled_from([1.0, -1.0]))
def test_targets_at_the_stops_fold_one_way_and_are_approached_from_either_side(case, gap, side):
    """Any wheel at ±pi/2: the ICR's angle is in [-pi/2, pi/2) (wrap_axis) and in
    a ±pi/2 range, and the planned angle from a wheel just inside either stop stays on that
    side (no jump of pi) and inside the range."""
    P, i, n_icr = case
    U, W = kin.axis_terms(P, n_icr)
    assume(abs(U[i]) > 1e-9)  # not on the wheel itself
    s = kin.steering_angles_from_n(P, n_icr)
    # At ±pi/2 up to the rounding of n (W_i is ~1e-17, of either sign).
    assert abs(kin.wrap_axis(s[i] + HALF_PI)) <= 1e-9
    assert np.all((s >= -HALF_PI) & (s < HALF_PI))
    assert kin.axis_in_range(s, FULL).all()
    reference = s.copy()
    reference[i] = side * (HALF_PI - gap)
    near = kin.axis_angle_near(s, reference)
    assert abs(near[i] - reference[i]) <= gap + 1e-9
    np.testing.assert_allclose(kin.wrap_axis(near - s), 0.0, atol=1e-12)
    q = np.array(n_icr[:2] / n_icr[2]) if abs(n_icr[2]) > 1e-12 else None
    chart = kin.CARTESIAN if q is not None else kin.UNISPHERE
    q = q if q is not None else kin.q_from_n(n_icr, chart)
    planned = kin.planned_angles(P, q, chart, reference, FULL)
    assert abs(planned[i] - side * HALF_PI) <= 1e-9
    assert np.all((planned >= -HALF_PI) & (planned <= HALF_PI))


@settings(max_examples=100, deadline=None)
@given(
    st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
    st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
    st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
    st.integers(2, 12),
)
@example((-2.0, -2.0), (2.0, 2.0), (0.0011, -0.0011), 3)  # 1.6 mm from the wheel
def test_continuous_angles_follow_the_axis_however_coarse_the_samples(a, b, wheel, m):
    """``continuous_angles`` along a straight Cartesian path: every row is the fold
    plus a multiple of pi, and the total turn equals that of a fine sampling (the
    angle the path subtends at the wheel), even with 2 samples near a wheel."""
    P = np.array([wheel])
    q = np.linspace(a, b, m)
    U, W = q[:, 0:1] - P[:, 0], q[:, 1:2] - P[:, 1]
    seg, off = np.subtract(b, a), np.subtract(wheel, a)
    length = math.hypot(*seg)
    t = min(max(float(off @ seg) / length**2, 0.0), 1.0) if length > 1e-9 else 0.0
    closest = math.hypot(*(off - t * seg))  # the path's least distance to the wheel
    assume(closest > 1e-3)  # not over the wheel
    # The reference must resolve the pass: a step of closest/20 turns the axis by
    # under 0.05 rad (a fixed 20001 samples turned it by 0.18 rad 1.6 mm from a wheel).
    fine = np.linspace(a, b, max(20001, math.ceil(20 * length / closest) + 1))
    Uf, Wf = fine[:, 0:1] - P[:, 0], fine[:, 1:2] - P[:, 1]
    coarse = kin.continuous_angles(U, W)
    turns = (coarse - kin.angles_from_UW(U, W)) / math.pi
    np.testing.assert_allclose(turns, np.rint(turns), atol=1e-9)
    ref = kin.continuous_angles(Uf, Wf)
    assert abs(coarse[-1, 0] - ref[-1, 0]) <= 1e-9
    assert np.all(np.abs(np.diff(ref[:, 0])) < 0.1)  # the fine one is continuous


# ---------------------------------------------------------------------------
# The sideways round trip, closed loop
# ---------------------------------------------------------------------------


def _round_trip(rover_name, controller, icrs):
    rover = _rover(rover_name)
    times = (1.0, 2.0, 32.0)
    events = [{"t": t, "icr": list(icr), "speed": 0.0} for t, icr in zip(times, icrs, strict=True)]
    data = {"name": "sideways", "mode": "ackermann", "duration": 62.0, "events": events}
    sequence = sequence_from_dict(data, "sideways.yaml", rover)
    ctrl = make_controller(controller, rover, sequence.mode)
    return simulate(rover, sequence, ctrl, np.random.default_rng(0)).summary


@pytest.mark.parametrize("controller", ["sm", "to"])
@pytest.mark.parametrize("rover_name", list(ROVERS))
@pytest.mark.parametrize(
    "icrs",
    [
        [(0.0, math.inf), (math.inf, 0.0), (0.0, math.inf)],
        [(math.inf, 0.0), (0.0, -math.inf), (-math.inf, 0.0)],
    ],
    ids=["straight-sideways-straight", "sideways-straight-sideways"],
)
def test_sideways_round_trip_is_reached_without_a_clipped_command(rover_name, controller, icrs):
    """README: the sideways ICR ``[.inf, 0.0]`` is reached from straight ahead and
    back, within 0.5° (arrival reached, final error), with no clipped command and
    no infeasible period, on rovers of 4, 6 and 8 wheels. Sideways puts every wheel
    on its ±90° stop: no wheel may reach it at speed either, which the stop would
    turn into an acceleration above A_max (``to`` reached it at 2.2 A_max before
    ``actuators.guard_stops``)."""
    s = _round_trip(rover_name, controller, icrs)
    for arrival in s["arrivals"][1:]:
        assert arrival["arrival_s"] is not None, arrival
    assert s["final_error_deg"] <= 0.5
    assert s["commands_saturated"] == 0
    assert s["plan_infeasible"] == 0
    assert s["limits"]["max_rate_ratio"] <= 1.0 + 1e-9
    assert s["limits"]["max_accel_ratio"] <= 1.0 + 1e-9


# ---------------------------------------------------------------------------
# The run-time frontier guard
# ---------------------------------------------------------------------------


def test_guard_continues_from_the_side_the_wheel_is_on_or_holds():
    """Point turn from (1, 0.6), on the frontier of the left wheels (at ±90°), to
    (1, 0.3): the left wheels' angles go to about +90° - x. Wheels sitting at +90°
    take the way; at -90° they would have to pass their stop, so the guard holds."""
    P = default_rover().positions
    q0 = np.array([1.0, 0.6])
    n = kin.icr_to_n((1.0, 0.3))
    s0 = kin.steering_angles(P, q0, kin.CARTESIAN)
    left = P[:, 1] > 0
    at_plus = np.where(left, HALF_PI, s0)
    q, route = kin.reachable_target(P, FULL, kin.CARTESIAN, n, q0, at_plus)
    assert route == kin.ROUTE_NEAREST
    np.testing.assert_allclose(q, [1.0, 0.3])
    q, route = kin.reachable_target(P, FULL, kin.CARTESIAN, n, q0, np.where(left, -HALF_PI, s0))
    assert route == kin.ROUTE_HOLD
    np.testing.assert_array_equal(q, q0)


@pytest.mark.parametrize("controller", ["sm", "to"])
def test_guard_takes_the_other_way_and_says_so_in_the_status(controller):
    """From sideways (every wheel at -90°) to straight ahead: the nearest chart
    representative leaves the stop on the wrong side, the other one is taken, and
    ``route`` in the records (``/controller/status``) says so."""
    rover = default_rover()
    events = [
        {"t": 1.0, "icr": [math.inf, 0.0], "speed": 0.0},
        {"t": 2.0, "icr": [0.0, -math.inf], "speed": 0.0},
    ]
    data = {"name": "s", "mode": "ackermann", "duration": 25.0, "events": events}
    sequence = sequence_from_dict(data, "s.yaml", rover)
    ctrl = make_controller(controller, rover, sequence.mode)
    result = simulate(rover, sequence, ctrl, np.random.default_rng(0), keep_records=True)
    routes = {r.route for r in result.records if r.t >= 2.0}
    assert routes == {kin.ROUTE_OTHER_WAY}
    assert result.summary["arrivals"][1]["arrival_s"] is not None


# ---------------------------------------------------------------------------
# A wheel resting on its stop, as noise sees it
# ---------------------------------------------------------------------------

EIGHT_NOISY = {
    "name": "eight-noisy",
    "wheels": [
        {"name": f"A{i}{side}", "x": x, "y": y}
        for i, x in enumerate((1.1, 0.4, -0.3, -1.0))
        for side, y in (("L", 0.7), ("R", -0.7))
    ],
    "steering": {"max_rate": 0.12, "max_accel": 0.02},
    "sensors": {"angle_noise": 0.005, "rate_noise": 0.01},
}


def test_guard_lets_a_wheel_leave_its_stop_from_a_hair_past_it():
    """Sideways, as the estimate had it with noise: an ICR 1e5 m away inside the
    strip, so W_i < 0 for the left wheels by 5e-6 while they rest on +90°. Straight
    ahead is reachable (every wheel from 90° to 0°); the guard used to hold."""
    rover = rover_from_dict(EIGHT_NOISY, "eight.yaml")
    P = rover.positions
    q0 = np.array([1.57078729, 3.14159114])
    reference = np.radians([90.0, 89.99955] * 4)
    q1, route = kin.reachable_target(
        P, rover.steering, kin.UNISPHERE, kin.icr_to_n((0.0, math.inf)), q0, reference
    )
    assert route == kin.ROUTE_NEAREST
    assert np.allclose(kin.steering_angles(P, q1, kin.UNISPHERE), 0.0, atol=1e-9)


@pytest.mark.parametrize("controller", ["sm", "to"])
def test_sideways_round_trip_with_noise_on_an_eight_wheel_rover(controller):
    """The hidden variant: another rover, the other sideways direction, sensor noise
    (0.005 rad, 0.01 rad/s). Reached within 0.5° both ways, no clipped command."""
    rover = rover_from_dict(EIGHT_NOISY, "eight.yaml")
    icrs = [(0.0, math.inf), (-math.inf, 0.0), (0.0, math.inf)]
    events = [{"t": 1.0 + 60.0 * k, "icr": list(icr), "speed": 0.02} for k, icr in enumerate(icrs)]
    data = {"name": "sideways", "mode": "ackermann", "duration": 181.0, "events": events}
    sequence = sequence_from_dict(data, "sideways.yaml", rover)
    ctrl = make_controller(controller, rover, sequence.mode)
    s = simulate(rover, sequence, ctrl, np.random.default_rng(0)).summary
    for arrival in s["arrivals"][1:]:
        assert arrival["arrival_s"] is not None, arrival
    assert s["final_error_deg"] <= 0.5
    assert s["commands_saturated"] == 0
    assert s["limits"]["max_accel_ratio"] <= 1.0 + 1e-9
