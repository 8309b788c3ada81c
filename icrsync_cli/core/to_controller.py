"""A time-optimal synchronized steering controller, ``to`` (issue 8, docs/theory.md §11).

The paper's SM keeps the wheels on one ICR but is slower than NM, and its conclusion
leaves the time-optimal synchronized transition open. ``to`` closes it in two layers:
the fastest timing law along a fixed path (:mod:`.to_timing`) and the fastest path
(:mod:`.to_path`, :mod:`.to_search`), put together by :func:`.to_plan.plan_transition`.

:class:`TimeOptimalController` replans on every event from the current planned ICR
state (position and velocity, so a transition interrupted by a new event continues
without a jump in wheel rates) and tracks the plan exactly as SM does: the planned
angles one period ahead (eq. 1-2) become speed commands through eq. 9 from a
``DriveObserver`` (docs/theory.md §6). Both limits keep a margin (``TOOptions``), and
every plan is checked sampled at the controller period: steps within
``Omega_max T`` and second differences within ``A_max T²``.

Pure numpy. No I/O.
"""

from __future__ import annotations

import math

import numpy as np

from . import kinematics as kin
from .actuators import guard_stops, ramp_command, tracking_command
from .control_types import ChartSetup, ChartState, Command, Measurement, Target
from .controllers import (
    approach_limited,
    catch_up_command,
    hold_command,
    loop_command,
    loop_start,
    project_to_polygon,
)
from .estimation import DriveObserver
from .margins import MarginAdapter
from .model import Rover, SteeringLimits
from .to_options import PathSetting, TOOptions, rate_jump_tolerance
from .to_plan import Plan, hold_plan, plan_transition
from .to_search import brake_leg

#: Wheel rate below which an estimated ICR velocity counts as rest, rad/s.
REST_RATE = 1e-6

#: Wheel-angle distance below which a start at rest is already on its target, rad.
REST_ANGLE = 1e-7


def offset_step(
    offset: tuple[np.ndarray, np.ndarray],
    deviation: np.ndarray,
    J: np.ndarray,
    limits: SteeringLimits,
    options: TOOptions,
    rover: Rover,
    T: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One period of ``to``'s loop through the estimate: the offset of the commanded ICR.

    The offset ``o`` (chart units, with its rate ``ȯ``) is steered by the nested
    P-controller of eq. 8 toward ``(1 - K_v T) d``, ``d`` being the estimated
    deviation of the ICR from where the last command sent it: the command waits
    where the wheels lag (all wheels wait for a slow one) and returns to the plan as
    they catch up. Its acceleration is projected onto what half of the plan's margins
    leave to each wheel (``|J ö| <= accel_margin A_max / 2``, ``|J ȯ| <=
    rate_margin Omega_max / 2``), so plan plus offset stays within the limits.

    Parameters
    ----------
    offset : tuple of (2,) ndarray
        ``(o, ȯ)`` of the previous period.
    deviation : (2,) ndarray
        Estimate minus the last commanded chart point, chart units.
    J : (N, 2) ndarray
        Jacobian of the wheels in use at the planned point.

    Returns
    -------
    tuple of (2,) ndarray
        The new ``(o, ȯ)``.
    """
    o, v = offset
    gains = rover.controller
    target = (1.0 - gains.kv * T) * np.asarray(deviation, dtype=float)
    a_des = gains.ka * (gains.kv * (target - o) - v)
    A = 0.5 * options.accel_margin * limits.max_accel
    Om = 0.5 * options.rate_margin * limits.max_rate
    Jv = J @ v
    G = np.concatenate([J, -J, T * J, -T * J])
    h = np.concatenate([np.full(len(J), A), np.full(len(J), A), Om - Jv, Om + Jv])
    a, _ = project_to_polygon(a_des, G, h)
    v_next = v + T * a
    return o + 0.5 * T * (v + v_next), v_next


def to_margins(options: TOOptions, n_wheels: int, T: float) -> MarginAdapter:
    """``to``'s margins: the small ones of ``options``, the safe ones on a lagging plant."""
    return MarginAdapter(
        (options.rate_margin, options.accel_margin),
        (options.safe_rate_margin, options.safe_accel_margin),
        options.adapt_error,
        options.adapt_window,
        n_wheels,
        T,
    )


class TimeOptimalController(ChartSetup):
    """Time-optimal synchronized steering (``to``): TOPP along an optimised ICR path.

    On ``reset`` and on every new target the controller plans, from its current
    planned ICR state ``(q, q̇)`` (or from :attr:`estimate` when the caller set one),
    a path to the target's chart representative nearest ``q`` (docs/theory.md §2) and its
    time-optimal timing law (docs/theory.md §11, :func:`plan_transition`), with
    ``TOOptions.rate_margin`` and ``accel_margin`` held in reserve. Every period it
    then takes the planned chart point one period ahead, converts it to planned
    wheel angles (eq. 1-2) and turns them into speed commands with eq. 9
    (``actuators.ramp_command``, docs/theory.md §6) from a ``DriveObserver`` — exactly as
    SM does, so all wheels stay on the planned ICR.

    A new event mid-transition replans from the moving planned state, with no jump
    in wheel rates: the optimised Bézier starts tangent to the current ICR velocity
    with the matching path speed, or the plan first brakes to rest along it (a
    reversal) and then sets off (:func:`plan_transition`).

    The command's ``infeasible`` flag is set on every period spent on a plan that
    breaks a limit (no feasible candidate was found, e.g. an unreachable target);
    ``plans`` keeps every plan made since ``reset``, for inspection.

    **Estimate feedback.** Set :attr:`estimate` (a ``ChartState`` in this
    controller's chart, e.g. from ``IcrEKF``) before calling :meth:`step` or
    :meth:`set_target`. A pending replan (new target) then starts from it instead of
    the internal plan; and during a transition, when the wheel angles it implies
    differ from the plan's by more than ``TOOptions.drift_angle`` or its wheel rates
    by more than ``drift_rate`` (and at least ``drift_interval`` s have passed since
    the last drift replan), the controller replans from it. The estimate is
    consumed by each :meth:`step` (reset to ``None``), so a caller that has one sets
    it every period.

    Parameters
    ----------
    rover : Rover
    mode : str
        ``"point_turn"`` or ``"ackermann"``.
    options : TOOptions, optional
    """

    name = "to"

    def __init__(self, rover: Rover, mode: str, options: TOOptions | None = None) -> None:
        self.options = options or TOOptions()
        super().__init__(rover, mode)
        self.state: ChartState | None = None
        self.estimate: ChartState | None = None
        self.observer: DriveObserver | None = None
        self.plan: Plan | None = None
        self.plans: list[Plan] = []
        self._clock = 0.0
        self._pending = False
        self._since_drift = math.inf
        self.route = kin.ROUTE_NEAREST
        self._offset = (np.zeros(2), np.zeros(2))
        self.margins = to_margins(self.options, rover.n_wheels, self.T)

    # -- interface ---------------------------------------------------------
    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        """Start at rest at ``initial_angles`` (N,) rad and head for ``target``."""
        initial_angles = np.asarray(initial_angles, float)
        q = kin.q_from_n(target.n, self.chart)
        if (
            np.max(
                np.abs(
                    kin.wrap_axis(
                        kin.steering_angles(self.positions, q, self.chart) - initial_angles
                    )
                )
            )
            > 1e-6
        ):
            try:
                n0 = kin.fit_icr(self.positions, initial_angles)
                q = kin.q_from_n(n0, self.chart, near=q)
            except ValueError:
                pass
        self.state, self.observer, self.tracker, self.active = loop_start(
            self.rover, self.chart, initial_angles, q, self.options, self.active
        )
        self.plan = hold_plan(self.chart, q)
        self._clock = 0.0
        self._offset = (np.zeros(2), np.zeros(2))
        self._commanded = q
        self._sent = self.state
        self.plans = []
        self.margins = to_margins(self.options, self.rover.n_wheels, self.T)
        self.set_target(target)

    def set_target(self, target: Target) -> None:
        """A new event: replan toward ``target`` at the next :meth:`step`."""
        self.target = target
        self._pending = True

    def step(self, measurement: Measurement) -> Command:
        """Replan if needed, then command the planned angles one period ahead."""
        angle_now = self.observer.update(measurement.angle)
        track = None
        if self.tracker is not None:
            track = self.tracker.update(measurement.angle, measurement.rate, self.state.q)
            if track is None:
                return self._hold(self.tracker.status)
            self.estimate = self._rest_snapped(track.x)
            if track.detections or track.reactivations:
                # The wheel set changed: replan from the estimate with the wheels in use.
                self._pending = True
        estimate, self.estimate = self.estimate, None
        self._since_drift += self.T
        if (
            self._tracking_lags(estimate, angle_now)
            and self._remaining() > self.options.drift_interval
        ):
            # Replan with the safe margins, unless the wheels are already braking onto
            # the target: then they apply from the next plan on.
            self._pending = True
        if self._pending:
            # A new target replans from the plan the drives are executing, which is
            # ramp-consistent; the estimate takes over only when it has drifted from
            # it (the EKF's lag of a period would otherwise read as a speed jump).
            drifted = estimate is not None and self._drifted(estimate)
            self._replan(estimate if drifted else self.state, from_estimate=drifted)
        elif estimate is not None and self._drifted(estimate):
            if self._since_drift >= self.options.drift_interval:
                self._since_drift = 0.0
                self._replan(estimate, from_estimate=True)
        # How far the wheels are from where they were sent (the last command).
        deviation = None if track is None else estimate.q - self._commanded
        self._clock += self.T
        q, qdot = self.plan.state_at(self._clock)
        plan = ChartState(self.chart, q, qdot)
        if deviation is not None:
            # The loop through the estimate: the commanded ICR is the plan's plus an
            # offset that follows the estimated deviation from the plan.
            J = kin.jacobian(self.positions[self.active], q, self.chart)
            if np.isfinite(J).all():
                self._offset = offset_step(
                    self._offset, deviation, J, self.limits, self._options, self.rover, self.T
                )
            q, qdot = q + self._offset[0], qdot + self._offset[1]
        sent_before, self._commanded = self._sent, q
        self._sent = ChartState(self.chart, q, qdot)
        planned = kin.planned_angles(self.positions, q, self.chart, angle_now, self.limits)
        self.margins.sent(planned)
        rate = self._speed_command(planned - angle_now, sent_before, self._sent)
        all_active = bool(self.active.all())
        if not all_active:
            # A deactivated wheel keeps following the plan, so that one which recovers
            # can agree with the estimate again (a blocked one cannot).
            rate = np.where(self.active, rate, catch_up_command(planned - angle_now, self.limits))
        obs = self.observer
        rate = guard_stops(rate, angle_now, obs.profile_rate, self.limits, self.T, obs.margin())
        self.observer.predict(rate, None if all_active else ~self.active)
        self.state = plan
        # Every period spent on a plan that breaks a limit is flagged (docs/theory.md §4:
        # never exceed silently); a finished plan rests on its target.
        infeasible = not self.plan.feasible and self._clock <= self.plan.total_time + self.T
        if track is not None:
            obs = self.observer
            self.tracker.predict(q, qdot, obs.angle, obs.profile_rate, obs.error_variance)
        return loop_command(
            rate, planned, plan, infeasible, self.route, self.active, track, estimate
        )

    def set_limits(self, limits: SteeringLimits) -> None:
        """Plan with ``limits`` (what the slowest drive achieves): replan at the next step."""
        self.limits = limits
        self.observer.limits = limits
        self._pending = True

    def _rest_snapped(self, x: np.ndarray) -> ChartState:
        """The estimate as a chart state, its velocity zeroed when the wheels rest."""
        qdot = x[2:].copy()
        # Rounding in the filter leaves ~1e-17 velocities at rest; a replan from such
        # a "moving" state would plan a needless braking leg.
        J = kin.jacobian(self.positions, x[:2], self.chart)
        if float(np.max(np.abs(J @ qdot))) < REST_RATE:
            qdot[:] = 0.0
        return ChartState(self.chart, x[:2].copy(), qdot)

    def _hold(self, status: str) -> Command:
        """Bring the drives to rest within ``A_max`` while the tracker cannot start."""
        return hold_command(self.observer, self.limits, self.T, self.state.n, self.active, status)

    # -- internals ---------------------------------------------------------
    @property
    def _options(self) -> TOOptions:
        """The options with the margins in force (:mod:`.margins`)."""
        o = self.options
        return o.with_margins(*self.margins.margins) if self.margins.adapted else o

    def _remaining(self) -> float:
        """Time left on the plan being executed, s (0 once it has ended)."""
        return max(0.0, self.plan.total_time - self._clock)

    def _tracking_lags(self, estimate: ChartState | None, angle_now: np.ndarray) -> bool:
        """Fold this period's tracking error into the margins; True when they grew."""
        now = (
            angle_now
            if estimate is None
            else kin.steering_angles(self.positions, estimate.q, self.chart)
        )
        return self.margins.observe(now, self.active)

    def _speed_command(self, delta: np.ndarray, start: ChartState, end: ChartState):
        """Speed commands (N,) rad/s covering ``delta`` (N,) rad this period.

        While the plant tracks as modelled: eq. 9 blended with the plan's rates at
        the period's ``start`` and ``end`` (``actuators.tracking_command``, no
        period-2 ring, docs/theory.md §6). Once the margins have grown (the plant
        lags), eq. 9 alone, which lands on the planned angle every period, with the
        speed toward the plan of a wheel further off kept to what it can brake from
        (``controllers.approach_limited``): eq. 9's full ramp made a wheel that had
        fallen a degree behind overshoot by as much, and on a lagging plant ring.
        """
        omega_n = self.observer.profile_rate
        P = self.positions
        r0 = kin.jacobian(P, start.q, self.chart) @ start.qdot
        r1 = kin.jacobian(P, end.q, self.chart) @ end.qdot
        if not self.margins.adapted:
            return tracking_command(delta, omega_n, r0, r1, self.limits, self.T)
        command = ramp_command(delta, omega_n, self.limits, self.T)
        return approach_limited(command, delta, omega_n, r0, r1, self.limits, self.T)

    def _drifted(self, estimate: ChartState) -> bool:
        P = self.positions
        s_est = kin.steering_angles(P, estimate.q, self.chart)
        # Against what was sent (the plan plus the offset that follows the estimate), so
        # that the offset's own correction does not read as drift.
        s_plan = kin.steering_angles(P, self._sent.q, self.chart)
        if float(np.max(np.abs(kin.wrap_axis(s_est - s_plan)))) > self.options.drift_angle:
            return True
        r_est = kin.jacobian(P, estimate.q, self.chart) @ estimate.qdot
        r_plan = kin.jacobian(P, self._sent.q, self.chart) @ self._sent.qdot
        return float(np.max(np.abs(r_est - r_plan))) > self.options.drift_rate

    def _replan(self, start: ChartState, from_estimate: bool = False) -> None:
        self._pending = False
        if from_estimate:
            # The new plan starts where the wheels are estimated to be, so the deviation
            # the offset was following is inside the plan now: keeping the offset would
            # count it twice (and read as drift again at once).
            self._offset = (np.zeros(2), np.zeros(2))
        q0 = np.asarray(start.q, float)
        qdot0 = np.asarray(start.qdot, float)
        P = self.positions[self.active]
        reference = self.observer.angle[self.active]
        # The run-time frontier guard: a representative reachable from the wheels'
        # current angles, or stop where the plan is.
        q1, self.route = kin.reachable_target(
            P, self.limits, self.chart, self.target.n, q0, reference
        )
        at_rest = not np.any(qdot0)
        if (
            at_rest
            and np.max(
                np.abs(
                    kin.wrap_axis(
                        kin.steering_angles(P, q0, self.chart)
                        - kin.steering_angles(P, q1, self.chart)
                    )
                )
            )
            < REST_ANGLE
        ):
            # Already there (an estimate a rounding error off the target): hold.
            self.plan = hold_plan(self.chart, q1)
            self.plans.append(self.plan)
            self._clock = 0.0
            return
        if self.route == kin.ROUTE_HOLD:
            # Every way to the target crosses a frontier: come to rest instead.
            options = self._options
            jump_tol = rate_jump_tolerance(self.limits, options, self.T)
            setting = PathSetting(P, self.limits, self.chart, options, jump_tol, reference)
            brake, _ = brake_leg(setting, q0, qdot0)
            self.plan = (
                Plan(self.chart, (brake,), "brake", brake.path.end)
                if brake is not None
                else Plan(self.chart, (), "hold", q0, False, "cannot brake within the limits")
            )
        else:
            self.plan = plan_transition(
                P, self.limits, self.chart, q0, qdot0, q1, self._options, self.T, reference
            )
            if not self.plan.feasible and self.margins.adapted:
                # The motion in progress may ride the small rate margin it was planned
                # with, so the safe one may not continue it: keep the small rate margin
                # but the safe acceleration margin (what a lagging wheel needs to catch
                # up), and only then the small ones.
                o = self.options
                for options in (o.with_margins(o.rate_margin, self._options.accel_margin), o):
                    fallback = plan_transition(
                        P, self.limits, self.chart, q0, qdot0, q1, options, self.T, reference
                    )
                    if fallback.feasible:
                        self.plan = fallback
                        break
        self.plans.append(self.plan)
        self._clock = 0.0
