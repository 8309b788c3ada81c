"""Quasi-static slip contact MODEL and ICR drive-speed kinematics (docs/theory.md §8, §10).

.. important::
   This module is a **model** that stands in for the paper's hardware
   measurements; it is **not** the hardware. The paper measured lateral wheel
   forces with force sensors (its Fig. 8) and integrated drive currents
   (its Table III) on the ExoMars breadboard in a sand testbed. A kinematic
   simulator can only produce comparable quantities through a contact model.
   Every force, slip and drive effort computed here is the output of the linear
   quasi-static slip model of docs/theory.md §10, and must be labelled as model output
   wherever it is reported. The paper's measured numbers (26% lower mean lateral
   force, 16.04% lower drive current for SM in point turn) are not results of
   this model.

The model (docs/theory.md §10), for wheels ``i = 1..N`` at body-frame positions
``w_i = (wx_i, wy_i)``, steering angles ``s_i`` and drive (rolling) speeds ``u_i``:

- heading ``h_i = (cos s_i, sin s_i)`` and ``h⊥_i = (-sin s_i, cos s_i)``;
- body twist ``ξ = (v_x, v_y, omega_z)``; contact-point velocity
  ``c_i(ξ) = (v_x - omega_z wy_i, v_y + omega_z wx_i) = B_i ξ`` with
  ``B_i = [[1, 0, -wy_i], [0, 1, wx_i]]``;
- slip ``e_i = c_i - u_i h_i``;
- ground force on the wheel ``F_i = -K_i e_i`` with
  ``K_i = C_long h_i h_iᵀ + C_lat h⊥_i h⊥_iᵀ``;
- quasi-static balance ``Σ F_i = 0``, ``Σ w_i × F_i = 0``.

Because ``B_iᵀ F_i = (F_x, F_y, w_i × F_i)``, the balance is ``Σ B_iᵀ F_i = 0``,
i.e. the 3×3 linear system

    A ξ = b,   A = Σ B_iᵀ K_i B_i,   b = Σ B_iᵀ K_i h_i u_i = C_long Σ u_i B_iᵀ h_i.

``A`` is symmetric positive semi-definite: the solution minimises the dissipated
power ``½ Σ e_iᵀ K_i e_i``. ``b`` always lies in the range of ``A``, so even when
``A`` is singular (e.g. ``C_lat = 0`` with all wheels parallel, or all wheels at
one point) every least-squares solution satisfies the balance exactly; we then
return the minimum-norm one (in the scaled variables ``(v_x, v_y, L omega_z)``,
``L`` the RMS wheel radius, so that the norm is in m/s throughout).

Only numpy, math, dataclasses and :mod:`icrsync_cli.core.model` are imported: this is
part of the pure core.

The public functions validate their arguments. The simulation, whose inputs are
validated once, calls the unchecked ``_``-prefixed kernels behind them, which do the
same floating-point operations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from icrsync_cli.core.model import ACKERMANN, POINT_TURN, ContactParams

__all__ = [
    "ContactResult",
    "solve_contact",
    "wheel_contact_velocity",
    "twist_from_icr",
    "drive_speeds_from_icr",
    "icr_scale",
    "integrate_pose",
]

#: Relative threshold on |n_y| / |(n_x, n_y)| below which an Ackermann ICR is
#: treated as exactly sideways (ICR at (±inf, 0)); see :func:`icr_scale`.
_SIDEWAYS_TOL = 1e-12
#: Relative threshold on |n_z| / |n| below which a point-turn ICR is rejected.
_POINT_TURN_TOL = 1e-12
#: Drive speed below which a wheel counts as not rolling, m/s.
_ROLLING_SPEED = 1e-9
#: Relative singular-value threshold of the (scaled) 3×3 balance matrix.
_RCOND = 1e-12


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)  # own copy
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ContactResult:
    """Output of the quasi-static slip contact MODEL (docs/theory.md §10), not a measurement.

    All arrays are read-only float arrays. ``N`` is the number of wheels.

    Attributes
    ----------
    twist : numpy.ndarray, shape (3,)
        Body twist ``(v_x, v_y, omega_z)`` in the body frame (x forward, y left,
        z up); m/s, m/s, rad/s. Linear velocity is that of the body origin.
    slip : numpy.ndarray, shape (N, 2)
        Slip velocity ``e_i = c_i - u_i h_i`` of each wheel's contact point, m/s,
        body frame.
    lateral : numpy.ndarray, shape (N,)
        Signed lateral force, N: the component ``F_i · h⊥_i = -C_lat e_i · h⊥_i``
        of the ground force on wheel i along ``h⊥_i = (-sin s_i, cos s_i)``.
        docs/theory.md §10's "lateral force" is ``abs(lateral)``.
    longitudinal : numpy.ndarray, shape (N,)
        Signed longitudinal force, N: the component ``F_i · h_i = -C_long e_i · h_i``
        of the ground force on wheel i along the heading ``h_i = (cos s_i, sin s_i)``.
    drive_effort : numpy.ndarray, shape (N,)
        ``|C_long e_i · h_i| + rolling_resistance`` (the latter only while
        ``|u_i| > 1e-9`` m/s, i.e. the wheel rolls), N, per wheel. Its time integral,
        summed over wheels, stands in for the paper's integrated drive current.
    """

    twist: np.ndarray
    slip: np.ndarray
    lateral: np.ndarray
    longitudinal: np.ndarray
    drive_effort: np.ndarray


def _check_positions(positions) -> np.ndarray:
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
        raise ValueError(f"positions must have shape (N, 2) with N >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("positions must be finite")
    return p


def _check_vector(values, size: int, name: str) -> np.ndarray:
    """``values`` as a finite float array of shape ``(size,)`` (one per wheel, or a 3-vector)."""
    v = np.asarray(values, dtype=float)
    if v.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite")
    return v


def wheel_contact_velocity(positions, twist) -> np.ndarray:
    """Velocity of every wheel's contact point under a rigid body twist (docs/theory.md §10).

    ``c_i = (v_x - omega_z wy_i, v_y + omega_z wx_i)``.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Wheel positions ``w_i``, m, body frame.
    twist : array_like, shape (3,)
        Body twist ``(v_x, v_y, omega_z)``, m/s, m/s, rad/s, body frame.

    Returns
    -------
    numpy.ndarray, shape (N, 2)
        Contact-point velocities ``c_i``, m/s, body frame.
    """
    p = _check_positions(positions)
    vx, vy, wz = _check_vector(twist, 3, "twist")
    return np.column_stack((vx - wz * p[:, 1], vy + wz * p[:, 0]))


def twist_from_icr(n, k: float) -> np.ndarray:
    """Body twist of a rover turning about the ICR ``n`` with scale ``k`` (docs/theory.md §8).

    ``(v_x, v_y, omega_z) = k (n_y, -n_x, n_z)``.

    Parameters
    ----------
    n : array_like, shape (3,)
        ICR as a homogeneous 3-vector ``(n_x, n_y, n_z)`` (docs/theory.md §1; unit length
        not required), body frame. A finite ICR ``(x, y)`` is ``∝ (x, y, 1)``.
    k : float
        Scale, e.g. from :func:`icr_scale`; units such that ``k n`` is in
        (m/s, m/s, rad/s).

    Returns
    -------
    numpy.ndarray, shape (3,)
        Body twist ``(v_x, v_y, omega_z)``, m/s, m/s, rad/s, body frame.
    """
    nx, ny, nz = _check_vector(n, 3, "n")
    k = float(k)
    return np.array([k * ny, -k * nx, k * nz])


def drive_speeds_from_icr(positions, steering_angles, n, k: float) -> np.ndarray:
    """Drive (rolling) speed of every wheel for the ICR ``n`` and scale ``k`` (docs/theory.md §8).

    ``c_i = k (n_y - n_z wy_i, n_z wx_i - n_x)`` and ``u_i = c_i · (cos s_i, sin s_i)``.
    If the steering angles agree with ``n`` (docs/theory.md §1) the contact-point velocity
    is parallel to the heading and the slip of docs/theory.md §10 is zero; otherwise this
    is the projection of the ideal contact velocity onto the actual heading.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Wheel positions ``w_i``, m, body frame.
    steering_angles : array_like, shape (N,)
        Steering angles ``s_i``, rad, body frame (0 = straight ahead, positive to
        the left).
    n : array_like, shape (3,)
        ICR as a homogeneous 3-vector (docs/theory.md §1), body frame.
    k : float
        Scale, from :func:`icr_scale`.

    Returns
    -------
    numpy.ndarray, shape (N,)
        Drive speeds ``u_i`` along ``h_i``, m/s (negative: rolling backwards).
    """
    p = _check_positions(positions)
    s = _check_vector(steering_angles, p.shape[0], "steering_angles")
    nx, ny, nz = _check_vector(n, 3, "n")
    return _drive_speeds(p, s, float(nx), float(ny), float(nz), float(k))


def _drive_speeds(p: np.ndarray, s: np.ndarray, nx: float, ny: float, nz: float, k: float):
    """``drive_speeds_from_icr`` without the checks: (N,) m/s."""
    vx, vy, wz = k * ny, -k * nx, k * nz  # twist_from_icr
    return (vx - wz * p[:, 1]) * np.cos(s) + (vy + wz * p[:, 0]) * np.sin(s)


def icr_scale(n, speed: float, mode: str) -> float:
    """Scale ``k`` that turns an ICR direction ``n`` into a twist (docs/theory.md §8).

    The result makes ``k n`` independent of the sign and length of ``n`` (``n``,
    ``-n`` and ``2 n`` are the same ICR), so ``twist_from_icr(n, icr_scale(n, ...))``
    and the drive speeds depend on the ICR only.

    - **Ackermann** (``mode == ACKERMANN``): ``speed`` is the signed translational
      speed of the rover centre (body origin), m/s. ``|k| = |speed| / |(n_x, n_y)|``,
      so ``|(v_x, v_y)| = |speed|``. The sign makes the rover go *forward*:
      ``v_x = k n_y`` has the sign of ``speed`` (``v_x >= 0`` for ``speed >= 0``).
      If the ICR is exactly sideways (``|n_y| <= 1e-12 |(n_x, n_y)|``, ICR at
      ``(±inf, 0)``, wheels at ±pi/2), then ``v_x = 0`` for every ``k``; by
      convention "forward" is then to the **left**: ``v_y = -k n_x`` has the sign
      of ``speed``. The small tolerance keeps chart round-off (e.g. ``n_y ≈ 1e-16``
      from ``theta = pi``) from flipping the direction.
    - **Point turn** (``mode == POINT_TURN``): ``speed`` is the yaw rate about the
      ICR, rad/s, so ``k = speed / n_z`` and ``omega_z = speed``.

    Parameters
    ----------
    n : array_like, shape (3,)
        ICR as a homogeneous 3-vector (docs/theory.md §1), body frame; nonzero.
    speed : float
        m/s (Ackermann) or rad/s (point turn), signed.
    mode : str
        :data:`icrsync_cli.core.model.ACKERMANN` or :data:`icrsync_cli.core.model.POINT_TURN`.

    Returns
    -------
    float
        The scale ``k``.

    Raises
    ------
    ValueError
        For an unknown mode, a zero or non-finite ``n``, a non-finite ``speed``,
        an Ackermann ICR at the rover centre (``n_x = n_y = 0``, where the centre
        does not move) with nonzero ``speed``, or a point-turn ICR at infinity
        (``n_z ≈ 0``) with nonzero ``speed``.
    """
    nv = _check_vector(n, 3, "n")
    speed = float(speed)
    if not math.isfinite(speed):
        raise ValueError("speed must be finite")
    if mode not in (ACKERMANN, POINT_TURN):
        raise ValueError(f"mode must be {ACKERMANN!r} or {POINT_TURN!r}, got {mode!r}")
    return _icr_scale(nv, speed, mode)


def _icr_scale(nv: np.ndarray, speed: float, mode: str) -> float:
    """``icr_scale`` for a finite (3,) float ``nv``, finite ``speed`` and a valid mode."""
    norm = math.sqrt(nv.dot(nv))  # np.linalg.norm
    if norm == 0.0:
        raise ValueError("n must be nonzero")
    nx, ny, nz = nv.tolist()
    if speed == 0.0:
        return 0.0
    if mode == POINT_TURN:
        if abs(nz) <= _POINT_TURN_TOL * norm:
            raise ValueError("point turn needs a finite ICR (n_z != 0)")
        return speed / nz
    planar = math.hypot(nx, ny)
    if planar == 0.0:
        raise ValueError("Ackermann speed is undefined for an ICR at the rover centre")
    if abs(ny) <= _SIDEWAYS_TOL * planar:
        # Sideways: v_y = -k n_x must have the sign of speed.
        return -math.copysign(1.0, nx) * speed / planar
    # v_x = k n_y must have the sign of speed.
    return math.copysign(1.0, ny) * speed / planar


def solve_contact(positions, steering_angles, drive_speeds, params: ContactParams) -> ContactResult:
    """Quasi-static body twist and wheel forces of the slip contact MODEL (docs/theory.md §10).

    Solves ``Σ F_i = 0`` and ``Σ w_i × F_i = 0`` for the body twist ``ξ``; since
    ``F_i`` is linear in ``ξ`` this is the 3×3 system ``A ξ = b`` of the module
    docstring, built in closed form. When ``A`` is (numerically) singular the
    minimum-norm least-squares solution is returned; it still satisfies the
    balance exactly (``b`` lies in the range of ``A``). This is model output, not
    a measurement.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Wheel positions ``w_i``, m, body frame. ``N >= 1``.
    steering_angles : array_like, shape (N,)
        Steering angles ``s_i``, rad; heading ``h_i = (cos s_i, sin s_i)`` in the
        body frame.
    drive_speeds : array_like, shape (N,)
        Rolling speed ``u_i`` of each wheel along ``h_i``, m/s.
    params : ContactParams
        ``C_lat`` and ``C_long`` (N·s/m, >= 0) and the rolling resistance (N, >= 0).

    Returns
    -------
    ContactResult
        Twist (3,), slip (N, 2), signed lateral and longitudinal forces (N,), and
        drive effort (N,); see :class:`ContactResult` for units and frames.

    Raises
    ------
    ValueError
        On wrong shapes, non-finite inputs, or negative/non-finite parameters.
    """
    p = _check_positions(positions)
    n_wheels = p.shape[0]
    s = _check_vector(steering_angles, n_wheels, "steering_angles")
    u = _check_vector(drive_speeds, n_wheels, "drive_speeds")
    c_lat = float(params.lateral_stiffness)
    c_long = float(params.longitudinal_stiffness)
    rr = float(params.rolling_resistance)
    for name, val in (
        ("lateral_stiffness", c_lat),
        ("longitudinal_stiffness", c_long),
        ("rolling_resistance", rr),
    ):
        if not (math.isfinite(val) and val >= 0.0):
            raise ValueError(f"ContactParams.{name} must be finite and >= 0, got {val}")

    twist, e, lateral, longitudinal, drive_effort = _solve_contact(
        p, s, u, c_lat, c_long, rr, _rms_radius(p)
    )
    return ContactResult(
        twist=_readonly(twist),
        slip=_readonly(e),
        lateral=_readonly(lateral),
        longitudinal=_readonly(longitudinal),
        drive_effort=_readonly(drive_effort),
    )


def _rms_radius(p: np.ndarray) -> float:
    """RMS wheel radius ``L``, m (1 when all wheels are at the origin)."""
    length = math.sqrt(float(np.mean(p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1])))
    return length if length > 0.0 else 1.0


def _solve_contact(
    p: np.ndarray,
    s: np.ndarray,
    u: np.ndarray,
    c_lat: float,
    c_long: float,
    rr: float,
    length: float,
):
    """``solve_contact`` without the checks: twist (3,), slip (N, 2), lateral,
    longitudinal and drive effort (N,), writable. ``length`` is ``_rms_radius(p)``."""
    wx, wy = p[:, 0], p[:, 1]
    cs, sn = np.cos(s), np.sin(s)
    # K_i = C_long h hᵀ + C_lat h⊥ h⊥ᵀ = [[kxx, kxy], [kxy, kyy]]
    kxx = c_long * cs * cs + c_lat * sn * sn
    kyy = c_long * sn * sn + c_lat * cs * cs
    kxy = (c_long - c_lat) * cs * sn
    # B_i = [I | r_i], r_i = (-wy, wx): B_iᵀ K_i B_i = [[K, K r], [rᵀK, rᵀ K r]].
    mwy = -wy
    kr_x = kxx * mwy + kxy * wx
    kr_y = kxy * mwy + kyy * wx
    rkr = mwy * kr_x + wx * kr_y
    sxy, sx, sy = kxy.sum(), kr_x.sum(), kr_y.sum()
    a = np.array(
        [
            [kxx.sum(), sxy, sx],
            [sxy, kyy.sum(), sy],
            [sx, sy, rkr.sum()],
        ]
    )
    # b = C_long Σ u_i B_iᵀ h_i = C_long Σ u_i (cos s, sin s, wx sin s - wy cos s)
    b = c_long * np.array([(u * cs).sum(), (u * sn).sum(), (u * (wx * sn - wy * cs)).sum()])

    # Scale omega by the RMS wheel radius so the unknowns share units (m/s).
    d = np.array([1.0, 1.0, 1.0 / length])
    a_s = a * d[:, None] * d[None, :]
    b_s = b * d
    sv = np.linalg.svd(a_s, compute_uv=False)
    if sv[0] > 0.0 and sv[-1] > _RCOND * sv[0]:
        xi_s = np.linalg.solve(a_s, b_s)
    elif sv[0] > 0.0:
        xi_s = np.linalg.lstsq(a_s, b_s, rcond=_RCOND)[0]
    else:  # A == 0: no stiffness at all; every twist balances, take the smallest.
        xi_s = np.zeros(3)
    twist = xi_s * d

    vx, vy, wz = twist.tolist()
    e = np.empty((p.shape[0], 2))  # c - u h, c from wheel_contact_velocity
    e[:, 0] = (vx - wz * wy) - u * cs
    e[:, 1] = (vy + wz * wx) - u * sn
    e_long = e[:, 0] * cs + e[:, 1] * sn
    e_lat = -e[:, 0] * sn + e[:, 1] * cs
    longitudinal = -c_long * e_long
    lateral = -c_lat * e_lat
    # Rolling resistance costs drive effort only while the wheel rolls: a parked
    # rover draws no drive current.
    drive_effort = np.abs(longitudinal) + rr * (np.abs(u) > _ROLLING_SPEED)
    return twist, e, lateral, longitudinal, drive_effort


def _sinc(x: float) -> float:
    """``sin(x) / x`` with the limit 1 at 0 (no cancellation: sin x ≈ x is exact)."""
    return 1.0 if x == 0.0 else math.sin(x) / x


def integrate_pose(pose, twist, T: float) -> np.ndarray:
    """Exact odometry step for a body twist held constant over ``T``.

    docs/theory.md has no odometry section; this is the standard SE(2) exponential, for
    integrating the twist of docs/theory.md §8 (commanded) or §10 (model) into a pose.

    The body moves on a circular arc (straight line if ``omega_z = 0``):
    ``yaw' = yaw + omega_z T`` and the world displacement is
    ``R(yaw) V(omega_z T) (v_x, v_y) T`` with
    ``V(θ) = [[sin θ/θ, -(1-cos θ)/θ], [(1-cos θ)/θ, sin θ/θ]]``, evaluated as
    ``sin θ/θ`` and ``(1-cos θ)/θ = sin(θ/2) · sin(θ/2)/(θ/2)``, which has no
    cancellation near ``θ = 0`` and equals the straight-line limit there.

    Parameters
    ----------
    pose : array_like, shape (3,)
        ``(x, y, yaw)`` of the body in the world (odom) frame; m, m, rad.
    twist : array_like, shape (3,)
        Body twist ``(v_x, v_y, omega_z)``, body frame; m/s, m/s, rad/s.
    T : float
        Duration, s (may be 0; negative integrates backwards).

    Returns
    -------
    numpy.ndarray, shape (3,)
        New pose ``(x, y, yaw)`` in the world (odom) frame; m, m, rad, with yaw
        wrapped to ``[-pi, pi]`` (use ``numpy.unwrap`` on a series for a
        continuous heading).
    """
    x, y, yaw = _check_vector(pose, 3, "pose").tolist()
    vx, vy, wz = _check_vector(twist, 3, "twist").tolist()
    T = float(T)
    if not math.isfinite(T):
        raise ValueError("T must be finite")
    return np.array(_integrate_pose(x, y, yaw, vx, vy, wz, T))


def _integrate_pose(
    x: float, y: float, yaw: float, vx: float, vy: float, wz: float, T: float
) -> tuple[float, float, float]:
    """``integrate_pose`` on checked scalars: the new ``(x, y, yaw)``."""
    theta = wz * T
    a = _sinc(theta)  # sin θ / θ
    half = 0.5 * theta
    bcoef = math.sin(half) * _sinc(half)  # (1 - cos θ) / θ
    dx_body = (a * vx - bcoef * vy) * T
    dy_body = (bcoef * vx + a * vy) * T
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        x + cy * dx_body - sy * dy_body,
        y + sy * dx_body + cy * dy_body,
        math.remainder(yaw + theta, 2.0 * math.pi),
    )
