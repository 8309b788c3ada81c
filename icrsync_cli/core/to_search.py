"""Searching for the time-optimal controller's paths: the optimised Bézier and the brake.

:func:`optimise_path` chooses a cubic Bézier's free control points by Nelder–Mead to
minimise its TOPP time (:mod:`.to_timing`); :func:`brake_leg` finds the shortest
straight leg that brings a moving ICR to rest along its velocity.

Pure numpy; scipy is imported lazily inside :func:`optimise_path`. No I/O.
"""

from __future__ import annotations

import math

import numpy as np

from . import kinematics as kin
from .to_options import PathSetting, limits_for_plan
from .to_path import BezierPath, bezier_from_params, chord_frame, elevated, straight_path
from .to_timing import Leg, Profile, evaluate_path

#: Relative precision of :func:`brake_leg`'s bisection for the shortest braking length.
BRAKE_TOLERANCE = 4e-3

#: Relative gain in time below which a Nelder–Mead evaluation counts as no progress.
STALL_GAIN = 1e-3

#: What a refused path costs the Nelder–Mead searches, s.
PENALTY = 1e6


def optimise_path(
    setting: PathSetting, q0: np.ndarray, qdot0: np.ndarray, q1: np.ndarray
) -> tuple[BezierPath, float, float, int]:
    """Cubic Bézier from ``q0`` to ``q1`` that minimises the TOPP time (coarse grid).

    Nelder–Mead (scipy, imported here) over the free control points of
    :func:`bezier_from_params`, at most ``options.max_evaluations`` TOPP
    evaluations on ``options.coarse_grid`` segments (fewer once
    ``options.stall_evaluations`` in a row gain nothing, :func:`_nelder_mead`),
    starting from the straight path (at rest) or the straight-ish Bézier tangent to
    the start velocity (moving).
    Refused paths cost ``1e6`` s. Each path is timed by :func:`evaluate_path`
    against ``setting``, whose options give the grids and budgets.

    Parameters
    ----------
    setting : PathSetting
    q0, qdot0 : (2,) ndarray
        The start, chart units and per s.
    q1 : (2,) ndarray
        The target (at rest), chart units.

    Returns
    -------
    path : BezierPath
    lamdot0 : float
        Its start path speed, 1/s.
    time : float
        Its coarse-grid TOPP time, s (``inf`` if nothing feasible was found).
    evaluations : int
    """
    speed = float(np.hypot(*qdot0))
    moving = speed > 1e-12
    options = setting.options
    count = [0]
    best = [None, 0.0, math.inf]

    def cost(z: np.ndarray) -> float:
        count[0] += 1
        path, lamdot0 = bezier_from_params(z, q0, q1, qdot0, moving)
        time = _path_time(setting, path, lamdot0, options.coarse_grid)
        if time < best[2]:
            best[:] = [path, lamdot0, time]
        return min(time, PENALTY)

    if moving:
        seeds = _first_leg_seeds(setting, q0, qdot0, q1)
        scored = [(cost(np.array([r, 0.0, 0.0])), r) for r in seeds]
        z0 = np.array([min(scored)[1], 0.0, 0.0])
    else:
        z0 = np.zeros(4)
        cost(z0)
    _nelder_mead(cost, z0, options.max_evaluations - count[0], options.stall_evaluations)
    path, lamdot0, t = best
    if path is None:
        path, lamdot0 = bezier_from_params(z0, q0, q1, qdot0, moving)
    elif not moving:
        path, used = refine_path(setting, path)
        count[0] += used
    return path, lamdot0, t, count[0]


def refine_path(setting: PathSetting, path: BezierPath) -> tuple[BezierPath, int]:
    """A rest-to-rest path raised to ``setting.options.refine_degree`` and optimised again.

    The path is elevated (the same curve, so the search starts where the cubic's
    ended) and its inner control points moved by Nelder–Mead, in units of the chord
    along and across it, to minimise the TOPP time on ``options.refine_grid``
    segments, with at most ``options.refine_evaluations`` evaluations. The best
    path evaluated is returned: never slower on that grid than ``path``.

    Parameters
    ----------
    setting : PathSetting
        What each candidate is checked and timed against; its options give the
        degree, the grid and the budget.
    path : BezierPath
        A rest-to-rest path, chart units.

    Returns
    -------
    path : BezierPath
    evaluations : int
    """
    options = setting.options
    if options.refine_degree <= path.degree or options.refine_evaluations <= 0:
        return path, 0
    start = elevated(path, options.refine_degree)
    q0, q1 = start.start, start.end
    D, e = chord_frame(q0, q1, np.zeros(2))
    frame = D * np.stack([e, np.array([-e[1], e[0]])])  # (2, 2): along, across
    inner = start.control[1:-1]
    count = [0]
    best: list = [start, math.inf]

    def cost(z: np.ndarray) -> float:
        count[0] += 1
        candidate = BezierPath(np.vstack([q0, inner + z.reshape(-1, 2) @ frame, q1]))
        time = _path_time(setting, candidate, 0.0, options.refine_grid)
        if time < best[1]:
            best[:] = [candidate, time]
        return min(time, PENALTY)

    z0 = np.zeros(inner.size)
    cost(z0)
    budget = options.refine_evaluations - 1
    # No stall rule (stall = budget): the refinement spends its whole budget, which is
    # what its 1.02 to T* was measured with (README, "What the 6% to T* was").
    _nelder_mead(cost, z0, budget, budget, 0.02)
    return (best[0] if math.isfinite(best[1]) else path), count[0]


def _path_time(setting: PathSetting, path: BezierPath, lamdot0: float, segments: int) -> float:
    """A path's TOPP time on ``segments`` (:func:`evaluate_path`), s; inf if refused."""
    profile, problem, _ = evaluate_path(setting, path, lamdot0, segments)
    return math.inf if problem is not None or profile is None else profile.total_time


class _Stalled(Exception):
    """Raised inside :func:`_nelder_mead`'s cost when the search stopped improving."""


def _nelder_mead(cost, z0: np.ndarray, budget: int, stall: int, step: float = 0.15) -> None:
    """Nelder–Mead (scipy, imported here) from ``z0``, at most ``budget`` evaluations.

    The initial simplex steps ``step`` along each parameter; ``cost`` records the best.
    The search stops early once ``stall`` evaluations in a row have not improved the
    best time by ``STALL_GAIN`` of it (or found none feasible): the late
    evaluations of a converged simplex shave well under 0.1% off the time, and they
    were most of a plan's cost.
    """
    if budget <= z0.size + 1:
        return
    from scipy.optimize import minimize

    record = [math.inf, 0]

    def watched(z: np.ndarray) -> float:
        value = cost(z)
        if value < record[0] * (1.0 - STALL_GAIN):
            record[:] = [value, 0]
        else:
            record[1] += 1
            if record[1] >= stall:
                raise _Stalled
        return value

    simplex = np.vstack([z0, z0 + step * np.eye(z0.size)])
    try:
        minimize(
            watched,
            z0,
            method="Nelder-Mead",
            options={"maxfev": budget, "initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-3},
        )
    except _Stalled:
        pass


def _first_leg_seeds(setting: PathSetting, q0, qdot0, q1) -> list[float]:
    """Seeds of the moving start's ``r`` (``to_path.bezier_from_params``), best first tried.

    The first control leg sets λ̇(0): too short and the timing law cannot follow the
    start speed. The seeds come from the chart distance of a linear stop (and from the
    chord); :func:`optimise_path` keeps the best.
    """
    _, acc = limits_for_plan(setting.limits, setting.options)
    speed = float(np.hypot(*qdot0))
    rate = float(np.max(np.abs(kin.jacobian(setting.positions, q0, setting.chart) @ qdot0)))
    D, _ = chord_frame(q0, q1, qdot0)
    r_stop = math.log(max(3.0 * 0.5 * speed * rate / acc / D, 1e-6))
    return [0.0] + [r_stop + math.log(f) for f in (1.0, 1.5, 2.25, 0.7, 3.4, 5.0)]


def brake_leg(setting: PathSetting, q0: np.ndarray, qdot0: np.ndarray) -> tuple[Leg | None, int]:
    """The shortest straight leg that brings a moving ICR to rest along its velocity.

    The path runs from ``q0`` along ``q̇0`` for a length ``L`` with start path speed
    ``λ̇(0) = |q̇0| / L``, so the wheel rates are continuous; ``L`` is the smallest
    (by bisection on the coarse grid, then 1% longer and checked on the fine grid)
    from which the timing law can stop within the limits.

    Parameters
    ----------
    setting : PathSetting
        What each leg is checked and timed against (:func:`evaluate_path`).
    q0, qdot0 : (2,) ndarray
        Moving start, chart units and per s.

    Returns
    -------
    leg : Leg or None
        None when no such leg passes :func:`path_problem` (e.g. it would cross a
        frontier).
    evaluations : int
        TOPP evaluations used.
    """
    speed = float(np.hypot(*qdot0))
    if speed <= 0.0:
        return None, 0
    v = qdot0 / speed
    options = setting.options
    _, acc = limits_for_plan(setting.limits, options)
    rate = float(np.max(np.abs(kin.jacobian(setting.positions, q0, setting.chart) @ qdot0)))
    count = [0]

    def attempt(L: float, segments: int) -> tuple[Profile | None, BezierPath]:
        count[0] += 1
        path = straight_path(q0, q0 + L * v)
        profile, problem, _ = evaluate_path(setting, path, speed / L, segments)
        return (profile if problem is None else None), path

    # Start from the chart distance of a linear stop and grow gently: a frontier may
    # lie just beyond the shortest stop.
    hi = max(0.5 * speed * rate / acc, 1e-6)
    lo = 0.0
    for _ in range(25):
        if attempt(hi, options.coarse_grid)[0] is not None:
            break
        lo, hi = hi, 1.2 * hi
    else:
        return None, count[0]
    # Bisect to BRAKE_TOLERANCE of the length (the leg is lengthened by 1% anyway).
    while hi - lo > BRAKE_TOLERANCE * hi:
        mid = 0.5 * (lo + hi)
        if attempt(mid, options.coarse_grid)[0] is not None:
            hi = mid
        else:
            lo = mid
    L = 1.01 * hi
    for _ in range(6):
        profile, path = attempt(L, options.grid)
        if profile is not None:
            return Leg(path, profile), count[0]
        L *= 1.02
    return None, count[0]
