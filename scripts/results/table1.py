"""Table I sequences with exact sensors: every controller, seed 0."""

from __future__ import annotations

from icrsync_cli.report.reporting import MIN_TIMED_TRANSITION_S, comparison_cells

from . import section
from .common import TABLE_I, controllers, dash, md_table, table1_file


def table1_runs(ctx, log: bool = False):
    """``{(sequence, controller): Run}`` for the Table I sequences, no noise, seed 0."""
    return {
        (name, ctrl): ctx.run(table1_file(name), ctrl, log=log)
        for name in TABLE_I
        for ctrl in controllers()
    }


def table1_cells(ctx) -> dict[tuple[str, str], dict]:
    """The comparison cells of :func:`table1_runs`, keyed like it."""
    runs = table1_runs(ctx)
    cells = comparison_cells({k: [r.summary] for k, r in runs.items()})
    return {
        (c["sequence"], c["controller"]): c | {"summary": runs[k].summary}
        for c, k in zip(cells, runs, strict=True)
    }


@section("table1", cost="fast")
def build(ctx) -> str:
    rows = []
    for (seq, ctrl), c in table1_cells(ctx).items():
        ratio = c["arrival_ratio_mean"]
        rows.append(
            [
                seq,
                ctrl,
                f"{c['rmse_mean_deg']:.4f}°",
                f"{c['rmse_max_deg']:.3f}°",
                f"{c['summary']['final_error_deg']:.4f}°",
                f"{c['lateral_force_mean_n']:.3f} N",
                dash(c["drive_effort_pct_of_max"], ".2f") + " %",
                f"{dash(ratio, '.2f')} ({c['transitions_timed']} timed + "
                f"{c['transitions_unreached']} unreached + {c['transitions_too_short']} short "
                f"= {c['events']})",
                str(c["commands_saturated"]),
            ]
        )
    head = [
        "sequence",
        "controller",
        "RMSE mean",
        "RMSE max",
        "final error",
        "lateral force*",
        "drive effort* (% of max)",
        "arrival / bound",
        "clipped commands",
    ]
    return (
        "Seed 0, no sensor noise, the shipped rover (`icrsync compare sm nm to`).\n\n"
        + md_table(head, rows)
        + "\n\\* contact model (docs/theory.md §10), not a measurement. "
        "Arrival / bound: time until every wheel is within 0.5° and slower than "
        "0.005 rad/s, over its lower bound from the wheels' state at the event (README, "
        "Arrival and its lower bound), mean over the timed events that arrived before the "
        f"next; short: bound under {MIN_TIMED_TRANSITION_S:g} s, not timed.\n"
    )
