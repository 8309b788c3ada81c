"""The planner's compiled loops and its cached Bézier basis.

``to_timing``'s stage rows and backward and forward passes, and ``to_path``'s angle
derivatives, are plain Python loops that numba compiles (``core.compiled``).
Compiling must not change a bit: the same source run by the interpreter is the
reference, on random rows of every kind (curved rows whose ``1 + 2Δm`` is negative, a
moving end, empty sets) and on random curves in both charts (through a wheel's own
position in the cartesian one). The Bernstein basis is cached by
its parameters' bytes (``to_path.bernstein``); it must equal the textbook formula on
any grid and never hand out an array a caller could change. ``sm`` and the CLI's
start-up must not import numba.
"""

from __future__ import annotations

import functools
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core import to_timing
from icrsync_cli.core.compiled import compiled
from icrsync_cli.core.to_path import _axis_derivatives, angle_derivatives, angle_rates, bernstein
from icrsync_cli.core.to_timing import (
    _arc_length,
    _backward_pass,
    _compiled,
    _forward_pass,
    _limit_curves,
    _row_peaks,
    _rows_pass,
)


def _rows(seed: int, K: int, n: int, curvature: float):
    """Random stage rows ``m, half`` (K, 2n), ``two_d`` (K,) and ``x_max`` (K+1,)."""
    rng = np.random.default_rng(seed)
    lam = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.02, 0.98, K - 1)]))
    sp = rng.uniform(-1.0, 1.0, (K + 1, n))
    ss = rng.uniform(-curvature, curvature, (K + 1, n)) * np.abs(sp).max()
    two_d = 2.0 * np.diff(lam)
    m, half, x_max = _limit_curves(sp, ss, two_d, 0.16, 0.0302)
    return m, half, two_d, x_max


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 40),
    st.integers(1, 8),
    st.sampled_from([0.0, 1.0, 30.0, 200.0]),
    st.sampled_from([0.0, 1e-3, 0.09]),
    st.floats(0.0, 2.0),
)
def test_compiled_passes_are_bit_identical_to_the_interpreted_source(
    seed, K, n, curvature, x_end, start_fraction
):
    m, half, two_d, x_max = _rows(seed, K, n, curvature)
    assume(np.all(two_d > 1e-6))
    outputs = []
    for backward, forward in (
        (_backward_pass, _forward_pass),
        (_compiled(_backward_pass), _compiled(_forward_pass)),
    ):
        lo, hi = np.empty(K + 1), np.empty(K + 1)
        feasible = backward(m, half, two_d, x_max, x_end, to_timing._SET_TOL, lo, hi)
        start = start_fraction * hi[0] if math.isfinite(hi[0]) else 0.0
        x = np.empty(K + 1)
        forward(m, half, two_d, lo, hi, start, x)
        outputs.append((bool(feasible), lo, hi, x))
    (f0, lo0, hi0, x0), (f1, lo1, hi1, x1) = outputs
    assert f0 == f1
    for a, b in ((lo0, lo1), (hi0, hi1), (x0, x1)):
        # Bit for bit, NaN and the sign of zero included.
        assert a.tobytes() == b.tobytes()


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 12),
    st.integers(1, 14),
    st.sampled_from(["plain", "zero slopes", "tiny slopes", "equal rows", "nan"]),
)
def test_compiled_rows_are_bit_identical_to_the_interpreted_source(seed, S, R, kind):
    """The stage rows and their caps (``_acceleration_rows``), ties and NaN included."""
    rng = np.random.default_rng(seed)
    alpha = rng.normal(size=(S, R)) * 10 ** rng.uniform(-3, 3)
    beta = rng.normal(size=(S, R)) * 10 ** rng.uniform(-3, 3)
    pick = rng.random((S, R)) < 0.3
    if kind == "zero slopes":
        beta[pick] = 0.0
    elif kind == "tiny slopes":
        beta[pick] = 1e-11
    elif kind == "equal rows":
        alpha[:, 0], beta[:, 0] = alpha[:, -1], beta[:, -1]
    elif kind == "nan":
        alpha[pick] = np.nan
    outputs = []
    for rows in (_rows_pass, _compiled(_rows_pass)):
        m, half, cap = np.empty((S, R)), np.empty((S, R)), np.empty(S)
        with np.errstate(all="ignore"):  # the interpreter warns where numba does not
            rows(alpha, beta, 0.0302, to_timing._TINY_SLOPE, m, half, cap)
        outputs.append(m.tobytes() + half.tobytes() + cap.tobytes())
    assert outputs[0] == outputs[1]


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 120),
    st.integers(1, 8),
    st.sampled_from([kin.CARTESIAN, kin.UNISPHERE]),
    st.booleans(),
    st.sampled_from([1e-6, 1.0, 1e3]),
)
def test_compiled_angle_derivatives_are_bit_identical_to_the_interpreted_source(
    seed, M, N, chart, second, scale
):
    """``s'``, ``s''``, ``U`` and ``W`` along a random curve; in the cartesian chart the
    first sample is a wheel's own position, where they are NaN."""
    rng = np.random.default_rng(seed)
    wx, wy = rng.uniform(-1.0, 1.0, N), rng.uniform(-1.0, 1.0, N)
    q = rng.uniform(-3.0, 3.0, (M, 2)) * scale
    q[0] = wx[0], wy[0]
    v, a = rng.normal(size=(M, 2)), rng.normal(size=(M, 2))
    outputs = []
    for kernel in (_axis_derivatives, compiled(_axis_derivatives)):
        out = [np.full((M, N), 7.0) for _ in range(4)]
        with np.errstate(all="ignore"):  # the interpreter warns where numba does not
            kernel(wx, wy, q, v, a, chart == kin.UNISPHERE, second, *out)
        outputs.append(b"".join(x.tobytes() for x in out))
    assert outputs[0] == outputs[1]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 500), st.integers(1, 8), st.booleans())
def test_the_grid_loops_are_numpys_max_and_cumulative_trapezoids(seed, M, N, nan):
    """``adapted_grid``'s two loops, compiled and interpreted, against the numpy
    expressions of their definition, bit for bit (a NaN row stays NaN)."""
    rng = np.random.default_rng(seed)
    rates = rng.normal(size=(M, N)) * 10 ** rng.uniform(-3, 3)
    if nan:
        rates[rng.integers(M), rng.integers(N)] = np.nan
    lam = np.sort(rng.uniform(0.0, 1.0, M))
    expected_peak = np.max(np.abs(rates), axis=1)
    offset = 0.25 * float(np.mean(np.nan_to_num(expected_peak)))
    p = expected_peak + offset
    expected_length = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(lam))])
    for peaks, arc in ((_row_peaks, _arc_length), (_compiled(_row_peaks), _compiled(_arc_length))):
        peak, length = np.empty(M), np.empty(M)
        peaks(rates, peak)
        arc(expected_peak, offset, lam, length)
        assert peak.tobytes() == expected_peak.tobytes()
        assert length.tobytes() == expected_length.tobytes()


@pytest.mark.parametrize("chart", [kin.CARTESIAN, kin.UNISPHERE])
def test_angle_rates_are_the_path_derivative_of_the_angles(chart):
    """``angle_rates`` against a central difference of the angles along a straight
    chart path (``dq`` its constant tangent), away from the axis fold."""
    P = np.array([[0.7, 0.6], [0.7, -0.6], [-0.7, 0.6], [-0.7, -0.6]])
    q0, d = {kin.CARTESIAN: ([0.1, 0.2], [0.8, -0.5]), kin.UNISPHERE: ([1.0, 0.3], [0.4, 0.9])}[
        chart
    ]
    q0, d = np.array(q0), np.array(d)
    lam, h = np.linspace(0.05, 0.95, 19), 1e-6
    tangent = np.tile(d, (lam.size, 1))

    def angles(at):
        q = q0 + at[:, None] * d
        return angle_derivatives(P, q, tangent, np.zeros_like(tangent), chart)[0]

    numeric = (angles(lam + h) - angles(lam - h)) / (2 * h)
    unfolded = np.abs(angles(lam + h) - angles(lam - h)) < 0.1  # no ±pi/2 fold between
    assert unfolded.mean() > 0.9
    rates = angle_rates(P, q0 + lam[:, None] * d, tangent, chart)
    np.testing.assert_allclose(rates[unfolded], numeric[unfolded], rtol=1e-6, atol=1e-7)


def test_angle_derivatives_refuse_an_unknown_chart_and_mismatched_curves():
    P = np.zeros((3, 2))
    with pytest.raises(ValueError, match="unknown chart 'polar'"):
        angle_rates(P, np.zeros((2, 2)), np.zeros((2, 2)), "polar")
    with pytest.raises(ValueError, match="same number of points"):
        angle_derivatives(P, np.zeros((2, 2)), np.zeros((3, 2)), np.zeros((2, 2)), kin.CARTESIAN)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 9),
    st.lists(st.floats(0.0, 1.0), min_size=1, max_size=50),
)
def test_the_cached_basis_is_the_bernstein_formula_and_read_only(degree, values):
    lam = np.array(values)
    basis = bernstein(degree, lam)
    expected = np.array(
        [
            [math.comb(degree, k) * t**k * (1.0 - t) ** (degree - k) for k in range(degree + 1)]
            for t in values
        ]
    )
    assert basis.shape == (lam.size, degree + 1)
    assert np.allclose(basis, expected, rtol=1e-12, atol=1e-15)
    assert np.allclose(basis.sum(axis=1), 1.0, rtol=1e-12)
    with pytest.raises(ValueError, match="read-only"):
        basis[0, 0] = 2.0
    # Another grid of the same size is another basis, not the cached one.
    shifted = np.clip(lam + 0.25, 0.0, 1.0)
    assume(not np.array_equal(shifted, lam))
    assert not np.array_equal(bernstein(degree, shifted), basis)
    assert bernstein(degree, lam.copy()).tobytes() == basis.tobytes()


def test_bernstein_refuses_a_grid_that_is_not_one_dimensional():
    with pytest.raises(ValueError, match="1-D"):
        bernstein(3, np.zeros((2, 2)))


def test_sm_and_the_cli_start_up_do_not_import_numba():
    """numba (about half a second to import) is loaded by ``to``'s first plan only."""
    code = textwrap.dedent(
        """
        import sys, numpy as np
        import icrsync_cli.cli
        from icrsync_cli.core.registry import make_controller
        from icrsync_cli.core.simulation import simulate
        from icrsync_cli.inputs.config import default_rover, sequence_from_dict
        rover = default_rover()
        events = [{"t": 1.0, "icr": [0.0, 0.0], "speed": 0.0},
                  {"t": 2.0, "icr": [1.0, 0.0], "speed": 0.0}]
        data = {"name": "x", "mode": "point_turn", "duration": 4.0, "events": events}
        seq = sequence_from_dict(data, "x.yaml", rover)
        for name, loaded in (("sm", False), ("nm", False), ("to", True)):
            ctrl = make_controller(name, rover, seq.mode)
            simulate(rover, seq, ctrl, np.random.default_rng(0))
            assert ("numba" in sys.modules) == loaded, name
        """
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_without_a_writable_cache_the_loops_compile_in_memory(monkeypatch):
    """numba refuses ``cache=True`` when no cache directory is writable (a read-only
    install); the timing law must still compile and give the same profile."""
    import numba

    njit = numba.njit

    def no_cache(*args, **kwargs):
        if kwargs.get("cache"):
            raise RuntimeError("cannot cache function: no locator available")
        return njit(*args, **kwargs)

    lam = np.linspace(0.0, 1.0, 21)
    sp = np.column_stack([np.ones(21), 0.5 + lam])
    ss = np.column_stack([np.zeros(21), np.ones(21)])
    expected = to_timing.time_optimal_profile(sp, ss, lam, 0.16, 0.0302)
    monkeypatch.setattr(numba, "njit", no_cache)
    monkeypatch.setattr(to_timing, "_compiled", functools.cache(to_timing._compiled.__wrapped__))
    profile = to_timing.time_optimal_profile(sp, ss, lam, 0.16, 0.0302)
    assert profile.t.tobytes() == expected.t.tobytes()
    assert to_timing._compiled(_forward_pass).__class__.__name__ == "CPUDispatcher"
