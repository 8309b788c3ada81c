"""Speed commands that track a planned angle path (``actuators.tracking_command``).

Eq. 9 alone lands on the next planned angle every period, but once the plan changes
the speed by more than half of what the drive can in a period (``ρ > 1/2``) its speed
error rings with the factor ``-ρ/(1-ρ)``: the steering RMSE of a noise-free sm run then
alternated between 0 and about 0.001° period by period. The loop is checked here on
the drive model itself (``actuators.ramp_profile``), and on the shipped sequences.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from icrsync_cli.core import actuators as act
from icrsync_cli.core.controllers import approach_limited
from icrsync_cli.core.model import SteeringLimits
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import load_sequence

LIMITS = SteeringLimits(max_rate=0.2, max_accel=0.05)
T = 0.2


def _track(command, rho, start_error=1e-4):
    """One wheel following a plan that decelerates at ``rho`` A_max from 0.19 rad/s to
    rest; returns the angle error to the plan after each period, rad."""
    a, r0 = rho * LIMITS.max_accel, 0.19
    periods = int(r0 / a / T) + 10

    def plan(t):
        t_stop = r0 / a
        t = min(t, t_stop)
        return r0 * t - 0.5 * a * t * t, r0 - a * t

    return _follow(command, plan, start_error, r0, periods)


def _follow(command, plan, angle, speed, periods):
    """One wheel from ``angle`` rad at ``speed`` rad/s following ``plan(t) -> (angle,
    rate)`` with ``command``; the angle error to the plan after each period, rad."""
    speed, errors = np.array([speed]), []
    for k in range(periods):
        _, rate_now = plan(k * T)
        nxt, rate_next = plan((k + 1) * T)
        delta = np.array([nxt - angle])
        cmd = command(delta, speed, np.array([rate_now]), np.array([rate_next]))
        speed, moved = act.ramp_profile(speed, cmd, LIMITS.max_accel, T)
        angle += float(moved[0])
        errors.append(angle - nxt)
    return np.array(errors)


def _eq9(delta, speed, _rate, _rate_next):
    return act.ramp_command(delta, speed, LIMITS, T)


def _tracking(delta, speed, rate, rate_next):
    return act.tracking_command(delta, speed, rate, rate_next, LIMITS, T)


def _misses(errors, floor=1e-6):
    """Periods, after the first six, that end off the plan by more than ``floor`` rad."""
    return int(np.count_nonzero(np.abs(errors[6:]) > floor))


@pytest.mark.parametrize("rho", [0.6, 0.8, 0.9])
def test_eq9_alone_misses_the_plan_again_and_again_beyond_half_the_acceleration(rho):
    """The failure this command removes: eq. 9 lands on the plan, but its speed error
    grows until a period cannot land, again and again while the plan brakes."""
    assert _misses(_track(_eq9, rho)) >= 3


@settings(max_examples=40, deadline=None)
@given(rho=st.floats(0.05, 0.9), start_error=st.floats(-2e-4, 2e-4))
def test_tracking_settles_on_the_plan_and_stays(rho, start_error):
    """From an angle error, the tracking command settles on the plan within six
    periods (deadbeat to first order) and stays there while the plan brakes; at
    most the period in which the plan stops (its deceleration ends at once) misses."""
    errors = _track(_tracking, rho, start_error=start_error)
    assert _misses(errors) <= 1, errors
    assert np.abs(errors[-5:]).max() < 1e-9, errors


def _catch_up(command, start_error, accel, periods=22):
    """A wheel ``start_error`` rad behind a plan that starts at 0.1 rad/s and changes
    speed at ``accel`` rad/s²; the angle error to the plan after each period, rad
    (positive: past the plan)."""

    def plan(t):
        return 0.1 * t + 0.5 * accel * t * t, 0.1 + accel * t

    return _follow(command, plan, -start_error, 0.1, periods)


def _braked(delta, speed, rate, rate_next):
    eq9 = act.ramp_command(delta, speed, LIMITS, T)
    return approach_limited(eq9, delta, speed, rate, rate_next, LIMITS, T)


@pytest.mark.parametrize("start_error", [0.005, 0.0175, 0.05])
@pytest.mark.parametrize("accel", [0.0, 0.02, -0.02])
def test_a_wheel_far_behind_its_plan_catches_up_without_overshoot(start_error, accel):
    """0.3° to 3° behind a cruising, accelerating or braking plan: eq. 9 alone ramps
    at full acceleration until it lands and then overshoots (0.0145 rad from 1°
    behind a cruising plan, 0.1 rad from 3° behind a braking one); limited to the
    braking speed it passes the plan by at most the ramp's own ripple within a period
    (``A_max T² / 8``), then stays on it."""
    errors = _catch_up(_braked, start_error, accel)
    assert errors.max() <= 0.125 * LIMITS.max_accel * T * T, errors
    assert np.abs(errors[-5:]).max() < 1e-9, errors
    if start_error >= 0.0175:
        assert _catch_up(_eq9, start_error, accel).max() > 3e-3


def test_braking_limit_leaves_a_wheel_on_its_plan_unchanged():
    """Within one period's ramp of the plan the command is eq. 9's own."""
    rng = np.random.default_rng(1)
    speed = rng.uniform(-0.15, 0.15, 200)
    rate = speed + rng.uniform(-0.005, 0.005, 200)
    rate_next = rate + rng.uniform(-0.005, 0.005, 200)
    error = rng.uniform(-0.49, 0.49, 200) * LIMITS.max_accel * T * T
    delta = error + 0.5 * (rate + rate_next) * T
    eq9 = act.ramp_command(delta, speed, LIMITS, T)
    assert np.array_equal(approach_limited(eq9, delta, speed, rate, rate_next, LIMITS, T), eq9)


def test_tracking_stays_within_the_reachable_speeds():
    rng = np.random.default_rng(0)
    speed = rng.uniform(-0.2, 0.2, 200)
    cmd = act.tracking_command(
        rng.uniform(-0.05, 0.05, 200), speed, rng.uniform(-0.2, 0.2, 200),
        rng.uniform(-0.2, 0.2, 200), LIMITS, T,
    )  # fmt: skip
    assert np.all(np.abs(cmd) <= LIMITS.max_rate)
    assert np.all(np.abs(cmd - speed) <= LIMITS.max_accel * T * (1 + 1e-12))


def _period2_amplitude_deg(sequence_path, controller="sm"):
    """Largest period-2 component of the RMSE trace over 4 s windows, deg."""
    sequence, rover, _ = load_sequence(sequence_path)
    ctrl = make_controller(controller, rover, sequence.mode)
    result = simulate(rover, sequence, ctrl, np.random.default_rng(0), keep_records=True)
    rmse = np.degrees([r.rmse for r in result.records])
    window = 20
    alternating = rmse * (-1.0) ** np.arange(rmse.size)
    return float(np.abs(np.convolve(alternating, np.ones(window) / window, "valid")).max())


def test_noise_free_sm_rmse_has_no_period_2_alternation(root):
    """Seed 0, no noise, the shipped point turn: eq. 9 alone gave a period-2 component
    of 0.0009° (0 and ~0.0014° in turn); the tracking command keeps it below
    0.0003°, a quarter of the 0.0012° alternation reported in the issue."""
    assert _period2_amplitude_deg(root / "sequences" / "point_turn.yaml") < 3e-4
