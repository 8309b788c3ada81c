"""Where ``to``'s gap to the minimum-time transition T* went: its margins, measured."""

from __future__ import annotations

import statistics

from icrsync_cli.report.optimum_table import load_table, sequence_optimum
from icrsync_cli.report.reporting import optimum_ratios

from . import section
from .common import SEQUENCES

#: The margins ``to`` kept before it adapted them (fractions of Omega_max and A_max).
OLD_MARGINS = {"rate_margin": 0.05, "accel_margin": 0.1, "adapt_error": None}


def _ratios(ctx, options: dict | None) -> list[float]:
    """arrival / T* of every transition of the suite that starts at rest."""
    table = load_table()
    out = []
    for path in sorted(SEQUENCES.glob("transitions_*.yaml")):
        run = ctx.run(path, "to", options=options)
        out += optimum_ratios(run.summary, sequence_optimum(table, run.rover, run.sequence))
    return out


def _line(label: str, ratios: list[float]) -> str:
    within = sum(r <= 1.02 for r in ratios)
    return (
        f"{label}: arrival / T* mean {statistics.fmean(ratios):.3f}, max {max(ratios):.3f}, "
        f"{within} of {len(ratios)} transitions within 1.02"
    )


@section("to_optimum")
def build(ctx) -> str:
    now = _ratios(ctx, None)
    old = _ratios(ctx, OLD_MARGINS)
    return (
        "No noise, seed 0, `sequences/transitions.yaml` on the shipped rover, T* from "
        "docs/optimum.md. "
        + _line("`to` as shipped (0.5% / 2% margins, adapted when the plant lags)", now)
        + "; "
        + _line("the same `to` with the fixed 5% / 10% margins it kept before", old)
        + ".\n"
    )
