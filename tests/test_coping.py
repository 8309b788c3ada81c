"""Coping with an imperfect plant (core/coping.py): what is learned, and that it works.

The controllers are built from the declared rover only (tests/test_plant.py checks
that no plant number reaches them); here the plant differs from the declaration and
the claims are ones a controller relying on the declaration would fail.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from icrsync_cli.core.coping import (
    CopingOptions,
    achieved_limits,
    identify,
    initial_identification,
    predicted_state,
)
from icrsync_cli.core.model import Plant, SteeringLimits
from icrsync_cli.core.plant import plant_initial, plant_model, plant_step
from icrsync_cli.inputs.config import default_rover

ROVER = default_rover()
LIMITS = ROVER.steering
T = ROVER.controller.T
OPTIONS = CopingOptions()


def _drive(
    plant: Plant,
    periods: int = 400,
    seed: int = 0,
    rate_noise: float = 0.0,
    options: CopingOptions = OPTIONS,
):
    """Drive the true plant with bang-bang-like commands; run the identification."""
    rover = replace(ROVER, plant=plant)
    model = plant_model(rover)
    rng = np.random.default_rng(seed)
    n = rover.n_wheels
    state = plant_initial(np.zeros(n), model)
    ident = initial_identification(n, options)
    history = np.zeros((options.max_delay + 1, n))
    previous = np.zeros(n)
    limits = LIMITS
    for k in range(periods):
        measured = state.rate + rate_noise * rng.standard_normal(n)
        ident = identify(ident, history, previous, measured, limits, T, options)
        previous = measured
        # Square waves of random period, then long ones that reach top speed; amplitude
        # up to twice Omega_max.
        phase = (k // 80) % 2 if k >= 200 else (k // rng.integers(8, 20)) % 2
        command = (1.0 if phase else -1.0) * rng.uniform(0.3, 2.0, n) * LIMITS.max_rate
        history = np.concatenate([history[1:], command[None, :]])
        state = plant_step(model, state, command, T, np.ones(n))
    return ident


@pytest.mark.parametrize("delay", [0, 1, 2, 3])
def test_identification_finds_the_delay(delay):
    assert _drive(Plant(delay=delay)).delay == delay


@pytest.mark.parametrize("plant", [Plant(lag=0.1), Plant(backlash=0.0035), Plant(lag=0.05)])
def test_lag_and_backlash_are_not_taken_for_a_delay(plant):
    assert _drive(plant).delay == 0


@pytest.mark.parametrize(
    "plant",
    [
        Plant(max_accel_scale=(0.8, 1, 1, 1, 1, 0.8)),
        Plant(max_rate_scale=0.9, max_accel_scale=0.7),
        Plant(max_rate_scale=(1, 1, 0.75, 1, 1, 1), delay=1),
    ],
)
def test_achieved_limits_are_the_slowest_wheels(plant):
    ident = _drive(plant)
    got = achieved_limits(ident, LIMITS, OPTIONS)
    true = plant_model(replace(ROVER, plant=plant))
    assert got.max_accel == pytest.approx(true.max_accel.min(), rel=1e-6)
    assert got.max_rate == pytest.approx(true.max_rate.min(), rel=1e-6)


def test_achieved_limits_never_exceed_the_declared_ones():
    """A faster plant than declared is not exploited: the declaration stays the cap."""
    ident = _drive(Plant(max_rate_scale=1.5, max_accel_scale=1.5))
    assert achieved_limits(ident, LIMITS, OPTIONS) == LIMITS


def test_a_lagging_rate_loop_is_not_a_lower_limit():
    """Lag slows the start of every ramp; the largest achieved rate change still finds
    the unit's limit, so a lagging unit is not planned as a weaker one."""
    got = achieved_limits(_drive(Plant(lag=0.1)), LIMITS, OPTIONS)
    assert got.max_accel >= (1.0 - OPTIONS.change) * LIMITS.max_accel


def test_smith_prediction_is_the_future_of_a_delayed_plant():
    """Carried through the commands in flight, the measured state is where the plant
    will be when they have acted (a declared-as-true plant, delay 2)."""
    plant = Plant(delay=2)
    model = plant_model(replace(ROVER, plant=plant))
    n = ROVER.n_wheels
    rng = np.random.default_rng(4)
    state = plant_initial(rng.uniform(-0.5, 0.5, n), model)
    sent = []
    for _ in range(6):
        command = rng.uniform(-0.2, 0.2, n)
        sent.append(command)
        state = plant_step(model, state, command, T, np.ones(n))
    pending = np.array(sent[-2:])
    angle, rate = predicted_state(state.angle, state.rate, pending, LIMITS, T)
    for _ in range(2):
        state = plant_step(model, state, np.zeros(n), T, np.ones(n))
    np.testing.assert_allclose(angle, state.angle, atol=1e-15)
    np.testing.assert_allclose(rate, state.units.profile_rate, atol=1e-15)
    # Nothing in flight: the measurement itself.
    same = predicted_state(state.angle, state.rate, np.zeros((0, n)), LIMITS, T)
    assert same[0] is state.angle and same[1] is state.rate


def test_declared_limits_type_is_kept():
    got = achieved_limits(initial_identification(6, OPTIONS), LIMITS, OPTIONS)
    assert isinstance(got, SteeringLimits) and got == LIMITS


def _steady(plant: Plant, command: float, periods: int, options: CopingOptions):
    """Command every wheel ``command`` rad/s for ``periods``; the identification, and
    the first period at which the slowest wheel held its top speed."""
    model = plant_model(replace(ROVER, plant=plant))
    n = ROVER.n_wheels
    state = plant_initial(np.zeros(n), model)
    ident = initial_identification(n, options)
    history = np.zeros((options.max_delay + 1, n))
    previous, held = np.zeros(n), None
    for k in range(periods):
        ident = identify(ident, history, previous, state.rate, LIMITS, T, options)
        if held is None and state.rate.min() >= model.max_rate.min() - 1e-12:
            held = k
        previous = state.rate
        history = np.concatenate([history[1:], np.full((1, n), command)])
        state = plant_step(model, state, np.full(n, command), T, np.ones(n))
    return ident, held


def test_a_slow_wheel_is_found_within_a_few_periods_at_its_top_speed():
    """Noise free, a wheel that holds a speed below its command is known
    ``min_rate_samples`` periods after the one in which it reached that speed (whose
    rate change is still the ramp's), even when the command
    is only 3.6% above it: each period there costs synchronization. The rule of a
    noisy sensor (5% above, five samples) never sees this wheel."""
    plant = Plant(max_rate_scale=(1, 1, 0.84, 1, 1, 1))
    command = 0.87 * LIMITS.max_rate
    ident, held = _steady(plant, command, 60, OPTIONS)
    assert held is not None
    early, _ = _steady(plant, command, held + 1 + OPTIONS.min_rate_samples, OPTIONS)
    slow = 0.84 * LIMITS.max_rate
    assert achieved_limits(early, LIMITS, OPTIONS).max_rate == pytest.approx(slow)
    before, _ = _steady(plant, command, held + OPTIONS.min_rate_samples, OPTIONS)
    assert achieved_limits(before, LIMITS, OPTIONS).max_rate == LIMITS.max_rate
    cautious = replace(OPTIONS, capped_margin=OPTIONS.saturated_margin, min_rate_samples=5)
    late, _ = _steady(plant, command, 60, cautious)
    assert achieved_limits(late, LIMITS, cautious).max_rate == LIMITS.max_rate


def test_a_noisy_rate_sensor_uses_the_cautious_top_speed_rule():
    """With a declared rate noise a noisy speed below the command is common. In the
    closed loop on the ideal plant (the tests' four-wheel rover, the README's noise,
    seed 1, the Ackermann transitions) the noise-free rule (2%, two samples) finds a
    top speed the plant does not have, 0.06 rad/s of 0.2, and the run peaks at 1.35°;
    the rule ``make_controller`` takes with a declared rate noise
    (``CopingOptions.for_rate_noise``: ``saturated_margin``, ``min_samples``) keeps
    the declared limits and peaks at 0.02°."""
    from pathlib import Path

    from icrsync_cli.core.coping import Coping
    from icrsync_cli.core.model import SensorNoise
    from icrsync_cli.core.registry import make_controller
    from icrsync_cli.core.simulation import simulate
    from icrsync_cli.inputs.config import load_sequence

    root = Path(__file__).resolve().parent
    seq, rover, _ = load_sequence(
        root.parent / "sequences" / "transitions_ackermann.yaml",
        rover_override=root / "rovers" / "four_wheel.yaml",
    )
    rover = replace(rover, sensors=SensorNoise(angle_noise=0.0087, rate_noise=0.005))
    cautious = make_controller("sm", rover, seq.mode)
    assert cautious.options.min_rate_samples == OPTIONS.min_samples
    eager = Coping(cautious.inner, rover.steering, rover.controller.T, CopingOptions())
    runs = {}
    for name, ctrl in (("cautious", cautious), ("eager", eager)):
        s = simulate(rover, seq, ctrl, np.random.default_rng(1)).summary
        runs[name] = (ctrl.limits.max_rate, s["steering_rmse_deg"]["max"])
    assert runs["cautious"][0] == rover.steering.max_rate and runs["cautious"][1] < 0.5, runs
    assert runs["eager"][0] < 0.5 * rover.steering.max_rate and runs["eager"][1] > 0.5, runs
