"""Steering controllers: the paper's synchronized method (SM) and naive method (NM).

Every controller implements ``Controller``: the simulation tells it the rover, the
mode and the initial angles, then each period it hands over the measurement and the
current target and gets a ``Command`` back. Nothing here does I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kinematics as kin
from .actuators import guard_stops, tracking_command
from .control_types import ChartSetup, ChartState, Command, Measurement, Target
from .estimation import DriveObserver
from .margins import MarginAdapter, check_adaptation
from .model import POINT_TURN, Rover
from .tracking import IcrTracker

SATURATION_POLYGON = "polygon"
SATURATION_PAPER = "paper"
SATURATIONS = (SATURATION_POLYGON, SATURATION_PAPER)

#: Periods ahead at which SM checks the wheel rates of its desired ICR velocity.
LOOKAHEAD_STEPS = (2, 4, 8, 12)

#: Samples of the straight chart path used to measure each wheel's remaining travel.
TRAVEL_SAMPLES = 9

#: 1-sigma uncertainty of the steering angles right after homing, rad.
HOMED_ANGLE_STD = 1e-4


# ---------------------------------------------------------------------------
# Feasible ICR accelerations (docs/theory.md §4)
# ---------------------------------------------------------------------------


def accel_interval_along(
    J: np.ndarray, g: np.ndarray, direction: np.ndarray, A_max: float
) -> tuple[float, float]:
    """The interval ``[lo, hi]`` of ``alpha >= 0`` with ``|g_i + alpha J_i·d| <= A_max``.

    The corrected eq. 5-6 (docs/theory.md §4), both ends: each wheel allows an interval of
    ``alpha``, and the feasible set is their intersection with ``alpha >= 0``. The
    lower end matters when ``g`` alone exceeds the limit on a wheel that the
    acceleration along ``d`` can bring back: less than ``lo`` breaks that wheel's
    limit as surely as more than ``hi`` breaks another's.

    Parameters
    ----------
    J : (N, 2) ndarray
        Jacobian, rad per chart unit.
    g : (N,) ndarray
        Second-order term, rad/s^2.
    direction : (2,) ndarray
        Unit direction ``d`` of the ICR acceleration in the chart.
    A_max : float
        rad/s^2.

    Returns
    -------
    lo, hi : float
        Chart units per s^2; ``lo > hi`` when no acceleration along ``d`` is
        feasible (also when a wheel with ``J_i·d = 0`` has ``|g_i| > A_max``).
    """
    c = J @ direction
    hi = math.inf
    lo = 0.0
    tiny = 1e-12
    for ci, gi in zip(c.tolist(), np.asarray(g, dtype=float).tolist(), strict=True):
        if ci > tiny:
            hi = min(hi, (A_max - gi) / ci)
            lo = max(lo, (-A_max - gi) / ci)
        elif ci < -tiny:
            hi = min(hi, (A_max + gi) / (-ci))
            lo = max(lo, (gi - A_max) / (-ci))
        elif abs(gi) > A_max:
            return 1.0, -1.0
    return lo, hi


def max_accel_along(J: np.ndarray, g: np.ndarray, direction: np.ndarray, A_max: float):
    """Largest ``alpha >= 0`` with ``|g_i + alpha J_i·d| <= A_max`` for all i.

    The upper end of :func:`accel_interval_along` (the corrected eq. 5-6,
    docs/theory.md §4: the bound is the minimum over the wheels).

    Returns
    -------
    alpha_max : float
        Chart units per s^2; negative when no acceleration along ``d`` is feasible,
        also when the wheels' intervals of feasible ``alpha`` do not intersect.
    """
    lo, hi = accel_interval_along(J, g, direction, A_max)
    if lo > hi:
        return min(hi, -1.0)
    return hi


def paper_saturation(
    J: np.ndarray, g: np.ndarray, a_des: np.ndarray, A_max: float
) -> tuple[np.ndarray, bool]:
    """The paper's saturation rule (§II-A, eq. 5-6 corrected, docs/theory.md §4).

    The desired ICR acceleration keeps its direction ``d``, and its magnitude is
    clamped into :func:`accel_interval_along`: never above the upper end, and never
    below the lower one (where ``g`` alone would break a wheel's limit). With no
    feasible magnitude the least violation of the acceleration limits is taken and
    the period is reported infeasible, never silently.

    Parameters
    ----------
    J : (N, 2) ndarray
    g : (N,) ndarray
        rad/s^2.
    a_des : (2,) ndarray
        Desired ICR acceleration, chart units per s^2.
    A_max : float
        rad/s^2 (with any margin already applied).

    Returns
    -------
    a : (2,) ndarray
    infeasible : bool
    """
    norm = float(np.linalg.norm(a_des))
    if norm < 1e-15:
        d = None
    else:
        d = a_des / norm
        lo, hi = accel_interval_along(J, g, d, A_max)
        if lo <= hi:
            return d * min(max(norm, lo), hi), False
    G = np.vstack([J, -J])
    h = np.concatenate([A_max - g, A_max + g])
    a, feasible = project_to_polygon(np.zeros(2), G, h)
    if d is None and feasible:
        return a, False  # no acceleration asked for, and none is needed
    return a, True


def project_to_polygon(a_des: np.ndarray, G: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, bool]:
    """Point of ``{a : G a <= h}`` nearest (Euclidean) to ``a_des``, in 2-D.

    The optimum of a 2-D convex projection lies at ``a_des`` itself, at its
    projection onto one constraint line, or at a vertex. A line interior can only be
    optimal for a line that ``a_des`` violates, and a feasible projection onto such a
    line is optimal; a vertex only for a pair with at least one violated line. So
    ``a_des`` is tried first, then the projections onto the violated lines, and the
    vertices of those pairs only when no such projection is feasible. An empty
    polygon returns the point that minimises the largest violation (a 3-variable LP)
    and ``False``.

    Parameters
    ----------
    a_des : (2,) ndarray
    G : (M, 2) ndarray
    h : (M,) ndarray

    Returns
    -------
    a : (2,) ndarray
    feasible : bool
    """
    # A raw ``G a <= h`` with every ``h >= 0`` (no zero row can then be violated) and a
    # moderate ``a`` passes the normalized test below too, whose tolerance (1e-10)
    # dwarfs the rounding of the normalization (~1e-15 |a|): the same answer, cheaper.
    if (
        h.size
        and abs(float(a_des[0])) + abs(float(a_des[1])) <= 1e4
        and (G @ a_des <= h).all()
        and h.min() >= 0.0
    ):
        return a_des.copy(), True
    norms = np.sqrt((G * G).sum(axis=1))
    keep = norms > 1e-12
    if not keep.all():
        if not np.all(h[~keep] >= -1e-12):
            return _least_violation(G[keep], h[keep], norms[keep]), False
        G, h, norms = G[keep], h[keep], norms[keep]
    if h.size == 0:
        return a_des.copy(), True
    G = G / norms[:, None]
    h = h / norms
    tol = 1e-10 * max(1.0, float(np.abs(h).max()))
    Ga = G @ a_des
    bound = h + tol
    if (Ga <= bound).all():
        return a_des.copy(), True
    violated = Ga > h - tol  # also the lines a_des meets within tol: more candidates
    lines = np.flatnonzero(violated)
    # Projections onto each violated line.
    cand = a_des[None, :] - (Ga[lines] - h[lines])[:, None] * G[lines]
    feasible = (cand @ G.T <= bound).all(axis=1)
    if not feasible.any():
        # Vertices of the pairs of lines with at least one violated.
        i, j = _pairs(G.shape[0])
        some = violated[i] | violated[j]
        i, j = i[some], j[some]
        det = G[i, 0] * G[j, 1] - G[i, 1] * G[j, 0]
        ok = np.abs(det) > 1e-12
        i, j, det = i[ok], j[ok], det[ok]
        cand = np.empty((i.size, 2))
        cand[:, 0] = (h[i] * G[j, 1] - h[j] * G[i, 1]) / det
        cand[:, 1] = (G[i, 0] * h[j] - G[j, 0] * h[i]) / det
        feasible = (cand @ G.T <= bound).all(axis=1)
        if not feasible.any():
            return _least_violation(G, h, np.ones(G.shape[0])), False
    cand = cand[feasible]
    d = cand - a_des
    best = int(np.argmin((d * d).sum(axis=1)))
    return cand[best], True


def _inside_polygon(
    a: np.ndarray,
    J: np.ndarray,
    g: np.ndarray,
    J1: np.ndarray,
    J1v: np.ndarray,
    A: float,
    Om: float,
    T: float,
) -> bool:
    """Whether ``project_to_polygon`` would return ``a`` itself for SM's polygon.

    The polygon is ``G = [J; -J; T J1; -T J1]``, ``h = [A - g; A + g; Om - J1v;
    Om + J1v]`` (docs/theory.md §4). The rows are tested as ``project_to_polygon``'s raw
    shortcut tests them, wheel by wheel, without building ``G`` and ``h``; False
    means "not shown", and the caller then projects.
    """
    if abs(float(a[0])) + abs(float(a[1])) > 1e4:
        return False
    c, c1 = (J @ a).tolist(), (J1 @ a).tolist()
    for ci, gi, di, ri in zip(c, g.tolist(), c1, J1v.tolist(), strict=True):
        up, down = A - gi, A + gi  # the rows J and -J
        fast, slow = Om - ri, Om + ri  # the rows T J1 and -T J1
        tdi = T * di
        if not (
            up >= 0.0
            and down >= 0.0
            and fast >= 0.0
            and slow >= 0.0
            and ci <= up
            and -ci <= down
            and tdi <= fast
            and -tdi <= slow
        ):
            return False
    return True


_PAIR_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(m, k=1)``, cached (it costs more than the projection)."""
    pairs = _PAIR_CACHE.get(m)
    if pairs is None:
        pairs = _PAIR_CACHE[m] = np.triu_indices(m, k=1)
    return pairs


def _least_violation(G: np.ndarray, h: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``argmin_a max_k (G_k a - h_k)``, bounded, via a small LP."""
    from scipy.optimize import linprog  # rare path: keep scipy out of the hot import

    M = G.shape[0]
    c = np.array([0.0, 0.0, 1.0])
    A_ub = np.column_stack([G, -np.ones(M)])
    res = linprog(c, A_ub=A_ub, b_ub=h, bounds=[(None, None), (None, None), (0, None)])
    if res.status != 0:
        return np.zeros(2)
    return res.x[:2]


# ---------------------------------------------------------------------------
# The synchronized method (paper §II)
# ---------------------------------------------------------------------------


def repulsion_centre(y: float, frontiers: np.ndarray) -> float:
    """The lateral line eq. 7's repulsion pushes a point-turn ICR toward, m.

    In point-turn mode wheel i's frontier ``W_i = 0`` is the line ``y = y_i``. The
    paper's ``f_r = (0, -epsilon y)`` pushes toward ``y = 0``, inside the strip
    between the wheel rows. Outside the outermost frontiers it would pull the ICR
    across them (and the wheels past their stops); there the centre is ``y`` itself:
    no repulsion.

    Parameters
    ----------
    y : float
        The ICR's lateral position, m.
    frontiers : (K,) ndarray
        The wheels' lateral positions ``y_i``, m, sorted.
    """
    if y < float(frontiers[0]) or y > float(frontiers[-1]):
        return y
    return 0.0


def potential_field(
    q: np.ndarray,
    target_q: np.ndarray,
    epsilon: float,
    reference_distance: float,
    centre: float | np.ndarray = 0.0,
) -> np.ndarray:
    """Artificial force ``f_p = f_a + f_r`` on the ICR in point-turn mode (eq. 7).

    ``f_a = p̂ - p`` attracts to the target; ``f_r = (0, -epsilon (y - centre))``
    pushes toward the lateral centre (``repulsion_centre``: 0 between the wheel rows,
    the paper's case) and is reduced linearly with the
    distance to the target (paper §II-B), reaching full strength at
    ``reference_distance``.

    Parameters
    ----------
    q : (..., 2) ndarray
        ICR positions ``(x, y)``, m, body frame.
    target_q : (2,) ndarray
        Target ICR, m.
    epsilon : float
        Repulsion strength, 1/m... dimensionless gain on the lateral offset.
    reference_distance : float
        Distance at which the repulsion is not reduced, m (the transition's start).

    Returns
    -------
    ndarray, same shape as ``q``
        Force in m (it multiplies ``K_v`` to give a velocity).
    """
    q = np.asarray(q, dtype=float)
    f = np.asarray(target_q, dtype=float) - q
    d = np.linalg.norm(f, axis=-1)
    scale = np.minimum(1.0, d / max(reference_distance, 1e-9))
    fr = np.zeros_like(q)
    fr[..., 1] = -epsilon * (q[..., 1] - centre) * scale
    return f + fr


@dataclass(frozen=True)
class SMOptions:
    """Options of the synchronized method.

    Attributes
    ----------
    saturation : str
        ``"polygon"`` (default): project the desired ICR acceleration onto the
        polygon of accelerations that meet both the acceleration limit and the
        next-step speed limit (docs/theory.md §4). ``"paper"``: the paper's rule, the
        largest acceleration along the field direction (eq. 5-6), then scale the
        velocity after integrating (§II-A).
    margin : float
        Fraction of both limits held in reserve (docs/theory.md §4 suggests 10%).
    safe_margin : float
        The reserve once the tracking error has said the plant is not the model
        (:mod:`.margins`): a wheel at its limit has no authority left to stay on the
        ICR, so a slow, delayed or lagging unit needs more than 10%.
    adapt_error : float or None
        Moving-mean tracking error (estimated wheel angle minus where the previous
        period sent it) that switches to ``safe_margin``, rad; None: never.
    adapt_window : float
        Time constant of that moving mean, s.
    braking : float
        Fraction of the (reduced) acceleration limit planned for braking onto the
        target (polygon variant only); the rest absorbs the ``g`` term.
    estimator : bool
        Feed back the EKF estimate of the ICR (paper §III-A, the default), or, with
        ``False``, the controller's own plan, each drive closing its loop on its own
        measured angle (``DriveObserver``) and no wheel ever deactivated.
    fault_detection : bool
        Deactivate a wheel whose angle persistently disagrees with the prediction,
        and let it back when it agrees again (needs the estimator).
    """

    saturation: str = SATURATION_POLYGON
    margin: float = 0.1
    safe_margin: float = 0.15
    adapt_error: float | None = math.radians(0.04)
    adapt_window: float = 0.4
    braking: float = 0.7
    estimator: bool = True
    fault_detection: bool = True

    def __post_init__(self) -> None:
        margins = {"margin": self.margin, "safe_margin": self.safe_margin}
        check_adaptation(margins, self.adapt_error, self.adapt_window)


def loop_start(
    rover: Rover,
    chart: str,
    initial_angles: np.ndarray,
    initial_q: np.ndarray,
    options: SMOptions,
    active: np.ndarray,
) -> tuple[ChartState, DriveObserver, IcrTracker | None, np.ndarray]:
    """How a closed-loop controller (``sm``, ``to``) starts: at rest at the ICR
    ``initial_q``, with the drive observer and, optionally, the ICR tracker it owns.

    The run starts from the homed, aligned steering (the drives' own encoders after
    homing): the observer starts from ``initial_angles`` (N,) rad and the tracker
    from the ICR ``initial_q`` they are aligned to, both with the homing variance.
    ``options`` is any options object with ``estimator`` and ``fault_detection``
    (``SMOptions``, ``TOOptions``).

    Returns
    -------
    state : ChartState
        At ``initial_q`` with zero velocity.
    observer : DriveObserver
    tracker : IcrTracker or None
        None with ``options.estimator`` off.
    active : (N,) ndarray of bool
        The tracker's active wheels, or ``active`` unchanged without a tracker.
    """
    observer = DriveObserver(
        initial_angles,
        rover.steering,
        rover.controller.T,
        rover.sensors.angle_noise**2,
        initial_variance=HOMED_ANGLE_STD**2,
    )
    tracker = (
        IcrTracker(rover, chart, initial_q, HOMED_ANGLE_STD**2, options.fault_detection)
        if options.estimator
        else None
    )
    state = ChartState(chart, initial_q, np.zeros(2))
    return state, observer, tracker, (tracker.active if tracker is not None else active)


def loop_command(
    rate: np.ndarray,
    planned: np.ndarray,
    plan: ChartState,
    infeasible: bool,
    route: str,
    active: np.ndarray,
    track=None,
    estimate: ChartState | None = None,
) -> Command:
    """The period's :class:`Command` of a controller that plans (``sm``, ``to``).

    Without a ``track`` (no estimator in the loop) the drives follow the plan's ICR;
    with one they follow the ``estimate``, and the command carries the wheels in use
    (``active``, (N,) bool), the covariance and the period's fault decisions.
    ``rate`` and ``planned`` are (N,) arrays, rad/s and rad.
    """
    if track is None:
        return Command(
            rate=rate, angle=planned, icr=plan.n, plan=plan, infeasible=infeasible, route=route
        )
    return Command(
        rate=rate,
        angle=np.where(active, planned, np.nan),
        icr=estimate.n,
        plan=plan,
        infeasible=infeasible,
        active=active.copy(),
        estimate=estimate,
        estimate_cov=track.P,
        detections=track.detections,
        reactivations=track.reactivations,
        route=route,
    )


def braking_speed(distance: np.ndarray, accel, braking: float = 0.7) -> np.ndarray:
    """``sqrt(2 braking accel |distance|)``: the speed, rad/s, from which a drive that
    decelerates at ``braking accel`` (rad/s², scalar or (N,)) stops within ``distance``
    (N,) rad (docs/theory.md §7)."""
    return np.sqrt(2.0 * braking * accel * np.abs(distance))


def catch_up_command(delta: np.ndarray, limits, braking: float = 0.7) -> np.ndarray:
    """Speed commands that bring deactivated drives back to their planned angles, rad/s.

    ``sign(Δ) min(Omega_max, sqrt(2 braking A_max |Δ|))`` for ``Δ`` (N,) rad: the
    braking speed of docs/theory.md §7, so a drive far behind (a slow unit that recovered)
    arrives without the overshoot eq. 9 would give it.
    """
    return np.sign(delta) * np.minimum(
        limits.max_rate, braking_speed(delta, limits.max_accel, braking)
    )


def approach_limited(
    command: np.ndarray,
    delta: np.ndarray,
    omega_n: np.ndarray,
    plan_rate: np.ndarray,
    plan_rate_next: np.ndarray,
    limits,
    T: float,
) -> np.ndarray:
    """A tracking command kept to a speed toward the plan from which the drive can
    still brake onto it, rad/s (N,).

    Eq. 9 lands on the next planned angle whenever one period's ramp can; a drive
    further off (it lagged, or the plan jumped) gets eq. 9's full ramp toward the plan
    period after period and arrives with a speed error it cannot take back in time,
    so it overshoots, and on a plant that lags it rings. Here, for a drive more than
    one period's ramp (``A_max T² / 2``) off its plan, the speed toward the plan at the
    end of the period, ``u = sign(e) (ω_c - r_next)``, is kept to what braking at the
    acceleration the plan leaves the drive, ``a = A_max - |Δr| / T``, takes back
    within the distance left after the period: ``u² <= 2 a (|e| - (u_n + u) T / 2)``,
    with ``e`` the plan's angle at the start of the period minus the drive's and
    ``u_n`` the speed toward it now (docs/theory.md §7, the braking speed). Nearer the
    plan the command is unchanged. The result is kept within the speeds reachable in
    one period and ``±Omega_max``.

    Parameters
    ----------
    command : (N,) ndarray
        The tracking command (eq. 9 or ``actuators.tracking_command``), rad/s.
    delta : (N,) ndarray
        Planned angle at the end of the period minus the current angle, rad.
    omega_n : (N,) ndarray
        Current speed of each drive's ramp, rad/s.
    plan_rate, plan_rate_next : (N,) ndarray
        Planned rates at the start and the end of the period, rad/s.
    limits, T : SteeringLimits, float
    """
    A = limits.max_accel
    error = delta - 0.5 * (plan_rate + plan_rate_next) * T
    toward = np.where(error >= 0.0, 1.0, -1.0)
    a = np.maximum(A - np.abs(plan_rate_next - plan_rate) / T, 0.1 * A)
    h = 0.5 * a * T
    closing = toward * (omega_n - plan_rate)
    radicand = h * h + 2.0 * a * (np.abs(error) - 0.5 * closing * T)
    u_max = np.sqrt(np.maximum(radicand, 0.0)) - h
    far = np.abs(error) > 0.5 * A * T * T
    over = far & (toward * (command - plan_rate_next) > u_max)
    limited = np.where(over, plan_rate_next + toward * u_max, command)
    reach = A * T
    limited = np.clip(limited, omega_n - reach, omega_n + reach)
    return np.clip(limited, -limits.max_rate, limits.max_rate)


def hold_command(
    observer: DriveObserver, limits, T: float, icr: np.ndarray, active: np.ndarray, status: str
) -> Command:
    """The period's command while the tracker cannot start: every drive brought to
    rest within ``A_max`` (rates (N,) rad/s), no planned angle; the observer is told.

    ``icr`` (3,) is the controller's current ICR, ``active`` (N,) its wheels, and
    ``status`` says why it holds (``/controller/status``).
    """
    rate = observer.profile_rate
    rate = np.sign(rate) * np.maximum(np.abs(rate) - limits.max_accel * T, 0.0)
    observer.predict(rate)
    return Command(
        rate=rate, angle=np.full(rate.shape, np.nan), icr=icr, active=active.copy(), status=status
    )


class SynchronizedController(ChartSetup):
    """The paper's synchronized method (SM): §II-A to §II-D.

    Each period: potential field (eq. 7, point-turn only) → nested P-controller
    (eq. 8) → saturation to the feasible ICR accelerations (eq. 4-6, docs/theory.md §4) →
    bilinear integration → planned angles (eq. 1-2) → ramp commands (eq. 9, made
    deadbeat by ``actuators.tracking_command``).

    The ICR state fed back is the controller's own plan until an estimator is
    attached; the drives' current angles come from a ``DriveObserver``.
    """

    name = "sm"

    def __init__(self, rover: Rover, mode: str, options: SMOptions | None = None) -> None:
        self.options = options or SMOptions()
        if self.options.saturation not in SATURATIONS:
            raise ValueError(f"unknown saturation {self.options.saturation!r}")
        super().__init__(rover, mode)
        self.gains = rover.controller
        self.state: ChartState | None = None
        self.target_q: np.ndarray | None = None
        self.reference_distance = 1.0
        self._frontiers = np.unique(self.positions[:, 1])  # point turn: W_i = 0 at y_i
        self.route = kin.ROUTE_NEAREST
        self.observer: DriveObserver | None = None
        self._lam = np.linspace(0.0, 1.0, TRAVEL_SAMPLES)
        self._lookahead_T = np.array([k * self.T for k in LOOKAHEAD_STEPS])
        self.margins = self._new_margins()

    def _new_margins(self) -> MarginAdapter:
        o = self.options
        return MarginAdapter(
            (o.margin, o.margin),
            (o.safe_margin, o.safe_margin),
            o.adapt_error,
            o.adapt_window,
            self.rover.n_wheels,
            self.T,
        )

    # -- interface ---------------------------------------------------------
    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        q = kin.q_from_n(target.n, self.chart)
        self.state, self.observer, self.tracker, self.active = loop_start(
            self.rover, self.chart, initial_angles, q, self.options, self.active
        )
        self.margins = self._new_margins()
        self.set_target(target)

    def set_target(self, target: Target) -> None:
        self.target = target
        # The run-time frontier guard: a representative reachable from the wheels'
        # current angles, or hold where the plan is.
        active = self.active
        self.target_q, self.route = kin.reachable_target(
            self.positions[active],
            self.limits,
            self.chart,
            target.n,
            self.state.q,
            self.observer.angle[active],
        )
        self.reference_distance = float(np.linalg.norm(self.target_q - self.state.q))

    def step(self, measurement: Measurement) -> Command:
        angle_now = self.observer.update(measurement.angle)
        track = path = estimate = None
        if self.tracker is not None:
            track = self.tracker.update(measurement.angle, measurement.rate, self.state.q)
            if track is None:
                return self._hold(self.tracker.status)
            x = track.x
            path = self._path_terms(float(x[0]), float(x[1]), float(x[2]), float(x[3]))
            state = estimate = ChartState(self.chart, x[:2].copy(), x[2:].copy())
            self.margins.observe(
                kin.steering_angles(self.positions, x[:2], self.chart), self.active
            )
        else:
            state = self.state
            self.margins.observe(angle_now, self.active)
        all_active = bool(self.active.all())
        a, infeasible = self._acceleration(state, path, all_active)
        T = self.T
        if self.options.saturation == SATURATION_PAPER:
            qdot_next = self._scale_velocity(state.q, state.qdot + T * a)
            qd0, qd1 = float(qdot_next[0]), float(qdot_next[1])
        else:
            qd0 = float(state.qdot[0]) + T * float(a[0])
            qd1 = float(state.qdot[1]) + T * float(a[1])
        # Bilinear integration, q + T/2 (q̇ + q̇_next), on scalars.
        half_T = 0.5 * T
        q_next = np.array(
            [
                float(state.q[0]) + half_T * (float(state.qdot[0]) + qd0),
                float(state.q[1]) + half_T * (float(state.qdot[1]) + qd1),
            ]
        )
        qdot_next = np.array([qd0, qd1])
        plan = ChartState(self.chart, q_next, qdot_next)
        planned = kin.planned_angles(self.positions, q_next, self.chart, angle_now, self.limits)
        self.margins.sent(planned)
        # A deactivated wheel keeps following the plan, so that one which recovers
        # can agree with the estimate again (a blocked one cannot).
        rate = tracking_command(
            planned - angle_now,
            self.observer.profile_rate,
            kin.jacobian(self.positions, state.q, self.chart) @ state.qdot,
            kin.jacobian(self.positions, q_next, self.chart) @ qdot_next,
            self.limits,
            T,
        )
        if not all_active:
            back = catch_up_command(planned - angle_now, self.limits, self.options.braking)
            rate = np.where(self.active, rate, back)
        obs = self.observer
        if self.options.saturation != SATURATION_PAPER:
            # The paper's rule is kept as the paper has it, to show its pitfall (README).
            rate = guard_stops(rate, angle_now, obs.profile_rate, self.limits, T, obs.margin())
        self.observer.predict(rate, None if all_active else ~self.active)
        self.state = plan
        if track is not None:
            obs = self.observer
            self.tracker.predict(q_next, qdot_next, obs.angle, obs.profile_rate, obs.error_variance)
        return loop_command(
            rate, planned, plan, infeasible, self.route, self.active, track, estimate
        )

    def set_limits(self, limits) -> None:
        """Plan and command with ``limits`` (what the slowest drive achieves) from now on."""
        self.limits = limits
        self.observer.limits = limits

    def _hold(self, status: str) -> Command:
        """Bring the drives to rest within ``A_max`` while the tracker cannot start."""
        return hold_command(self.observer, self.limits, self.T, self.state.n, self.active, status)

    # -- internals ---------------------------------------------------------
    def _path_terms(self, q0: float, q1: float, v0: float, v1: float):
        """``U``, ``W`` of every wheel along the path to the target, in one batch.

        Rows ``0 .. TRAVEL_SAMPLES - 1`` are the straight chart path
        ``q + lam (target - q)`` (``lam`` in ``linspace(0, 1, TRAVEL_SAMPLES)``, so
        row 0 is ``q`` itself) and the last row is the next position ``q + T q̇``.

        Returns
        -------
        U, W : ndarray, shape (TRAVEL_SAMPLES + 1, N)
        grad : tuple or None
            As ``kinematics.chart_terms_batch``.
        angles : ndarray, shape (TRAVEL_SAMPLES, N)
            Steering angles along the path, rad.
        """
        T = self.T
        d0, d1 = float(self.target_q[0]) - q0, float(self.target_q[1]) - q1
        rows = [(q0 + lam * d0, q1 + lam * d1) for lam in self._lam.tolist()]
        rows.append((q0 + T * v0, q1 + T * v1))
        U, W, grad = kin.chart_terms_batch(self.positions, np.array(rows), self.chart)
        return U, W, grad, kin.angles_from_UW(U[:-1], W[:-1])

    def _acceleration(
        self, state: ChartState, path=None, all_active: bool | None = None
    ) -> tuple[np.ndarray, bool]:
        """The ICR acceleration of this period (eq. 4-8, docs/theory.md §4), and infeasible.

        ``path`` is ``_path_terms`` at ``state`` when the caller already has it, and
        ``all_active`` is ``self.active.all()``.
        """
        T = self.T
        q, qdot = state.q, state.qdot
        if self.mode == POINT_TURN:
            centre = repulsion_centre(float(q[1]), self._frontiers)
            field = potential_field(
                q, self.target_q, self.gains.repulsion, self.reference_distance, centre
            )
        else:
            field = self.target_q - q
        active = self.active
        if all_active is None:
            all_active = bool(active.all())
        P = self.positions if all_active else self.positions[active]
        J, g = kin.jacobian_and_second_order(P, q, qdot, self.chart)
        rate_margin, accel_margin = self.margins.margins
        A = (1.0 - accel_margin) * self.limits.max_accel
        Om = (1.0 - rate_margin) * self.limits.max_rate
        v_des = self.gains.kv * field
        if self.options.saturation == SATURATION_PAPER:
            return paper_saturation(J, g, self.gains.ka * (v_des - qdot), A)
        if path is None:
            path = self._path_terms(float(q[0]), float(q[1]), float(qdot[0]), float(qdot[1]))
        U, W, grad, angles = path
        if not all_active:
            # (C order, as the sum over the path below must add in the same order.)
            U, W = U[:, active], W[:, active]
            angles = np.ascontiguousarray(angles[:, active])
            if grad is not None:
                grad = tuple(c[:, active] if c.shape[1] > 1 else c for c in grad)
        # The speed limit binds at the *next* ICR position: J changes along the path,
        # and evaluating it here lets the wheel rates outrun Omega_max (docs/theory.md §4).
        # That is the last row of the path terms. (The products with J stay matrix
        # products: BLAS rounds them differently from written-out sums, and the
        # closed loop through the EKF amplifies any rounding difference.)
        last = None if grad is None else tuple(np.broadcast_to(c[-1], U[-1].shape) for c in grad)
        J1 = np.stack(kin.jacobian_batch(U[-1], W[-1], last), axis=-1)
        J1v = J1 @ qdot
        v_des = v_des * self._speed_ratio(P, q, v_des, angles, J1, A, Om)
        a_des = self.gains.ka * (v_des - qdot)
        if _inside_polygon(a_des, J, g, J1, J1v, A, Om, T):
            return a_des, False  # what project_to_polygon returns then, without G and h
        TJ1 = T * J1
        G = np.concatenate([J, -J, TJ1, -TJ1])
        h = np.concatenate([A - g, A + g, Om - J1v, Om + J1v])
        a, feasible = project_to_polygon(a_des, G, h)
        if not feasible:
            # Keep the acceleration limit, which the drives cannot exceed, and let the
            # speed use its margin: the least violation of all constraints at once
            # would disregard a_des and can steer the ICR toward a frontier.
            n2 = 2 * P.shape[0]
            a, _ = project_to_polygon(a_des, G[:n2], h[:n2])
        return a, not feasible

    def _speed_ratio(self, P, q, v_des, angles, J1, A: float, Om: float) -> float:
        """The factor (at most 1) on the desired ICR velocity ``v_des`` that keeps every
        wheel's implied rate within its cap, now and along the look-ahead (docs/theory.md §4).

        Asking only for an ICR speed the wheels can reach keeps the field's direction;
        otherwise the projection trades direction for speed and the ICR leaves the
        field's path toward a frontier. Each wheel must also be able to stop on its
        target angle: its implied rate is capped at the braking speed
        ``sqrt(2 A |Δs|)``, as a ramped drive's own trapezoid does (docs/theory.md §7),
        so the P-controller's tail does not overshoot. "Remaining" is the angle each
        wheel still turns along the straight chart path to the target (its total
        variation, ``angles`` along it), not the plain difference: a wheel that must
        swing out and back would otherwise stall the whole ICR.
        """
        remaining = np.abs(kin.wrap_axis(angles[1:] - angles[:-1])).sum(axis=0)
        cap = np.minimum(Om, braking_speed(remaining, A, self.options.braking))
        implied = np.abs(J1 @ v_des)
        # Look ahead along the desired velocity too: where J grows along the path
        # (the ICR passing near a wheel) the speed must come down before the wheel
        # rate does, since braking takes Omega_max / A_max (about 5 s here). The
        # look-ahead uses the speed the wheels allow now and stops at the target.
        # All LOOKAHEAD_STEPS points are evaluated at once.
        speed = kin.vector_norm(v_des)
        if speed > 0.0:
            least = float(np.min(cap / np.where(implied <= 1e-300, 1e-300, implied)))
            reachable = speed * min(1.0, least)  # (a NaN least counts as 1)
            distance = kin.vector_norm(self.target_q - q)
            ahead = np.minimum(self._lookahead_T * reachable, distance)
            qs = q + ahead[:, None] * (v_des / speed)  # along the heading
            Jk = np.empty((qs.shape[0], P.shape[0], 2))
            Jk[:, :, 0], Jk[:, :, 1] = kin.jacobian_batch(*kin.chart_terms_batch(P, qs, self.chart))
            implied = np.maximum(implied, np.abs(Jk @ v_des).max(axis=0))
        over = implied > cap  # the wheels whose implied rate exceeds their cap
        return float(np.min(cap[over] / implied[over])) if over.any() else 1.0

    def _scale_velocity(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """The paper's post-hoc speed scaling (§II-A): exact since eq. 3 is linear."""
        J = kin.jacobian(self.positions[self.active], q, self.chart)
        peak = float(np.max(np.abs(J @ qdot)))
        Om = (1.0 - self.margins.margins[0]) * self.limits.max_rate
        return qdot * (Om / peak) if peak > Om else qdot


# ---------------------------------------------------------------------------
# The naive method (eq. 15, docs/theory.md §7)
# ---------------------------------------------------------------------------


class NaiveController:
    """The paper's naive method (NM), eq. 15, with the braking cap of docs/theory.md §7.

    ``omega_c,i = Omega_max Δs_i / max_j |Δs_j|``, each capped at its braking speed
    ``sqrt(2 A_max |Δs_i|)``. ``Δs`` is the plain difference to the target angles
    from the measured angles, never wrapped.
    """

    name = "nm"

    def __init__(self, rover: Rover, mode: str) -> None:
        self.rover = rover
        self.mode = mode
        self.positions = rover.positions
        self.limits = rover.steering
        self.active = np.ones(rover.n_wheels, dtype=bool)
        self.target: Target | None = None
        self.target_angles: np.ndarray | None = None
        self._last_angle: np.ndarray | None = None
        self._fit_n: np.ndarray | None = None

    def reset(self, initial_angles: np.ndarray, target: Target) -> None:
        self._last_angle = np.asarray(initial_angles, float).copy()
        self._fit_n = target.n
        self.set_target(target)

    def set_target(self, target: Target) -> None:
        self.target = target
        self.target_angles = kin.steering_angles_from_n(self.positions, target.n)

    def step(self, measurement: Measurement) -> Command:
        angle = np.where(np.isfinite(measurement.angle), measurement.angle, self._last_angle)
        self._last_angle = angle
        delta = np.where(self.active, self.target_angles - angle, 0.0)
        peak = float(np.max(np.abs(delta)))
        if peak < 1e-12:
            rate = np.zeros_like(delta)
        else:
            rate = self.limits.max_rate * delta / peak
            cap = braking_speed(delta, self.limits.max_accel, 1.0)
            rate = np.sign(rate) * np.minimum(np.abs(rate), cap)
        if self.active.all():
            P, fitted = self.positions, angle
        else:
            P, fitted = self.positions[self.active], angle[self.active]
        # Five warm-started iterations; where the wheels disagree (a blocked one) they
        # need not converge, and the drive speeds follow this fit, not the best one.
        self._fit_n = kin.fit_icr(P, fitted, n0=self._fit_n, iterations=5)
        return Command(
            rate=rate, angle=np.where(self.active, self.target_angles, np.nan), icr=self._fit_n
        )


def closed_loop_poles(kv: float, ka: float, T: float) -> dict:
    """Poles of the nested P-controller without saturation (eq. 8, docs/theory.md §5).

    ``G(z) = Kv Ka T²(z+1) / (2z² + (Kv Ka T² - 4 + 2 Ka T) z + Ka (Kv T² - 2T) + 2)``.

    Parameters
    ----------
    kv, ka : float
        Gains, 1/s.
    T : float
        Sample period, s.

    Returns
    -------
    dict
        ``poles`` as ``[re, im]`` pairs, ``stable`` (both inside the unit circle) and
        ``no_overshoot`` (both real and positive).
    """
    coeffs = [2.0, kv * ka * T * T - 4.0 + 2.0 * ka * T, ka * (kv * T * T - 2.0 * T) + 2.0]
    roots = np.roots(coeffs)
    real = bool(np.all(np.abs(roots.imag) < 1e-12))
    return {
        "kv": kv,
        "ka": ka,
        "T": T,
        "poles": [[float(r.real), float(r.imag)] for r in sorted(roots, key=lambda r: -r.real)],
        "stable": bool(np.all(np.abs(roots) < 1.0)),
        "no_overshoot": real and bool(np.all(roots.real > 0.0)),
    }
