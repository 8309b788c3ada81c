"""Steering synchronization of recorded joint angles: resample, fit the ICR, summarise.

The pure part of ``icrsync analyze`` (docs: README, "Analysing a ROS 2 bag"). Input is
what a bag gives: irregular samples of every wheel's steering angle and, where the
robot reports it, its rate, with gaps. Output is the same quantities a simulated run
logs: the angles on a regular grid, the ICR fitted to them (``kinematics.fit_icr_rmse``,
docs/theory.md §9) and the steering RMSE, with the summary keys of ``run`` that need no
controller.

Arrays have the wheels on their last axis, in the rover file's wheel order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kinematics as kin
from .model import SteeringLimits

#: Samples farther apart than this are not bridged by interpolation, s.
MAX_GAP_S = 0.5
#: Most grid points one analysis makes (a day at 100 Hz); bogus stamps fail early.
MAX_GRID_POINTS = 10_000_000
#: The summary's ``time_above_0_5_deg_s`` counts time with an RMSE above this, deg.
RMSE_THRESHOLD_DEG = 0.5


class AnalysisError(ValueError):
    """The samples cannot be analysed (too few, or no instant with every wheel)."""


@dataclass(frozen=True)
class JointSamples:
    """Raw steering samples of N wheels, as recorded.

    Attributes
    ----------
    t : (M,) ndarray
        Sample times, s, non-decreasing.
    position : (M, N) ndarray
        Steering angles, rad (ROS convention: counter-clockwise about body z, 0 when
        the wheel rolls along +x); NaN where a sample has none for a wheel.
    velocity : (M, N) ndarray
        Steering rates, rad/s; NaN where the sample reports none.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True)
class Analysis:
    """Resampled angles, fitted ICR and steering RMSE on a regular grid.

    Attributes
    ----------
    t : (K,) ndarray
        Grid times, s, ``t[k] = t0 + k / rate_hz``.
    angle : (K, N) ndarray
        The nearest recorded steering angles, folded modulo pi into ``[-pi/2, pi/2)``
        (``kinematics.wrap_axis``: a wheel's axis, not its heading, fixes the ICR),
        rad; NaN in gaps.
    rate, accel : (K, N) ndarray
        Steering rates, rad/s, and accelerations, rad/s²; NaN where unknown.
    rate_from_velocity : (K, N) ndarray of bool
        True where ``rate`` is the reported velocity, False where it is the
        derivative of the angles.
    n : (K, 3) ndarray
        Unit homogeneous ICR fitted to ``angle[k]``, canonical sign; NaN rows where
        some wheel has no angle.
    rmse : (K,) ndarray
        Steering RMSE against ``n[k]``, rad; NaN where ``n[k]`` is.
    """

    t: np.ndarray
    angle: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    rate_from_velocity: np.ndarray
    n: np.ndarray
    rmse: np.ndarray

    @property
    def fitted(self) -> np.ndarray:
        """(K,) bool: grid points with a fitted ICR."""
        return np.isfinite(self.rmse)


def resample(
    t: np.ndarray, values: np.ndarray, grid: np.ndarray, max_gap: float, nearest: bool = False
) -> np.ndarray:
    """Each column at the ``grid`` times, from its two bracketing samples.

    Parameters
    ----------
    t : (M,) ndarray
        Sample times, s, non-decreasing.
    values : (M, N) ndarray
        Samples; NaN marks a missing one.
    grid : (K,) ndarray
        Times to resample at, s.
    max_gap : float
        Two valid samples farther apart than this, s, leave NaN between them.
    nearest : bool
        Take the nearer of the two samples (the earlier on a tie) instead of
        interpolating linearly between them.

    Returns
    -------
    ndarray, shape (K, N)
        NaN outside a column's valid samples (no extrapolation) and inside its gaps;
        a grid time equal to a sample time gets that sample exactly. Of several
        samples at the same time the last counts.
    """
    out = np.full((grid.shape[0], values.shape[1]), np.nan)
    for j in range(values.shape[1]):
        ok = np.isfinite(values[:, j])
        tv, fv = t[ok], values[ok, j]
        if tv.size == 0:
            continue
        last = np.append(tv[1:] != tv[:-1], True)  # the last of equal times
        tv, fv = tv[last], fv[last]
        right = np.searchsorted(tv, grid, side="right")
        lo, hi = np.clip(right - 1, 0, tv.size - 1), np.clip(right, 0, tv.size - 1)
        exact = (right >= 1) & (tv[lo] == grid)
        span = tv[hi] - tv[lo]
        bridge = (right >= 1) & (right < tv.size) & (span <= max_gap)
        after = np.where(bridge, grid - tv[lo], 0.0)
        if nearest:
            col = np.where(after > 0.5 * span, fv[hi], fv[lo])
        else:
            w = after / np.where(span > 0, span, 1.0)
            col = fv[lo] + w * (fv[hi] - fv[lo])
        out[:, j] = np.where(exact, fv[lo], np.where(bridge, col, np.nan))
    return out


def derivative(values: np.ndarray, dt: float) -> np.ndarray:
    """Time derivative of gridded samples, column by column, across valid neighbours.

    Central differences where both neighbours are known, one-sided where only one
    is, NaN where neither is (an isolated sample or a gap).

    Parameters
    ----------
    values : (K, N) ndarray
        Samples on a grid of step ``dt``; NaN where missing.
    dt : float
        Grid step, s.

    Returns
    -------
    ndarray, shape (K, N)
        Units of ``values`` per second.
    """
    out = np.full(values.shape, np.nan)
    if values.shape[0] < 2:
        return out
    step = (values[1:] - values[:-1]) / dt  # (K-1, N), NaN across a gap
    before = np.vstack([np.full((1, values.shape[1]), np.nan), step])
    after = np.vstack([step, np.full((1, values.shape[1]), np.nan)])
    known = np.isfinite(before).astype(float) + np.isfinite(after).astype(float)
    total = np.nan_to_num(before, nan=0.0) + np.nan_to_num(after, nan=0.0)
    with np.errstate(invalid="ignore"):
        return np.where(known > 0, total / np.where(known > 0, known, 1.0), out)


def _unwrap_columns(t: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Remove jumps of pi and 2 pi between a column's consecutive valid samples.

    So that interpolation and differentiation never cross a wrap at ±pi (a wheel
    mounted the other way round reads near ±pi) or a driver's half-turn flip of the
    reported angle: a wheel's axis is a line, defined modulo pi.
    """
    out = position.copy()
    for j in range(position.shape[1]):
        ok = np.isfinite(position[:, j])
        if ok.any():
            out[ok, j] = np.unwrap(position[ok, j], period=math.pi)
    return out


def fit_path(positions: np.ndarray, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ICR and steering RMSE of every grid point with an angle for every wheel.

    Each point is fitted twice with ``kinematics.fit_icr_rmse``: from the best pairwise
    axis intersection, and warm-started from the previous point's ICR; the lower RMSE
    wins, so a path through a poor initial guess does not lock the fit in a local
    minimum, and a point near parallel axes stays on its branch.

    Parameters
    ----------
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    angle : (K, N) ndarray
        Steering angles, rad (any multiple of pi: the fit folds residuals).

    Returns
    -------
    n : ndarray, shape (K, 3)
        Unit canonical ICR; NaN rows where a wheel has no angle or no two axes meet.
    rmse : ndarray, shape (K,)
        rad; NaN where ``n`` is.
    """
    K = angle.shape[0]
    n = np.full((K, 3), np.nan)
    rmse = np.full(K, np.nan)
    previous = None
    for k in range(K):
        a = angle[k]
        if not np.isfinite(a).all():
            previous = None
            continue
        try:
            best = kin.fit_icr_rmse(positions, a)
        except ValueError:  # no two axes intersect
            previous = None
            continue
        if previous is not None:
            warm = kin.fit_icr_rmse(positions, a, previous)
            if warm[1] < best[1]:
                best = warm
        n[k], rmse[k] = best
        previous = best[0]
    return n, rmse


def analyse(
    samples: JointSamples, positions: np.ndarray, rate_hz: float, max_gap: float = MAX_GAP_S
) -> Analysis:
    """Resample recorded steering angles to ``rate_hz`` and fit the ICR at every point.

    Each grid point takes every wheel's nearest recorded angle (within ``max_gap``),
    so the RMSE is that of recorded samples whatever ``rate_hz`` is. Rates are the
    reported velocities where the samples have them, interpolated linearly, and
    elsewhere the central differences over the grid step of the linearly
    interpolated angles; accelerations are the differences of the rates. Angles are
    unwrapped before and folded modulo pi (``kinematics.wrap_axis``) after resampling.

    Parameters
    ----------
    samples : JointSamples
        (M,) times and (M, N) angles and velocities.
    positions : (N, 2) ndarray
        Wheel positions, m, body frame.
    rate_hz : float
        Grid rate, Hz, > 0.
    max_gap : float
        Longest interval between samples that is interpolated, s.

    Raises
    ------
    AnalysisError
        Fewer than two distinct sample times, or more than ``MAX_GRID_POINTS``.
    """
    t = np.asarray(samples.t, dtype=float)
    if t.size < 2 or not t[-1] > t[0]:
        raise AnalysisError("fewer than two distinct sample times; nothing to resample")
    dt = 1.0 / rate_hz
    points = math.floor((t[-1] - t[0]) * rate_hz + 1e-9) + 1
    if points > MAX_GRID_POINTS:
        raise AnalysisError(
            f"{t[-1] - t[0]:.6g} s of samples at {rate_hz:g} Hz is more than "
            f"{MAX_GRID_POINTS} points; check the time stamps or lower the rate"
        )
    grid = t[0] + dt * np.arange(points)
    unfolded = _unwrap_columns(t, samples.position)
    # The fit takes recorded angles: interpolating between two noisy samples would
    # shrink the noise, and so the RMSE, by an amount that depends on the rates.
    angle = kin.wrap_axis(resample(t, unfolded, grid, max_gap, nearest=True))
    # Rates are differences over the grid step of the interpolated angles.
    interpolated = resample(t, unfolded, grid, max_gap)
    velocity = resample(t, samples.velocity, grid, max_gap)
    reported = np.isfinite(velocity) & np.isfinite(interpolated)
    rate = np.where(reported, velocity, derivative(interpolated, dt))
    n, rmse = fit_path(positions, angle)
    return Analysis(
        t=grid,
        angle=angle,
        rate=rate,
        accel=derivative(rate, dt),
        rate_from_velocity=reported,
        n=n,
        rmse=rmse,
    )


def _peak(a: np.ndarray) -> float:
    finite = np.abs(a[np.isfinite(a)])
    return float(finite.max()) if finite.size else 0.0


def analysis_summary(analysis: Analysis, limits: SteeringLimits) -> dict:
    """The summary keys of ``run`` that make sense without a controller.

    Returns
    -------
    dict
        ``steering_rmse_deg.mean``/``.max`` over fitted points; ``limits.max_rate_ratio``
        and ``.max_accel_ratio`` (peak |rate| over Ω_max, peak |accel| over A_max);
        ``time_above_0_5_deg_s`` (fitted time with an RMSE above 0.5°, each point
        standing for one grid step); ``duration_s`` (grid span), ``samples`` and
        ``samples_fitted`` (grid points), ``rate_hz``.

    Raises
    ------
    AnalysisError
        No grid point has an angle for every wheel.
    """
    fitted = analysis.fitted
    if not fitted.any():
        raise AnalysisError("no instant at which every mapped joint has a position")
    rmse_deg = np.degrees(analysis.rmse[fitted])
    t = analysis.t
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    return {
        "steering_rmse_deg": {"mean": float(rmse_deg.mean()), "max": float(rmse_deg.max())},
        "limits": {
            "max_rate_ratio": _peak(analysis.rate) / limits.max_rate,
            "max_accel_ratio": _peak(analysis.accel) / limits.max_accel,
        },
        "time_above_0_5_deg_s": float(np.count_nonzero(rmse_deg > RMSE_THRESHOLD_DEG)) * dt,
        "duration_s": float(t[-1] - t[0]),
        "samples": int(t.size),
        "samples_fitted": int(np.count_nonzero(fitted)),
        "rate_hz": 1.0 / dt if dt > 0 else 0.0,
    }
