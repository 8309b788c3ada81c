"""State estimation: the steering drives' own angles, and the ICR (paper §III).

``DriveObserver`` tracks each steering unit's angle from its known ramp profile and
the noisy angle sensor, one scalar Kalman filter per wheel. The synchronized
controller needs it because eq. 9 turns a planned angle into a speed command from
the *current* angle: feeding raw sensor noise (0.5° at 1 sigma) into eq. 9 would ask
for accelerations far above ``A_max``.

``IcrEKF`` is the paper's extended Kalman filter of the ICR position and velocity in
the mode's chart (§III-A, eq. 10-14), with the §III-B initialization and an NIS test
for divergence. Pure numpy; nothing here does I/O.
"""

from __future__ import annotations

import math
from collections import deque
from functools import lru_cache
from statistics import NormalDist

import numpy as np

from . import kinematics as kin
from .actuators import ramp_profile
from .model import SteeringLimits


class DriveObserver:
    """Per-wheel angle observer driven by the commanded ramp profile.

    Prediction integrates the same ramp the drive's profile generator runs
    (``actuators.ramp_profile``), which is exact for a healthy unit; the update is a
    scalar Kalman step on the measured angle.

    Parameters
    ----------
    initial_angle : (N,) ndarray
        First angle estimate, rad.
    limits : SteeringLimits
    T : float
        Period, s.
    R : float
        Angle measurement variance, rad^2. Zero means the sensors are exact.
    Q : float
        Angle process variance per period, rad^2 (model error of the drive).
    initial_variance : float, optional
        Variance of ``initial_angle``, rad^2; default ``R`` (a first measurement).

    Attributes
    ----------
    P : (N,) ndarray
        The variance the gain is computed from, rad^2 (it includes ``Q``).
    error_variance : (N,) ndarray
        The variance of the angle error when the drive runs its ramp exactly (a
        healthy unit: no process error), rad^2: ``V⁺ = (1 - K)² V + K² R`` with the
        gain actually used, started from 0. It is what a drive following a plan from
        this estimate misses the plan by (``tracking``). It starts from 0, not from
        ``initial_variance``: a homing error offsets the drive's zero, so the drive
        still executes exactly what it is told in its own angles (to the plan, that
        error is a bias of the sensor, not of the execution).
    """

    def __init__(
        self,
        initial_angle: np.ndarray,
        limits: SteeringLimits,
        T: float,
        R: float,
        Q: float = (2e-5) ** 2,
        initial_variance: float | None = None,
    ) -> None:
        self.angle = np.asarray(initial_angle, dtype=float).copy()
        self.profile_rate = np.zeros_like(self.angle)
        self.limits = limits
        self.T = T
        self.R = float(R)
        self.Q = float(Q)
        self.P = np.full_like(self.angle, self.R if initial_variance is None else initial_variance)
        self.error_variance = np.zeros_like(self.P)

    def update(self, measured_angle: np.ndarray) -> np.ndarray:
        """Correct with measured angles (NaN entries are skipped); returns the estimate."""
        z = np.asarray(measured_angle, dtype=float)
        ok = np.isfinite(z)
        all_ok = bool(ok.all())
        if self.R <= 0.0:
            self.angle = z.copy() if all_ok else np.where(ok, z, self.angle)
            self.P = np.where(ok, 0.0, self.P)
            self.error_variance = np.where(ok, 0.0, self.error_variance)
            return self.angle
        if all_ok:
            K = self.P / (self.P + self.R)
            self.angle = self.angle + K * (z - self.angle)
        else:
            K = np.where(ok, self.P / (self.P + self.R), 0.0)
            self.angle = self.angle + K * np.where(ok, z - self.angle, 0.0)
        self.P = (1.0 - K) * self.P
        self.error_variance = (1.0 - K) ** 2 * self.error_variance + K * K * self.R
        return self.angle

    def margin(self) -> np.ndarray:
        """How far the true angles may be from the estimate, (N,) rad.

        Three standard deviations of ``P``; 0 where the last measurement was exact.
        """
        return 3.0 * np.sqrt(self.P)

    def predict(self, command: np.ndarray, untrusted: np.ndarray | None = None) -> None:
        """Advance the model by one period under the speed command, rad/s.

        ``untrusted`` (N,) bool marks wheels whose drive is known not to follow its
        model (deactivated for a fault): their variance grows by ``R`` per period, so
        their estimate follows the measurements instead of the ramp.
        """
        lim = self.limits
        Om, lo, hi = lim.max_rate, lim.min_angle, lim.max_angle
        target = np.clip(command, -Om, Om)
        self.profile_rate, distance = ramp_profile(self.profile_rate, target, lim.max_accel, self.T)
        self.angle = np.clip(self.angle + distance, lo, hi)
        if untrusted is not None and np.any(untrusted):
            grow = np.where(untrusted, max(self.R, VARIANCE_FLOOR), self.Q)
            self.P = self.P + grow
            self.error_variance = self.error_variance + grow
        else:
            self.P = self.P + self.Q


# ---------------------------------------------------------------------------
# The ICR extended Kalman filter (paper §III, docs/theory.md §3 and §9)
# ---------------------------------------------------------------------------


#: Variance used in place of a zero sensor variance (an exact sensor), rad^2 or
#: rad^2/s^2, so that the innovation covariance stays invertible.
VARIANCE_FLOOR = (1e-6) ** 2

#: Default white-acceleration standard deviation of the ICR, per chart.
#: The synchronized controller keeps every wheel under ``A_max`` (0.0302 rad/s² on
#: the ExoMars breadboard, docs/theory.md §12); with ``|J_i|`` of order 1 (rad/rad on the
#: unisphere equator, ~1/0.9 rad/m for a point-turn ICR near the rover centre) the
#: ICR's own acceleration is of the same order. The filter's process noise stands
#: for the controller-plan error, not for the whole acceleration, so a value a little
#: above ``A_max`` is a loose but safe choice: 0.05 rad/s² (unisphere) and
#: 0.05 m/s² (cartesian).
DEFAULT_ACCEL_STD = {kin.CARTESIAN: 0.05, kin.UNISPHERE: 0.05}

#: Initial standard deviations of the weak prior added to the initial information
#: (``initialize``): position (m or rad) and velocity (m/s or rad/s), per chart.
INITIAL_PRIOR_STD = {kin.CARTESIAN: (2.0, 1.0), kin.UNISPHERE: (1.0, 0.5)}


def default_process_noise(chart: str, T: float, accel_std: float | None = None) -> np.ndarray:
    """Discrete white-noise-acceleration process covariance ``Q`` for eq. 13.

    Per chart axis, ``Q_axis = accel_std² [[T⁴/4, T³/2], [T³/2, T²]]``, laid out for the
    state ``x = [q0, q1, q̇0, q̇1]``.

    Parameters
    ----------
    chart : str
        ``"cartesian"`` or ``"unisphere"``.
    T : float
        Period, s.
    accel_std : float, optional
        1-sigma ICR acceleration per period, m/s² (cartesian) or rad/s² (unisphere).
        Defaults to ``DEFAULT_ACCEL_STD[chart]`` (0.05 in both charts).

    Returns
    -------
    ndarray, shape (4, 4)
    """
    if chart not in kin.CHARTS:
        raise ValueError(f"unknown chart {chart!r}")
    if T <= 0.0:
        raise ValueError("T must be positive")
    sigma = DEFAULT_ACCEL_STD[chart] if accel_std is None else float(accel_std)
    if sigma < 0.0:
        raise ValueError("accel_std must not be negative")
    I2 = np.eye(2)
    block = np.array([[T**4 / 4.0, T**3 / 2.0], [T**3 / 2.0, T**2]])
    return sigma * sigma * np.kron(block, I2)


def state_transition(T: float) -> np.ndarray:
    """The constant-velocity system matrix ``F`` of eq. 13, shape (4, 4)."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = T
    return F


def kalman_update(
    x: np.ndarray, P: np.ndarray, y: np.ndarray, H: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """EKF measurement update in information form, on stacked arrays.

    The gain ``K = P⁺ Hᵀ W`` with ``P⁺ = (P⁻¹ + HᵀWH)⁻¹`` equals the textbook
    ``P Hᵀ S⁻¹``; only 4×4 systems are solved whatever the number of rows. The
    covariance is formed with the Joseph form. A row with weight 0 is not used.

    Parameters
    ----------
    x : (..., 4) ndarray
        Prior state.
    P : (..., 4, 4) ndarray
        Prior covariance (may be singular).
    y : (..., m) ndarray
        Innovation ``z - h(x)``; 0 on unused rows.
    H : (..., m, 4) ndarray
        Measurement Jacobian at ``x``.
    w : (..., m) ndarray
        Inverse measurement variances ``1 / R``; 0 on unused rows.

    Returns
    -------
    x_post : (..., 4) ndarray
    P_post : (..., 4, 4) ndarray
    nis : (...) ndarray
        ``yᵀ S⁻¹ y`` with ``S = H P Hᵀ + R`` over the used rows.
    """
    Ht = np.swapaxes(H, -1, -2)
    HtW = Ht * w[..., None, :]  # (..., 4, m)
    eye = np.eye(4)
    K = np.linalg.solve(eye + P @ (HtW @ H), P) @ HtW  # = P Hᵀ S⁻¹
    dx = (K @ y[..., None])[..., 0]
    IKH = eye - K @ H
    r = np.divide(1.0, w, out=np.zeros_like(w), where=w > 0.0)
    P_new = IKH @ P @ np.swapaxes(IKH, -1, -2) + (K * r[..., None, :]) @ np.swapaxes(K, -1, -2)
    P_new = 0.5 * (P_new + np.swapaxes(P_new, -1, -2))
    # S⁻¹ y = R⁻¹ (y - H K y), so the NIS needs no m×m solve.
    nis = np.sum(y * (w * (y - (H @ dx[..., None])[..., 0])), axis=-1)
    return x + dx, P_new, nis


def execution_covariance(
    J: np.ndarray, M: np.ndarray, angle_variance: np.ndarray, floor: np.ndarray
) -> np.ndarray:
    """Prior covariance of the ICR state when the drives execute the controller's plan.

    Each drive turns, by its ramp, from the angle its observer believes to the
    planned one, so it ends off the plan by its observer's error ``d_i`` (variance
    ``angle_variance``), whatever the error of the estimate the plan was made from
    (``docs/results.md``, "Tracking in the loop"). The state that best explains the
    wheels is then off by ``e_q = J⁺ d`` and, as the rates are executed exactly,
    ``e_q̇ = -J⁺ M e_q`` (the rate rows of eq. 12 held fixed). ``floor`` adds what
    this leaves out (rank 2 otherwise).

    Parameters
    ----------
    J : (..., N, 2) ndarray
        ``∂s/∂q`` of the wheels in use, rad per chart unit.
    M : (..., N, 2) ndarray
        ``∂(J q̇)/∂q`` of the same wheels (eq. 12), rad/s per chart unit.
    angle_variance : (..., N) ndarray
        Variance of each drive's execution error, rad².
    floor : (4, 4) or (..., 4, 4) ndarray

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    Jt = np.swapaxes(J, -1, -2)
    Jp = np.linalg.solve(Jt @ J, Jt)  # J⁺, (..., 2, N)
    E = np.concatenate([Jp, -(Jp @ M) @ Jp], axis=-2)  # (..., 4, N)
    return (E * angle_variance[..., None, :]) @ np.swapaxes(E, -1, -2) + floor


def nees(x_true: np.ndarray, x_est: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Normalized estimation error squared ``eᵀ P⁻¹ e``, ``e = x_true - x_est``.

    Stacked: ``x_true`` and ``x_est`` (..., n), ``P`` (..., n, n); returns (...).
    The chart difference is taken as is (no angle wrapping), so compare states in the
    same chart representative.
    """
    e = np.asarray(x_true, dtype=float) - np.asarray(x_est, dtype=float)
    P = np.asarray(P, dtype=float)
    return np.sum(e * np.linalg.solve(P, e[..., None])[..., 0], axis=-1)[()]


def chi2_band(dof: int, samples: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided ``p`` interval of the mean of ``samples`` independent chi-square(dof).

    ``(F⁻¹((1-p)/2; n) / samples, F⁻¹((1+p)/2; n) / samples)`` with ``n = dof·samples``:
    the band a consistent filter's averaged NEES (``dof`` = state size) or NIS lies
    in with probability ``p``.
    """
    from scipy.stats import chi2  # a report-time helper: keep scipy out of the hot import

    n = int(dof) * int(samples)
    lo, hi = chi2.ppf([0.5 * (1.0 - p), 0.5 * (1.0 + p)], n)
    return float(lo) / samples, float(hi) / samples


def _chi2_sf(x: float, dof: int) -> float:
    """Survival function of the chi-square distribution for an integer ``dof``."""
    if x <= 0.0:
        return 1.0
    h = 0.5 * x
    log_h = math.log(h)
    if dof % 2 == 0:
        total = 0.0
        for j in range(dof // 2):
            total += math.exp(j * log_h - h - math.lgamma(j + 1.0))
        return min(1.0, total)
    total = math.erfc(math.sqrt(h))
    for j in range((dof - 1) // 2):
        total += math.exp((j + 0.5) * log_h - h - math.lgamma(j + 1.5))
    return min(1.0, total)


@lru_cache(maxsize=256)
def chi2_quantile(p: float, dof: int) -> float:
    """Chi-square quantile ``F⁻¹(p; dof)`` for an integer ``dof``, without scipy.

    The survival function is summed exactly (closed forms for integer ``dof``) and
    inverted by bisection, started from the Wilson–Hilferty approximation. Results
    are cached.
    """
    dof = int(dof)
    if dof < 1:
        raise ValueError("dof must be >= 1")
    if not 0.0 < p < 1.0:
        raise ValueError("p must lie in (0, 1)")
    z = NormalDist().inv_cdf(p)
    c = 2.0 / (9.0 * dof)
    guess = dof * max(1.0 - c + z * math.sqrt(c), 1e-3) ** 3
    target = 1.0 - p
    lo, hi = 0.0, max(guess, 1.0)
    while _chi2_sf(hi, dof) > target:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _chi2_sf(mid, dof) > target:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


class IcrEKF:
    """Extended Kalman filter of the ICR position and velocity (paper §III-A).

    State ``x = [q, q̇]`` (eq. 10) in the mode's chart: ``q`` in m (cartesian) or rad
    (unisphere), ``q̇`` per s. Measurement ``z = [s, ṡ]`` (eq. 11), shape (2N,): the
    steering angles (rad) and rates (rad/s) of all wheels, with the model
    ``h(x) = [s(q), J(q) q̇]`` (eq. 1-3) and Jacobian ``H = [[J, 0], [M, J]]`` (eq. 12),
    row i of ``M`` being ``∇²s_i(q) q̇`` (docs/theory.md §3).

    The update is written in information form, so only 4×4 systems are solved
    whatever ``N``; the gain ``K = P⁺ Hᵀ R⁻¹`` equals the textbook ``P Hᵀ S⁻¹`` and the
    covariance is then formed with the Joseph form. Missing (non-finite) measurement
    entries and inactive wheels get zero weight, which is the same as removing their
    rows.

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel steering-axis positions, m, body frame.
    chart : str
        ``"cartesian"`` (point turn) or ``"unisphere"`` (Ackermann).
    T : float
        Period, s.
    R_angle : float or (N,) ndarray
        Angle measurement variance per wheel, rad². Zero is replaced by
        ``VARIANCE_FLOOR``.
    R_rate : float or (N,) ndarray
        Rate measurement variance per wheel, rad²/s². Zero is replaced by
        ``VARIANCE_FLOOR``.
    Q : (4, 4) ndarray
        Process covariance per period (see ``default_process_noise``).
    window : int
        Number of recent updates whose NIS ``diverged`` averages.
    """

    def __init__(
        self,
        positions: np.ndarray,
        chart: str,
        T: float,
        R_angle: float | np.ndarray,
        R_rate: float | np.ndarray,
        Q: np.ndarray,
        window: int = 5,
    ) -> None:
        if chart not in kin.CHARTS:
            raise ValueError(f"unknown chart {chart!r}")
        positions = np.asarray(positions, dtype=float)
        if positions.ndim != 2 or positions.shape[1] != 2 or positions.shape[0] < 2:
            raise ValueError("positions must have shape (N, 2) with N >= 2")
        if T <= 0.0:
            raise ValueError("T must be positive")
        Q = np.asarray(Q, dtype=float)
        if Q.shape != (4, 4):
            raise ValueError("Q must have shape (4, 4)")
        if window < 1:
            raise ValueError("window must be >= 1")
        N = positions.shape[0]
        r_angle = np.broadcast_to(np.asarray(R_angle, dtype=float), (N,))
        r_rate = np.broadcast_to(np.asarray(R_rate, dtype=float), (N,))
        r = np.concatenate([r_angle, r_rate])
        if np.any(~np.isfinite(r)) or np.any(r < 0.0):
            raise ValueError("measurement variances must be finite and >= 0")
        self.positions = positions
        self.chart = chart
        self.T = float(T)
        self.N = N
        self.F = state_transition(self.T)
        self.Q = Q.copy()
        self.r = np.where(r > 0.0, r, VARIANCE_FLOOR)
        self._rinv = 1.0 / self.r
        self._b = positions[:, 1] - 1j * positions[:, 0]  # wy - i wx
        self._b_conj = self._b.conj()
        self._eye4 = np.eye(4)
        self._x = np.zeros(4)
        self._P = np.eye(4)
        self.initialized = False
        self._history: deque[tuple[float, int]] = deque(maxlen=int(window))
        # (used rows, innovation, H, prior P) of the last update; S is formed on demand.
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.nis = math.nan
        self.dof = 0

    # -- state --------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """State ``[q, q̇]``, shape (4,) (copy)."""
        return self._x.copy()

    @property
    def P(self) -> np.ndarray:
        """State covariance, shape (4, 4) (copy)."""
        return self._P.copy()

    @property
    def q(self) -> np.ndarray:
        """ICR chart point, shape (2,), m or rad."""
        return self._x[:2].copy()

    @property
    def qdot(self) -> np.ndarray:
        """ICR chart velocity, shape (2,), m/s or rad/s."""
        return self._x[2:].copy()

    @property
    def n(self) -> np.ndarray:
        """Unit homogeneous ICR with canonical sign, shape (3,)."""
        return kin.canonical_n(kin.n_from_q(self._x[:2], self.chart))

    @property
    def y(self) -> np.ndarray:
        """Innovation of the last update, used rows only (angles first), shape (dof,)."""
        if self._last is None:
            return np.zeros(0)
        ok, y, _, _ = self._last
        return y[ok]

    @property
    def S(self) -> np.ndarray:
        """Innovation covariance ``H P Hᵀ + R`` of the last update, used rows, (dof, dof)."""
        if self._last is None:
            return np.zeros((0, 0))
        ok, _, H, P = self._last
        Hu = H[ok]
        return Hu @ P @ Hu.T + np.diag(self.r[ok])

    @property
    def H(self) -> np.ndarray:
        """Measurement Jacobian of the last update, used rows only, (dof, 4)."""
        if self._last is None:
            return np.zeros((0, 4))
        ok, _, H, _ = self._last
        return H[ok]

    @property
    def used_rows(self) -> np.ndarray:
        """Which of the 2N measurement rows the last update used, (2N,) bool."""
        if self._last is None:
            return np.zeros(2 * self.N, dtype=bool)
        return self._last[0].copy()

    @property
    def nis_history(self) -> list[tuple[float, int]]:
        """``(nis, dof)`` of the last ``window`` updates that used any row."""
        return list(self._history)

    def set_state(self, x: np.ndarray, P: np.ndarray) -> None:
        """Set the state and covariance directly (and clear the NIS history)."""
        x = np.asarray(x, dtype=float)
        P = np.asarray(P, dtype=float)
        if x.shape != (4,) or P.shape != (4, 4):
            raise ValueError("x must have shape (4,) and P shape (4, 4)")
        self._x = x.copy()
        self._P = 0.5 * (P + P.T)
        self._history.clear()
        self._last = None
        self.nis = math.nan
        self.dof = 0
        self.initialized = True

    # -- measurement model ----------------------------------------------------
    def _model(self, x: np.ndarray):
        """``Z = W - iU``, predicted rates and ``H`` (2N, 4) at ``x``.

        With ``Z_i = W_i - i U_i`` (docs/theory.md §1) the angle is ``s_i = arg Z_i``, so
        ``∇s = Im(∇Z / Z)`` and ``∂(J·v)/∂q = Im((∇²Z v) / Z - ∇Z (∇Z·v) / Z²)``: the
        formulas of docs/theory.md §3 in half the array operations.
        """
        N = self.N
        q0, q1, v0, v1 = (float(c) for c in x)
        if self.chart == kin.CARTESIAN:
            # Z = (y - wy) - i (x - wx), ∇Z = (-i, 1), ∇²Z = 0, L = 1/Z, D = Ż/Z. Row i
            # of H is (-Re L, Im L, 0, 0) and (Re G, -Im G, -Re L, Im L), G = D L: the
            # float view of the complex pairs (-conj L, 0) and (conj G, -conj L).
            Z = complex(q1, -q0) - self._b
            mL = 1.0 / (self._b_conj - complex(q1, q0))  # -conj(L) = 1 / -conj(Z)
            Dc = complex(v1, v0) * mL  # -conj(D)
            Hc = np.zeros((2 * N, 2), dtype=complex)
            Hc[:N, 0] = mL
            Hc[N:, 0] = Dc * mL  # conj(G)
            Hc[N:, 1] = mL
            return Z, Dc.imag, Hc.view(np.float64)
        # Z = -i sp e^{iθ} - cp b, b = wy - i wx (docs/theory.md §2 unisphere)
        H = np.zeros((2 * N, 4))
        sp, cp = math.sin(q0), math.cos(q0)
        E = complex(math.cos(q1), math.sin(q1))
        Z = (-1j * sp) * E - cp * self._b
        L = 1.0 / Z
        A = ((-1j * cp) * E + sp * self._b) * L  # Z_φ / Z
        B = (sp * E) * L  # Z_θ / Z
        D = A * v0 + B * v1  # Ż / Z
        # ∇²Z v = (-Z v0 + cp E v1, cp E v0 + i sp E v1)
        H[:N, 0] = A.imag
        H[:N, 1] = B.imag
        H[N:, 0] = ((cp * v1) * E * L - A * D).imag
        H[N:, 1] = ((cp * v0 + 1j * sp * v1) * E * L - B * D).imag
        H[N:, 2:] = H[:N, :2]
        return Z, D.imag, H

    def measurement(self, x: np.ndarray | None = None) -> np.ndarray:
        """``h(x) = [s(q), J(q) q̇]``, shape (2N,), angles folded by ``wrap_axis``."""
        x = self._x if x is None else np.asarray(x, dtype=float)
        Z, rate, _ = self._model(x)
        return np.concatenate([kin.angles_from_UW(-Z.imag, Z.real), rate])

    def predicted(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``h(x)`` (2N,) and ``H`` (2N, 4) at ``x`` from one evaluation of the model."""
        Z, rate, H = self._model(np.asarray(x, dtype=float))
        return np.concatenate([kin.angles_from_UW(-Z.imag, Z.real), rate]), H

    def measurement_jacobian(self, x: np.ndarray | None = None) -> np.ndarray:
        """``H = ∂h/∂x = [[J, 0], [M, J]]`` (eq. 12), shape (2N, 4)."""
        x = self._x if x is None else np.asarray(x, dtype=float)
        return self._model(x)[2]

    # -- filter ---------------------------------------------------------------
    def predict(
        self, x_pred: np.ndarray | None = None, P_pred: np.ndarray | None = None
    ) -> np.ndarray:
        """Time update; returns the predicted state.

        Parameters
        ----------
        x_pred : (4,) ndarray, optional
            The controller's planned next state ``[q, q̇]`` (paper §III-A: "the
            prediction of the state is taken from the controller output"). Without it,
            ``x = F x`` (eq. 13).
        P_pred : (4, 4) ndarray, optional
            The covariance of that prediction when the caller knows it (the drives'
            execution error, ``execution_covariance``); without it ``F P Fᵀ + Q``.
        """
        if x_pred is None:
            self._x = self.F @ self._x
        else:
            x_pred = np.asarray(x_pred, dtype=float)
            if x_pred.shape != (4,):
                raise ValueError("x_pred must have shape (4,)")
            self._x = x_pred.copy()
        if P_pred is None:
            F = self.F
            self._P = F @ self._P @ F.T + self.Q
        else:
            P_pred = np.asarray(P_pred, dtype=float)
            if P_pred.shape != (4, 4):
                raise ValueError("P_pred must have shape (4, 4)")
            self._P = 0.5 * (P_pred + P_pred.T)
        return self._x.copy()

    def update(
        self,
        z: np.ndarray,
        active: np.ndarray | None = None,
        offset: np.ndarray | None = None,
    ) -> np.ndarray:
        """Measurement update with ``z = [s, ṡ]`` (2N,); returns the updated state.

        ``offset`` (2N,) rad and rad/s is added to the model ``h(x)``: the part of the
        measurement the caller predicts and no ICR state explains (the drives' own
        ramps, ``tracking``).

        Non-finite entries of ``z`` (dropouts) and both rows of inactive wheels are not
        used, nor a wheel the predicted ICR sits on. Angle innovations are folded with
        ``wrap_axis`` (wheel axes are lines, docs/theory.md §9). Afterwards ``y``, ``S``,
        ``nis = yᵀ S⁻¹ y`` and ``dof`` describe this update; with no usable row the
        state and covariance are left unchanged and ``dof`` is 0.
        """
        N = self.N
        z = np.asarray(z, dtype=float)
        if z.shape != (2 * N,):
            raise ValueError(f"z must have shape ({2 * N},)")
        x = self._x
        P = self._P
        Z, rate_pred, H = self._model(x)
        y = z - np.concatenate([np.arctan2(Z.imag, Z.real), rate_pred])
        if offset is not None:
            y = y - offset
        y[:N] = kin.wrap_axis(y[:N])  # angle innovations: axes are lines (docs/theory.md §9)
        ok = np.isfinite(y)
        if active is not None:
            active = np.asarray(active, dtype=bool)
        if ok.all() and (active is None or active.all()):
            m = 2 * N  # the common case: every row usable
        else:
            # A wheel the ICR sits on has no defined angle (Z = 0 makes its rate NaN).
            wheel_ok = np.isfinite(rate_pred)
            if active is not None:
                wheel_ok &= active
            ok[:N] &= wheel_ok
            ok[N:] &= wheel_ok
            m = int(np.count_nonzero(ok))
        self.dof = m
        if m < 2 * N:
            y = np.where(ok, y, 0.0)
            H = np.where(ok[:, None], H, 0.0)
            w = np.where(ok, self._rinv, 0.0)
        else:
            w = self._rinv
        self._last = (ok, y, H, P)
        if m == 0:
            self.nis = math.nan
            return x.copy()
        self._x, self._P, nis = kalman_update(x, P, y, H, w)
        self.nis = float(nis)
        self._history.append((self.nis, m))
        return self._x.copy()

    # -- initialization (§III-B) ----------------------------------------------
    def initialize(
        self,
        angles: np.ndarray,
        rates: np.ndarray,
        active: np.ndarray | None = None,
        near: np.ndarray | None = None,
    ) -> np.ndarray:
        """First estimate from one set of measured angles and rates (paper §III-B).

        1. ``kinematics.initial_icr``: the pairwise axis intersection (homogeneous
           coordinates) with the smallest angle-deviation variance;
        2. ``kinematics.fit_icr``: Levenberg–Marquardt refinement (docs/theory.md §9);
        3. the chart point ``q`` (for the unisphere the representative nearest
           ``near`` when given);
        4. ``q̇`` from eq. 14 by least squares, ``lstsq(J, rates)``.

        ``P`` is ``(HᵀR⁻¹H + P₀⁻¹)⁻¹`` at the estimate: the measurement information of
        the used rows, plus a weak prior ``P₀ = diag(INITIAL_PRIOR_STD[chart])²`` that
        only matters where the information is poor (e.g. no rates, or 2 wheels).

        Parameters
        ----------
        angles, rates : (N,) ndarray
            Measured angles (rad) and rates (rad/s); non-finite entries are skipped.
        active : (N,) bool ndarray, optional
            Wheels to use; default all.
        near : (2,) ndarray, optional
            Unisphere chart point whose nearest representative is wanted.

        Returns
        -------
        ndarray, shape (4,)
            The initial state.

        Raises
        ------
        ValueError
            With fewer than two usable angles, or an ICR at infinity in the cartesian
            chart.
        """
        N = self.N
        angles = np.asarray(angles, dtype=float)
        rates = np.asarray(rates, dtype=float)
        if angles.shape != (N,) or rates.shape != (N,):
            raise ValueError(f"angles and rates must have shape ({N},)")
        act = np.ones(N, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        use_a = act & np.isfinite(angles)
        if np.count_nonzero(use_a) < 2:
            raise ValueError("at least two usable steering angles are needed")
        pos_a, ang_a = self.positions[use_a], angles[use_a]
        n0 = kin.initial_icr(pos_a, ang_a)
        n = kin.fit_icr(pos_a, ang_a, n0=n0)
        q = kin.q_from_n(n, self.chart, near=near)
        use_r = act & np.isfinite(rates)
        qdot = np.zeros(2)
        if np.any(use_r):
            J = kin.jacobian(self.positions, q, self.chart)
            qdot = np.linalg.lstsq(J[use_r], rates[use_r], rcond=None)[0]
        x = np.concatenate([q, qdot])
        H = self._model(x)[2]
        used = np.concatenate([use_a, use_r])
        Hu = H[used]
        info = (Hu.T * self._rinv[used]) @ Hu
        pos_std, vel_std = INITIAL_PRIOR_STD[self.chart]
        info += np.diag(1.0 / np.array([pos_std, pos_std, vel_std, vel_std]) ** 2)
        P = np.linalg.inv(info)
        self._x = x
        self._P = 0.5 * (P + P.T)
        self._history.clear()
        self._last = None
        self.initialized = True
        self.nis = math.nan
        self.dof = 0
        return x.copy()

    # -- divergence -------------------------------------------------------------
    def diverged(self, threshold: float = 0.999) -> bool:
        """Whether the recent innovations are inconsistent with the filter.

        The NIS of the last ``window`` updates (fewer right after an initialization)
        is summed; under a consistent filter that sum is chi-square with the summed
        dof, so the average exceeds the ``threshold`` quantile (default 99.9%) with
        probability ``1 - threshold``. A controller should re-initialize then.
        """
        if not self._history:
            return False
        total = sum(n for n, _ in self._history)
        dof = sum(d for _, d in self._history)
        return total > chi2_quantile(float(threshold), dof)


class FaultDetector:
    """Finds a wheel whose angle persistently disagrees with the ICR prediction,
    and a deactivated one that agrees with it again.

    Each period the angle innovation ``r_i = wrap(z_i - s_i(q̂⁻))`` of every wheel
    with a measurement, taken against the *prior* (the prediction, which has not
    seen ``z``), and its variance ``S_ii = (H P⁻ Hᵀ)_ii + R_i`` enter a sliding
    window. Under a consistent filter ``r_i² / S_ii`` are independent chi-square(1)
    draws, so a wheel whose window sum exceeds the chi-square quantile
    ``1 - false_alarm`` for its number of samples is flagged with exactly that
    false-alarm probability per window. Only the worst wheel is flagged per period,
    and every window is then cleared, because one faulty wheel also drags the
    estimate and so the other wheels' residuals.

    A deactivated wheel keeps its own window; it *agrees* again when its last
    ``window`` samples are all present and their sum is below the ``1 - rejoin``
    quantile (a healthy wheel passes with probability ``1 - rejoin`` per window).

    Parameters
    ----------
    n_wheels : int
    window : int
        Periods in the window.
    false_alarm : float
        Per-window false-alarm probability of a healthy wheel.
    rejoin : float
        Per-window probability that a healthy deactivated wheel is not yet let back.
    min_active : int
        Never deactivate below this many wheels.
    """

    def __init__(
        self,
        n_wheels: int,
        window: int = 10,
        false_alarm: float = 1e-9,
        rejoin: float = 0.01,
        min_active: int = 3,
    ) -> None:
        if window < 2:
            raise ValueError("window must be >= 2")
        self.window = window
        self.false_alarm = false_alarm
        self.min_active = min_active
        self.k = 0
        self.reason = ""
        # Normalized squared innovations, NaN where no sample: (window, N) ring buffers.
        self._flag = np.full((window, n_wheels), np.nan)
        self._back = np.full((window, n_wheels), np.nan)
        # Gate by sample count; no sample gives an infinite gate.
        self._limit = np.array(
            [math.inf] + [chi2_quantile(1.0 - false_alarm, m) for m in range(1, window + 1)]
        )
        self._agree = chi2_quantile(1.0 - rejoin, window)

    def update(self, residual: np.ndarray, variance: np.ndarray, active: np.ndarray) -> int | None:
        """Add one period's prior angle innovations; return a wheel to deactivate or None.

        Parameters
        ----------
        residual : (N,) ndarray
            Angle innovations against the prediction, rad; NaN where missing.
        variance : (N,) ndarray
            Their variances ``S_ii``, rad².
        active : (N,) ndarray of bool
        """
        active = np.asarray(active, dtype=bool)
        value = kin.wrap_axis(np.asarray(residual, dtype=float)) ** 2 / variance
        row = self.k % self.window
        self._flag[row] = np.where(active, value, np.nan)
        self._back[row] = np.where(active, np.nan, value)
        self.k += 1
        if self.k < self.window or np.count_nonzero(active) <= self.min_active:
            return None
        counts = np.count_nonzero(np.isfinite(self._flag), axis=0)
        stats = np.nansum(self._flag, axis=0)
        exceed = np.where(active & (counts >= self.window // 2), stats / self._limit[counts], 0.0)
        worst = int(np.argmax(exceed))  # the first largest
        if exceed[worst] <= 1.0:
            return None
        rms = math.degrees(math.sqrt(float(np.nanmean(self._flag[:, worst] * variance[worst]))))
        sigma = math.degrees(math.sqrt(variance[worst]))
        self.reason = (
            f"angle disagrees with the estimated ICR: rms innovation {rms:.2f}° over "
            f"{int(counts[worst])} periods (1-sigma {sigma:.2f}°, false-alarm probability "
            f"{self.false_alarm:g} per window)"
        )
        self._flag[:] = np.nan
        self.k = 0
        return worst

    @property
    def buffer(self) -> np.ndarray:
        """The detection window, (window, N): ``r² / S`` per period and wheel, NaN if missing."""
        return self._flag.copy()

    def agreeing(self) -> np.ndarray:
        """Deactivated wheels whose last ``window`` samples agree with the prediction, (N,) bool."""
        full = np.all(np.isfinite(self._back), axis=0)
        return full & (np.where(full, np.sum(self._back, axis=0), math.inf) <= self._agree)

    def rejoined(self, wheel: int) -> None:
        """Clear a wheel's windows after it is reactivated."""
        self._back[:, wheel] = np.nan
        self._flag[:, wheel] = np.nan
