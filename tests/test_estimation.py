"""Tests of the ICR extended Kalman filter ``IcrEKF`` (paper §III, docs/theory.md §1-3 and §9).

Expected values come from ``icrsync_cli.core.kinematics`` (eq. 1-3, independent of the
filter's own complex-number measurement model), from central differences, and from a
textbook EKF written out below (explicit row removal, ``K = P Hᵀ S⁻¹``, Joseph form).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.estimation import (
    DEFAULT_ACCEL_STD,
    VARIANCE_FLOOR,
    IcrEKF,
    chi2_quantile,
    default_process_noise,
    nees,
    state_transition,
)

# ExoMars breadboard, docs/theory.md §12: FL, FR, CL, CR, RL, RR.
EXOMARS = np.array(
    [[0.68, 0.60], [0.68, -0.60], [0.0, 0.60], [0.0, -0.60], [-0.68, 0.60], [-0.68, -0.60]]
)
T = 0.2
ANGLE_STD = 0.0087  # rad
RATE_STD = 0.005  # rad/s


def random_rover(rng: np.random.Generator, n_wheels: int = 4) -> np.ndarray:
    """Wheels scattered around the body origin, at least 0.3 m apart."""
    while True:
        pos = rng.uniform([-0.9, -0.8], [0.9, 0.8], size=(n_wheels, 2))
        d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        if np.min(d + 10.0 * np.eye(n_wheels)) > 0.3:
            return pos


def reference_h(positions: np.ndarray, x: np.ndarray, chart: str) -> np.ndarray:
    """``h(x) = [s(q), J(q) q̇]`` from the kinematics module (eq. 1-3)."""
    q, qdot = x[:2], x[2:]
    return np.concatenate(
        [kin.steering_angles(positions, q, chart), kin.jacobian(positions, q, chart) @ qdot]
    )


def numerical_H(positions: np.ndarray, x: np.ndarray, chart: str, eps: float = 1e-6):
    """Central differences of ``reference_h``; angle rows differenced with ``wrap_axis``."""
    N = positions.shape[0]
    H = np.empty((2 * N, 4))
    for j in range(4):
        e = np.zeros(4)
        e[j] = eps
        hp, hm = reference_h(positions, x + e, chart), reference_h(positions, x - e, chart)
        d = hp - hm
        d[:N] = kin.wrap_axis(d[:N])
        H[:, j] = d / (2.0 * eps)
    return H


def random_state(rng: np.random.Generator, positions: np.ndarray, chart: str) -> np.ndarray:
    """A chart state whose ICR keeps clear of every wheel."""
    wheels = [kin.icr_to_n(w) for w in positions]
    while True:
        if chart == kin.CARTESIAN:
            q = rng.uniform(-2.0, 2.0, size=2)
        else:
            q = np.array([rng.uniform(0.25, math.pi - 0.25), rng.uniform(-math.pi, math.pi)])
        n = kin.n_from_q(q, chart)
        if min(kin.sphere_distance(n, w) for w in wheels) > 0.15:
            return np.concatenate([q, rng.normal(0.0, 0.05, size=2)])


def make_filter(positions=EXOMARS, chart=kin.CARTESIAN, r_angle=ANGLE_STD**2, **kw):
    Q = kw.pop("Q", None)
    if Q is None:
        Q = default_process_noise(chart, T, kw.pop("accel_std", None))
    return IcrEKF(positions, chart, T, r_angle, kw.pop("r_rate", RATE_STD**2), Q, **kw)


def textbook_update(ekf: IcrEKF, x, P, z, active=None):
    """Reference EKF update: drop unusable rows, ``K = P Hᵀ S⁻¹``, Joseph form."""
    N = ekf.N
    h = reference_h(ekf.positions, x, ekf.chart)
    H = numerical_H(ekf.positions, x, ekf.chart)
    y = z - h
    y[:N] = kin.wrap_axis(y[:N])
    use = np.isfinite(z)
    if active is not None:
        use &= np.concatenate([active, active])
    Hu, yu, r = H[use], y[use], ekf.r[use]
    S = Hu @ P @ Hu.T + np.diag(r)
    K = np.linalg.solve(S, Hu @ P).T
    IKH = np.eye(4) - K @ Hu
    P_new = IKH @ P @ IKH.T + K @ np.diag(r) @ K.T
    return x + K @ yu, P_new, yu, S, float(yu @ np.linalg.solve(S, yu))


# ---------------------------------------------------------------------------
# Measurement model and its Jacobian
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("chart", kin.CHARTS)
@pytest.mark.parametrize("rover", ["exomars", "random4"])
def test_measurement_model_and_H_match_central_differences(chart, rover):
    """eq. 12 / docs/theory.md §3: H = [[J, 0], [M, J]] equals central differences of h(x).

    h(x) = [s(q), J(q) q̇] (eq. 1-3) is taken from ``kinematics``; the filter's own
    h must agree with it, and row i of M must equal ``angle_hessian(q)[i] @ q̇``.
    """
    rng = np.random.default_rng(12 if rover == "exomars" else 34)
    positions = EXOMARS if rover == "exomars" else random_rover(rng)
    ekf = make_filter(positions, chart)
    N = positions.shape[0]
    for _ in range(40):
        x = random_state(rng, positions, chart)
        h = ekf.measurement(x)
        h_ref = reference_h(positions, x, chart)
        np.testing.assert_allclose(kin.wrap_axis(h[:N] - h_ref[:N]), 0.0, atol=1e-12)
        np.testing.assert_allclose(h[N:], h_ref[N:], rtol=1e-10, atol=1e-13)
        H = ekf.measurement_jacobian(x)
        H_num = numerical_H(positions, x, chart)
        np.testing.assert_allclose(H, H_num, rtol=1e-6, atol=1e-7)
        J = kin.jacobian(positions, x[:2], chart)
        M = kin.angle_hessian(positions, x[:2], chart) @ x[2:]
        np.testing.assert_allclose(H[:N, :2], J, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(H[N:, 2:], J, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(H[N:, :2], M, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(H[:N, 2:], 0.0)


def test_process_model_is_eq13_with_white_acceleration_noise():
    """eq. 13: F = [[I, T I], [0, I]]; Q = σ² G Gᵀ with G = [T²/2 I; T I] per axis."""
    F = state_transition(T)
    np.testing.assert_array_equal(F, [[1, 0, T, 0], [0, 1, 0, T], [0, 0, 1, 0], [0, 0, 0, 1]])
    for chart in kin.CHARTS:
        sigma = DEFAULT_ACCEL_STD[chart]
        G = np.vstack([0.5 * T**2 * np.eye(2), T * np.eye(2)])
        np.testing.assert_allclose(default_process_noise(chart, T), sigma**2 * G @ G.T)
    np.testing.assert_allclose(
        default_process_noise(kin.UNISPHERE, T, 0.3), 0.09 * G @ G.T, rtol=1e-14
    )


def test_predict_without_plan_is_F_x_and_with_plan_takes_the_plan():
    """§III-A / eq. 13: x = F x without a plan, x = x_pred with one; P = F P Fᵀ + Q always."""
    ekf = make_filter()
    x0 = np.array([0.2, -0.1, 0.03, 0.01])
    P0 = np.diag([1e-4, 2e-4, 3e-5, 4e-5])
    ekf.set_state(x0, P0)
    F, Q = state_transition(T), ekf.Q
    np.testing.assert_allclose(ekf.predict(), F @ x0, rtol=1e-15)
    np.testing.assert_allclose(ekf.P, F @ P0 @ F.T + Q, rtol=1e-14)
    plan = np.array([0.21, -0.09, 0.02, 0.0])
    P1 = ekf.P
    ekf.predict(plan)
    np.testing.assert_array_equal(ekf.x, plan)
    np.testing.assert_allclose(ekf.P, F @ P1 @ F.T + Q, rtol=1e-14)


# ---------------------------------------------------------------------------
# Initialization (§III-B)
# ---------------------------------------------------------------------------

ACKERMANN_Q = kin.q_from_n(kin.icr_to_n((0.92, 1.09)), kin.UNISPHERE)

INIT_CASES = [
    # (chart, q, qdot, near)
    (kin.CARTESIAN, (0.3, -0.2), (0.01, 0.02), None),
    (kin.CARTESIAN, (1.0, 0.3), (-0.02, 0.01), None),
    (kin.UNISPHERE, tuple(ACKERMANN_Q), (0.01, -0.02), None),
    (
        kin.UNISPHERE,
        tuple(kin.q_from_n(kin.icr_to_n((0.0, 0.7)), kin.UNISPHERE)),
        (0.0, 0.05),
        None,
    ),
    # Parallel wheels: the ICR at infinity n = (0, 1, 0), i.e. phi = theta = pi/2.
    (kin.UNISPHERE, (math.pi / 2, math.pi / 2), (0.02, 0.01), (1.4, 1.4)),
    (kin.UNISPHERE, (math.pi / 2, math.pi / 2), (-0.03, 0.0), None),
    # A hint one turn away selects the representative theta + 2 pi (docs/theory.md §2).
    (
        kin.UNISPHERE,
        (ACKERMANN_Q[0], ACKERMANN_Q[1] + 2 * math.pi),
        (0.01, 0.01),
        (ACKERMANN_Q[0] + 0.05, ACKERMANN_Q[1] + 2 * math.pi - 0.05),
    ),
]


@pytest.mark.parametrize(("chart", "q", "qdot", "near"), INIT_CASES)
def test_initialization_recovers_state_from_noiseless_measurements(chart, q, qdot, near):
    """§III-B / docs/theory.md §9: axis intersections → LM → chart point, then eq. 14 for q̇.

    With noiseless angles and rates (zero variances, floored) the state comes back
    exactly, including the parallel-wheel ICR at infinity.
    """
    x_true = np.concatenate([q, qdot])
    ekf = make_filter(EXOMARS, chart, r_angle=0.0, r_rate=0.0)
    z = reference_h(EXOMARS, x_true, chart)
    x0 = ekf.initialize(z[:6], z[6:], near=near)
    assert kin.sphere_distance(ekf.n, kin.n_from_q(x_true[:2], chart)) < 1e-10
    if chart == kin.UNISPHERE and near is None:
        # (phi, theta) and (pi - phi, theta + pi) are the same ICR; the velocity of the
        # second representative is (-phidot, thetadot).
        other = np.array([math.pi - q[0], q[1] + math.pi, -qdot[0], qdot[1]])
        other[1] = math.atan2(math.sin(other[1]), math.cos(other[1]))
        if np.linalg.norm(x0[:2] - other[:2]) < np.linalg.norm(x0[:2] - x_true[:2]):
            x_true = other
    np.testing.assert_allclose(x0, x_true, atol=1e-9)
    np.testing.assert_allclose(ekf.x, x0)
    P = ekf.P
    assert np.all(np.linalg.eigvalsh(P) > 0.0)
    # P is the inverse measurement information (the weak prior does not show).
    H = numerical_H(EXOMARS, x0, chart)
    P_info = np.linalg.inv(H.T @ H / VARIANCE_FLOOR)
    np.testing.assert_allclose(P, P_info, rtol=1e-3, atol=1e-18)


def test_initialization_skips_inactive_wheels_and_missing_entries():
    """§III-B: only usable wheels enter the intersections, LM and eq. 14."""
    x_true = np.array([0.25, 0.1, -0.02, 0.015])
    ekf = make_filter(EXOMARS, kin.CARTESIAN)
    z = reference_h(EXOMARS, x_true, kin.CARTESIAN)
    angles, rates = z[:6].copy(), z[6:].copy()
    angles[0] = 1.2  # a blocked wheel, marked inactive
    rates[0] = -0.5
    angles[3] = np.nan
    rates[5] = np.nan
    active = np.array([False, True, True, True, True, True])
    x0 = ekf.initialize(angles, rates, active=active)
    np.testing.assert_allclose(x0, x_true, atol=1e-9)
    with pytest.raises(ValueError):
        ekf.initialize(np.full(6, np.nan), rates)


def test_initialization_in_cartesian_chart_rejects_icr_at_infinity():
    """docs/theory.md §2: point-turn (cartesian) mode cannot represent parallel wheels."""
    ekf = make_filter(EXOMARS, kin.CARTESIAN)
    with pytest.raises(ValueError):
        ekf.initialize(np.zeros(6), np.zeros(6))


# ---------------------------------------------------------------------------
# Update: wrap, dropout, textbook equivalence, Joseph form
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("chart", kin.CHARTS)
def test_angle_innovation_wraps_by_pi(chart):
    """docs/theory.md §9: wheel axes are lines, so s and s ± pi are the same measurement."""
    ekf = make_filter(EXOMARS, chart)
    x = np.array([0.3, -0.2, 0.01, 0.02]) if chart == kin.CARTESIAN else np.r_[ACKERMANN_Q, 0, 0]
    ekf.set_state(x, np.diag([1e-3, 1e-3, 1e-4, 1e-4]))
    z = ekf.measurement(x)
    z[:6] += np.array([math.pi, -math.pi, 0.0, math.pi, 2 * math.pi, -math.pi])
    ekf.update(z)
    np.testing.assert_allclose(ekf.y, 0.0, atol=1e-12)
    np.testing.assert_allclose(ekf.x, x, atol=1e-12)
    assert ekf.nis < 1e-12
    # Control: a quarter turn is a real disagreement.
    ekf.set_state(x, np.diag([1e-3, 1e-3, 1e-4, 1e-4]))
    z = ekf.measurement(x)
    z[0] += 0.5
    ekf.update(z)
    assert abs(ekf.y[0] - 0.5) < 1e-12


def test_all_nan_update_leaves_state_and_P_grows_by_Q_only():
    """§III-A dropout: non-finite entries are skipped; an empty update changes nothing."""
    ekf = make_filter()
    x0 = np.array([0.2, 0.1, 0.01, -0.01])
    P0 = np.diag([1e-4, 1e-4, 1e-5, 1e-5])
    ekf.set_state(x0, P0)
    F = state_transition(T)
    x_pred = ekf.predict()
    ekf.update(np.full(12, np.nan))
    np.testing.assert_array_equal(ekf.x, x_pred)
    np.testing.assert_allclose(ekf.P, F @ P0 @ F.T + ekf.Q, rtol=1e-15)
    assert ekf.dof == 0 and math.isnan(ekf.nis) and ekf.y.size == 0
    # All wheels inactive is the same.
    P1 = ekf.P
    ekf.update(ekf.measurement() + 0.1, active=np.zeros(6, dtype=bool))
    np.testing.assert_array_equal(ekf.x, x_pred)
    np.testing.assert_array_equal(ekf.P, P1)


@pytest.mark.parametrize("chart", kin.CHARTS)
def test_update_equals_textbook_ekf_with_rows_removed(chart):
    """§III-A: the information-form update equals K = P Hᵀ S⁻¹ on the used rows only.

    NaN entries and inactive wheels are removed; y, S, NIS = yᵀS⁻¹y and dof match.
    """
    rng = np.random.default_rng(5)
    ekf = make_filter(EXOMARS, chart)
    for trial in range(30):
        x = random_state(rng, EXOMARS, chart)
        A = rng.normal(size=(4, 4))
        P = A @ A.T * 1e-3 + 1e-6 * np.eye(4)
        z = reference_h(EXOMARS, x + rng.normal(0.0, 0.01, 4), chart)
        z += rng.normal(0.0, 1.0, 12) * np.r_[np.full(6, ANGLE_STD), np.full(6, RATE_STD)]
        z[rng.random(12) < 0.2] = np.nan
        active = rng.random(6) > 0.2 if trial % 2 else None
        ekf.set_state(x, P)
        ekf.update(z, active=active)
        x_ref, P_ref, y_ref, S_ref, nis_ref = textbook_update(ekf, x, P, z, active)
        if y_ref.size == 0:
            continue
        np.testing.assert_allclose(ekf.x, x_ref, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(ekf.P, P_ref, rtol=1e-5, atol=1e-12)
        np.testing.assert_allclose(ekf.y, y_ref, atol=1e-12)
        np.testing.assert_allclose(ekf.S, S_ref, rtol=1e-6, atol=1e-12)
        assert ekf.dof == y_ref.size
        assert ekf.nis == pytest.approx(nis_ref, rel=1e-6)


def test_inactive_wheel_is_the_same_as_its_entries_missing():
    """§III-A: an inactive wheel's angle and rate rows are removed from the update."""
    x = np.array([0.3, 0.05, 0.01, -0.02])
    P = np.diag([1e-3, 1e-3, 1e-4, 1e-4])
    a, b = make_filter(), make_filter()
    a.set_state(x, P)
    b.set_state(x, P)
    z = a.measurement(x + np.array([0.01, -0.01, 0.0, 0.002]))
    z[2] += 0.7  # a blocked wheel
    active = np.ones(6, dtype=bool)
    active[2] = False
    a.update(z, active=active)
    z_nan = z.copy()
    z_nan[[2, 8]] = np.nan
    b.update(z_nan)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    assert a.dof == 10 and not a.used_rows[2] and not a.used_rows[8]


def test_wheel_under_the_icr_is_left_out():
    """docs/theory.md §1: s_i is undefined where the ICR sits on wheel i, so its rows are unused."""
    ekf = make_filter()
    z = ekf.measurement(np.array([0.0, 0.5, 0.01, 0.0]))
    ekf.set_state(np.array([0.0, 0.6, 0.01, 0.0]), np.eye(4) * 1e-3)  # on wheel CL
    with np.errstate(all="ignore"):
        ekf.update(z)
    assert ekf.dof == 10 and not ekf.used_rows[2] and not ekf.used_rows[8]
    assert np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(ekf.P))
    assert abs(ekf.q[1] - 0.5) < 0.01


@pytest.mark.parametrize(
    ("chart", "r_angle", "r_rate"),
    [
        (kin.CARTESIAN, ANGLE_STD**2, RATE_STD**2),
        (kin.UNISPHERE, ANGLE_STD**2, RATE_STD**2),
        (kin.CARTESIAN, 0.0, 0.0),
    ],
)
def test_joseph_form_keeps_P_symmetric_positive_definite(chart, r_angle, r_rate):
    """§III-A: P = (I-KH) P (I-KH)ᵀ + K R Kᵀ stays SPD over 500 random updates.

    Includes dropouts, inactive wheels, outliers and exact (floored) sensors.
    """
    rng = np.random.default_rng(77)
    ekf = make_filter(EXOMARS, chart, r_angle=r_angle, r_rate=r_rate)
    x_true = np.array([0.2, 0.0, 0.01, 0.0]) if chart == kin.CARTESIAN else np.r_[ACKERMANN_Q, 0, 0]
    z0 = reference_h(EXOMARS, x_true, chart)
    ekf.initialize(z0[:6], z0[6:])
    for k in range(500):
        ekf.predict()
        z = reference_h(EXOMARS, x_true, chart)
        z += rng.normal(size=12) * np.r_[np.full(6, ANGLE_STD), np.full(6, RATE_STD)]
        z[rng.random(12) < 0.1] = np.nan
        if k % 50 == 7:
            z[:6] += rng.normal(0.0, 0.3, 6)  # an outlier set
        active = rng.random(6) > 0.1
        ekf.update(z, active=active)
        P = ekf.P
        np.testing.assert_array_equal(P, P.T)
        assert np.min(np.linalg.eigvalsh(P)) > 0.0, k
        assert np.all(np.isfinite(ekf.x))


# ---------------------------------------------------------------------------
# Consistency (NEES / NIS) and divergence detection
# ---------------------------------------------------------------------------

NEES_RUNS = 100
NEES_STEPS = 60
NEES_ACCEL_STD = 0.005  # m/s², white acceleration of the simulated truth


def simulate(seed: int, steps: int, filter_accel_std: float, truth_accel_std: float):
    """One Monte Carlo run in the cartesian chart: returns NEES and NIS per step.

    Truth: x_{k+1} = F x_k + G a_k, a_k ~ N(0, σ² I) (exactly the model of Q), a
    point-turn ICR starting at (0.2, 0) with small velocity; z = h(x) + white noise.
    """
    rng = np.random.default_rng(seed)
    F = state_transition(T)
    G = np.vstack([0.5 * T**2 * np.eye(2), T * np.eye(2)])
    sig = np.r_[np.full(6, ANGLE_STD), np.full(6, RATE_STD)]
    ekf = make_filter(EXOMARS, kin.CARTESIAN, accel_std=filter_accel_std)
    x = np.array([0.2, 0.0, 0.004, -0.002])
    z = reference_h(EXOMARS, x, kin.CARTESIAN) + rng.normal(size=12) * sig
    ekf.initialize(z[:6], z[6:])
    out_nees, out_nis, max_y = [nees(x, ekf.x, ekf.P)], [], abs(x[1])
    for _ in range(steps):
        x = F @ x + G @ rng.normal(0.0, truth_accel_std, 2)
        max_y = max(max_y, abs(x[1]))
        z = reference_h(EXOMARS, x, kin.CARTESIAN) + rng.normal(size=12) * sig
        ekf.predict()
        ekf.update(z)
        out_nees.append(nees(x, ekf.x, ekf.P))
        out_nis.append(ekf.nis)
    return np.array(out_nees), np.array(out_nis), max_y


def test_nees_and_nis_are_consistent_over_100_monte_carlo_runs():
    """§III-A consistency: run-averaged NEES (dof 4) and NIS (dof 12) in the 95% band.

    100 seeded runs (one default_rng per run), truth driven by the white acceleration
    of Q, measurements with 0.0087 rad / 0.005 rad/s noise, prediction x = F x. Band
    for the 100-run average at one step: chi2.ppf([0.025, 0.975], 4*100)/100. The
    average over steps too must lie in that (for it, conservative) band, and at
    least 90% of the steps' run averages must.
    """
    nees_runs, nis_runs = [], []
    for run in range(NEES_RUNS):
        e, s, max_y = simulate(1000 + run, NEES_STEPS, NEES_ACCEL_STD, NEES_ACCEL_STD)
        assert max_y < 0.4, "the simulated ICR must stay inside |y| < 0.4"
        nees_runs.append(e)
        nis_runs.append(s)
    nees_avg = np.mean(nees_runs, axis=0)  # per step, over runs
    nis_avg = np.mean(nis_runs, axis=0)
    lo, hi = stats.chi2.ppf([0.025, 0.975], 4 * NEES_RUNS) / NEES_RUNS
    lo12, hi12 = stats.chi2.ppf([0.025, 0.975], 12 * NEES_RUNS) / NEES_RUNS
    assert lo <= float(np.mean(nees_avg)) <= hi, np.mean(nees_avg)
    assert lo12 <= float(np.mean(nis_avg)) <= hi12, np.mean(nis_avg)
    inside = np.mean((nees_avg >= lo) & (nees_avg <= hi))
    assert inside >= 0.9, (inside, nees_avg)
    for k in (0, 10, 30, 60):
        assert lo <= nees_avg[k] <= hi, (k, nees_avg[k])


def test_nees_check_detects_an_overconfident_filter():
    """§III-A consistency check has power: Q 10x too small in std makes NEES leave the band."""
    runs = 40
    nees_runs = [
        simulate(2000 + r, 40, NEES_ACCEL_STD / 10, NEES_ACCEL_STD)[0] for r in range(runs)
    ]
    lo, hi = stats.chi2.ppf([0.025, 0.975], 4 * runs) / runs
    assert float(np.mean(np.mean(nees_runs, axis=0)[10:])) > hi


def test_chi2_quantile_matches_scipy():
    """Divergence threshold: the pure-Python chi-square quantile equals scipy's."""
    for dof in (1, 2, 3, 4, 5, 11, 12, 24, 59, 60, 120, 333):
        for p in (0.025, 0.5, 0.975, 0.999):
            assert chi2_quantile(p, dof) == pytest.approx(stats.chi2.ppf(p, dof), rel=1e-9)


def test_divergence_detected_for_a_different_icr_and_not_for_consistent_data():
    """§III-B: a controller re-initializes when the averaged NIS leaves the 99.9% bound."""
    rng = np.random.default_rng(99)
    sig = np.r_[np.full(6, ANGLE_STD), np.full(6, RATE_STD)]
    ekf = make_filter(EXOMARS, kin.CARTESIAN)
    x_true = np.array([0.2, 0.0, 0.01, 0.0])
    F = state_transition(T)
    z = reference_h(EXOMARS, x_true, kin.CARTESIAN) + rng.normal(size=12) * sig
    ekf.initialize(z[:6], z[6:])
    assert not ekf.diverged()
    for _ in range(200):
        x_true = F @ x_true
        x_true[2:] *= 0.99
        ekf.predict()
        ekf.update(reference_h(EXOMARS, x_true, kin.CARTESIAN) + rng.normal(size=12) * sig)
        assert not ekf.diverged()
    other = np.array([-1.0, 0.3, 0.0, 0.0])
    flags = []
    for _ in range(5):
        ekf.predict()
        ekf.update(reference_h(EXOMARS, other, kin.CARTESIAN) + rng.normal(size=12) * sig)
        flags.append(ekf.diverged())
    assert flags[-1] and flags[0]
    # Re-initializing on the new ICR clears the alarm and tracks it.
    z = reference_h(EXOMARS, other, kin.CARTESIAN) + rng.normal(size=12) * sig
    ekf.initialize(z[:6], z[6:])
    for _ in range(10):
        ekf.predict()
        ekf.update(reference_h(EXOMARS, other, kin.CARTESIAN) + rng.normal(size=12) * sig)
        assert not ekf.diverged()
    assert np.linalg.norm(ekf.q - other[:2]) < 0.02


def test_nees_function():
    """Consistency helper: NEES = eᵀ P⁻¹ e."""
    P = np.diag([4.0, 1.0, 0.25, 1.0])
    assert nees(np.array([2.0, 1.0, 0.5, 0.0]), np.zeros(4), P) == pytest.approx(3.0)
