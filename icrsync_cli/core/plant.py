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

from .actuators import ActuatorState, step_actuators
from .contact import _integrate_pose, _rms_radius, _solve_contact, solve_contact
from .model import FAULT_BLOCKED, FAULT_DROPOUT, FAULT_SLOW, ContactParams, Rover, SteeringLimits

_KIND_CODES = {FAULT_BLOCKED: 0, FAULT_SLOW: 1, FAULT_DROPOUT: 2}


@dataclass(frozen=True)
class PlantState:
    """True state of the steering units.

    Attributes
    ----------
    units : ActuatorState
        Angles (rad), rates (rad/s) and profile-generator speeds (rad/s), each (N,).
    """

    units: ActuatorState

    @property
    def angle(self) -> np.ndarray:
        """True steering angles, (N,), rad, body frame."""
        return self.units.angle

    @property
    def rate(self) -> np.ndarray:
        """True steering rates, (N,), rad/s."""
        return self.units.rate


def plant_initial(angles: np.ndarray) -> PlantState:
    """The plant at rest at ``angles`` ((N,), rad)."""
    angles = np.array(angles, dtype=float)
    zeros = np.zeros_like(angles)
    return PlantState(ActuatorState(angles, zeros, zeros.copy()))


def plant_step(
    state: PlantState,
    command: np.ndarray,
    limits: SteeringLimits,
    T: float,
    mobility: np.ndarray,
) -> PlantState:
    """Advance the true units by one period under speed command ``command`` ((N,), rad/s).

    ``mobility`` ((N,)) is the faults' effect on each mechanism (see ``fault_effects``).
    """
    return PlantState(step_actuators(state.units, command, limits, T, mobility=mobility))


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
    started = schedule.start <= t
    mech = started & (schedule.kind != 2)
    drop = started & (schedule.kind == 2) & (t < schedule.until)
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
    """The contact model's parameters, checked once for a run (MATH.md §10)."""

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
