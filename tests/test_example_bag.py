"""The shipped example bag: made by its script, analysed as the README shows."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

from click.testing import CliRunner

from icrsync_cli.cli import main

ROOT = Path(__file__).resolve().parent.parent
BAG = ROOT / "icrsync_cli" / "examples" / "breadboard_bag"


def _messages(bag: Path) -> list[tuple]:
    """Every message of a rosbag2 directory, decoded by rosbags: (topic, type, log
    time ns, header stamp, joint names, positions, velocities, efforts)."""
    import numpy as np
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    out = []
    with Reader(bag) as reader:
        for c, t, raw in reader.messages():
            m = store.deserialize_cdr(raw, c.msgtype)
            stamp = (m.header.stamp.sec, m.header.stamp.nanosec)
            arrays = (np.asarray(m.position), np.asarray(m.velocity), np.asarray(m.effort))
            out.append((c.topic, c.msgtype, t, stamp, tuple(m.name), arrays))
    return out


def test_the_shipped_bag_is_what_the_script_makes(tmp_path):
    """The same metadata and messages: topics, types, times, stamps and joint names
    exactly, and the joint values to 1e-12 (rad, rad/s).

    Not the MCAP bytes: the script's sines and arctangents round differently by a
    few units in the last place with another numpy build or CPU (4.4e-16 rad seen),
    and the zstd chunks depend on the libzstd ``backports.zstd`` bundles. A change of
    the script's motion, noise or timing moves values by far more than 1e-12.
    """
    import numpy as np

    script = runpy.run_path(str(ROOT / "scripts" / "make_example_bag.py"))
    made = script["main"](tmp_path / BAG.name)
    assert (made / "metadata.yaml").read_bytes() == (BAG / "metadata.yaml").read_bytes()
    shipped, remade = _messages(BAG), _messages(made)
    assert len(shipped) == len(remade) > 1000
    for old, new in zip(shipped, remade, strict=True):
        assert new[:5] == old[:5]
        for a, b in zip(old[5], new[5], strict=True):
            np.testing.assert_allclose(b, a, rtol=0.0, atol=1e-12)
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
