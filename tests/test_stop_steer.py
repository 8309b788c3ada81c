"""Stop-and-steer ``ss`` (core/stop_steer.py) and the distance-lost metric.

ss must steer within both steering limits per wheel, never roll a wheel while any
wheel steers, ramp its drives within the drive block's limits, and take each wheel's
own time-optimal time (docs/theory.md §11) for the steering itself. These are checked on the
plant's true state in the records, on the shipped rover and on 4- and 8-wheel rovers,
with sensor noise as well.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from icrsync_cli.core.actuators import command_infeasible, landing_command, rest_to_rest_time
from icrsync_cli.core.model import (
    ACKERMANN,
    POINT_TURN,
    DriveLimits,
    Event,
    Rover,
    SensorNoise,
    Sequence,
    SteeringLimits,
    Wheel,
)
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import default_rover, load_rover, load_sequence

ROVER = default_rover()
ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _rovers() -> list[Rover]:
    return [
        ROVER,
        load_rover(ROOT / "configs/four_wheel.yaml"),
        load_rover(ROOT / "configs/eight_wheel.yaml"),
    ]


def _run(rover: Rover, name: str, noise: float = 0.0, seed: int = 0):
    seq, _, _ = load_sequence(ROOT / "sequences" / name, rover_override=None)
    rover = replace(rover, sensors=SensorNoise(angle_noise=noise))
    controller = make_controller("ss", rover, seq.mode)
    result = simulate(rover, seq, controller, np.random.default_rng(seed), keep_records=True)
    return rover, seq, result


@functools.cache
def _case_run(rover_index: int, name: str):
    """``_run`` of one of CASES, made once: two tests read the same noise-free run (the
    records are only read)."""
    return _run(_rovers()[rover_index], name)


CASES = [
    (r, name)
    for r in range(3)
    for name in ("transitions_point_turn.yaml", "transitions_ackermann.yaml")
]


@pytest.mark.parametrize(("rover_index", "name"), CASES)
def test_ss_limits_and_no_rolling_while_steering(rover_index: int, name: str) -> None:
    """Per wheel: |rate| <= Omega_max, |Δrate| <= A_max T, no clipped command; every
    period in which any wheel's true angle or rate changes has zero drive speed; the
    drive stays within its own speed and acceleration limits."""
    rover, _, result = _case_run(rover_index, name)
    lim, T, drive = rover.steering, rover.controller.T, rover.drive
    previous_rate = np.zeros(rover.n_wheels)
    previous_angle = result.records[0].actual_angle
    previous_drive = np.zeros(rover.n_wheels)
    steered = 0
    for rec in result.records:
        assert np.all(np.abs(rec.actual_rate) <= lim.max_rate * (1 + 1e-12))
        assert np.all(np.abs(rec.actual_rate - previous_rate) <= lim.max_accel * T * (1 + 1e-9))
        assert not command_infeasible(rec.command_rate, previous_rate, lim, T).any()
        # Turning at all: any true angle change, or any rate above rounding residue
        # (a ramp to zero ends at ~1e-16 rad/s, which moves no angle).
        moving = np.any(np.abs(rec.actual_rate) > 1e-12) or np.any(np.abs(previous_rate) > 1e-12)
        moving = moving or np.any(rec.actual_angle != previous_angle)
        if moving:
            steered += 1
            assert np.all(rec.drive_speed == 0.0), f"a wheel rolls while steering at {rec.t}"
        assert np.all(np.abs(rec.drive_speed) <= drive.max_speed * (1 + 1e-9))
        assert np.all(np.abs(rec.drive_speed - previous_drive) <= drive.max_accel * T * (1 + 1e-9))
        previous_rate, previous_angle, previous_drive = (
            rec.actual_rate,
            rec.actual_angle,
            rec.drive_speed,
        )
    assert steered > 100  # it did steer
    assert result.summary["commands_saturated"] == 0
    assert result.summary["limits"]["max_rate_ratio"] <= 1.0 + 1e-12
    assert result.summary["drive_limits"]["max_accel_ratio"] <= 1.0 + 1e-9


@pytest.mark.parametrize(("rover_index", "name"), CASES)
def test_ss_steers_each_wheel_in_its_own_optimal_time(rover_index: int, name: str) -> None:
    """From the first period without drive to the last period of steering, every
    transition takes the per-wheel bound (docs/theory.md §11) rounded up to whole periods,
    plus at most two periods; and ends on target (well within 0.5°)."""
    rover, seq, result = _case_run(rover_index, name)
    T = rover.controller.T
    recs = result.records
    # A period steers when some wheel's true angle changed during it.
    angles = np.array([recs[0].actual_angle] + [r.actual_angle for r in recs])
    steering = np.any(np.diff(angles, axis=0) != 0.0, axis=1)
    starts = np.flatnonzero(steering[1:] & ~steering[:-1]) + 1
    ends = np.flatnonzero(steering[:-1] & ~steering[1:])
    assert (
        len(starts)
        == len(ends)
        == sum(1 for a, b in zip(seq.events, seq.events[1:], strict=False) if a.icr != b.icr)
    )
    for s, e in zip(starts, ends, strict=True):
        delta = recs[e].actual_angle - recs[s - 1].actual_angle if s else recs[e].actual_angle
        bound = rest_to_rest_time(delta, rover.steering)
        took = (e - s + 1) * T
        assert bound - 1e-9 <= took <= math.ceil(bound / T - 1e-9) * T + 2 * T + 1e-9
    assert result.summary["final_error_deg"] < 0.02


def test_ss_with_sensor_noise_keeps_the_rules() -> None:
    """Noisy angles (0.05°): still no rolling while steering, limits kept, on target."""
    rover, _, result = _run(ROVER, "transitions_ackermann.yaml", noise=math.radians(0.05), seed=3)
    prev = np.zeros(rover.n_wheels)
    for rec in result.records:
        if np.any(np.abs(rec.actual_rate) > 1e-12) or np.any(np.abs(prev) > 1e-12):
            assert np.all(rec.drive_speed == 0.0)
        prev = rec.actual_rate
    assert result.summary["commands_saturated"] == 0
    assert result.summary["final_error_deg"] < 0.5
    assert all(a["arrival_s"] is not None for a in result.summary["arrivals"])


@settings(max_examples=25, deadline=None)
@given(
    delta=hnp.arrays(float, 16, elements=st.floats(-3.0, 3.0)),
    rate=hnp.arrays(float, 16, elements=st.floats(-0.16, 0.16)),
)
def test_landing_command_is_feasible_and_lands(delta: np.ndarray, rate: np.ndarray) -> None:
    """Every command is feasible for the ramped unit; followed period after period
    from any start it stops on the target (no overshoot beyond a forced brake).

    ``landing_command`` is per wheel, so sixteen independent starts are followed at
    once (400 in all); a wheel that has landed is frozen, as if its own run had stopped
    there."""
    lim = SteeringLimits(0.16, 0.0302)
    T = 0.2
    from icrsync_cli.core.actuators import ramp_profile

    d, w = delta.copy(), rate.copy()
    moving = np.ones(d.shape, dtype=bool)
    for _ in range(400):
        c = landing_command(d, w, lim, T)
        assert not command_infeasible(c, w, lim, T)[moving].any()
        w_next, covered = ramp_profile(w, np.clip(c, -lim.max_rate, lim.max_rate), lim.max_accel, T)
        w = np.where(moving, w_next, w)
        d = np.where(moving, d - covered, d)
        moving &= ~((np.abs(d) < 1e-9) & (w == 0.0))
        if not moving.any():
            break
    assert np.all(np.abs(d) <= 1e-6), (delta, rate, d)


def _straight_run(controller: str, speed: float = 0.02):
    """Ackermann: straight, then one turn at t = 5 s, then straight again."""
    seq = Sequence(
        "lost",
        ACKERMANN,
        (
            Event(0.0, (0.0, math.inf), speed),
            Event(5.0, (0.0, 2.0), speed),
            Event(40.0, (0.0, math.inf), speed),
        ),
        80.0,
    )
    ctrl = make_controller(controller, ROVER, ACKERMANN)
    return simulate(ROVER, seq, ctrl, np.random.default_rng(0), keep_records=True)


def test_distance_lost_of_ss_is_its_standstill() -> None:
    """ss loses v times its steering time plus what its drive ramps lose: five ramps
    (start, stop, restart in the turn, stop, restart), each ``g v²/(2a)`` (within half a
    period at ``v``) where ``g``
    is the fastest wheel's speed over the centre's (the ramp limits that wheel), plus
    at most three periods of standing per transition (phase changes happen on period
    boundaries). sm, which drives on, loses (almost) nothing. Measured from the
    contact model's twist, not from the controller."""
    result = _straight_run("ss")
    v, a, T = 0.02, ROVER.drive.max_accel, ROVER.controller.T
    recs = result.records
    angles = np.array([recs[0].actual_angle] + [r.actual_angle for r in recs])
    steer_time = np.any(np.diff(angles, axis=0) != 0.0, axis=1).sum() * T
    P = ROVER.positions
    g_turn = float(np.max(np.hypot(P[:, 0] - 0.0, P[:, 1] - 2.0))) / 2.0
    ramps = (3 + 2 * g_turn) * v * v / (2 * a)
    lost = result.summary["distance_lost_m"]
    # A ramp in whole periods loses its continuous value to within half a period.
    low = v * steer_time + ramps - 5 * v * T / 2
    assert low - 1e-9 <= lost <= v * steer_time + ramps + 2 * 3 * v * T
    sm = _straight_run("sm").summary
    assert abs(sm["distance_lost_m"]) < 0.02 * sm["distance_commanded_m"]
    assert result.summary["distance_commanded_m"] == pytest.approx(sm["distance_commanded_m"])


def test_rolling_rmse_is_zero_for_ss_but_total_rmse_is_not() -> None:
    """ss's steering RMSE is large while it stands and steers, zero while it rolls."""
    s = _straight_run("ss").summary
    assert s["steering_rmse_deg"]["max"] > 1.0
    assert s["steering_rmse_rolling_deg"] < 1e-6


def test_drive_block_limits_ss_speed() -> None:
    """A slow drive block caps ss's speed (and so costs distance); sm ignores it."""
    slow = replace(ROVER, drive=DriveLimits(max_speed=0.01, max_accel=0.01))
    seq = Sequence("cap", ACKERMANN, (Event(0.0, (0.0, math.inf), 0.02),), 20.0)
    res = simulate(slow, seq, make_controller("ss", slow, ACKERMANN), np.random.default_rng(0))
    assert res.summary["drive_limits"]["max_speed_ratio"] <= 1.0 + 1e-9
    assert res.summary["distance_lost_m"] > 0.09  # at most 0.01 of the 0.02 m/s


def test_ss_point_turn_rover_of_four_wheels_by_hand() -> None:
    """A hand-made square 4-wheel rover: ss still lands every wheel on target."""
    rover = Rover(
        "square",
        tuple(
            Wheel(n, x, y)
            for n, x, y in [("a", 0.5, 0.5), ("b", 0.5, -0.5), ("c", -0.5, 0.5), ("d", -0.5, -0.5)]
        ),
        SteeringLimits(0.2, 0.05),
    )
    seq = Sequence(
        "sq", POINT_TURN, (Event(0.0, (0.0, 0.0), 0.0), Event(1.0, (0.3, 0.1), 0.02)), 30.0
    )
    res = simulate(rover, seq, make_controller("ss", rover, POINT_TURN), np.random.default_rng(0))
    assert res.summary["final_error_deg"] < 0.02
    assert res.summary["commands_saturated"] == 0
