"""The README's notes under the Table I table, every number from a run."""

from __future__ import annotations

from . import section
from .common import table1_file
from .table1 import table1_cells

#: The requirement the README compares SM's mean RMSE with, degrees.
RMSE_BOUND_DEG = 0.05


def _saturation(ctx) -> str:
    paper = ctx.run(table1_file("ackermann"), "sm", options={"saturation": "paper"}).summary
    poly = ctx.run(table1_file("ackermann"), "sm").summary
    off = ", ".join(f"{d['wheel']} at {d['t']:.1f} s" for d in paper.get("deactivations", []))
    return (
        "* The paper's own saturation rule (`icrsync run ackermann --saturation paper`, or\n"
        "  `icrsync compare sm sm:saturation=paper --sequence ackermann`) has "
        f"{paper['commands_saturated']} clipped\n"
        f"  commands, a peak RMSE of {paper['steering_rmse_deg']['max']:.2f}° and a peak "
        f"acceleration of {paper['limits']['max_accel_ratio']:.1f} A_max\n"
        f"  in Ackermann mode, and ends {paper['final_error_deg']:.1f}° off the last target"
        + (f" with {off} deactivated" if off else "")
        + f";\n  the polygon has {poly['commands_saturated']} clipped commands, a peak RMSE of "
        f"{poly['steering_rmse_deg']['max']:.3f}°, {poly['limits']['max_accel_ratio']:.2f} A_max "
        f"and a final error of {poly['final_error_deg']:.4f}°:\n"
        "  the pitfall of docs/theory.md §4.\n"
    )


@section("table1_notes", cost="fast")
def build(ctx) -> str:
    by = table1_cells(ctx)
    sm_pt, nm_pt = by[("point_turn", "sm")], by[("point_turn", "nm")]
    sm_worst = max(by[(s, "sm")]["rmse_mean_deg"] for s in ("point_turn", "ackermann"))
    peaks = [by[(s, "sm")]["summary"]["limits"] for s in ("point_turn", "ackermann")]
    clipped = sum(by[(s, "sm")]["commands_saturated"] for s in ("point_turn", "ackermann"))
    return (
        f"* SM's mean RMSE ({sm_worst:.4f}° at most) is "
        + ("below" if sm_worst < RMSE_BOUND_DEG else "**above**")
        + f" the {RMSE_BOUND_DEG}° bound in both modes; NM's is "
        f"{nm_pt['rmse_mean_deg'] / sm_pt['rmse_mean_deg']:.0f} times SM's in point turn.\n"
        f"* SM's peak actual steering rate is {max(p['max_rate_ratio'] for p in peaks):.2f} "
        f"Ω_max and its peak acceleration {max(p['max_accel_ratio'] for p in peaks):.2f} A_max; "
        f"{clipped} SM commands are clipped.\n"
        "* In Ackermann mode the ICR passes through infinity between the (0, +0.7) and\n"
        "  (0, −0.7) targets with every wheel parallel; the fitted ICR never enters the rover\n"
        "  strip |y| < 0.6 m (`tests/test_run.py`).\n"
        + _saturation(ctx)
        + '* Arrival over its lower bound ("Arrival and its lower bound") is in the table\'s\n'
        "  `arrival / bound` column, with the counts of timed, unreached and too-short events.\n"
        "  Several Table I gaps are shorter than the transitions, so many targets are\n"
        "  replaced before anyone arrives; `sequences/transitions.yaml` times them from rest.\n"
    )
