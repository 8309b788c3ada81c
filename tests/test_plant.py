"""The plant, the sensors and the metrics, each tested on its own."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from icrsync_cli.core.actuators import ActuatorState, step_actuators
from icrsync_cli.core.metrics import (
    ARRIVAL_ANGLE,
    ARRIVAL_RATE,
    ARRIVAL_SUBSTEPS,
    Arrival,
    arrival_step,
    commands_saturated,
    motion_peaks,
)
from icrsync_cli.core.model import (
    Fault,
    Plant,
    Rover,
    SensorNoise,
    SteeringLimits,
    Wheel,
)
from icrsync_cli.core.plant import (
    PlantModel,
    PlantState,
    acting_command,
    fault_effects,
    fault_schedule,
    lagged_rate,
    plant_initial,
    plant_model,
    plant_step,
)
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


def _model(n=4, **plant):
    rover = _rover()
    wheels = rover.wheels[:n] if n <= 4 else rover.wheels
    return plant_model(replace(rover, wheels=wheels, plant=Plant(**plant)))


def test_plant_ramps_at_the_limit_and_a_blocked_unit_stays():
    model = _model()
    state = plant_initial(np.zeros(4), model)
    mobility = np.array([1.0, 0.0, 0.5, 1.0])
    T = 0.2
    after = plant_step(model, state, np.array([1.0, 1.0, 1.0, -1.0]), T, mobility)
    ramp = LIMITS.max_accel * T
    np.testing.assert_allclose(after.rate, [ramp, 0.0, 0.5 * ramp, -ramp])
    np.testing.assert_allclose(after.angle, [0.5 * ramp * T, 0.0, 0.25 * ramp * T, -0.5 * ramp * T])
    assert state.angle.tolist() == [0, 0, 0, 0]  # the old state is untouched


def test_ideal_plant_is_the_declared_actuator():
    """With the default plant block the plant is ``step_actuators`` on the declared limits."""
    model = _model()
    rng = np.random.default_rng(3)
    state = plant_initial(rng.uniform(-1, 1, 4), model)
    units = state.units
    for _ in range(50):
        command = rng.uniform(-0.2, 0.2, 4)
        state = plant_step(model, state, command, 0.2, np.ones(4))
        units = step_actuators(units, command, LIMITS, 0.2)
        np.testing.assert_allclose(state.angle, units.angle, rtol=0, atol=1e-15)
        np.testing.assert_allclose(state.rate, units.rate, rtol=0, atol=1e-15)


def test_per_wheel_scales_set_each_units_true_limits():
    model = _model(max_rate_scale=(1.0, 0.5, 1.0, 1.0), max_accel_scale=(1.0, 1.0, 0.8, 0.5))
    state = plant_initial(np.zeros(4), model)
    for _ in range(25):  # 5 s: every unit reaches its own top speed, none its stop
        state = plant_step(model, state, np.full(4, 1.0), 0.2, np.ones(4))
    np.testing.assert_allclose(state.rate, [0.1, 0.05, 0.1, 0.1])
    first = plant_step(model, plant_initial(np.zeros(4), model), np.ones(4), 0.2, np.ones(4))
    np.testing.assert_allclose(first.rate, 0.2 * 0.05 * np.array([1.0, 1.0, 0.8, 0.5]))


def test_delay_holds_each_command_back_whole_periods():
    model = _model(delay=2)
    state = plant_initial(np.zeros(4), model)
    rates = []
    for k in range(5):
        command = np.full(4, 0.01 * (k + 1))
        assert acting_command(state, command).tolist() == (
            [0.0] * 4 if k < 2 else [0.01 * (k - 1)] * 4
        )
        state = plant_step(model, state, command, 0.2, np.ones(4))
        rates.append(float(state.units.profile_rate[0]))
    assert rates[:2] == [0.0, 0.0] and rates[2] == pytest.approx(0.01)


@pytest.mark.parametrize("tau", [0.05, 0.1, 0.5])
def test_lag_matches_a_fine_integration(tau):
    """``lagged_rate``'s closed form against tau r' = p - r integrated in small steps."""
    model = _model(lag=tau)
    T, steps = 0.2, 20000
    r0 = np.array([0.0, 0.05, -0.02, 0.1])
    p0 = np.array([0.0, 0.08, 0.0, 0.1])
    target = np.array([0.1, -0.1, 0.004, 0.1])
    rate, distance = lagged_rate(r0, p0, target, model, T)
    h = T / steps
    r, p, d = r0.copy(), p0.copy(), np.zeros(4)
    for _ in range(steps):
        # midpoint rule on the exact ramp of the profile
        p_mid = p + np.clip(target - p, -0.05 * h / 2, 0.05 * h / 2)
        r_mid = r + 0.5 * h * (p - r) / tau
        d += h * r_mid
        r = r + h * (p_mid - r_mid) / tau
        p = p + np.clip(target - p, -0.05 * h, 0.05 * h)
    np.testing.assert_allclose(rate, r, atol=1e-7)
    np.testing.assert_allclose(distance, d, atol=1e-8)


def test_lagged_unit_never_exceeds_its_true_acceleration():
    model = _model(lag=0.1, max_accel_scale=0.7)
    state = plant_initial(np.zeros(4), model)
    previous = state.units.rate
    for k in range(60):
        command = np.full(4, 0.2 if (k // 15) % 2 == 0 else -0.2)
        state = plant_step(model, state, command, 0.2, np.ones(4))
        assert np.all(np.abs(state.units.rate - previous) <= 0.7 * 0.05 * 0.2 + 1e-12)
        previous = state.units.rate


def test_backlash_dead_band_on_reversal():
    """After a reversal the wheel stays until the motor has crossed the whole play."""
    b = 0.004
    model = _model(backlash=b)
    state = plant_initial(np.zeros(4), model)
    for _ in range(10):
        state = plant_step(model, state, np.full(4, 0.1), 0.2, np.ones(4))
    assert np.allclose(state.units.angle - state.angle, b / 2)  # pushed along, half play behind
    assert np.allclose(state.rate, state.units.rate)
    for _ in range(30):  # come to rest, still pushing on the + side of the play
        state = plant_step(model, state, np.zeros(4), 0.2, np.ones(4))
    top, motor_top = state.angle.copy(), state.units.angle.copy()
    held_periods = 0
    for _ in range(5):
        state = plant_step(model, state, np.full(4, -0.1), 0.2, np.ones(4))
        held = motor_top - state.units.angle < b
        held_periods += int(held.all())
        assert np.all(state.angle[held] == top[held]) and np.all(state.rate[held] == 0.0)
    assert held_periods >= 1
    for _ in range(10):
        state = plant_step(model, state, np.full(4, -0.1), 0.2, np.ones(4))
    assert np.allclose(state.angle - state.units.angle, b / 2)
    assert np.all(state.rate < 0.0)


def test_sensors_draw_angle_then_rate_noise_from_the_one_generator():
    angle, rate = np.full(4, 0.2), np.full(4, -0.01)
    noise = SensorNoise(angle_noise=0.01, rate_noise=0.002)
    m = measure(
        1.5,
        angle,
        rate,
        np.array([True, False, True, True]),
        noise,
        np.random.default_rng(7),
        np.zeros(4),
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
    """Timed once, inside the first period whose end meets the criterion, over the
    active wheels only. The state inside each period is the one before it until half
    way, then the one at its end: the arrival is that half-way point (1.5 s after
    the event), not the period's end (2 s)."""
    goal = np.array([0.1, 0.2])
    a = Arrival(t=1.0, target_angles=goal, lower_bound_s=1.0, icr=(0.0, 0.0))
    active = np.array([True, False])
    T = 1.0
    before = goal + [0.1, 0.0]

    def step(a, angle, t_end, saturated=False):
        def state_at(h):
            return (before if h < 0.5 * T else angle), np.zeros(2)

        return arrival_step(
            a,
            rmse=0.0,
            saturated=saturated,
            angle=angle,
            rate=np.zeros(2),
            active=active,
            t_end=t_end,
            T=T,
            state_at=state_at,
        )

    a = step(a, before, 2.0, saturated=True)
    assert math.isnan(a.arrival_s)
    # The inactive wheel's error does not hold the arrival back.
    a = step(a, goal + [0.0, 1.0], 3.0)
    assert a.arrival_s == pytest.approx(1.5)
    before = goal + [0.0, 1.0]
    a = step(a, goal, 4.0)
    assert a.arrival_s == pytest.approx(1.5) and a.periods == 3 and a.saturated == 1


def _one_unit(max_accel: float) -> PlantModel:
    one = np.ones(1)
    return PlantModel(
        max_rate=0.2 * one,
        max_accel=max_accel * one,
        lag=0.0 * one,
        backlash=0.0 * one,
        quantization=0.0 * one,
        delay=0,
        min_angle=-math.pi,
        max_angle=math.pi,
    )


@settings(max_examples=60, deadline=None)
@given(
    speed=st.floats(0.02, 0.2),
    accel=st.floats(0.01, 0.2),
    start=st.floats(0.0, 0.2),
)
def test_arrival_is_timed_inside_the_period_to_a_sub_step(speed, accel, start):
    """A braking wheel's arrival is the continuous one, to T / ARRIVAL_SUBSTEPS.

    The wheel brakes at A from ``speed`` and stops exactly on its goal, so the rate
    condition decides: the criterion holds from ``(speed - ε) / A`` on (its angle is
    then ``ε² / 2A`` off, inside the band for these A). The event is ``start`` s
    before the first period, so the arrival falls anywhere in a period. The timed
    arrival is never before the continuous one and at most one sub-step after it;
    timed at period ends only, it would be up to a whole period late.
    """
    T = 0.2
    model = _one_unit(accel)
    goal = np.array([0.3])
    x0 = goal - speed * speed / (2.0 * accel)
    rate = np.array([speed])
    state = PlantState(
        ActuatorState(x0, rate, rate.copy()), x0.copy(), rate.copy(), np.zeros((0, 1))
    )
    assert ARRIVAL_RATE**2 / (2.0 * accel) < ARRIVAL_ANGLE  # the rate decides
    exact = start + (speed - ARRIVAL_RATE) / accel
    a = Arrival(t=-start, target_angles=goal, lower_bound_s=0.0, icr=(0.0, 0.0))
    stop, active, mobility = np.zeros(1), np.ones(1, dtype=bool), np.ones(1)
    for k in range(int(exact / T) + 3):

        def state_at(h, state=state):
            inside = plant_step(model, state, stop, h, mobility)
            return inside.angle, inside.rate

        state = plant_step(model, state, stop, T, mobility)
        a = arrival_step(
            a,
            rmse=0.0,
            saturated=False,
            angle=state.angle,
            rate=state.rate,
            active=active,
            t_end=(k + 1) * T,
            T=T,
            state_at=state_at,
        )
    assert exact - 1e-9 <= a.arrival_s <= exact + T / ARRIVAL_SUBSTEPS + 1e-9


def test_quantization_rounds_the_noisy_angle():
    """The encoder reports the noisy angle to its resolution (noise first, then rounding)."""
    q = 0.00035
    angle = np.array([0.3 * q, 0.7 * q, -1.2 * q, 10.49 * q])
    m = measure(
        0.0,
        angle,
        np.zeros(4),
        np.ones(4, bool),
        SensorNoise(),
        np.random.default_rng(0),
        np.full(4, q),
    )
    np.testing.assert_allclose(m.angle, np.array([0, 1, -1, 10]) * q)
    # With noise much larger than q, rounding after the noise leaves the mean unbiased,
    # which rounding before it would not (0.3 q would always read 0).
    noise = SensorNoise(angle_noise=5 * q)
    rng = np.random.default_rng(1)
    reads = [
        measure(0.0, angle, np.zeros(4), np.ones(4, bool), noise, rng, np.full(4, q)).angle
        for _ in range(4000)
    ]
    reads = np.array(reads)
    assert np.allclose(np.round(reads / q) * q, reads)
    sem = 5 * q / np.sqrt(4000)
    assert np.all(np.abs(reads.mean(axis=0) - angle) < 4 * sem)


def test_commands_saturated_counts_against_the_true_limits():
    """A command the declared unit follows is clipped by a slower true unit, and counted."""
    model = _model(max_accel_scale=0.8)
    command = np.full(4, 0.9 * LIMITS.max_accel * 0.2)  # within the declared A_max T
    active = np.ones(4, bool)
    nominal = (np.full(4, LIMITS.max_rate), np.full(4, LIMITS.max_accel))
    assert not commands_saturated(command, np.zeros(4), nominal, 0.2, active)
    assert commands_saturated(command, np.zeros(4), model.limits, 0.2, active)
    assert not commands_saturated(command, np.zeros(4), model.limits, 0.2, np.zeros(4, bool))


# A plant whose every parameter is a number no controller would hold by chance.
TELLTALE = Plant(
    max_rate_scale=0.8713,
    max_accel_scale=(0.9137, 0.9241, 0.9311, 0.9419),
    delay=3,
    lag=0.0713,
    backlash=0.00271,
    quantization=0.000173,
)


def _telltales(rover: Rover) -> np.ndarray:
    """Every plant parameter and every true limit derived from them."""
    model = plant_model(rover)
    values = [0.8713, 0.9137, 0.9241, 0.9311, 0.9419, 0.0713, 0.00271, 0.000173, 0.001355]
    values += model.max_rate.tolist() + model.max_accel.tolist()
    return np.array(values)


def _reaches(obj, telltales: np.ndarray, seen: set, path: str = "controller") -> list[str]:
    """Paths in ``obj``'s object graph holding a plant, a true state or a telltale number."""
    if id(obj) in seen:
        return []
    seen.add(id(obj))
    found = []
    if isinstance(obj, (PlantModel, PlantState)) or isinstance(obj, Plant) and obj != Plant():
        return [f"{path}: {type(obj).__name__}"]
    if (
        isinstance(obj, (bool, int, str, type(None)))
        or callable(obj)
        and not hasattr(obj, "__dict__")
    ):
        return []
    if isinstance(obj, (float, np.floating)):
        hit = np.isclose(float(obj), telltales, rtol=1e-9, atol=0).any()
        return [f"{path} = {obj!r}"] if hit else []
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "f" and obj.size:
            hit = np.isclose(obj.ravel()[:, None], telltales[None, :], rtol=1e-9, atol=0).any()
            return [f"{path}: array holding a telltale"] if hit else []
        return []
    if isinstance(obj, dict):
        for k, v in obj.items():
            found += _reaches(v, telltales, seen, f"{path}[{k!r}]")
        return found
    if isinstance(obj, (list, tuple, set, frozenset)):
        for i, v in enumerate(obj):
            found += _reaches(v, telltales, seen, f"{path}[{i}]")
        return found
    if isinstance(obj, type) or isinstance(obj, type(np)):
        return []
    attrs = dict(getattr(obj, "__dict__", {}))
    for slot in getattr(type(obj), "__slots__", ()):
        if hasattr(obj, slot):
            attrs[slot] = getattr(obj, slot)
    for k, v in attrs.items():
        found += _reaches(v, telltales, seen, f"{path}.{k}")
    return found


def _six_wheeler(plant: Plant) -> Rover:
    from icrsync_cli.inputs.config import default_rover

    rover = default_rover()
    scales = (*TELLTALE.max_accel_scale, 0.9137, 0.9241)
    return replace(rover, plant=replace(plant, max_accel_scale=scales))


@pytest.mark.parametrize("name", ["sm", "nm", "to"])
def test_no_plant_parameter_reaches_a_controller_or_filter(name):
    """Built through ``make_controller`` and run on a mismatched plant, a controller
    and its filters hold no plant object and no plant number (only measurements)."""
    from icrsync_cli.core.model import Event, Sequence
    from icrsync_cli.core.registry import make_controller
    from icrsync_cli.core.simulation import simulate

    # Sensor noise: a limit identified from measurements is then never the true value to
    # 1e-9 (noise-free, a saturated ramp measures A_true * T exactly), while a leaked
    # plant number still is.
    rover = replace(_six_wheeler(TELLTALE), sensors=SensorNoise(0.0087, 0.005))
    sequence = Sequence(
        "blind", "point_turn", (Event(1.0, (0.0, 0.0), 0.0), Event(2.0, (1.0, 0.0), 0.01)), 8.0
    )
    controller = make_controller(name, rover, sequence.mode)
    simulate(rover, sequence, controller, np.random.default_rng(0))
    assert _reaches(controller, _telltales(rover), set()) == []
    assert controller.rover.plant == Plant() and controller.rover.faults == ()


def test_the_plant_leak_check_can_fail():
    """A controller handed the true rover directly is caught by the same walk."""
    from icrsync_cli.core.controllers import SynchronizedController

    rover = _six_wheeler(TELLTALE)
    leaky = SynchronizedController(rover, "point_turn")
    assert any("Plant" in p for p in _reaches(leaky, _telltales(rover), set()))
    leaky.margin_rate = plant_model(rover).max_rate[0]
    assert any("margin_rate" in p for p in _reaches(leaky, _telltales(rover), set()))
