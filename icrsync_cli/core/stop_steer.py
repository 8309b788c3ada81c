"""Stop-and-steer (``ss``): steer only while the rover stands still.

The baseline of rovers that steer by stopping first (README, "Controllers"): on a new
target the drives ramp to rest within the drive limits (``model.DriveLimits``), then
every wheel turns alone along its own time-optimal trapezoid (rate ``Omega_max``,
acceleration ``A_max``, docs/theory.md §11), and once every wheel has settled on its target
the drives ramp back up to the commanded speed. No synchronization effort is needed,
because no wheel rolls while any wheel steers; the price is the distance the rover
does not cover while it stands.

Pure numpy; the controller sees only the measured angles (through a
``DriveObserver``), never the plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kinematics as kin
from .actuators import landing_command
from .contact import drive_speeds_from_icr, icr_scale
from .control_types import Command, Measurement, Target
from .estimation import DriveObserver
from .model import Rover

#: A ramp slower than this is at rest, rad/s: a ramp to zero ends a rounding error
#: away from it (``r - A (r / A)``), and that residue then only shrinks.
REST_RATE = 1e-12

DRIVE = "drive"
STOP = "stop"
STEER = "steer"
SETTLE = "settle"


@dataclass(frozen=True)
class SSOptions:
    """Options of stop-and-steer.

    Attributes
    ----------
    settle_angle : float
        A wheel has settled when its estimated angle is this close to the target and
        its commanded ramp is at rest, rad.
    rest_angle : float
        A new target whose angles are this close to the held ones needs no stop, rad.
    """

    settle_angle: float = math.radians(0.01)
    rest_angle: float = 1e-7


class StopSteerController:
    """Stop-and-steer: stop, steer every wheel alone, drive on (module docstring).

    The drive speed it asks for (``Command.speed``, in the event's unit) changes by at
    most what keeps every wheel's drive within ``rover.drive.max_accel`` and is capped
    so that no wheel exceeds ``rover.drive.max_speed``; the steering speeds are zero
    whenever that speed is not, and the drive speed is zero whenever a wheel steers.
    """

    name = "ss"

    def __init__(self, rover: Rover, mode: str, options: SSOptions | None = None) -> None:
        self.rover = rover
        self.mode = mode
        self.options = options or SSOptions()
        self.positions = rover.positions
        self.limits = rover.steering
        self.T = rover.controller.T
        self.phase = DRIVE
        self.speed = 0.0
        self.target: Target | None = None
        self.held: Target | None = None
        self.observer: DriveObserver | None = None
        self._goal = np.zeros(rover.n_wheels)

    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        """Start at rest, wheels at ``initial_angles`` (N,) rad, aligned to ``target``."""
        angles = np.asarray(initial_angles, float)
        self.observer = DriveObserver(
            angles, self.limits, self.T, self.rover.sensors.angle_noise**2, initial_variance=1e-8
        )
        self.phase, self.speed, self.held, self.target = DRIVE, 0.0, target, target
        self._goal = angles.copy()

    def set_target(self, target: Target) -> None:
        """A new event: stop first unless its wheel angles are the held ones."""
        self.target = target
        goal = kin.steering_angles_from_n(self.positions, target.n)
        if self.phase in (DRIVE, STOP):
            if float(np.max(np.abs(goal - self._goal))) > self.options.rest_angle:
                self.phase = STOP
            else:
                self.held = target

    def step(self, measurement: Measurement) -> Command:
        """One period: ramp the drive, or steer the wheels, never both."""
        angle = self.observer.update(measurement.angle)
        rate = np.zeros_like(angle)
        if self.phase in (DRIVE, STOP):
            goal = self.target.speed if self.phase == DRIVE else 0.0
            self.speed = self._ramp_speed(angle, goal)
        if self.phase == STOP and self.speed == 0.0:
            # The drives stand still over this period: steering may start now.
            self._begin_steer(angle)
        if self.phase in (STEER, SETTLE):
            rate = self._steer(angle)
        self.observer.predict(rate)
        planned = self.observer.angle if self.phase in (STEER, SETTLE) else self._goal
        held = self.held if self.phase != DRIVE else self.target
        return Command(rate=rate, angle=planned.copy(), icr=held.n, speed=self.speed)

    # -- internals ---------------------------------------------------------
    def _begin_steer(self, angle: np.ndarray) -> None:
        self.held = self.target
        self._goal = kin.steering_angles_from_n(self.positions, self.target.n)
        self.phase = STEER

    def _steer(self, angle: np.ndarray) -> np.ndarray:
        """Each wheel alone toward its goal (:func:`landing_command`); then hold."""
        error = self._goal - angle
        rates = np.abs(self.observer.profile_rate)
        # Hold once on target and slow enough that stopping (within one period) adds
        # at most settle_angle.
        slow = min(
            math.sqrt(2.0 * self.limits.max_accel * self.options.settle_angle),
            self.limits.max_accel * self.T,
        )
        if float(np.max(np.abs(error))) <= self.options.settle_angle and np.all(rates <= slow):
            self.phase = SETTLE
            if np.all(rates <= REST_RATE):
                self._finish()
            return np.zeros_like(angle)
        self.phase = STEER
        return landing_command(error, self.observer.profile_rate, self.limits, self.T)

    def _finish(self) -> None:
        goal = kin.steering_angles_from_n(self.positions, self.target.n)
        if float(np.max(np.abs(goal - self._goal))) > self.options.rest_angle:
            self.phase = STOP  # a newer target arrived while steering: steer again
        else:
            self.held = self.target
            self.phase = DRIVE

    def _ramp_speed(self, angle: np.ndarray, goal: float) -> float:
        """The next drive speed toward ``goal`` within both drive limits (event units)."""
        n = self.held.n if self.phase == STOP else self.target.n
        try:
            gain = drive_speeds_from_icr(self.positions, angle, n, icr_scale(n, 1.0, self.mode))
            peak = float(np.max(np.abs(gain)))
        except ValueError:  # the ICR gives the speed no meaning: the rover does not drive
            return 0.0
        if not math.isfinite(peak) or peak <= 0.0:
            return 0.0 if goal == 0.0 else goal
        top = self.rover.drive.max_speed / peak
        goal = max(-top, min(top, goal))
        step = self.rover.drive.max_accel * self.T / peak
        return (
            goal
            if abs(goal - self.speed) <= step
            else self.speed + math.copysign(step, goal - self.speed)
        )
