"""The types every steering controller shares: what it sees, aims at and commands.

The simulation hands a controller a ``Measurement`` and the current ``Target`` each
period and gets a ``Command`` back; ``Controller`` is the interface. They live apart
from any controller so that the controllers (``controllers``, ``to_controller``,
``stop_steer``, ``coping``) and the simulation import them without importing each
other.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Protocol

import numpy as np

from . import kinematics as kin

if TYPE_CHECKING:
    from .model import Rover


@dataclass(frozen=True)
class Measurement:
    """What the controller sees at the start of a period, at time ``t`` (s).

    Attributes
    ----------
    t : float
        The period's start, s since the run began.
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

    @cached_property
    def n(self) -> np.ndarray:
        """Unit homogeneous ICR of ``q``, canonical sign, (3,); computed once, read-only."""
        n = kin.canonical_n(kin.n_from_q(self.q, self.chart))
        n.setflags(write=False)
        return n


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
        The ICR the drive speeds are synchronized to (docs/theory.md §8).
    plan : ChartState or None
        The planned ICR state at the end of the period (SM only).
    infeasible : bool
        True when no ICR acceleration met every limit and the least-violating one
        was taken (docs/theory.md §4).
    active : (N,) ndarray of bool or None
        Wheels the controller still uses; None means all.
    estimate : ChartState or None
        The ICR estimate the controller used this period (EKF, paper §III).
    estimate_cov : (4, 4) ndarray or None
        Its covariance, chart units.
    detections : tuple of (int, str)
        Wheels deactivated this period, with the reason.
    route : str
        What the run-time frontier guard chose at the last new target
        (``kinematics.reachable_target``): ``"nearest"``, ``"other_way"`` or
        ``"hold"``; ``"nearest"`` for a controller without the guard.
    reactivations : tuple of (int, str)
        Wheels let back this period, with the reason.
    status : str
        Why the controller holds its wheels (e.g. too few wheels measured for its
        estimator to start); empty when it steers.
    speed : float or None
        The drive speed the controller asks for, in the event's unit (m/s of the
        rover centre in Ackermann mode, rad/s about the ICR in point turn); None
        drives at the event's speed.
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
    route: str = kin.ROUTE_NEAREST
    reactivations: tuple[tuple[int, str], ...] = ()
    status: str = ""
    speed: float | None = None


class ChartSetup:
    """What a controller that plans in a chart (``sm``, ``to``) sets up from its rover.

    Attributes
    ----------
    rover : Rover
    mode : str
        ``"point_turn"`` or ``"ackermann"``.
    chart : str
        The chart of the mode (``kinematics.chart_for_mode``).
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    limits : SteeringLimits
        The declared actuator limits.
    T : float
        Controller period, s.
    active : (N,) bool ndarray
        The wheels the controller steers (fault detection may clear some).
    target : Target or None
        The current target; None until :meth:`reset`.
    """

    def __init__(self, rover: Rover, mode: str) -> None:
        self.rover = rover
        self.mode = mode
        self.chart = kin.chart_for_mode(mode)
        self.positions = rover.positions
        self.limits = rover.steering
        self.T = rover.controller.T
        self.active = np.ones(rover.n_wheels, dtype=bool)
        self.target: Target | None = None


class Controller(Protocol):
    """The interface every steering controller implements."""

    name: str

    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        """Start from rest at ``initial_angles`` (N,) rad, aligned to ``target``."""

    def set_target(self, target: Target) -> None:
        """A new event arrived: steer toward ``target`` from the current state."""

    def step(self, measurement: Measurement) -> Command:
        """Compute this period's command."""
