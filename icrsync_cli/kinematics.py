"""Steering kinematics of an N-wheel rover about one instantaneous centre of rotation.

Everything here follows MATH.md §1-3 and §9. The ICR is a point of the projective
plane, held as a unit 3-vector ``n`` (``n`` and ``-n`` are the same ICR). The
controller plans in one of two charts:

* ``"cartesian"`` (point-turn mode): ``q = (x, y)`` in metres, ``n ∝ (x, y, 1)``;
* ``"unisphere"`` (Ackermann mode): ``q = (phi, theta)`` in radians,
  ``n = (cos θ sin φ, sin θ sin φ, cos φ)`` (the paper's Fig. 3).

All functions are vectorised over wheels. ``positions`` is always the (N, 2) array of
wheel steering-axis positions in metres, body frame (x forward, y left).
"""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np

from .model import ACKERMANN, POINT_TURN, SteeringLimits

CARTESIAN = "cartesian"
UNISPHERE = "unisphere"
CHARTS = (CARTESIAN, UNISPHERE)

HALF_PI = 0.5 * math.pi


def chart_for_mode(mode: str) -> str:
    """Return the planning chart of a driving mode (MATH.md §2)."""
    if mode == POINT_TURN:
        return CARTESIAN
    if mode == ACKERMANN:
        return UNISPHERE
    raise ValueError(f"unknown mode {mode!r}; expected {POINT_TURN!r} or {ACKERMANN!r}")


def wrap_axis(angle: np.ndarray | float) -> np.ndarray:
    """Fold an angle difference to ``[-pi/2, pi/2)``: wheel axes are lines (MATH.md §9).

    Parameters
    ----------
    angle : array_like
        Angles in rad, any shape.

    Returns
    -------
    ndarray
        Same shape, rad.
    """
    a = np.asarray(angle, dtype=float)
    return a - math.pi * np.floor(a / math.pi + 0.5)


# ---------------------------------------------------------------------------
# The ICR as a projective point (MATH.md §1)
# ---------------------------------------------------------------------------


def icr_to_n(icr: tuple[float, float] | np.ndarray) -> np.ndarray:
    """Homogeneous unit ICR of a Cartesian ICR, which may lie at infinity.

    Parameters
    ----------
    icr : (2,) array_like
        ``(x, y)`` in metres, body frame. ``inf`` marks a point at infinity: ``(0, inf)``
        is straight ahead (wheels at 0), ``(inf, 0)`` is sideways (MATH.md §2).

    Returns
    -------
    ndarray, shape (3,)
        Unit vector ``n``, with ``n_z >= 0``.
    """
    x, y = float(icr[0]), float(icr[1])
    if math.isnan(x) or math.isnan(y):
        raise ValueError("ICR coordinates must not be NaN")
    x_inf, y_inf = math.isinf(x), math.isinf(y)
    if x_inf and y_inf:
        raise ValueError("at most one ICR coordinate may be infinite")
    if y_inf:
        return np.array([0.0, math.copysign(1.0, y), 0.0])
    if x_inf:
        return np.array([math.copysign(1.0, x), 0.0, 0.0])
    v = np.array([x, y, 1.0])
    return v / np.linalg.norm(v)


def n_to_xy(n: np.ndarray, eps: float = 1e-12) -> tuple[float | None, float | None]:
    """Cartesian ICR of a homogeneous one; ``(None, None)`` when it lies at infinity.

    Parameters
    ----------
    n : (3,) array_like
        Homogeneous ICR (any scale).
    eps : float
        ``|n_z|`` below ``eps * |n|`` counts as infinity.
    """
    n = np.asarray(n, dtype=float)
    if abs(n[2]) <= eps * np.linalg.norm(n):
        return None, None
    return float(n[0] / n[2]), float(n[1] / n[2])


def canonical_n(n: np.ndarray) -> np.ndarray:
    """Normalise ``n`` and pick the sign with ``n_z > 0`` (or the first non-zero > 0)."""
    n = np.asarray(n, dtype=float)
    n = n / np.linalg.norm(n)
    for c in (n[2], n[1], n[0]):
        if abs(c) > 1e-15:
            return n if c > 0 else -n
    return n


def n_from_q(q: np.ndarray, chart: str) -> np.ndarray:
    """Unit homogeneous ICR of a chart point (MATH.md §2).

    Parameters
    ----------
    q : (2,) array_like
        ``(x, y)`` in m for ``cartesian``; ``(phi, theta)`` in rad for ``unisphere``.
    chart : str

    Returns
    -------
    ndarray, shape (3,)
    """
    if chart == CARTESIAN:
        v = np.array([q[0], q[1], 1.0], dtype=float)
        return v / np.linalg.norm(v)
    if chart == UNISPHERE:
        phi, theta = float(q[0]), float(q[1])
        sp = math.sin(phi)
        return np.array([math.cos(theta) * sp, math.sin(theta) * sp, math.cos(phi)])
    raise ValueError(f"unknown chart {chart!r}")


def unisphere_representatives(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two unisphere charts points ``(phi, theta)`` of ``n`` and ``-n``.

    ``theta`` is in ``(-pi, pi]``; add any multiple of ``2 pi`` for the others.
    """
    n = np.asarray(n, dtype=float) / np.linalg.norm(n)
    phi = math.acos(max(-1.0, min(1.0, n[2])))
    theta = math.atan2(n[1], n[0])
    first = np.array([phi, theta])
    second = np.array([math.pi - phi, theta + math.pi])
    return first, second


def q_from_n(n: np.ndarray, chart: str, near: np.ndarray | None = None) -> np.ndarray:
    """Chart point of a homogeneous ICR.

    For the unisphere the representative nearest ``near`` is returned, among
    ``(phi, theta + 2 pi k)`` and ``(pi - phi, theta + pi + 2 pi k)`` (MATH.md §2,
    the equivalent-representative rule for targets). Without ``near`` the one with
    ``phi <= pi/2`` and ``theta`` in ``(-pi, pi]`` is returned.

    Parameters
    ----------
    n : (3,) array_like
        Homogeneous ICR.
    chart : str
    near : (2,) array_like, optional
        Current chart state, same chart.

    Returns
    -------
    ndarray, shape (2,)

    Raises
    ------
    ValueError
        For a Cartesian chart and an ICR at infinity.
    """
    n = np.asarray(n, dtype=float)
    if chart == CARTESIAN:
        x, y = n_to_xy(n)
        if x is None:
            raise ValueError("an ICR at infinity has no Cartesian chart point")
        return np.array([x, y])
    if chart != UNISPHERE:
        raise ValueError(f"unknown chart {chart!r}")
    first, second = unisphere_representatives(n)
    if near is None:
        return first if first[0] <= HALF_PI else _normalise_theta(second)
    near = np.asarray(near, dtype=float)
    best, best_d = first, math.inf
    for rep in (first, second):
        k = round((near[1] - rep[1]) / (2 * math.pi))
        cand = np.array([rep[0], rep[1] + 2 * math.pi * k])
        d = float(np.hypot(*(cand - near)))
        if d < best_d:
            best, best_d = cand, d
    return best


def _normalise_theta(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], math.atan2(math.sin(q[1]), math.cos(q[1]))])


# ---------------------------------------------------------------------------
# Steering angles (eq. 1 and eq. 2) and their derivatives (eq. 3-4)
# ---------------------------------------------------------------------------


def axis_terms(positions: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``U_i = n_x - wx_i n_z`` and ``W_i = n_y - wy_i n_z`` (MATH.md §1).

    Returns
    -------
    U, W : ndarray, shape (N,)
    """
    return n[0] - positions[:, 0] * n[2], n[1] - positions[:, 1] * n[2]


def angles_from_UW(U: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``s = -arctan(U / W)`` folded to ``(-pi/2, pi/2]``; ``W = 0`` gives ``±pi/2``."""
    s = np.arctan2(-U, W)
    s = np.where(s > HALF_PI, s - math.pi, s)
    return np.where(s <= -HALF_PI, s + math.pi, s)


def steering_angles_from_n(positions: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Steering angles that put every wheel axis through the ICR ``n`` (eq. 1-2).

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    n : (3,) ndarray
        Homogeneous ICR (any scale, either sign).

    Returns
    -------
    ndarray, shape (N,)
        Steering angles in rad, ``(-pi/2, pi/2]``, body frame.
    """
    U, W = axis_terms(positions, n)
    return angles_from_UW(U, W)


def _chart_terms(positions: np.ndarray, q: np.ndarray, chart: str):
    """U, W, their gradients (N, 2) and Hessians (N, 2, 2) in a chart (MATH.md §3)."""
    N = positions.shape[0]
    wx, wy = positions[:, 0], positions[:, 1]
    if chart == CARTESIAN:
        U = q[0] - wx
        W = q[1] - wy
        dU = np.zeros((N, 2))
        dU[:, 0] = 1.0
        dW = np.zeros((N, 2))
        dW[:, 1] = 1.0
        return U, W, dU, dW, None, None
    if chart != UNISPHERE:
        raise ValueError(f"unknown chart {chart!r}")
    phi, theta = float(q[0]), float(q[1])
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    U = ct * sp - wx * cp
    W = st * sp - wy * cp
    dU = np.empty((N, 2))
    dU[:, 0] = ct * cp + wx * sp
    dU[:, 1] = -st * sp
    dW = np.empty((N, 2))
    dW[:, 0] = st * cp + wy * sp
    dW[:, 1] = ct * sp
    hU = np.empty((N, 2, 2))
    hU[:, 0, 0] = -U
    hU[:, 0, 1] = hU[:, 1, 0] = -st * cp
    hU[:, 1, 1] = -ct * sp
    hW = np.empty((N, 2, 2))
    hW[:, 0, 0] = -W
    hW[:, 0, 1] = hW[:, 1, 0] = ct * cp
    hW[:, 1, 1] = -st * sp
    return U, W, dU, dW, hU, hW


def steering_angles(positions: np.ndarray, q: np.ndarray, chart: str) -> np.ndarray:
    """Steering angles at chart point ``q`` (eq. 1 for Cartesian, eq. 2 for unisphere).

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    q : (2,) array_like
        Chart point (m or rad).
    chart : str
        ``"cartesian"`` or ``"unisphere"``.

    Returns
    -------
    ndarray, shape (N,)
        rad, in ``(-pi/2, pi/2]``.
    """
    U, W = _chart_terms(positions, np.asarray(q, dtype=float), chart)[:2]
    return angles_from_UW(U, W)


def jacobian(positions: np.ndarray, q: np.ndarray, chart: str) -> np.ndarray:
    """Jacobian ``J = ds/dq`` of the steering angles (eq. 3, MATH.md §3).

    ``J_i = (U_i ∇W_i - W_i ∇U_i) / (U_i^2 + W_i^2)``.

    Returns
    -------
    ndarray, shape (N, 2)
        rad per chart unit (rad/m or rad/rad).
    """
    U, W, dU, dW, _, _ = _chart_terms(positions, np.asarray(q, dtype=float), chart)
    r2 = U * U + W * W
    return (U[:, None] * dW - W[:, None] * dU) / r2[:, None]


def jacobian_and_second_order(
    positions: np.ndarray, q: np.ndarray, qdot: np.ndarray, chart: str
) -> tuple[np.ndarray, np.ndarray]:
    """``J`` and the second-order term ``g`` (the paper's ``G(p, v)·v``, eq. 4).

    ``domega_i/dt = J_i · a + g_i(q, v)`` with (MATH.md §3)
    ``g_i = (U vᵀ∇²W v - W vᵀ∇²U v)/r2 - 2 (U Ẇ - W U̇)(U U̇ + W Ẇ)/r2²``.

    Parameters
    ----------
    positions : (N, 2) ndarray
    q, qdot : (2,) array_like
        Chart point and its rate (chart units, chart units per s).
    chart : str

    Returns
    -------
    J : ndarray, shape (N, 2)
    g : ndarray, shape (N,)
        rad/s^2.
    """
    q = np.asarray(q, dtype=float)
    v = np.asarray(qdot, dtype=float)
    U, W, dU, dW, hU, hW = _chart_terms(positions, q, chart)
    r2 = U * U + W * W
    J = (U[:, None] * dW - W[:, None] * dU) / r2[:, None]
    Udot = dU @ v
    Wdot = dW @ v
    g = -2.0 * (U * Wdot - W * Udot) * (U * Udot + W * Wdot) / (r2 * r2)
    if hU is not None:
        vhU = np.einsum("a,iab,b->i", v, hU, v)
        vhW = np.einsum("a,iab,b->i", v, hW, v)
        g = g + (U * vhW - W * vhU) / r2
    return J, g


def second_order(positions: np.ndarray, q: np.ndarray, qdot: np.ndarray, chart: str):
    """The second-order term ``g`` alone, shape (N,), rad/s^2 (eq. 4)."""
    return jacobian_and_second_order(positions, q, qdot, chart)[1]


def angle_hessian(positions: np.ndarray, q: np.ndarray, chart: str) -> np.ndarray:
    """Hessian ``∇²s_i`` of every steering angle in the chart (MATH.md §3).

    Row ``i`` of the EKF's ``M`` block (eq. 12) is ``∇²s_i · v``, and
    ``g_i = vᵀ ∇²s_i v``.

    Returns
    -------
    ndarray, shape (N, 2, 2)
    """
    q = np.asarray(q, dtype=float)
    U, W, dU, dW, hU, hW = _chart_terms(positions, q, chart)
    r2 = U * U + W * W
    numer = U[:, None] * dW - W[:, None] * dU  # (N, 2), index a
    # d numer_a / d q_b
    dnum = dU[:, None, :] * dW[:, :, None] - dW[:, None, :] * dU[:, :, None]
    if hU is not None:
        dnum = dnum + U[:, None, None] * hW - W[:, None, None] * hU
    dr2 = 2.0 * (U[:, None] * dU + W[:, None] * dW)  # (N, 2), index b
    return dnum / r2[:, None, None] - numer[:, :, None] * dr2[:, None, :] / (r2 * r2)[:, None, None]


# ---------------------------------------------------------------------------
# Reachability (MATH.md §1: forbidden points and frontiers)
# ---------------------------------------------------------------------------


def transition_problem(
    positions: np.ndarray,
    limits: SteeringLimits,
    mode: str,
    icr_from: tuple[float, float] | None,
    icr_to: tuple[float, float],
    samples: int = 400,
) -> str | None:
    """Why a target ICR cannot be reached from the previous one, or ``None``.

    The straight path in the mode's chart (from the previous target to the
    representative of the new one nearest it) must not put the ICR on a wheel, must
    not cross a frontier ``W_i = 0`` and must keep every wheel inside its range.
    Ackermann mode may pass through infinity; point-turn mode may not reach it.

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    limits : SteeringLimits
    mode : str
    icr_from : (2,) tuple or None
        Previous target ``(x, y)``, m, possibly infinite; ``None`` for the first event.
    icr_to : (2,) tuple
        New target.
    samples : int
        Points checked along the path.
    """
    chart = chart_for_mode(mode)
    n_to = icr_to_n(icr_to)
    if chart == CARTESIAN and abs(n_to[2]) < 1e-12:
        return "an ICR at infinity is not allowed in point-turn mode"
    problem = _point_problem(positions, limits, n_to)
    if problem is not None or icr_from is None:
        return problem
    n_from = icr_to_n(icr_from)
    q0 = q_from_n(n_from, chart)
    q1 = q_from_n(n_to, chart, near=q0)
    lam = np.linspace(0.0, 1.0, samples)
    qs = q0[None, :] + lam[:, None] * (q1 - q0)[None, :]
    if chart == CARTESIAN:
        n = np.column_stack([qs, np.ones(samples)])
    else:
        sp = np.sin(qs[:, 0])
        n = np.column_stack([np.cos(qs[:, 1]) * sp, np.sin(qs[:, 1]) * sp, np.cos(qs[:, 0])])
        if np.any(np.abs(n[1:-1, 2]) > 1.0 - 1e-12):
            return "the path passes the unisphere chart's pole (the rover centre)"
    U = n[:, 0:1] - positions[None, :, 0] * n[:, 2:3]  # (samples, N)
    W = n[:, 1:2] - positions[None, :, 1] * n[:, 2:3]
    # A sample landing exactly on a frontier must not hide a crossing: compare the
    # signs of W_i where they are non-zero.
    sign = np.where(np.abs(W) < 1e-12, 0.0, np.sign(W))
    for i in range(positions.shape[0]):
        nz = sign[:, i][sign[:, i] != 0]
        if nz.size and np.any(nz != nz[0]):
            return (
                f"it lies across the frontier of wheel {i} "
                "(that wheel would have to pass its ±90° stop)"
            )
    s = angles_from_UW(U, W)
    bad = np.flatnonzero(
        np.any((s < limits.min_angle - 1e-9) | (s > limits.max_angle + 1e-9), axis=0)
    )
    if bad.size:
        return f"the path takes wheel {int(bad[0])} outside its steering range"
    return None


def _point_problem(positions: np.ndarray, limits: SteeringLimits, n: np.ndarray) -> str | None:
    U, W = axis_terms(positions, n)
    scale = max(1.0, float(np.max(np.abs(positions))))
    on_wheel = np.flatnonzero(np.hypot(U, W) < 1e-9 * scale)
    if on_wheel.size:
        return f"it lies on wheel {int(on_wheel[0])}, where that wheel's angle is undefined"
    s = angles_from_UW(U, W)
    bad = np.flatnonzero((s < limits.min_angle - 1e-9) | (s > limits.max_angle + 1e-9))
    if bad.size:
        return (
            f"it needs wheel {int(bad[0])} at {math.degrees(s[bad[0]]):.1f}°, outside "
            f"[{math.degrees(limits.min_angle):.1f}°, {math.degrees(limits.max_angle):.1f}°]"
        )
    return None


# ---------------------------------------------------------------------------
# The ICR that best fits a set of angles, and the steering RMSE (MATH.md §9)
# ---------------------------------------------------------------------------


def _homogeneous_angle_gradient(positions: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``∂s_i/∂n`` for an unnormalised homogeneous ``n``, shape (N, 3)."""
    U, W = axis_terms(positions, n)
    r2 = U * U + W * W
    grad = np.empty((positions.shape[0], 3))
    # ∂U/∂n = (1, 0, -wx), ∂W/∂n = (0, 1, -wy)
    grad[:, 0] = -W
    grad[:, 1] = U
    grad[:, 2] = -U * positions[:, 1] + W * positions[:, 0]
    return grad / r2[:, None]


def _tangent_basis(n: np.ndarray) -> np.ndarray:
    """Two unit vectors orthogonal to ``n`` and to each other, shape (3, 2)."""
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return np.stack([e1, e2], axis=1)


def axis_intersections(positions: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Homogeneous intersections of every pair of wheel axes (MATH.md §9, step 1).

    Axis i is the line ``l_i = (wx_i, wy_i, 1) × (-sin s_i, cos s_i, 0)``; the pair
    (i, j) meets at ``l_i × l_j``. Identical axes give no point and are skipped.

    Returns
    -------
    ndarray, shape (M, 3)
        Unit vectors, one per pair with a defined intersection.
    """
    N = positions.shape[0]
    points = np.column_stack([positions, np.ones(N)])
    dirs = np.column_stack([-np.sin(angles), np.cos(angles), np.zeros(N)])
    lines = np.cross(points, dirs)
    out = []
    for i, j in combinations(range(N), 2):
        p = np.cross(lines[i], lines[j])
        norm = np.linalg.norm(p)
        if norm > 1e-12:
            out.append(p / norm)
    return np.array(out).reshape(-1, 3)


def initial_icr(positions: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The pairwise axis intersection with the smallest deviation variance (§III-B).

    Parameters
    ----------
    positions : (N, 2) ndarray
    angles : (N,) ndarray
        Steering angles, rad.

    Returns
    -------
    ndarray, shape (3,)
        Unit homogeneous ICR.
    """
    candidates = axis_intersections(positions, angles)
    if candidates.shape[0] == 0:
        raise ValueError("no two wheel axes intersect; cannot initialise the ICR")
    best, best_var = candidates[0], math.inf
    for n in candidates:
        dev = wrap_axis(steering_angles_from_n(positions, n) - angles)
        var = float(np.mean(dev * dev))
        if var < best_var:
            best, best_var = n, var
    return best


def fit_icr(
    positions: np.ndarray,
    angles: np.ndarray,
    n0: np.ndarray | None = None,
    iterations: int = 20,
    tol: float = 1e-12,
) -> np.ndarray:
    """The ICR that best explains a set of steering angles (MATH.md §9).

    Minimises ``Σ_i wrap(s_i(n) - s_i)²`` by Levenberg-Marquardt on the sphere, with
    steps in the tangent plane at the current ``n`` (a gnomonic chart, so the
    parallel-wheel case needs no special handling).

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame (active wheels only).
    angles : (N,) ndarray
        Measured or actual steering angles, rad.
    n0 : (3,) ndarray, optional
        Warm start; without it the best pairwise intersection is used.
    iterations : int
        Maximum LM iterations.
    tol : float
        Stop when the step norm falls below this.

    Returns
    -------
    ndarray, shape (3,)
        Unit homogeneous ICR, canonical sign.
    """
    angles = np.asarray(angles, dtype=float)
    n = initial_icr(positions, angles) if n0 is None else np.asarray(n0, float)
    n = n / np.linalg.norm(n)
    r = wrap_axis(steering_angles_from_n(positions, n) - angles)
    cost = float(r @ r)
    mu = 1e-6
    for _ in range(iterations):
        B = _tangent_basis(n)
        A = _homogeneous_angle_gradient(positions, n) @ B  # (N, 2)
        H = A.T @ A
        grad = A.T @ r
        improved = False
        for _ in range(8):
            step = -np.linalg.solve(H + mu * (np.trace(H) + 1e-12) * np.eye(2), grad)
            cand = n + B @ step
            cand /= np.linalg.norm(cand)
            rc = wrap_axis(steering_angles_from_n(positions, cand) - angles)
            cc = float(rc @ rc)
            if cc <= cost:
                n, r, cost = cand, rc, cc
                mu = max(mu * 0.3, 1e-12)
                improved = True
                break
            mu *= 10.0
        if not improved or float(np.linalg.norm(step)) < tol:
            break
    return canonical_n(n)


def steering_rmse(positions: np.ndarray, angles: np.ndarray, n: np.ndarray) -> float:
    """Steering RMSE of ``angles`` against the ICR ``n`` (MATH.md §9, paper Fig. 9).

    ``sqrt(mean_i wrap(s_i(n) - s_i)²)``, rad.
    """
    dev = wrap_axis(steering_angles_from_n(positions, n) - np.asarray(angles, float))
    return float(np.sqrt(np.mean(dev * dev)))


def sphere_distance(n1: np.ndarray, n2: np.ndarray) -> float:
    """Angle in rad between two projective points on the unit sphere (``n ~ -n``).

    ``atan2(|a × b|, |a · b|)`` stays accurate for small angles, where ``acos`` of a
    dot product near 1 loses half the digits.
    """
    a = np.asarray(n1, float) / np.linalg.norm(n1)
    b = np.asarray(n2, float) / np.linalg.norm(n2)
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), abs(float(a @ b)))
