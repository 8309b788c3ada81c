"""The minimum-time synchronized transition, by direct collocation (docs/optimum.md).

The rest-to-rest per-wheel bound (``actuators.rest_to_rest_time``) lets every wheel
move alone; a synchronized controller cannot reach it. The real limit is the fastest
transition along *one* ICR path ``q(t)`` in the mode's chart with every wheel inside
its rate and acceleration limits:

    minimise  T   over  T, q(t)
    subject to  q(0) = q0,  q(T) = q1,  q̇(0) = q̇(T) = 0,
                |J_i(q) q̇| <= Omega_max,  |J_i(q) q̈ + g_i(q, q̇)| <= A_max  (eq. 3-4),
                q(t) in the admissible set (docs/optimum.md).

It is transcribed on ``nodes`` intervals of equal length ``h = T / nodes`` with the
chart acceleration constant on each interval, so the chart motion is integrated
exactly (``q`` piecewise quadratic); the limits are imposed at every node and at both
ends of every interval, and each solution is then checked densely between the nodes
with the numpy kinematics (:func:`dense_check`). IPOPT solves it from several initial
paths; the fastest solution that passes the check is the optimum ``T*``.

This module needs the optional extra ``icrsync[optimum]`` (CasADi, which ships
IPOPT); nothing else in icrsync imports it. :func:`symbolic_axis_terms` is the only
symbolic copy of the angle map (docs/theory.md §1-2 as written in ``core/kinematics.py``),
and ``tests/test_optimum.py`` checks it, its Jacobian and its second-order term
against the numpy kinematics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from .core import kinematics as kin
from .core.actuators import rest_to_rest_time
from .core.metrics import ARRIVAL_ANGLE, ARRIVAL_RATE
from .core.model import SteeringLimits
from .core.to_options import PathSetting, TOOptions
from .core.to_path import BezierPath, PathSamples, path_problem
from .core.to_plan import Plan, plan_transition
from .core.to_timing import Leg, evaluate_path

#: Tolerance on the densely checked limits: a solution whose checked peak exceeds a
#: limit by more than this fraction is re-solved with that limit tightened.
DENSE_TOLERANCE = 1e-6


@dataclass(frozen=True)
class OptimumOptions:
    """Options of the collocation.

    Attributes
    ----------
    nodes : int
        Collocation intervals.
    wheel_margin, pole_margin : float
        The admissible set's closest approach of the ICR to a wheel (m, scaled by
        ``n_z`` as in ``to_path.path_problem``) and of ``phi`` to the unisphere poles
        (rad); the same defaults as ``TOOptions``, so ``to`` and ``T*`` share a set.
    frontier_margin : float
        Least ``sigma_i W_i / |n|`` (dimensionless): keeps each wheel strictly on its
        side of its frontier (docs/optimum.md).
    rate_fraction, accel_fraction : float
        Fractions of ``Omega_max`` and ``A_max`` the solution may use (1 for ``T*``;
        ``to``'s planning margins give the margin-limited optimum).
    dense : int
        Check points per interval of :func:`dense_check`.
    tol : float
        IPOPT's tolerance.
    max_iter : int
        IPOPT's iteration budget per solve.
    """

    nodes: int = 600
    wheel_margin: float = 0.05
    pole_margin: float = 0.05
    frontier_margin: float = 1e-3
    rate_fraction: float = 1.0
    accel_fraction: float = 1.0
    dense: int = 8
    tol: float = 1e-9
    max_iter: int = 3000


@dataclass(frozen=True)
class DenseCheck:
    """The densely sampled solution measured with the numpy kinematics.

    Attributes
    ----------
    rate_ratio, accel_ratio : float
        Peak ``|omega_i| / Omega_max`` and ``|domega_i/dt| / A_max`` over wheels and
        check points.
    problem : str or None
        ``to_path.path_problem`` of the sampled path (``None``: admissible).
    end_error_deg : float
        Largest wheel-angle error at ``T``, degrees.
    arrival_s : float
        First time after which every wheel meets the simulator's arrival criterion
        (``core.metrics``: within 0.5° of its target and slower than 0.005 rad/s), s.
    within_s : float
        First time after which every wheel stays within 0.5° of its target, s.
    """

    rate_ratio: float
    accel_ratio: float
    problem: str | None
    end_error_deg: float
    arrival_s: float
    within_s: float


@dataclass(frozen=True)
class Solution:
    """One solved transition.

    Attributes
    ----------
    total_time : float
        ``T``, s.
    q, qdot : (nodes + 1, 2) ndarray
        Chart points and velocities at the nodes (chart units, per s).
    qddot : (nodes, 2) ndarray
        Chart acceleration on each interval, per s².
    initial : str
        The initial path the solve started from.
    status : str
        IPOPT's return status.
    check : DenseCheck
    """

    total_time: float
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray
    initial: str
    status: str
    check: DenseCheck


def symbolic_axis_terms(positions: np.ndarray, q, chart: str):
    """``U_i`` and ``W_i`` (docs/theory.md §1) as CasADi expressions of the chart point ``q``.

    The only symbolic copy of the chart map of ``kinematics.chart_axis_terms``:
    ``n = (x, y, 1)`` (cartesian) or ``(cos θ sin φ, sin θ sin φ, cos φ)`` (unisphere),
    ``U = n_x - wx n_z``, ``W = n_y - wy n_z``.

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    q : casadi SX or MX, (2, 1)
        Chart point (m or rad).
    chart : str

    Returns
    -------
    U, W, norm : casadi expressions, (N, 1), (N, 1), scalar
        ``norm`` is ``|n|`` (1 on the unisphere).
    """
    wx = ca.DM(positions[:, 0])
    wy = ca.DM(positions[:, 1])
    if chart == kin.CARTESIAN:
        nx, ny, nz = q[0], q[1], 1.0
        norm = ca.sqrt(q[0] ** 2 + q[1] ** 2 + 1.0)
    elif chart == kin.UNISPHERE:
        sp = ca.sin(q[0])
        nx, ny, nz = ca.cos(q[1]) * sp, ca.sin(q[1]) * sp, ca.cos(q[0])
        norm = 1.0
    else:
        raise ValueError(f"unknown chart {chart!r}")
    return nx - wx * nz, ny - wy * nz, norm


def symbolic_angles(positions: np.ndarray, q, chart: str, sides: np.ndarray):
    """Steering angles (eq. 1-2) as CasADi expressions on one side of every frontier.

    ``s_i = atan2(-sigma_i U_i, sigma_i W_i)`` with ``sigma_i = sides[i]`` the sign of
    ``W_i`` along the transition: the kinematics' fold to ``(-pi/2, pi/2]`` without
    its branch, smooth wherever ``sigma_i W_i > 0``.
    """
    U, W, _ = symbolic_axis_terms(positions, q, chart)
    sigma = ca.DM(np.asarray(sides, float))
    return ca.atan2(-sigma * U, sigma * W)


def wheel_rates_function(
    positions: np.ndarray, chart: str, sides: np.ndarray, wheel_margin: float
) -> ca.Function:
    """``(q, q̇, q̈) -> (s, omega, domega/dt, sigma W / |n|, clearance)`` per wheel.

    ``omega = J q̇`` and ``domega/dt = J q̈ + g(q, q̇)`` (eq. 3-4) by automatic
    differentiation of :func:`symbolic_angles`; ``clearance = U² + W² - (m n_z)²``
    with ``m = wheel_margin`` (non-negative: the ICR keeps off the wheel).
    """
    q, v, a = ca.SX.sym("q", 2), ca.SX.sym("v", 2), ca.SX.sym("a", 2)
    s = symbolic_angles(positions, q, chart, sides)
    omega = ca.jtimes(s, q, v)
    alpha = ca.jtimes(omega, q, v) + ca.jtimes(s, q, a)
    U, W, norm = symbolic_axis_terms(positions, q, chart)
    nz = 1.0 if chart == kin.CARTESIAN else ca.cos(q[0])
    side = ca.DM(np.asarray(sides, float)) * W / norm
    clearance = U**2 + W**2 - (wheel_margin * nz) ** 2
    return ca.Function("wheels", [q, v, a], [s, omega, alpha, side, clearance])


def frontier_sides(positions: np.ndarray, q0: np.ndarray, q1: np.ndarray, chart: str):
    """Sign of every ``W_i`` at both ends; ``ValueError`` when a wheel must cross."""
    _, W0 = kin.chart_axis_terms(positions, float(q0[0]), float(q0[1]), chart)
    _, W1 = kin.chart_axis_terms(positions, float(q1[0]), float(q1[1]), chart)
    s0, s1 = np.sign(W0), np.sign(W1)
    s0 = np.where(s0 == 0.0, s1, s0)
    s1 = np.where(s1 == 0.0, s0, s1)
    if np.any(s0 != s1) or np.any(s0 == 0.0):
        raise ValueError("the transition crosses a frontier: no admissible path exists")
    return s0


def _collocation(positions, limits, chart, sides, options: OptimumOptions):
    """The NLP as a CasADi solver, and a function giving its bounds.

    The limits enter only through the bounds, so one solver serves every start,
    target and tightening: ``bounds(q0, q1, rate_fraction, accel_fraction)`` returns
    ``(lbx, ubx, lbg, ubg)``.
    """
    K = options.nodes
    f = wheel_rates_function(positions, chart, sides, options.wheel_margin).map(K)
    T = ca.MX.sym("T")
    Q, V, A = ca.MX.sym("Q", 2, K + 1), ca.MX.sym("V", 2, K + 1), ca.MX.sym("A", 2, K)
    h = T / K
    _, _, alpha0, _, _ = f(Q[:, :K], V[:, :K], A)
    s1, omega1, alpha1, side1, clear1 = f(Q[:, 1:], V[:, 1:], A)
    # (expression, lower, upper); "rate"/"accel" are scaled by the fractions.
    groups = [
        (Q[:, 1:] - Q[:, :K] - h * V[:, :K] - 0.5 * h**2 * A, 0.0, 0.0),
        (V[:, 1:] - V[:, :K] - h * A, 0.0, 0.0),
        (omega1, "rate", "rate"),
        (alpha0, "accel", "accel"),
        (alpha1, "accel", "accel"),
        (side1, options.frontier_margin, math.inf),
        (clear1, 0.0, math.inf),
        (s1, limits.min_angle, limits.max_angle),
    ]
    g = ca.vertcat(*[ca.vec(e) for e, _, _ in groups])
    sizes = [e.numel() for e, _, _ in groups]
    x = ca.vertcat(T, ca.vec(Q), ca.vec(V), ca.vec(A))
    solver = ca.nlpsol(
        "optimum",
        "ipopt",
        {"x": x, "f": T, "g": g},
        {
            "ipopt.tol": options.tol,
            "ipopt.max_iter": options.max_iter,
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
        },
    )

    def bounds(q0: np.ndarray, q1: np.ndarray, rate_fraction: float, accel_fraction: float):
        scale = {
            "rate": rate_fraction * limits.max_rate,
            "accel": accel_fraction * limits.max_accel,
        }
        lbg = np.concatenate(
            [
                np.full(n, -scale[lo] if isinstance(lo, str) else lo)
                for n, (_, lo, _) in zip(sizes, groups, strict=True)
            ]
        )
        ubg = np.concatenate(
            [
                np.full(n, scale[hi] if isinstance(hi, str) else hi)
                for n, (_, _, hi) in zip(sizes, groups, strict=True)
            ]
        )
        lo_q = np.full((2, K + 1), -np.inf)
        hi_q = np.full((2, K + 1), np.inf)
        if chart == kin.UNISPHERE:
            lo_q[0], hi_q[0] = options.pole_margin, math.pi - options.pole_margin
        lo_q[:, 0] = hi_q[:, 0] = q0
        lo_q[:, K] = hi_q[:, K] = q1
        lo_v = np.full((2, K + 1), -np.inf)
        hi_v = np.full((2, K + 1), np.inf)
        lo_v[:, [0, K]] = hi_v[:, [0, K]] = 0.0
        free = np.full(2 * K, np.inf)
        lbx = np.concatenate([[1e-3], lo_q.ravel("F"), lo_v.ravel("F"), -free])
        ubx = np.concatenate([[1e5], hi_q.ravel("F"), hi_v.ravel("F"), free])
        return lbx, ubx, lbg, ubg

    return solver, bounds


def _pack(total_time: float, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
    return np.concatenate([[total_time], q.T.ravel("F"), qdot.T.ravel("F"), qddot.T.ravel("F")])


def _unpack(x: np.ndarray, K: int):
    x = np.asarray(x, float).ravel()
    n = 2 * (K + 1)
    q = x[1 : 1 + n].reshape(K + 1, 2)
    qdot = x[1 + n : 1 + 2 * n].reshape(K + 1, 2)
    qddot = x[1 + 2 * n :].reshape(K, 2)
    return float(x[0]), q, qdot, qddot


def initial_paths(positions, limits, chart, q0, q1, K: int) -> dict[str, tuple]:
    """Initial guesses: timed chart paths sampled on the ``K`` intervals.

    ``to``'s own plan without margins (an optimised Bézier, ``to_plan.plan_transition``),
    the straight chart path and two bowed Béziers, each timed by the project's TOPP
    (``to_timing.evaluate_path``); paths the admissible set refuses are skipped.

    Returns
    -------
    dict
        ``{name: (T, q (K+1, 2), qdot (K+1, 2), qddot (K, 2))}``.
    """
    free = TOOptions(rate_margin=0.0, accel_margin=0.0, max_evaluations=300)
    D = q1 - q0
    perp = np.array([-D[1], D[0]])
    paths = {}
    setting = PathSetting(positions, limits, chart, free)
    plan = plan_transition(positions, limits, chart, q0, np.zeros(2), q1, free)
    if plan.legs and math.isfinite(plan.total_time):
        # Without margins the plan may break a limit between its grid points; it is
        # only a guess.
        paths["to-plan"] = plan
    for name, bow in (("straight", 0.0), ("bow+", 0.3), ("bow-", -0.3)):
        control = np.stack([q0, q0 + D / 3 + bow * perp, q0 + 2 * D / 3 + bow * perp, q1])
        path = BezierPath(control)
        profile, problem, _ = evaluate_path(setting, path, 0.0, 400)
        if problem is None and profile is not None and math.isfinite(profile.total_time):
            paths[name] = Plan(chart, (Leg(path, profile),), name, q1)
    guesses = {}
    for name, p in paths.items():
        total = p.total_time
        t = np.linspace(0.0, total, K + 1)
        q, qdot = p.sample(t)
        qdot[[0, -1]] = 0.0
        q[0], q[-1] = q0, q1
        guesses[name] = (total, q, qdot, np.diff(qdot, axis=0) / (total / K))
    return guesses


def dense_samples(solution_q, solution_qdot, solution_qddot, total_time: float, per: int):
    """The exact piecewise-quadratic chart motion at ``per`` points per interval.

    Returns
    -------
    t : (M,) ndarray
        s.
    q, qdot, qddot : (M, 2) ndarray
    """
    K = solution_qddot.shape[0]
    h = total_time / K
    tau = np.arange(per) * (h / per)
    q = solution_q[:-1, None, :] + solution_qdot[:-1, None, :] * tau[None, :, None]
    q = q + 0.5 * solution_qddot[:, None, :] * tau[None, :, None] ** 2
    qdot = solution_qdot[:-1, None, :] + solution_qddot[:, None, :] * tau[None, :, None]
    qddot = np.broadcast_to(solution_qddot[:, None, :], q.shape)
    t = (np.arange(K)[:, None] * h + tau[None, :]).ravel()
    t = np.append(t, total_time)
    q = np.vstack([q.reshape(-1, 2), solution_q[-1]])
    qdot = np.vstack([qdot.reshape(-1, 2), solution_qdot[-1]])
    qddot = np.vstack([qddot.reshape(-1, 2), solution_qddot[-1]])
    return t, q, qdot, qddot


def dense_check(
    positions: np.ndarray,
    limits: SteeringLimits,
    chart: str,
    q1: np.ndarray,
    total_time: float,
    q: np.ndarray,
    qdot: np.ndarray,
    qddot: np.ndarray,
    options: OptimumOptions,
) -> DenseCheck:
    """Measure a solution between its nodes with the numpy kinematics (eq. 1-4).

    Angles from ``kinematics.steering_angles``, rates and accelerations from
    ``kinematics.jacobian_and_second_order`` at ``options.dense`` points per interval,
    admissibility from ``to_path.path_problem``. The limits are the full ones,
    whatever fractions the solve used.
    """
    t, qs, vs, accs = dense_samples(q, qdot, qddot, total_time, options.dense)
    M = t.size
    s = np.empty((M, positions.shape[0]))
    omega = np.empty_like(s)
    alpha = np.empty_like(s)
    for k in range(M):
        s[k] = kin.steering_angles(positions, qs[k], chart)
        J, g = kin.jacobian_and_second_order(positions, qs[k], vs[k], chart)
        omega[k] = J @ vs[k]
        alpha[k] = J @ accs[k] + g
    U, W, _ = kin.chart_terms_batch(positions, qs, chart)
    nz = np.ones(M) if chart == kin.CARTESIAN else np.cos(qs[:, 0])
    samples = PathSamples(t, qs, s, omega, alpha, U, W, nz)
    problem = path_problem(samples, limits, chart, options.wheel_margin, options.pole_margin)
    goal = kin.steering_angles(positions, q1, chart)
    err = np.max(np.abs(s - goal[None, :]), axis=1)

    def settled_from(outside: np.ndarray) -> float:
        bad = np.flatnonzero(outside)
        return 0.0 if bad.size == 0 else float(t[min(bad[-1] + 1, M - 1)])

    fast = np.max(np.abs(omega), axis=1) >= ARRIVAL_RATE
    return DenseCheck(
        rate_ratio=float(np.max(np.abs(omega))) / limits.max_rate,
        accel_ratio=float(np.max(np.abs(alpha))) / limits.max_accel,
        problem=problem,
        end_error_deg=math.degrees(float(err[-1])),
        arrival_s=settled_from((err > ARRIVAL_ANGLE) | fast),
        within_s=settled_from(err > ARRIVAL_ANGLE),
    )


def solve_transition(
    positions: np.ndarray,
    limits: SteeringLimits,
    chart: str,
    q0: np.ndarray,
    q1: np.ndarray,
    options: OptimumOptions | None = None,
    coarse_nodes: int = 100,
) -> tuple[Solution | None, list[Solution]]:
    """``T*`` from rest at ``q0`` to rest at ``q1``: IPOPT from every initial path.

    Every initial path (:func:`initial_paths`) is solved on ``coarse_nodes``
    intervals; the fastest coarse solution that passes its dense check is then
    resampled onto ``options.nodes`` intervals and solved again. A solution whose dense
    check exceeds a limit is re-solved, warm, with that limit tightened by the excess
    (at most five times, each time harder). Solves run one after another.

    Parameters
    ----------
    positions : (N, 2) ndarray
    limits : SteeringLimits
    chart : str
    q0, q1 : (2,) ndarray
        Start and target chart points (``q1`` the representative nearest ``q0``).
    options : OptimumOptions, optional
    coarse_nodes : int
        Intervals of the solves from the initial paths.

    Returns
    -------
    best : Solution or None
        The final solution, when it passed :func:`dense_check`.
    tried : list of Solution
        The coarse solution from each initial path, then the final one.
    """
    options = options or OptimumOptions()
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    sides = frontier_sides(positions, q0, q1, chart)
    coarse = replace(options, nodes=min(coarse_nodes, options.nodes))

    def problem(opts: OptimumOptions) -> tuple:
        return (positions, limits, chart, *_collocation(positions, limits, chart, sides, opts))

    small = problem(coarse)
    tried = []
    for name, guess in initial_paths(positions, limits, chart, q0, q1, coarse.nodes).items():
        tried.append(_solve_checked(small, q0, q1, coarse, guess, name))
    good = [s for s in tried if _accepted(s, coarse)]
    if not good:
        return None, tried
    start = min(good, key=lambda s: s.total_time)
    if coarse.nodes == options.nodes:
        return start, tried
    guess = _resample(start, options.nodes)
    final = _solve_checked(problem(options), q0, q1, options, guess, start.initial)
    tried.append(final)
    return (final if _accepted(final, options) else None), tried


def _resample(solution: Solution, K: int) -> tuple:
    """A solution's exact motion at ``K + 1`` evenly spaced times (an initial guess)."""
    t, q, qdot, _ = dense_samples(solution.q, solution.qdot, solution.qddot, solution.total_time, 8)
    times = np.linspace(0.0, solution.total_time, K + 1)
    qs = np.column_stack([np.interp(times, t, q[:, j]) for j in range(2)])
    vs = np.column_stack([np.interp(times, t, qdot[:, j]) for j in range(2)])
    return solution.total_time, qs, vs, np.diff(vs, axis=0) / (solution.total_time / K)


def _solve_checked(problem, q0, q1, options, guess, name) -> Solution:
    """One IPOPT solve from ``guess``, tightened and re-solved while the dense check fails.

    ``problem`` is ``(positions, limits, chart, solver, bounds)`` for ``options.nodes``.
    """
    positions, limits, chart, solver, bounds = problem
    K = options.nodes
    x0 = _pack(*guess)
    fractions = (options.rate_fraction, options.accel_fraction)
    for attempt in range(6):
        lbx, ubx, lbg, ubg = bounds(q0, q1, *fractions)
        out = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        status = solver.stats()["return_status"]
        x0 = np.asarray(out["x"]).ravel()
        total, q, qdot, qddot = _unpack(x0, K)
        check = dense_check(positions, limits, chart, q1, total, q, qdot, qddot, options)
        excess_r = check.rate_ratio / options.rate_fraction
        excess_a = check.accel_ratio / options.accel_fraction
        if max(excess_r, excess_a) <= 1.0 + DENSE_TOLERANCE or check.problem is not None:
            break
        # Tighten by the excess, more each time it was not enough.
        power = 1 + attempt
        fractions = (
            fractions[0] / max(excess_r, 1.0) ** power,
            fractions[1] / max(excess_a, 1.0) ** power,
        )
    return Solution(total, q, qdot, qddot, name, status, check)


def _accepted(solution: Solution, options: OptimumOptions) -> bool:
    return solution.status == "Solve_Succeeded" and _within(solution.check, options)


def _within(check: DenseCheck, options: OptimumOptions) -> bool:
    r = check.rate_ratio / options.rate_fraction
    a = check.accel_ratio / options.accel_fraction
    return (
        check.problem is None and max(r, a) <= 1.0 + DENSE_TOLERANCE and check.end_error_deg < 1e-4
    )


def per_wheel_bound(positions: np.ndarray, limits: SteeringLimits, chart, q0, q1) -> float:
    """The rest-to-rest per-wheel bound of the transition (docs/theory.md §11), s."""
    s0 = kin.steering_angles(positions, q0, chart)
    s1 = kin.steering_angles(positions, q1, chart)
    return rest_to_rest_time(s1 - s0, limits)
