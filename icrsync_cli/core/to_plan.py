"""Planning a transition of the time-optimal controller: the fastest feasible plan.

From a planned ICR state ``(q, q̇)`` to rest at the target, :func:`plan_transition`
times the straight chart path, the optimised Bézier and, from a moving start, "brake,
then go" (:mod:`.to_search`), refuses every candidate that breaks a limit sampled at
the controller period, and keeps the fastest (docs/theory.md §11).

The candidates of :func:`plan_transition`, each timed on ``options.grid`` segments:

* ``straight``: the straight chart path. From a moving start its start speed is
  ``q̇0`` projected on the chord; the velocity across the chord is dropped, and
  the candidate is refused when that jump in wheel rates exceeds the
  acceleration reserve ``accel_margin A_max period``.
* ``bezier``: the optimised cubic Bézier (:func:`optimise_path`), tangent to
  ``q̇0`` from a moving start; from rest refined to degree 7 (``refine_path``).
* ``brake+...`` (moving start only): :func:`brake_leg` to rest along ``q̇0``,
  then the best rest-to-rest plan from there. This always exists and is the
  fallback when the target lies behind the current motion. It is skipped when the
  brake plus the per-wheel rest-to-rest bound from its end already take longer
  than a feasible direct candidate (no rest-to-rest plan beats that bound).

A candidate is refused when its path fails :func:`path_problem`, its timing law
cannot start from the current speed, or its angles sampled at ``period`` break
``Omega_max T`` or ``A_max T²`` (:func:`sampled_violation`). The fastest of the
rest wins.

Pure numpy. No I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import kinematics as kin
from .actuators import rest_to_rest_time
from .model import SteeringLimits
from .to_options import PathSetting, TOOptions, limits_for_plan, rate_jump_tolerance
from .to_path import BezierPath, angle_derivatives, sample_path, straight_path
from .to_search import brake_leg, optimise_path
from .to_timing import Leg, Profile, evaluate_path


@dataclass(frozen=True)
class Plan:
    """A planned transition: one or two legs, each a chart path and its timing law.

    Attributes
    ----------
    chart : str
    legs : tuple of Leg
        Empty for a hold (already at rest on the target). Two legs when the plan
        first brakes to rest along the current ICR velocity and then sets off.
    kind : str
        ``"hold"``, ``"straight"``, ``"bezier"`` or ``"brake+straight"`` /
        ``"brake+bezier"``.
    hold : (2,) ndarray
        The chart point held before the first leg starts and after the last ends
        (the target, or the start for a hold).
    feasible : bool
        The paths passed :func:`path_problem`, the timing laws met every limit from
        the actual start speed, and the plan sampled at the controller period stays
        within the actuator's one-period limits.
    problem : str or None
        Why not, when not feasible.
    rate_jump : float
        Largest wheel-rate discontinuity at the start, rad/s (a straight path from a
        moving start drops the start velocity's component across it).
    times : dict
        Total time of each candidate tried, s (``inf`` when refused).
    problems : dict
        Why each refused candidate was refused.
    evaluations : int
        TOPP evaluations used by the path optimisation(s).
    sampled_ratio : float
        :func:`sampled_violation` of the plan's angles sampled at the controller
        period: at most 1 when every step is within ``Omega_max T`` and
        ``A_max T²``.
    """

    chart: str
    legs: tuple[Leg, ...]
    kind: str
    hold: np.ndarray
    feasible: bool = True
    problem: str | None = None
    rate_jump: float = 0.0
    times: dict = field(default_factory=dict)
    problems: dict = field(default_factory=dict)
    evaluations: int = 0
    sampled_ratio: float = 0.0

    @property
    def total_time(self) -> float:
        """Duration of the transition, s (0 for a hold)."""
        return float(sum(leg.duration for leg in self.legs))

    @property
    def path(self) -> BezierPath | None:
        """The last leg's path (the one that ends on the target), or None."""
        return self.legs[-1].path if self.legs else None

    @property
    def profile(self) -> Profile | None:
        """The last leg's timing law, or None."""
        return self.legs[-1].profile if self.legs else None

    def sample(self, times: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Planned chart points and velocities at times since the plan started.

        Parameters
        ----------
        times : float or (M,) array_like
            s. Before 0 and after :attr:`total_time` the plan rests (at the start and
            at :attr:`hold` respectively).

        Returns
        -------
        q, qdot : (M, 2) ndarray
            Chart units and chart units per s.
        """
        tq = np.atleast_1d(np.asarray(times, dtype=float))
        q = np.tile(np.asarray(self.hold, float), (tq.size, 1))
        qdot = np.zeros((tq.size, 2))
        start = 0.0
        for i, leg in enumerate(self.legs):
            end = start + leg.duration
            last = i == len(self.legs) - 1
            sel = (tq >= start) & ((tq < end) | last) if i else (tq < end) | last
            if np.any(sel):
                lam, lamdot, _ = leg.profile.sample(tq[sel] - start)
                q[sel] = leg.path.point(lam)
                qdot[sel] = leg.path.derivative(lam) * lamdot[:, None]
            start = end
        if self.legs:
            done = tq >= start
            q[done] = self.legs[-1].path.end
            qdot[done] = 0.0
        return q, qdot

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Planned chart point (2,) and velocity (2,) ``t`` s after the plan started."""
        q, qdot = self.sample(t)
        return q[0], qdot[0]


def hold_plan(chart: str, q: np.ndarray) -> Plan:
    return Plan(chart, (), "hold", np.asarray(q, float).copy())


def sampled_angles(positions: np.ndarray, plan: Plan, T: float) -> np.ndarray:
    """Planned wheel angles at ``t = 0, T, 2T, ...`` until the end of the plan.

    These are exactly the angles the controller hands to eq. 9 (its clock starts at
    the replan).

    Parameters
    ----------
    positions : (N, 2) ndarray
    plan : Plan
    T : float
        Controller period, s.

    Returns
    -------
    (M, N) ndarray
        rad; the last row is the end of the plan.
    """
    n = int(math.ceil(plan.total_time / T)) + 1
    q, _ = plan.sample(np.arange(n) * T)
    zeros = np.zeros_like(q)
    _, _, _, U, W, _ = angle_derivatives(positions, q, zeros, zeros, plan.chart)
    return kin.continuous_angles(U, W)


def sampled_violation(angles: np.ndarray, limits: SteeringLimits, T: float) -> float:
    """Largest ratio of the sampled plan to the actuator's one-period limits.

    ``max(max |Δs| / (Omega_max T), max |Δ²s| / (A_max T²))`` over wheels and periods,
    with ``Δ`` the difference between consecutive samples of ``angles`` (M, N) taken
    at period ``T``; at most 1 means every step stays within what a ramped drive
    can do, before eq. 9's own lag.
    """
    if angles.shape[0] < 2:
        return 0.0
    d1 = np.diff(angles, axis=0)
    worst = float(np.max(np.abs(d1))) / (limits.max_rate * T)
    if angles.shape[0] >= 3:
        d2 = np.diff(angles, 2, axis=0)
        worst = max(worst, float(np.max(np.abs(d2))) / (limits.max_accel * T * T))
    return worst


def _end_angles(
    positions: np.ndarray, path: BezierPath, chart: str, reference: np.ndarray | None
) -> np.ndarray | None:
    """The wheels' angles at the end of ``path``, followed from ``reference`` (rad)."""
    if reference is None:
        return None
    samples = sample_path(positions, path, np.linspace(0.0, 1.0, 65), chart)
    return kin.continuous_angles(samples.U, samples.W, reference)[-1]


def plan_transition(
    positions: np.ndarray,
    limits: SteeringLimits,
    chart: str,
    q0: np.ndarray,
    qdot0: np.ndarray,
    q1: np.ndarray,
    options: TOOptions | None = None,
    period: float = 0.2,
    reference: np.ndarray | None = None,
) -> Plan:
    """The fastest feasible transition from ``(q0, q̇0)`` to rest at ``q1``.

    The candidates and how they are refused: the module docstring.

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    limits : SteeringLimits
        Actuator limits (the margins are applied here).
    chart : str
    q0, qdot0 : (2,) array_like
        Current planned ICR chart point and velocity.
    q1 : (2,) array_like
        Target chart point (the representative nearest ``q0``, docs/theory.md §2).
    options : TOOptions, optional
    period : float
        Controller period ``T``, s.
    reference : (N,) ndarray, optional
        The wheels' angles at ``q0``, rad: each candidate must keep every wheel's
        angle, followed continuously from it, in range (:func:`path_problem`).

    Returns
    -------
    Plan
        ``kind = "hold"`` when already at rest on the target. When no candidate is
        feasible the least bad one is returned with ``feasible = False``.
    """
    options = options or TOOptions()
    q0 = np.asarray(q0, float)
    qdot0 = np.asarray(qdot0, float)
    q1 = np.asarray(q1, float)
    s0 = kin.steering_angles(positions, q0, chart)
    s1 = kin.steering_angles(positions, q1, chart)
    J0 = kin.jacobian(positions, q0, chart)
    rate0 = J0 @ qdot0
    moving = float(np.max(np.abs(rate0))) > 1e-9
    if not moving and float(np.max(np.abs(kin.wrap_axis(s1 - s0)))) < 1e-9:
        return hold_plan(chart, q0)
    if not moving:
        qdot0 = np.zeros(2)
        rate0 = np.zeros_like(rate0)
    jump_tol = rate_jump_tolerance(limits, options, period)
    setting = PathSetting(positions, limits, chart, options, jump_tol, reference)
    found = _Candidates(setting, q1, period)
    d = q1 - q0
    D2 = float(d @ d)
    if D2 > 1e-18:
        lamdot0 = max(0.0, float(qdot0 @ d) / D2)
        jump = float(np.max(np.abs(rate0 - J0 @ d * lamdot0)))
        found.single("straight", straight_path(q0, q1), lamdot0, jump, J0, rate0)
    if options.optimise or not found.items:
        bez, lamdot0, _, used = optimise_path(setting, q0, qdot0, q1)
        found.evaluations += used
        found.single("bezier", bez, lamdot0, 0.0, J0, rate0)
    if moving:
        found.brake_then_go(q0, qdot0)
    return found.best(q0)


class _Candidates:
    """The candidate plans of one :func:`plan_transition`, each checked as it is added.

    ``items`` holds ``(plan, sampled ratio)`` pairs; ``times`` and ``problems`` are the
    ``Plan`` fields of the same names. The setting's ``rate_tolerance`` is the plan's
    tolerance for a rate jump at the start, rad/s.
    """

    def __init__(self, setting: PathSetting, q1: np.ndarray, period: float) -> None:
        self.setting, self.q1, self.period = setting, q1, period
        self.times: dict = {}
        self.problems: dict = {}
        self.items: list[tuple[Plan, float]] = []
        self.evaluations = 0

    def add(self, kind: str, legs: tuple[Leg, ...], jump: float, problem: str | None) -> None:
        """Check a candidate sampled at the period, and keep it with its verdict."""
        ratio = math.inf
        period = self.period
        plan = Plan(self.setting.chart, legs, kind, self.q1)
        if legs and math.isfinite(plan.total_time):
            angles = sampled_angles(self.setting.positions, plan, period)
            ratio = sampled_violation(angles, self.setting.limits, period)
        if problem is None and jump > self.setting.rate_tolerance:
            problem = f"the path drops the start velocity (rate jump {jump:.3g} rad/s)"
        if problem is None and ratio > 1.0 + 1e-9:
            problem = f"sampled at {period:g} s the plan exceeds a limit ({ratio:.3f} of it)"
        if problem is None and not legs:
            problem = "no path"
        self.times[kind] = plan.total_time if problem is None else math.inf
        if problem is not None:
            self.problems[kind] = problem
        self.items.append(
            (Plan(self.setting.chart, legs, kind, self.q1, problem is None, problem, jump), ratio)
        )

    def single(self, kind, path: BezierPath, lamdot0: float, jump: float, J0, rate0) -> None:
        """Time one path on the fine grid and add it (``J0``, ``rate0``: the start's)."""
        profile, problem, _ = evaluate_path(self.setting, path, lamdot0, self.setting.options.grid)
        if profile is not None and profile.start_clamped:
            start_rate = J0 @ path.derivative(0.0)[0] * profile.lamdot[0]
            jump = max(jump, float(np.max(np.abs(rate0 - start_rate))))
        legs = (Leg(path, profile),) if profile is not None else ()
        self.add(kind, legs, jump, problem)

    def brake_then_go(self, q0: np.ndarray, qdot0: np.ndarray) -> None:
        """Add ``brake+...``: :func:`brake_leg` to rest, then the best plan from there."""
        positions, limits, chart = self.setting.positions, self.setting.limits, self.setting.chart
        brake, used = brake_leg(self.setting, q0, qdot0)
        self.evaluations += used
        if brake is None:
            self.problems["brake"] = "no braking leg along the current velocity is feasible"
            return
        # No rest-to-rest plan beats the per-wheel bound (docs/theory.md §11): when the
        # brake and that bound already take longer than a feasible candidate, skip it.
        end = brake.path.end
        s_rest = kin.steering_angles(positions, end, chart)
        delta = kin.wrap_axis(kin.steering_angles(positions, self.q1, chart) - s_rest)
        om, acc = limits_for_plan(limits, self.setting.options)
        bound = rest_to_rest_time(delta, replace(limits, max_rate=om, max_accel=acc))
        if brake.duration + bound >= self.fastest():
            self.problems["brake"] = "braking first cannot beat the direct path"
            return
        # Replans from a moving state come often (each new target mid-transition,
        # each drift) and stay cheap: the leg after the brake is not refined.
        rest = plan_transition(
            positions,
            limits,
            chart,
            brake.path.end,
            np.zeros(2),
            self.q1,
            replace(self.setting.options, refine_evaluations=0),
            self.period,
            _end_angles(positions, brake.path, chart, self.setting.reference),
        )
        self.evaluations += rest.evaluations
        self.add("brake+" + rest.kind, (brake, *rest.legs), 0.0, rest.problem)

    def fastest(self) -> float:
        """Total time of the fastest feasible candidate so far, s (inf if none)."""
        return min((p.total_time for p, _ in self.items if p.feasible), default=math.inf)

    def best(self, q0: np.ndarray) -> Plan:
        """The fastest feasible candidate, else the least bad timed one, else a hold."""
        good = [(p, r) for p, r in self.items if p.feasible]
        if good:
            best, ratio = min(good, key=lambda c: c[0].total_time)
        else:
            timed = [(p, r) for p, r in self.items if p.legs and math.isfinite(p.total_time)]
            if not timed:
                return Plan(
                    self.setting.chart,
                    (),
                    "hold",
                    q0,
                    False,
                    "; ".join(self.problems.values()) or None,
                    times=self.times,
                    problems=self.problems,
                    evaluations=self.evaluations,
                )
            jump_tol = self.setting.rate_tolerance
            best, ratio = min(
                timed, key=lambda c: (c[0].rate_jump > jump_tol, c[1], c[0].total_time)
            )
        return Plan(
            self.setting.chart,
            best.legs,
            best.kind,
            self.q1,
            best.feasible,
            best.problem,
            best.rate_jump,
            self.times,
            self.problems,
            self.evaluations,
            ratio,
        )
