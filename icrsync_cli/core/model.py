"""Frozen value types shared by every layer: rover geometry, limits, sequences.

These are built once, validated, at the edge (``icrsync_cli.inputs.config``) and are then
trusted by the pure core. All quantities are SI units and radians, in the rover body
frame (x forward, y left, z up), as in the paper's Fig. 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

POINT_TURN = "point_turn"
ACKERMANN = "ackermann"
MODES = (POINT_TURN, ACKERMANN)

FAULT_BLOCKED = "blocked"
FAULT_SLOW = "slow"
FAULT_DROPOUT = "dropout"
FAULT_KINDS = (FAULT_BLOCKED, FAULT_SLOW, FAULT_DROPOUT)


@dataclass(frozen=True)
class Wheel:
    """One steerable wheel: its name and the position of its steering axis.

    ``x`` and ``y`` are metres in the body frame.
    """

    name: str
    x: float
    y: float


@dataclass(frozen=True)
class SteeringLimits:
    """Limits of every steering unit (paper Table II).

    Attributes
    ----------
    max_rate : float
        ``Omega_max``, rad/s, > 0.
    max_accel : float
        ``A_max``, rad/s^2, > 0.
    min_angle, max_angle : float
        Mechanical range of the steering angle, rad.
    """

    max_rate: float
    max_accel: float
    min_angle: float = -math.pi / 2
    max_angle: float = math.pi / 2


@dataclass(frozen=True)
class ControllerGains:
    """Sample rate and gains of the nested P-controller (paper eq. 7-8, docs/theory.md §5).

    The defaults place both closed-loop poles of eq. 8 on the real axis inside the
    unit circle at 5 Hz (z = 0.743 and 0.377), so the approach does not overshoot.

    Attributes
    ----------
    rate_hz : float
        Controller sample rate, Hz; ``T = 1 / rate_hz``.
    kv : float
        Outer (position) gain ``K_v``, 1/s.
    ka : float
        Inner (velocity) gain ``K_a``, 1/s.
    repulsion : float
        ``epsilon`` of eq. 7, 1/m (point-turn mode only).
    """

    rate_hz: float = 5.0
    kv: float = 1.0
    ka: float = 4.0
    repulsion: float = 0.5

    @property
    def T(self) -> float:
        """Sample period in s."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class SensorNoise:
    """1-sigma white noise of the steering sensors.

    ``angle_noise`` in rad, ``rate_noise`` in rad/s.
    """

    angle_noise: float = 0.0
    rate_noise: float = 0.0


@dataclass(frozen=True)
class ContactParams:
    """Quasi-static slip contact model parameters (docs/theory.md §10).

    Attributes
    ----------
    The defaults are order-of-magnitude values for a ~300 kg rover on sand
    (about 490 N of load per wheel of six), not fitted to the paper's data:

    * a sand wheel's cornering stiffness is roughly 0.3-1 times its load per radian
      of slip angle, 150-500 N/rad; at the 0.02 m/s of Table I a slip angle is
      ``e / 0.02``, so ``C ≈ (150-500) / 0.02 ≈ 7500-25000`` N·s/m: 10000 is taken
      for both directions;
    * rolling resistance on loose sand is about 0.1 of the load: 50 N.

    Attributes
    ----------
    lateral_stiffness : float
        ``C_lat``, N·s/m.
    longitudinal_stiffness : float
        ``C_long``, N·s/m.
    rolling_resistance : float
        Rolling resistance added to the drive effort of a rolling wheel, N.
    """

    lateral_stiffness: float = 10000.0
    longitudinal_stiffness: float = 10000.0
    rolling_resistance: float = 50.0


@dataclass(frozen=True)
class DriveLimits:
    """Limits of every drive (rolling) motor, at the wheel's contact point.

    The defaults ramp the ExoMars breadboard's 0.02 m/s drive (paper Table I) to rest
    in 2 s; the top speed is an assumed figure with room above the fastest wheel of
    the Table I manoeuvres (about 0.045 m/s).

    Attributes
    ----------
    max_speed : float
        Largest drive speed of a wheel, m/s, > 0.
    max_accel : float
        Largest drive acceleration of a wheel, m/s², > 0.
    """

    max_speed: float = 0.05
    max_accel: float = 0.01


@dataclass(frozen=True)
class Fault:
    """A simulated fault of one wheel.

    ``kind`` is ``blocked`` (steering stops from ``t`` on), ``slow`` (reaches only
    ``rate_scale`` of any commanded speed from ``t`` on, until ``until`` when given)
    or ``dropout`` (no measurement in ``[t, until)``). Times in s.
    """

    wheel: str
    kind: str
    t: float
    until: float | None = None
    rate_scale: float | None = None


@dataclass(frozen=True)
class Plant:
    """The true steering units, which differ from the declared ``SteeringLimits``.

    The controller is built from the nominal rover and never reads this; only the
    simulated plant and sensors do (README, "The plant block"). Every field has the
    ideal value as its default. A per-wheel field is one number for every wheel, or a
    tuple with one entry per wheel, in wheel order.

    Attributes
    ----------
    max_rate_scale : float or tuple of float
        True ``Omega_max`` over ``steering.max_rate``, > 0.
    max_accel_scale : float or tuple of float
        True ``A_max`` over ``steering.max_accel``, > 0.
    delay : int
        Whole control periods between a command and its effect, >= 0.
    lag : float or tuple of float
        Time constant of each unit's first-order rate loop, s, >= 0.
    backlash : float or tuple of float
        Dead band between the motor and the wheel, rad, >= 0; the angle sensor reads
        the wheel side.
    quantization : float or tuple of float
        Resolution of the measured angle, rad, >= 0 (applied after the noise).
    """

    max_rate_scale: float | tuple[float, ...] = 1.0
    max_accel_scale: float | tuple[float, ...] = 1.0
    delay: int = 0
    lag: float | tuple[float, ...] = 0.0
    backlash: float | tuple[float, ...] = 0.0
    quantization: float | tuple[float, ...] = 0.0

    def per_wheel(self, name: str, n_wheels: int) -> np.ndarray:
        """Field ``name`` as an (N,) float array (a number is repeated)."""
        value = getattr(self, name)
        out = np.array(value, dtype=float)
        return np.broadcast_to(out, (n_wheels,)).copy() if out.ndim == 0 else out


#: Names of the ``plant:`` keys, in file order.
PLANT_FIELDS = (
    "max_rate_scale",
    "max_accel_scale",
    "delay",
    "lag",
    "backlash",
    "quantization",
)

#: The ideal plant: what the controller's model assumes.
IDEAL_PLANT = Plant()


@dataclass(frozen=True)
class Rover:
    """A validated rover: geometry, steering and drive limits, controller, sensors,
    contact.

    ``plant`` and ``faults`` are the simulated truth; a controller gets ``nominal``.
    """

    name: str
    wheels: tuple[Wheel, ...]
    steering: SteeringLimits
    controller: ControllerGains = field(default_factory=ControllerGains)
    sensors: SensorNoise = field(default_factory=SensorNoise)
    contact: ContactParams = field(default_factory=ContactParams)
    drive: DriveLimits = field(default_factory=DriveLimits)
    faults: tuple[Fault, ...] = ()
    plant: Plant = field(default_factory=Plant)

    @property
    def nominal(self) -> Rover:
        """The rover as its datasheet declares it: the ideal plant and no faults.

        What every controller and filter is built from.
        """
        if self.plant == IDEAL_PLANT and not self.faults:
            return self
        return replace(self, plant=IDEAL_PLANT, faults=())

    @property
    def n_wheels(self) -> int:
        return len(self.wheels)

    @property
    def wheel_names(self) -> tuple[str, ...]:
        return tuple(w.name for w in self.wheels)

    @property
    def positions(self) -> np.ndarray:
        """Wheel positions, shape (N, 2), metres, body frame."""
        return np.array([[w.x, w.y] for w in self.wheels], dtype=float)


@dataclass(frozen=True)
class Event:
    """A time-stamped steering/driving event (paper Table I).

    Attributes
    ----------
    t : float
        Time, s.
    icr : tuple of float
        Target ICR ``(x, y)`` in metres, body frame. An ICR at infinity is written
        with ``inf`` as in ``(0, inf)`` (wheels straight) or ``(inf, 0)`` (sideways).
    speed : float
        m/s of the rover centre in Ackermann mode, rad/s about the ICR in point turn.
    """

    t: float
    icr: tuple[float, float]
    speed: float


@dataclass(frozen=True)
class Sequence:
    """A validated steering sequence.

    ``rover`` is the rover path exactly as written in the file (or None), kept for
    the log's metadata; the resolved rover is passed separately.
    """

    name: str
    mode: str
    events: tuple[Event, ...]
    duration: float
    rover: str | None = None


#: Slack, s, with which an event at ``t`` is due at a period starting at ``t_k = k T``
#: (``k T`` is rounded).
EVENT_SLACK = 1e-9


def period_count(duration: float, T: float) -> int:
    """Control periods of a run of ``duration`` s at period ``T`` s (the nearest count)."""
    return int(round(duration / T))


def event_due(t_event: float, t_period: float) -> bool:
    """Whether an event at ``t_event`` s is dispatched at the period starting ``t_period``.

    An event takes effect at the first period that starts at or after it; one after
    the start of the last period would never take effect (the loader refuses it).
    """
    return t_event <= t_period + EVENT_SLACK
