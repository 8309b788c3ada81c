"""Cost linear in the number of events (README, "Cost").

A sequence of n events 3 s apart, each replanned mid-transition, run for 3n s: with
a cost linear in events, 4 times the events cost 4 times as much (less, with a fixed
start-up). The bound 6 leaves 50% for timing noise and still fails a cost that grows
with the sequence length (a quadratic term would give up to 16). CPU time, the
median of three runs.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import pytest

from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import default_rover, sequence_from_dict

TARGETS = [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.2), (0.5, -0.2), (2.0, 0.1)]


def _cost(controller: str, n: int) -> float:
    rover = default_rover()
    events = [
        {"t": 1.0 + 3.0 * k, "icr": list(TARGETS[k % len(TARGETS)]), "speed": 0.0} for k in range(n)
    ]
    data = {"name": "many", "mode": "point_turn", "duration": 3.0 * n, "events": events}
    sequence = sequence_from_dict(data, "many.yaml", rover)
    times = []
    for _ in range(3):
        ctrl = make_controller(controller, rover, sequence.mode)
        start = time.process_time()
        simulate(rover, sequence, ctrl, np.random.default_rng(0))
        times.append(time.process_time() - start)
    return statistics.median(times)


@pytest.mark.parametrize("controller", ["sm", "nm"])
def test_twenty_events_cost_at_most_six_times_five(controller):
    ratio = _cost(controller, 20) / _cost(controller, 5)
    assert ratio < 6.0, ratio


def _to_cost_per_plan(n: int, repeats: int) -> float:
    """CPU time of a ``to`` run of n events divided by the plans it made (median)."""
    rover = default_rover()
    events = [
        {"t": 1.0 + 3.0 * k, "icr": list(TARGETS[k % len(TARGETS)]), "speed": 0.0} for k in range(n)
    ]
    data = {"name": "many", "mode": "point_turn", "duration": 3.0 * n, "events": events}
    sequence = sequence_from_dict(data, "many.yaml", rover)
    costs = []
    for _ in range(repeats):
        ctrl = make_controller("to", rover, sequence.mode)
        start = time.process_time()
        simulate(rover, sequence, ctrl, np.random.default_rng(0))
        costs.append((time.process_time() - start) / len(ctrl.plans))
    return statistics.median(costs)


def test_to_costs_the_same_per_plan_in_a_long_run():
    """`to`'s cost is its plans': a plan late in a long run costs what an early one does.

    `to` replans on every event and on drift, and the drift replans grow with the run
    (5 events: 4 plans; 20: 31; 40: 75), so the cost per event is not yet constant at
    these lengths; what the planner owns is the cost per plan. Measured per plan on a
    loaded 2-core machine: 0.25 s (5 events), 0.21 s (10), 0.22 s (20), 0.22 s (40),
    a spread of ±15%. The band [1/2, 2] fails a planner whose cost grows with the
    plans before it (5 -> 20 events is 4 -> 31 plans: a cost per plan proportional to
    the plans before it would give a ratio of about 6).
    """
    ratio = _to_cost_per_plan(20, 1) / _to_cost_per_plan(5, 3)
    assert 0.5 < ratio < 2.0, ratio
