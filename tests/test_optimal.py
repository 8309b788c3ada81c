"""The time-optimal synchronized controller ``to`` (issue 8, docs/theory.md §11).

The timing law is checked against the closed-form rest-to-rest time of docs/theory.md §11,
against its own limits on the real ExoMars paths and on random paths; the path
checks against the frontiers and wheels of docs/theory.md §1; the controller against SM on
every Table I transition started from rest, and on transitions interrupted by a new
event.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.actuators import rest_to_rest_time
from icrsync_cli.core.control_types import ChartState, Measurement, Target
from icrsync_cli.core.model import ACKERMANN, POINT_TURN, Event, Sequence, SteeringLimits
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.core.to_controller import TimeOptimalController
from icrsync_cli.core.to_options import PathSetting, TOOptions
from icrsync_cli.core.to_path import (
    BezierPath,
    angle_derivatives,
    elevated,
    path_problem,
    sample_path,
    straight_path,
    target_point,
)
from icrsync_cli.core.to_plan import plan_transition, sampled_angles, sampled_violation
from icrsync_cli.core.to_search import optimise_path, refine_path
from icrsync_cli.core.to_timing import evaluate_path, time_optimal_profile
from icrsync_cli.inputs.config import default_rover, load_rover, load_sequence
from icrsync_cli.report.optimum_table import load_table, sequence_optimum

ROVER = default_rover()
P = ROVER.positions
LIMITS = ROVER.steering
T = ROVER.controller.T
INF = math.inf

#: Table I transitions (docs/theory.md §12), as (mode, from ICR, to ICR).
TABLE_I = {
    POINT_TURN: [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (1.0, 0.3), (-1.0, -0.3), (0.0, 0.0)],
    ACKERMANN: [
        (0.0, INF),
        (0.0, 0.7),
        (0.0, -0.7),
        (0.0, 0.7),
        (0.0, -0.7),
        (0.92, 1.09),
        (-0.92, 1.09),
        (0.92, -1.09),
        (-0.92, -1.09),
        (0.0, INF),
    ],
}


def _chart_points(mode, a, b):
    chart = kin.chart_for_mode(mode)
    q0 = kin.q_from_n(kin.icr_to_n(a), chart)
    return chart, q0, target_point(kin.icr_to_n(b), chart, q0)


def _margined(options=None):
    o = options or TOOptions()
    return (1 - o.rate_margin) * LIMITS.max_rate, (1 - o.accel_margin) * LIMITS.max_accel


# ---------------------------------------------------------------------------
# Timing law
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "delta_s",
    [0.2, 0.8, 1.42, 2.5],  # Omega²/A = 0.848 rad: two triangles, two trapezoids
)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_single_linear_wheel_matches_the_rest_to_rest_bound(delta_s, sign):
    """docs/theory.md §11: one wheel with s(λ) = Δs λ from rest to rest is the triangle
    (Δs <= Ω²/A) or trapezoid of the closed form, within 0.5%."""
    lam = np.linspace(0.0, 1.0, 401)
    ds = sign * delta_s
    profile = time_optimal_profile(
        np.full(lam.size, ds), np.zeros(lam.size), lam, LIMITS.max_rate, LIMITS.max_accel
    )
    bound = rest_to_rest_time(np.array([ds]), LIMITS)
    assert profile.feasible and not profile.start_clamped
    assert profile.total_time == pytest.approx(bound, rel=5e-3)
    assert profile.lamdot[0] == 0.0 and profile.lamdot[-1] == 0.0


def test_non_uniform_grid_gives_the_same_time():
    """The grid need not be uniform (paths use an adapted grid)."""
    lam = np.linspace(0.0, 1.0, 301) ** 1.7
    profile = time_optimal_profile(
        np.full(lam.size, 1.42), np.zeros(lam.size), lam, LIMITS.max_rate, LIMITS.max_accel
    )
    assert profile.total_time == pytest.approx(rest_to_rest_time(np.array([1.42]), LIMITS), 5e-3)


def test_sampling_the_profile_is_consistent():
    """λ(t), λ̇(t) from ``sample`` agree with the grid and with each other."""
    lam = np.linspace(0.0, 1.0, 201)
    profile = time_optimal_profile(
        np.full(lam.size, 1.42), np.zeros(lam.size), lam, LIMITS.max_rate, LIMITS.max_accel
    )
    l_grid, v_grid, _ = profile.sample(profile.t)
    np.testing.assert_allclose(l_grid, profile.lam, atol=1e-12)
    np.testing.assert_allclose(v_grid[:-1], profile.lamdot[:-1], atol=1e-12)
    t = np.linspace(0.0, profile.total_time, 2001)
    lam_t, lamdot_t, _ = profile.sample(t)
    assert np.all(np.diff(lam_t) >= -1e-15)
    np.testing.assert_allclose(np.gradient(lam_t, t)[5:-5], lamdot_t[5:-5], atol=2e-4)
    assert profile.sample(profile.total_time + 5.0)[0][0] == 1.0


def test_moving_and_infeasible_starts():
    """A feasible moving start is kept; one too fast to stop is clamped and reported."""
    lam = np.linspace(0.0, 1.0, 401)
    sp, ss = np.full(lam.size, 1.0), np.zeros(lam.size)
    # 0.1 rad/s with 1 rad to go: it can stop (needs 0.17 rad at A).
    moving = time_optimal_profile(sp, ss, lam, LIMITS.max_rate, LIMITS.max_accel, 0.1)
    assert not moving.start_clamped and moving.lamdot[0] == pytest.approx(0.1)
    assert moving.total_time < time_optimal_profile(sp, ss, lam, 0.16, 0.0302).total_time
    # Over the rate limit, or too fast to stop within 0.1 rad: clamped.
    too_fast = time_optimal_profile(sp, ss, lam, LIMITS.max_rate, LIMITS.max_accel, 0.2)
    assert too_fast.start_clamped and too_fast.lamdot[0] <= LIMITS.max_rate * (1 + 1e-12)
    short = time_optimal_profile(sp * 0.1, ss, lam, LIMITS.max_rate, LIMITS.max_accel, 1.5)
    assert short.start_clamped


def test_timing_law_is_fast_enough():
    """A 400-point grid with 6 wheels is planned in milliseconds (target < 20 ms;
    the bound here is loose so that a loaded test machine does not fail it)."""
    import time

    chart, q0, q1 = _chart_points(ACKERMANN, (0.0, INF), (0.0, 0.7))
    lam = np.linspace(0.0, 1.0, 401)
    smp = sample_path(P, straight_path(q0, q1), lam, chart)
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        time_optimal_profile(smp.s_prime, smp.s_second, lam, 0.16, 0.0302)
        best = min(best, time.perf_counter() - t0)
    assert best < 0.1


def _check_profile_limits(profile, s_prime, s_second, om, acc):
    omega, a0, a1 = profile.wheel_rates(s_prime, s_second)
    assert np.max(np.abs(omega)) <= om * (1 + 1e-9)
    assert np.max(np.abs(a0)) <= acc * (1 + 1e-9)
    assert np.max(np.abs(a1)) <= acc * (1 + 1e-9)


@st.composite
def monotone_paths(draw):
    """Random smooth monotone wheel paths s_i(λ) = Δs_i (λ + a_i sin(2π f λ)/(2π f))."""
    n = draw(st.integers(1, 4))
    k = draw(st.integers(20, 200))
    f = draw(st.integers(1, 3))
    ds = np.array([draw(st.floats(0.05, 2.5)) * draw(st.sampled_from([-1, 1])) for _ in range(n)])
    amp = np.array([draw(st.floats(-0.8, 0.8)) for _ in range(n)])
    return k, f, ds, amp


@settings(max_examples=50, deadline=None)
@given(monotone_paths())
def test_timing_law_respects_limits_on_random_monotone_paths(case):
    """Property (docs/theory.md §11): at every grid point, at both ends of every segment,
    |s' λ̇| <= Ω and |s'' λ̇² + s' λ̈| <= A; the time is finite, at least the
    unsynchronized lower bound (within the grid's discretisation), λ is monotone and
    the end is at rest."""
    k, f, ds, amp = case
    lam = np.linspace(0.0, 1.0, k + 1)
    w = 2 * math.pi * f
    sp = ds[None, :] * (1.0 + amp[None, :] * np.cos(w * lam[:, None]))
    ss = -ds[None, :] * amp[None, :] * w * np.sin(w * lam[:, None])
    profile = time_optimal_profile(sp, ss, lam, LIMITS.max_rate, LIMITS.max_accel)
    assert profile.feasible and math.isfinite(profile.total_time)
    _check_profile_limits(profile, sp, ss, LIMITS.max_rate, LIMITS.max_accel)
    assert np.all(np.diff(profile.t) > 0.0)
    assert profile.lamdot[-1] == 0.0 and profile.lamdot[0] == 0.0
    assert profile.total_time >= 0.97 * rest_to_rest_time(ds, LIMITS)


def _lp_controllable_sets(sp, ss, lam, omega, acc, x_end=0.0):
    """The controllable sets of the TOPP, stage by stage, as linear programs in (x, u).

    Straight from the problem of ``time_optimal_profile``'s docstring, not from its
    (m, half) rows: K_K = {0}; K_k = {x >= 0 : |s'_k| sqrt(x) <= Ω,
    |s''_k x + s'_k u| <= A, |s''_{k+1} (x + 2Δu) + s'_{k+1} u| <= A for every wheel,
    x + 2Δu in K_{k+1}}, from K_K = {x_end}. Returns (lo, hi) per grid point, or None
    once a set is empty.
    """
    from scipy.optimize import linprog

    K = lam.size - 1
    lo, hi = [x_end], [x_end]
    for k in range(K - 1, -1, -1):
        two = 2.0 * (lam[k + 1] - lam[k])
        rows = []
        for i in range(sp.shape[1]):
            a0, b0 = ss[k, i], sp[k, i]
            a1, b1 = ss[k + 1, i], sp[k + 1, i] + two * ss[k + 1, i]
            rows += [[a0, b0], [-a0, -b0], [a1, b1], [-a1, -b1]]
        bounds_rhs = [acc] * len(rows)
        rows += [[1.0, two], [-1.0, -two]]  # x + 2Δu within K_{k+1}
        bounds_rhs += [hi[-1], -lo[-1]]
        peak = np.abs(sp[k]).max()
        x_top = (omega / peak) ** 2 if peak > 0 else None
        ends = []
        for sense in (1.0, -1.0):
            res = linprog(
                [sense, 0.0],
                A_ub=np.array(rows),
                b_ub=np.array(bounds_rhs),
                bounds=[(0.0, x_top), (None, None)],
                method="highs",
            )
            if res.status != 0:
                return None
            ends.append(res.x[0])
        lo.append(ends[0])
        hi.append(ends[1])
    return np.array(lo[::-1]), np.array(hi[::-1])


@settings(max_examples=40, deadline=None)
@given(
    st.integers(2, 6),
    st.integers(1, 3),
    st.integers(0, 2**32 - 1),
    st.floats(1.0, 80.0),
    st.sampled_from([0.0, 0.05, 0.3]),
)
def test_controllable_sets_are_the_linear_programs_they_stand_for(
    K, n, seed, curvature, lamdot_end
):
    """The backward pass (TOPP-RA's controllable sets) against one LP per stage, on
    random rows, strongly curved ones among them: ``s''`` up to 80 times ``s'`` makes
    ``1 + 2Δ m`` negative, the case in which a row bounds ``x`` the other way; and
    with a moving end, where the lower bounds leave 0."""
    rng = np.random.default_rng(seed)
    lam = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.05, 0.95, K - 1)]))
    assume(np.all(np.diff(lam) > 0.02))
    sp = rng.uniform(-1.0, 1.0, (K + 1, n))
    ss = rng.uniform(-curvature, curvature, (K + 1, n)) * np.abs(sp).max()
    profile = time_optimal_profile(sp, ss, lam, 0.16, 0.0302, lamdot_end=lamdot_end)
    # The end speed, lowered to what the limits allow there, is the last set.
    reference = _lp_controllable_sets(sp, ss, lam, 0.16, 0.0302, float(profile.x_hi[-1]))
    assume(reference is not None)
    # (The forward pass may still stall at rest inside a set, an infinite time; the
    # sets are what is checked here.)
    lo, hi = reference
    scale = max(1.0, float(np.max(hi)))
    assert np.allclose(profile.x_hi, hi, rtol=1e-7, atol=1e-9 * scale)
    assert np.allclose(profile.x_lo, lo, rtol=1e-7, atol=1e-9 * scale)


# ---------------------------------------------------------------------------
# Paths
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("chart", [kin.CARTESIAN, kin.UNISPHERE])
def test_angle_derivatives_match_kinematics_and_finite_differences(chart):
    """s' = J q' and s'' = J q'' + g(q, q') (docs/theory.md §3), vectorised along a Bézier."""
    if chart == kin.CARTESIAN:
        ctrl = np.array([[1.0, 0.3], [0.6, -0.3], [-0.6, 0.3], [-1.0, -0.3]])
    else:
        ctrl = np.array([[1.2, 0.9], [1.0, 1.3], [1.5, 1.8], [1.9, 2.2]])
    path = BezierPath(ctrl)
    lam = np.linspace(0.05, 0.95, 7)
    s, s1, s2, _, _, _ = angle_derivatives(
        P, path.point(lam), path.derivative(lam), path.second_derivative(lam), chart
    )
    for i, l in enumerate(lam):
        q, v, a = path.point(l)[0], path.derivative(l)[0], path.second_derivative(l)[0]
        J, g = kin.jacobian_and_second_order(P, q, v, chart)
        np.testing.assert_allclose(s[i], kin.steering_angles(P, q, chart), atol=1e-12)
        np.testing.assert_allclose(s1[i], J @ v, atol=1e-12)
        np.testing.assert_allclose(s2[i], J @ a + g, atol=1e-12)
    h = 1e-5
    sp = (sample_path(P, path, lam + h, chart).s - sample_path(P, path, lam - h, chart).s) / (2 * h)
    spp = (
        sample_path(P, path, lam + h, chart).s - 2 * s + sample_path(P, path, lam - h, chart).s
    ) / h**2
    np.testing.assert_allclose(s1, sp, atol=1e-6)
    np.testing.assert_allclose(s2, spp, atol=2e-3)


@settings(max_examples=40, deadline=None)
@given(
    degree=st.integers(1, 9),
    seed=st.integers(0, 2**32 - 1),
    lam=st.floats(0.05, 0.95),
)
def test_bezier_of_any_degree_matches_differences_and_keeps_its_curve_when_raised(
    degree, seed, lam
):
    """q' and q'' against central differences of q and q', for every degree; degree
    elevation gives the same curve (so the refinement starts where the cubic ended)."""
    path = BezierPath(np.random.default_rng(seed).normal(size=(degree + 1, 2)))
    h = 1e-5
    fd1 = (path.point(lam + h) - path.point(lam - h)) / (2 * h)
    fd2 = (path.derivative(lam + h) - path.derivative(lam - h)) / (2 * h)
    np.testing.assert_allclose(path.derivative(lam), fd1, atol=1e-6 * 4**degree)
    np.testing.assert_allclose(path.second_derivative(lam), fd2, atol=1e-6 * 8**degree)
    raised = elevated(path, degree + 2)
    assert raised.degree == degree + 2
    for f, g in ((path.point, raised.point), (path.derivative, raised.derivative)):
        np.testing.assert_allclose(f(lam), g(lam), atol=1e-12 * 4**degree)
    np.testing.assert_allclose(path.start, raised.start)
    np.testing.assert_allclose(path.end, raised.end)


def test_straight_path_is_linear():
    path = straight_path(np.array([1.0, 0.0]), np.array([-1.0, 0.3]))
    lam = np.linspace(0, 1, 5)
    np.testing.assert_allclose(path.point(lam), [[1 - 2 * t, 0.3 * t] for t in lam], atol=1e-15)
    np.testing.assert_allclose(path.derivative(lam), [[-2.0, 0.3]] * 5, atol=1e-15)
    np.testing.assert_allclose(path.second_derivative(lam), 0.0, atol=1e-15)


def _problem(chart, q0, q1, limits=LIMITS, n=400):
    smp = sample_path(P, straight_path(np.array(q0), np.array(q1)), np.linspace(0, 1, n), chart)
    return path_problem(smp, limits, chart)


def test_path_checks_refuse_frontiers_wheels_range_and_pole():
    """docs/theory.md §1-2: a path across a frontier W_i = 0, one passing over (or within
    0.05 m of) a wheel, one taking a wheel out of its range, one through the
    unisphere pole are refused; the Table I paths are accepted."""
    # Point turn: leaving the strip |y| < 0.6 crosses the left wheels' frontier.
    assert "frontier" in _problem(kin.CARTESIAN, [0.3, 0.0], [0.3, 1.0])
    # Passing 2 cm below the front-left wheel, without crossing its frontier.
    assert "wheel 0" in _problem(kin.CARTESIAN, [0.0, 0.58], [1.2, 0.58])
    # Straight over the centre-left wheel.
    assert _problem(kin.CARTESIAN, [-0.5, 0.6], [0.5, 0.6]) is not None
    # A narrower steering range.
    narrow = SteeringLimits(LIMITS.max_rate, LIMITS.max_accel, -1.0, 1.0)
    assert "range" in _problem(kin.CARTESIAN, [1.0, 0.0], [-1.0, 0.0], narrow)
    # Ackermann: through the rover centre, the chart's pole.
    assert "pole" in _problem(kin.UNISPHERE, [0.6, 1.5707963], [-0.6, 1.5707963])
    for mode, icrs in TABLE_I.items():
        for a, b in zip(icrs[:-1], icrs[1:], strict=True):
            chart, q0, q1 = _chart_points(mode, a, b)
            assert _problem(chart, q0, q1) is None, (mode, a, b)


def test_an_unreachable_target_gives_an_infeasible_plan():
    """Point turn to an ICR outside the strip: no path avoids the frontier; the plan
    says so instead of pretending."""
    plan = plan_transition(
        P, LIMITS, kin.CARTESIAN, np.zeros(2), np.zeros(2), np.array([0.0, 1.0]), TOOptions()
    )
    assert not plan.feasible and plan.problem


# ---------------------------------------------------------------------------
# Plans on the real ExoMars paths
# ---------------------------------------------------------------------------

PLAN_CASES = [
    (POINT_TURN, (1.0, 0.0), (-1.0, 0.0)),
    (POINT_TURN, (1.0, 0.3), (-1.0, -0.3)),
    (ACKERMANN, (0.0, INF), (0.0, 0.7)),
    (ACKERMANN, (0.0, 0.7), (0.0, -0.7)),
    (ACKERMANN, (0.92, 1.09), (-0.92, 1.09)),
]


@pytest.fixture(scope="module")
def plans():
    out = {}
    for case in PLAN_CASES:
        chart, q0, q1 = _chart_points(*case)
        for optimise in (False, True):
            options = TOOptions(optimise=optimise)
            out[case, optimise] = plan_transition(
                P, LIMITS, chart, q0, np.zeros(2), q1, options, period=T
            )
    return out


@pytest.mark.parametrize("case", PLAN_CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}")
@pytest.mark.parametrize("optimise", [False, True], ids=["straight", "optimised"])
def test_plans_never_break_a_limit(plans, case, optimise):
    """At every grid point (both ends of each segment) the plan keeps
    |s_i' λ̇| <= Ω and |s_i'' λ̇² + s_i' λ̈| <= A with the margins of TOOptions, and
    sampled at the controller period its steps stay within Ω T and its second
    differences within A T²."""
    plan = plans[case, optimise]
    assert plan.feasible, plan.problems
    assert optimise or plan.kind == "straight"
    om, acc = _margined()
    for leg in plan.legs:
        smp = sample_path(P, leg.path, leg.profile.lam, plan.chart)
        _check_profile_limits(leg.profile, smp.s_prime, smp.s_second, om, acc)
        assert path_problem(smp, LIMITS, plan.chart) is None
    angles = sampled_angles(P, plan, T)
    assert sampled_violation(angles, LIMITS, T) <= 1.0
    # The plan ends on the target's angles.
    chart, _, q1 = _chart_points(*case)
    np.testing.assert_allclose(angles[-1], kin.steering_angles(P, q1, chart), atol=1e-9)


@pytest.mark.parametrize("case", PLAN_CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}")
def test_optimised_path_is_never_slower(plans, case):
    """The optimised plan keeps the faster of straight and Bézier, and no plan beats
    the unsynchronized lower bound of docs/theory.md §11."""
    straight, best = plans[case, False], plans[case, True]
    assert best.total_time <= straight.total_time + 1e-9
    chart, q0, q1 = _chart_points(*case)
    ds = kin.steering_angles(P, q1, chart) - kin.steering_angles(P, q0, chart)
    assert best.total_time >= rest_to_rest_time(ds, LIMITS)


@pytest.mark.parametrize("case", PLAN_CASES[:3], ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}")
def test_refinement_is_never_slower_on_its_grid_and_stays_admissible(case):
    """From rest the optimised cubic is refined to a higher degree: on the refinement's grid
    it is never slower than the cubic, and it passes the same path checks."""
    chart, q0, q1 = _chart_points(*case)
    options = TOOptions(refine_evaluations=0)
    cubic, _, _, _ = optimise_path(PathSetting(P, LIMITS, chart, options), q0, np.zeros(2), q1)
    assert cubic.degree == 3
    refined, used = refine_path(
        PathSetting(P, LIMITS, chart, TOOptions(refine_evaluations=40)), cubic
    )
    assert refined.degree == TOOptions().refine_degree and used == 40

    def timed(path):
        profile, problem, _ = evaluate_path(
            PathSetting(P, LIMITS, chart, TOOptions()), path, 0.0, 120
        )
        assert problem is None
        return profile.total_time

    assert timed(refined) <= timed(cubic) + 1e-9
    np.testing.assert_allclose(refined.start, q0)
    np.testing.assert_allclose(refined.end, q1)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("refine_degree", 2, "refine_degree must be between 3 and 9"),
        ("refine_degree", 12, "refine_degree must be between 3 and 9"),
        ("refine_grid", 1, "refine_grid must be >= 2"),
        ("refine_evaluations", -1, "refine_evaluations must be >= 0"),
    ],
)
def test_refinement_options_are_checked(field, value, match):
    with pytest.raises(ValueError, match=match):
        TOOptions(**{field: value})


# ---------------------------------------------------------------------------
# The controller on every Table I transition, from rest
# ---------------------------------------------------------------------------

MODES = {
    POINT_TURN: "transitions_point_turn.yaml",
    ACKERMANN: "transitions_ackermann.yaml",
}


@pytest.fixture(scope="module")
def transition_runs(root):
    runs = {}
    for mode, name in MODES.items():
        sequence, rover, _ = load_sequence(root / "sequences" / name)
        assert sequence.mode == mode
        controllers = {
            "sm": make_controller("sm", rover, mode),
            "to": TimeOptimalController(rover, mode),
        }
        for key, ctrl in controllers.items():
            result = simulate(rover, sequence, ctrl, np.random.default_rng(0), keep_records=True)
            runs[mode, key] = (sequence, result)
    return runs


def _moves(summary):
    """The arrivals of the events that move the wheels (lower bound above 0.5 s)."""
    return [a for a in summary["arrivals"] if a["lower_bound_s"] > 0.5]


def test_transition_files_list_table_i_in_order(root):
    """Each file is its mode's Table I targets, in order, spaced out."""
    for mode, name in MODES.items():
        sequence, _, _ = load_sequence(root / "sequences" / name)
        icrs = [tuple(e.icr) for e in sequence.events]
        assert icrs[: len(TABLE_I[mode])] == TABLE_I[mode]
        gaps = np.diff([e.t for e in sequence.events])
        assert np.all(gaps >= 45.0)


@pytest.mark.parametrize("mode", list(MODES))
def test_every_transition_completes_within_its_gap(transition_runs, mode):
    """SM and TO reach each target (0.5°, 0.005 rad/s) before the next event."""
    for key in ("sm", "to"):
        sequence, result = transition_runs[mode, key]
        times = [e.t for e in sequence.events] + [sequence.duration]
        for i, a in enumerate(result.summary["arrivals"]):
            assert a["arrival_s"] is not None, (key, a)
            assert a["t"] + a["arrival_s"] <= times[i + 1], (key, a)


@pytest.mark.parametrize("mode", list(MODES))
def test_to_is_faster_than_sm_on_every_transition(transition_runs, mode):
    """Issue 8: on every Table I transition from rest, TO arrives before SM."""
    sm = _moves(transition_runs[mode, "sm"][1].summary)
    to = _moves(transition_runs[mode, "to"][1].summary)
    assert len(sm) == len(to) == len(TABLE_I[mode]) - 1
    for a_sm, a_to in zip(sm, to, strict=True):
        assert a_to["t"] == a_sm["t"]
        assert a_to["arrival_s"] < a_sm["arrival_s"], (a_to, a_sm)


@pytest.mark.parametrize("mode", list(MODES))
def test_to_is_close_to_the_lower_bound(transition_runs, mode):
    """Mean arrival / lower bound (docs/theory.md §11) at most 1.40 in each mode."""
    to = _moves(transition_runs[mode, "to"][1].summary)
    ratios = [a["arrival_s"] / a["lower_bound_s"] for a in to]
    assert np.mean(ratios) <= 1.40, ratios
    assert min(ratios) >= 1.0


@pytest.mark.parametrize("mode", list(MODES))
def test_to_arrives_within_two_percent_of_t_star(transition_runs, mode, root):
    """Issue 17: on every transition of the suite, from rest, arrival / T* (at the
    arrival criterion, docs/optimum.md) is at most 1.02, the issue's requirement."""
    sequence, result = transition_runs[mode, "to"]
    rover = load_sequence(root / "sequences" / MODES[mode])[1]
    optimum = sequence_optimum(load_table(), rover, sequence)
    ratios = [
        a["arrival_s"] / t_star
        for a, t_star in zip(result.summary["arrivals"], optimum, strict=True)
        if t_star is not None
    ]
    assert len(ratios) == len(TABLE_I[mode]) - 1
    assert max(ratios) <= 1.02, ratios


#: On the 4- and 8-wheel rovers, the transition of each mode furthest above T* on
#: the suite (measured with ``compare``): the synchronized path bends most there.
WORST_TRANSITIONS = [
    (ACKERMANN, (-0.92, 1.09), (0.92, -1.09)),
    (POINT_TURN, (1.0, 0.3), (-1.0, -0.3)),
]


@pytest.mark.parametrize(
    "rover_name, mode, start, target",
    [(name, *case) for name in ("four_wheel", "eight_wheel") for case in WORST_TRANSITIONS],
)
def test_to_arrives_within_two_percent_of_t_star_on_other_rovers(
    rover_name, mode, start, target, root
):
    """Issue 17: the same 1.02 on rovers of 4 and 8 wheels, from rest, within the
    true limits and with no clipped command."""
    rover = load_rover(root / "configs" / f"{rover_name}.yaml")
    events = (Event(t=0.0, icr=start, speed=0.0), Event(t=1.0, icr=target, speed=0.0))
    sequence = Sequence(name="worst", mode=mode, events=events, duration=40.0)
    (t_star,) = sequence_optimum(load_table(), rover, sequence)[1:]
    assert t_star is not None, "docs/optimum.md has no T* for this rover and transition"
    ctrl = make_controller("to", rover, mode)
    summary = simulate(rover, sequence, ctrl, np.random.default_rng(0)).summary
    ratio = summary["arrivals"][1]["arrival_s"] / t_star
    assert 1.0 <= ratio <= 1.02, ratio
    assert summary["commands_saturated"] == 0
    assert summary["limits"]["max_rate_ratio"] <= 1.0 + 1e-9
    assert summary["limits"]["max_accel_ratio"] <= 1.0 + 1e-9


@pytest.mark.parametrize("mode", list(MODES))
def test_to_stays_synchronized_within_limits(transition_runs, mode):
    """As synchronized as SM: mean true steering RMSE <= 0.05°, no clipped command,
    actual rates and accelerations within Table II, no infeasible plan; the planned
    angles handed to eq. 9 step at most Ω T and bend at most A T² per period."""
    _, result = transition_runs[mode, "to"]
    s = result.summary
    assert s["steering_rmse_deg"]["mean"] <= 0.05
    assert s["commands_saturated"] == 0
    assert s["plan_infeasible"] == 0
    assert s["limits"]["max_rate_ratio"] <= 1.0 + 1e-9
    assert s["limits"]["max_accel_ratio"] <= 1.0 + 1e-9
    assert s["final_error_deg"] <= 0.5
    angles = np.array([r.command_angle for r in result.records])
    assert sampled_violation(angles, LIMITS, T) <= 1.0 + 1e-9


# ---------------------------------------------------------------------------
# Replanning
# ---------------------------------------------------------------------------


def _interrupted(mode, icrs, times, duration):
    events = tuple(Event(t=t, icr=icr, speed=0.01) for t, icr in zip(times, icrs, strict=True))
    sequence = Sequence(name="interrupted", mode=mode, events=events, duration=duration)
    ctrl = TimeOptimalController(ROVER, mode)
    return ctrl, simulate(ROVER, sequence, ctrl, np.random.default_rng(0), keep_records=True)


@pytest.mark.parametrize(
    "mode, icrs",
    [
        # A new target while turning, off to the side.
        (POINT_TURN, [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.2)]),
        # A reversal: straight ahead toward (0, 0.7), then back through infinity.
        (ACKERMANN, [(0.0, INF), (0.0, 0.7), (0.0, -0.7)]),
        # A new target at an angle to the current ICR velocity.
        (ACKERMANN, [(0.0, INF), (0.92, 1.09), (-0.92, -1.09)]),
    ],
)
def test_a_new_target_mid_transition_is_tracked(mode, icrs):
    """The event at t = 8 s arrives mid-transition; TO replans from the moving
    planned state and ends within 0.5° of the new target, synchronized and within
    the limits, with no jump in the planned angles."""
    ctrl, result = _interrupted(mode, icrs, [1.0, 2.0, 8.0], 60.0)
    s = result.summary
    moving = [p for p in ctrl.plans[1:] if p.legs and p.total_time > 0]
    assert len(moving) == 2
    assert s["final_error_deg"] <= 0.5
    assert s["arrivals"][-1]["arrival_s"] is not None
    assert s["steering_rmse_deg"]["mean"] <= 0.05
    assert s["commands_saturated"] == 0 and s["plan_infeasible"] == 0
    assert s["limits"]["max_rate_ratio"] <= 1.0 + 1e-9
    assert s["limits"]["max_accel_ratio"] <= 1.0 + 1e-9
    angles = np.array([r.command_angle for r in result.records])
    assert sampled_violation(angles, LIMITS, T) <= 1.0 + 1e-9
    # The replan really started from a moving state.
    replan = next(r for r in result.records if abs(r.t - 8.0) < 1e-9)
    assert np.max(np.abs(replan.measured_rate)) > 0.01


def _measure(ctrl, t):
    angle = ctrl.observer.angle.copy()
    return Measurement(t, angle, np.zeros_like(angle))


def test_estimate_feedback_replans_only_on_drift():
    """The ``estimate`` hook: a replan starts from a set estimate, and a drift
    beyond ``drift_angle`` from the plan triggers a replan; a small one does not."""
    mode = POINT_TURN
    # The hook itself, without the built-in EKF that sets it every period.
    ctrl = TimeOptimalController(ROVER, mode, TOOptions(max_evaluations=30, estimator=False))
    start = Target(kin.icr_to_n((0.0, 0.0)), 0.0, 0.0)
    ctrl.reset(kin.steering_angles_from_n(P, start.n), start)
    ctrl.set_target(Target(kin.icr_to_n((1.0, 0.0)), 0.01, 0.0))
    for k in range(10):
        ctrl.step(_measure(ctrl, k * T))
    n_plans = len(ctrl.plans)
    state = ctrl.state
    ctrl.estimate = ChartState(kin.CARTESIAN, state.q + [0.001, 0.0], state.qdot)
    ctrl.step(_measure(ctrl, 10 * T))
    assert len(ctrl.plans) == n_plans and ctrl.estimate is None
    drifted = ChartState(kin.CARTESIAN, ctrl.state.q + [0.0, 0.05], ctrl.state.qdot)
    ctrl.estimate = drifted
    ctrl.step(_measure(ctrl, 11 * T))
    assert len(ctrl.plans) == n_plans + 1
    np.testing.assert_allclose(ctrl.plans[-1].legs[0].path.start, drifted.q)


def test_core_module_imports_no_io_and_scipy_lazily():
    """Layering: ``to``'s modules are pure core; scipy loads only when a path is optimised."""
    code = (
        "import sys\nimport icrsync_cli.core.to_controller, icrsync_cli.core.registry\n"
        "bad = [m for m in ('click', 'yaml', 'mcap', 'matplotlib', 'scipy') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("mode", [POINT_TURN, ACKERMANN])
def test_under_noise_to_still_beats_sm_with_comparable_rmse(root, mode):
    """Issue 8 under the tracking issue's noise (0.0087 rad, 0.005 rad/s), both
    controllers closing their loop through the EKF: `to`'s mean transition time is
    below `sm`'s (a transition not reached before the next event counts as the whole
    gap), and its true-angle RMSE is within 1.5x of `sm`'s."""
    import dataclasses

    from icrsync_cli.core.model import SensorNoise

    sequence, rover, _ = load_sequence(root / "sequences" / MODES[mode])
    rover = dataclasses.replace(rover, sensors=SensorNoise(0.0087, 0.005))
    gaps = np.diff([e.t for e in sequence.events] + [sequence.duration])
    summaries = {}
    for name in ("sm", "to"):
        ctrl = make_controller(name, rover, mode)
        summaries[name] = simulate(rover, sequence, ctrl, np.random.default_rng(0)).summary

    # The transitions: every event whose target differs from the previous one.
    moves = [
        i
        for i in range(1, len(sequence.events))
        if sequence.events[i].icr != sequence.events[i - 1].icr
    ]

    def mean_time(summary):
        arrivals = summary["arrivals"]
        times = [
            arrivals[i]["arrival_s"] if arrivals[i]["arrival_s"] is not None else gaps[i]
            for i in moves
        ]
        return float(np.mean(times))

    assert mean_time(summaries["to"]) < mean_time(summaries["sm"])
    to_rmse = summaries["to"]["steering_rmse_deg"]["mean"]
    assert to_rmse <= 1.5 * summaries["sm"]["steering_rmse_deg"]["mean"]
    assert summaries["to"]["commands_saturated"] == 0
    assert all(a["arrival_s"] is not None for a in _moves(summaries["to"]))
