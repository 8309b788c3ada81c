"""Tests of the quasi-static slip contact MODEL and ICR drive speeds (docs/theory.md §8, §10).

Expected values are computed independently of ``icrsync_cli.core.contact`` wherever
possible: steering angles from docs/theory.md §1, forces re-assembled from their
components, the twist from a weighted least-squares (minimum-dissipation) fit,
closed forms for symmetric rovers and fine Euler integration for odometry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from icrsync_cli.core.contact import (
    ContactResult,
    drive_speeds_from_icr,
    icr_scale,
    integrate_pose,
    solve_contact,
    twist_from_icr,
    wheel_contact_velocity,
)
from icrsync_cli.core.model import ACKERMANN, POINT_TURN, ContactParams

# ExoMars breadboard, docs/theory.md §12: FL, FR, CL, CR, RL, RR.
EXOMARS = np.array(
    [[0.68, 0.60], [0.68, -0.60], [0.0, 0.60], [0.0, -0.60], [-0.68, 0.60], [-0.68, -0.60]]
)
DEFAULT = ContactParams()


def icr_angles(positions: np.ndarray, n) -> np.ndarray:
    """Steering angles that agree with ICR ``n`` (docs/theory.md §1), folded into (-pi/2, pi/2]."""
    n = np.asarray(n, dtype=float)
    u = n[0] - positions[:, 0] * n[2]
    w = n[1] - positions[:, 1] * n[2]
    s = np.arctan2(-u, w)
    s = np.where(s > math.pi / 2, s - math.pi, s)
    return np.where(s <= -math.pi / 2, s + math.pi, s)


def homogeneous(x: float, y: float) -> np.ndarray:
    """ICR (x, y) as a unit 3-vector (docs/theory.md §1); ``inf`` as in the sequence files."""
    if math.isinf(y):
        return np.array([0.0, 1.0, 0.0])
    if math.isinf(x):
        return np.array([1.0, 0.0, 0.0])
    n = np.array([x, y, 1.0])
    return n / np.linalg.norm(n)


def headings(s):
    s = np.asarray(s, dtype=float)
    return np.column_stack((np.cos(s), np.sin(s))), np.column_stack((-np.sin(s), np.cos(s)))


def forces(res: ContactResult, s) -> np.ndarray:
    """Ground force on each wheel, (N, 2) N body frame, rebuilt from its components."""
    h, hp = headings(s)
    return res.longitudinal[:, None] * h + res.lateral[:, None] * hp


def balance_residual(positions, s, res: ContactResult, c_scale: float, u) -> tuple:
    """(|ΣF|, |Σ w×F|) and a scale to compare them against (docs/theory.md §10)."""
    f = forces(res, s)
    net = np.linalg.norm(f.sum(axis=0))
    moment = abs(float(np.sum(positions[:, 0] * f[:, 1] - positions[:, 1] * f[:, 0])))
    radius = float(np.max(np.linalg.norm(positions, axis=1)))
    scale = float(np.sum(np.linalg.norm(f, axis=1))) + c_scale * float(np.sum(np.abs(u)))
    return net, moment, scale, radius


def min_dissipation_twist(positions, s, u, params: ContactParams) -> np.ndarray:
    """Twist minimising ½ Σ eᵀ K e, by a stacked 2N×3 weighted least squares.

    Built from the per-wheel residuals sqrt(C_long) e·h and sqrt(C_lat) e·h⊥,
    independently of the 3×3 normal equations in the module under test.
    """
    h, hp = headings(s)
    rows, rhs = [], []
    for (wx, wy), hi, hpi, ui in zip(positions, h, hp, u, strict=True):
        bi = np.array([[1.0, 0.0, -wy], [0.0, 1.0, wx]])
        for vec, c in ((hi, params.longitudinal_stiffness), (hpi, params.lateral_stiffness)):
            rows.append(math.sqrt(c) * (vec @ bi))
            rhs.append(math.sqrt(c) * ui * (vec @ hi))
    return np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]


# --------------------------------------------------------------------------- §8


ACKERMANN_ICRS = [
    (0.0, math.inf),
    (0.0, 0.70),
    (0.0, -0.70),
    (0.92, 1.09),
    (-0.92, 1.09),
    (0.92, -1.09),
    (-0.92, -1.09),
    (3.0, 5.0),
]
POINT_TURN_ICRS = [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (1.0, 0.3), (-1.0, -0.3), (0.2, -0.1)]


@pytest.mark.parametrize(
    ("mode", "icr", "speed"),
    [(ACKERMANN, icr, sp) for icr in ACKERMANN_ICRS for sp in (0.02, -0.013)]
    + [(POINT_TURN, icr, sp) for icr in POINT_TURN_ICRS for sp in (0.01, -0.007)],
)
def test_zero_slip_when_wheels_agree_on_one_icr(mode, icr, speed):
    """docs/theory.md §8 + §10: one common ICR and §8 drive speeds give zero slip and force,
    and the model recovers the commanded twist k (n_y, -n_x, n_z)."""
    n = homogeneous(*icr)
    s = icr_angles(EXOMARS, n)
    k = icr_scale(n, speed, mode)
    u = drive_speeds_from_icr(EXOMARS, s, n, k)
    res = solve_contact(EXOMARS, s, u, ContactParams(2000.0, 3000.0, 7.5))

    expected = k * np.array([n[1], -n[0], n[2]])
    np.testing.assert_allclose(res.twist, expected, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(res.slip, 0.0, atol=1e-13)
    np.testing.assert_allclose(res.lateral, 0.0, atol=1e-9)
    np.testing.assert_allclose(res.longitudinal, 0.0, atol=1e-9)
    np.testing.assert_allclose(res.drive_effort, 7.5, atol=1e-9)
    # The wheels really do move (not a trivially zero command).
    assert np.max(np.abs(u)) > 0.5 * abs(speed) * 0.6


@pytest.mark.parametrize("icr", ACKERMANN_ICRS)
def test_ackermann_speed_is_centre_speed_and_forward(icr):
    """docs/theory.md §8: in Ackermann mode |(v_x, v_y)| = |speed| and v_x has the sign of speed."""
    n = homogeneous(*icr)
    for speed in (0.02, -0.02):
        v = twist_from_icr(n, icr_scale(n, speed, ACKERMANN))
        assert math.hypot(v[0], v[1]) == pytest.approx(abs(speed), rel=1e-12)
        assert v[0] * speed > 0.0


def test_ackermann_turn_direction():
    """docs/theory.md §8: forward with the ICR on the left (0, +0.7) turns left (omega_z > 0),
    with the ICR on the right turns right."""
    for y, sign in ((0.7, 1.0), (-0.7, -1.0)):
        n = homogeneous(0.0, y)
        v = twist_from_icr(n, icr_scale(n, 0.02, ACKERMANN))
        assert v[0] == pytest.approx(0.02)
        assert v[2] == pytest.approx(sign * 0.02 / 0.7)


def test_ackermann_straight_every_drive_speed_equals_speed():
    """docs/theory.md §8: n = (0, 1, 0), speed 0.02 m/s, wheels straight: every u_i = 0.02."""
    n = np.array([0.0, 1.0, 0.0])
    s = np.zeros(6)
    u = drive_speeds_from_icr(EXOMARS, s, n, icr_scale(n, 0.02, ACKERMANN))
    np.testing.assert_allclose(u, 0.02, rtol=1e-12)


def test_ackermann_sideways_convention_is_left():
    """docs/theory.md §8, documented choice: ICR at (inf, 0), positive speed moves left (+y),
    for either sign of n and for chart round-off in n_y."""
    for n in ([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [-1.0, 1.2e-16, 6e-17], [-1.0, -1.2e-16, 0.0]):
        v = twist_from_icr(n, icr_scale(n, 0.02, ACKERMANN))
        np.testing.assert_allclose(v, [0.0, 0.02, 0.0], atol=1e-15)


@pytest.mark.parametrize(
    ("mode", "icr"),
    [(ACKERMANN, icr) for icr in ACKERMANN_ICRS] + [(POINT_TURN, icr) for icr in POINT_TURN_ICRS],
)
def test_scale_is_independent_of_sign_and_length_of_n(mode, icr):
    """docs/theory.md §1/§8: n, -n and 3n are the same ICR and give the same drive speeds."""
    n = homogeneous(*icr)
    s = icr_angles(EXOMARS, n)
    ref = drive_speeds_from_icr(EXOMARS, s, n, icr_scale(n, 0.02, mode))
    ref_twist = twist_from_icr(n, icr_scale(n, 0.02, mode))
    assert np.max(np.abs(ref)) > 1e-3
    for m in (-n, 3.0 * n, -0.25 * n):
        u = drive_speeds_from_icr(EXOMARS, s, m, icr_scale(m, 0.02, mode))
        np.testing.assert_allclose(u, ref, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(twist_from_icr(m, icr_scale(m, 0.02, mode)), ref_twist)


def test_point_turn_about_origin_drive_speeds():
    """docs/theory.md §8: point turn about (0, 0) at 0.01 rad/s: |u_i| = 0.01 |w_i|, and the
    left wheels roll backwards, the right wheels forwards (counter-clockwise yaw)."""
    n = np.array([0.0, 0.0, 1.0])
    s = icr_angles(EXOMARS, n)
    k = icr_scale(n, 0.01, POINT_TURN)
    np.testing.assert_allclose(twist_from_icr(n, k), [0.0, 0.0, 0.01])
    u = drive_speeds_from_icr(EXOMARS, s, n, k)
    np.testing.assert_allclose(np.abs(u), 0.01 * np.linalg.norm(EXOMARS, axis=1), rtol=1e-12)
    np.testing.assert_array_less(u[[0, 2, 4]], 0.0)
    np.testing.assert_array_less(0.0, u[[1, 3, 5]])
    # The same yaw rate about the same ICR from -n.
    assert twist_from_icr(-n, icr_scale(-n, 0.01, POINT_TURN))[2] == pytest.approx(0.01)


def test_point_turn_yaw_rate_about_offset_icr():
    """docs/theory.md §8: point turn about (1, 0.3) at -0.01 rad/s has omega_z = -0.01 and the
    ICR is the fixed point of the motion."""
    n = homogeneous(1.0, 0.3)
    v = twist_from_icr(n, icr_scale(n, -0.01, POINT_TURN))
    assert v[2] == pytest.approx(-0.01)
    np.testing.assert_allclose(wheel_contact_velocity([[1.0, 0.3]], v), 0.0, atol=1e-15)


def test_drive_speed_projects_onto_actual_heading():
    """docs/theory.md §8: u_i = c_i · (cos s_i, sin s_i), also for misaligned wheels."""
    n = homogeneous(0.0, 0.7)
    k = icr_scale(n, 0.02, ACKERMANN)
    s = np.array([0.3, -0.2, 0.0, 1.0, -1.2, 0.5])
    c = k * np.column_stack((n[1] - n[2] * EXOMARS[:, 1], n[2] * EXOMARS[:, 0] - n[0]))
    expected = c[:, 0] * np.cos(s) + c[:, 1] * np.sin(s)
    np.testing.assert_allclose(drive_speeds_from_icr(EXOMARS, s, n, k), expected, rtol=1e-12)


def test_icr_scale_errors_and_zero_speed():
    """docs/theory.md §8: k is undefined for an Ackermann ICR at the centre and for a
    point-turn ICR at infinity; zero speed always gives k = 0."""
    with pytest.raises(ValueError):
        icr_scale([0.0, 0.0, 1.0], 0.02, ACKERMANN)
    with pytest.raises(ValueError):
        icr_scale([0.0, 1.0, 0.0], 0.01, POINT_TURN)
    with pytest.raises(ValueError):
        icr_scale([0.0, 0.0, 0.0], 0.01, POINT_TURN)
    with pytest.raises(ValueError):
        icr_scale([0.0, 1.0, 0.0], 0.01, "crab")
    assert icr_scale([0.0, 0.0, 1.0], 0.0, ACKERMANN) == 0.0
    assert icr_scale([0.0, 1.0, 0.0], 0.0, POINT_TURN) == 0.0


def test_wheel_contact_velocity_known_values():
    """docs/theory.md §10: c_i = (v_x - omega_z wy_i, v_y + omega_z wx_i)."""
    c = wheel_contact_velocity([[0.68, 0.6], [-0.68, -0.6]], [0.1, -0.2, 0.5])
    np.testing.assert_allclose(c, [[0.1 - 0.3, -0.2 + 0.34], [0.1 + 0.3, -0.2 - 0.34]])


# -------------------------------------------------------------------------- §10


def test_equilibrium_and_consistency_random():
    """docs/theory.md §10: for random angles and speeds ΣF = 0 and Σ w×F = 0 (1e-9 relative),
    the slip is c_i(ξ) - u_i h_i, the forces are -C e, and ξ minimises dissipation."""
    rng = np.random.default_rng(12345)
    params = ContactParams(1800.0, 2600.0, 3.0)
    for _ in range(50):
        s = rng.uniform(-math.pi / 2, math.pi / 2, 6)
        u = rng.uniform(-0.05, 0.05, 6)
        res = solve_contact(EXOMARS, s, u, params)
        net, moment, scale, radius = balance_residual(EXOMARS, s, res, 2600.0, u)
        assert scale > 1.0
        assert net <= 1e-9 * scale
        assert moment <= 1e-9 * scale * radius

        h, hp = headings(s)
        e = wheel_contact_velocity(EXOMARS, res.twist) - u[:, None] * h
        np.testing.assert_allclose(res.slip, e, atol=1e-15)
        np.testing.assert_allclose(res.lateral, -1800.0 * np.sum(e * hp, axis=1), atol=1e-10)
        np.testing.assert_allclose(res.longitudinal, -2600.0 * np.sum(e * h, axis=1), atol=1e-10)
        np.testing.assert_allclose(res.drive_effort, np.abs(res.longitudinal) + 3.0)
        np.testing.assert_allclose(
            res.twist, min_dissipation_twist(EXOMARS, s, u, params), rtol=1e-9, atol=1e-14
        )
        assert not np.allclose(res.lateral, 0.0)


@pytest.mark.parametrize(("c_lat", "c_long"), [(2000.0, 2000.0), (1500.0, 2500.0)])
def test_toe_in_pair_opposite_lateral_forces(c_lat, c_long):
    """docs/theory.md §10: a 4-wheel rover, front wheels toed in (FL -δ, FR +δ), all driving
    forward at u: by symmetry v_y = omega_z = 0, the front pair carries opposite
    lateral forces that squeeze the wheels towards each other, and
    v_x = C_long u (1 + cos δ) / (C_long (1 + cos² δ) + C_lat sin² δ)."""
    pos = np.array([[0.5, 0.4], [0.5, -0.4], [-0.5, 0.4], [-0.5, -0.4]])
    delta, u0 = 0.2, 0.02
    s = np.array([-delta, delta, 0.0, 0.0])
    u = np.full(4, u0)
    res = solve_contact(pos, s, u, ContactParams(c_lat, c_long, 0.0))

    vx = c_long * u0 * (1 + math.cos(delta))
    vx /= c_long * (1 + math.cos(delta) ** 2) + c_lat * math.sin(delta) ** 2
    np.testing.assert_allclose(res.twist, [vx, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(res.twist[0], vx, rtol=1e-12)

    assert res.lateral[0] == pytest.approx(-res.lateral[1], rel=1e-12)
    assert res.lateral[0] == pytest.approx(-c_lat * vx * math.sin(delta), rel=1e-12)
    np.testing.assert_allclose(res.lateral[2:], 0.0, atol=1e-12)
    f = forces(res, s)
    assert f[0, 1] < 0.0 < f[1, 1]  # ground pushes FL right and FR left
    assert f[0, 1] == pytest.approx(-f[1, 1], rel=1e-12)
    # Front wheels are braked by the toe-in, rear wheels are driving: effort is nonzero.
    assert np.all(res.drive_effort > 0.0)


def test_skid_steer_degenerate_lateral_free():
    """docs/theory.md §10, singular case: C_lat = 0 and all wheels straight leave v_y
    undetermined; the minimum-norm solution has v_y = 0, and the rest is the
    skid-steer answer v_x = (a + b)/2, omega_z = (b - a)/track."""
    s = np.zeros(6)
    a, b = 0.03, 0.01  # left, right wheel speeds
    u = np.array([a, b, a, b, a, b])
    res = solve_contact(EXOMARS, s, u, ContactParams(0.0, 2000.0, 0.0))
    np.testing.assert_allclose(res.twist, [(a + b) / 2, 0.0, (b - a) / 1.2], atol=1e-14)
    np.testing.assert_allclose(res.lateral, 0.0, atol=1e-12)
    np.testing.assert_allclose(res.longitudinal, 0.0, atol=1e-12)
    # The front and rear wheels skid sideways at omega_z wx_i, at no cost since C_lat = 0.
    np.testing.assert_allclose(res.slip[:, 0], 0.0, atol=1e-14)
    np.testing.assert_allclose(res.slip[:, 1], (b - a) / 1.2 * EXOMARS[:, 0], atol=1e-14)


def test_coincident_wheels_degenerate_rotation_free():
    """docs/theory.md §10, singular case: three wheels at one point p cannot fix omega_z. The
    contact velocity c = (Σ K_i)⁻¹ Σ K_i u_i h_i is still determined, the balance holds
    exactly, and the returned twist is the minimum-norm one in (v_x, v_y, L omega_z),
    L = |p| the RMS wheel radius: orthogonal to the free direction (p_y, -p_x, L)."""
    p = np.array([0.3, 0.1])
    pos = np.tile(p, (3, 1))
    s = np.array([0.0, 0.5, -0.4])
    u = np.array([0.02, 0.01, -0.01])
    c_lat, c_long = 1000.0, 3000.0
    res = solve_contact(pos, s, u, ContactParams(c_lat, c_long, 0.0))
    assert np.all(np.isfinite(res.twist))
    net, moment, scale, radius = balance_residual(pos, s, res, c_long, u)
    assert net <= 1e-9 * scale
    assert moment <= 1e-9 * scale * radius

    h, hp = headings(s)
    k_sum = c_long * h.T @ h + c_lat * hp.T @ hp
    c_expected = np.linalg.solve(k_sum, c_long * (u[:, None] * h).sum(axis=0))
    np.testing.assert_allclose(wheel_contact_velocity(pos, res.twist)[0], c_expected, atol=1e-14)
    vx, vy, wz = res.twist
    length2 = float(p @ p)
    assert abs(vx * p[1] - vy * p[0] + length2 * wz) < 1e-14
    assert abs(wz) > 1e-4  # the min-norm choice is not simply omega_z = 0


def test_zero_stiffness_gives_zero_twist_and_force():
    """docs/theory.md §10, fully degenerate: no stiffness, A = 0; the min-norm twist is 0."""
    res = solve_contact(EXOMARS, np.zeros(6), np.full(6, 0.02), ContactParams(0.0, 0.0, 0.0))
    np.testing.assert_array_equal(res.twist, 0.0)
    np.testing.assert_array_equal(res.lateral, 0.0)


def test_result_arrays_are_read_only_and_inputs_validated():
    """ContactResult arrays are read-only; bad shapes and parameters are rejected."""
    res = solve_contact(EXOMARS, np.zeros(6), np.full(6, 0.02), DEFAULT)
    assert res.twist.shape == (3,) and res.slip.shape == (6, 2)
    with pytest.raises(ValueError):
        res.lateral[0] = 1.0
    with pytest.raises(ValueError):
        solve_contact(EXOMARS, np.zeros(5), np.zeros(6), DEFAULT)
    with pytest.raises(ValueError):
        solve_contact(EXOMARS[:, 0], np.zeros(6), np.zeros(6), DEFAULT)
    with pytest.raises(ValueError):
        solve_contact(EXOMARS, np.zeros(6), np.full(6, np.nan), DEFAULT)
    with pytest.raises(ValueError):
        solve_contact(EXOMARS, np.zeros(6), np.zeros(6), ContactParams(-1.0, 2000.0, 0.0))
    with pytest.raises(ValueError):
        solve_contact(EXOMARS, np.zeros(6), np.zeros(6), ContactParams(2000.0, 2000.0, -1.0))


# ------------------------------------------------------------- hypothesis, §10

finite = {"allow_nan": False, "allow_infinity": False}


@st.composite
def rovers(draw):
    n = draw(st.integers(3, 12))
    pos = draw(arrays(float, (n, 2), elements=st.floats(-2.0, 2.0, **finite)))
    spread = max(np.linalg.norm(pos[i] - pos[j]) for i in range(n) for j in range(i))
    assume(spread > 0.1)
    s = draw(arrays(float, (n,), elements=st.floats(-math.pi, math.pi, **finite)))
    u = draw(arrays(float, (n,), elements=st.floats(-0.1, 0.1, **finite)))
    c_lat = draw(st.floats(100.0, 1e5))
    c_long = draw(st.floats(100.0, 1e5))
    return pos, s, u, ContactParams(c_lat, c_long, 0.0)


def tolerances(u, params: ContactParams) -> tuple[float, float]:
    """Absolute tolerances for twists/slips (m/s) and forces (N): 1e-9 of the scale
    set by the drive speeds, max|u| and C max|u|."""
    umax = float(np.max(np.abs(u))) + 1e-300
    c = max(params.lateral_stiffness, params.longitudinal_stiffness)
    return 1e-9 * umax, 1e-9 * c * umax


@settings(max_examples=200, deadline=None)
@given(rovers())
def test_property_equilibrium(rover):
    """docs/theory.md §10: ΣF = 0 and Σ w×F = 0 to 1e-9 relative for any non-degenerate rover."""
    pos, s, u, params = rover
    res = solve_contact(pos, s, u, params)
    c = max(params.lateral_stiffness, params.longitudinal_stiffness)
    net, moment, scale, radius = balance_residual(pos, s, res, c, u)
    assert net <= 1e-9 * scale + 1e-300
    assert moment <= 1e-9 * scale * radius + 1e-300


@settings(max_examples=200, deadline=None)
@given(rovers(), st.data())
def test_property_heading_flip(rover, data):
    """docs/theory.md §10: turning a wheel's heading by pi and negating its drive speed is the
    same physical wheel: same twist, slip and effort; its signed force components
    flip sign because h_i and h⊥_i do."""
    pos, s, u, params = rover
    n = len(s)
    flip = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    s2 = np.where(flip, s + math.pi, s)
    u2 = np.where(flip, -u, u)
    a = solve_contact(pos, s, u, params)
    b = solve_contact(pos, s2, u2, params)
    sign = np.where(flip, -1.0, 1.0)
    tw, fscale = tolerances(u, params)
    np.testing.assert_allclose(b.twist, a.twist, atol=tw)
    np.testing.assert_allclose(b.slip, a.slip, atol=tw)
    np.testing.assert_allclose(b.lateral, sign * a.lateral, atol=fscale)
    np.testing.assert_allclose(b.longitudinal, sign * a.longitudinal, atol=fscale)
    np.testing.assert_allclose(b.drive_effort, a.drive_effort, atol=fscale)


@settings(max_examples=200, deadline=None)
@given(rovers(), st.floats(-math.pi, math.pi, **finite), st.floats(-3.0, 3.0, **finite))
def test_property_rotation_equivariance_and_linearity(rover, alpha, lam):
    """docs/theory.md §10 has no preferred direction: rotating the rover's wheel positions and
    headings by alpha rotates (v_x, v_y) by alpha and leaves omega_z and every force
    component unchanged. The model is linear: scaling all u_i by lam scales the
    twist and the signed forces by lam."""
    pos, s, u, params = rover
    r = np.array([[math.cos(alpha), -math.sin(alpha)], [math.sin(alpha), math.cos(alpha)]])
    a = solve_contact(pos, s, u, params)
    b = solve_contact(pos @ r.T, s + alpha, u, params)
    tw, fs = tolerances(u, params)
    np.testing.assert_allclose(b.twist[:2], r @ a.twist[:2], atol=tw)
    np.testing.assert_allclose(b.twist[2], a.twist[2], atol=tw)
    np.testing.assert_allclose(b.lateral, a.lateral, atol=fs)
    np.testing.assert_allclose(b.longitudinal, a.longitudinal, atol=fs)

    c = solve_contact(pos, s, lam * u, params)
    np.testing.assert_allclose(c.twist, lam * a.twist, atol=tw * max(1.0, abs(lam)))
    np.testing.assert_allclose(c.lateral, lam * a.lateral, atol=fs * max(1.0, abs(lam)))


@settings(max_examples=100, deadline=None)
@given(
    arrays(float, (3,), elements=st.floats(-1.0, 1.0, **finite)),
    st.floats(-0.1, 0.1, **finite),
    st.sampled_from([ACKERMANN, POINT_TURN]),
)
def test_property_zero_slip_for_any_common_icr(n, speed, mode):
    """docs/theory.md §8/§10: any ICR away from the wheels, wheels aligned to it, §8 drive
    speeds: zero slip and recovered twist."""
    assume(np.linalg.norm(n) > 0.1)
    assume(abs(n[2]) > 0.05 if mode == POINT_TURN else math.hypot(n[0], n[1]) > 0.05)
    s = icr_angles(EXOMARS, n)
    # Stay away from the forbidden regions (ICR on a wheel: U = W = 0).
    uu = n[0] - EXOMARS[:, 0] * n[2]
    ww = n[1] - EXOMARS[:, 1] * n[2]
    assume(np.min(np.hypot(uu, ww)) > 1e-3)
    k = icr_scale(n, speed, mode)
    res = solve_contact(EXOMARS, s, drive_speeds_from_icr(EXOMARS, s, n, k), DEFAULT)
    expected = twist_from_icr(n, k)
    np.testing.assert_allclose(res.twist, expected, atol=1e-9 * (np.max(np.abs(expected)) + 1e-12))
    np.testing.assert_allclose(res.lateral, 0.0, atol=1e-6 * (abs(k) + 1e-12))


# --------------------------------------------------------------- odometry


def test_integrate_pose_straight_line():
    """Odometry (straight line, omega = 0): body velocity rotated into the world frame."""
    pose = np.array([1.0, 2.0, math.pi / 3])
    out = integrate_pose(pose, [0.5, 0.0, 0.0], 2.0)
    np.testing.assert_allclose(out, [1.5, 2.0 + math.sqrt(3) / 2, math.pi / 3], atol=1e-15)
    out = integrate_pose(pose, [0.0, 0.5, 0.0], 2.0)  # sideways = to the left
    np.testing.assert_allclose(out, [1.0 - math.sqrt(3) / 2, 2.5, math.pi / 3], atol=1e-15)


def test_integrate_pose_known_arc():
    """Odometry on an arc: from the origin, forward speed v and yaw rate w give
    (v/w sin wT, v/w (1 - cos wT), wT)."""
    v, w, T = 0.3, 0.4, 2.5
    out = integrate_pose([0.0, 0.0, 0.0], [v, 0.0, w], T)
    np.testing.assert_allclose(
        out, [v / w * math.sin(w * T), v / w * (1 - math.cos(w * T)), w * T], rtol=1e-14
    )


def test_integrate_pose_full_circle_returns_to_start():
    """Odometry: a full turn (omega T = 2 pi) with any body velocity returns to the start."""
    start = np.array([3.0, -1.0, 0.7])
    out = integrate_pose(start, [0.2, -0.1, 2 * math.pi / 5.0], 5.0)
    np.testing.assert_allclose(out, start, atol=1e-14)


def test_integrate_pose_matches_fine_euler():
    """Odometry: the exact step agrees with 200000-step Euler integration."""
    pose = np.array([0.5, -0.3, -2.0])
    twist = np.array([0.02, -0.01, 0.07])
    T, steps = 7.0, 200_000
    dt = T / steps
    x, y, yaw = pose
    for_yaw = yaw + twist[2] * dt * np.arange(steps)
    x += np.sum((np.cos(for_yaw) * twist[0] - np.sin(for_yaw) * twist[1]) * dt)
    y += np.sum((np.sin(for_yaw) * twist[0] + np.cos(for_yaw) * twist[1]) * dt)
    out = integrate_pose(pose, twist, T)
    np.testing.assert_allclose(out[:2], [x, y], atol=1e-5)
    assert out[2] == pytest.approx(yaw + twist[2] * T)


def test_integrate_pose_composes_and_is_stable_near_zero_yaw_rate():
    """Odometry: two steps of a constant twist equal one step of the summed time (true
    only for the exact arc), and omega -> 0 tends smoothly to the straight line."""
    pose, twist = [0.1, 0.2, 0.3], [0.05, 0.02, -0.9]
    np.testing.assert_allclose(
        integrate_pose(integrate_pose(pose, twist, 0.8), twist, 1.7),
        integrate_pose(pose, twist, 2.5),
        atol=1e-15,
    )
    # Small yaw rate: first-order expansion R(yaw) (v + (theta/2) ẑ × v) T, error
    # O(theta²) |v| T. A cancelling (1 - cos θ)/θ would miss this by ~1e-16/θ.
    v, T = np.array([0.05, 0.02]), 2.5
    for w in (1e-3, 1e-6, 1e-9, 1e-12, 1e-300, 0.0):
        theta = w * T
        body = (v + 0.5 * theta * np.array([-v[1], v[0]])) * T
        rot = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
        near = integrate_pose([0.1, 0.2, 0.3], [v[0], v[1], w], T)
        tol = np.linalg.norm(v) * T * theta**2 + 1e-16
        np.testing.assert_allclose(near[:2], [0.1, 0.2] + rot @ body, rtol=0, atol=tol)


def test_integrate_pose_wraps_yaw():
    """Odometry: yaw is returned in [-pi, pi]."""
    out = integrate_pose([0.0, 0.0, 3.0], [0.0, 0.0, 1.0], 1.0)
    assert out[2] == pytest.approx(4.0 - 2 * math.pi)
