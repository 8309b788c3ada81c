"""The plant: the true steering units, the faults' physical effects, the contact.

This is what the rover really does, as opposed to what a controller believes. The
simulation loop advances it; a controller never reads it (it sees only the
``Measurement``\\ s of ``sensors``). Every array here has the wheel axis last, so that
a leading run axis can be added later.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .actuators import ActuatorState, ramp_profile
from .contact import _integrate_pose, _rms_radius, _solve_contact, solve_contact
from .model import FAULT_BLOCKED, FAULT_DROPOUT, FAULT_SLOW, ContactParams, Rover

_KIND_CODES = {FAULT_BLOCKED: 0, FAULT_SLOW: 1, FAULT_DROPOUT: 2}


@dataclass(frozen=True)
class PlantModel:
    """The true steering units of a run, as (N,) arrays (from ``model.Plant``).

    Attributes
    ----------
    max_rate, max_accel : (N,) ndarray
        True ``Omega_max`` (rad/s) and ``A_max`` (rad/s^2) of each unit.
    lag : (N,) ndarray
        Time constant of each unit's rate loop, s.
    backlash : (N,) ndarray
        Dead band between motor and wheel, rad.
    quantization : (N,) ndarray
        Resolution of each measured angle, rad.
    delay : int
        Periods between a command and its effect.
    min_angle, max_angle : float
        Mechanical range of the wheel, rad.
    """

    max_rate: np.ndarray
    max_accel: np.ndarray
    lag: np.ndarray
    backlash: np.ndarray
    quantization: np.ndarray
    delay: int
    min_angle: float
    max_angle: float

    @property
    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        """``(max_rate, max_accel)``, the true limits."""
        return self.max_rate, self.max_accel


def plant_model(rover: Rover) -> PlantModel:
    """The true units of ``rover``: its declared limits scaled by its ``plant`` block."""
    n, plant, lim = rover.n_wheels, rover.plant, rover.steering
    arrays = {}
    for name in ("lag", "backlash", "quantization", "max_rate_scale", "max_accel_scale"):
        arrays[name] = plant.per_wheel(name, n)
        arrays[name].setflags(write=False)
    rate = arrays.pop("max_rate_scale") * lim.max_rate
    accel = arrays.pop("max_accel_scale") * lim.max_accel
    for a in (rate, accel):
        a.setflags(write=False)
    return PlantModel(
        max_rate=rate,
        max_accel=accel,
        delay=int(plant.delay),
        min_angle=lim.min_angle,
        max_angle=lim.max_angle,
        **arrays,
    )


@dataclass(frozen=True)
class PlantState:
    """True state of the steering units.

    Attributes
    ----------
    units : ActuatorState
        Motor side of each unit: angle (rad), rate (rad/s) and the speed of its
        profile generator (rad/s), each (N,).
    wheel : (N,) ndarray
        Wheel angle, rad: the motor angle, less the play of the backlash.
    wheel_rate : (N,) ndarray
        Wheel rate, rad/s: the motor rate while the play is taken up, else 0.
    pending : (D, N) ndarray
        Commands sent and not yet acting (the oldest first), rad/s.
    """

    units: ActuatorState
    wheel: np.ndarray
    wheel_rate: np.ndarray
    pending: np.ndarray

    @property
    def angle(self) -> np.ndarray:
        """True wheel angles, (N,), rad, body frame."""
        return self.wheel

    @property
    def rate(self) -> np.ndarray:
        """True wheel rates, (N,), rad/s."""
        return self.wheel_rate


def plant_initial(angles: np.ndarray, model: PlantModel) -> PlantState:
    """The plant at rest at ``angles`` ((N,), rad), the play of any backlash centred."""
    angles = np.array(angles, dtype=float)
    zeros = np.zeros_like(angles)
    pending = np.zeros((model.delay, angles.shape[-1]))
    return PlantState(ActuatorState(angles, zeros, zeros.copy()), angles.copy(), zeros, pending)


def plant_step(
    model: PlantModel, state: PlantState, command: np.ndarray, T: float, mobility: np.ndarray
) -> PlantState:
    """Advance the true units by one period.

    The command ``command`` ((N,), rad/s) joins the queue of ``model.delay`` periods;
    the one leaving it is clipped to the true ``Omega_max``, ramped at the true
    ``A_max`` (``actuators.ramp_profile``), passed through the rate loop's lag
    (``lagged_rate``) and the faults' ``mobility`` ((N,), see ``fault_effects``),
    stopped at the mechanical range, and through the backlash to the wheel.
    """
    applied, pending = _delayed(state.pending, command)
    # NaN commands nothing; ±inf clips to ±max_rate (np.nan_to_num then np.clip, cheaper).
    target = np.clip(np.where(np.isnan(applied), 0.0, applied), -model.max_rate, model.max_rate)
    units = state.units
    profile, distance = ramp_profile(units.profile_rate, target, model.max_accel, T)
    if model.lag.any():
        rate, distance = lagged_rate(units.rate, units.profile_rate, target, model, T)
    else:
        rate = profile
    angle = units.angle + mobility * distance
    rate = mobility * rate
    stopped = (angle < model.min_angle) | (angle > model.max_angle)
    if stopped.any():
        angle = np.clip(angle, model.min_angle, model.max_angle)
        rate = np.where(stopped, 0.0, rate)
        profile = np.where(stopped, 0.0, profile)
    wheel, wheel_rate = backlash_step(state.wheel, angle, rate, model.backlash)
    return PlantState(ActuatorState(angle, rate, profile), wheel, wheel_rate, pending)


def acting_command(state: PlantState, command: np.ndarray) -> np.ndarray:
    """The (N,) command that acts on the units this period when ``command`` is sent."""
    return _delayed(state.pending, command)[0]


def _delayed(pending: np.ndarray, command: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The command acting now, and the queue with ``command`` appended."""
    if pending.shape[0] == 0:
        return command, pending
    return pending[0], np.concatenate([pending[1:], command[None, :]])


def lagged_rate(
    rate: np.ndarray, profile: np.ndarray, target: np.ndarray, model: PlantModel, T: float
) -> tuple[np.ndarray, np.ndarray]:
    """A first-order rate loop following the ramp profile, integrated exactly.

    The profile ``p(t)`` ramps at ``±A_max`` from ``profile`` toward ``target`` and
    then holds (piecewise linear); the rate obeys ``tau r' = p - r``. On a piece
    ``p = u + s t`` of length ``h`` the solution is
    ``r(h) = u + s h - s tau + (r0 - u + s tau) e^{-h/tau}``, and the angle covered is
    ``u h + s h^2/2 - s tau h + (r0 - u + s tau) tau (1 - e^{-h/tau})``
    (README, "The plant block"). A unit with ``tau = 0`` follows the profile.

    Parameters
    ----------
    rate, profile, target : (N,) ndarray
        Unit rate and profile speed at the start of the period, and the clipped
        command, rad/s.
    model : PlantModel
    T : float
        s.

    Returns
    -------
    rate : (N,) ndarray
        Rate at the end of the period, rad/s.
    distance : (N,) ndarray
        Angle covered, rad.
    """
    diff = target - profile
    t_ramp = np.minimum(np.abs(diff) / model.max_accel, T)
    slope = np.sign(diff) * model.max_accel
    tau = model.lag
    r1, d1 = _lag_piece(rate, profile, slope, t_ramp, tau)
    r2, d2 = _lag_piece(r1, profile + slope * t_ramp, np.zeros_like(slope), T - t_ramp, tau)
    return r2, d1 + d2


def _lag_piece(r0, u, s, h, tau):
    """``lagged_rate`` on one linear piece of the profile: end rate and distance."""
    safe = np.where(tau > 0.0, tau, 1.0)
    decay = np.where(tau > 0.0, np.exp(-h / safe), 0.0)
    c = r0 - u + s * tau
    return u + s * h - s * tau + c * decay, u * h + 0.5 * s * h * h - s * tau * h + c * tau * (
        1.0 - decay
    )


def backlash_step(
    wheel: np.ndarray, motor: np.ndarray, motor_rate: np.ndarray, backlash: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The wheel behind a dead band of width ``backlash`` ((N,), rad) around the motor.

    The wheel stays where it is until the motor, at ``motor`` ((N,), rad), has taken
    up half the play on either side, then it is pushed along at the motor's rate.

    Returns
    -------
    wheel : (N,) ndarray
        rad.
    wheel_rate : (N,) ndarray
        rad/s.
    """
    if not backlash.any():
        return motor, motor_rate
    half = 0.5 * backlash
    new = np.clip(wheel, motor - half, motor + half)
    pushed = ((new <= motor - half) & (motor_rate > 0.0)) | (
        (new >= motor + half) & (motor_rate < 0.0)
    )
    return new, np.where(pushed | (backlash == 0.0), motor_rate, 0.0)


@dataclass(frozen=True)
class FaultSchedule:
    """The rover's faults as arrays, looked up once.

    Attributes
    ----------
    wheel : (F,) ndarray of int
        Index of each fault's wheel.
    kind : (F,) ndarray of int
        0 blocked, 1 slow, 2 dropout.
    start, until : (F,) ndarray
        Window of each fault, s (``until`` is inf where the fault never ends).
    rate_scale : (F,) ndarray
        Mobility of a slow wheel (1 for the other kinds).
    healthy_mobility : (N,) ndarray
        All ones, read-only; returned when no fault is active.
    all_sensed : (N,) ndarray of bool
        All True, read-only.
    """

    wheel: np.ndarray
    kind: np.ndarray
    start: np.ndarray
    until: np.ndarray
    rate_scale: np.ndarray
    healthy_mobility: np.ndarray
    all_sensed: np.ndarray


def fault_schedule(rover: Rover) -> FaultSchedule:
    """The fault schedule of a validated rover."""
    index = {name: i for i, name in enumerate(rover.wheel_names)}
    faults = rover.faults
    mobility = np.ones(rover.n_wheels)
    sensed = np.ones(rover.n_wheels, dtype=bool)
    mobility.setflags(write=False)
    sensed.setflags(write=False)
    return FaultSchedule(
        wheel=np.array([index[f.wheel] for f in faults], dtype=int),
        kind=np.array([_KIND_CODES[f.kind] for f in faults], dtype=int),
        start=np.array([f.t for f in faults], dtype=float),
        until=np.array([math.inf if f.until is None else f.until for f in faults], dtype=float),
        rate_scale=np.array(
            [f.rate_scale if f.kind == FAULT_SLOW else 1.0 for f in faults], dtype=float
        ),
        healthy_mobility=mobility,
        all_sensed=sensed,
    )


def fault_effects(schedule: FaultSchedule, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Mechanism mobility and sensor availability of every wheel at time ``t``.

    Returns
    -------
    mobility : (N,) ndarray
        1 healthy, 0 blocked, ``rate_scale`` slow (the smallest where several apply).
    sensed : (N,) ndarray of bool
        False inside a dropout window.

    With no fault active the schedule's read-only all-healthy arrays come back.
    """
    started = (schedule.start <= t) & (t < schedule.until)  # a slow fault may end
    mech = started & (schedule.kind != 2)
    drop = started & (schedule.kind == 2)
    if not (mech.any() or drop.any()):
        return schedule.healthy_mobility, schedule.all_sensed
    mobility = np.ones_like(schedule.healthy_mobility)
    scale = np.where(schedule.kind == 0, 0.0, schedule.rate_scale)
    np.minimum.at(mobility, schedule.wheel[mech], scale[mech])
    sensed = np.ones_like(schedule.all_sensed)
    sensed[schedule.wheel[drop]] = False
    return mobility, sensed


@dataclass(frozen=True)
class ContactModel:
    """The contact model's parameters, checked once for a run (docs/theory.md §10)."""

    positions: np.ndarray
    params: ContactParams
    c_lat: float
    c_long: float
    rolling: float
    length: float


def contact_model(positions: np.ndarray, params: ContactParams) -> ContactModel:
    """Check ``params`` once; raises ``ValueError`` (from ``solve_contact``) if invalid."""
    c_lat = float(params.lateral_stiffness)
    c_long = float(params.longitudinal_stiffness)
    rr = float(params.rolling_resistance)
    if not all(math.isfinite(v) and v >= 0.0 for v in (c_lat, c_long, rr)):
        n = positions.shape[0]
        solve_contact(positions, np.zeros(n), np.zeros(n), params)  # raises the ValueError
    return ContactModel(positions, params, c_lat, c_long, rr, _rms_radius(positions))


@dataclass(frozen=True)
class ContactStep:
    """What the wheels' contact did over one period.

    Attributes
    ----------
    twist : (3,) ndarray
        Body twist ``(v_x, v_y, omega_z)``, m/s, m/s, rad/s.
    lateral, longitudinal : (N,) ndarray
        Wheel forces, N.
    effort : (N,) ndarray
        Drive effort of each wheel, W.
    pose : (3,) ndarray
        Odometry ``(x, y, yaw)`` at the end of the period, m, m, rad.
    """

    twist: np.ndarray
    lateral: np.ndarray
    longitudinal: np.ndarray
    effort: np.ndarray
    pose: np.ndarray


def drive_step(
    model: ContactModel, angle: np.ndarray, drive: np.ndarray, pose: np.ndarray, T: float
) -> ContactStep:
    """The drive speeds ``drive`` ((N,), m/s) acting on the wheels at true ``angle``.

    Integrates the odometry ``pose`` ((3,)) over the period ``T``.
    """
    P = model.positions
    if np.isfinite(angle).all() and np.isfinite(drive).all():
        twist, _, lateral, longitudinal, effort = _solve_contact(
            P, angle, drive, model.c_lat, model.c_long, model.rolling, model.length
        )
        for a in (twist, lateral, longitudinal):
            a.setflags(write=False)
    else:  # solve_contact raises the ValueError
        result = solve_contact(P, angle, drive, model.params)
        twist, lateral = result.twist, result.lateral
        longitudinal, effort = result.longitudinal, result.drive_effort
    new_pose = np.array(_integrate_pose(*pose.tolist(), *twist.tolist(), T))
    return ContactStep(twist, lateral, longitudinal, effort, new_pose)
