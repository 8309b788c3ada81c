"""Chart paths of the time-optimal controller: Bézier curves and the angles along them.

A path ``q(λ)``, ``λ ∈ [0, 1]``, runs in the mode's chart (docs/theory.md §2): the
straight one and a cubic Bézier whose free control points the planner optimises
(:mod:`.to_search`). Along it every wheel's angle and its first two path derivatives
follow from eq. 1-4 (docs/theory.md §3), and a path is refused when it leaves a wheel
out of range, crosses a frontier ``W_i = 0`` (docs/theory.md §1) or brings the ICR
near a wheel (:func:`path_problem`).

numpy, with the angles' path derivatives a loop compiled by numba
(:func:`.compiled.compiled`). No I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import kinematics as kin
from .compiled import compiled
from .model import SteeringLimits


@dataclass(frozen=True)
class BezierPath:
    """A Bézier curve ``q(λ)``, ``λ ∈ [0, 1]``, in a chart (docs/theory.md §2).

    Attributes
    ----------
    control : (d + 1, 2) ndarray
        Control points ``P0..Pd`` in chart units (m for ``cartesian``, rad for
        ``unisphere``), degree ``d >= 1``: the planner's paths are cubic, refined to
        degree 7 from rest (:mod:`.to_search`). ``q(0) = P0``, ``q(1) = Pd``,
        ``q'(0) = d (P1 - P0)``.
    """

    control: np.ndarray

    @property
    def degree(self) -> int:
        return self.control.shape[0] - 1

    @property
    def start(self) -> np.ndarray:
        return self.control[0].copy()

    @property
    def end(self) -> np.ndarray:
        return self.control[-1].copy()

    def point(self, lam: np.ndarray | float) -> np.ndarray:
        """``q(λ)``, shape (M, 2)."""
        return bernstein(self.degree, lam) @ self.control

    def derivative(self, lam: np.ndarray | float) -> np.ndarray:
        """``dq/dλ``, shape (M, 2), chart units."""
        d = self.degree
        return d * (bernstein(d - 1, lam) @ np.diff(self.control, axis=0))

    def second_derivative(self, lam: np.ndarray | float) -> np.ndarray:
        """``d²q/dλ²``, shape (M, 2), chart units (0 for a straight segment)."""
        d = self.degree
        if d < 2:
            return np.zeros((np.atleast_1d(lam).size, 2))
        return d * (d - 1) * (bernstein(d - 2, lam) @ np.diff(self.control, n=2, axis=0))


def bernstein(degree: int, lam: np.ndarray | float) -> np.ndarray:
    """The Bernstein basis ``C(d, k) λ^k (1 - λ)^(d - k)``, shape (M, d + 1), read-only.

    The planner evaluates every candidate path on the same dense grids (the adapted
    grid's samples, :func:`.to_timing.adapted_grid`), so the basis of a parameter
    array seen recently is reused (:func:`_basis`, keyed by its bytes): the powers
    were an eighth of a ``to`` run on the point-turn sequence, under the profiler.
    """
    t = np.atleast_1d(np.asarray(lam, float))
    if t.ndim != 1:
        raise ValueError("lam must be a scalar or a 1-D array")
    return _basis(int(degree), t.tobytes())


@lru_cache(maxsize=64)
def _basis(degree: int, lam_bytes: bytes) -> np.ndarray:
    """:func:`bernstein` of the parameters whose float64 bytes are ``lam_bytes``."""
    t = np.frombuffer(lam_bytes, dtype=float)[:, None]
    binomials, k, rest = _powers(degree)
    basis = binomials * t**k * (1.0 - t) ** rest
    basis.flags.writeable = False
    return basis


@lru_cache(maxsize=16)
def _powers(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``C(d, k)``, ``k`` and ``d - k`` for k = 0..d: the basis's constant factors."""
    k = np.arange(degree + 1)
    binomials = np.array([math.comb(degree, j) for j in range(degree + 1)], dtype=float)
    rest = degree - k
    for array in (binomials, k, rest):
        array.flags.writeable = False  # shared by every basis of this degree
    return binomials, k, rest


def elevated(path: BezierPath, degree: int) -> BezierPath:
    """The same curve as a Bézier of a higher ``degree`` (degree elevation)."""
    control = path.control
    while control.shape[0] - 1 < degree:
        d = control.shape[0] - 1
        w = (np.arange(1, d + 1) / (d + 1))[:, None]
        inner = w * control[:-1] + (1.0 - w) * control[1:]
        control = np.vstack([control[:1], inner, control[-1:]])
    return BezierPath(control)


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
    """Steering angles and their derivatives along a chart curve.

    docs/theory.md §3 with ``v = dq`` and ``a = ddq``: ``s' = J v`` and
    ``s'' = J a + g(q, v)``, ``g_i = (U vᵀ∇²W v - W vᵀ∇²U v)/r2
    - 2 (U Ẇ - W U̇)(U U̇ + W Ẇ)/r2²`` (:func:`_axis_derivatives`, compiled); the
    angles themselves are ``kinematics.angles_from_UW``'s. On a wheel itself
    (``r2 = 0``) the derivatives are NaN or inf.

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
    q, s_prime, s_second, U, W = _derivatives(positions, q, dq, ddq, chart, True)
    s = kin.angles_from_UW(U, W)
    nz = np.cos(q[:, 0]) if chart == kin.UNISPHERE else np.ones(q.shape[0])
    return s, s_prime, s_second, U, W, nz


def angle_rates(positions: np.ndarray, q: np.ndarray, dq: np.ndarray, chart: str) -> np.ndarray:
    """``s' = J v`` alone along a chart curve (:func:`angle_derivatives`' second output).

    Parameters
    ----------
    positions : (N, 2) ndarray
    q, dq : (M, 2) ndarray
    chart : str

    Returns
    -------
    (M, N) ndarray
        rad per unit of the curve parameter.
    """
    return _derivatives(positions, q, dq, None, chart, False)[1]


def _derivatives(positions, q, dq, ddq, chart: str, second: bool):
    """Shapes checked, outputs allocated, :func:`_axis_derivatives` run (compiled).

    Returns ``q`` (M, 2) and ``s'``, ``s''`` (unset when not ``second``), ``U``, ``W``,
    each (M, N).
    """
    if chart not in (kin.CARTESIAN, kin.UNISPHERE):
        raise ValueError(f"unknown chart {chart!r}")
    q = np.ascontiguousarray(np.asarray(q, float).reshape(-1, 2))
    v = np.ascontiguousarray(np.asarray(dq, float).reshape(-1, 2))
    a = v if ddq is None else np.ascontiguousarray(np.asarray(ddq, float).reshape(-1, 2))
    if v.shape != q.shape or a.shape != q.shape:
        raise ValueError("q, dq and ddq must have the same number of points")
    P = np.asarray(positions, float)
    shape = (q.shape[0], P.shape[0])
    s1, s2, U, W = (np.empty(shape) for _ in range(4))
    kernel = compiled(_axis_derivatives)
    kernel(
        np.ascontiguousarray(P[:, 0]),
        np.ascontiguousarray(P[:, 1]),
        q,
        v,
        a,
        chart == kin.UNISPHERE,
        second,
        s1,
        s2,
        U,
        W,
    )
    return q, s1, s2, U, W


def _axis_derivatives(wx, wy, q, v, a, unisphere, second, s1_out, s2_out, U_out, W_out):
    """The axis terms and the angles' path derivatives, a loop for numba.

    docs/theory.md §1 and §3: for the cartesian chart ``U = q_x - x_i``,
    ``W = q_y - y_i``; for the unisphere ``U = cos θ sin φ - x_i cos φ`` and
    ``W = sin θ sin φ - y_i cos φ`` with ``(φ, θ) = q``. Then ``s' = (U Ẇ - W U̇)/r2``
    and (when ``second``) ``s'' = (U Ẅ - W Ü + U vᵀ∇²W v - W vᵀ∇²U v)/r2 - 2 (U Ẇ -
    W U̇)(U U̇ + W Ẇ)/r2²``, ``r2 = U² + W²``. Written as scalars, in the order the
    vectorised formulas rounded (tests/test_timing_compiled.py compares it with
    itself interpreted).

    Parameters
    ----------
    wx, wy : (N,) ndarray
        Wheel positions, m, body frame.
    q, v, a : (M, 2) ndarray
        Chart points and their first and second derivatives along the curve (``a``
        unread unless ``second``).
    unisphere, second : bool
    s1_out, s2_out, U_out, W_out : (M, N) ndarray
        Written: ``s'``, ``s''`` (only when ``second``), ``U``, ``W``.
    """
    M, N = s1_out.shape
    sp = cp = st = ct = 0.0
    for m in range(M):
        q0, q1, v0, v1 = q[m, 0], q[m, 1], v[m, 0], v[m, 1]
        if unisphere:
            sp, cp = math.sin(q0), math.cos(q0)
            st, ct = math.sin(q1), math.cos(q1)
        for n in range(N):
            if unisphere:
                U = ct * sp - wx[n] * cp
                W = st * sp - wy[n] * cp
                dU0, dU1 = ct * cp + wx[n] * sp, -st * sp
                dW0, dW1 = st * cp + wy[n] * sp, ct * sp
                Ud = dU0 * v0 + dU1 * v1
                Wd = dW0 * v0 + dW1 * v1
            else:
                U, W = q0 - wx[n], q1 - wy[n]
                dU0 = dU1 = dW0 = dW1 = 0.0
                Ud, Wd = v0, v1
            r2 = U * U + W * W
            cross = U * Wd - W * Ud
            s1_out[m, n] = cross / r2
            U_out[m, n] = U
            W_out[m, n] = W
            if second:
                a0, a1 = a[m, 0], a[m, 1]
                if unisphere:
                    Ua = dU0 * a0 + dU1 * a1
                    Wa = dW0 * a0 + dW1 * a1
                    vHU = -U * v0 * v0 - 2.0 * st * cp * v0 * v1 - ct * sp * v1 * v1
                    vHW = -W * v0 * v0 + 2.0 * ct * cp * v0 * v1 - st * sp * v1 * v1
                else:  # U, W affine in q
                    Ua, Wa, vHU, vHW = a0, a1, 0.0, 0.0
                s2_out[m, n] = (U * Wa - W * Ua + U * vHW - W * vHU) / r2 - 2.0 * cross * (
                    U * Ud + W * Wd
                ) / (r2 * r2)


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

    * a wheel angle leaves ``[min_angle, max_angle]`` (by more than
      ``kinematics.ON_STOP`` when followed from ``reference``);
    * some ``W_i`` changes sign: the ICR crosses wheel i's frontier, and the wheel
      would pass its ±90° stop (in point-turn mode this keeps the ICR inside the
      strip between the wheel rows). Within ``ON_STOP`` of its stop a wheel is on it
      and has no sign, as in ``kinematics.straight_path_problem``;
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
    # A wheel whose W takes both signs crosses its frontier. Within ON_STOP of its ±90°
    # stop a wheel is on it and counts as neither sign, as in the load-time check
    # (kinematics.straight_path_problem): a target a hair past a frontier is reached
    # on the stop, within ON_STOP, by every controller alike.
    off_stop = ~kin.on_stop(U, W)
    crossing = np.any(off_stop & (W > 0), axis=0) & np.any(off_stop & (W < 0), axis=0)
    if np.any(crossing):
        return f"the path crosses the frontier of wheel {int(np.flatnonzero(crossing)[0])}"
    if reference is None:
        bad = ~kin.axis_in_range(s, limits)
    else:
        s = kin.continuous_angles(U, W, reference)
        bad = (s < limits.min_angle - kin.ON_STOP) | (s > limits.max_angle + kin.ON_STOP)
    if np.any(bad):
        return f"the path takes wheel {int(np.flatnonzero(np.any(bad, axis=0))[0])} out of range"
    return None


def chord_frame(q0: np.ndarray, q1: np.ndarray, qdot0: np.ndarray) -> tuple[float, np.ndarray]:
    d = q1 - q0
    D = float(np.hypot(*d))
    speed = float(np.hypot(*qdot0))
    if D > 1e-9:
        return D, d / D
    if speed > 0.0:
        return max(5.0 * speed, 1e-3), qdot0 / speed
    return 1e-3, np.array([1.0, 0.0])


def bezier_from_params(
    z: np.ndarray, q0: np.ndarray, q1: np.ndarray, qdot0: np.ndarray, moving: bool
) -> tuple[BezierPath, float]:
    """Control points from the optimiser's parameters; returns the path and ``λ̇(0)``.

    At rest ``z = (a1, b1, a2, b2)``: ``P1 = q0 + D((1/3 + a1) e + b1 e⊥)``,
    ``P2 = q0 + D((2/3 + a2) e + b2 e⊥)`` with ``e`` the unit chord and ``D`` its length;
    ``z = 0`` is the straight path. Moving, ``z = (r, a2, b2)``: ``P1 = q0 + ρ D v̂``
    with ``ρ = exp(r)/3`` and ``v̂`` the start velocity's direction, so the start
    tangent matches the current ICR velocity and ``λ̇(0) = |q̇0| / (3 ρ D)``.
    """
    D, e = chord_frame(q0, q1, qdot0)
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
