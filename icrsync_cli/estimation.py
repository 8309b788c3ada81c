"""State estimation: the steering drives' own angles, and the ICR (paper §III).

``DriveObserver`` tracks each steering unit's angle from its known ramp profile and
the noisy angle sensor, one scalar Kalman filter per wheel. The synchronized
controller needs it because eq. 9 turns a planned angle into a speed command from
the *current* angle: feeding raw sensor noise (0.5° at 1 sigma) into eq. 9 would ask
for accelerations far above ``A_max``.
"""

from __future__ import annotations

import numpy as np

from .actuators import ramp_profile
from .model import SteeringLimits


class DriveObserver:
    """Per-wheel angle observer driven by the commanded ramp profile.

    Prediction integrates the same ramp the drive's profile generator runs
    (``actuators.ramp_profile``), which is exact for a healthy unit; the update is a
    scalar Kalman step on the measured angle.

    Parameters
    ----------
    initial_angle : (N,) ndarray
        First angle estimate, rad.
    limits : SteeringLimits
    T : float
        Period, s.
    R : float
        Angle measurement variance, rad^2. Zero means the sensors are exact.
    Q : float
        Angle process variance per period, rad^2 (model error of the drive).
    """

    def __init__(
        self,
        initial_angle: np.ndarray,
        limits: SteeringLimits,
        T: float,
        R: float,
        Q: float = (2e-5) ** 2,
    ) -> None:
        self.angle = np.asarray(initial_angle, dtype=float).copy()
        self.profile_rate = np.zeros_like(self.angle)
        self.limits = limits
        self.T = T
        self.R = float(R)
        self.Q = float(Q)
        self.P = np.full_like(self.angle, self.R)

    def update(self, measured_angle: np.ndarray) -> np.ndarray:
        """Correct with measured angles (NaN entries are skipped); returns the estimate."""
        if self.R <= 0.0:
            ok = np.isfinite(measured_angle)
            self.angle = np.where(ok, measured_angle, self.angle)
            self.P = np.zeros_like(self.P)
            return self.angle
        z = np.asarray(measured_angle, dtype=float)
        ok = np.isfinite(z)
        K = np.where(ok, self.P / (self.P + self.R), 0.0)
        self.angle = self.angle + K * np.where(ok, z - self.angle, 0.0)
        self.P = (1.0 - K) * self.P
        return self.angle

    def predict(self, command: np.ndarray) -> None:
        """Advance the model by one period under the speed command, rad/s."""
        target = np.clip(command, -self.limits.max_rate, self.limits.max_rate)
        self.profile_rate, distance = ramp_profile(
            self.profile_rate, target, self.limits.max_accel, self.T
        )
        self.angle = np.clip(
            self.angle + distance, self.limits.min_angle, self.limits.max_angle
        )
        self.P = self.P + self.Q
