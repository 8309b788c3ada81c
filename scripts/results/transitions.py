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


def _timed(summary: dict) -> list[tuple[str, float | None, float]]:
    """``(target, arrival_s, lower_bound_s)`` of every event timed against its bound."""
    return [
        (a["target"], a["arrival_s"], a["lower_bound_s"])
        for a in summary["arrivals"]
        if a["lower_bound_s"] >= MIN_TIMED_TRANSITION_S
    ]


def _to_against_sm(ctx, files) -> str:
    """The paragraph under the table: `to` against `sm` transition by transition."""
    faster = total = clipped = 0
    rate = accel = 0.0
    worst = (0.0, "", "")
    for path in files:
        to, sm = ctx.run(path, "to").summary, ctx.run(path, "sm").summary
        previous = [a["target"] for a in to["arrivals"]]
        targets = dict(zip(previous[1:], previous, strict=False))
        for (target, t_to, bound), (_, t_sm, _) in zip(_timed(to), _timed(sm), strict=True):
            total += 1
            faster += t_to is not None and (t_sm is None or t_to < t_sm)
            if t_to is not None and t_to / bound > worst[0]:
                worst = (t_to / bound, targets.get(target, "?"), target)
        rate = max(rate, to["limits"]["max_rate_ratio"])
        accel = max(accel, to["limits"]["max_accel_ratio"])
        clipped += to["commands_saturated"]
    ratio, start, end = worst
    return (
        f"`to` arrives before `sm` on {faster} of the {total} timed transitions; its actual "
        f"rates and accelerations peak at {rate:.3f} Ω_max and {accel:.2f} A_max, with "
        f"{clipped} clipped commands. The transition furthest above its bound under `to` is "
        f"{start} → {end} at {ratio:.2f}.\n"
    )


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
        f"{MIN_TIMED_TRANSITION_S:g} s (the aligned start), not timed.\n\n"
        + md_table(head, rows)
        + ("\n" + _to_against_sm(ctx, files) if "to" in controllers() else "")
    )
