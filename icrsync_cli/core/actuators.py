"""Velocity-commanded, acceleration-limited steering units (paper §II-D, Fig. 7).

Each unit's profile generator ramps its speed at ``A_max`` toward the commanded speed
(clipped to ``±Omega_max``) and then holds it. The ramp is integrated exactly within a
period. The steering angle stops at the mechanical range limits. Faults act on the
mechanism, not on the profile generator: a blocked unit does not move, a slow unit
moves at a fraction of its profile speed.

Every function is elementwise numpy: the arrays' last axis is the wheels, and any
leading axes (runs) broadcast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bounds import time_into_band
from .model import SteeringLimits


def _clip(x, lo, hi):
    """``np.clip(x, lo, hi)`` for ``lo <= hi`` (NaN stays NaN), without its wrapper's
    microseconds: the functions here run every period on arrays of a few wheels."""
    return np.minimum(np.maximum(x, lo), hi)


@dataclass(frozen=True)
class ActuatorState:
    """State of all steering units.

    Attributes
    ----------
    angle : (N,) ndarray
        Actual steering angles, rad, body frame.
    rate : (N,) ndarray
        Actual steering rates, rad/s.
    profile_rate : (N,) ndarray
        Speed of each unit's ramp profile generator, rad/s. Equal to ``rate`` for a
        healthy unit.
    """

    angle: np.ndarray
    rate: np.ndarray
    profile_rate: np.ndarray


def ramp_profile(
    rate: np.ndarray, target: np.ndarray, accel: float, T: float
) -> tuple[np.ndarray, np.ndarray]:
    """Speed at the end of a period and distance covered, ramping at ``accel``.

    Parameters
    ----------
    rate : (N,) ndarray
        Speed at the start of the period, rad/s.
    target : (N,) ndarray
        Speed the ramp heads for, rad/s.
    accel : float or (N,) ndarray
        Ramp acceleration magnitude, rad/s^2 (one per wheel, or one for all).
    T : float
        Period, s.

    Returns
    -------
    end_rate : (N,) ndarray
        rad/s.
    distance : (N,) ndarray
        Angle covered, rad.
    """
    diff = target - rate
    t_ramp = np.minimum(np.abs(diff) / accel, T)
    signed = np.sign(diff) * accel
    end_rate = rate + signed * t_ramp
    distance = rate * t_ramp + 0.5 * signed * (t_ramp * t_ramp) + end_rate * (T - t_ramp)
    return end_rate, distance


def step_actuators(
    state: ActuatorState,
    command: np.ndarray,
    limits: SteeringLimits,
    T: float,
    mobility: np.ndarray | None = None,
) -> ActuatorState:
    """Advance every steering unit by one period under a speed command.

    Parameters
    ----------
    state : ActuatorState
    command : (N,) ndarray
        Commanded speeds ``omega_c``, rad/s. Clipped to ``±Omega_max`` by the unit.
    limits : SteeringLimits
    T : float
        Period, s.
    mobility : (N,) ndarray, optional
        Fraction of the profile speed the mechanism achieves: 1 healthy, 0 blocked,
        ``rate_scale`` for a slow unit.

    Returns
    -------
    ActuatorState
    """
    # NaN commands nothing; ±inf clips to ±max_rate.
    target = _clip(np.where(np.isnan(command), 0.0, command), -limits.max_rate, limits.max_rate)
    profile_rate, distance = ramp_profile(state.profile_rate, target, limits.max_accel, T)
    m = np.ones_like(profile_rate) if mobility is None else mobility
    angle = state.angle + m * distance
    rate = m * profile_rate
    below = angle < limits.min_angle
    above = angle > limits.max_angle
    stopped = below | above
    angle = np.clip(angle, limits.min_angle, limits.max_angle)
    rate = np.where(stopped, 0.0, rate)
    profile_rate = np.where(stopped, 0.0, profile_rate)
    return ActuatorState(angle=angle, rate=rate, profile_rate=profile_rate)


def ramp_command(
    delta_s: np.ndarray, omega_n: np.ndarray, limits: SteeringLimits, T: float
) -> np.ndarray:
    """Speed command that covers ``delta_s`` in one period under the ramp (eq. 9).

    Either sign, as worked out in docs/theory.md §6::

        sigma   = sign(Δs - ω_n T)   (+1 when zero)
        rad     = T² - 2 (Δs - ω_n T) / (sigma A_max)
        ω_c     = ω_n + sigma A_max (T - sqrt(rad))   if rad >= 0
                = ω_n + sigma A_max T                 otherwise

    then clipped to ``±Omega_max``.

    Parameters
    ----------
    delta_s : (N,) ndarray
        Angle to cover in the next period, rad.
    omega_n : (N,) ndarray
        Current speed of each unit, rad/s.
    limits : SteeringLimits
    T : float
        Period, s.

    Returns
    -------
    ndarray, shape (N,)
        Commanded speeds, rad/s.
    """
    excess = delta_s - omega_n * T
    sigma = np.where(excess >= 0.0, 1.0, -1.0)
    A = sigma * limits.max_accel
    rad = T * T - 2.0 * excess / A
    omega_c = np.where(
        rad >= 0.0, omega_n + A * (T - np.sqrt(np.maximum(rad, 0.0))), omega_n + A * T
    )
    return _clip(omega_c, -limits.max_rate, limits.max_rate)


def tracking_command(
    delta_s: np.ndarray,
    omega_n: np.ndarray,
    plan_rate: np.ndarray,
    plan_rate_next: np.ndarray,
    limits: SteeringLimits,
    T: float,
) -> np.ndarray:
    """Speed command that tracks a planned angle path without a period-2 oscillation.

    Eq. 9 alone (:func:`ramp_command`) lands on the next planned angle every period,
    but the speed error it leaves grows by the factor ``-ρ/(1-ρ)`` per period, where
    ``ρ = |Δr| / (A_max T)`` is the plan's speed change over the period relative to the
    most the drive can change: beyond ``ρ = 1/2`` (a planned deceleration above
    ``A_max/2``) the loop rings period by period. This command blends eq. 9 with the
    speed the drive holds on the plan in steady state,
    ``c* = r_next - Δr (1-ρ) / 2`` (the ramp then covers the planned step exactly),
    as ``c = c* + (1-ρ)(ω_eq9 - c*)``: the same landing in steady state and, to first
    order, a deadbeat error loop for every ``ρ < 1`` (docs/theory.md §6). It is then
    kept within the speeds reachable in one period and ``±Omega_max``.

    Parameters
    ----------
    delta_s : (N,) ndarray
        Angle to cover in the next period (planned angle minus current angle), rad.
    omega_n : (N,) ndarray
        Current speed of each unit's ramp, rad/s.
    plan_rate, plan_rate_next : (N,) ndarray
        Planned steering rates at the start and the end of the period, rad/s.
    limits, T : SteeringLimits, float
        The units' limits, and the period in s.

    Returns
    -------
    ndarray, shape (N,)
        Commanded speeds, rad/s, each within ``A_max T`` of ``omega_n``.
    """
    eq9 = ramp_command(delta_s, omega_n, limits, T)
    change = plan_rate_next - plan_rate
    rho = np.minimum(np.abs(change) / (limits.max_accel * T), 1.0)
    steady = plan_rate_next - 0.5 * change * (1.0 - rho)
    command = steady + (1.0 - rho) * (eq9 - steady)
    reach = limits.max_accel * T
    command = _clip(command, omega_n - reach, omega_n + reach)
    return _clip(command, -limits.max_rate, limits.max_rate)


def reachable_speeds(
    profile_rate: np.ndarray, limits: SteeringLimits, T: float
) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest ramp speeds each unit can reach in one period, rad/s.

    ``[ω_n - A_max T, ω_n + A_max T] ∩ [-Ω_max, Ω_max]`` for the ramp speeds
    ``profile_rate`` (N,), rad/s (eq. 9's ramp).
    """
    A, Om = limits.max_accel, limits.max_rate
    return np.maximum(profile_rate - A * T, -Om), np.minimum(profile_rate + A * T, Om)


def landing_command(
    delta: np.ndarray, profile_rate: np.ndarray, limits: SteeringLimits, T: float
) -> np.ndarray:
    """Each wheel's fastest feasible speed command that can still stop on its target.

    The steering unit ramps at ``A_max`` toward its command and then holds (eq. 9's
    model, :func:`ramp_profile`), so its next ramp speed ``r`` can be anything in
    ``[ω_n - A_max T, ω_n + A_max T] ∩ [-Ω_max, Ω_max]``. After a period at command
    ``r`` the slack ``f(r) = Δ - d(ω_n, r) - r |r| / (2 A_max)`` is what remains beyond
    braking at ``A_max`` from ``r``; ``f`` decreases with ``r``, and the command is the
    largest ``r`` with ``f(r) >= 0`` (found by bisection), else the strongest brake.
    That is the time-optimal trapezoid of docs/theory.md §11 in whole periods: full
    acceleration, cruise at ``Ω_max``, and a brake that lands on the target.

    Parameters
    ----------
    delta : (N,) ndarray
        Remaining angle to the target, rad.
    profile_rate : (N,) ndarray
        The units' ramp speeds now, rad/s.
    limits : SteeringLimits
    T : float
        Period, s.

    Returns
    -------
    (N,) ndarray
        Speed commands, rad/s, each feasible for its unit (``command_infeasible``).
    """
    A = limits.max_accel
    w = np.asarray(profile_rate, float)
    d = np.asarray(delta, float)
    lo, hi = reachable_speeds(w, limits, T)

    def slack(r: np.ndarray) -> np.ndarray:
        end, covered = ramp_profile(w, r, A, T)
        return d - covered - end * np.abs(end) / (2.0 * A)

    f_hi, f_lo = slack(hi), slack(lo)
    a, b = lo.copy(), hi.copy()
    for _ in range(60):
        mid = 0.5 * (a + b)
        ok = slack(mid) >= 0.0
        a = np.where(ok, mid, a)
        b = np.where(ok, b, mid)
    return np.where(f_hi >= 0.0, hi, np.where(f_lo < 0.0, lo, a))


#: The speed toward a stop that is always allowed, in units of ``A_max T``: a unit that
#: meets its stop at this speed stops within the period at half of ``A_max``.
CREEP = 0.5


def guard_stops(
    command: np.ndarray,
    angle: np.ndarray,
    profile_rate: np.ndarray,
    limits: SteeringLimits,
    T: float,
    margin: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Speed commands that never drive a unit into its mechanical stop at speed.

    A unit moving toward ``min_angle`` or ``max_angle`` gets at most the speed from
    which its ramp can still come to rest ``margin`` short of that stop
    (:func:`landing_command` with that distance, at least 0, as the remaining angle);
    a unit already no faster than ``CREEP A_max T`` may always go on at that speed,
    from which meeting the stop stays within ``A_max`` (so a wheel whose estimate is
    uncertain still reaches a target on its stop). A plan that ends on a stop (a
    sideways ICR puts every wheel on ±90°) and that the wheel runs a little ahead of
    would otherwise end in the stop at the wheel's speed: an abrupt change of rate
    that no ramp allows (README, "Steering angles"). Far from both stops, or where
    that speed is not below the most the unit can reach this period, the command is
    returned unchanged.

    Parameters
    ----------
    command : (N,) ndarray
        Speed commands, rad/s (NaN stays NaN).
    angle : (N,) ndarray
        The units' angles as the controller knows them, rad.
    profile_rate : (N,) ndarray
        The units' ramp speeds now, rad/s.
    limits : SteeringLimits
    T : float
        Period, s.
    margin : float or (N,) ndarray
        How far the true angle may be from ``angle`` toward a stop, rad (three
        standard deviations of the estimate; 0 when the sensors are exact).

    Returns
    -------
    (N,) ndarray
        Speed commands, rad/s.
    """
    A = limits.max_accel
    w = np.asarray(profile_rate, float)
    reach = np.abs(w) + A * T
    # Farther than the margin, a period at the most reachable speed and the brake
    # from it, no command can reach the stop in time to matter: skip the search.
    room = margin + reach * T + reach * reach / (2.0 * A)
    to_max = limits.max_angle - angle
    to_min = angle - limits.min_angle
    near_max, near_min = to_max < room, to_min < room
    if not (near_max.any() or near_min.any()):
        return command
    creep = CREEP * A * T
    up = landing_command(np.maximum(to_max - margin, 0.0), w, limits, T)
    down = -landing_command(np.maximum(to_min - margin, 0.0), -w, limits, T)
    # The creep is allowed only from a speed no higher than itself: a unit that meets
    # its stop within a period loses the speed it started that period with.
    up = np.where(w <= creep, np.maximum(up, creep), up)
    down = np.where(w >= -creep, np.minimum(down, -creep), down)
    lo, hi = reachable_speeds(w, limits, T)
    up = np.where(near_max & (up < hi), up, np.inf)
    down = np.where(near_min & (down > lo), down, -np.inf)
    return np.minimum(np.maximum(command, down), up)


def ramp_reachable(
    delta_s: np.ndarray, omega_n: np.ndarray, limits: SteeringLimits, T: float
) -> np.ndarray:
    """Whether eq. 9 covers ``delta_s`` exactly in one period, (N,) bool.

    The ramp must reach the covering speed within the period
    (``|Δs - ω_n T| <= A_max T² / 2``) and that speed must not exceed ``Omega_max``.
    """
    excess = delta_s - omega_n * T
    within_ramp = np.abs(excess) <= 0.5 * limits.max_accel * T * T * (1.0 + 1e-9)
    sigma = np.where(excess >= 0.0, 1.0, -1.0)
    A = sigma * limits.max_accel
    rad = np.maximum(T * T - 2.0 * excess / A, 0.0)
    omega_c = omega_n + A * (T - np.sqrt(rad))
    return within_ramp & (np.abs(omega_c) <= limits.max_rate * (1.0 + 1e-9))


def rest_to_rest_time(delta_s: np.ndarray, limits: SteeringLimits) -> float:
    """Lower bound on the time of any transition (docs/theory.md §11).

    A wheel moving ``|Δs|`` from rest to rest needs ``2 sqrt(|Δs| / A)`` if
    ``|Δs| <= Ω² / A``, else ``|Δs| / Ω + Ω / A``. The largest over the wheels bounds
    every method.

    Parameters
    ----------
    delta_s : (N,) ndarray
        Angle each wheel has to turn, rad.
    limits : SteeringLimits

    Returns
    -------
    float
        s.
    """
    d = np.abs(np.asarray(delta_s, dtype=float))
    if d.size == 0:
        return 0.0
    # The moving-state bound from rest, into a point (core/bounds.py, one formula).
    return float(np.max(time_into_band(d, 0.0, limits.max_rate, limits.max_accel, 0.0, 0.0)))


def command_infeasible(
    command: np.ndarray, profile_rate: np.ndarray, limits: SteeringLimits, T: float
) -> np.ndarray:
    """Which commands the unit cannot follow within one period, (N,) bool.

    Infeasible means ``|ω_c| > Omega_max`` or ``|ω_c - ω_n| > A_max T`` (a tiny
    relative tolerance absorbs rounding). ``infeasible_for`` with per-wheel limits.
    """
    return infeasible_for(command, profile_rate, limits.max_rate, limits.max_accel, T)


def infeasible_for(
    command: np.ndarray,
    profile_rate: np.ndarray,
    max_rate: float | np.ndarray,
    max_accel: float | np.ndarray,
    T: float,
) -> np.ndarray:
    """``command_infeasible`` against limits given per wheel ((N,), rad/s, rad/s^2)."""
    tol = 1e-9
    fast = np.broadcast_to(np.asarray(max_rate, dtype=float) * (1.0 + tol), command.shape)
    sharp = np.broadcast_to(
        np.asarray(max_accel, dtype=float) * T * (1.0 + tol) + 1e-15, command.shape
    )
    too_fast = np.abs(command) > fast
    too_sharp = np.abs(command - profile_rate) > sharp
    return too_fast | too_sharp
