"""The mechanical-stop guard (``actuators.guard_stops``) and targets on a stop.

A target on a ±90° stop (every sideways ICR) was reached by ``to`` at the wheel's
speed: the stop took the rest of the rate in one period, 2.2 A_max on the ideal
plant. The guard caps the speed toward a stop to what the ramp can still land on it
from. These tests drive the ramp with arbitrary commands through the guard, with the
plant's own stop (``step_actuators``), where an unguarded command breaks the limit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from icrsync_cli.core.actuators import ActuatorState, guard_stops, step_actuators
from icrsync_cli.core.model import SteeringLimits
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import default_rover, rover_from_dict, sequence_from_dict

LIMITS = SteeringLimits(0.16, 0.0302)
T = 0.2
WHEELS = 6


def _follow(angle, rate, commands, margin=0.0, offset=0.0, guard=True):
    """Largest rate change per period, in A_max T, of units driven by ``commands``.

    The controller believes the angles are ``angle - offset`` (its estimate is off by
    ``offset`` away from the upper stop); the plant stops the units at their range.
    """
    state = ActuatorState(angle, rate, rate.copy())
    worst = 0.0
    for command in commands:
        if guard:
            command = guard_stops(
                command, state.angle - offset, state.profile_rate, LIMITS, T, margin
            )
        nxt = step_actuators(state, command, LIMITS, T)
        worst = max(worst, float(np.max(np.abs(nxt.rate - state.rate))) / (LIMITS.max_accel * T))
        state = nxt
    return worst


def _can_stop(angle, rate, slack=0.0):
    """The units can still brake to rest inside the range from here."""
    room_up = LIMITS.max_angle - angle - slack
    room_down = angle - LIMITS.min_angle - slack
    brake = rate * np.abs(rate) / (2.0 * LIMITS.max_accel)
    return bool(np.all(brake <= room_up - abs(rate).max() * T) & np.all(-brake <= room_down))


near_stop = hnp.arrays(float, WHEELS, elements=st.floats(1.50, 1.5707963))
rates = hnp.arrays(float, WHEELS, elements=st.floats(-0.16, 0.16))
command_runs = hnp.arrays(float, (40, WHEELS), elements=st.floats(-0.5, 0.5))


@settings(max_examples=100, deadline=None)
@given(angle=near_stop, rate=rates, commands=command_runs)
def test_no_command_drives_a_unit_into_its_stop_beyond_the_limits(angle, rate, commands):
    """From any state that can still stop in range, whatever is commanded, the guarded
    units never change rate by more than A_max T in a period, stops included."""
    assume(_can_stop(angle, rate))
    assert _follow(angle, rate, commands) <= 1.0 + 1e-9


@settings(max_examples=100, deadline=None)
@given(
    angle=near_stop,
    rate=rates,
    commands=command_runs,
    offset=st.floats(0.0, 3e-3),
)
def test_an_estimate_off_by_up_to_the_margin_still_meets_the_stop_within_the_limits(
    angle, rate, commands, offset
):
    """The controller's angle is ``offset`` short of the truth, toward the stop; with a
    margin of 3e-3 rad the guard still keeps every period within A_max T."""
    assume(_can_stop(angle, rate, slack=3e-3))
    assert _follow(angle, rate, commands, margin=3e-3, offset=offset) <= 1.0 + 1e-9


def test_the_properties_are_not_vacuous():
    """Without the guard the same check fails: a wheel 10 mrad from its stop at
    0.01 rad/s (it could still brake in 1.7 mrad), told to speed up toward it, meets
    the stop at several A_max."""
    angle = np.full(WHEELS, LIMITS.max_angle - 1e-2)
    rate = np.full(WHEELS, 0.01)
    assert _can_stop(angle, rate)
    commands = np.full((10, WHEELS), 0.16)
    assert _follow(angle, rate, commands, guard=False) > 2.0
    assert _follow(angle, rate, commands) <= 1.0 + 1e-9


@settings(max_examples=200, deadline=None)
@given(
    angle=hnp.arrays(float, WHEELS, elements=st.floats(-1.0, 1.0)),
    rate=rates,
    command=hnp.arrays(float, WHEELS, elements=st.floats(-0.5, 0.5)),
)
def test_far_from_the_stops_the_command_is_unchanged(angle, rate, command):
    """0.57 rad from a stop, beyond the 0.46 rad a unit at Omega_max needs to brake,
    nothing changes: the very same values (at 0.45 rad a fast unit is braked)."""
    out = guard_stops(command, angle, rate, LIMITS, T, 3e-3)
    assert np.array_equal(out, command)


def test_a_unit_creeps_onto_its_stop_from_an_uncertain_estimate():
    """At rest, believed within the margin of its stop, a unit may still move toward
    it at the creep speed (else it would stop a margin short of a target on the stop),
    and meeting the stop from that speed stays within the limits."""
    angle = np.full(WHEELS, LIMITS.max_angle - 1e-3)
    rate = np.zeros(WHEELS)
    out = guard_stops(np.full(WHEELS, 0.1), angle, rate, LIMITS, T, 5e-3)
    assert np.allclose(out, 0.5 * LIMITS.max_accel * T)
    assert _follow(angle, rate, np.full((20, WHEELS), 0.1), margin=5e-3) <= 0.5 + 1e-9


# ---------------------------------------------------------------------------
# Closed loop: targets on a stop and a hair past a frontier
# ---------------------------------------------------------------------------

THREE = {
    "name": "three",
    "wheels": [
        {"name": "F", "x": 0.7, "y": 0.0},
        {"name": "RL", "x": -0.4, "y": 0.5},
        {"name": "RR", "x": -0.4, "y": -0.5},
    ],
    "steering": {"max_rate": 0.2, "max_accel": 0.04},
}


def _run(rover, icrs, controller, speed=0.02, mode="ackermann"):
    events = [{"t": 1.0 + 25.0 * k, "icr": list(icr), "speed": speed} for k, icr in enumerate(icrs)]
    data = {"name": "stops", "mode": mode, "duration": 1.0 + 25.0 * len(icrs), "events": events}
    sequence = sequence_from_dict(data, "stops.yaml", rover)
    ctrl = make_controller(controller, rover, sequence.mode)
    return simulate(rover, sequence, ctrl, np.random.default_rng(0)).summary


@pytest.mark.parametrize("controller", ["sm", "to"])
@pytest.mark.parametrize(
    ("rover", "icrs"),
    [
        (None, [(0.0, math.inf), (1000.0, 0.0)]),
        (None, [(0.0, math.inf), (-800.0, 0.0), (0.0, math.inf)]),
        (THREE, [(0.0, math.inf), (math.inf, 0.0), (0.0, 2.0)]),
    ],
    ids=["exomars-1000m", "exomars-minus-800m-and-back", "three-sideways-turn"],
)
def test_targets_on_or_a_hair_past_a_stop_are_reached_within_the_limits(controller, rover, icrs):
    """ICR (±800..1000 m, 0) puts a wheel 0.6-0.75 mrad past its frontier, within the
    ON_STOP of the load check, which accepts it; ``to``'s planner used to refuse every
    path (a crossing by its stricter rule) and hold 90° off. Reached on the stop by
    both, within 0.5°, with no clipped command and no period above A_max."""
    r = default_rover() if rover is None else rover_from_dict(rover, "three.yaml")
    s = _run(r, icrs, controller)
    assert all(a["arrival_s"] is not None for a in s["arrivals"][1:]), s["arrivals"]
    assert s["final_error_deg"] <= 0.5
    assert s["commands_saturated"] == 0
    assert s["plan_infeasible"] == 0
    assert s["limits"]["max_accel_ratio"] <= 1.0 + 1e-9
