"""ICR tracking for a controller: the EKF of paper §III with its initialization,
divergence handling and fault detection.

A controller that closes its loop on the estimated ICR (``sm``, ``to``) owns one
``IcrTracker``: each period it calls ``update`` with the measurement before planning,
and ``predict`` with its planned next state afterwards ("the prediction of the state
is taken from the controller output", §III-A).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from . import kinematics as kin
from .estimation import FaultDetector, IcrEKF, default_process_noise
from .model import Rover

#: Mean NIS per degree of freedom above which a failing chi-square test counts as
#: divergence.
DIVERGENCE_NIS_RATIO = 4.0

#: Windowed-NIS chi-square probability above which the filter may count as diverged.
DIVERGENCE_THRESHOLD = 1.0 - 1e-9


class IcrTracker:
    """EKF, §III-B (re-)initialization and wheel deactivation for one controller.

    Parameters
    ----------
    rover : Rover
        Geometry, limits and the ``sensors`` noise that sets ``R``.
    chart : str
        The mode's chart.
    process_accel_std : float
        White-acceleration process noise, chart units per s^2. The prediction is the
        controller's own plan, which the ramped drives follow exactly, so it is
        small: a large value lets sensor noise into the plan.
    fault_detection : bool
        Deactivate a wheel whose angle persistently disagrees with the estimate.

    Attributes
    ----------
    active : (N,) ndarray of bool
        Wheels still in use; the controller shares this array.
    reinitializations : int
        How often divergence forced a §III-B re-initialization.
    """

    def __init__(
        self, rover: Rover, chart: str, process_accel_std: float, fault_detection: bool
    ) -> None:
        noise = rover.sensors
        T = rover.controller.T
        A = rover.steering.max_accel
        # Eq. 9 meets the planned angle at the end of each period but not the planned
        # rate: the ramp leaves a rate ripple of up to A_max T / 2 and an angle ripple
        # of A_max T² / 8. Below those the measurement model is not exact, so they
        # floor R.
        self.ekf = IcrEKF(
            rover.positions,
            chart,
            T,
            max(noise.angle_noise, 0.125 * A * T**2) ** 2,
            max(noise.rate_noise, 0.5 * A * T) ** 2,
            default_process_noise(chart, T, process_accel_std),
        )
        self.positions = rover.positions
        self.chart = chart
        self.detector = (
            FaultDetector(rover.n_wheels, noise.angle_noise) if fault_detection else None
        )
        self.active = np.ones(rover.n_wheels, dtype=bool)
        self.reinitializations = 0
        self._nis_ratio: deque[float] = deque(maxlen=5)

    def update(
        self, angle: np.ndarray, rate: np.ndarray, near: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray | None, tuple[tuple[int, str], ...]]:
        """Fold in one measurement; return the state, its covariance and detections.

        Parameters
        ----------
        angle, rate : (N,) ndarray
            Measured steering angles (rad) and rates (rad/s); NaN where missing.
        near : (2,) ndarray
            The controller's current chart state, for the representative of an
            (re-)initialization.

        Returns
        -------
        x : (4,) ndarray or None
            ``[q, q̇]`` in the chart; None until the filter could be initialized.
        P : (4, 4) ndarray or None
        detections : tuple of (int, str)
            Wheels deactivated now, with the reason.
        """
        ekf = self.ekf
        if not ekf.initialized:
            self._initialize(angle, rate, near)
        else:
            ekf.update(np.concatenate([angle, rate]), None if self.active.all() else self.active)
            if ekf.dof:
                self._nis_ratio.append(ekf.nis / ekf.dof)
            # Diverged: the windowed NIS fails the chi-square test *and* is several
            # times its expectation. The drives' own small corrections and the ramp
            # ripple are not in the measurement model, so the test alone fires on a
            # healthy filter, and every re-initialization jolts the plan.
            window = self._nis_ratio
            if (
                len(window) == window.maxlen
                and sum(window) / len(window) > DIVERGENCE_NIS_RATIO
                and ekf.diverged(DIVERGENCE_THRESHOLD)
            ):
                self.reinitializations += 1
                window.clear()
                self._initialize(angle, rate, near)
        if not ekf.initialized:
            return None, None, ()
        detections: tuple[tuple[int, str], ...] = ()
        if self.detector is not None:
            expected = kin.steering_angles(self.positions, ekf.q, self.chart)
            wheel = self.detector.update(angle - expected, self.active)
            if wheel is not None:
                self.active[wheel] = False
                detections = ((wheel, self.detector.reason),)
                # Re-fit without the wheel, so its pull on the estimate goes at once.
                self._initialize(angle, rate, ekf.q)
        return ekf.x, ekf.P, detections

    def predict(self, x_pred: np.ndarray) -> None:
        """Predict with the controller's planned next state ``[q, q̇]`` (§III-A)."""
        if self.ekf.initialized:
            self.ekf.predict(np.asarray(x_pred, dtype=float))

    def _initialize(self, angle: np.ndarray, rate: np.ndarray, near: np.ndarray) -> None:
        """§III-B initialization, keeping the previous state if the data cannot give one.

        A fit that lands on a wheel or (in point turn) at infinity has no finite
        chart state; the filter then carries on from its prediction.
        """
        usable = self.active & np.isfinite(angle) & np.isfinite(rate)
        if np.count_nonzero(usable) < 2:
            return
        ekf = self.ekf
        previous = (ekf.x.copy(), ekf.P.copy(), ekf.initialized)
        try:
            x = ekf.initialize(angle, rate, usable, near=near)
            ok = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(ekf.P)))
        except (ValueError, np.linalg.LinAlgError):
            ok = False
        if not ok and previous[2]:
            ekf.set_state(previous[0], previous[1])
