"""The simulation loop: events → sensors → controller → plant → metrics.

Pure: it takes validated dataclasses and a ``numpy.random.Generator`` and hands one
``StepRecord`` per period to a caller-supplied sink (the CLI's MCAP writer, a test's
list, or nothing). It returns the run's summary as plain data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from . import kinematics as kin
from .bounds import arrival_bounds
from .contact import _drive_speeds, _icr_scale, drive_speeds_from_icr
from .control_types import ChartState, Command, Controller, Measurement, Target
from .metrics import (
    ARRIVAL_ANGLE,
    ARRIVAL_RATE,
    Arrival,
    Totals,
    add_drive,
    add_estimate,
    add_period,
    arrival_step,
    arrivals_summary,
    commanded_centre_speed,
    commands_saturated,
    motion_peaks,
    summary,
    true_fit,
)
from .model import (
    ACKERMANN,
    FAULT_BLOCKED,
    FAULT_SLOW,
    POINT_TURN,
    Rover,
    Sequence,
    SteeringLimits,
    event_due,
    period_count,
)
from .plant import (
    ContactModel,
    FaultSchedule,
    PlantModel,
    PlantState,
    acting_command,
    contact_model,
    drive_step,
    fault_effects,
    fault_schedule,
    plant_initial,
    plant_model,
    plant_step,
)
from .sensors import measure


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
        ICR fitted to the actual angles (docs/theory.md §9).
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
        Contact-MODEL wheel forces over the period, N (docs/theory.md §10).
    twist : (3,) ndarray
        Contact-model body twist ``(v_x, v_y, omega_z)``, m/s, m/s, rad/s.
    pose : (3,) ndarray
        Odometry ``(x, y, yaw)`` in the world (odom) frame at ``t_end``, m, m, rad.
    estimate : ChartState or None
        The controller's ICR estimate this period, and ``estimate_cov`` (4, 4).
    detections : tuple of (int, str)
        Wheels the controller deactivated this period, with the reason.
    route : str
        The run-time frontier guard's choice at the last new target
        (``Command.route``).
    reactivations : tuple of (int, str)
        Wheels the controller let back this period, with the reason.
    status : str
        Why the controller held its wheels this period; empty when it steered.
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
    route: str = "nearest"
    reactivations: tuple[tuple[int, str], ...] = ()
    status: str = ""


@dataclass
class RunResult:
    """Summary of a run, plain data ready for JSON (SI units, degrees where named)."""

    summary: dict
    periods: int
    records: list[StepRecord] = field(default_factory=list)


def event_target(event_icr: tuple[float, float], speed: float, t: float) -> Target:
    """The controller's target for an event (homogeneous ICR, docs/theory.md §2)."""
    return Target(n=kin.icr_to_n(event_icr), speed=float(speed), t=float(t))


@dataclass(frozen=True)
class _Context:
    """What stays fixed during a run, prepared once from the validated inputs."""

    rover: Rover
    sequence: Sequence
    positions: np.ndarray
    limits: SteeringLimits
    plant: PlantModel
    T: float
    periods: int
    faults: FaultSchedule
    contact: ContactModel


@dataclass(frozen=True)
class _Run:
    """The loop's state between periods (the plant's, the target's, the metrics')."""

    plant: PlantState
    target: Target
    fit_n: np.ndarray
    active: np.ndarray
    pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    totals: Totals = field(default_factory=Totals)
    arrivals: tuple[Arrival, ...] = ()
    deactivations: tuple[dict, ...] = ()
    reactivations: tuple[dict, ...] = ()
    next_event: int = 0
    completed: int = 0
    drive: np.ndarray | None = None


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

    Each period: events → sensors → controller → plant → metrics (``_period``).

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
    T = rover.controller.T
    ctx = _Context(
        rover=rover,
        sequence=sequence,
        positions=P,
        limits=rover.steering,
        plant=plant_model(rover),
        T=T,
        periods=period_count(sequence.duration, T),
        faults=fault_schedule(rover),
        contact=contact_model(P, rover.contact),
    )
    target = event_target(sequence.events[0].icr, 0.0, 0.0)
    plant = plant_initial(kin.steering_angles_from_n(P, target.n), ctx.plant)
    controller.reset(plant.angle.copy(), target)
    run = _Run(plant, target, target.n, np.ones(rover.n_wheels, dtype=bool))
    records: list[StepRecord] = []
    for k in range(ctx.periods):
        if should_stop is not None and should_stop():
            break
        run, record = _period(ctx, run, controller, rng, k)
        if sink is not None:
            sink(record)
        if keep_records:
            records.append(record)
    return RunResult(
        summary=_summary(ctx, run, controller.name), periods=run.completed, records=records
    )


def _period(
    ctx: _Context, run: _Run, controller: Controller, rng: np.random.Generator, k: int
) -> tuple[_Run, StepRecord]:
    """One period ``[k T, (k + 1) T)`` of the loop."""
    T, t, t_end = ctx.T, k * ctx.T, (k + 1) * ctx.T
    run, fired = _dispatch(ctx, run, controller, t)
    mobility, sensed = fault_effects(ctx.faults, t)
    truth = ctx.plant
    measurement = measure(
        t, run.plant.angle, run.plant.rate, sensed, ctx.rover.sensors, rng, truth.quantization
    )
    command, drive = _control(ctx, controller, measurement, run.target)
    active = np.ones_like(run.active) if command.active is None else command.active
    units = run.plant.units
    acting = acting_command(run.plant, command.rate)
    saturated = commands_saturated(acting, units.profile_rate, truth.limits, T, active)

    plant = plant_step(truth, run.plant, command.rate, T, mobility)
    # The drive speeds act on the wheels as they stand after the steering move.
    contact = drive_step(ctx.contact, plant.angle, drive, run.pose, T)

    fit_n, rmse = true_fit(ctx.positions, plant.angle, active, run.fit_n)
    # A faulty mechanism's abrupt stop is the fault's, not the controller's.
    healthy = (mobility == 1.0) & active
    totals = add_period(
        run.totals,
        rmse=rmse,
        saturated=saturated,
        infeasible=command.infeasible,
        peaks=motion_peaks(units.rate, plant.units.rate, healthy, T),
        lateral=contact.lateral,
        effort=contact.effort,
        T=T,
    )
    totals = add_drive(
        totals,
        commanded_speed=commanded_centre_speed(
            _safe_scale(run.target.n, run.target.speed, ctx.sequence.mode), run.target.n
        ),
        twist=contact.twist,
        drive=drive,
        previous_drive=np.zeros_like(drive) if run.drive is None else run.drive,
        rmse=rmse,
        T=T,
    )
    if command.estimate is not None:
        totals = add_estimate(totals, kin.sphere_distance(command.estimate.n, fit_n))
    arrivals = run.arrivals
    if arrivals:
        last = arrival_step(
            arrivals[-1],
            rmse=rmse,
            saturated=saturated,
            angle=plant.angle,
            rate=plant.rate,
            active=active,
            t_end=t_end,
            T=T,
            state_at=_inside(truth, run.plant, command.rate, mobility),
        )
        arrivals = (*arrivals[:-1], last)
    names = ctx.rover.wheel_names
    lost = tuple({"wheel": names[wheel], "t": t} for wheel, _ in command.detections)
    back = tuple({"wheel": names[wheel], "t": t} for wheel, _ in command.reactivations)
    run = replace(
        run,
        plant=plant,
        fit_n=fit_n,
        active=active,
        pose=contact.pose,
        totals=totals,
        arrivals=arrivals,
        deactivations=run.deactivations + lost,
        reactivations=run.reactivations + back,
        completed=run.completed + 1,
        drive=drive,
    )
    record = _record(t, t_end, measurement, command, drive, run, contact, rmse, saturated, fired)
    return run, record


def _inside(model: PlantModel, state: PlantState, command: np.ndarray, mobility: np.ndarray):
    """The true ``(angle, rate)`` ``h`` s into the period: the plant's step for ``h``."""

    def state_at(h: float) -> tuple[np.ndarray, np.ndarray]:
        inside = plant_step(model, state, command, h, mobility)
        return inside.angle, inside.rate

    return state_at


def _dispatch(
    ctx: _Context, run: _Run, controller: Controller, t: float
) -> tuple[_Run, tuple[int, ...]]:
    """Hand the controller every event due by ``t``; open each one's arrival window."""
    events = ctx.sequence.events
    i, target, arrivals = run.next_event, run.target, run.arrivals
    first = i
    while i < len(events) and event_due(events[i].t, t):
        ev = events[i]
        target = event_target(ev.icr, ev.speed, ev.t)
        controller.set_target(target)
        goal = kin.steering_angles_from_n(ctx.positions, target.n)
        wheels = _event_bounds(ctx, run.plant, goal, t)
        bound = float(wheels[run.active].max()) if run.active.any() else 0.0
        arrivals = (*arrivals, Arrival(ev.t, goal, bound, ev.icr, wheel_bounds=wheels))
        i += 1
    if i == first:
        return run, ()
    return replace(run, target=target, arrivals=arrivals, next_event=i), tuple(range(first, i))


def _event_bounds(ctx: _Context, plant: PlantState, goal: np.ndarray, t: float) -> np.ndarray:
    """Each wheel's least time into its arrival set from the true state (core/bounds).

    From the motor side of each unit under its TRUE limits. A backlash widens the
    band by half its play and, like a blocked or slow fault (which stops a unit at
    once), leaves only reaching the band as the bound (README, "Arrival and its
    lower bound").
    """
    model = ctx.plant
    index = {name: i for i, name in enumerate(ctx.rover.wheel_names)}
    free = model.backlash > 0.0
    for fault in ctx.rover.faults:
        ended = fault.until is not None and t >= fault.until  # a slow unit that recovered
        if fault.kind in (FAULT_BLOCKED, FAULT_SLOW) and not ended:
            free = free.copy()
            free[index[fault.wheel]] = True
    return arrival_bounds(
        plant.units.angle,
        plant.units.rate,
        goal,
        model.max_rate,
        model.max_accel,
        model.min_angle,
        model.max_angle,
        ARRIVAL_ANGLE + 0.5 * model.backlash,
        ARRIVAL_RATE,
        free,
    )


def _control(
    ctx: _Context, controller: Controller, measurement: Measurement, target: Target
) -> tuple[Command, np.ndarray]:
    """The controller's steering command and the drive speeds synchronized to its ICR.

    The drive speeds follow the measured angles (docs/theory.md §8); a wheel without a
    measurement takes the angle of the command's ICR. The speed is the event's unless
    the controller asks for its own (``Command.speed``, stop-and-steer).
    """
    command = controller.step(measurement)
    icr = command.icr
    speed = target.speed if command.speed is None else command.speed
    k_scale = _safe_scale(icr, speed, ctx.sequence.mode)
    steer = measurement.angle
    if not np.isfinite(steer).all():
        steer = np.where(np.isfinite(steer), steer, kin.steering_angles_from_n(ctx.positions, icr))
    return command, _drive_speeds_checked(ctx.positions, steer, icr, k_scale)


def _record(t, t_end, measurement, command, drive, run, contact, rmse, saturated, fired):
    """The period's ``StepRecord`` (``run`` is the state at ``t_end``)."""
    return StepRecord(
        t=t,
        t_end=t_end,
        measured_angle=measurement.angle,
        measured_rate=measurement.rate,
        command_rate=command.rate,
        command_angle=command.angle,
        actual_angle=run.plant.angle,
        actual_rate=run.plant.rate,
        target_n=run.target.n,
        plan=command.plan,
        drive_speed=drive,
        fit_n=run.fit_n,
        rmse=rmse,
        saturated=saturated,
        infeasible=command.infeasible,
        active=run.active,
        events=fired,
        lateral=contact.lateral,
        longitudinal=contact.longitudinal,
        twist=contact.twist,
        pose=contact.pose,
        estimate=command.estimate,
        estimate_cov=command.estimate_cov,
        detections=command.detections,
        route=command.route,
        reactivations=command.reactivations,
        status=command.status,
    )


def _summary(ctx: _Context, run: _Run, name: str) -> dict:
    """The run's summary: metrics, final error, deactivations, arrivals."""
    final_target = kin.steering_angles_from_n(ctx.positions, run.target.n)
    final_error = float(np.max(np.abs(kin.wrap_axis(run.plant.angle - final_target))[run.active]))
    return summary(run.totals, ctx.limits, ctx.rover.drive) | dict(
        controller=name,
        sequence=ctx.sequence.name,
        mode=ctx.sequence.mode,
        periods=run.completed,
        duration_s=run.completed * ctx.T,
        final_error_deg=math.degrees(final_error),
        deactivations=list(run.deactivations),
        reactivations=list(run.reactivations),
        arrivals=arrivals_summary(list(run.arrivals)),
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
