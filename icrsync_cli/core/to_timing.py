"""The timing law of the time-optimal controller (TOPP, docs/theory.md §11).

Along a fixed ICR path ``q(λ)``, ``λ ∈ [0, 1]``, wheel ``i`` turns at
``omega_i = s_i'(λ) λ̇`` and accelerates at ``s_i''(λ) λ̇² + s_i'(λ) λ̈``
(docs/theory.md §11). Both limits are linear in ``(x, u) = (λ̇², λ̈)``, so the fastest
timing law follows from a backward pass of controllable sets and a greedy forward
pass over a grid (TOPP-RA), with ``u`` constant on each segment so that
``x_{k+1} = x_k + 2 u_k Δλ_k`` is exact constant-acceleration kinematics
(:func:`time_optimal_profile`). :func:`evaluate_path` checks a path
(:func:`.to_path.path_problem`) and times it on a grid spaced in wheel motion.

Every wheel gives two rows per stage ``k`` (the acceleration limit at both ends of
segment ``k``, first-order interpolation); each of these 2N rows
``|alpha x + beta u| <= a_max`` reads
``u ∈ [m x - a_max/|beta|, m x + a_max/|beta|]`` with ``m = -alpha/beta``; a row
with ``beta = 0`` bounds ``x`` alone (:func:`_acceleration_rows`).

1. The largest admissible ``x`` at each stage (velocity and acceleration limit
   curves; the rows admit a common ``u`` iff for every pair ``i, j``
   ``(m_i - m_j) x <= a_max (1/|beta_i| + 1/|beta_j|)``).
2. Backward pass from ``x_K = lamdot_end²``: the controllable set
   ``K_k = {x : ∃u admissible, x + 2Δu ∈ K_{k+1}}``, an interval since every
   constraint is linear in ``x``.
3. Forward pass from ``x_0 = lamdot_start²``: the largest admissible ``u`` that
   keeps ``x_{k+1}`` in ``K_{k+1}``. This is the classic maximum-acceleration
   forward / maximum-deceleration backward integration, taking the minimum.

numpy, with its three loops (the stage rows and the two passes) compiled by numba
(:func:`.compiled.compiled`). No I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .compiled import compiled as _compiled
from .to_options import PathSetting, limits_for_plan
from .to_path import BezierPath, PathSamples, angle_rates, path_problem, sample_path

#: |s_i'| below this (rad per unit λ) is treated as zero in the timing law: the wheel's
#: acceleration is then ``s_i'' λ̇²`` whatever ``λ̈`` is.
_TINY_SLOPE = 1e-10

#: Relative tolerance of the interval arithmetic of the timing law.
_SET_TOL = 1e-12


@dataclass(frozen=True)
class Profile:
    """A timing law ``λ(t)`` along a path, on a grid of path parameters.

    On segment ``k`` (between ``lam[k]`` and ``lam[k+1]``) the path acceleration
    ``λ̈ = lamddot[k]`` is constant, so ``λ̇`` is linear in time and ``λ`` quadratic.

    Attributes
    ----------
    lam : (K+1,) ndarray
        Grid of path parameters, increasing from 0 to 1 (dimensionless).
    lamdot : (K+1,) ndarray
        Path speed ``λ̇`` at the grid points, 1/s.
    lamddot : (K,) ndarray
        Path acceleration ``λ̈`` on each segment, 1/s².
    t : (K+1,) ndarray
        Time at which each grid point is reached, s, from ``t[0] = 0``.
    total_time : float
        ``t[-1]``, s (``inf`` when the path cannot be completed).
    x_lo, x_hi : (K+1,) ndarray
        Controllable sets ``[x_lo, x_hi]`` of ``x = λ̇²`` from the backward pass:
        from any ``x`` in them the end state is reachable within the limits, 1/s².
    feasible : bool
        Every controllable set was non-empty (within rounding).
    start_clamped : bool
        ``lamdot_start`` lay outside the first controllable set (the path cannot be
        followed from that speed) and was clamped into it.
    end_clamped : bool
        ``lamdot_end`` broke the limits at the end point and was lowered.
    """

    lam: np.ndarray
    lamdot: np.ndarray
    lamddot: np.ndarray
    t: np.ndarray
    total_time: float
    x_lo: np.ndarray
    x_hi: np.ndarray
    feasible: bool = True
    start_clamped: bool = False
    end_clamped: bool = False

    def sample(self, times: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``λ``, ``λ̇`` and ``λ̈`` at arbitrary times (exact within each segment).

        Parameters
        ----------
        times : float or (M,) array_like
            Times since the start of the profile, s. Before 0 the start is returned,
            after ``total_time`` the end (``λ = 1``, ``λ̇ = lamdot[-1]``).

        Returns
        -------
        lam, lamdot, lamddot : (M,) ndarray
            Dimensionless, 1/s, 1/s² (``λ̈ = 0`` outside the profile).
        """
        tq = np.atleast_1d(np.asarray(times, dtype=float))
        K = self.lamddot.size
        if K == 0 or not math.isfinite(self.total_time):
            zeros = np.zeros_like(tq)
            return np.full_like(tq, self.lam[0]), zeros, zeros
        k = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, K - 1)
        tau = np.clip(tq - self.t[k], 0.0, None)
        tau = np.minimum(tau, self.t[k + 1] - self.t[k])
        u = self.lamddot[k]
        v0 = self.lamdot[k]
        lam = self.lam[k] + v0 * tau + 0.5 * u * tau * tau
        lam = np.clip(lam, self.lam[k], self.lam[k + 1])
        lamdot = np.maximum(v0 + u * tau, 0.0)
        lamddot = u.copy()
        after = tq >= self.total_time
        lam = np.where(after, self.lam[-1], lam)
        lamdot = np.where(after, self.lamdot[-1], lamdot)
        lamddot = np.where(after | (tq < 0.0), 0.0, lamddot)
        return lam, lamdot, lamddot

    def wheel_rates(self, s_prime: np.ndarray, s_second: np.ndarray):
        """Wheel rates and accelerations at the grid points, for checking the limits.

        Parameters
        ----------
        s_prime, s_second : (K+1, N) ndarray
            ``ds_i/dλ`` and ``d²s_i/dλ²`` on this profile's grid, rad.

        Returns
        -------
        omega : (K+1, N) ndarray
            ``s_i' λ̇`` at every grid point, rad/s.
        accel_start, accel_end : (K, N) ndarray
            ``s_i'' λ̇² + s_i' λ̈`` with segment k's ``λ̈`` at its start (grid point
            k) and at its end (grid point k+1), rad/s².
        """
        sp = np.asarray(s_prime, float).reshape(self.lam.size, -1)
        ss = np.asarray(s_second, float).reshape(self.lam.size, -1)
        x = self.lamdot**2
        u = self.lamddot[:, None]
        omega = sp * self.lamdot[:, None]
        accel_start = ss[:-1] * x[:-1, None] + sp[:-1] * u
        accel_end = ss[1:] * x[1:, None] + sp[1:] * u
        return omega, accel_start, accel_end


def _acceleration_rows(alpha: np.ndarray, beta: np.ndarray, a_max: float):
    """Admissible ``u`` intervals of rows ``|alpha x + beta u| <= a_max``, and the ``x`` cap.

    For ``beta != 0`` a row reads ``u ∈ [m x - h, m x + h]`` with ``m = -alpha/beta``
    and ``h = a_max/|beta|``; all rows of a stage admit a common ``u`` iff for every
    pair ``(m_i - m_j) x <= h_i + h_j``. A row with ``beta ≈ 0`` caps ``x`` alone,
    ``|alpha| x <= a_max``.

    Parameters
    ----------
    alpha, beta : (S, R) ndarray
        Coefficients of ``x = λ̇²`` and ``u = λ̈`` of R rows at S stages, rad.
    a_max : float
        rad/s².

    Returns
    -------
    m, half : (S, R) ndarray
    x_cap : (S,) ndarray
        Largest ``x`` at which the rows admit a common ``u``, 1/s².
    """
    alpha = np.ascontiguousarray(alpha, dtype=float)
    beta = np.ascontiguousarray(beta, dtype=float)
    m, half, x_cap = np.empty(alpha.shape), np.empty(alpha.shape), np.empty(alpha.shape[0])
    _compiled(_rows_pass)(alpha, beta, float(a_max), _TINY_SLOPE, m, half, x_cap)
    return m, half, x_cap


def _rows_pass(alpha, beta, a_max, tiny, m_out, half_out, cap_out):
    """:func:`_acceleration_rows`' loops, for numba (:func:`.compiled.compiled`).

    ``|beta| < tiny`` counts as zero (``m`` and ``half`` then use ``tiny``); a NaN
    pair makes the stage's cap NaN, as a numpy minimum would.

    Parameters
    ----------
    alpha, beta : (S, R) ndarray, C-contiguous
        The rows' coefficients, rad.
    a_max : float
        rad/s².
    tiny : float
        ``_TINY_SLOPE``.
    m_out, half_out : (S, R) ndarray
        Written: ``m`` and ``half`` of every row.
    cap_out : (S,) ndarray
        Written: each stage's largest ``x``, 1/s².
    """
    S, R = alpha.shape
    for s in range(S):
        lone = math.inf
        for r in range(R):
            b = beta[s, r]
            zero = abs(b) < tiny
            bf = tiny if zero else abs(b)
            sign = -1.0 if b < 0.0 else 1.0
            m_out[s, r] = -alpha[s, r] / (sign * bf)
            half_out[s, r] = a_max / bf
            if zero and abs(alpha[s, r]) > 0.0 and a_max / abs(alpha[s, r]) < lone:
                lone = a_max / abs(alpha[s, r])
        # Each unordered pair once: (m_i - m_j) x <= h_i + h_j binds for the larger m.
        cap, undefined = math.inf, False
        for i in range(R):
            for j in range(i + 1, R):
                v = (half_out[s, i] + half_out[s, j]) / abs(m_out[s, i] - m_out[s, j])
                undefined = undefined or v != v
                if v < cap:
                    cap = v
        cap_out[s] = math.nan if undefined else (lone if lone < cap else cap)


def _limit_curves(sp: np.ndarray, ss: np.ndarray, two_d: np.ndarray, omega_max, a_max):
    """Step 1 of :func:`time_optimal_profile`: the stage rows and the largest ``x``.

    Segment k holds u constant, and the acceleration limit is imposed at both of its
    ends (first-order interpolation, as in TOPP-RA): at λ_{k+1} it reads
    ``|s'' (x_k + 2Δu) + s' u| <= A``, which is again linear in ``(x_k, u)``. So stage k
    has 2N rows ``|alpha x + beta u| <= A``.

    Returns
    -------
    m, half : (K, 2N) ndarray
        The rows as ``u ∈ [m x - half, m x + half]``.
    x_max : (K+1,) ndarray
        Velocity and acceleration limit curves, 1/s².
    """
    alpha = np.concatenate([ss[:-1], ss[1:]], axis=1)  # (K, 2N)
    beta = np.concatenate([sp[:-1], sp[1:] + two_d[:, None] * ss[1:]], axis=1)
    m, half, x_acc = _acceleration_rows(alpha, beta, a_max)
    _, _, x_acc_end = _acceleration_rows(ss[-1:], sp[-1:], a_max)
    peak = np.abs(sp).max(axis=1)
    with np.errstate(divide="ignore"):
        x_max = np.where(peak > 0.0, (omega_max / np.maximum(peak, 1e-300)) ** 2, np.inf)
    return m, half, np.minimum(x_max, np.concatenate([x_acc, x_acc_end]))


def _controllable_sets(m, half, two_d, x_max, x_end: float):
    """Step 2: the backward pass from ``x_K = x_end``; ``x_lo, x_hi`` (K+1,) and feasible.

    Row i gives ``x_{k+1} = c x + 2Δ(u - m x)`` with ``c = 1 + 2Δ m``, so it bounds
    ``x_k`` by ``(x_lo[k+1] - w) / c`` and ``(x_hi[k+1] + w) / c``, ``w = 2Δ half``
    (swapped for ``c < 0``). The pass is :func:`_backward_pass`, compiled
    (:func:`.compiled.compiled`).
    """
    lo, hi = np.empty(two_d.size + 1), np.empty(two_d.size + 1)
    feasible = _compiled(_backward_pass)(m, half, two_d, x_max, float(x_end), _SET_TOL, lo, hi)
    return lo, hi, bool(feasible)


def _backward_pass(m, half, two_d, x_max, x_end, set_tol, lo_out, hi_out):
    """:func:`_controllable_sets`' loop: fills ``lo_out, hi_out``; True when feasible.

    Scalar loops over stages and rows, written for numba (:func:`.compiled.compiled`); every
    operation is one IEEE double operation in a fixed order.

    Parameters
    ----------
    m, half : (K, R) ndarray
        The stage rows ``u ∈ [m x - half, m x + half]`` (:func:`_limit_curves`):
        ``m`` is dimensionless (``u`` and ``x`` are both 1/s²), ``half`` in 1/s².
    two_d : (K,) ndarray
        ``2 Δλ`` of each segment.
    x_max : (K+1,) ndarray
        Largest ``x = λ̇²`` at each grid point, 1/s².
    x_end : float
        ``x`` at the end, 1/s².
    set_tol : float
        Relative tolerance before a stage counts as empty.
    lo_out, hi_out : (K+1,) ndarray
        Written: the controllable sets' bounds, 1/s².
    """
    K, R = m.shape
    lo = hi = x_end
    lo_out[K] = hi_out[K] = x_end
    feasible = True
    inverse = np.empty(R)  # 1 / c of the stage's rows
    for k in range(K - 1, -1, -1):
        new_lo, new_hi = 0.0, x_max[k]
        # With lo = 0 and every c > 0, each (lo - w) / c <= 0 (w >= 0): lo stays 0.
        keep_zero = lo == 0.0
        for i in range(R):
            c = 1.0 + two_d[k] * m[k, i]
            inverse[i] = 1.0 / (1e-15 if abs(c) < 1e-15 else c)
            keep_zero = keep_zero and inverse[i] > 0.0
        for i in range(R):
            ci = inverse[i]
            wi = two_d[k] * half[k, i]
            b = (hi + wi) * ci
            if keep_zero:
                if b < new_hi:
                    new_hi = b
                continue
            a = (lo - wi) * ci
            if ci < 0.0:
                a, b = b, a
            if a > new_lo:
                new_lo = a
            if b < new_hi:
                new_hi = b
        if new_lo > new_hi:
            scale = abs(new_hi) if abs(new_hi) > 1.0 else 1.0
            if new_lo > new_hi + set_tol * scale + 1e-300:
                feasible = False
            v = new_hi if new_hi < new_lo else new_lo
            new_lo = new_hi = v if v > 0.0 else 0.0
        lo, hi = new_lo, new_hi
        lo_out[k], hi_out[k] = lo, hi
    return feasible


def _greedy_forward(m, half, two_d, x_lo, x_hi, x_start: float) -> np.ndarray:
    """Step 3: the forward pass, the largest admissible ``u`` that stays controllable.

    Returns ``x = λ̇²`` (K+1,) from ``x_start``, 1/s² (:func:`_forward_pass`, compiled).
    """
    x = np.empty(two_d.size + 1)
    _compiled(_forward_pass)(m, half, two_d, x_lo, x_hi, float(x_start), x)
    return x


def _forward_pass(m, half, two_d, x_lo, x_hi, x_start, x_out):
    """:func:`_greedy_forward`'s loop, for numba (:func:`.compiled.compiled`).

    Parameters
    ----------
    m, half, two_d :
        As for :func:`_backward_pass`.
    x_lo, x_hi : (K+1,) ndarray
        The controllable sets, 1/s².
    x_start : float
        ``x`` at the start, inside the first set, 1/s².
    x_out : (K+1,) ndarray
        Written: ``x = λ̇²`` at every grid point, 1/s².
    """
    K, R = m.shape
    xk = x_start
    x_out[0] = xk
    for k in range(K):
        u = (x_hi[k + 1] - xk) / two_d[k]
        for i in range(R):
            ui = m[k, i] * xk + half[k, i]
            if ui < u:
                u = ui
        floor = (x_lo[k + 1] - xk) / two_d[k]  # only binds when infeasible
        if floor > u:
            u = floor
        y = xk + two_d[k] * u
        xk = y if y > 0.0 else 0.0
        x_out[k + 1] = xk


def _checked_inputs(s_prime, s_second, lam_grid, omega_max: float, a_max: float):
    """:func:`time_optimal_profile`'s arrays as floats, (K+1, N); ValueError if malformed."""
    lam = np.asarray(lam_grid, dtype=float)
    sp = np.asarray(s_prime, dtype=float)
    ss = np.asarray(s_second, dtype=float)
    if sp.ndim == 1:
        sp = sp[:, None]
        ss = ss[:, None]
    if lam.ndim != 1 or lam.size < 2 or sp.shape[0] != lam.size or ss.shape != sp.shape:
        raise ValueError("s_prime, s_second must be (K+1, N) and lam_grid (K+1,), K >= 1")
    if np.any(np.diff(lam) <= 0.0):
        raise ValueError("lam_grid must increase strictly")
    if omega_max <= 0.0 or a_max <= 0.0:
        raise ValueError("omega_max and a_max must be positive")
    return lam, sp, ss


def time_optimal_profile(
    s_prime: np.ndarray,
    s_second: np.ndarray,
    lam_grid: np.ndarray,
    omega_max: float,
    a_max: float,
    lamdot_start: float = 0.0,
    lamdot_end: float = 0.0,
) -> Profile:
    """Fastest timing law ``λ(t)`` along a fixed path under rate and acceleration limits.

    The TOPP of docs/theory.md §11 solved by reachability analysis (TOPP-RA). With
    ``x = λ̇²`` and ``u = λ̈``, ``u_k`` constant on segment ``k`` so that
    ``x_{k+1} = x_k + 2 u_k Δλ_k``, every wheel must satisfy

    * ``|s_i'(λ_k)| sqrt(x_k) <= omega_max`` at every grid point (the velocity limit
      curve), and
    * ``|s_i''(λ_k) x_k + s_i'(λ_k) u_k| <= a_max`` and
      ``|s_i''(λ_{k+1}) x_{k+1} + s_i'(λ_{k+1}) u_k| <= a_max``: the acceleration
      limit at both ends of each segment (first-order interpolation; the second
      is again linear in ``(x_k, u_k)``, with ``beta = s_i' + 2Δλ s_i''``).

    The three steps (the module docstring) are :func:`_limit_curves`,
    :func:`_controllable_sets` and :func:`_greedy_forward`.

    Vectorised over wheels; one short Python loop per pass.

    Parameters
    ----------
    s_prime : (K+1, N) or (K+1,) ndarray
        ``ds_i/dλ`` at the grid points, rad (per unit λ).
    s_second : (K+1, N) or (K+1,) ndarray
        ``d²s_i/dλ²`` at the grid points, rad.
    lam_grid : (K+1,) ndarray
        Increasing grid of path parameters, usually ``linspace(0, 1, K+1)``.
    omega_max : float
        Steering rate limit, rad/s (apply any safety margin before calling).
    a_max : float
        Steering acceleration limit, rad/s².
    lamdot_start, lamdot_end : float
        Path speed at the start and at the end, 1/s, ``>= 0``.

    Returns
    -------
    Profile
        With ``start_clamped`` set (and ``lamdot[0]`` lowered or raised into the
        controllable set) when the path cannot be followed from ``lamdot_start``, and
        ``feasible = False`` when some controllable set was empty; the profile then
        takes the least violating action and the caller should not trust it.
    """
    lam, sp, ss = _checked_inputs(s_prime, s_second, lam_grid, omega_max, a_max)
    two_d = 2.0 * np.diff(lam)  # (K,)
    m, half, x_max = _limit_curves(sp, ss, two_d, omega_max, a_max)
    x_end = float(lamdot_end) ** 2
    end_clamped = x_end > x_max[-1] * (1.0 + 1e-9)
    x_end = min(x_end, float(x_max[-1]))
    x_lo, x_hi, feasible = _controllable_sets(m, half, two_d, x_max, x_end)
    x0 = float(lamdot_start) ** 2
    tol0 = 1e-9 * max(x_hi[0], 1e-12)
    start_clamped = x0 > x_hi[0] + tol0 or x0 < x_lo[0] - tol0
    x = _greedy_forward(m, half, two_d, x_lo, x_hi, min(max(x0, x_lo[0]), x_hi[0]))
    x[-1] = x_end
    return _profile(lam, x, two_d, x_lo, x_hi, feasible, start_clamped, end_clamped)


def _profile(lam, x, two_d, x_lo, x_hi, feasible, start_clamped, end_clamped) -> Profile:
    """The ``Profile`` of the squared path speeds ``x`` ((K+1,), 1/s²) on grid ``lam``.

    Each segment's time is ``Δλ / mean(λ̇)`` (exact for constant ``λ̈``); a segment
    at rest at both ends takes forever.
    """
    lamdot = np.sqrt(x)
    lamddot = (x[1:] - x[:-1]) / two_d
    speed_sum = lamdot[:-1] + lamdot[1:]
    with np.errstate(divide="ignore"):
        dt = np.where(speed_sum > 0.0, two_d / np.maximum(speed_sum, 1e-300), np.inf)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    total = float(t[-1])
    return Profile(
        lam=lam.copy(),
        lamdot=lamdot,
        lamddot=lamddot,
        t=t,
        total_time=total,
        x_lo=x_lo,
        x_hi=x_hi,
        feasible=feasible and math.isfinite(total),
        start_clamped=bool(start_clamped),
        end_clamped=bool(end_clamped),
    )


@dataclass(frozen=True)
class Leg:
    """One piece of a plan: a chart path and its timing law.

    Attributes
    ----------
    path : BezierPath
    profile : Profile
    """

    path: BezierPath
    profile: Profile

    @property
    def duration(self) -> float:
        """s."""
        return self.profile.total_time


def adapted_grid(
    positions: np.ndarray, path: BezierPath, chart: str, segments: int, oversample: int = 4
) -> np.ndarray:
    """Grid of path parameters spaced evenly in wheel motion rather than in ``λ``.

    A Bézier's parameter speed varies along the curve, and the wheel rates vary much
    more (a wheel near the ICR turns fast). The timing law only enforces the limits
    at grid points, so the grid is spaced evenly in the weighted arc length
    ``∫ (max_i |s_i'(λ)| + w̄/4) dλ``, where ``w̄`` is the mean of the first term:
    dense where some wheel turns fast, never empty where none does.

    Parameters
    ----------
    positions : (N, 2) ndarray
    path : BezierPath
    chart : str
    segments : int
        Segments of the returned grid.
    oversample : int
        Dense samples per segment used to measure the arc length.

    Returns
    -------
    (segments + 1,) ndarray
        Strictly increasing, from 0 to 1.
    """
    return _grid_and_speed(positions, path, chart, segments, oversample)[0]


def _grid_and_speed(
    positions: np.ndarray, path: BezierPath, chart: str, segments: int, oversample: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`adapted_grid` and the parameter speed ``|q'(λ)|`` on its dense samples."""
    dense = _unit_grid(oversample * segments + 1)
    dq = path.derivative(dense)
    speed = np.hypot(dq[:, 0], dq[:, 1])
    peak = np.empty(dense.size)
    _compiled(_row_peaks)(angle_rates(positions, path.point(dense), dq, chart), peak)
    mean = float(np.mean(peak)) if np.all(np.isfinite(peak)) else math.nan
    if not mean > 0.0:
        return np.linspace(0.0, 1.0, segments + 1), speed
    length = np.empty(dense.size)
    _compiled(_arc_length)(peak, 0.25 * mean, dense, length)
    grid = np.interp(np.linspace(0.0, length[-1], segments + 1), length, dense)
    grid[0], grid[-1] = 0.0, 1.0
    if np.any(np.diff(grid) <= 0.0):
        return np.linspace(0.0, 1.0, segments + 1), speed
    return grid, speed


@lru_cache(maxsize=16)
def _unit_grid(n: int) -> np.ndarray:
    """``linspace(0, 1, n)``, read-only: every candidate path's dense samples."""
    grid = np.linspace(0.0, 1.0, n)
    grid.flags.writeable = False
    return grid


def _row_peaks(rates, peak_out):
    """``max_i |rates[m, i]|`` of each row, a loop for numba; NaN if a row holds one.

    Parameters
    ----------
    rates : (M, N) ndarray
        Wheel rates along the path, rad per unit ``λ``.
    peak_out : (M,) ndarray
        Written.
    """
    M, N = rates.shape
    for m in range(M):
        peak = abs(rates[m, 0])
        for n in range(1, N):
            r = abs(rates[m, n])
            if r > peak or r != r:  # once NaN, the row stays NaN (as numpy's max)
                peak = r
        peak_out[m] = peak


def _arc_length(peak, offset, lam, length_out):
    """The weighted arc length ``∫ (peak + offset) dλ`` by trapezoids, a loop for numba.

    ``length_out[0] = 0`` and ``length_out[j]`` is the sum of the first j trapezoids
    ``0.5 (p_{k+1} + p_k) (λ_{k+1} - λ_k)``, ``p = peak + offset``, added in order.

    Parameters
    ----------
    peak : (M,) ndarray
        Largest wheel rate at each sample, rad per unit ``λ``.
    offset : float
        Added to every sample (a quarter of the mean peak).
    lam : (M,) ndarray
        The samples' path parameters, increasing.
    length_out : (M,) ndarray
        Written.
    """
    length_out[0] = 0.0
    total = 0.0
    previous = peak[0] + offset
    for k in range(peak.size - 1):
        current = peak[k + 1] + offset
        piece = 0.5 * (current + previous) * (lam[k + 1] - lam[k])
        total = piece if k == 0 else total + piece
        length_out[k + 1] = total
        previous = current


def evaluate_path(
    setting: PathSetting, path: BezierPath, lamdot_start: float, segments: int
) -> tuple[Profile | None, str | None, PathSamples]:
    """Feasibility check and timing law of one path on an :func:`adapted_grid`.

    Besides :func:`path_problem`, a path whose parameter speed ``|q'(λ)|`` drops
    below ``options.min_speed_ratio`` of its largest value is refused: near such a
    cusp the wheels reverse within a few grid points, and the limits hold only at
    the grid points.

    Parameters
    ----------
    setting : PathSetting
        The rover, the limits (the margins of its options are applied here), the
        chart and the start reference for :func:`path_problem`. A start speed above
        the first controllable set is accepted (and clamped) when the wheel-rate jump
        it causes is at most ``setting.rate_tolerance``, rad/s: a moving start taken
        between the grid points of the previous plan may sit a hair above the
        velocity limit.
    path : BezierPath
    lamdot_start : float
        Path speed at the start, 1/s.
    segments : int
        Grid segments.

    Returns
    -------
    profile : Profile or None
        ``None`` when the path is refused.
    problem : str or None
    samples : PathSamples
    """
    positions, chart, options = setting.positions, setting.chart, setting.options
    # The grid's dense samples are the cusp check's: 4 per segment.
    lam, speed = _grid_and_speed(positions, path, chart, segments, 4)
    samples = sample_path(positions, path, lam, chart)
    problem = path_problem(
        samples,
        setting.limits,
        chart,
        options.wheel_margin,
        options.pole_margin,
        setting.reference,
    )
    if problem is None:
        if float(np.min(speed)) < options.min_speed_ratio * float(np.max(speed)):
            problem = "the path has a cusp (its parameter speed nearly vanishes)"
    if problem is not None:
        return None, problem, samples
    om, acc = limits_for_plan(setting.limits, options)
    profile = time_optimal_profile(
        samples.s_prime, samples.s_second, lam, om, acc, lamdot_start=lamdot_start
    )
    if not profile.feasible:
        return profile, "no timing law meets the limits along this path", samples
    if profile.start_clamped:
        jump = abs(lamdot_start - profile.lamdot[0]) * float(np.max(np.abs(samples.s_prime[0])))
        if jump > setting.rate_tolerance:
            return profile, "the path cannot be followed from the current speed", samples
    return profile, None, samples
