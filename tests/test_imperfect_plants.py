"""sm and to on plants that are not the declared rover (the plant issue's "Done when").

Each run is noise-free. A plant slower than declared, delayed, lagging, with backlash
or a coarse encoder must still leave the wheels synchronized: mean true-angle RMSE
<= 0.1°, peak <= 0.5°, final error <= 0.5°, no healthy wheel deactivated. A
controller that relied on the declared limits or on its command acting at once fails
these (before they coped, ``to`` deactivated three healthy wheels at a 10% slower
acceleration and both methods lost the wheels at a delay of one period).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from icrsync_cli.core.model import Plant
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import load_sequence

ROOT = Path(__file__).resolve().parent.parent
SEQUENCES = {n: ROOT / "sequences" / f"{n}.yaml" for n in ("point_turn", "ackermann")}
ROVERS = Path(__file__).resolve().parent / "rovers"

#: The seven plants of the issue, on the shipped six-wheel rover.
ISSUE_PLANTS = {
    "accel_0.9": Plant(max_accel_scale=0.9),
    "rate_0.9": Plant(max_rate_scale=0.9),
    "accel_0.8_two_wheels": Plant(max_accel_scale=(0.8, 1, 1, 1, 1, 0.8)),
    "delay_1": Plant(delay=1),
    "lag_0.1": Plant(lag=0.1),
    "backlash_0.2deg": Plant(backlash=0.0035),
    "quantization_0.02deg": Plant(quantization=0.00035),
}

#: Other plants of a similar size, on other rovers (tests/rovers/).
OTHER_PLANTS = {
    ("four_wheel", "mixed"): Plant(
        max_rate_scale=(1, 0.92, 1, 0.88), max_accel_scale=0.85, lag=0.05
    ),
    ("four_wheel", "delay_backlash"): Plant(delay=1, backlash=0.003, quantization=0.0003),
    ("eight_wheel", "slow_pair_lag"): Plant(
        max_accel_scale=(1, 1, 0.82, 1, 1, 1, 1, 0.85), lag=0.08
    ),
    ("eight_wheel", "delay_rate"): Plant(delay=1, max_rate_scale=0.9),
    # The two misses of the robustness table before the margin adaptation of ``sm``
    # and the faster top-speed identification (peaks 0.533° for ``sm`` and 0.598° for
    # ``to`` on the point turn).
    ("four_wheel", "lag_delay"): Plant(lag=0.059, delay=1),
    ("four_wheel", "delay_slow_rates"): Plant(delay=1, max_rate_scale=(0.84, 0.97, 0.96, 0.92)),
}

#: Cases that do not meet the thresholds yet, with what was measured (seed 0, noise
#: free); docs/results.md "Robustness" lists every miss of the wider class.
KNOWN_MISSES: dict = {}
OTHER_CASES = [
    (c, r, p, q)
    for c in ("sm", "to")
    for (r, p) in OTHER_PLANTS
    for q in ("point_turn", "ackermann")
    if (c, r, p, q) not in KNOWN_MISSES
]

_CACHE: dict = {}


def _run(sequence: str, controller: str, plant: Plant, rover_file: Path | None = None):
    key = (sequence, controller, plant, rover_file)
    if key not in _CACHE:
        seq, rover, _ = load_sequence(SEQUENCES[sequence], rover_override=rover_file)
        rover = replace(rover, plant=plant)
        ctrl = make_controller(controller, rover, seq.mode)
        _CACHE[key] = simulate(rover, seq, ctrl, np.random.default_rng(0)).summary
    return _CACHE[key]


def _assert_synchronized(s: dict) -> None:
    rmse = s["steering_rmse_deg"]
    assert rmse["mean"] <= 0.1, rmse
    assert rmse["max"] <= 0.5, rmse
    assert s["final_error_deg"] <= 0.5, s["final_error_deg"]
    assert s["deactivations"] == [], s["deactivations"]


@pytest.mark.parametrize("sequence", list(SEQUENCES))
@pytest.mark.parametrize("plant", list(ISSUE_PLANTS))
@pytest.mark.parametrize("controller", ["sm", "to"])
def test_issue_plants_stay_synchronized(controller, plant, sequence):
    _assert_synchronized(_run(sequence, controller, ISSUE_PLANTS[plant]))


@pytest.mark.parametrize(("controller", "rover", "plant", "sequence"), OTHER_CASES)
def test_other_rovers_and_plants_stay_synchronized(controller, rover, plant, sequence):
    s = _run(sequence, controller, OTHER_PLANTS[rover, plant], ROVERS / f"{rover}.yaml")
    _assert_synchronized(s)


@pytest.mark.parametrize("controller", ["sm", "to"])
def test_a_faster_plant_is_not_driven_beyond_the_declared_limits(controller):
    """On a plant 30% faster than declared the units could exceed the declaration; the
    controllers must not ask them to (the ratios are over the declared limits), which
    on an ideal plant would hold by construction."""
    s = _run("point_turn", controller, Plant(max_rate_scale=1.3, max_accel_scale=1.3))
    assert s["limits"]["max_rate_ratio"] <= 1.0 + 1e-9
    assert s["limits"]["max_accel_ratio"] <= 1.0 + 1e-9
    _assert_synchronized(s)


@pytest.mark.parametrize("controller", ["sm"])
def test_clipping_stops_once_the_limits_are_learned(controller):
    """A 15% slower plant clips commands while the controller learns its limits (the
    first transition) and, once learned, no more: clipped periods fall to zero over
    the second half of the run, where a controller planning with the declared limits
    keeps clipping (the same check on the declared-as-true plant is vacuous)."""
    seq, rover, _ = load_sequence(SEQUENCES["point_turn"])
    rover = replace(rover, plant=Plant(max_accel_scale=0.85))
    ctrl = make_controller(controller, rover, seq.mode)
    result = simulate(rover, seq, ctrl, np.random.default_rng(0), keep_records=True)
    half = seq.duration / 2
    assert sum(r.saturated for r in result.records if r.t >= half) == 0
    naive = make_controller(controller, rover, seq.mode).inner  # plans with the declaration
    plain = simulate(rover, seq, naive, np.random.default_rng(0), keep_records=True)
    assert sum(r.saturated for r in plain.records if r.t >= half) > 0


@pytest.mark.parametrize(
    "rover_file", [None, ROVERS / "four_wheel.yaml", ROVERS / "eight_wheel.yaml"]
)
@pytest.mark.parametrize("sequence", list(SEQUENCES))
def test_sm_keeps_its_small_margin_on_the_ideal_plant(sequence, rover_file):
    """The tracking error that widens ``sm``'s margin (core/margins.py) stays under its
    threshold when the plant is the declared one: the ideal plant's figures are those
    of the 10% margin. A threshold below ``sm``'s own tracking error fails here."""
    seq, rover, _ = load_sequence(SEQUENCES[sequence], rover_override=rover_file)
    ctrl = make_controller("sm", rover, seq.mode)
    simulate(rover, seq, ctrl, np.random.default_rng(0))
    assert ctrl.margins.adaptations == []


def test_sm_widens_its_margin_when_the_plant_lags():
    """On a delayed, lagging plant the wheels fall behind where they were sent; ``sm``
    switches to its safe margin early in the first transition. With the 10% margin
    alone the point turn peaked at 0.533° (over the 0.5° goal): every wheel at its
    acceleration limit leaves the synchronizing feedback no authority."""
    rover_file = ROVERS / "four_wheel.yaml"
    seq, rover, _ = load_sequence(SEQUENCES["point_turn"], rover_override=rover_file)
    rover = replace(rover, plant=Plant(lag=0.059, delay=1))
    ctrl = make_controller("sm", rover, seq.mode)
    s = simulate(rover, seq, ctrl, np.random.default_rng(0)).summary
    ((when, _),) = ctrl.margins.adaptations
    assert when < seq.events[2].t  # before the second transition, where it peaked
    fixed = make_controller("sm", rover, seq.mode, adapt_error=None)
    plain = simulate(rover, seq, fixed, np.random.default_rng(0)).summary
    assert plain["steering_rmse_deg"]["max"] > 0.5 >= s["steering_rmse_deg"]["max"]
