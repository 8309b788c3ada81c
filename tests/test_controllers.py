"""The synchronized (SM) and naive (NM) controllers: eq. 5-9 and eq. 15, docs/theory.md §4-7."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from icrsync_cli.core import actuators as act
from icrsync_cli.core import controllers as ctl
from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.control_types import Measurement
from icrsync_cli.core.model import POINT_TURN, ControllerGains
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import event_target
from icrsync_cli.inputs.config import default_rover

# ---------------------------------------------------------------------------
# eq. 8: the closed loop of the nested P-controller (docs/theory.md §5)
# ---------------------------------------------------------------------------


def recursion_matrix(kv: float, ka: float, T: float) -> np.ndarray:
    """State matrix on (p, v) of the three update lines of docs/theory.md §5, with p̂ = 0.

    Built by applying the update lines to the unit states, not from eq. 8.
    """
    cols = []
    for p, v in ((1.0, 0.0), (0.0, 1.0)):
        a = ka * (kv * (0.0 - p) - v)
        v_next = v + T * a
        p_next = p + T * (v + v_next) / 2
        cols.append([p_next, v_next])
    return np.array(cols).T


def as_complex(poles) -> np.ndarray:
    z = np.array([complex(re, im) for re, im in poles])
    return z[np.lexsort((z.imag, z.real))]


def sorted_eig(M: np.ndarray) -> np.ndarray:
    z = np.linalg.eigvals(M).astype(complex)
    return z[np.lexsort((z.imag, z.real))]


@pytest.mark.parametrize(
    ("kv", "ka", "T"),
    [(1.0, 4.0, 0.2), (5.0, 4.0, 0.2), (1.0, 20.0, 0.2), (0.5, 2.0, 0.1), (2.0, 1.0, 1.0)],
)
def test_closed_loop_poles_match_recursion(kv, ka, T):
    """eq. 8 / docs/theory.md §5: the poles are the eigenvalues of the (p, v) recursion."""
    result = ctl.closed_loop_poles(kv, ka, T)
    np.testing.assert_allclose(
        as_complex(result["poles"]), sorted_eig(recursion_matrix(kv, ka, T)), atol=1e-12
    )
    assert (result["kv"], result["ka"], result["T"]) == (kv, ka, T)


@settings(max_examples=150, deadline=None)
@given(kv=st.floats(0.05, 20.0), ka=st.floats(0.05, 40.0), T=st.floats(0.01, 1.0))
def test_closed_loop_poles_property(kv, ka, T):
    """eq. 8 / docs/theory.md §5: poles, 'stable' and 'no_overshoot' agree with the recursion."""
    eig = sorted_eig(recursion_matrix(kv, ka, T))
    trace, det = (
        float(np.trace(recursion_matrix(kv, ka, T))),
        np.linalg.det(recursion_matrix(kv, ka, T)),
    )
    disc = trace * trace - 4 * det
    assume(abs(disc) > 1e-8 and abs(np.max(np.abs(eig)) - 1.0) > 1e-8)
    assume(np.min(np.abs(eig.real)) > 1e-8)
    result = ctl.closed_loop_poles(kv, ka, T)
    np.testing.assert_allclose(as_complex(result["poles"]), eig, atol=1e-9)
    assert result["stable"] == bool(np.all(np.abs(eig) < 1.0))
    assert result["no_overshoot"] == bool(disc > 0 and np.all(eig.real > 0))


def test_default_gains_real_poles_inside_unit_circle():
    """eq. 8, rover-file contract: default gains at 5 Hz give real poles in the unit circle.

    ``ControllerGains`` documents z = 0.743 and 0.377; the unsaturated recursion of
    docs/theory.md §5 then approaches the target without overshoot.
    """
    gains = ControllerGains()
    assert gains.T == pytest.approx(0.2)
    result = ctl.closed_loop_poles(gains.kv, gains.ka, gains.T)
    assert result["stable"] is True
    assert result["no_overshoot"] is True
    (re1, im1), (re2, im2) = result["poles"]
    assert im1 == 0.0 and im2 == 0.0
    assert 0.0 < re2 < re1 < 1.0
    assert re1 == pytest.approx(0.743, abs=1e-3)
    assert re2 == pytest.approx(0.377, abs=1e-3)
    # The recursion itself: from p = 1 to p̂ = 0 it converges and never crosses 0.
    M = recursion_matrix(gains.kv, gains.ka, gains.T)
    x = np.array([1.0, 0.0])
    for _ in range(200):
        x = M @ x
        assert x[0] > -1e-15
    assert abs(x[0]) < 1e-6


def test_complex_poles_report_overshoot():
    """eq. 8 / paper §II-C: complex poles overshoot (Kv 5, Ka 4, T 0.2: z² - 0.8z + 0.6)."""
    result = ctl.closed_loop_poles(5.0, 4.0, 0.2)
    assert result["no_overshoot"] is False
    assert result["stable"] is True
    (re1, im1), (re2, im2) = result["poles"]
    assert re1 == pytest.approx(0.4) and re2 == pytest.approx(0.4)
    assert abs(im1) == pytest.approx(math.sqrt(0.44), rel=1e-12)
    assert im1 == pytest.approx(-im2)


def test_unstable_poles_report_unstable():
    """eq. 8 / paper §II-C: Kv 1, Ka 20, T 0.2 gives z² + 2.4z - 2.6, a pole outside."""
    result = ctl.closed_loop_poles(1.0, 20.0, 0.2)
    assert result["stable"] is False
    assert result["no_overshoot"] is False
    reals = sorted(p[0] for p in result["poles"])
    np.testing.assert_allclose(reals, np.sort(np.roots([1.0, 2.4, -2.6]).real), rtol=1e-12)


# ---------------------------------------------------------------------------
# The corrected eq. 5-6 (docs/theory.md §4)
# ---------------------------------------------------------------------------

A_TEST = 0.03


def test_max_accel_along_hand_example():
    """Corrected eq. 5-6, docs/theory.md §4: the minimum over wheels, both signs of c_i."""
    J = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    g = np.array([0.01, -0.02, 0.0])
    # d = +x: c = (1, 0, 1); bounds 0.02 (wheel 0) and 0.03 (wheel 2); wheel 1 idle.
    assert ctl.max_accel_along(J, g, np.array([1.0, 0.0]), A_TEST) == pytest.approx(0.02)
    # d = -x: c = (-1, 0, -1); bounds (0.03 + 0.01) / 1 = 0.04 and 0.03.
    assert ctl.max_accel_along(J, g, np.array([-1.0, 0.0]), A_TEST) == pytest.approx(0.03)
    # d = +y: c = (0, 1, 1); bounds (0.03 + 0.02) = 0.05 and 0.03.
    assert ctl.max_accel_along(J, g, np.array([0.0, 1.0]), A_TEST) == pytest.approx(0.03)
    # d = -y: c = (0, -1, -1); bounds (0.03 - 0.02) = 0.01 and 0.03.
    assert ctl.max_accel_along(J, g, np.array([0.0, -1.0]), A_TEST) == pytest.approx(0.01)


def check_alpha(J, g, d, alpha):
    c = J @ d
    total = np.abs(g + alpha * c)
    assert np.all(total <= A_TEST * (1 + 1e-12) + 1e-15)
    if np.any(np.abs(c) > 1e-12):
        assert np.max(total) == pytest.approx(A_TEST, rel=1e-9)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12), beta=st.floats(-math.pi, math.pi))
def test_max_accel_along_property(seed, n, beta):
    """Corrected eq. 5-6, docs/theory.md §4: every |g_i + α c_i| <= A_max, the binding one equal."""
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(n, 2))
    g = rng.uniform(-A_TEST, A_TEST, size=n)
    d = np.array([math.cos(beta), math.sin(beta)])
    alpha = ctl.max_accel_along(J, g, d, A_TEST)
    assert alpha >= 0.0
    check_alpha(J, g, d, alpha)
    # It is the largest: a little more breaks the binding wheel.
    assert np.max(np.abs(g + alpha * (1 + 1e-6) * (J @ d))) > A_TEST


def test_max_accel_along_binding_wheel_equality():
    """Corrected eq. 5-6, docs/theory.md §4 (eq. 6 as printed uses a_max,2 on both sides)."""
    J = np.array([[0.5, -0.2], [-1.5, 0.4], [0.1, 0.9]])
    g = np.array([0.005, -0.01, 0.02])
    d = np.array([0.6, 0.8])
    alpha = ctl.max_accel_along(J, g, d, A_TEST)
    c = J @ d
    per_wheel = np.where(c > 0, (A_TEST - g) / c, (A_TEST + g) / -c)
    assert alpha == pytest.approx(float(np.min(per_wheel)), rel=1e-14)
    check_alpha(J, g, d, alpha)


def test_max_accel_along_negative_when_idle_wheel_violates():
    """docs/theory.md §4: a wheel with c_i = 0 and |g_i| > A_max makes every α infeasible."""
    J = np.array([[1.0, 0.0], [0.0, 1.0]])
    g = np.array([0.0, 0.05])
    assert ctl.max_accel_along(J, g, np.array([1.0, 0.0]), A_TEST) < 0.0
    g = np.array([0.0, -0.05])
    assert ctl.max_accel_along(J, g, np.array([1.0, 0.0]), A_TEST) < 0.0


def test_max_accel_along_negative_when_wheel_intervals_disjoint():
    """docs/theory.md §4 / docstring: "negative when no acceleration along d is feasible".

    Wheel 0 (c = 1, g = -0.07) needs α in [0.04, 0.10]; wheel 1 (c = 1, g = 0) needs
    α in [-0.03, 0.03]. No α works, so the result must be negative, or else satisfy
    every |g_i + α c_i| <= A_max.
    """
    J = np.array([[1.0, 0.0], [1.0, 0.0]])
    g = np.array([-0.07, 0.0])
    d = np.array([1.0, 0.0])
    # A single violating wheel whose interval lies at α > 0 is fine: largest is 0.10.
    assert ctl.max_accel_along(J[:1], g[:1], d, A_TEST) == pytest.approx(0.10)
    alpha = ctl.max_accel_along(J, g, d, A_TEST)
    if alpha >= 0.0:
        assert np.all(np.abs(g + alpha * (J @ d)) <= A_TEST * (1 + 1e-12))


# ---------------------------------------------------------------------------
# Projection onto the feasible polygon (docs/theory.md §4)
# ---------------------------------------------------------------------------


def feasible_samples(G, h, rng, count=2000, radius=6.0):
    """Random feasible points of a polygon containing the origin, half on its boundary."""
    beta = rng.uniform(-math.pi, math.pi, size=count)
    u = np.column_stack([np.cos(beta), np.sin(beta)])
    Gu = u @ G.T  # (count, M)
    with np.errstate(divide="ignore"):
        t = np.where(Gu > 1e-15, h[None, :] / Gu, np.inf)
    t_max = np.minimum(np.min(t, axis=1), radius)
    frac = np.where(np.arange(count) % 2 == 0, 1.0 - 1e-12, rng.uniform(0, 1, size=count))
    pts = u * (t_max * frac)[:, None]
    assert np.all(pts @ G.T <= h[None, :] + 1e-12)
    return pts


def check_projection(a_des, G, h, rng):
    a, ok = ctl.project_to_polygon(a_des, G, h)
    assert ok is True
    scale = np.linalg.norm(G, axis=1)
    assert np.all(G @ a <= h + 1e-9 * scale)
    pts = feasible_samples(G, h, rng)
    best = float(np.min(np.linalg.norm(pts - a_des, axis=1)))
    assert np.linalg.norm(a - a_des) <= best + 1e-9
    return a


def test_project_to_polygon_feasible_returns_a_des():
    """docs/theory.md §4: a desired acceleration that meets every limit is kept as it is."""
    G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    h = np.ones(4)
    a_des = np.array([0.3, -0.9])
    a, ok = ctl.project_to_polygon(a_des, G, h)
    assert ok is True
    np.testing.assert_array_equal(a, a_des)


def test_project_to_polygon_hand_cases():
    """docs/theory.md §4: nearest point of the square |x|, |y| <= 1 (edge and vertex cases)."""
    G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 2.0], [0.0, -1.0]])
    h = np.array([1.0, 1.0, 2.0, 1.0])
    rng = np.random.default_rng(1)
    a = check_projection(np.array([2.0, 0.5]), G, h, rng)
    np.testing.assert_allclose(a, [1.0, 0.5], atol=1e-12)
    a = check_projection(np.array([2.0, 3.0]), G, h, rng)
    np.testing.assert_allclose(a, [1.0, 1.0], atol=1e-12)
    a = check_projection(np.array([-0.2, -4.0]), G, h, rng)
    np.testing.assert_allclose(a, [-0.2, -1.0], atol=1e-12)


def test_project_to_polygon_empty():
    """docs/theory.md §4: with no feasible acceleration the least-violating one is flagged."""
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    h = np.array([-1.0, -1.0])  # x <= -1 and x >= 1
    a, ok = ctl.project_to_polygon(np.array([0.5, 0.5]), G, h)
    assert ok is False
    assert abs(a[0]) < 1e-9  # both violations equal (1) at x = 0
    # A zero row with a negative bound (0 <= -1) can never be met.
    G = np.array([[0.0, 0.0], [1.0, 0.0]])
    h = np.array([-1.0, 1.0])
    assert ctl.project_to_polygon(np.array([3.0, 0.0]), G, h)[1] is False


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(3, 12))
def test_project_to_polygon_property(seed, m):
    """docs/theory.md §4: on random polygons containing the origin, the result is feasible and
    at least as close to a_des as any of 2000 random feasible points."""
    rng = np.random.default_rng(seed)
    beta = rng.uniform(-math.pi, math.pi, size=m)
    G = np.column_stack([np.cos(beta), np.sin(beta)]) * rng.uniform(0.1, 3.0, size=(m, 1))
    h = rng.uniform(0.05, 2.0, size=m) * np.linalg.norm(G, axis=1)
    a_des = rng.uniform(-4.0, 4.0, size=2)
    check_projection(a_des, G, h, rng)


# ---------------------------------------------------------------------------
# eq. 7: the potential field (paper §II-B)
# ---------------------------------------------------------------------------


def test_potential_field_zero_at_target():
    """eq. 7: f_p vanishes at the target, also off the lateral centre (repulsion scaled)."""
    for target in ([1.0, 0.0], [1.0, 0.3], [-1.0, -0.3]):
        np.testing.assert_allclose(
            ctl.potential_field(np.array(target), np.array(target), 0.5, 1.0), 0.0, atol=0
        )


def test_potential_field_lateral_repulsion_sign():
    """eq. 7: f_r = (0, -eps y) pushes the ICR toward y = 0; f_a = p̂ - p."""
    target = np.array([1.0, 0.0])
    q = np.array([[-1.0, 0.4], [-1.0, -0.4], [-1.0, 0.0]])
    f = ctl.potential_field(q, target, 0.5, 2.0)
    attraction = target - q
    np.testing.assert_allclose(f[:, 0], attraction[:, 0], atol=0)
    repulsion = f[:, 1] - attraction[:, 1]
    assert repulsion[0] < 0.0 < repulsion[1]
    assert repulsion[2] == 0.0
    # Beyond the reference distance the repulsion has its full strength -eps y.
    np.testing.assert_allclose(repulsion[:2], [-0.5 * 0.4, 0.5 * 0.4], rtol=1e-14)


def test_potential_field_reduced_linearly_with_distance():
    """Paper §II-B: the repulsion falls linearly as the ICR nears the target."""
    target = np.array([1.0, 0.0])
    eps, ref = 0.5, 2.0
    y = 0.3
    for dist, strength in ((2.0, 1.0), (3.0, 1.0), (1.0, 0.5), (0.5, 0.25)):
        x = 1.0 - math.sqrt(dist**2 - y**2)
        q = np.array([x, y])
        repulsion = ctl.potential_field(q, target, eps, ref)[1] - (target - q)[1]
        assert repulsion == pytest.approx(-eps * y * strength, rel=1e-12)


# ---------------------------------------------------------------------------
# SM and NM on the ExoMars breadboard (paper §II, eq. 15, docs/theory.md §7, §12)
# ---------------------------------------------------------------------------

ROVER = default_rover()
LIMITS = ROVER.steering
T_CTRL = ROVER.controller.T


def start_aligned(name: str):
    """Controller reset at rest aligned to the point-turn target (0, 0) (Table I, t = 1 s)."""
    controller = make_controller(name, ROVER, POINT_TURN)
    target = event_target((0.0, 0.0), 0.0, 1.0)
    angles = kin.steering_angles_from_n(ROVER.positions, target.n)
    controller.reset(angles, target)
    return controller, act.ActuatorState(angles.copy(), np.zeros(6), np.zeros(6))


@pytest.mark.parametrize("name", ["sm", "nm"])
def test_controller_at_rest_on_target_commands_zero(name):
    """eq. 9 / eq. 15: at rest, aligned and on target, both methods command zero rates."""
    controller, s = start_aligned(name)
    cmd = controller.step(Measurement(1.0, s.angle.copy(), s.rate.copy()))
    np.testing.assert_allclose(cmd.rate, 0.0, atol=1e-15)
    np.testing.assert_allclose(cmd.angle, s.angle, atol=1e-12)
    assert cmd.infeasible is False
    assert kin.sphere_distance(cmd.icr, kin.icr_to_n((0.0, 0.0))) < 1e-6


def test_sm_commands_respect_limits_over_transition():
    """eq. 4-9, docs/theory.md §4: SM to (1, 0) keeps |ω_c| <= Ω_max, |Δω_c| <= A_max T.

    The actuator is fed back through ``step_actuators`` for 100 periods (20 s). The
    plan never exceeds A_max (eq. 4) or Ω_max (eq. 3) at any wheel unless the step is
    flagged infeasible (docs/theory.md §4: "never silently exceed the limit"), the wheels stay
    synchronized (docs/theory.md §4: max steering RMSE under 0.05°) and the plan approaches
    the target without significant overshoot (eq. 8, real positive poles; saturation
    and the ICR estimate in the loop allow a sub-millimetre excess).
    """
    controller, s = start_aligned("sm")
    cmd = controller.step(Measurement(1.0, s.angle.copy(), s.rate.copy()))
    s = act.step_actuators(s, cmd.rate, LIMITS, T_CTRL)
    controller.set_target(event_target((1.0, 0.0), 0.01, 1.2))
    previous = cmd.rate
    positions = ROVER.positions
    for k in range(100):
        before = controller.state
        cmd = controller.step(Measurement(1.2 + k * T_CTRL, s.angle.copy(), s.rate.copy()))
        assert np.all(np.abs(cmd.rate) <= LIMITS.max_rate * (1 + 1e-12))
        assert np.all(np.abs(cmd.rate - previous) <= LIMITS.max_accel * T_CTRL * (1 + 1e-9))
        assert not np.any(act.command_infeasible(cmd.rate, s.profile_rate, LIMITS, T_CTRL))
        plan = cmd.plan
        assert plan is not None and plan.chart == kin.CARTESIAN
        # The state the plan starts from: the ICR estimate if the controller has one
        # (paper §III), else its previous plan.
        if getattr(cmd, "estimate", None) is not None:
            before = cmd.estimate
        if not cmd.infeasible:
            a = (plan.qdot - before.qdot) / T_CTRL
            J, g = kin.jacobian_and_second_order(positions, before.q, before.qdot, kin.CARTESIAN)
            assert np.max(np.abs(g + J @ a)) <= LIMITS.max_accel * (1 + 1e-9)
            J_next = kin.jacobian(positions, plan.q, kin.CARTESIAN)
            assert np.max(np.abs(J_next @ plan.qdot)) <= LIMITS.max_rate * (1 + 1e-9)
        assert -1e-12 <= plan.q[0] <= 1.0 + 1e-3  # no more than 1 mm past the target
        assert abs(plan.q[1]) < 1e-6  # symmetric start and target: no lateral drift
        previous = cmd.rate
        s = act.step_actuators(s, cmd.rate, LIMITS, T_CTRL)
        n_fit = kin.fit_icr(positions, s.angle)
        assert kin.steering_rmse(positions, s.angle, n_fit) < math.radians(0.05)
    assert cmd.plan.q[0] == pytest.approx(1.0, abs=1e-3)


def test_nm_commands_follow_eq15_over_transition():
    """eq. 15 with the braking cap of docs/theory.md §7: NM to (1, 0) keeps |ω_c| <= Ω_max.

    NM commands Ω_max at once and leaves the ramp to the motor (paper §IV), so the
    rate step bound |Δω_c| <= A_max T does not apply to it; the command is checked
    against eq. 15 instead: ω_c,i = Ω_max Δs_i / max|Δs_j|, capped at sqrt(2 A |Δs_i|).
    """
    controller, s = start_aligned("nm")
    cmd = controller.step(Measurement(1.0, s.angle.copy(), s.rate.copy()))
    s = act.step_actuators(s, cmd.rate, LIMITS, T_CTRL)
    target = event_target((1.0, 0.0), 0.01, 1.2)
    controller.set_target(target)
    goal = kin.steering_angles_from_n(ROVER.positions, target.n)
    for k in range(100):
        cmd = controller.step(Measurement(1.2 + k * T_CTRL, s.angle.copy(), s.rate.copy()))
        assert np.all(np.abs(cmd.rate) <= LIMITS.max_rate * (1 + 1e-12))
        delta = goal - s.angle
        peak = np.max(np.abs(delta))
        expected = LIMITS.max_rate * delta / peak
        cap = np.sqrt(2 * LIMITS.max_accel * np.abs(delta))
        expected = np.sign(expected) * np.minimum(np.abs(expected), cap)
        np.testing.assert_allclose(cmd.rate, expected, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(cmd.angle, goal, atol=0)
        s = act.step_actuators(s, cmd.rate, LIMITS, T_CTRL)
    np.testing.assert_allclose(s.angle, goal, atol=1e-2)


def test_make_controller_unknown_name():
    """Paper §IV (SM vs NM): an unknown controller name is refused, naming sm and nm."""
    with pytest.raises(ValueError, match=r"'xx'.*sm.*nm"):
        make_controller("xx", ROVER, POINT_TURN)
    with pytest.raises(ValueError, match="nm"):
        make_controller("nm", ROVER, POINT_TURN, margin=0.2)
