"""Lower bounds on transition times from a moving state (README, "Arrival and its bound").

A steering unit is a double integrator with ``|ω| <= Ω_max`` and ``|ω̇| <= A_max``.
An event's *arrival* is the first time every active wheel is within ``band`` of its
target axis (either representative, ``kinematics.wrap_axis``) and slower than
``rest_rate``. The bound here is, per wheel, the least time any control could take
to bring that wheel from its angle and rate at the event into that set under both
limits; arrival can never beat the largest of them over the wheels it is measured
on. The derivation is in the README ("Arrival and its lower bound"); everything is
vectorised over the last axis (wheels).
"""

from __future__ import annotations

import math

import numpy as np

from . import kinematics as kin


def _reach(p, u0, uf, om, acc):
    """Least time to cover ``p >= 0`` going from speed ``u0 >= 0`` to ``uf >= 0``.

    Accelerate, cruise at ``om`` if the peak ``sqrt(A p + (u0² + uf²) / 2)`` exceeds
    it, decelerate (the classic trapezoid); valid when ``p`` allows both ramps, so
    that ``peak >= max(u0, uf)``. The triangle's two ramps ``peak - u0`` and
    ``peak - uf`` are taken as quotients (no cancellation when ``p`` is tiny) and the
    time is at least ``|u0 - uf| / A`` (no speed change is faster), which also holds
    where ``u0²`` underflows (speeds below about 1e-154): the time stays ``>= 0``.
    """
    p = np.maximum(p, 0.0)
    ap = acc * p
    # sqrt(A) sqrt(p), not sqrt(A p): A p underflows to 0 for a subnormal p (5e-324
    # rad), which would make a wheel that is not at its target take no time.
    peak = np.hypot(np.sqrt(acc) * np.sqrt(p), np.hypot(u0, uf) / math.sqrt(2.0))
    peak = np.maximum(peak, np.maximum(u0, uf))
    tiny = np.finfo(float).tiny
    # Each ramp two ways, both exact in exact arithmetic: the quotient keeps its
    # digits when p is tiny beside u0 (no cancellation), the difference when A p
    # underflows; the larger is the better-rounded one.
    rise = np.maximum((ap + 0.5 * (uf - u0) * (uf + u0)) / np.maximum(peak + u0, tiny), peak - u0)
    fall = np.maximum((ap + 0.5 * (u0 - uf) * (u0 + uf)) / np.maximum(peak + uf, tiny), peak - uf)
    triangle = np.maximum(rise + fall, np.abs(u0 - uf)) / acc
    cruise = p - (2.0 * om * om - u0 * u0 - uf * uf) / (2.0 * acc)
    trapezoid = (2.0 * om - u0 - uf) / acc + cruise / om
    return np.where(peak <= om, triangle, trapezoid)


def _toward(distance, rate, max_rate, max_accel):
    """The inputs as float arrays, and the rate toward the target ``u``, clipped to
    ``±max_rate`` (a unit cannot exceed it): ``(distance, u, max_rate, max_accel)``.

    At the target already (``distance = 0``) the rate's own sign counts as toward, so
    a moving wheel is not taken to be moving away from where it is.
    """
    d = np.asarray(distance, dtype=float)
    v = np.asarray(rate, dtype=float)
    om = np.asarray(max_rate, dtype=float)
    acc = np.asarray(max_accel, dtype=float)
    sgn = np.where(d != 0.0, np.sign(d), np.where(v >= 0.0, 1.0, -1.0))
    return d, np.clip(sgn * v, -om, om), om, acc


def time_into_band(distance, rate, max_rate, max_accel, band: float, rest_rate: float):
    """Least time from ``(0, rate)`` into ``{|x - distance| <= band, |ẋ| <= rest_rate}``.

    Closed form (README, "Arrival and its lower bound"). With ``D = |distance|`` and
    ``u`` the rate toward the target, ``p = D - band`` (near edge), ``f = D + band``
    (far edge), ``ε = rest_rate``:

    * ``u >= 0``, ``u <= ε``: 0 if ``p <= 0``, else the trapezoid over ``p`` from
      ``u`` to ``min(ε, sqrt(u² + 2 A p))``;
    * ``u > ε``, braking to ``ε`` takes ``b = (u² - ε²) / 2A``: the trapezoid over
      ``p`` from ``u`` to ``ε`` if ``b <= p``; ``(u - ε) / A`` if ``p < b <= f``; else
      brake to rest past the band (``u / A``) and come back ``u² / 2A - f`` from rest;
    * ``u < 0`` (moving away): ``(|u| - ε) / A`` if braking to ``-ε`` ends in the
      band; else brake to rest (``|u| / A``) and cover ``p + u² / 2A`` from rest.

    Parameters
    ----------
    distance : array_like
        Signed distance to the target, rad.
    rate : array_like
        Current rate, rad/s (clipped to ``±max_rate``: a unit cannot exceed it).
    max_rate, max_accel : array_like
        The unit's true limits, rad/s and rad/s², > 0.
    band : float
        Half-width of the arrival band, rad, >= 0.
    rest_rate : float
        Largest rate that counts as rest, rad/s, in ``[0, max_rate)``.

    Returns
    -------
    ndarray
        s, broadcast shape of the inputs.
    """
    d, u, om, acc = _toward(distance, rate, max_rate, max_accel)
    D = np.abs(d)
    eps = float(rest_rate)
    p = D - band
    f = D + band
    w = np.abs(u)
    eps_a = np.minimum(eps, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        # u >= 0
        slow_start = np.where(
            p <= 0.0,
            0.0,
            _reach(
                np.maximum(p, 0.0),
                w,
                np.minimum(eps, np.hypot(w, np.sqrt(2 * acc * np.maximum(p, 0.0)))),
                om,
                acc,
            ),
        )
        b = (w * w - eps_a * eps_a) / (2.0 * acc)
        overshoot = np.maximum(w * w / (2.0 * acc) - f, 0.0)
        back = _reach(overshoot, 0.0, np.minimum(eps, np.sqrt(2.0 * acc * overshoot)), om, acc)
        fast_start = np.where(
            b <= p,
            _reach(np.maximum(p, 0.0), w, np.full_like(w, eps), om, acc),
            np.where(b <= f, (w - eps) / acc, w / acc + back),
        )
        toward = np.where(w <= eps, slow_start, fast_start)
        # u < 0: moving away
        settle = (D + b <= band) & (w > eps)
        p_away = np.maximum(p + w * w / (2.0 * acc), 0.0)
        away_far = w / acc + _reach(
            p_away, 0.0, np.minimum(eps, np.sqrt(2.0 * acc * p_away)), om, acc
        )
        away = np.where((w <= eps) & (p <= 0.0), 0.0, np.where(settle, (w - eps) / acc, away_far))
    return np.where(u >= 0.0, toward, away)


def time_to_reach(distance, rate, max_rate, max_accel):
    """Least time to reach a signed ``distance`` from speed ``rate``, at any end speed.

    Full acceleration toward it (after braking to rest if moving away), then the
    cruise at ``max_rate``: the bound where the wheel may stop at once on arrival (on
    a mechanical stop, or a faulty or backlashed unit).

    Returns
    -------
    ndarray
        s, broadcast shape of the inputs.
    """
    d, u, om, acc = _toward(distance, rate, max_rate, max_accel)
    away = np.maximum(-u, 0.0)
    w = np.maximum(u, 0.0)  # speed toward it after any braking is 0 or u
    Q = np.abs(d) + away * away / (2.0 * acc)
    ramp = (om * om - w * w) / (2.0 * acc)
    # sqrt(w² + 2AQ) - w as a quotient: no cancellation for small Q, no underflow of w².
    short = 2.0 * Q / np.maximum(np.hypot(w, np.sqrt(2.0 * acc * Q)) + w, np.finfo(float).tiny)
    long = (om - w) / acc + (Q - ramp) / om
    return away / acc + np.where(Q <= ramp, short, long)


def arrival_bounds(
    angle: np.ndarray,
    rate: np.ndarray,
    goal: np.ndarray,
    max_rate,
    max_accel,
    min_angle: float,
    max_angle: float,
    band,
    rest_rate: float,
    free: np.ndarray | None = None,
) -> np.ndarray:
    """Per-wheel least time into the arrival set of either axis representative.

    The target axis ``goal`` is reached at ``goal`` or ``goal ± pi`` (the arrival
    test folds the difference); a representative whose band lies outside
    ``[min_angle, max_angle]`` cannot be reached. A stop inside a band stops the
    wheel at once, so there only reaching it counts (``time_to_reach``), as for the
    ``free`` wheels everywhere.

    Parameters
    ----------
    angle, rate : (..., N) ndarray
        The units' true angles (rad) and rates (rad/s) at the event.
    goal : (..., N) ndarray
        Target axis angles, rad, any representative.
    max_rate, max_accel : float or (N,) ndarray
        The true units' limits.
    min_angle, max_angle : float
        Mechanical range, rad.
    band : float or (N,) ndarray
        Half-width of the arrival band, rad.
    rest_rate : float
        The arrival criterion's rest rate, rad/s.
    free : (N,) ndarray of bool, optional
        Wheels that may stop without braking (a fault, a backlash): only reaching
        the band counts for them.

    Returns
    -------
    ndarray, shape (..., N)
        s; the bound of an event is the largest over the wheels its arrival is
        measured on.
    """
    angle = np.asarray(angle, dtype=float)
    band = np.asarray(band, dtype=float)
    free = np.zeros(angle.shape, dtype=bool) if free is None else np.asarray(free, bool)
    near = kin.wrap_axis(np.asarray(goal, dtype=float) - angle)  # the nearer one
    other = near - math.pi * np.where(near >= 0.0, 1.0, -1.0)
    times, inside = [], []
    for d in (near, other):
        t = time_into_band(d, rate, max_rate, max_accel, band, rest_rate)
        edge = np.maximum(np.abs(d) - band, 0.0) * np.sign(d)
        t = np.where(free, time_to_reach(edge, rate, max_rate, max_accel), t)
        target = angle + d
        for stop in (min_angle, max_angle):
            on = np.abs(target - stop) <= band
            t = np.where(
                on, np.minimum(t, time_to_reach(stop - angle, rate, max_rate, max_accel)), t
            )
        times.append(t)
        inside.append((target >= min_angle - band) & (target <= max_angle + band))
    both = np.minimum(times[0], times[1])
    # Only a representative inside the range can be reached; if neither is (never
    # for a validated target), the smaller time still bounds the union of both.
    return np.where(
        inside[0] & inside[1],
        both,
        np.where(inside[0], times[0], np.where(inside[1], times[1], both)),
    )
