"""The pure analysis of recorded steering angles (core/analysis.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from icrsync_cli.core import analysis as an
from icrsync_cli.core.model import SteeringLimits

LIMITS = SteeringLimits(max_rate=0.16, max_accel=0.0302, min_angle=-1.5, max_angle=1.5)


def test_linear_resampling_is_exact_on_a_line_and_stops_at_gaps():
    t = np.array([0.0, 0.1, 0.2, 0.9, 1.0])
    values = (2.0 * t + 1.0)[:, None]
    grid = np.array([-0.05, 0.0, 0.05, 0.15, 0.5, 0.9, 0.95, 1.0, 1.05])
    out = an.resample(t, values, grid, max_gap=0.5)[:, 0]
    assert np.isnan(out[0]) and np.isnan(out[-1])  # no extrapolation
    assert np.isnan(out[4])  # 0.2 -> 0.9 is a gap of 0.7 s
    ok = [1, 2, 3, 5, 6, 7]
    assert np.allclose(out[ok], 2.0 * grid[ok] + 1.0, rtol=0, atol=1e-15)


def test_nearest_resampling_takes_recorded_samples():
    t = np.array([0.0, 0.1, 0.3])
    values = np.array([[1.0], [2.0], [3.0]])
    grid = np.array([0.0, 0.04, 0.05, 0.06, 0.1, 0.21, 0.3])
    out = an.resample(t, values, grid, max_gap=0.5, nearest=True)[:, 0]
    assert out.tolist() == [1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0]


def test_a_gap_of_one_column_leaves_the_others():
    t = np.arange(5) * 0.1
    values = np.ones((5, 2))
    values[1:4, 1] = np.nan  # 0.4 s without column 1: bridged
    out = an.resample(t, values, t, max_gap=0.35)
    assert np.all(out[:, 0] == 1.0)
    assert np.isnan(out[1:4, 1]).all() and out[0, 1] == out[4, 1] == 1.0


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.001, 0.4), min_size=2, max_size=40),
    st.floats(1.0, 200.0),
    st.booleans(),
)
def test_resampled_values_lie_between_their_bracketing_samples(steps, rate, nearest):
    t = np.cumsum(steps)
    rng = np.random.default_rng(len(steps))
    values = rng.standard_normal((t.size, 1))
    grid = t[0] + np.arange(int((t[-1] - t[0]) * rate) + 1) / rate
    assume(grid.size > 0)
    out = an.resample(t, values, grid, max_gap=0.5, nearest=nearest)[:, 0]
    for g, v in zip(grid, out, strict=True):
        if np.isnan(v):
            continue
        hi = min(np.searchsorted(t, g, side="left"), t.size - 1)
        lo = max(np.searchsorted(t, g, side="right") - 1, 0)
        assert t[hi] - t[lo] <= 0.5
        pair = values[[lo, hi], 0]
        if nearest:
            assert v in pair
        else:
            assert pair.min() - 1e-12 <= v <= pair.max() + 1e-12


def test_derivative_of_a_quadratic_and_across_a_gap():
    dt = 0.05
    t = np.arange(20) * dt
    a = (0.3 * t**2 - t)[:, None].repeat(2, axis=1)
    a[10, 1] = np.nan
    d = an.derivative(a, dt)
    assert np.allclose(d[1:-1, 0], 0.6 * t[1:-1] - 1.0, atol=1e-12)  # central: exact
    assert np.isnan(d[10, 1]) and np.isfinite(d[[9, 11], 1]).all()  # one-sided there
    assert an.derivative(np.ones((1, 3)), dt).shape == (1, 3)


def test_summary_counts_time_above_half_a_degree():
    K = 40
    analysis = an.Analysis(
        t=np.arange(K) * 0.05,
        angle=np.zeros((K, 3)),
        rate=np.zeros((K, 3)),
        accel=np.zeros((K, 3)),
        rate_from_velocity=np.zeros((K, 3), bool),
        n=np.tile([0.0, 0.0, 1.0], (K, 1)),
        rmse=np.where(np.arange(K) < 10, math.radians(1.0), math.radians(0.1)),
    )
    s = an.analysis_summary(analysis, LIMITS)
    assert s["time_above_0_5_deg_s"] == pytest.approx(10 * 0.05)
    assert s["steering_rmse_deg"]["max"] == pytest.approx(1.0)
    assert s["samples_fitted"] == K


def test_nothing_to_analyse_is_an_error():
    one = an.JointSamples(np.zeros(1), np.zeros((1, 3)), np.full((1, 3), np.nan))
    with pytest.raises(an.AnalysisError, match="two distinct sample times"):
        an.analyse(one, np.zeros((3, 2)), 20.0)
    far = an.JointSamples(np.array([0.0, 1e9]), np.zeros((2, 3)), np.full((2, 3), np.nan))
    with pytest.raises(an.AnalysisError, match="time stamps"):
        an.analyse(far, np.zeros((3, 2)), 20.0)
