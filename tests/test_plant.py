"""The plant, the sensors and the metrics, each tested on its own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from icrsync_cli.core.metrics import Arrival, arrival_step, motion_peaks
from icrsync_cli.core.model import (
    Fault,
    Rover,
    SensorNoise,
    SteeringLimits,
    Wheel,
)
from icrsync_cli.core.plant import fault_effects, fault_schedule, plant_initial, plant_step
from icrsync_cli.core.sensors import measure

LIMITS = SteeringLimits(max_rate=0.1, max_accel=0.05)


def _rover(faults=()):
    wheels = tuple(
        Wheel(f"w{i}", x, y) for i, (x, y) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)])
    )
    return Rover("r", wheels, LIMITS, faults=faults)


def test_fault_effects_follow_each_window():
    """Blocked from t on, slow from t on (the smallest mobility wins), dropout in [t, until)."""
    rover = _rover(
        (
            Fault("w0", "blocked", 2.0),
            Fault("w0", "slow", 1.0, rate_scale=0.5),
            Fault("w1", "slow", 1.0, rate_scale=0.3),
            Fault("w2", "dropout", 1.0, until=3.0),
        )
    )
    schedule = fault_schedule(rover)
    mobility, sensed = fault_effects(schedule, 0.5)
    assert mobility.tolist() == [1, 1, 1, 1] and sensed.all()
    mobility, sensed = fault_effects(schedule, 1.0)
    assert mobility.tolist() == [0.5, 0.3, 1, 1] and sensed.tolist() == [True, True, False, True]
    mobility, sensed = fault_effects(schedule, 3.0)
    assert mobility.tolist() == [0.0, 0.3, 1, 1] and sensed.all()


def test_healthy_fault_arrays_cannot_be_modified():
    mobility, sensed = fault_effects(fault_schedule(_rover()), 0.0)
    with pytest.raises(ValueError, match="read-only"):
        mobility[0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        sensed[0] = False


def test_plant_ramps_at_the_limit_and_a_blocked_unit_stays():
    state = plant_initial(np.zeros(4))
    mobility = np.array([1.0, 0.0, 0.5, 1.0])
    T = 0.2
    after = plant_step(state, np.array([1.0, 1.0, 1.0, -1.0]), LIMITS, T, mobility)
    ramp = LIMITS.max_accel * T
    np.testing.assert_allclose(after.rate, [ramp, 0.0, 0.5 * ramp, -ramp])
    np.testing.assert_allclose(after.angle, [0.5 * ramp * T, 0.0, 0.25 * ramp * T, -0.5 * ramp * T])
    assert state.angle.tolist() == [0, 0, 0, 0]  # the old state is untouched


def test_sensors_draw_angle_then_rate_noise_from_the_one_generator():
    angle, rate = np.full(4, 0.2), np.full(4, -0.01)
    noise = SensorNoise(angle_noise=0.01, rate_noise=0.002)
    m = measure(
        1.5, angle, rate, np.array([True, False, True, True]), noise, np.random.default_rng(7)
    )
    draws = np.random.default_rng(7).standard_normal(8)
    expected_angle = angle + 0.01 * draws[:4]
    expected_rate = rate + 0.002 * draws[4:]
    assert m.t == 1.5
    assert math.isnan(m.angle[1]) and math.isnan(m.rate[1])
    np.testing.assert_allclose(m.angle[[0, 2, 3]], expected_angle[[0, 2, 3]])
    np.testing.assert_allclose(m.rate[[0, 2, 3]], expected_rate[[0, 2, 3]])


def test_motion_peaks_ignore_unhealthy_wheels():
    before, after = np.array([0.0, 0.0, 0.1]), np.array([0.02, 0.5, 0.1])
    healthy = np.array([True, False, True])
    rate, accel = motion_peaks(before, after, healthy, 0.2)
    assert rate == pytest.approx(0.1) and accel == pytest.approx(0.1)
    assert motion_peaks(before, after, np.zeros(3, dtype=bool), 0.2) == (0.0, 0.0)


def test_arrival_is_recorded_once_when_every_active_wheel_settles():
    goal = np.array([0.1, 0.2])
    a = Arrival(t=1.0, target_angles=goal, lower_bound_s=2.0, icr=(0.0, 0.0))
    active = np.array([True, False])
    a = arrival_step(
        a,
        rmse=0.0,
        saturated=True,
        angle=goal + [0.1, 0.0],
        rate=np.zeros(2),
        active=active,
        t_end=2.0,
    )
    assert math.isnan(a.arrival_s)
    # The inactive wheel's error does not hold the arrival back.
    a = arrival_step(
        a,
        rmse=0.0,
        saturated=False,
        angle=goal + [0.0, 1.0],
        rate=np.zeros(2),
        active=active,
        t_end=3.0,
    )
    assert a.arrival_s == pytest.approx(2.0)
    a = arrival_step(
        a, rmse=0.0, saturated=False, angle=goal, rate=np.zeros(2), active=active, t_end=4.0
    )
    assert a.arrival_s == pytest.approx(2.0) and a.periods == 3 and a.saturated == 1
