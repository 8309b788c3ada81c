"""Ramped steering units (paper §II-D, Fig. 7) and eq. 9 (docs/theory.md §6, §11, §12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from icrsync_cli.core import actuators as act
from icrsync_cli.core.model import SteeringLimits

#: Paper Table II: Omega_max 0.16 rad/s, A_max 0.0302 rad/s², range ±90°.
LIMITS = SteeringLimits(max_rate=0.16, max_accel=0.0302, min_angle=-1.5707963, max_angle=1.5707963)
OM, AM = LIMITS.max_rate, LIMITS.max_accel
#: Paper §II / docs/theory.md §12: 5 Hz controller.
T = 0.2


def state(angle, rate, profile_rate=None) -> act.ActuatorState:
    angle = np.atleast_1d(np.asarray(angle, float))
    rate = np.broadcast_to(np.asarray(rate, float), angle.shape).copy()
    profile = rate.copy() if profile_rate is None else np.asarray(profile_rate, float)
    return act.ActuatorState(angle=angle, rate=rate, profile_rate=profile)


def substepped(rate, target, accel, period, steps=100_000):
    """Reference: the same ramp integrated with ``steps`` trapezoidal sub-steps."""
    rate = np.asarray(rate, float).copy()
    target = np.asarray(target, float)
    dt = period / steps
    dv = accel * dt
    distance = np.zeros_like(rate)
    for _ in range(steps):
        new = rate + np.clip(target - rate, -dv, dv)
        distance += 0.5 * (rate + new) * dt
        rate = new
    return rate, distance


# Start speeds and commands (rad/s): speeding up, slowing down, reversing, holding, and
# commands beyond ±Omega_max.
STARTS = np.array([0.0, 0.05, 0.16, -0.16, 0.10, -0.08, 0.0, 0.12, -0.15, 0.02])
COMMANDS = np.array([0.16, 0.0, -0.16, 0.16, -0.10, 0.08, 5.0, -3.0, 0.40, 0.02])


@pytest.mark.parametrize("period", [0.2, 1.0, 5.0])
def test_ramp_profile_matches_fine_integration(period):
    """Paper Fig. 7 / docs/theory.md §6: the ramp is integrated exactly within a period.

    ``step_actuators`` clips commands beyond Omega_max before ramping, so the reference
    ramps toward the clipped command.
    """
    clipped = np.clip(COMMANDS, -OM, OM)
    ref_rate, ref_dist = substepped(STARTS, clipped, AM, period)
    end_rate, dist = act.ramp_profile(STARTS, clipped, AM, period)
    np.testing.assert_allclose(end_rate, ref_rate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dist, ref_dist, rtol=0, atol=1e-10)

    new = act.step_actuators(state(np.zeros(STARTS.size), STARTS), COMMANDS, LIMITS, period)
    np.testing.assert_allclose(new.angle, ref_dist, rtol=0, atol=1e-10)
    np.testing.assert_allclose(new.rate, ref_rate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(new.profile_rate, ref_rate, rtol=0, atol=1e-12)
    assert np.all(np.abs(new.rate) <= OM)


def test_ramp_profile_hand_values():
    """Paper Fig. 7: from rest toward Omega_max the speed rises by A_max T, s = A T²/2."""
    end, dist = act.ramp_profile(np.array([0.0]), np.array([OM]), AM, T)
    assert end[0] == pytest.approx(AM * T, rel=1e-14)
    assert dist[0] == pytest.approx(0.5 * AM * T * T, rel=1e-14)
    # Reversal from +Omega_max toward -Omega_max over 20 s: 10.6 s ramp then hold.
    end, dist = act.ramp_profile(np.array([OM]), np.array([-OM]), AM, 20.0)
    t_ramp = 2 * OM / AM
    assert end[0] == pytest.approx(-OM, rel=1e-14)
    assert dist[0] == pytest.approx(-OM * (20.0 - t_ramp), rel=1e-12)


def test_step_actuators_clips_commands_beyond_omega_max():
    """Paper Table II: a command beyond ±Omega_max is clipped by the unit."""
    period = 1.0
    start = state([0.0, 0.0], [0.15, -0.15])
    new = act.step_actuators(start, np.array([10.0, -10.0]), LIMITS, period)
    np.testing.assert_allclose(new.rate, [OM, -OM], atol=1e-15)
    # 0.331 s ramp at A_max from 0.15 to 0.16, then 0.669 s at 0.16.
    t_r = 0.01 / AM
    expected = 0.15 * t_r + 0.5 * AM * t_r**2 + OM * (period - t_r)
    np.testing.assert_allclose(new.angle, [expected, -expected], rtol=1e-12)


def test_step_actuators_range_stop():
    """§II (mechanical constraints): the angle stops at max/min_angle and the rate is 0."""
    start = state([LIMITS.max_angle - 1e-3, LIMITS.min_angle + 1e-3, 0.0], [OM, -OM, OM])
    new = act.step_actuators(start, np.array([OM, -OM, OM]), LIMITS, T)
    assert new.angle[0] == LIMITS.max_angle
    assert new.angle[1] == LIMITS.min_angle
    np.testing.assert_allclose(new.rate[:2], 0.0, atol=0)
    np.testing.assert_allclose(new.profile_rate[:2], 0.0, atol=0)
    assert new.angle[2] == pytest.approx(OM * T, rel=1e-14)
    assert new.rate[2] == pytest.approx(OM, rel=1e-14)


def test_step_actuators_mobility_blocked_and_slow():
    """Faults (paper §II, wheel blockage): mobility 0 keeps the angle, 0.3 scales motion."""
    start = state([0.2, 0.2, 0.2], [0.05, 0.05, 0.05])
    command = np.array([0.16, 0.16, 0.16])
    mobility = np.array([1.0, 0.0, 0.3])
    new = act.step_actuators(start, command, LIMITS, T, mobility=mobility)
    healthy_rate, healthy_dist = act.ramp_profile(start.profile_rate, command, AM, T)
    assert new.angle[1] == 0.2
    assert new.rate[1] == 0.0
    assert new.angle[0] == pytest.approx(0.2 + healthy_dist[0], rel=1e-14)
    assert new.angle[2] == pytest.approx(0.2 + 0.3 * healthy_dist[2], rel=1e-14)
    assert new.rate[2] == pytest.approx(0.3 * healthy_rate[2], rel=1e-14)
    # The profile generator keeps running: only the mechanism is slowed or blocked.
    np.testing.assert_allclose(new.profile_rate, healthy_rate, rtol=1e-14)


# ---------------------------------------------------------------------------
# eq. 9, either sign (docs/theory.md §6)
# ---------------------------------------------------------------------------


def covered(delta_s, omega_n, period=T):
    """Angle covered in one period by a unit at speed omega_n under the eq. 9 command."""
    delta_s, omega_n = np.atleast_1d(delta_s), np.atleast_1d(omega_n)
    cmd = act.ramp_command(delta_s, omega_n, LIMITS, period)
    new = act.step_actuators(state(np.zeros(delta_s.size), omega_n), cmd, LIMITS, period)
    return new.angle, cmd


def test_ramp_command_covers_delta_s_exactly():
    """eq. 9, docs/theory.md §6: the command covers Δs exactly in one period, either sign."""
    omega_n = np.array([0.0, 0.0, 0.05, 0.05, -0.05, -0.1, 0.1, 0.0, 0.12])
    excess = np.array([1e-4, -1e-4, 3e-4, -5e-4, 2e-4, -2e-4, 6e-4, 0.0, -6e-4])
    delta_s = omega_n * T + excess
    assert np.all(act.ramp_reachable(delta_s, omega_n, LIMITS, T))
    angle, cmd = covered(delta_s, omega_n)
    np.testing.assert_allclose(angle, delta_s, rtol=0, atol=1e-12)
    assert np.all(np.sign(cmd - omega_n)[excess != 0] == np.sign(excess[excess != 0]))
    assert cmd[7] == pytest.approx(omega_n[7], abs=1e-15)


def test_ramp_command_matches_paper_formula_for_positive_excess():
    """eq. 9 as printed (sigma = +1): ω_c = ω_n + A(T - sqrt(T² + 2(ω_n T - Δs)/A))."""
    omega_n = np.array([0.0, 0.03, -0.04, 0.1])
    delta_s = omega_n * T + np.array([1e-4, 3e-4, 5e-4, 2e-5])
    paper = omega_n + AM * (T - np.sqrt(T * T + 2 * (omega_n * T - delta_s) / AM))
    np.testing.assert_allclose(act.ramp_command(delta_s, omega_n, LIMITS, T), paper, rtol=1e-12)


def test_ramp_command_unreachable_ramps_for_the_whole_period():
    """docs/theory.md §6: when Δs cannot be reached, ω_c = ω_n + sigma A_max T (then clipped)."""
    omega_n = np.array([0.0, 0.0, 0.1, 0.155])
    delta_s = np.array([0.01, -0.01, 0.1, 0.2])
    assert not np.any(act.ramp_reachable(delta_s, omega_n, LIMITS, T))
    expected = np.clip(omega_n + np.sign(delta_s - omega_n * T) * AM * T, -OM, OM)
    np.testing.assert_allclose(act.ramp_command(delta_s, omega_n, LIMITS, T), expected, rtol=1e-14)


@settings(max_examples=200, deadline=None)
@given(
    delta_s=st.floats(-0.5, 0.5),
    omega_n=st.floats(-OM, OM),
    period=st.floats(0.01, 1.0),
)
def test_ramp_command_within_limits_property(delta_s, omega_n, period):
    """eq. 9 / docs/theory.md §6: |ω_c| <= Omega_max and |ω_c - ω_n| <= A_max T, any Δs."""
    cmd = act.ramp_command(np.array([delta_s]), np.array([omega_n]), LIMITS, period)[0]
    assert abs(cmd) <= OM
    assert abs(cmd - omega_n) <= AM * period * (1 + 1e-12) + 1e-15
    assert not act.command_infeasible(np.array([cmd]), np.array([omega_n]), LIMITS, period)[0]


@settings(max_examples=200, deadline=None)
@given(
    fraction=st.floats(-1.0, 1.0),
    omega_n=st.floats(-(OM - AM), OM - AM),
    period=st.floats(0.01, 1.0),
)
def test_ramp_command_exact_when_reachable_property(fraction, omega_n, period):
    """eq. 9 / docs/theory.md §6: reachable Δs is covered to 1e-12 in one period.

    Speeds are kept at least A_max·T (<= A_max) below Omega_max, so no command clips.
    """
    delta_s = omega_n * period + fraction * 0.5 * AM * period**2
    assert act.ramp_reachable(np.array([delta_s]), np.array([omega_n]), LIMITS, period)[0]
    cmd = act.ramp_command(np.array([delta_s]), np.array([omega_n]), LIMITS, period)
    new = act.step_actuators(state([0.0], [omega_n]), cmd, LIMITS, period)
    assert new.angle[0] == pytest.approx(delta_s, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    fraction=st.floats(-1.0, 1.0),
    omega_n=st.floats(-OM, OM),
    period=st.floats(0.01, 1.0),
)
def test_ramp_command_exact_whenever_reachable_property(fraction, omega_n, period):
    """eq. 9 / docs/theory.md §6: whenever ``ramp_reachable`` is true, Δs is covered exactly.

    Full speed range, so near ±Omega_max some Δs are not reachable. The slack
    ``1e-9 Omega_max T`` is the speed tolerance ``ramp_reachable`` documents.
    """
    delta_s = np.array([omega_n * period + fraction * 0.5 * AM * period**2])
    omega = np.array([omega_n])
    cmd = act.ramp_command(delta_s, omega, LIMITS, period)
    new = act.step_actuators(state([0.0], [omega_n]), cmd, LIMITS, period)
    miss = abs(new.angle[0] - delta_s[0])
    if act.ramp_reachable(delta_s, omega, LIMITS, period)[0]:
        assert miss <= 1e-12 + 1e-9 * OM * period
    else:
        assert abs(cmd[0]) == pytest.approx(OM, rel=1e-12)  # only the speed clip prevents it


def test_ramp_reachable_respects_omega_max():
    """eq. 9 / docs/theory.md §6 and paper Table II: "reachable" must hold under the speed clip.

    At ω_n = Omega_max a Δs above Omega_max·T cannot be covered in one period, but its
    excess 5e-4 rad is below A_max T²/2 = 6.04e-4 rad.
    """
    omega_n = np.array([OM, -OM])
    delta_s = np.array([OM * T + 5e-4, -OM * T - 5e-4])
    angle, _ = covered(delta_s, omega_n)
    reachable = act.ramp_reachable(delta_s, omega_n, LIMITS, T)
    exact = np.abs(angle - delta_s) <= 1e-12
    np.testing.assert_array_equal(reachable, exact)
    # Just below and just above the speed limit: a ramp from OM - A T/2 to OM (1 ± 1e-6).
    w0 = OM - 0.5 * AM * T
    peak = OM * np.array([1 - 1e-6, 1 + 1e-6])
    t_r = (peak - w0) / AM
    delta_s = w0 * T + AM * t_r * (T - 0.5 * t_r)
    omega_n = np.full(2, w0)
    angle, _ = covered(delta_s, omega_n)
    np.testing.assert_array_equal(act.ramp_reachable(delta_s, omega_n, LIMITS, T), [True, False])
    assert abs(angle[0] - delta_s[0]) <= 1e-12 < abs(angle[1] - delta_s[1])


# ---------------------------------------------------------------------------
# Lower bound of a transition (docs/theory.md §11, §12)
# ---------------------------------------------------------------------------


def test_rest_to_rest_time_hand_values():
    """docs/theory.md §11-12: FL turning 1.42 rad needs 1.42/0.16 + 0.16/0.0302 ≈ 14.2 s."""
    assert act.rest_to_rest_time(np.array([1.42]), LIMITS) == pytest.approx(
        1.42 / 0.16 + 0.16 / 0.0302, rel=1e-12
    )
    assert act.rest_to_rest_time(np.array([1.42]), LIMITS) == pytest.approx(14.2, abs=0.05)
    # Triangular: 0.3 rad < Omega²/A = 0.848 rad.
    assert act.rest_to_rest_time(np.array([0.3]), LIMITS) == pytest.approx(
        2 * math.sqrt(0.3 / 0.0302), rel=1e-12
    )
    # Both cases agree at the corner |Δs| = Omega²/A (2 Omega / A there).
    corner = OM * OM / AM
    for d in (corner * (1 - 1e-12), corner * (1 + 1e-12)):
        assert act.rest_to_rest_time(np.array([d]), LIMITS) == pytest.approx(2 * OM / AM, rel=1e-9)
    # The largest over the wheels, sign ignored.
    assert act.rest_to_rest_time(np.array([0.3, -1.42, 0.0]), LIMITS) == pytest.approx(
        1.42 / 0.16 + 0.16 / 0.0302, rel=1e-12
    )
    assert act.rest_to_rest_time(np.array([]), LIMITS) == 0.0


def bang_bang_arrival(delta: float, period: float = 0.005) -> tuple[float, float]:
    """Drive one unit with the time-optimal schedule; time it reaches Δs and stops."""
    d = abs(delta)
    sign = math.copysign(1.0, delta)
    # Full speed (or the triangular peak) until the braking point, then command 0.
    t_switch = d / OM if d > OM * OM / AM else math.sqrt(d / AM)
    s = state([0.0], [0.0])
    t = 0.0
    for _ in range(100_000):
        cmd = np.array([sign * OM if t + 0.5 * period < t_switch else 0.0])
        s = act.step_actuators(s, cmd, LIMITS, period)
        t += period
        if abs(s.angle[0] - delta) <= 1e-3 and abs(s.rate[0]) <= 1e-9:
            return t, float(s.angle[0])
    raise AssertionError("never arrived")


@pytest.mark.parametrize("delta", [0.3, -0.5, 1.42, -1.0])
def test_rest_to_rest_time_achieved_by_bang_bang(delta):
    """docs/theory.md §11: the bound is tight — a bang-bang drive arrives within 1% of it."""
    bound = act.rest_to_rest_time(np.array([delta]), LIMITS)
    t, angle = bang_bang_arrival(delta)
    assert angle == pytest.approx(delta, abs=1e-3)
    assert t == pytest.approx(bound, rel=0.01)


# ---------------------------------------------------------------------------
# Feasibility of commands (Table II limits)
# ---------------------------------------------------------------------------


def test_command_infeasible():
    """Paper Table II / docs/theory.md §4: too fast (> Omega_max) or too sharp (> A_max T)."""
    profile = np.array([0.0, 0.0, 0.1, 0.16, 0.0, -0.1, 0.1, 0.0])
    command = np.array(
        [
            0.0,  # hold
            AM * T,  # exactly the sharpest change
            0.1 - AM * T,  # exactly the sharpest change, down
            OM,  # at the speed limit
            0.17,  # too fast (and too sharp)
            -0.1 - 2 * AM * T,  # too sharp
            -0.1,  # too sharp: a reversal
            -OM * 1.001,  # too fast
        ]
    )
    flags = act.command_infeasible(command, profile, LIMITS, T)
    np.testing.assert_array_equal(flags, [False, False, False, False, True, True, True, True])
    # Too fast although the change is small.
    assert act.command_infeasible(np.array([0.1601]), np.array([0.16]), LIMITS, T)[0]
    # Too sharp although slow.
    assert act.command_infeasible(np.array([0.0061]), np.array([0.0]), LIMITS, T)[0]


def test_every_function_works_row_by_row_on_a_run_axis():
    """One implementation for one rover and for many: on (runs, N) arrays each
    function gives, row by row, exactly what it gives each run's (N,) arrays."""
    rng = np.random.default_rng(7)
    runs, n = 5, 6
    angle = rng.uniform(-1.6, 1.6, (runs, n))
    profile = rng.uniform(-OM, OM, (runs, n))
    command = rng.uniform(-2 * OM, 2 * OM, (runs, n))
    command[0, 0], command[1, 1] = np.nan, np.inf
    delta = rng.uniform(-0.05, 0.05, (runs, n))
    plan0, plan1 = rng.uniform(-OM, OM, (2, runs, n))
    mobility = rng.choice([0.0, 0.5, 1.0], (runs, n))
    batch = act.step_actuators(state(angle, profile, profile), command, LIMITS, T, mobility)
    calls = {
        "ramp_profile": lambda r: act.ramp_profile(profile[r], command[r], AM, T),
        "ramp_command": lambda r: act.ramp_command(delta[r], profile[r], LIMITS, T),
        "tracking_command": lambda r: act.tracking_command(
            delta[r], profile[r], plan0[r], plan1[r], LIMITS, T
        ),
        "command_infeasible": lambda r: act.command_infeasible(command[r], profile[r], LIMITS, T),
        "step_actuators": lambda r: act.step_actuators(
            state(angle[r], profile[r], profile[r]), command[r], LIMITS, T, mobility[r]
        ),
    }
    whole = {
        "ramp_profile": act.ramp_profile(profile, command, AM, T),
        "ramp_command": act.ramp_command(delta, profile, LIMITS, T),
        "tracking_command": act.tracking_command(delta, profile, plan0, plan1, LIMITS, T),
        "command_infeasible": act.command_infeasible(command, profile, LIMITS, T),
        "step_actuators": (batch.angle, batch.rate, batch.profile_rate),
    }
    for name, one in calls.items():
        for r in range(runs):
            got = one(r)
            got = (got.angle, got.rate, got.profile_rate) if name == "step_actuators" else got
            if isinstance(got, tuple):
                for a, b in zip(got, whole[name], strict=True):
                    np.testing.assert_array_equal(a, b[r], err_msg=name)
            else:
                np.testing.assert_array_equal(got, whole[name][r], err_msg=name)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    periods=st.integers(1, 40),
)
def test_drive_observer_predicts_what_a_healthy_drive_does(seed, periods):
    """The observer's prediction is the drive's own ramp (paper §II-D): with exact
    sensors and a healthy unit away from its stops it follows the drive exactly."""
    from icrsync_cli.core.estimation import DriveObserver

    rng = np.random.default_rng(seed)
    n = 4
    s = state(rng.uniform(-0.2, 0.2, n), 0.0)  # 40 periods at Ω_max stay off the stops
    observer = DriveObserver(s.angle, LIMITS, T, R=0.0)
    for _ in range(periods):
        command = rng.uniform(-2 * OM, 2 * OM, n)
        observer.predict(command)
        s = act.step_actuators(s, command, LIMITS, T)
        np.testing.assert_allclose(observer.angle, s.angle, rtol=0, atol=1e-15)
        np.testing.assert_allclose(observer.profile_rate, s.profile_rate, rtol=0, atol=1e-15)
