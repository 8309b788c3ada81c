"""The shipped example bag: made by its script, analysed as the README shows."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

from click.testing import CliRunner

from icrsync_cli.cli import main

ROOT = Path(__file__).resolve().parent.parent
BAG = ROOT / "icrsync_cli" / "examples" / "breadboard_bag"


def test_the_shipped_bag_is_what_the_script_makes(tmp_path):
    script = runpy.run_path(str(ROOT / "scripts" / "make_example_bag.py"))
    made = script["main"](tmp_path / BAG.name)
    for name in ("metadata.yaml", f"{BAG.name}.mcap"):
        assert (made / name).read_bytes() == (BAG / name).read_bytes(), name
    assert sum(p.stat().st_size for p in BAG.iterdir()) < 512 * 1024  # small enough to ship


def test_the_readme_workflow(tmp_path):
    out, summary = tmp_path / "a.mcap", tmp_path / "a.json"
    result = CliRunner().invoke(
        main,
        [
            "analyze",
            str(BAG),
            "--rover",
            str(ROOT / "configs" / "exomars.yaml"),
            "--out",
            str(out),
            "--summary",
            str(summary),
        ],
    )
    assert result.exit_code == 0, result.output + result.stderr
    s = json.loads(summary.read_text())
    # The wheels steer unsynchronized between targets and settle on each of them.
    assert s["steering_rmse_deg"]["max"] > 5.0
    assert 0.0 < s["time_above_0_5_deg_s"] < s["duration_s"]
    assert s["limits"]["max_rate_ratio"] <= 1.0 + 1e-9  # the script's wheels obey Ω_max
    assert s["joints"]["RR"] == "RR_steering_joint"
    figures = CliRunner().invoke(main, ["plot", str(out), "--out-dir", str(tmp_path / "f")])
    assert figures.exit_code == 0, figures.output + figures.stderr
