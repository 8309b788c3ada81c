"""Limit margins adapted to the tracking error a controller measures (README, "How sm
and to cope").

A controller keeps part of ``Omega_max`` and ``A_max`` in reserve so that its wheels can
catch up with the plan. On a plant that does what the controller commands a small
reserve is enough, and every bit of reserve costs arrival time (for ``to`` almost all
of its 6% gap to the minimum-time transition T*, docs/optimum.md). On one that lags,
is delayed, has backlash or is slower than declared the reserve is what keeps the
wheels on one ICR. So ``sm`` and ``to`` start with their small margins and watch their
own tracking error: the angles the wheels are estimated to have (the EKF's, or the
observer's without an estimator) minus the angles the previous period sent them to.
When the error's moving mean (time constant ``window``) exceeds ``threshold`` on some
wheel in use, the plant is not the model: the safe margins hold for the rest of the
run. ``to`` then replans (unless the plan is in its last ``drift_interval``) and
tracks with eq. 9 alone, whose landing on the planned angle every period is what a
lagging unit needs; ``sm`` plans its ICR acceleration with the larger reserve, which
leaves its synchronizing feedback the authority that a wheel at its limit lacks.

On the ideal plant the error stays below the thresholds on the suite's sequences: for
``to`` it peaks after a switch from cruise to full braking, where the drive's speed
falls a little behind a plan that brakes at ``(1 - accel_margin) A_max`` and catches
up only by the margin. Not always: in a long run of mid-transition replans ``to``
switched once on the ideal plant (bench/README.md, "Cost per event").

Nothing here reads the plant: (N,) arrays of angles over the wheels, rad.
"""

from __future__ import annotations

import numpy as np

from . import kinematics as kin


def check_adaptation(margins: dict[str, float], threshold: float | None, window: float) -> None:
    """Validate a controller's margin options (its ``__post_init__``); ValueError if not.

    Parameters
    ----------
    margins : dict
        Option name to margin, each a fraction of a limit in ``[0, 1)``.
    threshold : float or None
        The adapting error, rad, ``> 0``, or None.
    window : float
        Its moving-mean time constant, s, ``> 0``.
    """
    if not window > 0.0:
        raise ValueError(f"adapt_window must be > 0, got {window!r}")
    if threshold is not None and not threshold > 0.0:
        raise ValueError(f"adapt_error must be > 0 or None, got {threshold!r}")
    for name, v in margins.items():
        if not 0.0 <= v < 1.0:
            raise ValueError(f"{name} must lie in [0, 1), got {v!r}")


class MarginAdapter:
    """The margins in force and the tracking-error mean that may raise them.

    Parameters
    ----------
    margins : (float, float)
        Rate and acceleration margins to start with, fractions of the limits.
    safe_margins : (float, float)
        The margins once the error says the plant is not the model (each at least
        the starting one).
    threshold : float or None
        Moving-mean tracking error that switches to ``safe_margins``, rad; None: the
        margins never change.
    window : float
        Time constant of the moving mean, s.
    n_wheels : int
    T : float
        Control period, s.
    """

    def __init__(
        self,
        margins: tuple[float, float],
        safe_margins: tuple[float, float],
        threshold: float | None,
        window: float,
        n_wheels: int,
        T: float,
    ) -> None:
        self.margins = margins
        self._safe = (max(margins[0], safe_margins[0]), max(margins[1], safe_margins[1]))
        self._threshold = threshold
        self._gain = min(1.0, T / window)
        self.T = T
        #: Switches to the safe margins: (time since reset s, error mean rad).
        self.adaptations: list[tuple[float, float]] = []
        self._error = np.zeros(n_wheels)
        self._sent: np.ndarray | None = None
        self._age = 0.0

    @property
    def adapted(self) -> bool:
        """The safe margins are in force."""
        return bool(self.adaptations)

    def sent(self, angles: np.ndarray) -> None:
        """The angles this period's command sends the wheels to, (N,) rad."""
        self._sent = np.array(angles, dtype=float)

    def observe(self, angles: np.ndarray, active: np.ndarray) -> bool:
        """Fold in where the wheels are now, (N,) rad; True when the margins grew.

        ``angles`` are the estimated (or observed) wheel angles at the instant the
        previous command aimed at; ``active`` (N,) bool masks the wheels in use.
        """
        self._age += self.T
        if self._threshold is None or self._sent is None or self.adapted:
            return False
        e = np.where(active, kin.wrap_axis(np.asarray(angles, float) - self._sent), 0.0)
        self._error = (1.0 - self._gain) * self._error + self._gain * e
        worst = float(np.max(np.abs(self._error)))
        if worst <= self._threshold:
            return False
        self.margins = self._safe
        self.adaptations.append((self._age, worst))
        return True
