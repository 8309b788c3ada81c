"""Options of the time-optimal controller ``to`` and the margins its plans keep.

The planner (:mod:`.to_plan`) and the controller (:mod:`.to_controller`) share them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import kinematics as kin
from .margins import check_adaptation
from .model import SteeringLimits


@dataclass(frozen=True)
class TOOptions:
    """Options of the time-optimal controller.

    Attributes
    ----------
    rate_margin : float
        Fraction of ``Omega_max`` held in reserve by the plan while the measured
        tracking error stays small (:mod:`.margins`).
    accel_margin : float
        Fraction of ``A_max`` held in reserve by the plan, likewise. The reserve
        absorbs the segment-wise constant ``λ̈`` of the timing law between grid
        points; the plan is tracked with ``actuators.tracking_command``.
    adapt_error : float or None
        Moving mean of a wheel's tracking error (estimated angle minus the angle the
        previous period sent it to) above which the plant is taken not to be the
        model, rad: the safe margins below then hold for the rest of the run and the
        plan is tracked with eq. 9 alone. None: the margins never change.
    adapt_window : float
        Time constant of that moving mean, s.
    safe_rate_margin, safe_accel_margin : float
        The margins once the tracking error has said the plant lags, fractions of
        ``Omega_max`` and ``A_max``: the reserve that lets each wheel catch up with
        the plan (eq. 9's ramp-then-hold end speed lags a smoothly accelerating
        plan) and the offset loop room to act. 20% of ``A_max``: a unit whose
        acceleration is up to 18% below the declared one is never asked for more
        than the declared ramp, so ``Coping`` cannot learn it, and 10% left it
        saturated for most of a transition (README, "How sm and to cope").
    grid : int
        Segments of the final timing-law grid.
    coarse_grid : int
        Segments of the grid used while optimising the path.
    optimise : bool
        Try the optimised Bézier path as well as the straight one.
    max_evaluations : int
        Budget of TOPP evaluations of the Nelder–Mead path optimisation.
    stall_evaluations : int
        The optimisation stops after this many evaluations in a row without a gain
        of 0.1% in time (``to_search.STALL_GAIN``).
    refine_degree : int
        From rest, the optimised cubic is raised to a Bézier of this degree (the same
        curve) and its inner control points optimised again (``to_search``); 3 turns
        the refinement off. The cubic cannot bend like the minimum-time path, and
        the refinement takes a transition most of the way to it (README, "What the
        6% to T* was").
    refine_grid : int
        Segments of the grid of that refinement.
    refine_evaluations : int
        Its budget of TOPP evaluations (0: no refinement).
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

    rate_margin: float = 0.005
    accel_margin: float = 0.02
    grid: int = 400
    coarse_grid: int = 60
    optimise: bool = True
    max_evaluations: int = 150
    stall_evaluations: int = 20
    refine_degree: int = 7
    refine_grid: int = 120
    refine_evaluations: int = 200
    wheel_margin: float = kin.WHEEL_CLEARANCE
    pole_margin: float = 0.05
    drift_angle: float = math.radians(1.0)
    drift_rate: float = 0.02
    drift_interval: float = 1.0
    min_speed_ratio: float = 0.1
    estimator: bool = True
    fault_detection: bool = True
    adapt_error: float | None = math.radians(0.12)
    adapt_window: float = 0.4
    safe_rate_margin: float = 0.05
    safe_accel_margin: float = 0.2

    def __post_init__(self) -> None:
        names = ("rate_margin", "accel_margin", "safe_rate_margin", "safe_accel_margin")
        margins = {name: getattr(self, name) for name in names}
        check_adaptation(margins, self.adapt_error, self.adapt_window)
        if self.grid < 2 or self.coarse_grid < 2 or self.refine_grid < 2:
            raise ValueError("grid, coarse_grid and refine_grid must be >= 2")
        if self.max_evaluations < 0 or self.refine_evaluations < 0:
            raise ValueError("max_evaluations and refine_evaluations must be >= 0")
        if not 3 <= self.refine_degree <= 9:
            raise ValueError("refine_degree must be between 3 and 9")
        if self.stall_evaluations < 1:
            raise ValueError("stall_evaluations must be >= 1")

    def with_margins(self, rate_margin: float, accel_margin: float) -> TOOptions:
        """These options with other plan margins (fractions of the limits)."""
        return replace(self, rate_margin=rate_margin, accel_margin=accel_margin)


@dataclass(frozen=True, eq=False)
class PathSetting:
    """What every candidate path of one plan is checked and timed against.

    One plan tries many paths (``to_search``'s Nelder–Mead, the brake's bisection);
    they share the rover, the limits and these tolerances, held here once.

    Attributes
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    limits : SteeringLimits
        The actuator's limits; the margins of ``options`` are applied to them by
        :func:`limits_for_plan`.
    chart : str
        The chart of the paths' points (``kinematics.chart_for_mode``).
    options : TOOptions
    rate_tolerance : float
        The wheel-rate jump accepted at a moving start, rad/s
        (``to_timing.evaluate_path``).
    reference : (N,) ndarray or None
        The wheels' angles at the plan's start, rad: each path must keep every
        wheel's angle, followed continuously from it, in range
        (``to_path.path_problem``). None: no such check (a path not started from
        measured wheels, as ``icrsync optimum``'s guesses).
    """

    positions: np.ndarray
    limits: SteeringLimits
    chart: str
    options: TOOptions
    rate_tolerance: float = 0.0
    reference: np.ndarray | None = None


def rate_jump_tolerance(limits: SteeringLimits, options: TOOptions, period: float) -> float:
    """The wheel-rate jump a plan may make at a moving start, rad/s.

    What the acceleration margin lets a unit absorb within one period,
    ``accel_margin · A_max · T``: a moving start taken between the grid points of
    the previous plan may sit that far off its rates (``PathSetting.rate_tolerance``).
    """
    return options.accel_margin * limits.max_accel * period


def limits_for_plan(limits: SteeringLimits, options: TOOptions) -> tuple[float, float]:
    return (
        (1.0 - options.rate_margin) * limits.max_rate,
        (1.0 - options.accel_margin) * limits.max_accel,
    )
