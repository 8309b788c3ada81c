"""Steering kinematics: eq. 1-4 and the corrections of docs/theory.md §1-3, §9 and §12.

Every analytic derivative is checked against central differences of the function it
differentiates, in both planning charts, on the ExoMars breadboard at the ICRs of the
paper's Table I and on random rovers (hypothesis).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.model import ACKERMANN, POINT_TURN, SteeringLimits

INF = math.inf

#: ExoMars breadboard (paper Table II, docs/theory.md §12): FL, FR, CL, CR, RL, RR.
EXOMARS = np.array(
    [[0.68, 0.60], [0.68, -0.60], [0.0, 0.60], [0.0, -0.60], [-0.68, 0.60], [-0.68, -0.60]]
)
#: Steering limits of paper Table II with the ±90° range of configs/exomars.yaml.
EXOMARS_LIMITS = SteeringLimits(0.16, 0.0302, -1.5707963, 1.5707963)

#: Paper Table I, point-turn sequence (docs/theory.md §12): ICR (x, y) in m.
POINT_TURN_SEQ = [
    (0.0, 0.0),
    (1.0, 0.0),
    (-1.0, 0.0),
    (1.0, 0.3),
    (-1.0, -0.3),
    (0.0, 0.0),
    (0.0, 0.0),
]
#: Paper Table I, Ackermann sequence (docs/theory.md §12): ICR (x, y) in m.
ACKERMANN_SEQ = [
    (0.0, INF),
    (0.0, 0.70),
    (0.0, -0.70),
    (0.0, 0.70),
    (0.0, -0.70),
    (0.92, 1.09),
    (-0.92, 1.09),
    (0.92, -1.09),
    (-0.92, -1.09),
    (0.0, INF),
    (0.0, INF),
]
#: Finite ICRs of Table I (both sequences), usable in the Cartesian chart.
TABLE_I_FINITE = sorted({icr for icr in POINT_TURN_SEQ + ACKERMANN_SEQ if math.isfinite(icr[1])})
#: All ICRs of Table I, usable in the unisphere chart (incl. the one at infinity).
TABLE_I_ALL = TABLE_I_FINITE + [(0.0, INF), (INF, 0.0)]

#: ICR rates used with the fixed cases (chart units per s).
FIXED_QDOTS = [np.array([0.03, -0.02]), np.array([-0.2, 0.15]), np.array([0.0, 0.1])]


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Accurate projective angle (rad) between two homogeneous points (n ~ -n)."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), abs(float(a @ b)))


def unisphere_q(icr: tuple[float, float]) -> np.ndarray:
    return kin.q_from_n(kin.icr_to_n(icr), kin.UNISPHERE)


def chart_length(positions: np.ndarray, q: np.ndarray, chart: str) -> float:
    """A lower bound on the chart distance from ``q`` to the nearest wheel."""
    n = kin.n_from_q(q, chart)
    U, W = kin.axis_terms(positions, n)
    if chart == kin.CARTESIAN:
        return float(np.min(np.hypot(U, W)))
    w_norm = np.sqrt(1.0 + np.sum(positions**2, axis=1))
    return float(np.min(np.hypot(U, W) / w_norm))


def fd_jacobian(positions, q, chart, h):
    """Central differences of the steering angles (wrapped: axes are lines)."""
    q = np.asarray(q, float)
    cols = []
    for b in range(2):
        e = np.zeros(2)
        e[b] = h
        sp = kin.steering_angles(positions, q + e, chart)
        sm = kin.steering_angles(positions, q - e, chart)
        cols.append(kin.wrap_axis(sp - sm) / (2 * h))
    return np.column_stack(cols)


def fd_second_order(positions, q, qdot, chart, h):
    """Second difference in t of s(q + t qdot) at t = 0."""
    q = np.asarray(q, float)
    s0 = kin.steering_angles(positions, q, chart)
    sp = kin.steering_angles(positions, q + h * qdot, chart)
    sm = kin.steering_angles(positions, q - h * qdot, chart)
    return (kin.wrap_axis(sp - s0) - kin.wrap_axis(s0 - sm)) / (h * h)


def fd_hessian(positions, q, chart, h):
    """Central differences of the analytic Jacobian: H[i, a, b] = dJ_ia / dq_b."""
    q = np.asarray(q, float)
    out = np.empty((positions.shape[0], 2, 2))
    for b in range(2):
        e = np.zeros(2)
        e[b] = h
        out[:, :, b] = (
            kin.jacobian(positions, q + e, chart) - kin.jacobian(positions, q - e, chart)
        ) / (2 * h)
    return out


def check_derivatives(positions, q, qdot, chart):
    """All of docs/theory.md §3 against central differences at one chart point."""
    r = chart_length(positions, q, chart)
    J = kin.jacobian(positions, q, chart)
    J_fd = fd_jacobian(positions, q, chart, 1e-4 * r)
    j_scale = float(np.max(np.abs(J)))
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-7 * j_scale)

    J2, g = kin.jacobian_and_second_order(positions, q, qdot, chart)
    np.testing.assert_allclose(J2, J, rtol=0, atol=1e-15 * j_scale)
    speed = float(np.linalg.norm(qdot))
    g_fd = fd_second_order(positions, q, qdot, chart, 1e-3 * r / speed)
    g_scale = speed**2 / r**2
    np.testing.assert_allclose(g, g_fd, rtol=1e-5, atol=1e-6 * g_scale)
    np.testing.assert_allclose(kin.second_order(positions, q, qdot, chart), g, rtol=1e-14, atol=0)

    H = kin.angle_hessian(positions, q, chart)
    H_fd = fd_hessian(positions, q, chart, 1e-4 * r)
    h_scale = 1.0 / r**2
    np.testing.assert_allclose(H, H_fd, rtol=1e-6, atol=1e-7 * h_scale)
    np.testing.assert_allclose(H, np.swapaxes(H, 1, 2), rtol=0, atol=1e-12 * h_scale)
    np.testing.assert_allclose(
        np.einsum("a,iab,b->i", qdot, H, qdot), g, rtol=1e-10, atol=1e-12 * g_scale
    )


@st.composite
def rovers(draw) -> np.ndarray:
    """Random rovers: 3-12 wheels in ±2 m, no two within 0.1 m, not collinear."""
    n = draw(st.integers(3, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    while True:
        P = rng.uniform(-2.0, 2.0, size=(n, 2))
        d = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=-1)
        d[np.diag_indices(n)] = INF
        if np.min(d) < 0.1:
            continue
        if np.linalg.svd(P - P.mean(axis=0), compute_uv=False)[-1] < 0.05:
            continue
        return P


def far_from_wheels(positions: np.ndarray, n: np.ndarray, margin: float = 0.1) -> bool:
    """A finite ICR farther than ``margin`` m from every wheel (always true at infinity)."""
    U, W = kin.axis_terms(positions, n)
    return bool(np.min(np.hypot(U, W)) > margin * abs(n[2]))


coord = st.floats(-4.0, 4.0, allow_nan=False)
rates = (
    st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 0.05)
)
phis = st.floats(0.2, math.pi - 0.2)
thetas = st.floats(-math.pi, math.pi)

PROPERTY = settings(max_examples=150, deadline=None)


# ---------------------------------------------------------------------------
# eq. 3-4: J, g and the Hessian against central differences (docs/theory.md §3)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("qdot", FIXED_QDOTS, ids=["slow", "fast", "y-only"])
@pytest.mark.parametrize("icr", TABLE_I_FINITE)
def test_cartesian_derivatives_exomars_table_i(icr, qdot):
    """eq. 3-4, docs/theory.md §3 (Cartesian): J, g, ∇²s vs central differences, Table I ICRs."""
    check_derivatives(EXOMARS, np.array(icr), qdot, kin.CARTESIAN)


@pytest.mark.parametrize("qdot", FIXED_QDOTS, ids=["slow", "fast", "theta-only"])
@pytest.mark.parametrize("icr", TABLE_I_ALL)
def test_unisphere_derivatives_exomars_table_i(icr, qdot):
    """eq. 3-4, docs/theory.md §3 (unisphere): J, g, ∇²s vs central differences, Table I ICRs.

    Both representatives ``(phi, theta)`` and ``(pi - phi, theta + pi)`` are checked.
    """
    q = unisphere_q(icr)
    check_derivatives(EXOMARS, q, qdot, kin.UNISPHERE)
    check_derivatives(EXOMARS, np.array([math.pi - q[0], q[1] + math.pi]), qdot, kin.UNISPHERE)


def test_cartesian_closed_forms_exomars():
    """docs/theory.md §3 (Cartesian): J_i = (-W, U)/r2 and g_i = 2(U vx + W vy)(W vx - U vy)/r2²."""
    q, v = np.array([1.0, 0.3]), np.array([0.04, -0.03])
    U, W = q[0] - EXOMARS[:, 0], q[1] - EXOMARS[:, 1]
    r2 = U**2 + W**2
    J, g = kin.jacobian_and_second_order(EXOMARS, q, v, kin.CARTESIAN)
    np.testing.assert_allclose(J, np.column_stack([-W, U]) / r2[:, None], rtol=1e-14)
    expected_g = 2 * (U * v[0] + W * v[1]) * (W * v[0] - U * v[1]) / r2**2
    np.testing.assert_allclose(g, expected_g, rtol=1e-12)


@PROPERTY
@given(P=rovers(), x=coord, y=coord, qdot=rates)
def test_cartesian_derivatives_random_rovers(P, x, y, qdot):
    """eq. 3-4, docs/theory.md §3 (Cartesian): derivatives vs central differences, random rovers."""
    q = np.array([x, y])
    n = kin.n_from_q(q, kin.CARTESIAN)
    if not far_from_wheels(P, n):
        return
    check_derivatives(P, q, qdot, kin.CARTESIAN)


@PROPERTY
@given(P=rovers(), phi=phis, theta=thetas, qdot=rates)
def test_unisphere_derivatives_random_rovers(P, phi, theta, qdot):
    """eq. 3-4, docs/theory.md §3 (unisphere): derivatives vs central differences, random rovers."""
    q = np.array([phi, theta])
    n = kin.n_from_q(q, kin.UNISPHERE)
    if not far_from_wheels(P, n):
        return
    check_derivatives(P, q, qdot, kin.UNISPHERE)


# ---------------------------------------------------------------------------
# eq. 1-2: every wheel axis passes through the ICR (docs/theory.md §1)
# ---------------------------------------------------------------------------


def check_axes_through_icr(positions: np.ndarray, n: np.ndarray) -> None:
    s = kin.steering_angles_from_n(positions, n)
    # The package's one fold (README, "Steering angles"): [-pi/2, pi/2).
    assert np.all(s >= -math.pi / 2) and np.all(s < math.pi / 2)
    axis = np.column_stack([-np.sin(s), np.cos(s)])
    if abs(n[2]) < 1e-15:
        d = np.broadcast_to(np.array([n[0], n[1]]), positions.shape)
    else:
        d = np.array([n[0], n[1]]) / n[2] - positions
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    cross = axis[:, 0] * d[:, 1] - axis[:, 1] * d[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-12)


@pytest.mark.parametrize("icr", TABLE_I_ALL + [(0.0, -INF), (-INF, 0.0)])
def test_axes_through_icr_exomars_table_i(icr):
    """eq. 1-2, docs/theory.md §1: every axis (-sin s, cos s) passes through the Table I ICRs."""
    n = kin.icr_to_n(icr)
    check_axes_through_icr(EXOMARS, n)
    check_axes_through_icr(EXOMARS, -n)


def test_axes_exomars_known_angles():
    """docs/theory.md §2/§12: straight ahead is all zeros, sideways all ±pi/2,
    (0, 0.7) FL 1.42 rad."""
    np.testing.assert_allclose(kin.steering_angles_from_n(EXOMARS, np.array([0.0, 1.0, 0.0])), 0.0)
    sideways = kin.steering_angles_from_n(EXOMARS, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(np.abs(sideways), math.pi / 2)
    s = kin.steering_angles_from_n(EXOMARS, kin.icr_to_n((0.0, 0.7)))
    # FL: -arctan(-0.68 / 0.1) (docs/theory.md §12 quotes 1.42 rad); RL is its mirror image.
    assert s[0] == pytest.approx(math.atan(6.8), abs=1e-12)
    assert s[0] == pytest.approx(1.42, abs=0.01)
    assert s[4] == pytest.approx(-s[0], abs=1e-12)
    np.testing.assert_allclose(s[2:4], 0.0, atol=1e-15)


@PROPERTY
@given(P=rovers(), x=coord, y=coord)
def test_axes_through_finite_icr_random(P, x, y):
    """eq. 1-2, docs/theory.md §1: axes pass through a finite ICR, random rovers."""
    n = kin.icr_to_n((x, y))
    if not far_from_wheels(P, n, 1e-3):
        return
    check_axes_through_icr(P, n)
    check_axes_through_icr(P, -3.0 * n)


@PROPERTY
@given(P=rovers(), theta=thetas)
def test_axes_parallel_at_infinity_random(P, theta):
    """eq. 1-2, docs/theory.md §1: for n_z = 0 all axes are parallel to (n_x, n_y)."""
    check_axes_through_icr(P, np.array([math.cos(theta), math.sin(theta), 0.0]))


# ---------------------------------------------------------------------------
# The best-fit ICR and the steering RMSE (docs/theory.md §9)
# ---------------------------------------------------------------------------

FIT_CASES = [kin.icr_to_n(icr) for icr in TABLE_I_ALL] + [
    np.array([0.0, 1.0, 0.0]),  # parallel, straight ahead
    np.array([1e-3, 1.0, 0.0]),  # parallel, slightly turned
    kin.icr_to_n((0.0, 1e4)),  # near-parallel
    np.array([1e-3, 1.0, 1e-4]) / np.linalg.norm([1e-3, 1.0, 1e-4]),  # near-parallel
]


@pytest.mark.parametrize("n_true", FIT_CASES, ids=lambda n: np.array2string(n, precision=3))
def test_fit_icr_recovers_exact_icr_exomars(n_true):
    """docs/theory.md §9: LM recovers the ICR from exact angles, cold and warm started."""
    s = kin.steering_angles_from_n(EXOMARS, n_true)
    cold = kin.fit_icr(EXOMARS, s)
    assert kin.sphere_distance(cold, n_true) < 1e-8
    assert angle_between(cold, n_true) < 1e-8
    assert np.linalg.norm(cold) == pytest.approx(1.0)
    for offset in ([0.05, -0.03, 0.02], [-0.02, 0.04, -0.05]):
        warm = kin.fit_icr(EXOMARS, s, n0=n_true + np.array(offset))
        assert kin.sphere_distance(warm, n_true) < 1e-8
        assert angle_between(warm, n_true) < 1e-8
    assert kin.steering_rmse(EXOMARS, s, cold) < 1e-12


@PROPERTY
@given(P=rovers(), x=coord, y=coord, data=st.data())
def test_fit_icr_recovers_exact_icr_random(P, x, y, data):
    """docs/theory.md §9: LM recovers a random ICR from exact angles, cold and warm started."""
    n_true = kin.icr_to_n((x, y))
    assume(far_from_wheels(P, n_true))
    s = kin.steering_angles_from_n(P, n_true)
    cold = kin.fit_icr(P, s)
    assert angle_between(cold, n_true) < 1e-8
    offset = np.array(data.draw(st.tuples(*[st.floats(-0.03, 0.03)] * 3)))
    n0 = n_true + offset
    # A warm start is a local start. Wheel i's angle is undefined at the wheel and
    # turns through pi around it, so its wrapped residual splits the ICR plane into
    # basins that meet at the wheels, and the cost can have a local minimum on the far
    # side of a wheel. An offset dn moves the ICR c = (n_x, n_y) / n_z by up to
    # |dn| (1 + |c|^2) to first order (0.47 m at c = (-2, -2)), which can carry it past
    # a wheel 0.18 m from the true ICR. So the claim holds for warm starts nearer the
    # ICR than half its distance to the nearest wheel (cold starts are not restricted).
    shift = np.hypot(*(n0[:2] / n0[2] - n_true[:2] / n_true[2]))
    assume(shift < 0.5 * float(np.min(np.hypot(*(P - n_true[:2] / n_true[2]).T))))
    warm = kin.fit_icr(P, s, n0=n0, iterations=50)
    assert angle_between(warm, n_true) < 1e-8


@pytest.mark.parametrize("icr", [(1.0, 0.3), (0.92, 1.09), (0.0, INF)])
@pytest.mark.parametrize("wheel", [0, 3])
@pytest.mark.parametrize("delta", [1e-3, -2e-3])
def test_steering_rmse_known_values_exomars(icr, wheel, delta):
    """docs/theory.md §9 / paper Fig. 9: RMSE 0 when exact, |δ|/sqrt(N) at the true ICR,
    refit lower."""
    n_true = kin.icr_to_n(icr)
    s = kin.steering_angles_from_n(EXOMARS, n_true)
    assert kin.steering_rmse(EXOMARS, s, n_true) == pytest.approx(0.0, abs=1e-15)
    s_pert = s.copy()
    s_pert[wheel] += delta
    N = EXOMARS.shape[0]
    bound = abs(delta) / math.sqrt(N)
    assert kin.steering_rmse(EXOMARS, s_pert, n_true) == pytest.approx(bound, rel=1e-9)
    n_fit = kin.fit_icr(EXOMARS, s_pert, n0=n_true)
    rmse = kin.steering_rmse(EXOMARS, s_pert, n_fit)
    assert 0.0 < rmse <= bound * (1 + 1e-9)
    # To first order the refit removes the part of δ e_k in the span of J (eq. 3):
    # RMSE = |δ| sqrt((1 - h_k) / N), h_k the leverage of wheel k.
    J = kin.jacobian(EXOMARS, kin.q_from_n(n_true, kin.UNISPHERE), kin.UNISPHERE)
    leverage = float(J[wheel] @ np.linalg.solve(J.T @ J, J[wheel]))
    assert rmse == pytest.approx(abs(delta) * math.sqrt((1.0 - leverage) / N), rel=1e-2)


@PROPERTY
@given(P=rovers(), x=coord, y=coord, data=st.data())
def test_steering_rmse_one_perturbed_wheel_random(P, x, y, data):
    """docs/theory.md §9: with one of N wheels off by δ, 0 < refit RMSE <= |δ|/sqrt(N)."""
    n_true = kin.icr_to_n((x, y))
    if not far_from_wheels(P, n_true, 0.3):
        return
    s = kin.steering_angles_from_n(P, n_true)
    N = P.shape[0]
    wheel = data.draw(st.integers(0, N - 1))
    delta = data.draw(st.sampled_from([1e-3, -1e-3, 5e-4]))
    s[wheel] += delta
    bound = abs(delta) / math.sqrt(N)
    assert kin.steering_rmse(P, s, n_true) == pytest.approx(bound, rel=1e-9)
    rmse = kin.steering_rmse(P, s, kin.fit_icr(P, s, n0=n_true))
    assert 0.0 < rmse <= bound * (1 + 1e-9)


unit_vectors = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array)


@PROPERTY
@given(v=unit_vectors, sign=st.sampled_from([1.0, -1.0]))
def test_tangent_basis_is_orthonormal_and_tangent(v, sign):
    """The fit's tangent plane (docs/theory.md §9): e1, e2 orthonormal and orthogonal to n,
    over the whole sphere, including the poles, the equator and ``n_z = ±0``."""
    assume(np.linalg.norm(v) > 1e-3)
    n = v / np.linalg.norm(v)
    n[2] = sign * abs(n[2]) if n[2] != 0.0 else sign * 0.0
    E = np.array(kin.tangent_basis(*n)).T  # columns e1, e2
    frame = np.column_stack([E, n])
    np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-14)
    # Elementwise: on a stack of points (a run axis) it is the same, row by row.
    stack = np.array(kin.tangent_basis(*np.stack([n, -n], axis=1)))  # (2, 3, runs)
    np.testing.assert_array_equal(stack[:, :, 0].T, E)
    np.testing.assert_allclose(stack[:, :, 1] @ n, 0.0, atol=1e-14)


@PROPERTY
@given(P=rovers(), x=coord, y=coord, data=st.data())
def test_fit_rmse_is_the_steering_rmse_at_the_fit(P, x, y, data):
    """docs/theory.md §9: fit_icr_rmse's RMSE is steering_rmse at its own ICR, fit_icr
    returns that ICR, and refitting from it does not raise the RMSE."""
    n_true = kin.icr_to_n((x, y))
    assume(far_from_wheels(P, n_true, 0.3))
    s = kin.steering_angles_from_n(P, n_true)
    noise = np.array(data.draw(st.lists(st.floats(-0.01, 0.01), min_size=len(P), max_size=len(P))))
    s = s + noise
    n, rmse = kin.fit_icr_rmse(P, s, n_true, iterations=8)
    assert rmse == pytest.approx(kin.steering_rmse(P, s, n), rel=1e-9, abs=1e-15)
    assert kin.sphere_distance(kin.fit_icr(P, s, n_true, iterations=8), n) == 0.0
    assert kin.steering_rmse(P, s, kin.fit_icr(P, s, n)) <= rmse * (1 + 1e-9) + 1e-15
    assert rmse <= kin.steering_rmse(P, s, n_true) * (1 + 1e-9) + 1e-15


@pytest.mark.parametrize("angle", [1e-9, 1e-7, 1e-5, 1e-3, 0.1, 1.0, math.pi / 2])
def test_sphere_distance_resolves_small_angles(angle):
    """docs/theory.md §1/§9: sphere_distance is the projective angle, to 1e-10 rad absolute.

    ICR fits are judged with ``sphere_distance < 1e-8`` (docs/theory.md §9 refinement), so it
    must resolve angles well below 1e-8 rad; n and -n are the same point.
    """
    a = np.array([0.3, -0.4, 0.866])
    a /= np.linalg.norm(a)
    e = np.cross(a, [1.0, 0.0, 0.0])
    e /= np.linalg.norm(e)
    b = math.cos(angle) * a + math.sin(angle) * e
    assert kin.sphere_distance(a, b) == pytest.approx(angle, abs=1e-10)
    assert kin.sphere_distance(a, -b) == pytest.approx(angle, abs=1e-10)
    assert kin.sphere_distance(a, 2.5 * a) < 1e-15


# ---------------------------------------------------------------------------
# Charts and representatives (docs/theory.md §2)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("icr", TABLE_I_FINITE + [(3.0, -2.0)])
def test_cartesian_round_trip(icr):
    """docs/theory.md §2: q_from_n(n_from_q(q)) == q in the Cartesian chart."""
    q = np.array(icr)
    np.testing.assert_allclose(
        kin.q_from_n(kin.n_from_q(q, kin.CARTESIAN), kin.CARTESIAN), q, atol=1e-14
    )


def test_cartesian_chart_rejects_infinity():
    """docs/theory.md §2: an ICR at infinity has no Cartesian chart point."""
    with pytest.raises(ValueError, match="infinity"):
        kin.q_from_n(np.array([0.0, 1.0, 0.0]), kin.CARTESIAN)


@PROPERTY
@given(P=rovers(), phi=phis, theta=st.floats(-10.0, 10.0))
def test_unisphere_round_trip_and_representatives(P, phi, theta):
    """docs/theory.md §2: (phi, theta), (pi - phi, theta + pi), (phi, theta + 2 pi) are one ICR.

    ``q_from_n(n_from_q(q))`` gives an equivalent point (same n up to sign, same
    angles), and with ``near=q`` gives ``q`` itself.
    """
    q = np.array([phi, theta])
    n = kin.n_from_q(q, kin.UNISPHERE)
    back = kin.q_from_n(n, kin.UNISPHERE)
    assert 0.0 <= back[0] <= math.pi / 2 + 1e-15
    assert angle_between(kin.n_from_q(back, kin.UNISPHERE), n) < 1e-12
    np.testing.assert_allclose(kin.q_from_n(n, kin.UNISPHERE, near=q), q, atol=1e-9)

    s = kin.steering_angles(P, q, kin.UNISPHERE)
    for rep in (
        back,
        np.array([math.pi - phi, theta + math.pi]),
        np.array([math.pi - phi, theta - math.pi]),
        np.array([phi, theta + 2 * math.pi]),
        np.array([phi, theta - 2 * math.pi]),
    ):
        np.testing.assert_allclose(
            kin.wrap_axis(kin.steering_angles(P, rep, kin.UNISPHERE) - s), 0.0, atol=1e-9
        )
        assert angle_between(kin.n_from_q(rep, kin.UNISPHERE), n) < 1e-12


@given(P=rovers(), theta=thetas)
@settings(max_examples=50, deadline=None)
def test_unisphere_equator_all_wheels_parallel(P, theta):
    """docs/theory.md §2: on the equator phi = pi/2 every wheel has s = theta - pi/2 (mod pi)."""
    s = kin.steering_angles(P, np.array([math.pi / 2, theta]), kin.UNISPHERE)
    np.testing.assert_allclose(kin.wrap_axis(s - (theta - math.pi / 2)), 0.0, atol=1e-12)


def test_nearest_representative_crosses_equator():
    """docs/theory.md §2 (paper Fig. 10): (0, +0.7) -> (0, -0.7) passes through infinity.

    The target representative nearest the current state makes the straight chart path
    cross phi = pi/2; n_z changes sign and the ICR never enters the strip |y| < 0.6.
    """
    q0 = kin.q_from_n(kin.icr_to_n((0.0, 0.7)), kin.UNISPHERE)
    q1 = kin.q_from_n(kin.icr_to_n((0.0, -0.7)), kin.UNISPHERE, near=q0)
    assert min(q0[0], q1[0]) < math.pi / 2 < max(q0[0], q1[0])
    assert angle_between(kin.n_from_q(q1, kin.UNISPHERE), kin.icr_to_n((0.0, -0.7))) < 1e-12
    lam = np.linspace(0.0, 1.0, 2001)
    nz = []
    for q in q0[None, :] + lam[:, None] * (q1 - q0)[None, :]:
        n = kin.n_from_q(q, kin.UNISPHERE)
        nz.append(n[2])
        x, y = kin.n_to_xy(n)
        if y is not None:
            assert abs(y) > 0.6
            assert abs(x) < 1e-9
    nz = np.array(nz)
    assert nz[0] > 0.0 > nz[-1]
    assert np.sum(np.diff(np.sign(nz)) != 0) == 1


def test_nearest_representative_keeps_theta_continuous():
    """docs/theory.md §2: a target near theta = ±pi is expressed near the current theta."""
    q0 = np.array([1.0, math.pi - 0.05])
    n = kin.n_from_q(np.array([1.0, -math.pi + 0.05]), kin.UNISPHERE)
    q1 = kin.q_from_n(n, kin.UNISPHERE, near=q0)
    np.testing.assert_allclose(q1, [1.0, math.pi + 0.05], atol=1e-12)


# ---------------------------------------------------------------------------
# Homogeneous ICRs (docs/theory.md §1-2)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("icr", "expected"),
    [
        ((0.0, INF), [0.0, 1.0, 0.0]),
        ((INF, 0.0), [1.0, 0.0, 0.0]),
        ((0.0, 0.0), [0.0, 0.0, 1.0]),
        ((1.0, 0.3), np.array([1.0, 0.3, 1.0]) / math.sqrt(2.09)),
        ((-0.92, -1.09), np.array([-0.92, -1.09, 1.0]) / math.sqrt(0.92**2 + 1.09**2 + 1)),
    ],
)
def test_icr_to_n_and_back(icr, expected):
    """docs/theory.md §2: [0, .inf] -> (0, 1, 0), [.inf, 0] -> (1, 0, 0), finite (x, y, 1)/norm."""
    n = kin.icr_to_n(icr)
    np.testing.assert_allclose(n, expected, atol=1e-15)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    x, y = kin.n_to_xy(n)
    if math.isinf(icr[0]) or math.isinf(icr[1]):
        assert (x, y) == (None, None)
    else:
        assert x == pytest.approx(icr[0], abs=1e-14)
        assert y == pytest.approx(icr[1], abs=1e-14)
        assert kin.n_to_xy(-4.0 * n) == pytest.approx(icr, abs=1e-14)


@pytest.mark.parametrize("icr", [(math.nan, 0.0), (0.0, math.nan), (math.nan, math.inf)])
def test_icr_to_n_rejects_nan(icr):
    """docs/theory.md §2: a NaN ICR coordinate is an error, not a silent NaN vector."""
    with pytest.raises(ValueError, match="NaN"):
        kin.icr_to_n(icr)


def test_icr_to_n_rejects_two_infinities():
    """docs/theory.md §2: only one coordinate of an ICR at infinity may be infinite."""
    with pytest.raises(ValueError, match="infinite"):
        kin.icr_to_n((INF, INF))


# ---------------------------------------------------------------------------
# Reachability (docs/theory.md §1 frontiers, §12 Table I)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("mode", "sequence"), [(POINT_TURN, POINT_TURN_SEQ), (ACKERMANN, ACKERMANN_SEQ)]
)
def test_transition_problem_none_for_table_i(mode, sequence):
    """Paper Table I / docs/theory.md §12: every consecutive pair of both sequences is reachable."""
    previous = None
    for icr in sequence:
        assert kin.transition_problem(EXOMARS, EXOMARS_LIMITS, mode, previous, icr) is None
        previous = icr


@pytest.mark.parametrize(
    ("limits", "mode", "icr_from", "icr_to"),
    [
        (EXOMARS_LIMITS, POINT_TURN, (0.0, 0.0), (0.68, 0.60)),  # on wheel FL
        (EXOMARS_LIMITS, POINT_TURN, None, (-0.68, -0.60)),  # on wheel RR
        (EXOMARS_LIMITS, ACKERMANN, (0.0, INF), (0.0, -0.60)),  # on wheel CR
        (EXOMARS_LIMITS, POINT_TURN, (0.0, 0.0), (0.0, 0.9)),  # out of the strip
        (EXOMARS_LIMITS, ACKERMANN, (0.0, INF), (0.0, 0.3)),  # into the strip
        (EXOMARS_LIMITS, POINT_TURN, (0.0, 0.0), (0.0, INF)),  # infinity in point turn
        (SteeringLimits(0.16, 0.0302, -1.0, 1.0), ACKERMANN, (0.0, INF), (0.0, 0.7)),
        (SteeringLimits(0.16, 0.0302, -1.0, 1.0), ACKERMANN, None, (0.0, 0.7)),
    ],
    ids=[
        "on-FL",
        "on-RR-first",
        "on-CR-ackermann",
        "point-turn-leaves-strip",
        "ackermann-enters-strip",
        "point-turn-infinity",
        "narrow-range",
        "narrow-range-first",
    ],
)
def test_transition_problem_reasons(limits, mode, icr_from, icr_to):
    """docs/theory.md §1: ICR on a wheel, crossing a frontier W_i = 0, or out of range is
    refused."""
    reason = kin.transition_problem(EXOMARS, limits, mode, icr_from, icr_to)
    assert isinstance(reason, str) and reason
    assert "wheel" in reason or "infinity" in reason


def test_transition_problem_range_reason_names_the_wheel():
    """docs/theory.md §12: FL needs 1.42 rad for (0, 0.7), outside a ±1 rad range."""
    limits = SteeringLimits(0.16, 0.0302, -1.0, 1.0)
    reason = kin.transition_problem(EXOMARS, limits, ACKERMANN, (0.0, INF), (0.0, 0.7))
    assert "wheel 0" in reason and "81.6" in reason


# ---------------------------------------------------------------------------
# Axis wrapping (docs/theory.md §9)
# ---------------------------------------------------------------------------


def test_wrap_axis_fixed_values():
    """docs/theory.md §9: wheel axes are lines; wrap_axis folds to [-pi/2, pi/2)."""
    values = np.array([0.0, 0.3, math.pi / 2, -math.pi / 2, math.pi, 3.0, -3.0, 2 * math.pi + 0.1])
    expected = np.array(
        [0.0, 0.3, -math.pi / 2, -math.pi / 2, 0.0, 3.0 - math.pi, math.pi - 3.0, 0.1]
    )
    np.testing.assert_allclose(kin.wrap_axis(values), expected, atol=1e-15)
    assert kin.wrap_axis(0.3).shape == ()


@settings(max_examples=200, deadline=None)
@given(a=st.floats(-50.0, 50.0), k=st.integers(-6, 6))
def test_wrap_axis_range_and_period(a, k):
    """docs/theory.md §9: wrap_axis lands in [-pi/2, pi/2), differs by a multiple of pi,
    period pi."""
    w = float(kin.wrap_axis(a))
    assert -math.pi / 2 <= w < math.pi / 2
    m = (a - w) / math.pi
    assert abs(m - round(m)) < 1e-9
    d = abs(float(kin.wrap_axis(a + k * math.pi)) - w)
    assert min(d, math.pi - d) < 1e-9
