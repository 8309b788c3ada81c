"""Which controller for what: sm, nm, to and ss side by side (issue 17)."""

from __future__ import annotations

import statistics

from icrsync_cli.inputs.config import load_sequence
from icrsync_cli.report.optimum_table import load_table, sequence_optimum
from icrsync_cli.report.reporting import arrival_ratios, optimum_ratios, unreached

from . import section
from .common import SEQUENCES, dash, md_table

FILES = ("point_turn.yaml", "ackermann.yaml", "transitions_point_turn.yaml",
         "transitions_ackermann.yaml")  # fmt: skip
CONTROLLERS = ("sm", "nm", "to", "ss")


def _row(run, optimum) -> list[str]:
    s = run.summary
    ratios = arrival_ratios(s)
    t_star = optimum_ratios(s, optimum)
    lost = s["distance_lost_m"]
    commanded = s["distance_commanded_m"]
    return [
        run.sequence.name,
        run.summary["controller"],
        f"{dash(statistics.fmean(ratios) if ratios else None, '.2f')} "
        f"({len(ratios)} of {len(ratios) + unreached(s)})",
        (
            f"{statistics.fmean(t_star):.3f} (max {max(t_star):.3f}, {len(t_star)})"
            if t_star
            else "–"
        ),
        f"{lost:.3f} m ({100 * lost / commanded:.0f} %)" if commanded > 0 else f"{lost:.3f} m",
        f"{s['lateral_force_n']['mean']:.3f} N",
        f"{s['steering_rmse_deg']['mean']:.4f}°",
        f"{s['steering_rmse_rolling_deg']:.4f}°",
        str(s["commands_saturated"]),
    ]


@section("choice")
def build(ctx) -> str:
    table = load_table()
    rows = []
    for name in FILES:
        path = SEQUENCES / name
        seq, rover, _ = load_sequence(path)
        optimum = sequence_optimum(table, rover, seq)
        for ctrl in CONTROLLERS:
            rows.append(_row(ctx.run(path, ctrl), optimum))
    head = [
        "sequence", "controller", "arrival / bound (settled)", "arrival / T* (max, n)",
        "distance lost (of commanded)", "lateral force*", "RMSE mean", "RMSE while rolling",
        "clipped",
    ]  # fmt: skip
    return (
        "Seed 0, no sensor noise, the shipped rover "
        "(`icrsync compare sm nm to ss --sequence FILE` for each of "
        + ", ".join(f"`sequences/{f}`" for f in FILES)
        + "). Arrival / T*: over the minimum-time synchronized transition at the same "
        "arrival criterion (docs/optimum.md), for transitions that start at rest. "
        "Distance lost: the rover centre's path at the commanded speed minus the path it "
        "covered. RMSE while rolling: over the periods in which some wheel drives.\n\n"
        + md_table(head, rows)
        + "\n\\* contact model (docs/theory.md, contact model), not a measurement.\n"
    )
