"""Solve the minimum-time synchronized transition T* of every transition of a suite.

Usage (needs the optional extra: ``pip install 'icrsync[optimum]'``)::

    PYTHONPATH=$PWD python scripts/optimum.py                      # shipped rover, suite
    PYTHONPATH=$PWD python scripts/optimum.py --rover configs/four_wheel.yaml --no-markdown

Every transition (consecutive events with different ICRs) is solved from rest to rest
by ``icrsync_cli.optimum.solve_transition``, one solve after another, and stored in
``docs/optimum.json`` under the rover's geometry hash; a transition already there with
the same options is not solved again (``--force`` re-solves). For the shipped rover
the script also writes ``docs/optimum.md``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from icrsync_cli.core import kinematics as kin
from icrsync_cli.inputs.config import load_sequence, load_suite
from icrsync_cli.optimum import OptimumOptions, per_wheel_bound, solve_transition
from icrsync_cli.report.optimum_table import TABLE_FORMAT, rover_key, transition_id

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / ".cache" / "optimum"

#: The reference figures of issue 17 (an independent solve: IPOPT, 600 nodes).
REFERENCE = {
    "point_turn": {"min": 1.09, "max": 1.54, "mean": 1.29},
    "ackermann": {"min": 1.00, "max": 1.36, "mean": 1.14},
}


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _transitions(suite: Path, rover_path: Path | None):
    """The rover and every transition of the suite, in order (repeats included)."""
    expanded = load_suite(suite) or [suite]
    rover = None
    out = []
    for path in expanded:
        seq, rover, _ = load_sequence(path, rover_override=rover_path)
        for prev, ev in zip(seq.events, seq.events[1:], strict=False):
            if prev.icr != ev.icr:
                out.append((seq.mode, prev.icr, ev.icr))
    return rover, out


def _solve(rover, mode, icr_from, icr_to, options: OptimumOptions, keep: Path) -> dict:
    chart = kin.chart_for_mode(mode)
    P = rover.positions
    q0 = kin.q_from_n(kin.icr_to_n(icr_from), chart)
    q1 = kin.q_from_n(kin.icr_to_n(icr_to), chart, near=q0)
    start = time.perf_counter()
    best, tried = solve_transition(P, rover.steering, chart, q0, q1, options)
    row = {
        "mode": mode,
        "from": [_json_coord(c) for c in icr_from],
        "to": [_json_coord(c) for c in icr_to],
        "bound_s": per_wheel_bound(P, rover.steering, chart, q0, q1),
        "nodes": options.nodes,
        "rate_fraction": options.rate_fraction,
        "accel_fraction": options.accel_fraction,
        "solve_s": time.perf_counter() - start,
        "tried": {
            s.initial: {
                "status": s.status,
                "t_s": s.total_time,
                "rate_ratio": s.check.rate_ratio,
                "accel_ratio": s.check.accel_ratio,
                "problem": s.check.problem,
            }
            for s in tried
        },
    }
    if best is not None:
        # The solution itself, for later analysis (not committed: .cache/ is ignored).
        keep.parent.mkdir(parents=True, exist_ok=True)
        np.savez(keep, T=best.total_time, q=best.q, qdot=best.qdot, qddot=best.qddot)
        row["solution_file"] = str(keep.relative_to(ROOT))
        row.update(
            t_star_s=best.total_time,
            t_star_arrival_s=best.check.arrival_s,
            t_star_within_s=best.check.within_s,
            initial=best.initial,
            rate_ratio=best.check.rate_ratio,
            accel_ratio=best.check.accel_ratio,
        )
    return row


def _json_coord(c: float):
    return "inf" if c == math.inf else "-inf" if c == -math.inf else c


def _text_icr(coords) -> str:
    return (
        "("
        + ", ".join("∞" if c == "inf" else "-∞" if c == "-inf" else f"{c:g}" for c in coords)
        + ")"
    )


def _load(path: Path) -> dict:
    if path.exists():
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") == TABLE_FORMAT:
            return data
    return {"format": TABLE_FORMAT, "arrival_angle_deg": 0.5, "rovers": {}}


def _table_rows(rows: list[dict]) -> list[str]:
    lines = [
        "| mode | transition | per-wheel bound s | T* s | T* / bound | T* within 0.5° s "
        "| T* at arrival s | won from | peak rate, accel / limit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mode']} | {_text_icr(r['from'])} → {_text_icr(r['to'])} "
            f"| {r['bound_s']:.2f} | {r['t_star_s']:.2f} | {r['t_star_s'] / r['bound_s']:.3f} "
            f"| {r['t_star_within_s']:.2f} | {r['t_star_arrival_s']:.2f} "
            f"| {r['initial']} | {r['rate_ratio']:.4f}, {r['accel_ratio']:.4f} |"
        )
    return lines


def _reference_rows(rows: list[dict]) -> list[str]:
    lines = [
        "| mode | T* / bound: min | max | mean | reference: min | max | mean |",
        "|---|---|---|---|---|---|---|",
    ]
    for mode, ref in REFERENCE.items():
        ratios = [r["t_star_s"] / r["bound_s"] for r in rows if r["mode"] == mode]
        if ratios:
            lines.append(
                f"| {mode} | {min(ratios):.3f} | {max(ratios):.3f} "
                f"| {statistics.fmean(ratios):.3f} "
                f"| {ref['min']:.2f} | {ref['max']:.2f} | {ref['mean']:.2f} |"
            )
    return lines


def _markdown(rows: list[dict], rover_name: str, key: str) -> str:
    nodes = rows[0]["nodes"] if rows else 0
    text = TEMPLATE.format(
        rover=rover_name,
        key=key,
        nodes=nodes,
        table="\n".join(_table_rows(list({r["id"]: r for r in rows}.values()))),
        reference="\n".join(_reference_rows(rows)),
    )
    return text


TEMPLATE = (ROOT / "scripts" / "optimum_template.md").read_text(encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", type=Path, default=ROOT / "sequences" / "transitions.yaml")
    ap.add_argument("--rover", type=Path, default=None, help="rover file for every sequence")
    ap.add_argument("--nodes", type=int, default=600)
    ap.add_argument("--table", type=Path, default=ROOT / "docs" / "optimum.json")
    ap.add_argument("--markdown", type=Path, default=ROOT / "docs" / "optimum.md")
    ap.add_argument("--no-markdown", action="store_true")
    ap.add_argument("--force", action="store_true", help="re-solve cached transitions")
    args = ap.parse_args(argv)

    rover, transitions = _transitions(args.suite, args.rover)
    key = rover_key(rover)
    data = _load(args.table)
    entry = data["rovers"].setdefault(key, {"name": rover.name, "transitions": {}})
    entry["name"] = rover.name
    entry["positions"] = rover.positions.tolist()
    entry["steering"] = [rover.steering.max_rate, rover.steering.max_accel]
    runs = [("transitions", OptimumOptions(nodes=args.nodes))]
    solved = False
    for table_name, options in runs:
        store = entry.setdefault(table_name, {})
        for mode, a, b in dict.fromkeys(transitions):
            tid = transition_id(mode, a, b)
            old = store.get(tid)
            same = old and old.get("nodes") == options.nodes and "t_star_within_s" in old
            if same and not args.force:
                continue
            name = hashlib.sha256(tid.encode()).hexdigest()[:12]
            row = _solve(rover, mode, a, b, options, CACHE / key / f"{table_name}-{name}.npz")
            store[tid] = row
            solved = True
            print(
                f"{table_name} {tid}: bound {row['bound_s']:.2f} s, "
                f"T* {row.get('t_star_s', math.nan):.3f} s, at arrival "
                f"{row.get('t_star_arrival_s', math.nan):.3f} s ({row['solve_s']:.0f} s)",
                flush=True,
            )
            _write_atomic(args.table, json.dumps(data, indent=1, sort_keys=True) + "\n")
    if solved:
        _write_atomic(args.table, json.dumps(data, indent=1, sort_keys=True) + "\n")
    rows = []
    for mode, a, b in transitions:
        tid = transition_id(mode, a, b)
        row = entry["transitions"].get(tid)
        if row and "t_star_s" in row:
            rows.append({**row, "id": tid})
        else:
            print(f"no verified optimum for {tid}", file=sys.stderr)
    if not args.no_markdown:
        _write_atomic(args.markdown, _markdown(rows, rover.name, key))
    return 0 if len(rows) == len(transitions) else 1


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
