"""The size of a default point-turn log, compressed and not, and its reproducibility."""

from __future__ import annotations

import subprocess
import sys

from mcap.reader import make_reader

from . import ROOT, section


def _sizes(path) -> tuple[int, int]:
    """(bytes on disk, bytes before chunk compression)."""
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    written = path.stat().st_size
    return written, written + sum(c.uncompressed_size - c.compressed_size for c in chunks)


@section("logsize", cost="slow")
def build(ctx) -> str:
    logs = []
    for k in range(2):
        out = ctx.log_dir / f"logsize_{k}.mcap"
        cmd = [sys.executable, "-m", "icrsync_cli", "run", "sequences/point_turn.yaml"]
        subprocess.run([*cmd, "--out", str(out)], cwd=ROOT, check=True, capture_output=True)
        logs.append(out)
    same = logs[0].read_bytes() == logs[1].read_bytes()
    written, plain = _sizes(logs[0])
    return (
        "A default point-turn log (`icrsync run sequences/point_turn.yaml`, 170 s at 5 Hz, "
        f"its two input files attached) is {written / 1e6:.2f} MB on disk: "
        f"{plain / 1e6:.2f} MB of JSON records in zstd-compressed chunks. Two runs wrote "
        f"{'byte-identical files' if same else 'DIFFERENT bytes'}.\n"
    )
