"""Steering kinematics of an N-wheel rover about one instantaneous centre of rotation.

Everything here follows docs/theory.md §1-3 and §9. The ICR is a point of the projective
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

import numpy as np

from .model import ACKERMANN, POINT_TURN, SteeringLimits

CARTESIAN = "cartesian"
UNISPHERE = "unisphere"
CHARTS = (CARTESIAN, UNISPHERE)

HALF_PI = 0.5 * math.pi

_E_Z = np.array([0.0, 0.0, 1.0])


def chart_for_mode(mode: str) -> str:
    """Return the planning chart of a driving mode (docs/theory.md §2)."""
    if mode == POINT_TURN:
        return CARTESIAN
    if mode == ACKERMANN:
        return UNISPHERE
    raise ValueError(f"unknown mode {mode!r}; expected {POINT_TURN!r} or {ACKERMANN!r}")


def wrap_axis(angle: np.ndarray | float) -> np.ndarray:
    """Fold an angle to ``[-pi/2, pi/2)``: THE fold convention of the package.

    A wheel's steering axis is a line, so an axis angle is defined modulo ``pi``
    (README, "Steering angles"). Every fold in the package is this one: differences
    of axis angles (residuals, innovations, errors) and axis angles computed from an
    ICR (``angles_from_UW``). A difference of exactly ``±pi/2`` folds to ``-pi/2``.
    Where a wheel already has an angle, ``axis_angle_near`` picks the representative
    that continues its motion instead.

    Parameters
    ----------
    angle : array_like
        Angles in rad, any shape.

    Returns
    -------
    ndarray
        Same shape, rad, in ``[-pi/2, pi/2)``.
    """
    a = np.asarray(angle, dtype=float)
    r = np.asarray(a - math.pi * np.floor(a / math.pi + 0.5))
    # a / pi rounds: within an ulp of -pi/2 the floor can miss by one. (Rare: test
    # before correcting, this runs a score of times a period.)
    low = r < -HALF_PI
    if low.any():
        r = np.where(low, r + math.pi, r)
    high = r >= HALF_PI
    if high.any():
        r = np.where(high, r - math.pi, r)
    return r


def axis_angle_near(angle: np.ndarray | float, reference: np.ndarray | float) -> np.ndarray:
    """The representative of an axis angle (mod ``pi``) nearest a reference angle.

    ``reference + wrap_axis(angle - reference)``: a planned angle that continues a
    wheel's motion, so a target on a frontier (``±pi/2``) is approached from the side
    the wheel is on instead of jumping ``pi`` to the other representative.

    Parameters
    ----------
    angle : array_like
        Axis angles, rad, any representative.
    reference : array_like
        Angles to stay near (a wheel's current angle), rad, broadcastable.

    Returns
    -------
    ndarray
        rad, within ``pi/2`` of ``reference``.
    """
    ref = np.asarray(reference, dtype=float)
    return ref + wrap_axis(np.asarray(angle, dtype=float) - ref)


def continuous_angles(
    U: np.ndarray, W: np.ndarray, reference: np.ndarray | None = None
) -> np.ndarray:
    """The wheels' angles followed continuously along a sampled ICR path.

    ``s_i = arg Z_i`` (mod pi) with ``Z_i = W_i - i U_i`` (docs/theory.md §1). Between two
    samples ``Z_i`` runs along (nearly) a chord, which turns the axis by
    ``arg(Z_{k+1} / Z_k)`` exactly, whatever the step: no sampling is too coarse
    near a wheel, unlike unwrapping the folded angles. The first row is the
    representative nearest ``reference`` (``wrap_axis``'s without one).

    Parameters
    ----------
    U, W : (M, N) ndarray
        Axis terms along the path, rows in order (``axis_terms``).
    reference : (N,) array_like, optional
        The wheels' angles at the first row, rad.

    Returns
    -------
    ndarray, shape (M, N)
        rad; each entry is ``angles_from_UW`` plus a multiple of ``pi`` (NaN once the
        path meets a wheel, where ``Z_i = 0``).
    """
    first = angles_from_UW(U[:1], W[:1])
    if reference is not None:
        first = axis_angle_near(first, reference)
    if U.shape[0] < 2:
        return first
    Z = W - 1j * U
    with np.errstate(divide="ignore", invalid="ignore"):
        turn = np.angle(Z[1:] / Z[:-1])
    return first + np.concatenate([np.zeros_like(first), np.cumsum(turn, axis=0)])


def axis_in_range(angle: np.ndarray | float, limits: SteeringLimits) -> np.ndarray:
    """Whether some representative (mod ``pi``) of each axis angle is in the range.

    ``[min_angle, max_angle]`` with 1e-9 rad of slack; an angle of ``-pi/2`` is
    also ``+pi/2``, so a wheel range ending at either stop accepts it.

    Returns
    -------
    ndarray of bool, same shape as ``angle``
    """
    s = wrap_axis(angle)
    lo, hi = limits.min_angle - 1e-9, limits.max_angle + 1e-9
    return ((s >= lo) & (s <= hi)) | ((s + math.pi >= lo) & (s + math.pi <= hi))


# ---------------------------------------------------------------------------
# The ICR as a projective point (docs/theory.md §1)
# ---------------------------------------------------------------------------


def icr_to_n(icr: tuple[float, float] | np.ndarray) -> np.ndarray:
    """Homogeneous unit ICR of a Cartesian ICR, which may lie at infinity.

    Parameters
    ----------
    icr : (2,) array_like
        ``(x, y)`` in metres, body frame. ``inf`` marks a point at infinity: ``(0, inf)``
        is straight ahead (wheels at 0), ``(inf, 0)`` is sideways (docs/theory.md §2).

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
    x, y, z = n.tolist()
    if abs(z) <= eps * vector_norm(n):
        return None, None
    return x / z, y / z


def canonical_n(n: np.ndarray) -> np.ndarray:
    """Normalise ``n`` and pick the sign with ``n_z > 0`` (or the first non-zero > 0)."""
    n = np.asarray(n, dtype=float)
    n = n / vector_norm(n)
    x, y, z = n.tolist()
    for c in (z, y, x):
        if abs(c) > 1e-15:
            return n if c > 0 else -n
    return n


def vector_norm(v: np.ndarray) -> float:
    """``np.linalg.norm`` of a 1-D float array, bit for bit, without its overhead.

    ``np.linalg.norm`` is ``sqrt(v.dot(v))`` for a vector; a plain sum of squares
    can differ in the last bit (``dot`` may fuse multiply and add).
    """
    return math.sqrt(v.dot(v))


def n_from_q(q: np.ndarray, chart: str) -> np.ndarray:
    """Unit homogeneous ICR of a chart point (docs/theory.md §2).

    Parameters
    ----------
    q : (2,) array_like
        ``(x, y)`` in m for ``cartesian``; ``(phi, theta)`` in rad for ``unisphere``.
    chart : str

    Returns
    -------
    ndarray, shape (3,)
    """
    n = chart_point(q, chart)
    return n / vector_norm(n) if chart == CARTESIAN else n


def chart_point(q: np.ndarray, chart: str, order: int = 0) -> np.ndarray:
    """Homogeneous ICR at chart points, and its derivatives in the chart (docs/theory.md §2).

    The one place each chart's map is written: ``(x, y, 1)`` (cartesian, not
    normalised) and ``(cos θ sin φ, sin θ sin φ, cos φ)`` (unisphere). ``U`` and ``W``
    are linear in ``n`` (``axis_terms``), so ``axis_terms`` of these rows gives
    their chart derivatives too.

    Parameters
    ----------
    q : (..., 2) array_like
        Chart points, m or rad.
    chart : str
    order : int
        0: ``n`` alone; 1: also ``∂n/∂q0``, ``∂n/∂q1``; 2: also ``∂²n/∂q0²``,
        ``∂²n/∂q0∂q1``, ``∂²n/∂q1²`` (zero for the cartesian chart).

    Returns
    -------
    ndarray
        ``(..., 3)`` for order 0, else ``(..., 3 or 6, 3)``: the rows above in order.
    """
    q = np.asarray(q, dtype=float)
    rows = np.zeros(q.shape[:-1] + ((1, 3, 6)[order], 3))
    n = rows[..., 0, :]
    if chart == CARTESIAN:
        n[..., :2] = q
        n[..., 2] = 1.0
        if order:
            rows[..., 1, 0] = rows[..., 2, 1] = 1.0
        return n if order == 0 else rows
    if chart != UNISPHERE:
        raise ValueError(f"unknown chart {chart!r}")
    sin, cos = np.sin(q), np.cos(q)
    sp, st, cp, ct = sin[..., 0], sin[..., 1], cos[..., 0], cos[..., 1]
    n[..., 0] = ct * sp
    n[..., 1] = st * sp
    n[..., 2] = cp
    if order == 0:
        return n
    d0, d1 = rows[..., 1, :], rows[..., 2, :]
    d0[..., 0] = ct * cp
    d0[..., 1] = st * cp
    d0[..., 2] = -sp
    d1[..., 0] = -n[..., 1]
    d1[..., 1] = n[..., 0]
    if order > 1:
        rows[..., 3, :] = -n
        rows[..., 4, 0] = -d0[..., 1]
        rows[..., 4, 1] = d0[..., 0]
        rows[..., 5, :2] = -n[..., :2]
    return rows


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
    ``(phi, theta + 2 pi k)`` and ``(pi - phi, theta + pi + 2 pi k)`` (docs/theory.md §2,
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
    """``U_i = n_x - wx_i n_z`` and ``W_i = n_y - wy_i n_z`` (docs/theory.md §1).

    The one place the homogeneous form is written. Linear in ``n``: applied to a
    derivative of ``n`` it gives the derivative of ``U`` and ``W``.

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    n : (..., 3) ndarray
        Homogeneous ICRs (any scale), or their derivatives.

    Returns
    -------
    U, W : ndarray, shape (..., N)
    """
    n = np.asarray(n, dtype=float)
    nz = n[..., 2:3]
    return n[..., 0:1] - positions[:, 0] * nz, n[..., 1:2] - positions[:, 1] * nz


def axis_z(positions: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``Z_i = W_i - i U_i`` (docs/theory.md §1), shape (..., N): ``s_i = arg Z_i`` mod pi."""
    U, W = axis_terms(positions, n)
    return W - 1j * U


def angles_from_UW(U: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``s = -arctan(U / W)`` folded by ``wrap_axis`` to ``[-pi/2, pi/2)``.

    ``W = 0`` (the wheel's frontier) gives ``-pi/2``: where a wheel must continue
    from ``+pi/2``, callers take ``axis_angle_near`` its angle.
    """
    return wrap_axis(np.arctan2(-U, W))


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
        Steering angles in rad, ``[-pi/2, pi/2)`` (``wrap_axis``), body frame.
    """
    U, W = axis_terms(positions, n)
    return angles_from_UW(U, W)


def _chart_terms(positions: np.ndarray, q: np.ndarray, chart: str):
    """``U``, ``W`` (N,) at the chart point ``q``, their gradients and Hessians.

    ``grad`` is ``(∂U/∂q0, ∂U/∂q1, ∂W/∂q0, ∂W/∂q1)`` and ``hess`` is
    ``(∂²U/∂q0², ∂²U/∂q0∂q1, ∂²U/∂q1², ∂²W/∂q0², ∂²W/∂q0∂q1, ∂²W/∂q1²)``, each (N,)
    (docs/theory.md §3). For the cartesian chart both are None: ``∇U = (1, 0)``,
    ``∇W = (0, 1)`` and the Hessians vanish.
    """
    if chart == CARTESIAN:
        U, W = axis_terms(positions, chart_point(q, chart))
        return U, W, None, None
    U, W = axis_terms(positions, chart_point(q, chart, 2))  # (6, N)
    return U[0], W[0], (U[1], U[2], W[1], W[2]), (U[3], U[4], U[5], W[3], W[4], W[5])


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
        rad, in ``[-pi/2, pi/2)`` (``wrap_axis``).
    """
    U, W = chart_axis_terms(positions, float(q[0]), float(q[1]), chart)
    return angles_from_UW(U, W)


def planned_angles(
    positions: np.ndarray,
    q: np.ndarray,
    chart: str,
    reference: np.ndarray,
    limits: SteeringLimits,
) -> np.ndarray:
    """The wheel angles a controller commands for the chart point ``q``.

    ``steering_angles`` taken ``axis_angle_near`` the wheels' current angles (so a
    wheel on its frontier continues from the side it is on) and kept inside the
    mechanical range, so that a plan ending on a stop (a sideways ICR) never drives
    a wheel into it.

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    q : (2,) array_like
        Chart point.
    chart : str
    reference : (N,) ndarray
        The wheels' current angles, rad.
    limits : SteeringLimits

    Returns
    -------
    ndarray, shape (N,)
        rad, within ``[min_angle, max_angle]``.
    """
    near = axis_angle_near(steering_angles(positions, q, chart), reference)
    return np.clip(near, limits.min_angle, limits.max_angle)


def chart_axis_terms(
    positions: np.ndarray, q0: float, q1: float, chart: str
) -> tuple[np.ndarray, np.ndarray]:
    """``U`` and ``W`` (docs/theory.md §1) of every wheel at the chart point ``(q0, q1)``.

    The cheap part of ``_chart_terms``, without gradients.

    Returns
    -------
    U, W : ndarray, shape (N,)
    """
    return axis_terms(positions, chart_point((q0, q1), chart))


def chart_terms_batch(positions: np.ndarray, qs: np.ndarray, chart: str):
    """``U``, ``W`` and their gradients at K chart points at once (docs/theory.md §1-3).

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    qs : (K, 2) ndarray
        Chart points, m (cartesian) or rad (unisphere).
    chart : str

    Returns
    -------
    U, W : ndarray, shape (K, N)
    grad : tuple ``(dU0, dU1, dW0, dW1)`` or None
        The chart gradients ``∇U = (dU0, dU1)`` and ``∇W = (dW0, dW1)``, each
        broadcastable to (K, N); None for the cartesian chart, where ``∇U = (1, 0)``
        and ``∇W = (0, 1)``.
    """
    if chart == CARTESIAN:
        U, W = axis_terms(positions, chart_point(qs, chart))
        return U, W, None
    U, W = axis_terms(positions, chart_point(qs, chart, 1))  # (K, 3, N)
    return U[:, 0], W[:, 0], (U[:, 1], U[:, 2], W[:, 1], W[:, 2])


def jacobian_batch(U: np.ndarray, W: np.ndarray, grad) -> tuple[np.ndarray, np.ndarray]:
    """Both columns of ``J = ds/dq`` (eq. 3) from ``chart_terms_batch`` output.

    Returns
    -------
    J0, J1 : ndarray, shape (K, N)
        ``∂s/∂q0`` and ``∂s/∂q1``, rad per chart unit.
    """
    r2 = U * U + W * W
    if grad is None:  # cartesian: J = (-W, U) / r2
        return -W / r2, U / r2
    dU0, dU1, dW0, dW1 = grad
    return (U * dW0 - W * dU0) / r2, (U * dW1 - W * dU1) / r2


def jacobian(positions: np.ndarray, q: np.ndarray, chart: str) -> np.ndarray:
    """Jacobian ``J = ds/dq`` of the steering angles (eq. 3, docs/theory.md §3).

    ``J_i = (U_i ∇W_i - W_i ∇U_i) / (U_i^2 + W_i^2)``.

    Returns
    -------
    ndarray, shape (N, 2)
        rad per chart unit (rad/m or rad/rad).
    """
    U, W, grad, _ = _chart_terms(positions, q, chart)
    J0, J1 = jacobian_batch(U, W, grad)
    J = np.empty((positions.shape[0], 2))
    J[:, 0] = J0
    J[:, 1] = J1
    return J


def jacobian_and_second_order(
    positions: np.ndarray, q: np.ndarray, qdot: np.ndarray, chart: str
) -> tuple[np.ndarray, np.ndarray]:
    """``J`` and the second-order term ``g`` (the paper's ``G(p, v)·v``, eq. 4).

    ``domega_i/dt = J_i · a + g_i(q, v)`` with (docs/theory.md §3)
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
    U, W, grad, hess = _chart_terms(positions, q, chart)
    v0, v1 = float(qdot[0]), float(qdot[1])
    J0, J1 = jacobian_batch(U, W, grad)
    J = np.empty((U.shape[0], 2))
    J[:, 0] = J0
    J[:, 1] = J1
    # (The unisphere rates and curvatures stay matrix products: the closed loop through
    # the EKF amplifies any change of their rounding into visible changes of the runs.)
    if grad is None:  # cartesian: U̇ = v0, Ẇ = v1
        Udot, Wdot = v0, v1
    else:
        v = np.array([v0, v1])
        dU0, dU1, dW0, dW1 = grad
        Udot, Wdot = np.stack([dU0, dU1], axis=-1) @ v, np.stack([dW0, dW1], axis=-1) @ v
    r2 = U * U + W * W
    g = -2.0 * (U * Wdot - W * Udot) * (U * Udot + W * Wdot) / (r2 * r2)
    if hess is None:  # cartesian: no curvature terms
        return J, g
    N = U.shape[0]
    hU00, hU01, hU11, hW00, hW01, hW11 = hess
    hU = np.stack([hU00, hU01, hU01, hU11], axis=-1).reshape(N, 2, 2)
    hW = np.stack([hW00, hW01, hW01, hW11], axis=-1).reshape(N, 2, 2)
    vhU = np.einsum("a,iab,b->i", v, hU, v)
    vhW = np.einsum("a,iab,b->i", v, hW, v)
    return J, g + (U * vhW - W * vhU) / r2


def second_order(positions: np.ndarray, q: np.ndarray, qdot: np.ndarray, chart: str):
    """The second-order term ``g`` alone, shape (N,), rad/s^2 (eq. 4)."""
    return jacobian_and_second_order(positions, q, qdot, chart)[1]


def angle_hessian(positions: np.ndarray, q: np.ndarray, chart: str) -> np.ndarray:
    """Hessian ``∇²s_i`` of every steering angle in the chart (docs/theory.md §3).

    Row ``i`` of the EKF's ``M`` block (eq. 12) is ``∇²s_i · v``, and
    ``g_i = vᵀ ∇²s_i v``.

    Returns
    -------
    ndarray, shape (N, 2, 2)
    """
    U, W, grad, hess = _chart_terms(positions, q, chart)
    N = U.shape[0]
    dU, dW = np.zeros((N, 2)), np.zeros((N, 2))
    if grad is None:
        dU[:, 0] = dW[:, 1] = 1.0
    else:
        dU[:, 0], dU[:, 1], dW[:, 0], dW[:, 1] = grad
    r2 = U * U + W * W
    numer = U[:, None] * dW - W[:, None] * dU  # (N, 2), index a
    # d numer_a / d q_b
    dnum = dU[:, None, :] * dW[:, :, None] - dW[:, None, :] * dU[:, :, None]
    if hess is not None:
        hU00, hU01, hU11, hW00, hW01, hW11 = hess
        hU = np.stack([hU00, hU01, hU01, hU11], axis=-1).reshape(N, 2, 2)
        hW = np.stack([hW00, hW01, hW01, hW11], axis=-1).reshape(N, 2, 2)
        dnum = dnum + U[:, None, None] * hW - W[:, None, None] * hU
    dr2 = 2.0 * (U[:, None] * dU + W[:, None] * dW)  # (N, 2), index b
    return dnum / r2[:, None, None] - numer[:, :, None] * dr2[:, None, :] / (r2 * r2)[:, None, None]


# ---------------------------------------------------------------------------
# Reachability (docs/theory.md §1: forbidden points and frontiers)
# ---------------------------------------------------------------------------


def transition_problem(*args, **kwargs) -> str | None:
    """Why a target ICR cannot be reached from the previous one, or ``None``.

    ``transition_route(*args, **kwargs)`` without the route (same parameters): the
    reason when no representative of the target is reachable along a straight chart
    path.
    """
    return transition_route(*args, **kwargs)[0]


def transition_route(
    positions: np.ndarray,
    limits: SteeringLimits,
    mode: str,
    icr_from: tuple[float, float] | None,
    icr_to: tuple[float, float],
    samples: int = 400,
    reference: np.ndarray | None = None,
) -> tuple[str | None, np.ndarray | None]:
    """Whether a target ICR is reachable from the previous one, and the angles there.

    The target must not lie on a wheel, and every wheel's angle there must be in its
    range. From a previous target, some representative of the new one in the mode's
    chart (the nearest first, ``straight_path_problem``) must be reachable along the
    straight chart path: not over a wheel, not across a frontier ``W_i = 0``, every
    wheel's angle continuing from its angle at the start (``reference``) inside
    its range. Ackermann mode may pass through infinity; point-turn mode may not
    reach it.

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
    reference : (N,) ndarray, optional
        The wheels' angles at ``icr_from``, rad (which side of a stop they are on);
        default ``steering_angles_from_n`` of it.

    Returns
    -------
    problem : str or None
        Why not, naming the wheel by index; None when reachable.
    angles : (N,) ndarray or None
        The wheels' angles on arrival, continuing from ``reference``, rad; None when
        not reachable.
    """
    chart = chart_for_mode(mode)
    n_to = icr_to_n(icr_to)
    if chart == CARTESIAN and abs(n_to[2]) < 1e-12:
        return "an ICR at infinity is not allowed in point-turn mode", None
    problem = _point_problem(positions, limits, n_to)
    if problem is not None:
        return problem, None
    if icr_from is None:
        s = steering_angles_from_n(positions, n_to)
        return None, s if reference is None else axis_angle_near(s, reference)
    n_from = icr_to_n(icr_from)
    q0 = q_from_n(n_from, chart)
    if reference is None:
        reference = steering_angles_from_n(positions, n_from)
    first = None
    for q1 in target_candidates(n_to, chart, q0):
        problem, angles = straight_path_problem(
            positions, limits, chart, q0, q1, reference, samples
        )
        if problem is None:
            return None, angles
        first = first or problem
    return first, None


def target_candidates(n: np.ndarray, chart: str, q0: np.ndarray) -> list[np.ndarray]:
    """The chart points of a target ICR a transition from ``q0`` may head for.

    Cartesian: the one point. Unisphere: the representative of ``n`` and of ``-n``
    nearest ``q0`` (docs/theory.md §2), nearest first (``q_from_n``'s on a tie). They end
    at the same wheel axes, but each leaves a frontier on its own side.

    Returns
    -------
    list of (2,) ndarray
    """
    if chart == CARTESIAN:
        return [q_from_n(n, chart)]
    q0 = np.asarray(q0, dtype=float)
    best = q_from_n(n, chart, near=q0)
    out = [best]
    for rep in unisphere_representatives(n):
        k = round((q0[1] - rep[1]) / (2 * math.pi))
        cand = np.array([rep[0], rep[1] + 2 * math.pi * k])
        if float(np.hypot(*(cand - best))) > 1e-9:
            out.append(cand)
    return out


#: Least distance, m, at which an ICR path may pass a wheel (README, "Steering
#: angles"): nearer, that wheel's axis turns by up to 180° within a few centimetres
#: of ICR motion, faster than a steering unit can follow. ``to`` plans with the same
#: margin (``TOOptions.wheel_margin``).
WHEEL_CLEARANCE = 0.05

#: A wheel within this angle of its ±90° stop is on it, rad (``straight_path_problem``):
#: sensor noise and the estimate put a wheel resting on its stop a hair past it,
#: and planned angles are clipped to the range anyway (``planned_angles``).
ON_STOP = 1e-3


def on_stop(U: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Whether each wheel is within ``ON_STOP`` of its ±90° stop, from ``U``, ``W``.

    ``|W| <= ON_STOP |U|`` (``W/U`` is the tangent of the angle's distance from ±90°),
    and at least ``|W| <= 1e-12``. Such a wheel is on its frontier and has no side:
    the load-time check (``straight_path_problem``) and ``to``'s planner
    (``to_path.path_problem``) both read it so.

    Parameters
    ----------
    U, W : ndarray
        Axis terms (``axis_terms``), any matching shape.

    Returns
    -------
    ndarray of bool
        Same shape.
    """
    return np.abs(W) <= np.maximum(ON_STOP * np.abs(U), 1e-12)


#: What the run-time frontier guard did (``reachable_target``), for the log.
ROUTE_NEAREST = "nearest"
ROUTE_OTHER_WAY = "other_way"
ROUTE_HOLD = "hold"


def reachable_target(
    positions: np.ndarray,
    limits: SteeringLimits,
    chart: str,
    n: np.ndarray,
    q0: np.ndarray,
    angles: np.ndarray,
) -> tuple[np.ndarray, str]:
    """The run-time frontier guard: the target chart point to head for from ``q0``.

    A controller replans from a moving state, not from the previous target, so the
    load-time check does not cover it. The representatives of ``n``
    (``target_candidates``, nearest first) are tried along the straight chart path
    from ``q0`` with the wheels at ``angles``; the first that
    ``straight_path_problem`` accepts is taken. When none is, the controller holds
    where it is.

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame (the active wheels).
    limits : SteeringLimits
    chart : str
    n : (3,) ndarray
        Target ICR.
    q0 : (2,) ndarray
        Current chart point.
    angles : (N,) ndarray
        The wheels' current angles, rad.

    Returns
    -------
    q : (2,) ndarray
        Chart point to head for (``q0`` itself when holding).
    route : str
        ``ROUTE_NEAREST``, ``ROUTE_OTHER_WAY`` (the nearest representative would
        cross a frontier, another does not) or ``ROUTE_HOLD`` (every way would).
    """
    q0 = np.asarray(q0, dtype=float)
    for k, q1 in enumerate(target_candidates(n, chart, q0)):
        problem, _ = straight_path_problem(positions, limits, chart, q0, q1, angles, samples=100)
        if problem is None:
            return q1, ROUTE_NEAREST if k == 0 else ROUTE_OTHER_WAY
    return q0.copy(), ROUTE_HOLD


def straight_path_problem(
    positions: np.ndarray,
    limits: SteeringLimits,
    chart: str,
    q0: np.ndarray,
    q1: np.ndarray,
    reference: np.ndarray,
    samples: int = 400,
) -> tuple[str | None, np.ndarray]:
    """Why the straight chart path ``q0 → q1`` cannot be steered, or ``None``.

    The wheels start at ``reference`` (their current angles, rad, (N,)). Refused
    when the ICR passes the unisphere chart's pole (the rover centre) or within
    ``WHEEL_CLEARANCE`` of a wheel (over it the wheel's angle is undefined and its
    axis turns by pi, a frontier crossing too; near it, by nearly pi within a few
    centimetres of ICR motion), when some ``W_i`` changes sign (the frontier of wheel i: it would
    pass its ±90° stop) or when a wheel's angle, followed continuously from
    ``reference``, leaves ``[min_angle, max_angle]`` (README, "Steering angles").

    Returns
    -------
    problem : str or None
    angles : (N,) ndarray
        The wheels' continuous angles at ``q1``, rad.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    lam = np.linspace(0.0, 1.0, samples)
    qs = q0[None, :] + lam[:, None] * (q1 - q0)[None, :]
    n = chart_point(qs, chart)  # cartesian: U, W in metres
    U, W = axis_terms(positions, n)  # (samples, N)
    angles = continuous_angles(U, W, reference)
    if chart == UNISPHERE and np.any(np.abs(n[1:-1, 2]) > 1.0 - 1e-12):
        return "the path passes the unisphere chart's pole (the rover centre)", angles[-1]
    wheel, gap = _path_near_wheel(positions, U, W, n[:, 2])
    if wheel is not None:
        # Rounded down, so that the distance printed is below the clearance.
        where = "over" if gap == 0.0 else f"{math.floor(gap * 1e4 + 1e-7) / 1e4:g} m from"
        return (
            f"it passes {where} wheel {wheel}, closer than the {WHEEL_CLEARANCE:g} m "
            "clearance: that wheel's axis would have to turn by up to 180° while the ICR "
            "passes it (add an event that goes around the wheel)"
        ), angles[-1]
    # A sample landing on a frontier must not hide a crossing: compare the signs of
    # W_i where the wheel is off its stop. A wheel within ON_STOP of its ±90° stop
    # counts as on it (sign 0): a measured or estimated state a hair past it, on
    # either side, may leave toward the other (the range check below decides).
    sign = np.where(on_stop(U, W), 0.0, np.sign(W))
    for i in range(positions.shape[0]):
        nz = sign[:, i][sign[:, i] != 0]
        if nz.size and np.any(nz != nz[0]):
            return (
                f"it lies across the frontier of wheel {i} "
                "(that wheel would have to pass its ±90° stop)"
            ), angles[-1]
    outside = (angles < limits.min_angle - ON_STOP) | (angles > limits.max_angle + ON_STOP)
    bad = np.flatnonzero(np.any(outside, axis=0))
    if bad.size:
        return f"the path takes wheel {int(bad[0])} outside its steering range", angles[-1]
    return None, angles[-1]


def _path_near_wheel(
    positions: np.ndarray, U: np.ndarray, W: np.ndarray, nz: np.ndarray
) -> tuple[int | None, float]:
    """The wheel the sampled ICR path passes by within ``WHEEL_CLEARANCE``, if any.

    ``Z_i = W_i - i U_i`` is linear in ``n``, so between two samples it runs (to
    second order) along the chord; its least ``|Z_i|`` on a chord, divided by
    ``|n_z|`` there, is the distance in metres. The path *passes by* wheel i where
    that least distance falls inside a chord: there wheel i's axis swings, by nearly
    180° when the distance is small. An ICR that only approaches a wheel head-on (its
    least distance at an end of the path) hardly turns that wheel and is not refused.
    Over the wheel itself (distance 0 to rounding) is always refused.

    Returns
    -------
    wheel : int or None
        The wheel passed nearest, when nearer than the clearance.
    gap : float
        That pass's least distance, m (0 over the wheel).
    """
    Z = W - 1j * U  # (samples, N)
    a, b = Z[:-1], Z[1:]
    d = b - a
    dd = (d * d.conj()).real
    with np.errstate(divide="ignore", invalid="ignore"):
        t_free = np.where(dd > 0.0, -(a * d.conj()).real / dd, 0.0)
    t = np.clip(t_free, 0.0, 1.0)
    nz = np.abs(np.asarray(nz, dtype=float))[:, None]
    closest = np.abs(a + t * d)
    scale = max(1.0, float(np.max(np.abs(positions))))
    over = closest < 1e-9 * scale
    with np.errstate(divide="ignore", invalid="ignore"):
        gap = closest / (nz[:-1] + t * (nz[1:] - nz[:-1]))
    # The foot of the perpendicular lies on this chord and inside the path.
    foot = np.arange(t_free.shape[0])[:, None] + t_free
    passing = (t_free >= 0.0) & (t_free <= 1.0) & (foot > 0.0) & (foot < t_free.shape[0])
    gap = np.where(over, 0.0, np.where(passing & np.isfinite(gap), gap, np.inf)).min(axis=0)
    wheel = int(np.argmin(gap))
    if gap[wheel] < WHEEL_CLEARANCE:
        return wheel, float(gap[wheel])
    return None, float(gap[wheel])


def _point_problem(positions: np.ndarray, limits: SteeringLimits, n: np.ndarray) -> str | None:
    U, W = axis_terms(positions, n)
    scale = max(1.0, float(np.max(np.abs(positions))))
    on_wheel = np.flatnonzero(np.hypot(U, W) < 1e-9 * scale)
    if on_wheel.size:
        return f"it lies on wheel {int(on_wheel[0])}, where that wheel's angle is undefined"
    s = angles_from_UW(U, W)
    bad = np.flatnonzero(~axis_in_range(s, limits))
    if bad.size:
        return (
            f"it needs wheel {int(bad[0])} at {math.degrees(s[bad[0]]):.1f}°, outside "
            f"[{math.degrees(limits.min_angle):.1f}°, {math.degrees(limits.max_angle):.1f}°]"
        )
    return None


# ---------------------------------------------------------------------------
# The ICR that best fits a set of angles, and the steering RMSE (docs/theory.md §9)
# ---------------------------------------------------------------------------


def tangent_basis(nx, ny, nz):
    """An orthonormal basis ``e1``, ``e2`` of the tangent plane at the unit vector ``n``.

    ``e1`` and ``e2`` are orthogonal to ``n`` and to each other, from the branch-free
    construction of Duff et al. (2017): with ``σ = sign(n_z)`` (the sign of a zero
    counts) and ``a = -1 / (σ + n_z)``, ``b = n_x n_y a``,
    ``e1 = (1 + σ n_x² a, σ b, -σ n_x)`` and ``e2 = (b, σ + n_y² a, -n_y)``. It is
    accurate over the whole sphere (``σ + n_z`` never cancels). Elementwise, so the
    components may be floats or arrays of one shape (one ``n`` per run).

    Parameters
    ----------
    nx, ny, nz : float or ndarray
        Components of unit vectors.

    Returns
    -------
    e1, e2 : tuple of 3 floats or ndarrays
        The components of each basis vector, shaped like ``nx``.
    """
    sigma = np.copysign(1.0, nz)
    a = -1.0 / (sigma + nz)
    b = nx * ny * a
    return (1.0 + sigma * nx * nx * a, sigma * b, -sigma * nx), (b, sigma + ny * ny * a, -ny)


def axis_intersections(positions: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Homogeneous intersections of every pair of wheel axes (docs/theory.md §9, step 1).

    Axis i is the line ``l_i = (wx_i, wy_i, 1) × (-sin s_i, cos s_i, 0)``; the pair
    (i, j) meets at ``l_i × l_j``. Identical axes give no point and are skipped.

    Returns
    -------
    ndarray, shape (M, 3)
        Unit vectors, one per pair with a defined intersection, pairs in
        lexicographic order.
    """
    N = positions.shape[0]
    wx, wy = positions[:, 0], positions[:, 1]
    c, s = np.cos(angles), np.sin(angles)
    # (wx, wy, 1) × (-s, c, 0), written out.
    lx, ly, lz = -c, -s, wx * c + wy * s
    i, j = np.triu_indices(N, k=1)
    p = np.empty((i.size, 3))
    p[:, 0] = ly[i] * lz[j] - lz[i] * ly[j]
    p[:, 1] = lz[i] * lx[j] - lx[i] * lz[j]
    p[:, 2] = lx[i] * ly[j] - ly[i] * lx[j]
    norm = np.sqrt([row.dot(row) for row in p])  # np.linalg.norm of each row
    ok = norm > 1e-12
    return p[ok] / norm[ok, None]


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
        Unit homogeneous ICR (the first candidate among equals).
    """
    candidates = axis_intersections(positions, angles)
    if candidates.shape[0] == 0:
        raise ValueError("no two wheel axes intersect; cannot initialise the ICR")
    # One (M, N) evaluation for all candidates.
    U, W = axis_terms(positions, candidates)
    dev = wrap_axis(angles_from_UW(U, W) - angles)
    var = np.mean(dev * dev, axis=1)
    return candidates[int(np.argmin(var))]


def _wrapped_residual(Z: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``wrap(s_i(n) - s_i)`` from ``Z_i = W_i - i U_i`` (docs/theory.md §1 and §9).

    ``arg Z`` is the steering angle up to a multiple of pi, which the wrap removes.
    """
    return wrap_axis(np.arctan2(Z.imag, Z.real) - angles)


def _fit(
    positions: np.ndarray, angles: np.ndarray, n: np.ndarray, iterations: int, tol: float
) -> tuple[np.ndarray, float]:
    """Levenberg-Marquardt core of ``fit_icr``: unit ``n`` (any sign) and its cost.

    Minimises ``cost = Σ_i wrap(s_i(n) - s_i)²`` on the sphere, with steps in the
    tangent plane at the current ``n`` (``tangent_basis``, a gnomonic chart, so the
    parallel-wheel case needs no special handling). The residuals and their
    derivatives use ``Z_i = W_i - i U_i`` (``axis_z``, linear in ``n``):
    ``s_i = arg Z_i`` and ``∂s_i/∂n · e = Im(Z_i(e) / Z_i(n))``. The damped 2×2
    normal equations ``(H + μ (tr H + 1e-12) I) step = -grad`` are solved in closed
    form. A step is kept when it does not raise the cost (then ``μ`` shrinks by
    0.3), else ``μ`` grows tenfold, at most 8 times; the fit stops when no step is
    kept or the step is shorter than ``tol``.
    """
    nx, ny, nz = (float(c) for c in n)
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    # Z is linear in n: Z(n) = (n_y - i n_x) + n_z Z(e_z), where Z(e_z) carries the
    # wheel positions; so a trial costs one product (and rounds as it always has:
    # the closed loop through the EKF, initialized by this fit, amplifies any change).
    zz = axis_z(positions, _E_Z)
    Z = complex(ny, -nx) + nz * zz
    r = _wrapped_residual(Z, angles)
    cost = float(r @ r)
    mu = 1e-6
    for _ in range(iterations):
        e1, e2 = (tuple(map(float, e)) for e in tangent_basis(nx, ny, nz))
        (e1x, e1y, e1z), (e2x, e2y, e2z) = e1, e2
        # A = ∂s/∂n · [e1, e2], shape (N, 2)
        dZ = np.array([complex(e1y, -e1x), complex(e2y, -e2x)]) + zz[:, None] * np.array([e1z, e2z])
        A = (dZ / Z[:, None]).imag
        (h00, h01), (_, h11) = (A.T @ A).tolist()
        g0, g1 = (A.T @ r).tolist()
        trace = h00 + h11 + 1e-12
        improved = False
        for _ in range(8):
            # step = -(H + mu trace I)^-1 grad, 2×2 in closed form
            d = mu * trace
            a00, a11 = h00 + d, h11 + d
            det = a00 * a11 - h01 * h01
            s0 = -(a11 * g0 - h01 * g1) / det
            s1 = -(a00 * g1 - h01 * g0) / det
            cx = nx + e1x * s0 + e2x * s1
            cy = ny + e1y * s0 + e2y * s1
            cz = nz + e1z * s0 + e2z * s1
            norm = math.sqrt(cx * cx + cy * cy + cz * cz)
            cx, cy, cz = cx / norm, cy / norm, cz / norm
            Zc = complex(cy, -cx) + cz * zz
            rc = _wrapped_residual(Zc, angles)
            cc = float(rc @ rc)
            if cc <= cost:
                nx, ny, nz, Z, r, cost = cx, cy, cz, Zc, rc, cc
                mu = max(mu * 0.3, 1e-12)
                improved = True
                break
            mu *= 10.0
        if not improved or math.sqrt(s0 * s0 + s1 * s1) < tol:
            break
    return np.array([nx, ny, nz]), cost


def fit_icr(*args, **kwargs) -> np.ndarray:
    """The ICR that best explains a set of steering angles (docs/theory.md §9).

    ``fit_icr_rmse`` (same parameters) without the RMSE: unit homogeneous ICR, shape
    (3,), canonical sign.
    """
    return fit_icr_rmse(*args, **kwargs)[0]


def fit_icr_rmse(
    positions: np.ndarray,
    angles: np.ndarray,
    n0: np.ndarray | None = None,
    iterations: int = 20,
    tol: float = 1e-12,
) -> tuple[np.ndarray, float]:
    """The ICR that best explains a set of steering angles, and the steering RMSE there.

    Minimises ``Σ_i wrap(s_i(n) - s_i)²`` by Levenberg-Marquardt on the sphere
    (``_fit``, docs/theory.md §9); the RMSE comes from the fit's own last residuals.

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
    n : ndarray, shape (3,)
        Unit homogeneous ICR, canonical sign.
    rmse : float
        ``sqrt(mean_i wrap(s_i(n) - s_i)²)``, rad.
    """
    angles = np.asarray(angles, dtype=float)
    n = initial_icr(positions, angles) if n0 is None else n0
    n, cost = _fit(positions, angles, n, iterations, tol)
    return canonical_n(n), math.sqrt(cost / angles.shape[0])


def steering_rmse(positions: np.ndarray, angles: np.ndarray, n: np.ndarray) -> float:
    """Steering RMSE of ``angles`` against the ICR ``n`` (docs/theory.md §9, paper Fig. 9).

    ``sqrt(mean_i wrap(s_i(n) - s_i)²)``, rad.
    """
    dev = wrap_axis(steering_angles_from_n(positions, n) - np.asarray(angles, float))
    return math.sqrt(float(dev @ dev) / dev.shape[0])


def sphere_distance(n1: np.ndarray, n2: np.ndarray) -> float:
    """Angle in rad between two projective points on the unit sphere (``n ~ -n``).

    ``atan2(|a × b|, |a · b|)`` stays accurate for small angles, where ``acos`` of a
    dot product near 1 loses half the digits.
    """
    ax, ay, az = (float(c) for c in n1)
    bx, by, bz = (float(c) for c in n2)
    na = math.sqrt(ax * ax + ay * ay + az * az)
    nb = math.sqrt(bx * bx + by * by + bz * bz)
    ax, ay, az = ax / na, ay / na, az / na
    bx, by, bz = bx / nb, by / nb, bz / nb
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), abs(ax * bx + ay * by + az * bz))
