"""Steering controllers: the paper's synchronized method (SM) and naive method (NM).

Every controller implements ``Controller``: the simulation tells it the rover, the
mode and the initial angles, then each period it hands over the measurement and the
current target and gets a ``Command`` back. Nothing here does I/O.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from . import kinematics as kin
from .actuators import ramp_command
from .estimation import DriveObserver, FaultDetector, IcrEKF, default_process_noise
from .model import POINT_TURN, Rover

SATURATION_POLYGON = "polygon"
SATURATION_PAPER = "paper"
SATURATIONS = (SATURATION_POLYGON, SATURATION_PAPER)

#: Periods ahead at which SM checks the wheel rates of its desired ICR velocity.
LOOKAHEAD_STEPS = (2, 4, 8, 12)

#: Samples of the straight chart path used to measure each wheel's remaining travel.
TRAVEL_SAMPLES = 9

#: Mean NIS per degree of freedom above which a failing chi-square test counts as
#: divergence.
DIVERGENCE_NIS_RATIO = 4.0

#: 1-sigma uncertainty of the steering angles right after homing, rad.
HOMED_ANGLE_STD = 1e-4


@dataclass(frozen=True)
class Measurement:
    """What the controller sees at the start of a period.

    Attributes
    ----------
    t : float
        Time, s.
    angle : (N,) ndarray
        Measured steering angles, rad; NaN where no measurement arrived.
    rate : (N,) ndarray
        Measured steering rates, rad/s; NaN where missing.
    """

    t: float
    angle: np.ndarray
    rate: np.ndarray


@dataclass(frozen=True)
class Target:
    """The current target: homogeneous ICR ``n`` (3,) and the event's drive speed."""

    n: np.ndarray
    speed: float
    t: float


@dataclass(frozen=True)
class ChartState:
    """An ICR state in a chart: ``q`` (2,) and ``qdot`` (2,), chart units and per s."""

    chart: str
    q: np.ndarray
    qdot: np.ndarray

    @property
    def n(self) -> np.ndarray:
        return kin.canonical_n(kin.n_from_q(self.q, self.chart))


@dataclass(frozen=True)
class Command:
    """A controller's output for one period.

    Attributes
    ----------
    rate : (N,) ndarray
        Commanded steering speeds ``omega_c``, rad/s, as the controller asks for them
        (the actuator may clip them).
    angle : (N,) ndarray
        Planned steering angles at the end of the period, rad; NaN where none.
    icr : (3,) ndarray
        The ICR the drive speeds are synchronized to (MATH.md §8).
    plan : ChartState or None
        The planned ICR state at the end of the period (SM only).
    infeasible : bool
        True when no ICR acceleration met every limit and the least-violating one
        was taken (MATH.md §4).
    active : (N,) ndarray of bool or None
        Wheels the controller still uses; None means all.
    estimate : ChartState or None
        The ICR estimate the controller used this period (EKF, paper §III).
    estimate_cov : (4, 4) ndarray or None
        Its covariance, chart units.
    detections : tuple of (int, str)
        Wheels deactivated this period, with the reason.
    """

    rate: np.ndarray
    angle: np.ndarray
    icr: np.ndarray
    plan: ChartState | None = None
    infeasible: bool = False
    active: np.ndarray | None = None
    estimate: ChartState | None = None
    estimate_cov: np.ndarray | None = None
    detections: tuple[tuple[int, str], ...] = ()


class Controller(Protocol):
    """The interface every steering controller implements."""

    name: str

    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        """Start from rest at ``initial_angles`` (N,) rad, aligned to ``target``."""

    def set_target(self, target: Target) -> None:
        """A new event arrived: steer toward ``target`` from the current state."""

    def step(self, measurement: Measurement) -> Command:
        """Compute this period's command."""


# ---------------------------------------------------------------------------
# Feasible ICR accelerations (MATH.md §4)
# ---------------------------------------------------------------------------


def max_accel_along(J: np.ndarray, g: np.ndarray, direction: np.ndarray, A_max: float):
    """Largest ``alpha >= 0`` with ``|g_i + alpha J_i·d| <= A_max`` for all i.

    The corrected eq. 5-6 (MATH.md §4): the bound is the minimum over the wheels.

    Parameters
    ----------
    J : (N, 2) ndarray
        Jacobian, rad per chart unit.
    g : (N,) ndarray
        Second-order term, rad/s^2.
    direction : (2,) ndarray
        Unit direction ``d`` of the ICR acceleration in the chart.
    A_max : float
        rad/s^2.

    Returns
    -------
    alpha_max : float
        Chart units per s^2; negative when no acceleration along ``d`` is feasible.
    """
    c = J @ direction
    bound = math.inf
    tiny = 1e-12
    for ci, gi in zip(c, g, strict=True):
        if ci > tiny:
            bound = min(bound, (A_max - gi) / ci)
        elif ci < -tiny:
            bound = min(bound, (A_max + gi) / (-ci))
        elif abs(gi) > A_max:
            return -1.0
    return bound


def project_to_polygon(a_des: np.ndarray, G: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, bool]:
    """Point of ``{a : G a <= h}`` nearest (Euclidean) to ``a_des``, in 2-D.

    The optimum of a 2-D convex projection lies at ``a_des`` itself, at its
    projection onto one constraint line, or at a vertex, so all candidates are
    enumerated. An empty polygon returns the point that minimises the largest
    violation (a 3-variable LP) and ``False``.

    Parameters
    ----------
    a_des : (2,) ndarray
    G : (M, 2) ndarray
    h : (M,) ndarray

    Returns
    -------
    a : (2,) ndarray
    feasible : bool
    """
    norms = np.linalg.norm(G, axis=1)
    keep = norms > 1e-12
    if not np.all(h[~keep] >= -1e-12):
        return _least_violation(G[keep], h[keep], norms[keep]), False
    G = G[keep] / norms[keep, None]
    h = h[keep] / norms[keep]
    tol = 1e-10 * max(1.0, float(np.max(np.abs(h))) if h.size else 1.0)
    if h.size == 0 or np.all(G @ a_des <= h + tol):
        return a_des.copy(), True
    # Projections onto each line.
    cand = [a_des[None, :] - (G @ a_des - h)[:, None] * G]
    # Vertices of every pair of lines.
    i, j = np.triu_indices(G.shape[0], k=1)
    det = G[i, 0] * G[j, 1] - G[i, 1] * G[j, 0]
    ok = np.abs(det) > 1e-12
    i, j, det = i[ok], j[ok], det[ok]
    vx = (h[i] * G[j, 1] - h[j] * G[i, 1]) / det
    vy = (G[i, 0] * h[j] - G[j, 0] * h[i]) / det
    cand.append(np.column_stack([vx, vy]))
    cand = np.vstack(cand)
    feasible = np.all(cand @ G.T <= h[None, :] + tol, axis=1)
    if not np.any(feasible):
        return _least_violation(G, h, np.ones(G.shape[0])), False
    cand = cand[feasible]
    best = int(np.argmin(np.sum((cand - a_des) ** 2, axis=1)))
    return cand[best], True


def _least_violation(G: np.ndarray, h: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``argmin_a max_k (G_k a - h_k)``, bounded, via a small LP."""
    from scipy.optimize import linprog  # rare path: keep scipy out of the hot import

    M = G.shape[0]
    c = np.array([0.0, 0.0, 1.0])
    A_ub = np.column_stack([G, -np.ones(M)])
    res = linprog(c, A_ub=A_ub, b_ub=h, bounds=[(None, None), (None, None), (0, None)])
    if res.status != 0:
        return np.zeros(2)
    return res.x[:2]


# ---------------------------------------------------------------------------
# The synchronized method (paper §II)
# ---------------------------------------------------------------------------


def potential_field(
    q: np.ndarray, target_q: np.ndarray, epsilon: float, reference_distance: float
) -> np.ndarray:
    """Artificial force ``f_p = f_a + f_r`` on the ICR in point-turn mode (eq. 7).

    ``f_a = p̂ - p`` attracts to the target; ``f_r = (0, -epsilon y)`` pushes toward
    the lateral centre and is reduced linearly with the distance to the target
    (paper §II-B), reaching full strength at ``reference_distance``.

    Parameters
    ----------
    q : (..., 2) ndarray
        ICR positions ``(x, y)``, m, body frame.
    target_q : (2,) ndarray
        Target ICR, m.
    epsilon : float
        Repulsion strength, 1/m... dimensionless gain on the lateral offset.
    reference_distance : float
        Distance at which the repulsion is not reduced, m (the transition's start).

    Returns
    -------
    ndarray, same shape as ``q``
        Force in m (it multiplies ``K_v`` to give a velocity).
    """
    q = np.asarray(q, dtype=float)
    f = np.asarray(target_q, dtype=float) - q
    d = np.linalg.norm(f, axis=-1)
    scale = np.minimum(1.0, d / max(reference_distance, 1e-9))
    fr = np.zeros_like(q)
    fr[..., 1] = -epsilon * q[..., 1] * scale
    return f + fr


@dataclass(frozen=True)
class SMOptions:
    """Options of the synchronized method.

    Attributes
    ----------
    saturation : str
        ``"polygon"`` (default): project the desired ICR acceleration onto the
        polygon of accelerations that meet both the acceleration limit and the
        next-step speed limit (MATH.md §4). ``"paper"``: the paper's rule, the
        largest acceleration along the field direction (eq. 5-6), then scale the
        velocity after integrating (§II-A).
    margin : float
        Fraction of both limits held in reserve (MATH.md §4 suggests 10%).
    braking : float
        Fraction of the (reduced) acceleration limit planned for braking onto the
        target (polygon variant only); the rest absorbs the ``g`` term.
    estimator : bool
        Feed back the EKF estimate of the ICR (paper §III-A, the default), or the
        controller's own plan (exact only without noise).
    fault_detection : bool
        Deactivate a wheel whose angle persistently disagrees with the estimated
        ICR (needs the estimator).
    process_accel_std : float
        White-acceleration process noise of the EKF, chart units per s^2. The
        prediction is the controller's own plan, which the ramped drives follow
        exactly, so it is small: a large value lets sensor noise into the plan and
        asks the drives for accelerations they do not have.
    divergence_threshold : float
        Chi-square probability of the windowed NIS above which the filter counts
        as diverged and is re-initialized (§III-B).
    """

    saturation: str = SATURATION_POLYGON
    margin: float = 0.1
    braking: float = 0.7
    estimator: bool = True
    fault_detection: bool = True
    process_accel_std: float = 0.002
    divergence_threshold: float = 1.0 - 1e-9


class SynchronizedController:
    """The paper's synchronized method (SM): §II-A to §II-D.

    Each period: potential field (eq. 7, point-turn only) → nested P-controller
    (eq. 8) → saturation to the feasible ICR accelerations (eq. 4-6, MATH.md §4) →
    bilinear integration → planned angles (eq. 1-2) → ramp commands (eq. 9).

    The ICR state fed back is the controller's own plan until an estimator is
    attached; the drives' current angles come from a ``DriveObserver``.
    """

    name = "sm"

    def __init__(self, rover: Rover, mode: str, options: SMOptions | None = None) -> None:
        self.rover = rover
        self.mode = mode
        self.options = options or SMOptions()
        if self.options.saturation not in SATURATIONS:
            raise ValueError(f"unknown saturation {self.options.saturation!r}")
        self.chart = kin.chart_for_mode(mode)
        self.positions = rover.positions
        self.limits = rover.steering
        self.gains = rover.controller
        self.T = rover.controller.T
        self.active = np.ones(rover.n_wheels, dtype=bool)
        self.state: ChartState | None = None
        self.target: Target | None = None
        self.target_q: np.ndarray | None = None
        self.reference_distance = 1.0
        self.observer: DriveObserver | None = None

    # -- interface ---------------------------------------------------------
    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        q = kin.q_from_n(target.n, self.chart)
        self.state = ChartState(self.chart, q, np.zeros(2))
        noise = self.rover.sensors
        # The run starts from the homed, aligned steering (the drives' own encoders
        # after homing), so the observer starts from it with a small variance.
        self.observer = DriveObserver(
            initial_angles, self.limits, self.T, noise.angle_noise**2,
            initial_variance=HOMED_ANGLE_STD**2,
        )
        self.ekf = None
        self.detector = None
        self.reinitializations = 0
        self._nis_ratio: deque[float] = deque(maxlen=5)
        if self.options.estimator:
            # Eq. 9 meets the planned angle at the end of each period but not the
            # planned rate: the ramp leaves a rate ripple of up to A_max T / 2 and an
            # angle ripple of A_max T² / 8 inside the period. Below those the
            # measurement model is not exact, so they floor R.
            ripple_rate = 0.5 * self.limits.max_accel * self.T
            ripple_angle = 0.125 * self.limits.max_accel * self.T**2
            self.ekf = IcrEKF(
                self.positions,
                self.chart,
                self.T,
                max(noise.angle_noise, ripple_angle) ** 2,
                max(noise.rate_noise, ripple_rate) ** 2,
                default_process_noise(self.chart, self.T, self.options.process_accel_std),
            )
            if self.options.fault_detection:
                self.detector = FaultDetector(self.rover.n_wheels, noise.angle_noise)
        self.set_target(target)

    def set_target(self, target: Target) -> None:
        self.target = target
        self.target_q = kin.q_from_n(target.n, self.chart, near=self.state.q)
        self._target_angles = kin.steering_angles_from_n(self.positions, target.n)
        self.reference_distance = float(np.linalg.norm(self.target_q - self.state.q))

    def step(self, measurement: Measurement) -> Command:
        angle_now = self.observer.update(measurement.angle)
        detections: tuple[tuple[int, str], ...] = ()
        estimate = cov = None
        if self.ekf is not None:
            estimate, cov, detections = self._estimate(measurement)
            state = estimate
        else:
            state = self.state
        a, infeasible = self._acceleration(state)
        qdot_next = state.qdot + self.T * a
        if self.options.saturation == SATURATION_PAPER:
            qdot_next = self._scale_velocity(state.q, qdot_next)
        q_next = state.q + 0.5 * self.T * (state.qdot + qdot_next)
        plan = ChartState(self.chart, q_next, qdot_next)
        planned = kin.steering_angles(self.positions, q_next, self.chart)
        rate = ramp_command(planned - angle_now, self.observer.profile_rate, self.limits, self.T)
        rate = np.where(self.active, rate, 0.0)
        self.observer.predict(rate)
        self.state = plan
        if self.ekf is not None:
            # The prediction is the controller's plan (paper §III-A).
            self.ekf.predict(np.concatenate([q_next, qdot_next]))
        return Command(
            rate=rate,
            angle=np.where(self.active, planned, np.nan),
            icr=(estimate or plan).n,
            plan=plan,
            infeasible=infeasible,
            active=self.active.copy(),
            estimate=estimate,
            estimate_cov=cov,
            detections=detections,
        )

    def _initialize(self, measurement: Measurement, usable: np.ndarray, near: np.ndarray) -> None:
        """§III-B initialization, keeping the previous state if the data cannot give one.

        A fit that lands on a wheel or (in point turn) at infinity has no finite
        chart state; the filter then carries on from its prediction.
        """
        if np.count_nonzero(usable) < 2:
            return
        previous = (self.ekf.x.copy(), self.ekf.P.copy(), self.ekf.initialized)
        try:
            x = self.ekf.initialize(measurement.angle, measurement.rate, usable, near=near)
            ok = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(self.ekf.P)))
        except (ValueError, np.linalg.LinAlgError):
            ok = False
        if not ok and previous[2]:
            self.ekf.set_state(previous[0], previous[1])

    def _estimate(self, measurement: Measurement):
        """EKF update (or §III-B initialization) and fault detection."""
        ekf = self.ekf
        z = np.concatenate([measurement.angle, measurement.rate])
        usable = self.active & np.isfinite(measurement.angle) & np.isfinite(measurement.rate)
        if not ekf.initialized:
            self._initialize(measurement, usable, self.state.q)
        else:
            ekf.update(z, self.active)
            if ekf.dof:
                self._nis_ratio.append(ekf.nis / ekf.dof)
            # Diverged: the windowed NIS fails the chi-square test *and* is several
            # times its expectation. The drives' own small corrections and the ramp
            # ripple are not in the measurement model, so the test alone fires on a
            # healthy filter, and every re-initialization jolts the plan.
            if (
                ekf.diverged(self.options.divergence_threshold)
                and len(self._nis_ratio) == self._nis_ratio.maxlen
                and float(np.mean(self._nis_ratio)) > DIVERGENCE_NIS_RATIO
            ):
                self.reinitializations += 1
                self._nis_ratio.clear()
                self._initialize(measurement, usable, self.state.q)
        if not ekf.initialized:
            return None, None, ()
        detections = ()
        if self.detector is not None:
            expected = kin.steering_angles(self.positions, ekf.q, self.chart)
            wheel = self.detector.update(measurement.angle - expected, self.active)
            if wheel is not None:
                self.active[wheel] = False
                detections = ((wheel, self.detector.reason),)
                # Re-fit without the wheel, so its pull on the estimate goes at once.
                self._initialize(measurement, usable & self.active, ekf.q)
        estimate = ChartState(self.chart, ekf.q.copy(), ekf.qdot.copy())
        return estimate, ekf.P.copy(), detections

    # -- internals ---------------------------------------------------------
    def _acceleration(self, state: ChartState) -> tuple[np.ndarray, bool]:
        g_kv, g_ka = self.gains.kv, self.gains.ka
        if self.mode == POINT_TURN:
            force = potential_field(
                state.q, self.target_q, self.gains.repulsion, self.reference_distance
            )
        else:
            force = self.target_q - state.q
        P = self.positions[self.active]
        J, g = kin.jacobian_and_second_order(P, state.q, state.qdot, self.chart)
        A = (1.0 - self.options.margin) * self.limits.max_accel
        Om = (1.0 - self.options.margin) * self.limits.max_rate
        v_des = g_kv * force
        if self.options.saturation == SATURATION_PAPER:
            a_des = g_ka * (v_des - state.qdot)
            norm = float(np.linalg.norm(a_des))
            if norm < 1e-15:
                return np.zeros(2), False
            d = a_des / norm
            alpha = max_accel_along(J, g, d, A)
            if alpha >= 0.0:
                return d * min(norm, alpha), False
            G = np.vstack([J, -J])
            h = np.concatenate([A - g, A + g])
            return project_to_polygon(np.zeros(2), G, h)[0], True
        # The speed limit binds at the *next* ICR position: J changes along the path,
        # and evaluating it here lets the wheel rates outrun Omega_max (MATH.md §4).
        q_ahead = state.q + self.T * state.qdot
        J1 = kin.jacobian(P, q_ahead, self.chart)
        J1v = J1 @ state.qdot
        # Ask only for an ICR speed the wheels can reach, keeping the field's
        # direction; otherwise the projection trades direction for speed and the ICR
        # leaves the field's path toward a frontier.
        # Each wheel must also be able to stop on its target angle: cap its implied
        # rate at the braking speed sqrt(2 A |Δs|), as a ramped drive's own trapezoid
        # does (MATH.md §7), so the P-controller's tail does not overshoot.
        # "Remaining" is the angle each wheel still turns along the straight chart
        # path to the target (its total variation), not the plain difference: a
        # wheel that must swing out and back would otherwise stall the whole ICR.
        remaining = self._remaining_travel(P, state.q)
        cap = np.minimum(Om, np.sqrt(2.0 * self.options.braking * A * remaining))
        implied = np.abs(J1 @ v_des)
        # Look ahead along the desired velocity too: where J grows along the path
        # (the ICR passing near a wheel) the speed must come down before the wheel
        # rate does, since braking takes Omega_max / A_max (about 5 s here). The
        # look-ahead uses the speed the wheels allow now and stops at the target.
        speed = float(np.linalg.norm(v_des))
        if speed > 0.0:
            reachable = speed * min(1.0, float(np.min(cap / np.maximum(implied, 1e-300))))
            distance = float(np.linalg.norm(self.target_q - state.q))
            heading = v_des / speed
            for k in LOOKAHEAD_STEPS:
                ahead = min(k * self.T * reachable, distance)
                Jk = kin.jacobian(P, state.q + ahead * heading, self.chart)
                implied = np.maximum(implied, np.abs(Jk @ v_des))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(implied > cap, cap / implied, 1.0)
        v_des = v_des * float(np.min(ratio))
        a_des = g_ka * (v_des - state.qdot)
        G_accel = np.vstack([J, -J])
        h_accel = np.concatenate([A - g, A + g])
        G = np.vstack([G_accel, self.T * J1, -self.T * J1])
        h = np.concatenate([h_accel, Om - J1v, Om + J1v])
        a, feasible = project_to_polygon(a_des, G, h)
        if not feasible:
            # Keep the acceleration limit, which the drives cannot exceed, and let the
            # speed use its margin: the least violation of all constraints at once
            # would disregard a_des and can steer the ICR toward a frontier.
            a, _ = project_to_polygon(a_des, G_accel, h_accel)
        return a, not feasible

    def _remaining_travel(self, P: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Total angle each wheel turns along the straight chart path to the target."""
        lam = np.linspace(0.0, 1.0, TRAVEL_SAMPLES)
        qs = q[None, :] + lam[:, None] * (self.target_q - q)[None, :]
        angles = np.array([kin.steering_angles(P, qi, self.chart) for qi in qs])
        return np.sum(np.abs(np.diff(angles, axis=0)), axis=0)

    def _scale_velocity(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """The paper's post-hoc speed scaling (§II-A): exact since eq. 3 is linear."""
        J = kin.jacobian(self.positions[self.active], q, self.chart)
        peak = float(np.max(np.abs(J @ qdot)))
        Om = (1.0 - self.options.margin) * self.limits.max_rate
        return qdot * (Om / peak) if peak > Om else qdot


# ---------------------------------------------------------------------------
# The naive method (eq. 15, MATH.md §7)
# ---------------------------------------------------------------------------


class NaiveController:
    """The paper's naive method (NM), eq. 15, with the braking cap of MATH.md §7.

    ``omega_c,i = Omega_max Δs_i / max_j |Δs_j|``, each capped at its braking speed
    ``sqrt(2 A_max |Δs_i|)``. ``Δs`` is the plain difference to the target angles
    from the measured angles, never wrapped.
    """

    name = "nm"

    def __init__(self, rover: Rover, mode: str) -> None:
        self.rover = rover
        self.mode = mode
        self.positions = rover.positions
        self.limits = rover.steering
        self.active = np.ones(rover.n_wheels, dtype=bool)
        self.target: Target | None = None
        self.target_angles: np.ndarray | None = None
        self._last_angle: np.ndarray | None = None
        self._fit_n: np.ndarray | None = None

    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        self._last_angle = np.asarray(initial_angles, float).copy()
        self._fit_n = target.n
        self.set_target(target)

    def set_target(self, target: Target) -> None:
        self.target = target
        self.target_angles = kin.steering_angles_from_n(self.positions, target.n)

    def step(self, measurement: Measurement) -> Command:
        angle = np.where(np.isfinite(measurement.angle), measurement.angle, self._last_angle)
        self._last_angle = angle
        delta = np.where(self.active, self.target_angles - angle, 0.0)
        peak = float(np.max(np.abs(delta)))
        if peak < 1e-12:
            rate = np.zeros_like(delta)
        else:
            rate = self.limits.max_rate * delta / peak
            cap = np.sqrt(2.0 * self.limits.max_accel * np.abs(delta))
            rate = np.sign(rate) * np.minimum(np.abs(rate), cap)
        P = self.positions[self.active]
        self._fit_n = kin.fit_icr(P, angle[self.active], n0=self._fit_n, iterations=5)
        return Command(
            rate=rate, angle=np.where(self.active, self.target_angles, np.nan), icr=self._fit_n
        )


def closed_loop_poles(kv: float, ka: float, T: float) -> dict:
    """Poles of the nested P-controller without saturation (eq. 8, MATH.md §5).

    ``G(z) = Kv Ka T²(z+1) / (2z² + (Kv Ka T² - 4 + 2 Ka T) z + Ka (Kv T² - 2T) + 2)``.

    Parameters
    ----------
    kv, ka : float
        Gains, 1/s.
    T : float
        Sample period, s.

    Returns
    -------
    dict
        ``poles`` as ``[re, im]`` pairs, ``stable`` (both inside the unit circle) and
        ``no_overshoot`` (both real and positive).
    """
    coeffs = [2.0, kv * ka * T * T - 4.0 + 2.0 * ka * T, ka * (kv * T * T - 2.0 * T) + 2.0]
    roots = np.roots(coeffs)
    real = bool(np.all(np.abs(roots.imag) < 1e-12))
    return {
        "kv": kv,
        "ka": ka,
        "T": T,
        "poles": [[float(r.real), float(r.imag)] for r in sorted(roots, key=lambda r: -r.real)],
        "stable": bool(np.all(np.abs(roots) < 1.0)),
        "no_overshoot": real and bool(np.all(roots.real > 0.0)),
    }


CONTROLLERS = ("sm", "nm", "to")


def make_controller(name: str, rover: Rover, mode: str, **options) -> Controller:
    """Build a controller by its short name: ``sm``, ``nm`` or ``to`` (time-optimal)."""
    if name == "sm":
        return SynchronizedController(rover, mode, SMOptions(**options))
    if name == "to":
        from .optimal import TimeOptimalController, TOOptions

        return TimeOptimalController(rover, mode, TOOptions(**options))
    if name == "nm":
        if options:
            raise ValueError(f"controller 'nm' takes no options, got {sorted(options)}")
        return NaiveController(rover, mode)
    raise ValueError(f"unknown controller {name!r}; expected one of {', '.join(CONTROLLERS)}")
