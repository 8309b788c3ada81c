"""Interrupted runs, killed runs and reproducibility, with real subprocesses."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from icrsync_cli.report.plotting import FIGURES

EXE = [sys.executable, "-m", "icrsync_cli"]


def _long_sequence(tmp_path: Path, duration: float = 2000.0) -> Path:
    """A point-turn sequence long enough to be interrupted mid-run."""
    seq = tmp_path / "long.yaml"
    seq.write_text(
        "name: long\nmode: point_turn\n"
        f"duration: {duration}\n"
        "events:\n"
        "  - {t: 1, icr: [0.0, 0.0], speed: 0.0}\n"
        "  - {t: 10, icr: [1.0, 0.0], speed: 0.01}\n"
        "  - {t: 60, icr: [-1.0, 0.0], speed: -0.01}\n"
    )
    return seq


def _temp_files(out: Path) -> list[Path]:
    """The exclusive temporary files of a log being written to ``out``."""
    return sorted(out.parent.glob(f".{out.name}.*.part"))


def _start_and_wait_for_data(cmd, out: Path, min_bytes: int = 400_000):
    """Start ``cmd`` and wait until its temporary log beside ``out`` holds data; return
    the process and that temporary file."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        parts = _temp_files(out)
        if parts and parts[0].stat().st_size > min_bytes:
            return proc, parts[0]
        if proc.poll() is not None:
            pytest.fail(f"run ended before it could be interrupted: {proc.communicate()}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail("the run wrote no data in time")


def _indexed_messages(path: Path) -> dict[str, int]:
    """Count messages per topic through the summary index (fails if unfinished)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.id: c.topic for c in summary.channels.values()}
        return {topics[k]: v for k, v in summary.statistics.channel_message_counts.items()}


@pytest.mark.parametrize("signum,status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_stops_run_cleanly_with_a_finished_log(tmp_path, signum, status):
    """Ctrl-C or SIGTERM: exit 130/143, the log is finished, indexed and readable by
    the plain mcap reader, holds every completed period, and no .part is left."""
    out = tmp_path / "long.mcap"
    summary = tmp_path / "s.json"
    proc, part = _start_and_wait_for_data(
        [*EXE, "run", str(_long_sequence(tmp_path)), "--out", str(out), "--summary", str(summary)],
        out,
    )
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == status, stderr
    assert out.is_file() and not part.exists()
    counts = _indexed_messages(out)
    periods = counts["/steering/actual"]
    assert 10 < periods < 10000  # interrupted, not finished (2000 s = 10000 periods)
    assert counts["/steering/command"] == periods  # every completed period, whole
    s = json.loads(summary.read_text())
    assert s["interrupted"] is True and s["periods"] == periods
    assert "interrupted" in stderr


def test_sigkill_leaves_a_plottable_partial_log(tmp_path):
    """SIGKILL loses at most the last flush interval; `icrsync plot` reads the
    unfinished log by a linear scan, warns once, and draws what is there."""
    out = tmp_path / "long.mcap"
    proc, part = _start_and_wait_for_data(
        [*EXE, "run", str(_long_sequence(tmp_path)), "--out", str(out)],
        out,
        min_bytes=1_500_000,
    )
    proc.kill()
    proc.communicate(timeout=60)
    assert part.exists() and not out.exists()
    figures = tmp_path / "figs"
    plot = subprocess.run(
        [*EXE, "plot", str(part), "--out-dir", str(figures)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert plot.returncode == 0, plot.stderr
    warnings = [line for line in plot.stderr.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "truncated" in warnings[0]
    pngs = sorted(figures.glob("*.png"))
    assert len(pngs) == len(FIGURES)  # a point turn: every figure
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


def test_same_seed_gives_identical_bytes_and_rerun_confirms(tmp_path, point_turn_file):
    """Reproducibility: two runs with the same inputs and seed produce byte-identical
    MCAP files and summaries, and `icrsync rerun` re-creates the log from its
    metadata alone."""
    noisy = tmp_path / "noisy.yaml"
    rover_text = (point_turn_file.parent.parent / "configs" / "exomars.yaml").read_text()
    noisy.write_text(rover_text.replace("angle_noise: 0.0", "angle_noise: 0.0087"))
    logs, summaries = [], []
    for i in range(2):
        log = tmp_path / f"run{i}.mcap"
        summary = tmp_path / f"run{i}.json"
        proc = subprocess.run(
            [
                *EXE,
                "run",
                str(point_turn_file),
                "--rover",
                str(noisy),
                "--seed",
                "7",
                "--controller",
                "nm",
                "--out",
                str(log),
                "--summary",
                str(summary),
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        logs.append(log.read_bytes())
        summaries.append(summary.read_text())
    assert logs[0] == logs[1]
    assert summaries[0] == summaries[1]
    assert str(tmp_path).encode() not in logs[0]  # no absolute path inside
    rerun = subprocess.run(
        [*EXE, "rerun", str(tmp_path / "run0.mcap"), "--out", str(tmp_path / "again.mcap")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert "identical: yes" in rerun.stdout
    # A different seed gives a different log, so the comparison can fail.
    other = tmp_path / "other.mcap"
    subprocess.run(
        [
            *EXE,
            "run",
            str(point_turn_file),
            "--rover",
            str(noisy),
            "--seed",
            "8",
            "--controller",
            "nm",
            "--out",
            str(other),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    assert other.read_bytes() != logs[0]


def test_rerun_refuses_a_foreign_mcap(tmp_path):
    """A log without icrsync metadata is refused with one line and exit 2."""
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    proc = subprocess.run([*EXE, "rerun", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "foreign.mcap" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
