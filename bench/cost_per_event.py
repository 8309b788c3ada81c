"""CPU per event of long event sequences (issue 11), and one long `to` run end to end.

Usage::

    python bench/cost_per_event.py [--events 10,40,100,1000] [--cli] [--rest]

The sequence is the one of ``tests/test_cost.py``: n point-turn events 3 s apart on
the ExoMars rover, cycling through (0, 0), (1, 0), (-1, 0.2), (0.5, -0.2), (2, 0.1),
so that every event replans mid-transition, lasting 3 n s. The figure is the CPU
seconds (``time.process_time``) of ``simulate`` with one BLAS thread, the median of
3 runs (one run from 1,000 events on). ``--cli`` also times ``icrsync run
--controller to`` on the 1,000-event sequence as a subprocess, log included (wall
seconds), which is what issue 11 bounds. ``--rest`` times ``to``'s plan from rest
(``plan_transition``) on every transition of ``sequences/transitions.yaml``, with the
refinement of ``TOOptions`` and without it. Nothing here asserts on time.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from threadpoolctl import threadpool_limits

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.core.to_options import TOOptions
from icrsync_cli.core.to_path import target_point
from icrsync_cli.core.to_plan import plan_transition
from icrsync_cli.inputs.config import default_rover, load_sequence, load_suite, sequence_from_dict

ROOT = Path(__file__).resolve().parent.parent

TARGETS = [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.2), (0.5, -0.2), (2.0, 0.1)]


def sequence_data(n: int) -> dict:
    """The n-event sequence as the YAML mapping a sequence file holds."""
    events = [
        {"t": 1.0 + 3.0 * k, "icr": list(TARGETS[k % len(TARGETS)]), "speed": 0.0} for k in range(n)
    ]
    return {"name": f"many{n}", "mode": "point_turn", "duration": 3.0 * n, "events": events}


def cpu_seconds(controller: str, n: int) -> tuple[float, int | None]:
    """Median CPU seconds of ``simulate`` on n events, and the plans ``to`` made."""
    rover = default_rover()
    sequence = sequence_from_dict(sequence_data(n), f"many{n}.yaml", rover)
    times, plans = [], None
    for _ in range(3 if n < 1000 else 1):
        ctrl = make_controller(controller, rover, sequence.mode)
        start = time.process_time()
        with threadpool_limits(limits=1, user_api="blas"):
            simulate(rover, sequence, ctrl, np.random.default_rng(0))
        times.append(time.process_time() - start)
        plans = len(ctrl.plans) if controller == "to" else None
    return statistics.median(times), plans


def rest_plan_seconds(options: TOOptions) -> tuple[float, float]:
    """Median and largest CPU seconds of one plan from rest over the transition suite.

    Each transition is planned three times and its median kept (the first plan of a
    process also imports scipy, so one plan is made before timing).
    """
    cases = {}  # (mode, start ICR, target ICR) -> the rover of its sequence
    for path in load_suite(ROOT / "sequences" / "transitions.yaml"):
        sequence, rover, _ = load_sequence(path)
        icrs = [e.icr for e in sequence.events]
        for a, b in zip(icrs, icrs[1:], strict=False):
            if a != b:
                cases[sequence.mode, a, b] = rover
    medians = []
    for k, ((mode, a, b), rover) in enumerate(sorted(cases.items(), key=lambda c: c[0])):
        chart = kin.chart_for_mode(mode)
        q0 = kin.q_from_n(kin.icr_to_n(a), chart)
        q1 = target_point(kin.icr_to_n(b), chart, q0)
        args = (rover.positions, rover.steering, chart, q0, np.zeros(2), q1, options)
        if k == 0:
            plan_transition(*args)
        times = []
        for _ in range(3):
            start = time.process_time()
            with threadpool_limits(limits=1, user_api="blas"):
                plan_transition(*args)
            times.append(time.process_time() - start)
        medians.append(statistics.median(times))
    return statistics.median(medians), max(medians)


def cli_wall_seconds(n: int) -> float:
    """Wall seconds of ``icrsync run --controller to`` on n events, log written."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"many{n}.yaml"
        path.write_text(yaml.safe_dump(sequence_data(n)), encoding="utf-8")
        cmd = [sys.executable, "-m", "icrsync_cli", "run", str(path), "--controller", "to"]
        cmd += ["--out", str(Path(tmp) / "run.mcap")]
        start = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", default="10,40,100,1000")
    parser.add_argument("--cli", action="store_true")
    parser.add_argument("--rest", action="store_true")
    args = parser.parse_args(argv)
    if args.rest:
        print(f"load average at start: {os.getloadavg()[0]:.1f}")
        variants = (("as shipped", TOOptions()), ("cubic only", TOOptions(refine_evaluations=0)))
        for name, options in variants:
            median, worst = rest_plan_seconds(options)
            print(f"`to` plan from rest, {name}: median {median:.3f} s, max {worst:.3f} s")
        print(f"load average at end: {os.getloadavg()[0]:.1f}")
        return 0
    counts = [int(c) for c in args.events.split(",")]
    print(f"load average at start: {os.getloadavg()[0]:.1f}")
    print("| controller | " + " | ".join(f"{n:,} events" for n in counts) + " |")
    print("| --- |" + " --- |" * len(counts))
    for controller in ("sm", "nm", "to"):
        cells = []
        for n in counts:
            cpu, plans = cpu_seconds(controller, n)
            cells.append(f"{cpu:.2f} s" + (f" ({plans} plans)" if plans is not None else ""))
        print(f"| `{controller}` | " + " | ".join(cells) + " |", flush=True)
    if args.cli:
        print(f"`icrsync run --controller to`, 1,000 events, wall: {cli_wall_seconds(1000):.0f} s")
    print(f"load average at end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
