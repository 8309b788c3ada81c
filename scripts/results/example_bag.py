"""`icrsync analyze` on the shipped example bag (scripts/make_example_bag.py)."""

from __future__ import annotations

from icrsync_cli.analyze import AnalyzeRequest, run_analysis
from icrsync_cli.inputs.config import load_rover
from icrsync_cli.report.reporting import analysis_table

from . import ROOT, section

BAG = ROOT / "icrsync_cli" / "examples" / "breadboard_bag"


@section("example_bag", cost="fast")
def build(ctx) -> str:
    rover = load_rover(ROOT / "configs" / "exomars.yaml")
    summary = run_analysis(AnalyzeRequest(BAG, rover))
    summary["bag"] = BAG.relative_to(ROOT).as_posix()  # not this machine's path
    return "```text\n" + analysis_table(summary) + "\n```\n"
