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


def _drive(plant: Plant, periods: int = 400, seed: int = 0, rate_noise: float = 0.0):
    """Drive the true plant with bang-bang-like commands; run the identification."""
    rover = replace(ROVER, plant=plant)
    model = plant_model(rover)
    rng = np.random.default_rng(seed)
    n = rover.n_wheels
    state = plant_initial(np.zeros(n), model)
    ident = initial_identification(n, OPTIONS)
    history = np.zeros((OPTIONS.max_delay + 1, n))
    previous = np.zeros(n)
    limits = LIMITS
    for k in range(periods):
        measured = state.rate + rate_noise * rng.standard_normal(n)
        ident = identify(ident, history, previous, measured, limits, T, OPTIONS)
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
