"""Metrics and arrivals of a run, read from the plant's true state only.

Running totals are frozen dataclasses that each period replaces; the summary turns
them into plain data (SI units, degrees where the key says so).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from . import kinematics as kin
from .actuators import infeasible_for
from .model import DriveLimits, SteeringLimits

#: A transition has arrived when every active wheel is this close to its goal ...
ARRIVAL_ANGLE = math.radians(0.5)
#: ... and turning slower than this, rad/s.
ARRIVAL_RATE = 0.005
#: Steps into which the period that first meets the criterion is cut to find when,
#: inside it, the criterion began to hold (README, "Arrival and its lower bound").
ARRIVAL_SUBSTEPS = 40

#: The true ``(angle, rate)`` ((N,) each, rad and rad/s) ``h`` s into the period.
StateAt = Callable[[float], tuple[np.ndarray, np.ndarray]]


def true_fit(
    positions: np.ndarray, angle: np.ndarray, active: np.ndarray, n0: np.ndarray
) -> tuple[np.ndarray, float]:
    """ICR fitted to the true angles of the active wheels, and their RMSE (docs/theory.md §9).

    Parameters
    ----------
    positions : (N, 2) ndarray
        m, body frame.
    angle : (N,) ndarray
        True steering angles, rad.
    active : (N,) ndarray of bool
    n0 : (3,) ndarray
        Start of the fit (last period's ICR).

    Returns
    -------
    n : (3,) ndarray
    rmse : float
        rad.
    """
    # Eight warm-started iterations: the true angles change little in one period.
    if active.all():
        return kin.fit_icr_rmse(positions, angle, n0, iterations=8)
    return kin.fit_icr_rmse(positions[active], angle[active], n0, iterations=8)


def commands_saturated(
    command: np.ndarray,
    profile_rate: np.ndarray,
    limits: tuple[np.ndarray, np.ndarray],
    T: float,
    active: np.ndarray,
) -> bool:
    """Whether some active wheel's command is infeasible for its true unit this period.

    ``command`` is the (N,) command acting on the units (rad/s), ``profile_rate`` the
    units' profile speeds at the start of the period, ``limits`` the true
    ``(Omega_max, A_max)`` of each unit ((N,) each).
    """
    max_rate, max_accel = limits
    return bool((infeasible_for(command, profile_rate, max_rate, max_accel, T) & active).any())


def motion_peaks(
    before: np.ndarray, after: np.ndarray, healthy: np.ndarray, T: float
) -> tuple[float, float]:
    """Largest true rate (rad/s) and rate change per period (rad/s^2) of healthy wheels.

    ``before`` and ``after`` are the (N,) true rates at the start and end of the period;
    (0, 0) when no wheel is healthy.
    """
    if healthy.all():
        rate, previous = after, before
    elif healthy.any():
        rate, previous = after[healthy], before[healthy]
    else:
        return 0.0, 0.0
    return float(np.abs(rate).max()), float((np.abs(rate - previous) / T).max())


@dataclass(frozen=True)
class Totals:
    """Running totals of a run (rad, N, J)."""

    steps: int = 0
    rmse_sum: float = 0.0
    rmse_max: float = 0.0
    saturated: int = 0
    infeasible: int = 0
    rate_peak: float = 0.0
    accel_peak: float = 0.0
    lateral_sum: float = 0.0
    lateral_count: int = 0
    effort: float = 0.0
    estimate_sum: float = 0.0
    estimate_max: float = 0.0
    estimate_count: int = 0
    commanded_distance: float = 0.0
    covered_distance: float = 0.0
    rolling_steps: int = 0
    rolling_rmse_sum: float = 0.0
    drive_speed_peak: float = 0.0
    drive_accel_peak: float = 0.0


def add_period(
    totals: Totals,
    *,
    rmse: float,
    saturated: bool,
    infeasible: bool,
    peaks: tuple[float, float],
    lateral: np.ndarray,
    effort: np.ndarray,
    T: float,
) -> Totals:
    """``totals`` with one more period: its RMSE (rad), flags, peaks, forces (N)."""
    return replace(
        totals,
        steps=totals.steps + 1,
        rmse_sum=totals.rmse_sum + rmse,
        rmse_max=max(totals.rmse_max, rmse),
        saturated=totals.saturated + int(saturated),
        infeasible=totals.infeasible + int(infeasible),
        rate_peak=max(totals.rate_peak, peaks[0]),
        accel_peak=max(totals.accel_peak, peaks[1]),
        lateral_sum=totals.lateral_sum + float(np.sum(np.abs(lateral))),
        lateral_count=totals.lateral_count + lateral.size,
        effort=totals.effort + float(np.sum(effort)) * T,
    )


def add_drive(
    totals: Totals,
    *,
    commanded_speed: float,
    twist: np.ndarray,
    drive: np.ndarray,
    previous_drive: np.ndarray,
    rmse: float,
    T: float,
) -> Totals:
    """``totals`` with one more period of driving.

    Parameters
    ----------
    commanded_speed : float
        Speed of the rover centre the event commands (:func:`commanded_centre_speed`),
        m/s.
    twist : (3,) ndarray
        Body twist over the period ``(v_x, v_y, omega_z)``, m/s, m/s, rad/s.
    drive, previous_drive : (N,) ndarray
        Drive speed of every wheel this period and the last, m/s.
    rmse : float
        This period's steering RMSE, rad; it counts toward the rolling RMSE when some
        wheel rolls.
    T : float
        Period, s.
    """
    rolling = bool(np.any(drive != 0.0))
    return replace(
        totals,
        commanded_distance=totals.commanded_distance + abs(commanded_speed) * T,
        covered_distance=totals.covered_distance + math.hypot(twist[0], twist[1]) * T,
        rolling_steps=totals.rolling_steps + int(rolling),
        rolling_rmse_sum=totals.rolling_rmse_sum + (rmse if rolling else 0.0),
        drive_speed_peak=max(totals.drive_speed_peak, float(np.max(np.abs(drive)))),
        drive_accel_peak=max(
            totals.drive_accel_peak, float(np.max(np.abs(drive - previous_drive))) / T
        ),
    )


def commanded_centre_speed(k: float, n: np.ndarray) -> float:
    """Speed of the rover centre about the ICR ``n`` at scale ``k`` (docs/theory.md §8), m/s.

    The body twist is ``k (n_y, -n_x, n_z)``, so the centre moves at
    ``|k| |(n_x, n_y)|``: the event's speed in Ackermann mode, the yaw rate times the
    ICR's distance from the centre in point turn.
    """
    return abs(k) * math.hypot(float(n[0]), float(n[1]))


def add_estimate(totals: Totals, distance: float) -> Totals:
    """``totals`` with one more ICR-estimate error, rad on the unit sphere."""
    return replace(
        totals,
        estimate_sum=totals.estimate_sum + distance,
        estimate_max=max(totals.estimate_max, distance),
        estimate_count=totals.estimate_count + 1,
    )


def summary(totals: Totals, limits: SteeringLimits, drive: DriveLimits) -> dict:
    """The run's metrics as plain data; ``limits.*`` and ``drive_limits.*`` are ratios
    to ``limits`` and ``drive``."""
    mean = totals.rmse_sum / totals.steps if totals.steps else 0.0
    extra = {}
    if totals.estimate_count:
        # Degrees, like every angle a person reads in the summary.
        extra["estimate_error_deg"] = {
            "mean": math.degrees(totals.estimate_sum / totals.estimate_count),
            "max": math.degrees(totals.estimate_max),
        }
    lateral = totals.lateral_sum / totals.lateral_count if totals.lateral_count else 0.0
    rolling = totals.rolling_rmse_sum / totals.rolling_steps if totals.rolling_steps else 0.0
    return extra | {
        "steering_rmse_deg": {"mean": math.degrees(mean), "max": math.degrees(totals.rmse_max)},
        "limits": {
            "max_rate_ratio": totals.rate_peak / limits.max_rate,
            "max_accel_ratio": totals.accel_peak / limits.max_accel,
        },
        "commands_saturated": totals.saturated,
        "plan_infeasible": totals.infeasible,
        "lateral_force_n": {"mean": lateral},
        "drive_effort": totals.effort,
        # The centre's commanded path length minus the one it covered (docs/results.md).
        "distance_lost_m": totals.commanded_distance - totals.covered_distance,
        "distance_commanded_m": totals.commanded_distance,
        # Over the periods in which some wheel rolls: misalignment that can load them.
        "steering_rmse_rolling_deg": math.degrees(rolling),
        "drive_limits": {
            "max_speed_ratio": totals.drive_speed_peak / drive.max_speed,
            "max_accel_ratio": totals.drive_accel_peak / drive.max_accel,
        },
    }


@dataclass(frozen=True)
class Arrival:
    """One event's transition window.

    Attributes
    ----------
    t : float
        Event time, s.
    target_angles : (N,) ndarray
        Goal angles, rad.
    lower_bound_s : float
        Lower bound on the transition time, s: the largest of ``wheel_bounds`` over
        the wheels active at arrival (or, until then, now).
    icr : tuple of float
        The event's ICR, m.
    arrival_s : float
        Time from the event to arrival, s; NaN until it arrives.
    rmse_sum : float
        Sum of the per-period RMSE over the window, rad.
    periods, saturated : int
        Periods in the window, and those with a saturated command.
    wheel_bounds : (N,) ndarray
        Each wheel's least time into its arrival set from its state at the event,
        s (``bounds.arrival_bounds``); empty keeps ``lower_bound_s`` as given.
    """

    t: float
    target_angles: np.ndarray
    lower_bound_s: float
    icr: tuple[float, float]
    arrival_s: float = math.nan
    rmse_sum: float = 0.0
    periods: int = 0
    saturated: int = 0
    wheel_bounds: np.ndarray = field(default_factory=lambda: np.zeros(0))


#: Rounding allowed when arrival is checked against its bound, s.
BOUND_SLACK = 1e-6


def arrived(angle: np.ndarray, rate: np.ndarray, goal: np.ndarray, active: np.ndarray) -> bool:
    """Whether every active wheel is within ``ARRIVAL_ANGLE`` of ``goal`` and at rest."""
    return bool(
        np.all(np.abs(kin.wrap_axis(angle - goal))[active] <= ARRIVAL_ANGLE)
        and np.all(np.abs(rate)[active] < ARRIVAL_RATE)
    )


def held_since(
    state_at: StateAt, goal: np.ndarray, active: np.ndarray, T: float, steps: int
) -> float:
    """How far into a period the arrival criterion began to hold, s.

    The period ``[t, t + T]`` meets the criterion at its end; its states at
    ``h = T k / steps`` are checked from the end back, and the earliest ``h`` from which
    every checked state meets it is returned (``T`` when only the end does). So an
    arrival is found to ``T / steps``, not to a whole period.

    Parameters
    ----------
    state_at : callable
        ``h -> (angle, rate)``, the true wheel angles (rad) and rates (rad/s), each
        (N,), ``h`` s into the period (the plant's own step for ``h``).
    goal : (N,) ndarray
        Goal angles, rad.
    active : (N,) ndarray of bool
    T : float
        Period, s.
    steps : int
        Sub-steps of the period, >= 1.
    """
    held = T
    for k in range(steps - 1, 0, -1):
        h = T * k / steps
        if not arrived(*state_at(h), goal, active):
            break
        held = h
    return held


def arrival_step(
    arrival: Arrival,
    *,
    rmse: float,
    saturated: bool,
    angle: np.ndarray,
    rate: np.ndarray,
    active: np.ndarray,
    t_end: float,
    T: float,
    state_at: StateAt,
) -> Arrival:
    """``arrival`` after one more period ``[t_end - T, t_end]`` with true ``angle``/``rate``.

    The first period whose end meets the criterion times the arrival, at the sub-step
    from which the criterion has held inside it (:func:`held_since`,
    ``ARRIVAL_SUBSTEPS``; ``state_at`` is the plant inside the period).
    """
    arrival_s, bound = arrival.arrival_s, arrival.lower_bound_s
    if math.isnan(arrival_s):
        if arrival.wheel_bounds.size:  # over the wheels active now
            b = arrival.wheel_bounds[active]
            bound = float(b.max()) if b.size else 0.0
        if arrived(angle, rate, arrival.target_angles, active):
            since = held_since(state_at, arrival.target_angles, active, T, ARRIVAL_SUBSTEPS)
            arrival_s = round(max(0.0, t_end - T + since - arrival.t), 9)
            # The bound is a bound (README, "Arrival and its lower bound"): beating
            # it means the bound or the plant is wrong, never a fast controller.
            assert arrival_s >= bound - BOUND_SLACK, (
                f"arrival {arrival_s} s beats its lower bound {bound} s (event at {arrival.t} s)"
            )
    return replace(
        arrival,
        arrival_s=arrival_s,
        lower_bound_s=bound,
        rmse_sum=arrival.rmse_sum + rmse,
        periods=arrival.periods + 1,
        saturated=arrival.saturated + int(saturated),
    )


def arrivals_summary(arrivals: list[Arrival]) -> list[dict]:
    """Each transition as plain data; ``arrival_s`` is None if it never arrived."""
    return [
        {
            "t": a.t,
            "target": icr_text(a.icr),
            "arrival_s": None if math.isnan(a.arrival_s) else a.arrival_s,
            "lower_bound_s": a.lower_bound_s,
            # Over the event's window, until the next event.
            "rmse_mean_deg": math.degrees(a.rmse_sum / a.periods) if a.periods else 0.0,
            "commands_saturated": a.saturated,
        }
        for a in arrivals
    ]


def icr_text(icr: tuple[float, float]) -> str:
    """An ICR ``(x, y)`` as text, with ∞ for infinite coordinates."""
    return (
        "("
        + ", ".join("∞" if c == math.inf else "-∞" if c == -math.inf else f"{c:g}" for c in icr)
        + ")"
    )
