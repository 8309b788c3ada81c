"""Cost linear in the number of events (bench/README.md, "Cost per event").

A sequence of n events 3 s apart, each replanned mid-transition, run for 3n s: with
a cost linear in events, 4 times the events cost 4 times as much (less, with a fixed
start-up). The bound 6 leaves 50% for timing noise and still fails a cost that grows
with the sequence length (a quadratic term would give up to 16). CPU time, the
median of three runs.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import default_rover, sequence_from_dict

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
from cost_per_event import sequence_data  # noqa: E402  (the sequence bench/README times)


def _sequence(n: int):
    """The rover and the n-event sequence of bench/cost_per_event.py."""
    rover = default_rover()
    return rover, sequence_from_dict(sequence_data(n), f"many{n}.yaml", rover)


def _cost(controller: str, n: int) -> float:
    rover, sequence = _sequence(n)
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


def _to_run(n: int) -> tuple[float, int]:
    """CPU time of one ``to`` run of n events, s, and the plans it made."""
    rover, sequence = _sequence(n)
    ctrl = make_controller("to", rover, sequence.mode)
    start = time.process_time()
    simulate(rover, sequence, ctrl, np.random.default_rng(0))
    return time.process_time() - start, len(ctrl.plans)


def test_to_plans_once_per_event_and_costs_the_same_per_event_in_a_long_run():
    """`to` replans on what happened, not on what accumulated (issue 11).

    On the ideal plant, over a run of this length, nothing but the events (and the
    start) may trigger a plan: no drift replan, no margin adaptation. (Not for ever:
    on 1,000 events the margins switched once, after 185 events, bench/README.md.)
    So n events give at most n + 1 plans; an
    artefact that accumulates with the run (an earlier `to`: 5 events 4 plans, 20
    events 31) fails that at once. And the cost per event of a long run is an early
    one's: measured on a loaded 2-core machine, 213 ms per event at 40 events and
    219 ms at 5 (CPU, medians of 3), a ratio of 0.97; the 5-event run has a larger
    share of cheap holds (2 of 6 plans), so 20 vs 5 may read up to about 1.2. The
    bound 1.6 fails a cost per event that grows by 60% from 5 to 20 events (the
    earlier `to`'s replans alone gave 1.9).
    """
    long = [_to_run(20) for _ in range(2)]
    short = [_to_run(5) for _ in range(3)]
    assert all(plans <= 21 for _, plans in long), long
    assert all(plans <= 6 for _, plans in short), short
    per_event = statistics.median(c for c, _ in long) / 20
    ratio = per_event / (statistics.median(c for c, _ in short) / 5)
    assert 0.5 < ratio < 1.6, ratio
