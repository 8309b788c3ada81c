"""Options of the time-optimal controller ``to`` and the margins its plans keep.

The planner (:mod:`.to_plan`) and the controller (:mod:`.to_controller`) share them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import kinematics as kin
from .model import SteeringLimits


@dataclass(frozen=True)
class TOOptions:
    """Options of the time-optimal controller.

    Attributes
    ----------
    rate_margin : float
        Fraction of ``Omega_max`` held in reserve by the plan.
    accel_margin : float
        Fraction of ``A_max`` held in reserve by the plan. Eq. 9 tracks a planned
        angle with a ramp-then-hold profile, whose end speed lags a smoothly
        accelerating plan; the reserve lets the drive absorb that lag and the
        segment-wise constant ``λ̈`` of the timing law between grid points.
    grid : int
        Segments of the final timing-law grid.
    coarse_grid : int
        Segments of the grid used while optimising the path.
    optimise : bool
        Try the optimised Bézier path as well as the straight one.
    max_evaluations : int
        Budget of TOPP evaluations of the Nelder–Mead path optimisation.
    wheel_margin : float
        Closest approach of the ICR to a wheel, m.
    pole_margin : float
        Closest approach of the unisphere chart's ``phi`` to 0 or pi, rad.
    drift_angle : float
        Replan from ``TimeOptimalController.estimate`` when it implies wheel angles
        farther than this from the plan's, rad.
    drift_rate : float
        ... or wheel rates farther than this from the plan's, rad/s.
    drift_interval : float
        Least time between two drift-triggered replans, s.
    min_speed_ratio : float
        Smallest ``min |q'| / max |q'|`` of an accepted path (no cusps).
    estimator : bool
        Track the ICR with the EKF of paper §III (``tracking.IcrTracker``) and close
        the loop through it: every period the commanded ICR is the plan's, moved by
        the estimated deviation from the plan decayed with ``K_v`` (and the drift
        replans start from it). ``False``: the plan alone, each drive closing its
        loop on its own measured angle.
    fault_detection : bool
        Deactivate a wheel whose angle persistently disagrees with the prediction,
        and let it back when it agrees again (needs the estimator).
    """

    rate_margin: float = 0.05
    accel_margin: float = 0.1
    grid: int = 400
    coarse_grid: int = 60
    optimise: bool = True
    max_evaluations: int = 150
    wheel_margin: float = kin.WHEEL_CLEARANCE
    pole_margin: float = 0.05
    drift_angle: float = math.radians(1.0)
    drift_rate: float = 0.02
    drift_interval: float = 1.0
    min_speed_ratio: float = 0.1
    estimator: bool = True
    fault_detection: bool = True

    def __post_init__(self) -> None:
        for name in ("rate_margin", "accel_margin"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"{name} must lie in [0, 1), got {v!r}")
        if self.grid < 2 or self.coarse_grid < 2:
            raise ValueError("grid and coarse_grid must be >= 2")
        if self.max_evaluations < 0:
            raise ValueError("max_evaluations must be >= 0")


def limits_for_plan(limits: SteeringLimits, options: TOOptions) -> tuple[float, float]:
    return (
        (1.0 - options.rate_margin) * limits.max_rate,
        (1.0 - options.accel_margin) * limits.max_accel,
    )
