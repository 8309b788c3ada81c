"""A time-optimal synchronized steering controller, ``to`` (issue 8, docs/theory.md §11).

The paper's SM keeps the wheels on one ICR but is slower than NM, and its conclusion
leaves the time-optimal synchronized transition open. This module closes it in two
layers:

* **Timing law (TOPP).** Along a fixed ICR path ``q(λ)``, ``λ ∈ [0, 1]``, wheel ``i``
  turns at ``omega_i = s_i'(λ) λ̇`` and accelerates at
  ``s_i''(λ) λ̇² + s_i'(λ) λ̈`` (docs/theory.md §11). Both limits are linear in
  ``(x, u) = (λ̇², λ̈)``, so the fastest timing law follows from a backward pass of
  controllable sets and a greedy forward pass over a grid (TOPP-RA), with ``u``
  constant on each segment so that ``x_{k+1} = x_k + 2 u_k Δλ_k`` is exact
  constant-acceleration kinematics. :func:`time_optimal_profile`.
* **Path.** The straight path in the mode's chart (docs/theory.md §2) and a cubic Bézier
  whose free control points are chosen by Nelder–Mead to minimise the TOPP time;
  from a moving start also "brake, then go": stop along the current ICR velocity,
  then the best rest-to-rest path. Every path must keep every wheel in range, away
  from its frontier ``W_i = 0`` (docs/theory.md §1) and the ICR away from every wheel.
  :func:`plan_transition`.

:class:`TimeOptimalController` replans on every event from the current planned ICR
state (position and velocity, so a transition interrupted by a new event continues
without a jump in wheel rates) and tracks the plan exactly as SM does: the planned
angles one period ahead (eq. 1-2) become speed commands through eq. 9 from a
``DriveObserver`` (docs/theory.md §6). Both limits keep a margin (``TOOptions``), and
every plan is checked sampled at the controller period: steps within
``Omega_max T`` and second differences within ``A_max T²``.

Pure numpy; scipy is imported lazily inside :func:`optimise_path`. No I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import kinematics as kin
from .actuators import ramp_command
from .controllers import (
    ChartState,
    Command,
    Measurement,
    Target,
    catch_up_command,
    hold_command,
    loop_command,
    loop_estimators,
    project_to_polygon,
)
from .estimation import DriveObserver
from .model import Rover, SteeringLimits

#: Wheel rate below which an estimated ICR velocity counts as rest, rad/s.
REST_RATE = 1e-6

#: Wheel-angle distance below which a start at rest is already on its target, rad.
REST_ANGLE = 1e-7

#: |s_i'| below this (rad per unit λ) is treated as zero in the timing law: the wheel's
#: acceleration is then ``s_i'' λ̇²`` whatever ``λ̈`` is.
_TINY_SLOPE = 1e-10

#: Relative tolerance of the interval arithmetic of the timing law.
_SET_TOL = 1e-12


# ---------------------------------------------------------------------------
# Timing law along a fixed path (docs/theory.md §11)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Profile:
    """A timing law ``λ(t)`` along a path, on a grid of path parameters.

    On segment ``k`` (between ``lam[k]`` and ``lam[k+1]``) the path acceleration
    ``λ̈ = lamddot[k]`` is constant, so ``λ̇`` is linear in time and ``λ`` quadratic.

    Attributes
    ----------
    lam : (K+1,) ndarray
        Grid of path parameters, increasing from 0 to 1 (dimensionless).
    lamdot : (K+1,) ndarray
        Path speed ``λ̇`` at the grid points, 1/s.
    lamddot : (K,) ndarray
        Path acceleration ``λ̈`` on each segment, 1/s².
    t : (K+1,) ndarray
        Time at which each grid point is reached, s, from ``t[0] = 0``.
    total_time : float
        ``t[-1]``, s (``inf`` when the path cannot be completed).
    x_lo, x_hi : (K+1,) ndarray
        Controllable sets ``[x_lo, x_hi]`` of ``x = λ̇²`` from the backward pass:
        from any ``x`` in them the end state is reachable within the limits, 1/s².
    feasible : bool
        Every controllable set was non-empty (within rounding).
    start_clamped : bool
        ``lamdot_start`` lay outside the first controllable set (the path cannot be
        followed from that speed) and was clamped into it.
    end_clamped : bool
        ``lamdot_end`` broke the limits at the end point and was lowered.
    """

    lam: np.ndarray
    lamdot: np.ndarray
    lamddot: np.ndarray
    t: np.ndarray
    total_time: float
    x_lo: np.ndarray
    x_hi: np.ndarray
    feasible: bool = True
    start_clamped: bool = False
    end_clamped: bool = False

    def sample(self, times: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``λ``, ``λ̇`` and ``λ̈`` at arbitrary times (exact within each segment).

        Parameters
        ----------
        times : float or (M,) array_like
            Times since the start of the profile, s. Before 0 the start is returned,
            after ``total_time`` the end (``λ = 1``, ``λ̇ = lamdot[-1]``).

        Returns
        -------
        lam, lamdot, lamddot : (M,) ndarray
            Dimensionless, 1/s, 1/s² (``λ̈ = 0`` outside the profile).
        """
        tq = np.atleast_1d(np.asarray(times, dtype=float))
        K = self.lamddot.size
        if K == 0 or not math.isfinite(self.total_time):
            zeros = np.zeros_like(tq)
            return np.full_like(tq, self.lam[0]), zeros, zeros
        k = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, K - 1)
        tau = np.clip(tq - self.t[k], 0.0, None)
        tau = np.minimum(tau, self.t[k + 1] - self.t[k])
        u = self.lamddot[k]
        v0 = self.lamdot[k]
        lam = self.lam[k] + v0 * tau + 0.5 * u * tau * tau
        lam = np.clip(lam, self.lam[k], self.lam[k + 1])
        lamdot = np.maximum(v0 + u * tau, 0.0)
        lamddot = u.copy()
        after = tq >= self.total_time
        lam = np.where(after, self.lam[-1], lam)
        lamdot = np.where(after, self.lamdot[-1], lamdot)
        lamddot = np.where(after | (tq < 0.0), 0.0, lamddot)
        return lam, lamdot, lamddot

    def wheel_rates(self, s_prime: np.ndarray, s_second: np.ndarray):
        """Wheel rates and accelerations at the grid points, for checking the limits.

        Parameters
        ----------
        s_prime, s_second : (K+1, N) ndarray
            ``ds_i/dλ`` and ``d²s_i/dλ²`` on this profile's grid, rad.

        Returns
        -------
        omega : (K+1, N) ndarray
            ``s_i' λ̇`` at every grid point, rad/s.
        accel_start, accel_end : (K, N) ndarray
            ``s_i'' λ̇² + s_i' λ̈`` with segment k's ``λ̈`` at its start (grid point
            k) and at its end (grid point k+1), rad/s².
        """
        sp = np.asarray(s_prime, float).reshape(self.lam.size, -1)
        ss = np.asarray(s_second, float).reshape(self.lam.size, -1)
        x = self.lamdot**2
        u = self.lamddot[:, None]
        omega = sp * self.lamdot[:, None]
        accel_start = ss[:-1] * x[:-1, None] + sp[:-1] * u
        accel_end = ss[1:] * x[1:, None] + sp[1:] * u
        return omega, accel_start, accel_end


def _acceleration_rows(alpha: np.ndarray, beta: np.ndarray, a_max: float):
    """Admissible ``u`` intervals of rows ``|alpha x + beta u| <= a_max``, and the ``x`` cap.

    For ``beta != 0`` a row reads ``u ∈ [m x - h, m x + h]`` with ``m = -alpha/beta``
    and ``h = a_max/|beta|``; all rows of a stage admit a common ``u`` iff for every
    pair ``(m_i - m_j) x <= h_i + h_j``. A row with ``beta ≈ 0`` caps ``x`` alone,
    ``|alpha| x <= a_max``.

    Parameters
    ----------
    alpha, beta : (S, R) ndarray
        Coefficients of ``x = λ̇²`` and ``u = λ̈`` of R rows at S stages, rad.
    a_max : float
        rad/s².

    Returns
    -------
    m, half : (S, R) ndarray
    x_cap : (S,) ndarray
        Largest ``x`` at which the rows admit a common ``u``, 1/s².
    """
    ab = np.abs(beta)
    zero = ab < _TINY_SLOPE
    bf = np.where(zero, _TINY_SLOPE, ab)
    sgn = np.where(beta < 0.0, -1.0, 1.0)
    m = -alpha / (sgn * bf)
    half = a_max / bf
    dm = m[:, :, None] - m[:, None, :]
    width = half[:, :, None] + half[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        pair = np.where(dm > 0.0, width / dm, np.inf)
    x_cap = pair.reshape(m.shape[0], -1).min(axis=1)
    with np.errstate(divide="ignore", over="ignore"):
        lone = np.where(zero & (np.abs(alpha) > 0.0), a_max / np.abs(alpha), np.inf)
    return m, half, np.minimum(x_cap, lone.min(axis=1))


def time_optimal_profile(
    s_prime: np.ndarray,
    s_second: np.ndarray,
    lam_grid: np.ndarray,
    omega_max: float,
    a_max: float,
    lamdot_start: float = 0.0,
    lamdot_end: float = 0.0,
) -> Profile:
    """Fastest timing law ``λ(t)`` along a fixed path under rate and acceleration limits.

    The TOPP of docs/theory.md §11 solved by reachability analysis (TOPP-RA). With
    ``x = λ̇²`` and ``u = λ̈``, ``u_k`` constant on segment ``k`` so that
    ``x_{k+1} = x_k + 2 u_k Δλ_k``, every wheel must satisfy

    * ``|s_i'(λ_k)| sqrt(x_k) <= omega_max`` at every grid point (the velocity limit
      curve), and
    * ``|s_i''(λ_k) x_k + s_i'(λ_k) u_k| <= a_max`` and
      ``|s_i''(λ_{k+1}) x_{k+1} + s_i'(λ_{k+1}) u_k| <= a_max``: the acceleration
      limit at both ends of each segment (first-order interpolation; the second
      is again linear in ``(x_k, u_k)``, with ``beta = s_i' + 2Δλ s_i''``).

    Each of these 2N rows ``|alpha x + beta u| <= a_max`` reads
    ``u ∈ [m x - a_max/|beta|, m x + a_max/|beta|]`` with ``m = -alpha/beta``; a row
    with ``beta = 0`` bounds ``x`` alone (:func:`_acceleration_rows`).

    1. The largest admissible ``x`` at each stage (velocity and acceleration limit
       curves; the rows admit a common ``u`` iff for every pair ``i, j``
       ``(m_i - m_j) x <= a_max (1/|beta_i| + 1/|beta_j|)``).
    2. Backward pass from ``x_K = lamdot_end²``: the controllable set
       ``K_k = {x : ∃u admissible, x + 2Δu ∈ K_{k+1}}``, an interval since every
       constraint is linear in ``x``.
    3. Forward pass from ``x_0 = lamdot_start²``: the largest admissible ``u`` that
       keeps ``x_{k+1}`` in ``K_{k+1}``. This is the classic maximum-acceleration
       forward / maximum-deceleration backward integration, taking the minimum.

    Vectorised over wheels; one short Python loop per pass.

    Parameters
    ----------
    s_prime : (K+1, N) or (K+1,) ndarray
        ``ds_i/dλ`` at the grid points, rad (per unit λ).
    s_second : (K+1, N) or (K+1,) ndarray
        ``d²s_i/dλ²`` at the grid points, rad.
    lam_grid : (K+1,) ndarray
        Increasing grid of path parameters, usually ``linspace(0, 1, K+1)``.
    omega_max : float
        Steering rate limit, rad/s (apply any safety margin before calling).
    a_max : float
        Steering acceleration limit, rad/s².
    lamdot_start, lamdot_end : float
        Path speed at the start and at the end, 1/s, ``>= 0``.

    Returns
    -------
    Profile
        With ``start_clamped`` set (and ``lamdot[0]`` lowered or raised into the
        controllable set) when the path cannot be followed from ``lamdot_start``, and
        ``feasible = False`` when some controllable set was empty; the profile then
        takes the least violating action and the caller should not trust it.
    """
    lam = np.asarray(lam_grid, dtype=float)
    sp = np.asarray(s_prime, dtype=float)
    ss = np.asarray(s_second, dtype=float)
    if sp.ndim == 1:
        sp = sp[:, None]
        ss = ss[:, None]
    if lam.ndim != 1 or lam.size < 2 or sp.shape[0] != lam.size or ss.shape != sp.shape:
        raise ValueError("s_prime, s_second must be (K+1, N) and lam_grid (K+1,), K >= 1")
    delta = np.diff(lam)
    if np.any(delta <= 0.0):
        raise ValueError("lam_grid must increase strictly")
    if omega_max <= 0.0 or a_max <= 0.0:
        raise ValueError("omega_max and a_max must be positive")
    K = lam.size - 1

    two_d = 2.0 * delta  # (K,)

    # 1. Velocity and acceleration limit curves. Segment k holds u constant, and the
    # acceleration limit is imposed at both of its ends (first-order interpolation,
    # as in TOPP-RA): at λ_{k+1} it reads |s'' (x_k + 2Δu) + s' u| <= A, which is
    # again linear in (x_k, u). So stage k has 2N rows |alpha x + beta u| <= A.
    alpha = np.concatenate([ss[:-1], ss[1:]], axis=1)  # (K, 2N)
    beta = np.concatenate([sp[:-1], sp[1:] + two_d[:, None] * ss[1:]], axis=1)
    m, half, x_acc = _acceleration_rows(alpha, beta, a_max)
    _, _, x_acc_end = _acceleration_rows(ss[-1:], sp[-1:], a_max)
    peak = np.abs(sp).max(axis=1)
    with np.errstate(divide="ignore"):
        x_max = np.where(peak > 0.0, (omega_max / np.maximum(peak, 1e-300)) ** 2, np.inf)
    x_max = np.minimum(x_max, np.concatenate([x_acc, x_acc_end]))

    # 2. Backward pass: controllable sets.
    c = 1.0 + two_d[:, None] * m  # x_{k+1} = c x + 2Δ(u - m x), (K, 2N)
    c = np.where(np.abs(c) < 1e-15, 1e-15, c)
    ic = 1.0 / c
    w = two_d[:, None] * half
    x_lo = np.zeros(K + 1)
    x_hi = np.zeros(K + 1)
    feasible = True
    x_end = float(lamdot_end) ** 2
    end_clamped = x_end > x_max[K] * (1.0 + 1e-9)
    x_end = min(x_end, float(x_max[K]))
    x_lo[K] = x_hi[K] = x_end
    lo, hi = x_end, x_end
    # Plain Python floats: N is small, and per-element numpy calls would dominate.
    w_rows, ic_rows, xm = w.tolist(), ic.tolist(), x_max.tolist()
    for k in range(K - 1, -1, -1):
        new_lo, new_hi = 0.0, xm[k]
        for wi, ci in zip(w_rows[k], ic_rows[k], strict=True):
            a = (lo - wi) * ci
            b = (hi + wi) * ci
            if ci < 0.0:
                a, b = b, a
            if a > new_lo:
                new_lo = a
            if b < new_hi:
                new_hi = b
        if new_lo > new_hi:
            if new_lo > new_hi + _SET_TOL * max(1.0, abs(new_hi)) + 1e-300:
                feasible = False
            new_lo = new_hi = max(0.0, min(new_lo, new_hi))
        lo, hi = new_lo, new_hi
        x_lo[k], x_hi[k] = lo, hi

    # 3. Forward pass: greedy maximal acceleration.
    x = np.empty(K + 1)
    x0 = float(lamdot_start) ** 2
    tol0 = 1e-9 * max(x_hi[0], 1e-12)
    start_clamped = x0 > x_hi[0] + tol0 or x0 < x_lo[0] - tol0
    x[0] = min(max(x0, x_lo[0]), x_hi[0])
    top_rows, cap_rows = m.tolist(), half.tolist()
    lo_l, hi_l, two_l = x_lo.tolist(), x_hi.tolist(), two_d.tolist()
    xk = float(x[0])
    for k in range(K):
        u = (hi_l[k + 1] - xk) / two_l[k]
        for mi, hi_i in zip(top_rows[k], cap_rows[k], strict=True):
            ui = mi * xk + hi_i
            if ui < u:
                u = ui
        u = max(u, (lo_l[k + 1] - xk) / two_l[k])  # only binds when infeasible
        xk = max(0.0, xk + two_l[k] * u)
        x[k + 1] = xk
    x[K] = x_end
    lamdot = np.sqrt(x)
    lamddot = (x[1:] - x[:-1]) / two_d
    speed_sum = lamdot[:-1] + lamdot[1:]
    with np.errstate(divide="ignore"):
        dt = np.where(speed_sum > 0.0, two_d / np.maximum(speed_sum, 1e-300), np.inf)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    total = float(t[-1])
    if not math.isfinite(total):
        feasible = False
    return Profile(
        lam=lam.copy(),
        lamdot=lamdot,
        lamddot=lamddot,
        t=t,
        total_time=total,
        x_lo=x_lo,
        x_hi=x_hi,
        feasible=feasible,
        start_clamped=bool(start_clamped),
        end_clamped=bool(end_clamped),
    )


# ---------------------------------------------------------------------------
# Paths in the chart (docs/theory.md §2)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class BezierPath:
    """A cubic Bézier curve ``q(λ)``, ``λ ∈ [0, 1]``, in a chart (docs/theory.md §2).

    Attributes
    ----------
    control : (4, 2) ndarray
        Control points ``P0..P3`` in chart units (m for ``cartesian``, rad for
        ``unisphere``). ``q(0) = P0``, ``q(1) = P3``, ``q'(0) = 3 (P1 - P0)``.
    """

    control: np.ndarray

    @property
    def start(self) -> np.ndarray:
        return self.control[0].copy()

    @property
    def end(self) -> np.ndarray:
        return self.control[3].copy()

    def point(self, lam: np.ndarray | float) -> np.ndarray:
        """``q(λ)``, shape (M, 2)."""
        t = np.atleast_1d(np.asarray(lam, float))[:, None]
        P0, P1, P2, P3 = self.control
        s = 1.0 - t
        return s**3 * P0 + 3.0 * s * s * t * P1 + 3.0 * s * t * t * P2 + t**3 * P3

    def derivative(self, lam: np.ndarray | float) -> np.ndarray:
        """``dq/dλ``, shape (M, 2), chart units."""
        t = np.atleast_1d(np.asarray(lam, float))[:, None]
        P0, P1, P2, P3 = self.control
        s = 1.0 - t
        return 3.0 * (s * s * (P1 - P0) + 2.0 * s * t * (P2 - P1) + t * t * (P3 - P2))

    def second_derivative(self, lam: np.ndarray | float) -> np.ndarray:
        """``d²q/dλ²``, shape (M, 2), chart units."""
        t = np.atleast_1d(np.asarray(lam, float))[:, None]
        P0, P1, P2, P3 = self.control
        return 6.0 * ((1.0 - t) * (P2 - 2.0 * P1 + P0) + t * (P3 - 2.0 * P2 + P1))


def straight_path(q0: np.ndarray, q1: np.ndarray) -> BezierPath:
    """The straight chart path ``q0 + λ (q1 - q0)`` (a Bézier with evenly spaced points).

    Parameters
    ----------
    q0, q1 : (2,) array_like
        Start and end chart points. For the unisphere, ``q1`` should be the target's
        representative nearest ``q0`` (:func:`target_point`, docs/theory.md §2).

    Returns
    -------
    BezierPath
        ``q'(λ) = q1 - q0`` and ``q''(λ) = 0`` exactly.
    """
    q0 = np.asarray(q0, float)
    q1 = np.asarray(q1, float)
    d = q1 - q0
    return BezierPath(np.stack([q0, q0 + d / 3.0, q0 + 2.0 * d / 3.0, q1]))


def target_point(n: np.ndarray, chart: str, q0: np.ndarray) -> np.ndarray:
    """Chart point of the target ICR ``n`` nearest the start ``q0`` (docs/theory.md §2)."""
    return kin.q_from_n(n, chart, near=q0)


@dataclass(frozen=True)
class PathSamples:
    """Steering angles and their path derivatives along a path (docs/theory.md §3).

    Attributes
    ----------
    lam : (M,) ndarray
        Path parameters.
    q : (M, 2) ndarray
        Chart points.
    s, s_prime, s_second : (M, N) ndarray
        ``s_i(q(λ))`` (eq. 1-2), ``ds_i/dλ = J_i q'`` and
        ``d²s_i/dλ² = q'ᵀ ∇²s_i q' + J_i q''`` (eq. 3-4 with ``v = q'``,
        ``a = q''``), rad.
    U, W : (M, N) ndarray
        The axis terms of docs/theory.md §1 with the chart's unit ``n``.
    nz : (M,) ndarray
        ``n_z`` of the chart's ``n`` (1 for cartesian).
    """

    lam: np.ndarray
    q: np.ndarray
    s: np.ndarray
    s_prime: np.ndarray
    s_second: np.ndarray
    U: np.ndarray
    W: np.ndarray
    nz: np.ndarray


def angle_derivatives(
    positions: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, chart: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Steering angles and their derivatives along a chart curve, vectorised.

    docs/theory.md §3 with ``v = dq`` and ``a = ddq``: ``s' = J v`` and
    ``s'' = J a + g(q, v)``, ``g_i = (U vᵀ∇²W v - W vᵀ∇²U v)/r2
    - 2 (U Ẇ - W U̇)(U U̇ + W Ẇ)/r2²``.

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    q, dq, ddq : (M, 2) ndarray
        Chart points and their first and second derivatives along the curve.
    chart : str
        ``"cartesian"`` or ``"unisphere"``.

    Returns
    -------
    s, s_prime, s_second : (M, N) ndarray
        rad, rad per unit of the curve parameter, and per unit squared.
    U, W : (M, N) ndarray
    nz : (M,) ndarray
    """
    q = np.asarray(q, float).reshape(-1, 2)
    v = np.asarray(dq, float).reshape(-1, 2)
    a = np.asarray(ddq, float).reshape(-1, 2)
    wx = positions[None, :, 0]
    wy = positions[None, :, 1]
    if chart == kin.CARTESIAN:
        U = q[:, 0:1] - wx
        W = q[:, 1:2] - wy
        Ud = np.broadcast_to(v[:, 0:1], U.shape)
        Wd = np.broadcast_to(v[:, 1:2], W.shape)
        Ua = a[:, 0:1]
        Wa = a[:, 1:2]
        vHU = vHW = 0.0
        nz = np.ones(q.shape[0])
    elif chart == kin.UNISPHERE:
        phi, theta = q[:, 0:1], q[:, 1:2]
        sp, cp = np.sin(phi), np.cos(phi)
        st, ct = np.sin(theta), np.cos(theta)
        U = ct * sp - wx * cp
        W = st * sp - wy * cp
        dU0, dU1 = ct * cp + wx * sp, -st * sp
        dW0, dW1 = st * cp + wy * sp, ct * sp
        v0, v1 = v[:, 0:1], v[:, 1:2]
        Ud = dU0 * v0 + dU1 * v1
        Wd = dW0 * v0 + dW1 * v1
        Ua = dU0 * a[:, 0:1] + dU1 * a[:, 1:2]
        Wa = dW0 * a[:, 0:1] + dW1 * a[:, 1:2]
        vHU = -U * v0 * v0 - 2.0 * st * cp * v0 * v1 - ct * sp * v1 * v1
        vHW = -W * v0 * v0 + 2.0 * ct * cp * v0 * v1 - st * sp * v1 * v1
        nz = cp[:, 0]
    else:
        raise ValueError(f"unknown chart {chart!r}")
    r2 = U * U + W * W
    cross = U * Wd - W * Ud
    s = kin.angles_from_UW(U, W)
    with np.errstate(divide="ignore", invalid="ignore"):  # NaN on a wheel itself
        s_prime = cross / r2
        s_second = (U * Wa - W * Ua + U * vHW - W * vHU) / r2 - 2.0 * cross * (U * Ud + W * Wd) / (
            r2 * r2
        )
    return s, s_prime, s_second, U, W, nz


def sample_path(positions: np.ndarray, path: BezierPath, lam: np.ndarray, chart: str):
    """Angles and derivatives along ``path`` at ``lam`` (:class:`PathSamples`)."""
    lam = np.asarray(lam, float)
    q = path.point(lam)
    s, s1, s2, U, W, nz = angle_derivatives(
        positions, q, path.derivative(lam), path.second_derivative(lam), chart
    )
    return PathSamples(lam, q, s, s1, s2, U, W, nz)


def path_problem(
    samples: PathSamples,
    limits: SteeringLimits,
    chart: str,
    wheel_margin: float = kin.WHEEL_CLEARANCE,
    pole_margin: float = 0.05,
    reference: np.ndarray | None = None,
) -> str | None:
    """Why a sampled path is not allowed, or ``None`` (docs/theory.md §1-2).

    A path is refused when, at any sample,

    * a wheel angle leaves ``[min_angle, max_angle]``;
    * some ``W_i`` changes sign: the ICR crosses wheel i's frontier, and the wheel
      would pass its ±90° stop (in point-turn mode this keeps the ICR inside the
      strip between the wheel rows);
    * the ICR comes within ``wheel_margin`` of a wheel, where that wheel's angle
      turns arbitrarily fast (undefined on the wheel itself);
    * (unisphere) ``phi`` comes within ``pole_margin`` of the chart's poles.

    Parameters
    ----------
    samples : PathSamples
    limits : SteeringLimits
    chart : str
    wheel_margin : float
        m.
    pole_margin : float
        rad.
    reference : (N,) ndarray, optional
        The wheels' angles at the start, rad: each wheel's angle is followed
        continuously from it (``kinematics.continuous_angles``), so a wheel on a stop may
        leave it only on its own side. Without it, any representative in range is
        accepted.
    """
    U, W, nz, s = samples.U, samples.W, samples.nz, samples.s
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(samples.s_second))):
        return "the path is degenerate (non-finite angles)"
    if chart == kin.UNISPHERE:
        phi = samples.q[:, 0]
        if np.any(phi < pole_margin) or np.any(phi > math.pi - pole_margin):
            return "the path passes the unisphere chart's pole (the rover centre)"
    dist = np.hypot(U, W)
    near = dist < wheel_margin * np.abs(nz)[:, None]
    if np.any(near):
        i = int(np.flatnonzero(np.any(near, axis=0))[0])
        return f"the ICR passes within {wheel_margin:g} m of wheel {i}"
    sign = np.where(np.abs(W) < 1e-12, 0.0, np.sign(W))
    for i in range(W.shape[1]):
        nzs = sign[:, i][sign[:, i] != 0.0]
        if nzs.size and np.any(nzs != nzs[0]):
            return f"the path crosses the frontier of wheel {i}"
    if reference is None:
        bad = ~kin.axis_in_range(s, limits)
    else:
        s = kin.continuous_angles(U, W, reference)
        bad = (s < limits.min_angle - 1e-9) | (s > limits.max_angle + 1e-9)
    if np.any(bad):
        return f"the path takes wheel {int(np.flatnonzero(np.any(bad, axis=0))[0])} out of range"
    return None


# ---------------------------------------------------------------------------
# Planning a transition
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TOOptions:
    """Options of the time-optimal controller.

    Attributes
    ----------
    rate_margin : float
        Fraction of ``Omega_max`` held in reserve by the plan.
    accel_margin : float
        Fraction of ``A_max`` held in reserve by the plan. Eq. 9 tracks a planned
        angle with a ramp-then-hold profile, whose end speed lags a smoothly
        accelerating plan; the reserve lets the drive absorb that lag and the
        segment-wise constant ``λ̈`` of the timing law between grid points.
    grid : int
        Segments of the final timing-law grid.
    coarse_grid : int
        Segments of the grid used while optimising the path.
    optimise : bool
        Try the optimised Bézier path as well as the straight one.
    max_evaluations : int
        Budget of TOPP evaluations of the Nelder–Mead path optimisation.
    wheel_margin : float
        Closest approach of the ICR to a wheel, m.
    pole_margin : float
        Closest approach of the unisphere chart's ``phi`` to 0 or pi, rad.
    drift_angle : float
        Replan from ``TimeOptimalController.estimate`` when it implies wheel angles
        farther than this from the plan's, rad.
    drift_rate : float
        ... or wheel rates farther than this from the plan's, rad/s.
    drift_interval : float
        Least time between two drift-triggered replans, s.
    min_speed_ratio : float
        Smallest ``min |q'| / max |q'|`` of an accepted path (no cusps).
    estimator : bool
        Track the ICR with the EKF of paper §III (``tracking.IcrTracker``) and close
        the loop through it: every period the commanded ICR is the plan's, moved by
        the estimated deviation from the plan decayed with ``K_v`` (and the drift
        replans start from it). ``False``: the plan alone, each drive closing its
        loop on its own measured angle.
    fault_detection : bool
        Deactivate a wheel whose angle persistently disagrees with the prediction,
        and let it back when it agrees again (needs the estimator).
    """

    rate_margin: float = 0.05
    accel_margin: float = 0.1
    grid: int = 400
    coarse_grid: int = 60
    optimise: bool = True
    max_evaluations: int = 150
    wheel_margin: float = kin.WHEEL_CLEARANCE
    pole_margin: float = 0.05
    drift_angle: float = math.radians(1.0)
    drift_rate: float = 0.02
    drift_interval: float = 1.0
    min_speed_ratio: float = 0.1
    estimator: bool = True
    fault_detection: bool = True

    def __post_init__(self) -> None:
        for name in ("rate_margin", "accel_margin"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"{name} must lie in [0, 1), got {v!r}")
        if self.grid < 2 or self.coarse_grid < 2:
            raise ValueError("grid and coarse_grid must be >= 2")
        if self.max_evaluations < 0:
            raise ValueError("max_evaluations must be >= 0")


@dataclass(frozen=True)
class Leg:
    """One piece of a plan: a chart path and its timing law.

    Attributes
    ----------
    path : BezierPath
    profile : Profile
    """

    path: BezierPath
    profile: Profile

    @property
    def duration(self) -> float:
        """s."""
        return self.profile.total_time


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


def _hold_plan(chart: str, q: np.ndarray) -> Plan:
    return Plan(chart, (), "hold", np.asarray(q, float).copy())


def _limits_for_plan(limits: SteeringLimits, options: TOOptions) -> tuple[float, float]:
    return (
        (1.0 - options.rate_margin) * limits.max_rate,
        (1.0 - options.accel_margin) * limits.max_accel,
    )


def adapted_grid(
    positions: np.ndarray, path: BezierPath, chart: str, segments: int, oversample: int = 4
) -> np.ndarray:
    """Grid of path parameters spaced evenly in wheel motion rather than in ``λ``.

    A Bézier's parameter speed varies along the curve, and the wheel rates vary much
    more (a wheel near the ICR turns fast). The timing law only enforces the limits
    at grid points, so the grid is spaced evenly in the weighted arc length
    ``∫ (max_i |s_i'(λ)| + w̄/4) dλ``, where ``w̄`` is the mean of the first term:
    dense where some wheel turns fast, never empty where none does.

    Parameters
    ----------
    positions : (N, 2) ndarray
    path : BezierPath
    chart : str
    segments : int
        Segments of the returned grid.
    oversample : int
        Dense samples per segment used to measure the arc length.

    Returns
    -------
    (segments + 1,) ndarray
        Strictly increasing, from 0 to 1.
    """
    dense = np.linspace(0.0, 1.0, oversample * segments + 1)
    _, s1, _, _, _, _ = angle_derivatives(
        positions, path.point(dense), path.derivative(dense), path.second_derivative(dense), chart
    )
    rate = np.max(np.abs(s1), axis=1)
    if not np.all(np.isfinite(rate)) or float(np.mean(rate)) <= 0.0:
        return np.linspace(0.0, 1.0, segments + 1)
    rate = rate + 0.25 * float(np.mean(rate))
    length = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(dense))])
    grid = np.interp(np.linspace(0.0, length[-1], segments + 1), length, dense)
    grid[0], grid[-1] = 0.0, 1.0
    if np.any(np.diff(grid) <= 0.0):
        return np.linspace(0.0, 1.0, segments + 1)
    return grid


def evaluate_path(
    positions: np.ndarray,
    limits: SteeringLimits,
    chart: str,
    path: BezierPath,
    lamdot_start: float,
    segments: int,
    options: TOOptions,
    rate_tolerance: float = 0.0,
    reference: np.ndarray | None = None,
) -> tuple[Profile | None, str | None, PathSamples]:
    """Feasibility check and timing law of one path on an :func:`adapted_grid`.

    Besides :func:`path_problem`, a path whose parameter speed ``|q'(λ)|`` drops
    below ``options.min_speed_ratio`` of its largest value is refused: near such a
    cusp the wheels reverse within a few grid points, and the limits hold only at
    the grid points.

    Parameters
    ----------
    positions : (N, 2) ndarray
    limits : SteeringLimits
        The actuator's limits (the margins of ``options`` are applied here).
    chart : str
    path : BezierPath
    lamdot_start : float
        Path speed at the start, 1/s.
    segments : int
        Grid segments.
    options : TOOptions
    rate_tolerance : float
        A start speed above the first controllable set is accepted (and clamped)
        when the wheel-rate jump it causes is at most this, rad/s: a moving start
        taken between the grid points of the previous plan may sit a hair above the
        velocity limit.
    reference : (N,) ndarray, optional
        The wheels' angles at the start, for :func:`path_problem`.

    Returns
    -------
    profile : Profile or None
        ``None`` when the path is refused.
    problem : str or None
    samples : PathSamples
    """
    lam = adapted_grid(positions, path, chart, segments)
    samples = sample_path(positions, path, lam, chart)
    problem = path_problem(
        samples, limits, chart, options.wheel_margin, options.pole_margin, reference
    )
    if problem is None:
        speed = np.hypot(*path.derivative(np.linspace(0.0, 1.0, 4 * segments + 1)).T)
        if float(np.min(speed)) < options.min_speed_ratio * float(np.max(speed)):
            problem = "the path has a cusp (its parameter speed nearly vanishes)"
    if problem is not None:
        return None, problem, samples
    om, acc = _limits_for_plan(limits, options)
    profile = time_optimal_profile(
        samples.s_prime, samples.s_second, lam, om, acc, lamdot_start=lamdot_start
    )
    if not profile.feasible:
        return profile, "no timing law meets the limits along this path", samples
    if profile.start_clamped:
        jump = abs(lamdot_start - profile.lamdot[0]) * float(np.max(np.abs(samples.s_prime[0])))
        if jump > rate_tolerance:
            return profile, "the path cannot be followed from the current speed", samples
    return profile, None, samples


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


def _frame(q0: np.ndarray, q1: np.ndarray, qdot0: np.ndarray) -> tuple[float, np.ndarray]:
    d = q1 - q0
    D = float(np.hypot(*d))
    speed = float(np.hypot(*qdot0))
    if D > 1e-9:
        return D, d / D
    if speed > 0.0:
        return max(5.0 * speed, 1e-3), qdot0 / speed
    return 1e-3, np.array([1.0, 0.0])


def _bezier_from_params(
    z: np.ndarray, q0: np.ndarray, q1: np.ndarray, qdot0: np.ndarray, moving: bool
) -> tuple[BezierPath, float]:
    """Control points from the optimiser's parameters; returns the path and ``λ̇(0)``.

    At rest ``z = (a1, b1, a2, b2)``: ``P1 = q0 + D((1/3 + a1) e + b1 e⊥)``,
    ``P2 = q0 + D((2/3 + a2) e + b2 e⊥)`` with ``e`` the unit chord and ``D`` its length;
    ``z = 0`` is the straight path. Moving, ``z = (r, a2, b2)``: ``P1 = q0 + ρ D v̂``
    with ``ρ = exp(r)/3`` and ``v̂`` the start velocity's direction, so the start
    tangent matches the current ICR velocity and ``λ̇(0) = |q̇0| / (3 ρ D)``.
    """
    D, e = _frame(q0, q1, qdot0)
    ep = np.array([-e[1], e[0]])
    if moving:
        r, a2, b2 = z
        speed = float(np.hypot(*qdot0))
        rho = math.exp(float(np.clip(r, -8.0, 8.0))) / 3.0
        P1 = q0 + rho * D * qdot0 / speed
        P2 = q0 + D * ((2.0 / 3.0 + a2) * e + b2 * ep)
        lamdot0 = speed / (3.0 * rho * D)
    else:
        a1, b1, a2, b2 = z
        P1 = q0 + D * ((1.0 / 3.0 + a1) * e + b1 * ep)
        P2 = q0 + D * ((2.0 / 3.0 + a2) * e + b2 * ep)
        lamdot0 = 0.0
    return BezierPath(np.stack([q0, P1, P2, q1])), lamdot0


def optimise_path(
    positions: np.ndarray,
    limits: SteeringLimits,
    chart: str,
    q0: np.ndarray,
    qdot0: np.ndarray,
    q1: np.ndarray,
    options: TOOptions,
    rate_tolerance: float = 0.0,
    reference: np.ndarray | None = None,
) -> tuple[BezierPath, float, float, int]:
    """Cubic Bézier from ``q0`` to ``q1`` that minimises the TOPP time (coarse grid).

    Nelder–Mead (scipy, imported here) over the free control points of
    :func:`_bezier_from_params`, at most ``options.max_evaluations`` TOPP
    evaluations on ``options.coarse_grid`` segments, starting from the straight path
    (at rest) or the straight-ish Bézier tangent to the start velocity (moving).
    Refused paths cost ``1e6`` s. ``rate_tolerance`` (rad/s) and ``reference`` (the
    wheels' start angles) are passed to :func:`evaluate_path`.

    Returns
    -------
    path : BezierPath
    lamdot0 : float
        Its start path speed, 1/s.
    time : float
        Its coarse-grid TOPP time, s (``inf`` if nothing feasible was found).
    evaluations : int
    """
    from scipy.optimize import minimize

    speed = float(np.hypot(*qdot0))
    moving = speed > 1e-12
    penalty = 1e6
    count = [0]
    best = [None, 0.0, math.inf]

    def cost(z: np.ndarray) -> float:
        count[0] += 1
        path, lamdot0 = _bezier_from_params(z, q0, q1, qdot0, moving)
        profile, problem, _ = evaluate_path(
            positions,
            limits,
            chart,
            path,
            lamdot0,
            options.coarse_grid,
            options,
            rate_tolerance,
            reference,
        )
        if problem is not None or profile is None:
            return penalty
        if profile.total_time < best[2]:
            best[:] = [path, lamdot0, profile.total_time]
        return profile.total_time

    if moving:
        # The first control leg sets λ̇(0): too short and the timing law cannot
        # follow the start speed. Seed it from the chart distance of a linear stop
        # (and from the chord), keep the best seed.
        _, acc = _limits_for_plan(limits, options)
        rate = float(np.max(np.abs(kin.jacobian(positions, q0, chart) @ qdot0)))
        D, _ = _frame(q0, q1, qdot0)
        r_stop = math.log(max(3.0 * 0.5 * speed * rate / acc / D, 1e-6))
        seeds = [0.0] + [r_stop + math.log(f) for f in (1.0, 1.5, 2.25, 0.7, 3.4, 5.0)]
        scored = []
        for r in seeds:
            z = np.array([r, 0.0, 0.0])
            scored.append((cost(z), r))
        z0 = np.array([min(scored)[1], 0.0, 0.0])
    else:
        z0 = np.zeros(4)
        cost(z0)
    budget = options.max_evaluations - count[0]
    if budget > z0.size + 1:
        simplex = np.vstack([z0, z0 + 0.15 * np.eye(z0.size)])
        minimize(
            cost,
            z0,
            method="Nelder-Mead",
            options={
                "maxfev": budget,
                "initial_simplex": simplex,
                "xatol": 1e-3,
                "fatol": 1e-3,
            },
        )
    path, lamdot0, t = best
    if path is None:
        path, lamdot0 = _bezier_from_params(z0, q0, q1, qdot0, moving)
    return path, lamdot0, t, count[0]


def brake_leg(
    positions: np.ndarray,
    limits: SteeringLimits,
    chart: str,
    q0: np.ndarray,
    qdot0: np.ndarray,
    options: TOOptions,
    rate_tolerance: float = 0.0,
    reference: np.ndarray | None = None,
) -> tuple[Leg | None, int]:
    """The shortest straight leg that brings a moving ICR to rest along its velocity.

    The path runs from ``q0`` along ``q̇0`` for a length ``L`` with start path speed
    ``λ̇(0) = |q̇0| / L``, so the wheel rates are continuous; ``L`` is the smallest
    (by bisection on the coarse grid, then 1% longer and checked on the fine grid)
    from which the timing law can stop within the limits.

    Parameters
    ----------
    positions : (N, 2) ndarray
    limits : SteeringLimits
    chart : str
    q0, qdot0 : (2,) ndarray
        Moving start, chart units and per s.
    options : TOOptions
    rate_tolerance : float
        Passed to :func:`evaluate_path`, rad/s.
    reference : (N,) ndarray, optional
        The wheels' start angles, passed to :func:`evaluate_path`.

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
    _, acc = _limits_for_plan(limits, options)
    rate = float(np.max(np.abs(kin.jacobian(positions, q0, chart) @ qdot0)))
    count = [0]

    def attempt(L: float, segments: int) -> tuple[Profile | None, BezierPath]:
        count[0] += 1
        path = straight_path(q0, q0 + L * v)
        profile, problem, _ = evaluate_path(
            positions, limits, chart, path, speed / L, segments, options, rate_tolerance, reference
        )
        return (profile if problem is None else None), path

    # Start from the chart distance of a linear stop and grow gently: a frontier may
    # lie just beyond the shortest stop.
    hi = max(0.5 * speed * rate / acc, 1e-6)
    for _ in range(25):
        if attempt(hi, options.coarse_grid)[0] is not None:
            break
        hi *= 1.2
    else:
        return None, count[0]
    lo = 0.0
    for _ in range(12):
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

    Candidates, each timed on ``options.grid`` segments:

    * ``straight``: the straight chart path. From a moving start its start speed is
      ``q̇0`` projected on the chord; the velocity across the chord is dropped, and
      the candidate is refused when that jump in wheel rates exceeds the
      acceleration reserve ``accel_margin A_max period``.
    * ``bezier``: the optimised cubic Bézier (:func:`optimise_path`), tangent to
      ``q̇0`` from a moving start.
    * ``brake+...`` (moving start only): :func:`brake_leg` to rest along ``q̇0``,
      then the best rest-to-rest plan from there. This always exists and is the
      fallback when the target lies behind the current motion.

    A candidate is refused when its path fails :func:`path_problem`, its timing law
    cannot start from the current speed, or its angles sampled at ``period`` break
    ``Omega_max T`` or ``A_max T²`` (:func:`sampled_violation`). The fastest of the
    rest wins.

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
        return _hold_plan(chart, q0)
    if not moving:
        qdot0 = np.zeros(2)
        rate0 = np.zeros_like(rate0)
    jump_tol = options.accel_margin * limits.max_accel * period
    times: dict = {}
    problems: dict = {}
    candidates: list[tuple[Plan, float]] = []
    evaluations = 0

    def add(kind: str, legs: tuple[Leg, ...], jump: float, problem: str | None) -> None:
        ratio = math.inf
        plan = Plan(chart, legs, kind, q1)
        if legs and math.isfinite(plan.total_time):
            ratio = sampled_violation(sampled_angles(positions, plan, period), limits, period)
        if problem is None and jump > jump_tol:
            problem = f"the path drops the start velocity (rate jump {jump:.3g} rad/s)"
        if problem is None and ratio > 1.0 + 1e-9:
            problem = f"sampled at {period:g} s the plan exceeds a limit ({ratio:.3f} of it)"
        if problem is None and not legs:
            problem = "no path"
        times[kind] = plan.total_time if problem is None else math.inf
        if problem is not None:
            problems[kind] = problem
        candidates.append((Plan(chart, legs, kind, q1, problem is None, problem, jump), ratio))

    def single(kind: str, path: BezierPath, lamdot0: float, jump: float) -> None:
        profile, problem, _ = evaluate_path(
            positions, limits, chart, path, lamdot0, options.grid, options, jump_tol, reference
        )
        if profile is not None and profile.start_clamped:
            start_rate = J0 @ path.derivative(0.0)[0] * profile.lamdot[0]
            jump = max(jump, float(np.max(np.abs(rate0 - start_rate))))
        legs = (Leg(path, profile),) if profile is not None else ()
        add(kind, legs, jump, problem)

    d = q1 - q0
    D2 = float(d @ d)
    if D2 > 1e-18:
        lamdot0 = max(0.0, float(qdot0 @ d) / D2)
        jump = float(np.max(np.abs(rate0 - J0 @ d * lamdot0)))
        single("straight", straight_path(q0, q1), lamdot0, jump)
    if options.optimise or not candidates:
        bez, lamdot0, _, used = optimise_path(
            positions, limits, chart, q0, qdot0, q1, options, jump_tol, reference
        )
        evaluations += used
        single("bezier", bez, lamdot0, 0.0)
    if moving:
        brake, used = brake_leg(positions, limits, chart, q0, qdot0, options, jump_tol, reference)
        evaluations += used
        if brake is not None:
            rest = plan_transition(
                positions,
                limits,
                chart,
                brake.path.end,
                np.zeros(2),
                q1,
                options,
                period,
                _end_angles(positions, brake.path, chart, reference),
            )
            evaluations += rest.evaluations
            add("brake+" + rest.kind, (brake, *rest.legs), 0.0, rest.problem)
        else:
            problems["brake"] = "no braking leg along the current velocity is feasible"

    good = [(p, r) for p, r in candidates if p.feasible]
    if good:
        best, ratio = min(good, key=lambda c: c[0].total_time)
    else:
        timed = [(p, r) for p, r in candidates if p.legs and math.isfinite(p.total_time)]
        if not timed:
            return Plan(
                chart,
                (),
                "hold",
                q0,
                False,
                "; ".join(problems.values()) or None,
                times=times,
                problems=problems,
                evaluations=evaluations,
            )
        best, ratio = min(timed, key=lambda c: (c[0].rate_jump > jump_tol, c[1], c[0].total_time))
    return Plan(
        chart,
        best.legs,
        best.kind,
        q1,
        best.feasible,
        best.problem,
        best.rate_jump,
        times,
        problems,
        evaluations,
        ratio,
    )


def offset_step(
    offset: tuple[np.ndarray, np.ndarray],
    deviation: np.ndarray,
    J: np.ndarray,
    limits: SteeringLimits,
    options: TOOptions,
    rover: Rover,
    T: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One period of ``to``'s loop through the estimate: the offset of the commanded ICR.

    The offset ``o`` (chart units, with its rate ``ȯ``) is steered by the nested
    P-controller of eq. 8 toward ``(1 - K_v T) d``, ``d`` being the estimated
    deviation of the ICR from where the last command sent it: the command waits
    where the wheels lag (all wheels wait for a slow one) and returns to the plan as
    they catch up. Its acceleration is projected onto what half of the plan's margins
    leave to each wheel (``|J ö| <= accel_margin A_max / 2``, ``|J ȯ| <=
    rate_margin Omega_max / 2``), so plan plus offset stays within the limits.

    Parameters
    ----------
    offset : tuple of (2,) ndarray
        ``(o, ȯ)`` of the previous period.
    deviation : (2,) ndarray
        Estimate minus the last commanded chart point, chart units.
    J : (N, 2) ndarray
        Jacobian of the wheels in use at the planned point.

    Returns
    -------
    tuple of (2,) ndarray
        The new ``(o, ȯ)``.
    """
    o, v = offset
    gains = rover.controller
    target = (1.0 - gains.kv * T) * np.asarray(deviation, dtype=float)
    a_des = gains.ka * (gains.kv * (target - o) - v)
    A = 0.5 * options.accel_margin * limits.max_accel
    Om = 0.5 * options.rate_margin * limits.max_rate
    Jv = J @ v
    G = np.concatenate([J, -J, T * J, -T * J])
    h = np.concatenate([np.full(len(J), A), np.full(len(J), A), Om - Jv, Om + Jv])
    a, _ = project_to_polygon(a_des, G, h)
    v_next = v + T * a
    return o + 0.5 * T * (v + v_next), v_next


# ---------------------------------------------------------------------------
# The controller
# ---------------------------------------------------------------------------


class TimeOptimalController:
    """Time-optimal synchronized steering (``to``): TOPP along an optimised ICR path.

    On ``reset`` and on every new target the controller plans, from its current
    planned ICR state ``(q, q̇)`` (or from :attr:`estimate` when the caller set one),
    a path to the target's chart representative nearest ``q`` (docs/theory.md §2) and its
    time-optimal timing law (docs/theory.md §11, :func:`plan_transition`), with
    ``TOOptions.rate_margin`` and ``accel_margin`` held in reserve. Every period it
    then takes the planned chart point one period ahead, converts it to planned
    wheel angles (eq. 1-2) and turns them into speed commands with eq. 9
    (``actuators.ramp_command``, docs/theory.md §6) from a ``DriveObserver`` — exactly as
    SM does, so all wheels stay on the planned ICR.

    A new event mid-transition replans from the moving planned state, with no jump
    in wheel rates: the optimised Bézier starts tangent to the current ICR velocity
    with the matching path speed, or the plan first brakes to rest along it (a
    reversal) and then sets off (:func:`plan_transition`).

    The command's ``infeasible`` flag is set on every period spent on a plan that
    breaks a limit (no feasible candidate was found, e.g. an unreachable target);
    ``plans`` keeps every plan made since ``reset``, for inspection.

    **Estimate feedback.** Set :attr:`estimate` (a ``ChartState`` in this
    controller's chart, e.g. from ``IcrEKF``) before calling :meth:`step` or
    :meth:`set_target`. A pending replan (new target) then starts from it instead of
    the internal plan; and during a transition, when the wheel angles it implies
    differ from the plan's by more than ``TOOptions.drift_angle`` or its wheel rates
    by more than ``drift_rate`` (and at least ``drift_interval`` s have passed since
    the last drift replan), the controller replans from it. The estimate is
    consumed by each :meth:`step` (reset to ``None``), so a caller that has one sets
    it every period.

    Parameters
    ----------
    rover : Rover
    mode : str
        ``"point_turn"`` or ``"ackermann"``.
    options : TOOptions, optional
    """

    name = "to"

    def __init__(self, rover: Rover, mode: str, options: TOOptions | None = None) -> None:
        self.rover = rover
        self.mode = mode
        self.options = options or TOOptions()
        self.chart = kin.chart_for_mode(mode)
        self.positions = rover.positions
        self.limits = rover.steering
        self.T = rover.controller.T
        self.active = np.ones(rover.n_wheels, dtype=bool)
        self.state: ChartState | None = None
        self.target: Target | None = None
        self.estimate: ChartState | None = None
        self.observer: DriveObserver | None = None
        self.plan: Plan | None = None
        self.plans: list[Plan] = []
        self._clock = 0.0
        self._pending = False
        self._since_drift = math.inf
        self.route = kin.ROUTE_NEAREST
        self._offset = (np.zeros(2), np.zeros(2))

    # -- interface ---------------------------------------------------------
    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        """Start at rest at ``initial_angles`` (N,) rad and head for ``target``."""
        initial_angles = np.asarray(initial_angles, float)
        q = kin.q_from_n(target.n, self.chart)
        if (
            np.max(
                np.abs(
                    kin.wrap_axis(
                        kin.steering_angles(self.positions, q, self.chart) - initial_angles
                    )
                )
            )
            > 1e-6
        ):
            try:
                n0 = kin.fit_icr(self.positions, initial_angles)
                q = kin.q_from_n(n0, self.chart, near=q)
            except ValueError:
                pass
        self.state = ChartState(self.chart, q, np.zeros(2))
        self.observer, self.tracker = loop_estimators(
            self.rover,
            self.chart,
            initial_angles,
            q,
            self.options.estimator,
            self.options.fault_detection,
        )
        if self.tracker is not None:
            self.active = self.tracker.active
        self.plan = _hold_plan(self.chart, q)
        self._clock = 0.0
        self._offset = (np.zeros(2), np.zeros(2))
        self._commanded = q
        self._sent = self.state
        self.plans = []
        self.set_target(target)

    def set_target(self, target: Target) -> None:
        """A new event: replan toward ``target`` at the next :meth:`step`."""
        self.target = target
        self._pending = True

    def step(self, measurement: Measurement) -> Command:
        """Replan if needed, then command the planned angles one period ahead."""
        angle_now = self.observer.update(measurement.angle)
        track = None
        if self.tracker is not None:
            track = self.tracker.update(measurement.angle, measurement.rate, self.state.q)
            if track is None:
                return self._hold(self.tracker.status)
            self.estimate = self._rest_snapped(track.x)
            if track.detections or track.reactivations:
                # The wheel set changed: replan from the estimate with the wheels in use.
                self._pending = True
        estimate, self.estimate = self.estimate, None
        self._since_drift += self.T
        if self._pending:
            # A new target replans from the plan the drives are executing, which is
            # ramp-consistent; the estimate takes over only when it has drifted from
            # it (the EKF's lag of a period would otherwise read as a speed jump).
            drifted = estimate is not None and self._drifted(estimate)
            self._replan(estimate if drifted else self.state, from_estimate=drifted)
        elif estimate is not None and self._drifted(estimate):
            if self._since_drift >= self.options.drift_interval:
                self._since_drift = 0.0
                self._replan(estimate, from_estimate=True)
        # How far the wheels are from where they were sent (the last command).
        deviation = None if track is None else estimate.q - self._commanded
        self._clock += self.T
        q, qdot = self.plan.state_at(self._clock)
        plan = ChartState(self.chart, q, qdot)
        if deviation is not None:
            # The loop through the estimate: the commanded ICR is the plan's plus an
            # offset that follows the estimated deviation from the plan.
            J = kin.jacobian(self.positions[self.active], q, self.chart)
            if np.isfinite(J).all():
                self._offset = offset_step(
                    self._offset, deviation, J, self.limits, self.options, self.rover, self.T
                )
            q, qdot = q + self._offset[0], qdot + self._offset[1]
        self._commanded = q
        self._sent = ChartState(self.chart, q, qdot)
        planned = kin.planned_angles(self.positions, q, self.chart, angle_now, self.limits)
        rate = ramp_command(planned - angle_now, self.observer.profile_rate, self.limits, self.T)
        all_active = bool(self.active.all())
        if not all_active:
            # A deactivated wheel keeps following the plan, so that one which recovers
            # can agree with the estimate again (a blocked one cannot).
            rate = np.where(self.active, rate, catch_up_command(planned - angle_now, self.limits))
        self.observer.predict(rate, None if all_active else ~self.active)
        self.state = plan
        # Every period spent on a plan that breaks a limit is flagged (docs/theory.md §4:
        # never exceed silently); a finished plan rests on its target.
        infeasible = not self.plan.feasible and self._clock <= self.plan.total_time + self.T
        if track is not None:
            obs = self.observer
            self.tracker.predict(q, qdot, obs.angle, obs.profile_rate, obs.error_variance)
        return loop_command(
            rate, planned, plan, infeasible, self.route, self.active, track, estimate
        )

    def set_limits(self, limits: SteeringLimits) -> None:
        """Plan with ``limits`` (what the slowest drive achieves): replan at the next step."""
        self.limits = limits
        self.observer.limits = limits
        self._pending = True

    def _rest_snapped(self, x: np.ndarray) -> ChartState:
        """The estimate as a chart state, its velocity zeroed when the wheels rest."""
        qdot = x[2:].copy()
        # Rounding in the filter leaves ~1e-17 velocities at rest; a replan from such
        # a "moving" state would plan a needless braking leg.
        J = kin.jacobian(self.positions, x[:2], self.chart)
        if float(np.max(np.abs(J @ qdot))) < REST_RATE:
            qdot[:] = 0.0
        return ChartState(self.chart, x[:2].copy(), qdot)

    def _hold(self, status: str) -> Command:
        """Bring the drives to rest within ``A_max`` while the tracker cannot start."""
        rate = hold_command(self.observer, self.limits, self.T)
        self.observer.predict(rate)
        return Command(
            rate=rate,
            angle=np.full(rate.shape, np.nan),
            icr=self.state.n,
            active=self.active.copy(),
            status=status,
        )

    # -- internals ---------------------------------------------------------
    def _drifted(self, estimate: ChartState) -> bool:
        P = self.positions
        s_est = kin.steering_angles(P, estimate.q, self.chart)
        # Against what was sent (the plan plus the offset that follows the estimate), so
        # that the offset's own correction does not read as drift.
        s_plan = kin.steering_angles(P, self._sent.q, self.chart)
        if float(np.max(np.abs(kin.wrap_axis(s_est - s_plan)))) > self.options.drift_angle:
            return True
        r_est = kin.jacobian(P, estimate.q, self.chart) @ estimate.qdot
        r_plan = kin.jacobian(P, self._sent.q, self.chart) @ self._sent.qdot
        return float(np.max(np.abs(r_est - r_plan))) > self.options.drift_rate

    def _replan(self, start: ChartState, from_estimate: bool = False) -> None:
        self._pending = False
        if from_estimate:
            # The new plan starts where the wheels are estimated to be, so the deviation
            # the offset was following is inside the plan now: keeping the offset would
            # count it twice (and read as drift again at once).
            self._offset = (np.zeros(2), np.zeros(2))
        q0 = np.asarray(start.q, float)
        qdot0 = np.asarray(start.qdot, float)
        P = self.positions[self.active]
        reference = self.observer.angle[self.active]
        # The run-time frontier guard: a representative reachable from the wheels'
        # current angles, or stop where the plan is.
        q1, self.route = kin.reachable_target(
            P, self.limits, self.chart, self.target.n, q0, reference
        )
        at_rest = not np.any(qdot0)
        if (
            at_rest
            and np.max(
                np.abs(
                    kin.wrap_axis(
                        kin.steering_angles(P, q0, self.chart)
                        - kin.steering_angles(P, q1, self.chart)
                    )
                )
            )
            < REST_ANGLE
        ):
            # Already there (an estimate a rounding error off the target): hold.
            self.plan = _hold_plan(self.chart, q1)
            self.plans.append(self.plan)
            self._clock = 0.0
            return
        if self.route == kin.ROUTE_HOLD:
            # Every way to the target crosses a frontier: come to rest instead.
            jump_tol = self.options.accel_margin * self.limits.max_accel * self.T
            brake, _ = brake_leg(
                P, self.limits, self.chart, q0, qdot0, self.options, jump_tol, reference
            )
            self.plan = (
                Plan(self.chart, (brake,), "brake", brake.path.end)
                if brake is not None
                else Plan(self.chart, (), "hold", q0, False, "cannot brake within the limits")
            )
        else:
            self.plan = plan_transition(
                P, self.limits, self.chart, q0, qdot0, q1, self.options, self.T, reference
            )
        self.plans.append(self.plan)
        self._clock = 0.0
