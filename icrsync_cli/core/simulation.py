"""The simulation loop: events → controller → actuators → sensors → metrics.

Pure: it takes validated dataclasses and a ``numpy.random.Generator`` and hands one
``StepRecord`` per period to a caller-supplied sink (the CLI's MCAP writer, a test's
list, or nothing). It returns the run's summary as plain data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import kinematics as kin
from .actuators import (
    ActuatorState,
    command_infeasible,
    rest_to_rest_time,
    step_actuators,
)
from .contact import (
    _drive_speeds,
    _icr_scale,
    _integrate_pose,
    _rms_radius,
    _solve_contact,
    drive_speeds_from_icr,
    solve_contact,
)
from .controllers import ChartState, Controller, Measurement, Target
from .model import ACKERMANN, FAULT_BLOCKED, FAULT_DROPOUT, FAULT_SLOW, POINT_TURN, Rover, Sequence

ARRIVAL_ANGLE = math.radians(0.5)
ARRIVAL_RATE = 0.005


@dataclass(frozen=True)
class StepRecord:
    """Everything that happened in one period ``[t, t + T)``.

    Angles in rad, rates in rad/s, body frame; arrays of shape (N,) are in the rover
    file's wheel order.

    Attributes
    ----------
    t : float
        Start of the period, s; the measurement and command belong to it.
    t_end : float
        End of the period, s; ``actual`` and ``fit_n`` belong to it.
    measured_angle, measured_rate : (N,) ndarray
        What the controller saw (NaN where missing).
    command_rate, command_angle : (N,) ndarray
        Commanded speeds and planned angles (NaN where none).
    actual_angle, actual_rate : (N,) ndarray
        True actuator state after the period.
    target_n : (3,) ndarray
        Target ICR.
    plan : ChartState or None
        SM's planned ICR state.
    drive_speed : (N,) ndarray
        Drive speed command of every wheel, m/s.
    fit_n : (3,) ndarray
        ICR fitted to the actual angles (MATH.md §9).
    rmse : float
        Steering RMSE of the actual angles against ``fit_n``, rad.
    saturated : bool
        Some wheel's command was infeasible for the actuator.
    infeasible : bool
        The controller found no ICR acceleration within every limit.
    active : (N,) ndarray of bool
    events : tuple of int
        Indices of the sequence events dispatched at the start of this period.
    lateral, longitudinal : (N,) ndarray
        Contact-MODEL wheel forces over the period, N (MATH.md §10).
    twist : (3,) ndarray
        Contact-model body twist ``(v_x, v_y, omega_z)``, m/s, m/s, rad/s.
    pose : (3,) ndarray
        Odometry ``(x, y, yaw)`` in the world (odom) frame at ``t_end``, m, m, rad.
    estimate : ChartState or None
        The controller's ICR estimate this period, and ``estimate_cov`` (4, 4).
    detections : tuple of (int, str)
        Wheels the controller deactivated this period, with the reason.
    """

    t: float
    t_end: float
    measured_angle: np.ndarray
    measured_rate: np.ndarray
    command_rate: np.ndarray
    command_angle: np.ndarray
    actual_angle: np.ndarray
    actual_rate: np.ndarray
    target_n: np.ndarray
    plan: ChartState | None
    drive_speed: np.ndarray
    fit_n: np.ndarray
    rmse: float
    saturated: bool
    infeasible: bool
    active: np.ndarray
    events: tuple[int, ...]
    lateral: np.ndarray
    longitudinal: np.ndarray
    twist: np.ndarray
    pose: np.ndarray
    estimate: ChartState | None = None
    estimate_cov: np.ndarray | None = None
    detections: tuple[tuple[int, str], ...] = ()


@dataclass
class _Arrival:
    t: float
    target_angles: np.ndarray
    lower_bound_s: float
    icr: tuple[float, float] = (0.0, 0.0)
    arrival_s: float | None = None
    rmse_sum: float = 0.0
    periods: int = 0
    saturated: int = 0


@dataclass
class RunResult:
    """Summary of a run, plain data ready for JSON (SI units, degrees where named)."""

    summary: dict
    periods: int
    records: list[StepRecord] = field(default_factory=list)


def event_target(event_icr: tuple[float, float], speed: float, t: float) -> Target:
    """The controller's target for an event (homogeneous ICR, MATH.md §2)."""
    return Target(n=kin.icr_to_n(event_icr), speed=float(speed), t=float(t))


def fault_effects(rover: Rover, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Mechanism mobility and sensor availability of every wheel at time ``t``.

    Returns
    -------
    mobility : (N,) ndarray
        1 healthy, 0 blocked, ``rate_scale`` slow.
    sensed : (N,) ndarray of bool
        False inside a dropout window.
    """
    return _FaultSchedule(rover)(t)


class _FaultSchedule:
    """``fault_effects`` with the wheel lookup done once; returns shared arrays.

    With no fault active the same two arrays come back every time, so callers must
    not modify them.
    """

    def __init__(self, rover: Rover) -> None:
        N = rover.n_wheels
        index = {name: i for i, name in enumerate(rover.wheel_names)}
        self.faults = [(index[f.wheel], f) for f in rover.faults]
        self.healthy = np.ones(N), np.ones(N, dtype=bool)
        self.N = N

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.faults:
            return self.healthy
        mobility = np.ones(self.N)
        sensed = np.ones(self.N, dtype=bool)
        for i, fault in self.faults:
            if fault.kind == FAULT_BLOCKED and t >= fault.t:
                mobility[i] = 0.0
            elif fault.kind == FAULT_SLOW and t >= fault.t:
                mobility[i] = min(mobility[i], fault.rate_scale)
            elif fault.kind == FAULT_DROPOUT and fault.t <= t < fault.until:
                sensed[i] = False
        return mobility, sensed


def simulate(
    rover: Rover,
    sequence: Sequence,
    controller: Controller,
    rng: np.random.Generator,
    sink: Callable[[StepRecord], None] | None = None,
    keep_records: bool = False,
    should_stop: Callable[[], bool] | None = None,
) -> RunResult:
    """Run a sequence against a controller on the kinematic actuator model.

    Parameters
    ----------
    rover : Rover
    sequence : Sequence
    controller : Controller
        A fresh controller for ``rover`` and ``sequence.mode``.
    rng : numpy.random.Generator
        The only source of randomness (sensor noise).
    sink : callable, optional
        Called with each period's ``StepRecord`` as soon as it is complete.
    keep_records : bool
        Also return every record in the result (tests use this).
    should_stop : callable, optional
        Polled every period; a True answer ends the run early and cleanly.

    Returns
    -------
    RunResult
    """
    P = rover.positions
    N = rover.n_wheels
    limits = rover.steering
    T = rover.controller.T
    periods = int(round(sequence.duration / T))
    events = sequence.events
    first = events[0]
    target = event_target(first.icr, 0.0, 0.0)
    angles0 = kin.steering_angles_from_n(P, target.n)
    state = ActuatorState(angles0.copy(), np.zeros(N), np.zeros(N))
    controller.reset(angles0.copy(), target)

    metrics = _Metrics(N, limits.max_rate, limits.max_accel, T)
    arrivals: list[_Arrival] = []
    records: list[StepRecord] = []
    next_event = 0
    fit_n = target.n
    noise = rover.sensors
    completed = 0
    pose = np.zeros(3)
    deactivations: list[dict] = []
    active = np.ones(N, dtype=bool)
    faults = _FaultSchedule(rover)
    # The contact model, checked once here instead of every period (solve_contact).
    params = rover.contact
    c_lat = float(params.lateral_stiffness)
    c_long = float(params.longitudinal_stiffness)
    rr = float(params.rolling_resistance)
    if not all(math.isfinite(v) and v >= 0.0 for v in (c_lat, c_long, rr)):
        solve_contact(P, state.angle, np.zeros(N), params)  # raises the ValueError
    length = _rms_radius(P)
    for k in range(periods):
        if should_stop is not None and should_stop():
            break
        t = k * T
        fired = []
        while next_event < len(events) and events[next_event].t <= t + 1e-9:
            ev = events[next_event]
            target = event_target(ev.icr, ev.speed, ev.t)
            controller.set_target(target)
            goal = kin.steering_angles_from_n(P, target.n)
            arrivals.append(
                _Arrival(ev.t, goal, rest_to_rest_time(goal - state.angle, limits), ev.icr)
            )
            fired.append(next_event)
            next_event += 1

        mobility, sensed = faults(t)
        measured_angle = state.angle + noise.angle_noise * rng.standard_normal(N)
        measured_rate = state.rate + noise.rate_noise * rng.standard_normal(N)
        all_sensed = sensed.all()
        if not all_sensed:
            measured_angle = np.where(sensed, measured_angle, np.nan)
            measured_rate = np.where(sensed, measured_rate, np.nan)
        measurement = Measurement(t, measured_angle, measured_rate)
        command = controller.step(measurement)

        icr = command.icr
        k_scale = _safe_scale(icr, target.speed, sequence.mode)
        steer_for_drive = measured_angle
        if not (all_sensed and np.isfinite(measured_angle).all()):
            steer_for_drive = np.where(
                np.isfinite(measured_angle), measured_angle, kin.steering_angles_from_n(P, icr)
            )
        drive = _drive_speeds_checked(P, steer_for_drive, icr, k_scale)

        active = np.ones(N, dtype=bool) if command.active is None else command.active
        infeasible_cmd = command_infeasible(command.rate, state.profile_rate, limits, T)
        saturated = bool((infeasible_cmd & active).any())
        new_state = step_actuators(state, command.rate, limits, T, mobility=mobility)
        # A faulty mechanism's abrupt stop is the fault's, not the controller's.
        healthy = (mobility == 1.0) & active
        metrics.add_motion(state, new_state, healthy)
        state = new_state
        # The drive speeds act on the wheels as they stand after the steering move.
        if np.isfinite(state.angle).all() and np.isfinite(drive).all():
            twist, _, lateral, longitudinal, effort = _solve_contact(
                P, state.angle, drive, c_lat, c_long, rr, length
            )
            for a in (twist, lateral, longitudinal):
                a.setflags(write=False)
        else:  # solve_contact raises the ValueError
            result = solve_contact(P, state.angle, drive, params)
            twist, lateral = result.twist, result.lateral
            longitudinal, effort = result.longitudinal, result.drive_effort
        pose = np.array(_integrate_pose(*pose.tolist(), *twist.tolist(), T))
        metrics.add_contact(lateral, effort)

        # The fast fit: it agrees with fit_icr to ~1e-12 rad, which no metric
        # resolves, and nothing here feeds back into the control loop.
        if active.all():
            fit_n, rmse = kin.fit_icr_rmse(P, state.angle, fit_n, iterations=8)
        else:
            fit_n, rmse = kin.fit_icr_rmse(P[active], state.angle[active], fit_n, iterations=8)
        if command.estimate is not None:
            metrics.add_estimate(kin.sphere_distance(command.estimate.n, fit_n))
        for wheel, _ in command.detections:
            deactivations.append({"wheel": rover.wheel_names[wheel], "t": t})
        t_end = (k + 1) * T
        metrics.add_step(rmse, saturated, command.infeasible)
        if arrivals:
            arr = arrivals[-1]
            arr.rmse_sum += rmse
            arr.periods += 1
            arr.saturated += int(saturated)
            if arr.arrival_s is None and _arrived(state, arr.target_angles, active):
                arr.arrival_s = round(max(0.0, t_end - arr.t), 9)

        record = StepRecord(
            t=t,
            t_end=t_end,
            measured_angle=measured_angle,
            measured_rate=measured_rate,
            command_rate=command.rate,
            command_angle=command.angle,
            actual_angle=state.angle,
            actual_rate=state.rate,
            target_n=target.n,
            plan=command.plan,
            drive_speed=drive,
            fit_n=fit_n,
            rmse=rmse,
            saturated=saturated,
            infeasible=command.infeasible,
            active=active,
            events=tuple(fired),
            lateral=lateral,
            longitudinal=longitudinal,
            twist=twist,
            pose=pose,
            estimate=command.estimate,
            estimate_cov=command.estimate_cov,
            detections=command.detections,
        )
        if sink is not None:
            sink(record)
        if keep_records:
            records.append(record)
        completed += 1

    final_target = kin.steering_angles_from_n(P, target.n)
    final_error = float(np.max(np.abs(state.angle - final_target)[active]))
    summary = metrics.summary()
    summary.update(
        controller=controller.name,
        sequence=sequence.name,
        mode=sequence.mode,
        periods=completed,
        duration_s=completed * T,
        final_error_deg=math.degrees(final_error),
        deactivations=deactivations,
        arrivals=[
            {
                "t": a.t,
                "target": _icr_text(a.icr),
                "arrival_s": a.arrival_s,
                "lower_bound_s": a.lower_bound_s,
                # Over the event's window, until the next event.
                "rmse_mean_deg": math.degrees(a.rmse_sum / a.periods) if a.periods else 0.0,
                "commands_saturated": a.saturated,
            }
            for a in arrivals
        ],
    )
    return RunResult(summary=summary, periods=completed, records=records)


def _icr_text(icr: tuple[float, float]) -> str:
    return (
        "("
        + ", ".join("∞" if c == math.inf else "-∞" if c == -math.inf else f"{c:g}" for c in icr)
        + ")"
    )


def _safe_scale(n: np.ndarray, speed: float, mode: str) -> float:
    """``icr_scale``, but 0 where the ICR gives the speed no meaning.

    The centre does not translate about an Ackermann ICR at the centre, and a
    point-turn ICR at infinity has no yaw rate; a fitted or planned ICR can pass
    there for a period, and the rover then simply does not drive. (So is an input
    ``icr_scale`` rejects: a non-finite ``n`` or speed, or an unknown mode.)
    """
    nv = np.asarray(n, dtype=float)
    speed = float(speed)
    if (
        nv.shape != (3,)
        or not math.isfinite(speed)
        or mode not in (ACKERMANN, POINT_TURN)
        or not all(math.isfinite(c) for c in nv.tolist())
    ):
        return 0.0
    try:
        return _icr_scale(nv, speed, mode)
    except ValueError:
        return 0.0


def _drive_speeds_checked(P: np.ndarray, steer: np.ndarray, n: np.ndarray, k: float):
    """``drive_speeds_from_icr``, its checks reduced to what can fail here."""
    nv = np.asarray(n, dtype=float)
    if nv.shape == (3,) and np.isfinite(nv).all() and np.isfinite(steer).all():
        nx, ny, nz = nv.tolist()
        return _drive_speeds(P, steer, nx, ny, nz, float(k))
    return drive_speeds_from_icr(P, steer, n, k)  # raises the ValueError


def _arrived(state: ActuatorState, goal: np.ndarray, active: np.ndarray) -> bool:
    return bool(
        np.all(np.abs(state.angle - goal)[active] <= ARRIVAL_ANGLE)
        and np.all(np.abs(state.rate)[active] < ARRIVAL_RATE)
    )


class _Metrics:
    """Running totals for the summary."""

    def __init__(self, N: int, max_rate: float, max_accel: float, T: float) -> None:
        self.max_rate = max_rate
        self.max_accel = max_accel
        self.T = T
        self.rmse_sum = 0.0
        self.rmse_max = 0.0
        self.steps = 0
        self.saturated = 0
        self.infeasible = 0
        self.rate_peak = 0.0
        self.accel_peak = 0.0
        self.lateral_sum = 0.0
        self.lateral_count = 0
        self.effort = 0.0
        self.estimate_sum = 0.0
        self.estimate_max = 0.0
        self.estimate_count = 0

    def add_motion(self, before: ActuatorState, after: ActuatorState, healthy) -> None:
        if healthy.all():
            rate, previous = after.rate, before.rate
        elif healthy.any():
            rate, previous = after.rate[healthy], before.rate[healthy]
        else:
            return
        self.rate_peak = max(self.rate_peak, float(np.abs(rate).max()))
        self.accel_peak = max(self.accel_peak, float((np.abs(rate - previous) / self.T).max()))

    def add_estimate(self, distance: float) -> None:
        self.estimate_sum += distance
        self.estimate_max = max(self.estimate_max, distance)
        self.estimate_count += 1

    def add_contact(self, lateral: np.ndarray, effort: np.ndarray) -> None:
        self.lateral_sum += float(np.sum(np.abs(lateral)))
        self.lateral_count += lateral.size
        self.effort += float(np.sum(effort)) * self.T

    def add_step(self, rmse: float, saturated: bool, infeasible: bool) -> None:
        self.rmse_sum += rmse
        self.rmse_max = max(self.rmse_max, rmse)
        self.steps += 1
        self.saturated += int(saturated)
        self.infeasible += int(infeasible)

    def summary(self) -> dict:
        mean = self.rmse_sum / self.steps if self.steps else 0.0
        extra = {}
        if self.estimate_count:
            extra["estimate_error"] = {
                "mean": self.estimate_sum / self.estimate_count,
                "max": self.estimate_max,
            }
        return extra | {
            "steering_rmse_deg": {"mean": math.degrees(mean), "max": math.degrees(self.rmse_max)},
            "limits": {
                "max_rate_ratio": self.rate_peak / self.max_rate,
                "max_accel_ratio": self.accel_peak / self.max_accel,
            },
            "commands_saturated": self.saturated,
            "plan_infeasible": self.infeasible,
            "lateral_force_n": {
                "mean": self.lateral_sum / self.lateral_count if self.lateral_count else 0.0
            },
            "drive_effort": self.effort,
        }
