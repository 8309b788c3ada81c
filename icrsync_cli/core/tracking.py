"""ICR tracking for a controller: the EKF of paper §III in the closed loop, with its
start, divergence handling, fault detection and reactivation.

A controller that closes its loop on the estimated ICR (``sm``, ``to``) owns one
``IcrTracker``: each period it calls ``update`` with the measurement before planning,
and ``predict`` with what its drives will do afterwards ("the prediction of the state
is taken from the controller output", §III-A).

**What the prediction and its noise stand for** (``docs/results.md``, "Tracking in
the loop"). Each drive turns by its ramp from the angle its ``DriveObserver``
believes to the planned one, so after the period it is off the plan by that
observer's error, whatever the error of the estimate the plan came from. The prior
is therefore the ICR state that fits the drives' predicted angles and rates, and its
covariance is the observer errors mapped into the chart
(``estimation.execution_covariance``), not ``F P Fᵀ + Q``: the estimate's error does
not carry over, because the plant follows the plan and the drives close their own
loops. ``EXECUTION_ACCEL_STD`` adds a white acceleration for what that leaves out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics as kin
from .estimation import (
    FaultDetector,
    IcrEKF,
    default_process_noise,
    execution_covariance,
)
from .model import Rover

#: Windowed-NIS chi-square probability above which the filter counts as diverged
#: (and is re-initialized from the measurements, §III-B). The filter is consistent
#: in the loop, so the test alone is calibrated: 1e-9 false alarms per window.
DIVERGENCE_THRESHOLD = 1.0 - 1e-9

#: White-acceleration standard deviation added to the execution covariance, chart
#: units per s²: what the drives execute that the model of their error leaves out
#: (linearization of the fit; otherwise the prior would have rank 2).
EXECUTION_ACCEL_STD = 1e-5

#: Angle model error the fault gate allows for besides ``S_ii``, rad (see ``update``).
GATE_FLOOR = 0.004

#: Fewest measured wheels from which the filter starts (the ICR is a point: two
#: steering axes fix it).
MIN_START_WHEELS = 2


@dataclass(frozen=True)
class Track:
    """One period's output of ``IcrTracker.update``.

    Attributes
    ----------
    x : (4,) ndarray
        ``[q, q̇]`` in the chart (the posterior).
    P : (4, 4) ndarray
        Its covariance.
    detections : tuple of (int, str)
        Wheels deactivated now, with the reason.
    reactivations : tuple of (int, str)
        Wheels let back now, with the reason.
    """

    x: np.ndarray
    P: np.ndarray
    detections: tuple[tuple[int, str], ...] = ()
    reactivations: tuple[tuple[int, str], ...] = ()


class IcrTracker:
    """EKF in the loop, wheel deactivation and reactivation for one controller.

    Parameters
    ----------
    rover : Rover
        Geometry, limits and the ``sensors`` noise that sets ``R``.
    chart : str
        The mode's chart.
    initial_q : (2,) ndarray
        The homed ICR the wheels start aligned to, chart units.
    initial_variance : float
        Variance of each homed steering angle, rad².
    fault_detection : bool
        Deactivate a wheel whose angle persistently disagrees with the prediction
        (and let it back when it agrees again).

    Attributes
    ----------
    active : (N,) ndarray of bool
        Wheels in use; the controller shares this array.
    started : bool
        Whether enough wheels have been measured to start (before that the
        controller holds); ``status`` says why not.
    reinitializations : int
        How often divergence forced a §III-B re-initialization.
    normalized_innovation : (N,) ndarray
        The last update's prior angle innovations squared over their variance
        ``S_ii`` (NaN where missing): chi-square(1) draws for a consistent filter.
    """

    def __init__(
        self,
        rover: Rover,
        chart: str,
        initial_q: np.ndarray,
        initial_variance: float,
        fault_detection: bool,
    ) -> None:
        noise = rover.sensors
        T = rover.controller.T
        A = rover.steering.max_accel
        # The measurement model is exact at the period ends the sensors sample, but
        # a drive between two samples is not on the ICR: its angle ripples by up to
        # A_max T² / 8. That floors R, so exact sensors do not make the gate zero.
        self.ekf = IcrEKF(
            rover.positions,
            chart,
            T,
            max(noise.angle_noise, 0.125 * A * T**2) ** 2,
            max(noise.rate_noise, 0.5 * A * T) ** 2,
            default_process_noise(chart, T, EXECUTION_ACCEL_STD),
        )
        self.positions = rover.positions
        self.chart = chart
        self.N = rover.n_wheels
        self.detector = FaultDetector(rover.n_wheels) if fault_detection else None
        self.active = np.ones(rover.n_wheels, dtype=bool)
        self.reinitializations = 0
        self.started = False
        self.status = ""
        self._offset = np.zeros(2 * self.N)
        self.normalized_innovation = np.full(self.N, np.nan)
        x0 = np.concatenate([np.asarray(initial_q, dtype=float), np.zeros(2)])
        self._prior = self.ekf.predicted(x0)
        variance = np.full(self.N, float(initial_variance))
        self.ekf.set_state(x0, self._prior_cov(self._prior[1], variance))

    @property
    def offset(self) -> np.ndarray:
        """The model offset the next update uses, (2N,) rad and rad/s (``predict``)."""
        return self._offset.copy()

    def update(self, angle: np.ndarray, rate: np.ndarray, near: np.ndarray) -> Track | None:
        """Fold in one measurement; None while too few wheels have been measured.

        Parameters
        ----------
        angle, rate : (N,) ndarray
            Measured steering angles (rad) and rates (rad/s); NaN where missing.
        near : (2,) ndarray
            The controller's current chart state, for the representative of a
            re-initialization.
        """
        measured = int(np.count_nonzero(np.isfinite(angle) & self.active))
        if not self.started:
            if measured < MIN_START_WHEELS:
                self.status = (
                    f"holding: {measured} of {self.N} wheels measured, the ICR filter "
                    f"needs at least {MIN_START_WHEELS}"
                )
                return None
            self.started = True
            self.status = ""
        ekf = self.ekf
        detections, reactivations = self._check_wheels(angle)
        ekf.update(
            np.concatenate([angle, rate]),
            None if self.active.all() else self.active,
            self._offset,
        )
        if ekf.diverged(DIVERGENCE_THRESHOLD):
            self.reinitializations += 1
            self._initialize(angle, rate, near)
        return Track(ekf.x, ekf.P, detections, reactivations)

    def predict(
        self,
        q_plan: np.ndarray,
        qdot_plan: np.ndarray,
        angle: np.ndarray,
        rate: np.ndarray,
        angle_variance: np.ndarray,
    ) -> None:
        """Predict from what the drives will do this period (§III-A).

        Parameters
        ----------
        q_plan, qdot_plan : (2,) ndarray
            The controller's planned chart state at the end of the period.
        angle, rate : (N,) ndarray
            The drives' predicted angles (rad) and rates (rad/s) at the end of the
            period (``DriveObserver`` after its ``predict``).
        angle_variance : (N,) ndarray
            The variance of each drive's error against that prediction, rad²
            (``DriveObserver.error_variance``).
        """
        if not self.started:
            return
        act = self.active
        ekf, N = self.ekf, self.N
        q = np.asarray(q_plan, dtype=float)
        h, H = ekf.predicted(np.concatenate([q, np.zeros(2)]))
        J = H[:N, :2][act]
        if not np.isfinite(J).all():
            return  # a plan on a wheel: keep the last state
        # One Gauss-Newton step onto the predicted angles: q itself when every
        # drive reaches its planned angle. The velocity is the plan's: the ramps'
        # rate ripple about it is the offset below.
        q = q + _least_squares(J, kin.wrap_axis(angle - h[:N])[act])
        x = np.concatenate([q, np.asarray(qdot_plan, dtype=float)])
        h, H = ekf.predicted(x)
        # The drives' predicted angles and rates are the predicted measurement; the
        # part of them no ICR state explains is an offset of the model.
        offset = np.concatenate([kin.wrap_axis(angle - h[:N]), rate - h[N:]])
        both = np.concatenate([act, act])
        self._offset = np.where(both, offset, 0.0)
        variance = np.where(act, angle_variance, 0.0)
        self._prior = (h, H)
        ekf.predict(x, self._prior_cov(H, variance))

    # -- internals ------------------------------------------------------------
    def _prior_cov(self, H: np.ndarray, angle_variance: np.ndarray) -> np.ndarray:
        act = self.active
        J, M = H[: self.N, :2][act], H[self.N :, :2][act]
        return execution_covariance(J, M, angle_variance[act], self.ekf.Q)

    def _check_wheels(self, angle: np.ndarray):
        """Deactivate a wheel that disagrees with the prior, reactivate one that agrees.

        The residuals are the prior angle innovations with their variance ``S_ii``;
        a deactivated wheel's residual is taken against the ICR prediction alone.
        """
        ekf = self.ekf
        h, H = self._prior[0][: self.N], self._prior[1][: self.N]
        variance = np.einsum("ij,jk,ik->i", H, ekf.P, H) + ekf.r[: self.N]
        residual = kin.wrap_axis(angle - h - self._offset[: self.N])
        self.normalized_innovation = residual**2 / variance
        if self.detector is None:
            return (), ()
        detections: tuple[tuple[int, str], ...] = ()
        reactivations: tuple[tuple[int, str], ...] = ()
        # The gate also allows for what the model leaves out on a real plant (limits
        # below the declared ones until the controller has learned them, lag):
        # GATE_FLOOR rad in quadrature, which matters only with near-exact sensors.
        wheel = self.detector.update(residual, variance + GATE_FLOOR**2, self.active)
        if wheel is not None:
            self.active[wheel] = False
            detections = ((wheel, self.detector.reason),)
        for back in np.flatnonzero(self.detector.agreeing() & ~self.active).tolist():
            self.active[back] = True
            self.detector.rejoined(back)
            reactivations += (
                (
                    back,
                    f"reactivated: angle agrees with the estimated ICR for "
                    f"{self.detector.window} periods",
                ),
            )
        return detections, reactivations

    def _initialize(self, angle: np.ndarray, rate: np.ndarray, near: np.ndarray) -> None:
        """§III-B initialization, keeping the previous state if the data cannot give one.

        A fit that lands on a wheel or (in point turn) at infinity has no finite
        chart state; the filter then carries on from its prediction.
        """
        usable = self.active & np.isfinite(angle) & np.isfinite(rate)
        if np.count_nonzero(usable) < 2:
            return
        ekf = self.ekf
        previous = (ekf.x.copy(), ekf.P.copy())
        try:
            x = ekf.initialize(angle, rate, usable, near=near)
            ok = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(ekf.P)))
        except (ValueError, np.linalg.LinAlgError):
            ok = False
        if not ok:
            ekf.set_state(*previous)
        self._prior = ekf.predicted(ekf.x)
        self._offset = np.zeros(2 * self.N)


def _least_squares(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``argmin |A x - b|`` for a tall (m, 2) ``A`` of full rank, by the normal equations."""
    return np.linalg.solve(A.T @ A, A.T @ b)
