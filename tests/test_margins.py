"""The margin adapter both sm and to use (core/margins.py) and the options that feed it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from icrsync_cli.core.controllers import SMOptions
from icrsync_cli.core.margins import MarginAdapter
from icrsync_cli.core.to_options import TOOptions

T = 0.2
THRESHOLD = math.radians(0.1)


def _adapter(threshold=THRESHOLD, window=0.4, n=3):
    return MarginAdapter((0.01, 0.02), (0.05, 0.2), threshold, window, n, T)


def _periods_to_switch(adapter, error: np.ndarray, active=None, limit=200) -> int | None:
    """Feed a constant tracking error; the period at which the margins grow, or None."""
    active = np.ones(error.size, dtype=bool) if active is None else active
    sent = np.zeros(error.size)
    for k in range(1, limit + 1):
        adapter.sent(sent)
        if adapter.observe(sent + error, active):
            return k
    return None


def test_a_steady_error_switches_when_its_moving_mean_passes_the_threshold():
    """The mean after k periods is e (1 - (1 - T/window)^k): the switch comes at the
    first k where that exceeds the threshold, to the safe margins, recorded once."""
    threshold, e = THRESHOLD, math.radians(0.25)
    adapter = _adapter(threshold)
    k = _periods_to_switch(adapter, np.array([0.0, -e, 0.0]))
    gain = T / 0.4
    expected = next(j for j in range(1, 100) if e * (1 - (1 - gain) ** j) > threshold)
    assert k == expected
    assert adapter.margins == (0.05, 0.2) and adapter.adapted
    assert len(adapter.adaptations) == 1 and adapter.adaptations[0][1] > threshold
    assert not adapter.observe(np.full(3, 1.0), np.ones(3, dtype=bool))  # once only


def test_errors_under_the_threshold_or_on_idle_wheels_never_switch():
    e = math.radians(0.099)
    assert _periods_to_switch(_adapter(), np.full(3, e)) is None
    inactive = np.array([True, False, True])
    large = np.array([0.0, 1.0, 0.0])
    assert _periods_to_switch(_adapter(), large, inactive) is None
    assert _periods_to_switch(_adapter(threshold=None), np.full(3, 1.0)) is None


def test_an_axis_angle_off_by_pi_is_no_error():
    """Steering axes are lines: an angle pi away from where it was sent is there."""
    assert _periods_to_switch(_adapter(), np.full(3, math.pi)) is None


def test_the_safe_margins_are_never_below_the_starting_ones():
    adapter = MarginAdapter((0.1, 0.3), (0.05, 0.2), 1e-3, 0.4, 1, T)
    assert _periods_to_switch(adapter, np.array([0.1])) == 1
    assert adapter.margins == (0.1, 0.3)


@pytest.mark.parametrize("options", [SMOptions, TOOptions])
@pytest.mark.parametrize(
    "field, value, message",
    [
        ("adapt_window", 0.0, "adapt_window must be > 0"),
        ("adapt_window", math.nan, "adapt_window must be > 0"),
        ("adapt_error", 0.0, "adapt_error must be > 0 or None"),
        ("adapt_error", -1e-3, "adapt_error must be > 0 or None"),
    ],
)
def test_bad_adaptation_options_are_refused(options, field, value, message):
    with pytest.raises(ValueError, match=message):
        options(**{field: value})


@pytest.mark.parametrize(
    "options, field",
    [
        (SMOptions, "margin"),
        (SMOptions, "safe_margin"),
        (TOOptions, "rate_margin"),
        (TOOptions, "safe_accel_margin"),
    ],
)
@pytest.mark.parametrize("value", [-0.01, 1.0, math.nan])
def test_margins_outside_zero_to_one_are_refused(options, field, value):
    with pytest.raises(ValueError, match=rf"{field} must lie in \[0, 1\)"):
        options(**{field: value})
