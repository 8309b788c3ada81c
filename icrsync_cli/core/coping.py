"""Coping with an imperfect plant by feedback: delay and achieved limits, learned online.

A controller is built from the declared rover (``Rover.nominal``) and never sees the
simulated plant. ``Coping`` wraps ``sm`` and ``to`` and learns, from nothing but its
own commands and the measurements that answer them (README, "How sm and to cope"):

* **the delay** between a command and its effect, by comparing the measured rate of
  every wheel with one-period predictions of the declared ramp driven by the commands
  of 0, 1, ... ``max_delay`` periods ago; the delay whose predictions fit best (with
  forgetting, and a clear margin before it switches) is taken. The wrapped controller
  then sees a *predicted* measurement: the measured state carried forward through
  the commands still in flight (a Smith predictor), so its loops close on the state
  its next command will act on. With no delay found it sees the measurement as is.
* **each wheel's achieved acceleration and top speed**, from periods in which the
  acting command asked for more than the wheel delivered. When the slowest wheel's
  achieved limits fall clearly below what the controller plans with, the controller
  is told the lower limits (``set_limits``): all wheels then plan at what the
  slowest can do, which keeps them on one ICR, and ``to`` replans from its estimate.

Nothing here reads the plant; everything is (N,) arrays over the wheels.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .actuators import ramp_profile
from .control_types import Command, Controller, Measurement, Target
from .model import SteeringLimits


@dataclass(frozen=True)
class CopingOptions:
    """Options of the online identification.

    Attributes
    ----------
    max_delay : int
        Largest delay considered, control periods.
    forgetting : float
        Per-period forgetting factor of the delay fit's squared errors.
    switch_ratio : float
        A delay replaces the current one when its error has stayed below this
        fraction of the current one's for ``persistence`` periods in a row (the start
        of a move through a backlash looks like a delay for a period or two).
    persistence : int
        Periods in a row, see ``switch_ratio`` (a fit ten times better than that
        counts three periods).
    min_excitation : float
        Least accumulated |command - rate| (rad/s) before the delay fit may switch.
    saturated_margin : float
        A period counts as acceleration-saturated when the acting command asked for a
        rate change above ``(1 + saturated_margin) A T``.
    min_samples : int
        Saturated periods of a wheel before its achieved acceleration is used.
    capped_margin : float
        A period counts as rate-capped when the acting command asked for more than
        ``1 + capped_margin`` times the speed the wheel holds.
    min_rate_samples : int
        Rate-capped periods of a wheel before its achieved top speed is used (a speed
        held below the command is clear evidence, and every period at it costs the
        others ``(command - held) T`` of synchronization). Both this and
        ``capped_margin`` suit a noise-free rate sensor; for a noisy one see
        :meth:`for_rate_noise`.
    change : float
        Relative drop of the slowest wheel's limit that makes the controller adapt.
    floor : float
        Smallest fraction of a declared limit the identification will report.
    """

    max_delay: int = 3
    forgetting: float = 0.98
    switch_ratio: float = 0.6
    persistence: int = 10
    min_excitation: float = 0.05
    saturated_margin: float = 0.05
    min_samples: int = 5
    capped_margin: float = 0.02
    min_rate_samples: int = 2
    change: float = 0.05
    floor: float = 0.3

    @classmethod
    def for_rate_noise(cls, rate_noise: float) -> CopingOptions:
        """The defaults for a rate sensor of declared 1-sigma noise ``rate_noise``, rad/s.

        With a noisy sensor a noisy "held" speed below the command is common, and the
        quick top-speed rule would learn a top speed the plant does not have
        (tests/test_coping.py), so there a top speed needs what an acceleration
        needs: ``saturated_margin`` and ``min_samples``.
        """
        o = cls()
        if rate_noise > 0.0:
            o = replace(o, capped_margin=o.saturated_margin, min_rate_samples=o.min_samples)
        return o


@dataclass(frozen=True)
class Identification:
    """What has been learned of the plant so far.

    Attributes
    ----------
    delay : int
        Periods between a command and its effect.
    errors : (D + 1,) ndarray
        Forgotten sum of squared rate-prediction errors of each delay, (rad/s)^2.
    excitation : float
        Accumulated |command - rate| while moving, rad/s.
    favoured : int
        Periods in a row that one other delay has fitted clearly better.
    accel_max, accel_count : (N,) ndarray
        Largest achieved acceleration of each wheel in saturated periods, and their
        number, rad/s^2. The largest, since a lagging rate loop shows less than its
        limit at the start of every ramp.
    rate_max, rate_count : (N,) ndarray
        Same for the achieved top speed, rad/s.
    """

    delay: int
    errors: np.ndarray
    excitation: float
    favoured: int
    accel_max: np.ndarray
    accel_count: np.ndarray
    rate_max: np.ndarray
    rate_count: np.ndarray


def initial_identification(n_wheels: int, options: CopingOptions) -> Identification:
    """Nothing learned yet: no delay, the declared limits."""
    zeros = np.zeros(n_wheels)
    return Identification(
        0, np.zeros(options.max_delay + 1), 0.0, 0, zeros, zeros, zeros.copy(), zeros.copy()
    )


def identify(
    ident: Identification,
    history: np.ndarray,
    previous_rate: np.ndarray,
    rate: np.ndarray,
    limits: SteeringLimits,
    T: float,
    options: CopingOptions,
) -> Identification:
    """One period of identification from the measured rates at its start and end.

    Parameters
    ----------
    ident : Identification
    history : (D + 1, N) ndarray
        Commands sent, the newest last: ``history[-1 - d]`` acted over the period just
        ended if the delay is ``d`` (rad/s).
    previous_rate, rate : (N,) ndarray
        Measured rates at the start and the end of that period, rad/s (NaN missing).
    limits : SteeringLimits
        The limits the predictions use (the current achieved ones).
    T : float
        s.
    options : CopingOptions

    Returns
    -------
    Identification
    """
    ok = np.isfinite(previous_rate) & np.isfinite(rate)
    if not ok.any():
        return ident
    r0, r1 = previous_rate[ok], rate[ok]
    D = options.max_delay
    acting = history[-1 - np.arange(D + 1)][:, ok]  # (D + 1, n): command for each delay
    clipped = np.clip(acting, -limits.max_rate, limits.max_rate)
    step = limits.max_accel * T
    predicted = r0 + np.clip(clipped - r0, -step, step)  # one period of the declared ramp
    errors = options.forgetting * ident.errors + ((predicted - r1) ** 2).sum(axis=1)
    excitation = ident.excitation + float(np.abs(acting - r0).max(axis=0).sum())
    delay = ident.delay
    best = int(np.argmin(errors))
    better = (
        best != delay
        and excitation >= options.min_excitation
        and errors[best] < options.switch_ratio * errors[delay]
    )
    # Evidence in a row; a fit ten times better counts three times as fast.
    strong = better and errors[best] < 0.1 * options.switch_ratio * errors[delay]
    favoured = ident.favoured + (3 if strong else 1) if better else 0
    if favoured >= options.persistence:
        delay, favoured = best, 0
        # Samples taken under the wrong delay mean nothing.
        zeros = np.zeros_like(ident.accel_max)
        ident = replace(ident, accel_max=zeros, accel_count=zeros, rate_max=zeros, rate_count=zeros)
    ident = replace(ident, delay=delay, errors=errors, excitation=excitation, favoured=favoured)
    return _achieved(ident, acting[delay], r0, r1, ok, limits, T, options)


def _achieved(ident, command, r0, r1, ok, limits, T, options) -> Identification:
    """Add the period's samples of achieved acceleration and top speed."""
    demand = np.clip(command, -limits.max_rate, limits.max_rate) - r0
    change = r1 - r0
    step = limits.max_accel * T
    # Asked for more than a full ramp and clearly ramping (a wheel holding its top
    # speed, asked for more, is a top-speed sample instead).
    saturated = (np.abs(demand) > (1.0 + options.saturated_margin) * step) & (
        change * np.sign(demand) > options.floor * step
    )
    accel = np.where(saturated, change * np.sign(demand) / T, 0.0)
    # Top speed: the command asked for more than the wheel holds, and it holds still.
    capped = (np.abs(command) > (1.0 + options.capped_margin) * np.abs(r1)) & (
        np.abs(change) <= 0.1 * step
    )
    capped &= np.abs(r1) > 0.5 * limits.max_rate
    accel_max, accel_count = ident.accel_max.copy(), ident.accel_count.copy()
    rate_max, rate_count = ident.rate_max.copy(), ident.rate_count.copy()
    idx = np.flatnonzero(ok)
    accel_max[idx] = np.maximum(accel_max[idx], accel)
    accel_count[idx] += saturated
    rate_max[idx] = np.maximum(rate_max[idx], np.where(capped, np.abs(r1), 0.0))
    rate_count[idx] += capped
    return replace(
        ident,
        accel_max=accel_max,
        accel_count=accel_count,
        rate_max=rate_max,
        rate_count=rate_count,
    )


def achieved_limits(
    ident: Identification, declared: SteeringLimits, options: CopingOptions
) -> SteeringLimits:
    """The limits every wheel is known to reach: the slowest wheel's, at most declared."""
    floor = options.floor
    accel = np.where(ident.accel_count >= options.min_samples, ident.accel_max, np.inf)
    rate = np.where(ident.rate_count >= options.min_rate_samples, ident.rate_max, np.inf)
    a = float(np.clip(accel.min(), floor * declared.max_accel, declared.max_accel))
    r = float(np.clip(rate.min(), floor * declared.max_rate, declared.max_rate))
    return replace(declared, max_rate=r, max_accel=a)


def predicted_state(
    angle: np.ndarray,
    rate: np.ndarray,
    pending: np.ndarray,
    limits: SteeringLimits,
    T: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The measured state carried through the commands still in flight (Smith predictor).

    Parameters
    ----------
    angle, rate : (N,) ndarray
        Measured angles (rad) and rates (rad/s); NaN stays NaN.
    pending : (d, N) ndarray
        Commands sent and not yet acting, the oldest first, rad/s.
    limits : SteeringLimits
    T : float
        s.

    Returns
    -------
    angle, rate : (N,) ndarray
        Where the declared ramp puts each wheel once those commands have acted.
    """
    for command in pending:
        target = np.clip(command, -limits.max_rate, limits.max_rate)
        rate, distance = ramp_profile(rate, target, limits.max_accel, T)
        angle = angle + distance
    return angle, rate


class Coping:
    """A controller that learns the plant's delay and achieved limits (module docstring).

    Parameters
    ----------
    inner : Controller
        ``sm`` or ``to``, built from the declared rover; if it has ``set_limits`` it
        is told the achieved limits when they fall.
    limits : SteeringLimits
        The declared limits.
    T : float
        Control period, s.
    options : CopingOptions, optional
        Default ``CopingOptions()`` (a noise-free rate sensor); see
        :meth:`CopingOptions.for_rate_noise`.
    """

    def __init__(
        self,
        inner: Controller,
        limits: SteeringLimits,
        T: float,
        options: CopingOptions | None = None,
    ) -> None:
        self.inner = inner
        self.name = inner.name
        self.declared = limits
        self.limits = limits
        self.T = T
        self.options = options or CopingOptions()

    def __getattr__(self, name: str):
        # Inspection (tests, the bench) reads the wrapped controller's state.
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        n = np.asarray(initial_angles).shape[-1]
        self.history = np.zeros((self.options.max_delay + 2, n))
        self.previous_rate = np.zeros(n)
        self.ident = initial_identification(n, self.options)
        self.limits = self.declared
        self.inner.reset(initial_angles, target)

    def set_target(self, target: Target) -> None:
        self.inner.set_target(target)

    def step(self, measurement: Measurement) -> Command:
        o = self.options
        self.ident = identify(
            self.ident,
            self.history,
            self.previous_rate,
            measurement.rate,
            self.limits,
            self.T,
            o,
        )
        self.previous_rate = measurement.rate
        self._adapt()
        d = self.ident.delay
        if d:
            pending = self.history[len(self.history) - d :]
            angle, rate = predicted_state(
                measurement.angle, measurement.rate, pending, self.limits, self.T
            )
            measurement = Measurement(measurement.t, angle, rate)
        command = self.inner.step(measurement)
        rate = np.nan_to_num(np.asarray(command.rate, dtype=float))
        self.history = np.concatenate([self.history[1:], rate[None, :]])
        return command

    def _adapt(self) -> None:
        """Tell the controller lower limits once the slowest wheel is known to need them."""
        achieved = achieved_limits(self.ident, self.declared, self.options)
        keep = 1.0 - self.options.change
        if (
            achieved.max_accel < keep * self.limits.max_accel
            or achieved.max_rate < keep * self.limits.max_rate
        ):
            self.limits = replace(
                self.limits,
                max_rate=min(achieved.max_rate, self.limits.max_rate),
                max_accel=min(achieved.max_accel, self.limits.max_accel),
            )
            set_limits = getattr(self.inner, "set_limits", None)
            if set_limits is not None:
                set_limits(self.limits)
