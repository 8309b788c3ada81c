"""The transition benchmark: every Table I transition from rest."""

from __future__ import annotations

import statistics

from icrsync_cli.report.reporting import (
    MIN_TIMED_TRANSITION_S,
    arrival_ratios,
    too_short,
    unreached,
)

from . import section
from .common import SEQUENCES, controllers, dash, md_table


@section("transitions")
def build(ctx) -> str:
    files = sorted(SEQUENCES.glob("transitions_*.yaml"))
    rows = []
    for path in files:
        for ctrl in controllers():
            run = ctx.run(path, ctrl)
            s = run.summary
            ratios = arrival_ratios(s)
            timed = len(ratios) + unreached(s)
            short = too_short(s)
            rows.append(
                [
                    run.sequence.name,
                    ctrl,
                    f"{dash(statistics.fmean(ratios) if ratios else None, '.2f')} "
                    f"({len(ratios)} of {timed} settle, {short} short)",
                    f"{s['steering_rmse_deg']['mean']:.4f}°",
                    str(s["commands_saturated"]),
                ]
            )
    head = ["sequence", "controller", "mean arrival / lower bound", "RMSE mean", "clipped"]
    return (
        f"No noise, seed 0 ({', '.join(f'`sequences/{p.name}`' for p in files)}; "
        "`icrsync compare sm nm to --sequence sequences/transitions.yaml`). Arrival over "
        "its lower bound from the wheels' state at the event (README, Arrival and its lower "
        "bound), mean over the transitions that settle; short: bound under "
        f"{MIN_TIMED_TRANSITION_S:g} s (the aligned start), not timed.\n\n" + md_table(head, rows)
    )
