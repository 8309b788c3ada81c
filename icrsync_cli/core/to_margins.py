"""``to``'s limit margins, adapted to the tracking error it measures (README, "to vs T*").

A plan that keeps 5% of ``Omega_max`` and 10% of ``A_max`` in reserve is about 6%
slower than the minimum-time transition T* (docs/optimum.md): almost all of that gap
is the reserve. On a plant that does what the controller commands the reserve is not
needed; on one that lags, is delayed or has backlash it is what lets the wheels
catch up with the plan and stay on one ICR. So ``to`` starts with the small margins
of ``TOOptions`` and watches its own tracking error: the angles the wheels are
estimated to have (the EKF's, or the measured ones without an estimator) minus the
angles the previous period sent them to. When the error's moving mean (time constant
``TOOptions.adapt_window``) exceeds ``TOOptions.adapt_error`` on some wheel in use,
the plant is not the model: the margins switch to the safe ones
(``safe_rate_margin``, ``safe_accel_margin``) for the rest of the run, the controller
replans (unless the plan is in its last ``drift_interval``) and tracks with eq. 9
alone, whose landing on the planned angle every period is what a lagging unit needs
(limited, for a wheel far off its plan, to the speed it can brake from). A replan
from a moving state that the safe margins cannot continue keeps the small rate margin
with the safe acceleration margin, and only failing that the small ones.
On the ideal plant the error stays below about 0.1°: it peaks after a switch from
cruise to full braking, where the drive's speed falls a little behind a plan that
brakes at ``(1 - accel_margin) A_max`` and catches up only by the margin.

Nothing here reads the plant: (N,) arrays of angles over the wheels, rad.
"""

from __future__ import annotations

import numpy as np

from . import kinematics as kin
from .to_options import TOOptions


class MarginAdapter:
    """The margins in force and the tracking-error mean that may raise them.

    Parameters
    ----------
    options : TOOptions
    n_wheels : int
    T : float
        Control period, s.
    """

    def __init__(self, options: TOOptions, n_wheels: int, T: float) -> None:
        self.options = options
        self.T = T
        self.margins = (options.rate_margin, options.accel_margin)
        #: Switches to the safe margins: (time since reset s, error mean rad).
        self.adaptations: list[tuple[float, float]] = []
        self._error = np.zeros(n_wheels)
        self._sent: np.ndarray | None = None
        self._age = 0.0

    @property
    def adapted(self) -> bool:
        """The safe margins are in force."""
        return bool(self.adaptations)

    def planning_options(self) -> TOOptions:
        """``options`` with the margins in force."""
        o = self.options
        if not self.adapted:
            return o
        return o.with_margins(*self.margins)

    def sent(self, angles: np.ndarray) -> None:
        """The angles this period's command sends the wheels to, (N,) rad."""
        self._sent = np.array(angles, dtype=float)

    def observe(self, angles: np.ndarray, active: np.ndarray) -> bool:
        """Fold in where the wheels are now, (N,) rad; True when the margins grew.

        ``angles`` are the estimated (or measured) wheel angles at the instant the
        previous command aimed at; ``active`` (N,) bool masks the wheels in use.
        """
        o = self.options
        self._age += self.T
        if o.adapt_error is None or self._sent is None or self.adapted:
            return False
        e = np.where(active, kin.wrap_axis(np.asarray(angles, float) - self._sent), 0.0)
        a = min(1.0, self.T / o.adapt_window)
        self._error = (1.0 - a) * self._error + a * e
        worst = float(np.max(np.abs(self._error)))
        if worst <= o.adapt_error:
            return False
        self.margins = (
            max(o.rate_margin, o.safe_rate_margin),
            max(o.accel_margin, o.safe_accel_margin),
        )
        self.adaptations.append((self._age, worst))
        return True
