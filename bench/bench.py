"""Benchmarks of the controllers, the EKF, one CLI run and sweep throughput.

Usage::

    python bench/bench.py [--quick] [--out runs/bench/results.json]

Prints a table and writes the figures as JSON. Every figure is a median of
``time.perf_counter`` intervals; see bench/README.md for what each one measures.
Nothing here asserts on time.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from icrsync_cli import __version__, sweep
from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.control_types import Measurement
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs import config
from icrsync_cli.logs.recording import rover_to_dict

ROOT = Path(__file__).resolve().parent.parent
POINT_TURN = ROOT / "sequences" / "point_turn.yaml"

#: Simulated time driven before timing single steps: 10 s into the 1 m ICR step of
#: the point-turn sequence (t = 10 s), whose lower bound is 13.7 s, so every wheel
#: is moving and the speed limits are active.
DRIVE_S = 20.0
#: Angle and rate noise assumed by the EKF (0.5 deg and 0.5 deg/s, 1 sigma).
EKF_ANGLE_STD = math.radians(0.5)
EKF_RATE_STD = math.radians(0.5)


# ---------------------------------------------------------------------------------------
# Inputs


def twelve_wheel_rover() -> config.Rover:
    """Two rows of 6 wheels at x in linspace(-0.9, 0.9, 6), y = +-0.6, ExoMars limits."""
    d = rover_to_dict(config.default_rover())
    d["name"] = "twelve-wheel"
    xs = np.linspace(-0.9, 0.9, 6)
    d["wheels"] = [
        {"name": f"{side}{k}", "x": float(x), "y": y}
        for side, y in (("L", 0.6), ("R", -0.6))
        for k, x in enumerate(xs)
    ]
    return config.rover_from_dict(d, "<bench twelve-wheel>")


def point_turn_for(rover: config.Rover) -> config.Sequence:
    """The shipped point-turn sequence, validated against ``rover``."""
    data = yaml.safe_load(POINT_TURN.read_text(encoding="utf-8"))
    data.pop("rover", None)
    return config.sequence_from_dict(data, str(POINT_TURN), rover)


# ---------------------------------------------------------------------------------------
# Timing helpers


def _stats_us(samples: list[float]) -> dict:
    us = np.asarray(samples) * 1e6
    return {
        "median_us": float(np.median(us)),
        "p10_us": float(np.percentile(us, 10)),
        "p90_us": float(np.percentile(us, 90)),
        "repeats": len(samples),
    }


def _time_on_copies(obj, call, repeats: int, warmup: int) -> list[float]:
    """Time ``call(copy)`` once on each of ``repeats`` deep copies of ``obj``.

    Every timed call starts from the same state; the copies are made before timing.
    """
    for c in [copy.deepcopy(obj) for _ in range(warmup)]:
        call(c)
    copies = [copy.deepcopy(obj) for _ in range(repeats)]
    out = []
    clock = time.perf_counter
    for c in copies:
        t0 = clock()
        call(c)
        out.append(clock() - t0)
    return out


def _mid_transition(rover, sequence, name: str, **options):
    """A controller driven for DRIVE_S s, and the measurement of the next period."""
    seq = dataclasses.replace(sequence, duration=DRIVE_S)
    ctrl = make_controller(name, rover, seq.mode, **options)
    result = simulate(rover, seq, ctrl, np.random.default_rng(0), keep_records=True)
    rec = result.records[-1]
    meas = Measurement(rec.t_end, rec.actual_angle.copy(), rec.actual_rate.copy())
    return ctrl, meas, rec


def bench_steps(rover, sequence, repeats: int, warmup: int) -> dict:
    """Median µs of one sm step, one EKF predict+update, and one nm step."""
    out: dict = {"wheels": rover.n_wheels}
    sm, meas, rec = _mid_transition(rover, sequence, "sm")
    out["sm_step"] = _stats_us(_time_on_copies(sm, lambda c: c.step(meas), repeats, warmup))
    # SM runs its own IcrEKF (tracking.IcrTracker) inside step (SMOptions.estimator).
    builtin = getattr(sm, "tracker", None) is not None
    out["sm_step"]["includes_builtin_ekf"] = builtin
    if dataclasses.is_dataclass(getattr(sm, "options", None)):
        out["sm_options"] = dataclasses.asdict(sm.options)
        names = {f.name for f in dataclasses.fields(sm.options)}
        if builtin and "estimator" in names:
            plain = {"estimator": False}
            if "fault_detection" in names:
                plain["fault_detection"] = False
            sm0, meas0, _ = _mid_transition(rover, sequence, "sm", **plain)
            out["sm_step_no_estimator"] = _stats_us(
                _time_on_copies(sm0, lambda c: c.step(meas0), repeats, warmup)
            )

    estimation = __import__("icrsync_cli.core.estimation", fromlist=["IcrEKF"])
    if hasattr(estimation, "IcrEKF"):
        chart = kin.chart_for_mode(sequence.mode)
        T = rover.controller.T
        ekf = estimation.IcrEKF(
            rover.positions,
            chart,
            T,
            EKF_ANGLE_STD**2,
            EKF_RATE_STD**2,
            estimation.default_process_noise(chart, T),
        )
        ekf.initialize(rec.actual_angle, rec.actual_rate, near=sm.state.q)
        plan = copy.deepcopy(sm).step(meas).plan
        x_pred = np.concatenate([plan.q, plan.qdot])
        z = np.concatenate([rec.actual_angle, rec.actual_rate])

        def ekf_cycle(f):
            f.predict(x_pred)
            f.update(z)

        out["ekf_predict_update"] = _stats_us(_time_on_copies(ekf, ekf_cycle, repeats, warmup))
        # One control period with estimation: SM's own step if it already runs the
        # EKF, else SM's step plus a separate predict+update.
        out["sm_plus_ekf_median_us"] = out["sm_step"]["median_us"] + (
            0.0 if builtin else out["ekf_predict_update"]["median_us"]
        )

    nm, meas_nm, _ = _mid_transition(rover, sequence, "nm")
    out["nm_step"] = _stats_us(_time_on_copies(nm, lambda c: c.step(meas_nm), repeats, warmup))
    return out


def _icrsync_command() -> list[str]:
    script = Path(sys.executable).with_name("icrsync")
    if script.exists():
        return [str(script)]
    found = shutil.which("icrsync")
    return [found] if found else [sys.executable, "-m", "icrsync_cli"]


def bench_cli_run(repeats: int) -> dict:
    """Median wall seconds of ``icrsync run sequences/point_turn.yaml --out <tmp>``."""
    cmd = _icrsync_command()
    times = []
    with tempfile.TemporaryDirectory(prefix="icrsync-bench-") as tmp:
        for k in range(repeats):
            out = Path(tmp) / f"run{k}.mcap"
            argv = [*cmd, "run", str(POINT_TURN.relative_to(ROOT)), "--out", str(out)]
            t0 = time.perf_counter()
            subprocess.run(argv, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
            times.append(time.perf_counter() - t0)
            log_bytes = out.stat().st_size
    return {
        "command": " ".join([Path(cmd[0]).name, *cmd[1:], "run", "sequences/point_turn.yaml"])
        + " --out <tmp>",
        "median_s": statistics.median(times),
        "min_s": min(times),
        "repeats": repeats,
        "log_bytes": log_bytes,
    }


def bench_sweep(runs: int) -> dict:
    """Sweep throughput (simulations per second) with 1 and 2 local workers."""
    sequence, rover, _ = config.load_sequence(POINT_TURN)
    varies = [sweep.parse_vary("sensors.angle_noise=0:0.005")]
    tasks = sweep.plan_sweep(sequence, rover, ["sm", "nm"], runs, varies, seed=0)
    result: dict = {
        "sequence": f"{POINT_TURN.relative_to(ROOT)} ({sequence.duration:g} s)",
        "tasks": len(tasks),
        "controllers": ["sm", "nm"],
        "logs": False,
    }
    rows = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        rows[workers] = sweep.execute_sweep(tasks, workers=workers)
        wall = time.perf_counter() - t0
        result[f"workers_{workers}"] = {"wall_s": wall, "runs_per_s": len(tasks) / wall}
    result["speedup_2_vs_1"] = result["workers_2"]["runs_per_s"] / result["workers_1"]["runs_per_s"]
    result["rows_identical"] = json.dumps(rows[1], sort_keys=True) == json.dumps(
        rows[2], sort_keys=True
    )
    return result


# ---------------------------------------------------------------------------------------
# Report


def machine() -> dict:
    info = {
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "numpy": np.__version__,
        "icrsync": __version__,
    }
    if hasattr(os, "sched_getaffinity"):
        info["cpus_usable"] = len(os.sched_getaffinity(0))
    info["load_average_start"] = _load()
    return info


def _load() -> list[float] | None:
    """1, 5 and 15 minute load averages: other processes sharing the CPUs skew timings."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


#: The committed measurement (``--out bench/results.json``): the "last" column.
LAST = ROOT / "bench" / "results.json"

#: What the table says where issue 16's batch engine would be measured.
NO_BATCH = (
    "no batch engine: a sweep runs one simulation per task (R = 1); "
    "runs/s at R = 100, 1,000 and 10,000 are not measured"
)


def _last_figures(path: Path = LAST) -> dict[str, str]:
    """The committed figures by table label (empty when there is no readable file)."""
    try:
        return {label: value for label, value, _ in _rows(json.loads(path.read_text("utf-8")))}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _rows(results: dict) -> list[tuple[str, str, str]]:
    """The table's rows: label, median, p10."""
    rows = []

    def add(label: str, value: str, low: str = "") -> None:
        rows.append((label, value, low))

    def us(d: dict) -> tuple[str, str]:
        return f"{d['median_us']:.1f} µs", f"{d['p10_us']:.1f}"

    for key in ("six_wheels", "twelve_wheels"):
        r = results["steps"][key]
        n = r["wheels"]
        builtin = r["sm_step"].get("includes_builtin_ekf")
        add(f"sm step{' (built-in EKF)' if builtin else ''}, {n} wheels", *us(r["sm_step"]))
        if "sm_step_no_estimator" in r:
            add(f"sm step, estimator off, {n} wheels", *us(r["sm_step_no_estimator"]))
        if "ekf_predict_update" in r:
            add(f"EKF predict+update alone, {n} wheels", *us(r["ekf_predict_update"]))
            if not builtin:
                add(f"sm step + EKF, {n} wheels", f"{r['sm_plus_ekf_median_us']:.1f} µs")
        add(f"nm step, {n} wheels", *us(r["nm_step"]))
    c = results["cli_run"]
    add("icrsync run point_turn (wall)", f"{c['median_s']:.2f} s")
    s = results["sweep"]
    for w in (1, 2):
        add(
            f"sweep, runs of 170 s, workers={w}",
            f"{s[f'workers_{w}']['runs_per_s']:.3f} runs/s",
        )
    add("sweep speedup, 2 workers vs 1", f"{s['speedup_2_vs_1']:.2f}x")
    return rows


def table(results: dict, last: dict[str, str] | None = None) -> str:
    """The figures, each beside the committed one (``last``, by label) where known."""
    last = _last_figures() if last is None else last
    lines = [f"{'benchmark':<46} {'median':>14} {'p10':>10} {'last':>14}"]
    for label, value, low in _rows(results):
        lines.append(f"{label:<46} {value:>14} {low:>10} {last.get(label, ''):>14}")
    lines.append(NO_BATCH)
    m = results["machine"]
    lines.append(
        f"machine: {m['cpu_count']} CPUs ({m.get('cpus_usable', '?')} usable), "
        f"Python {m['python']}, numpy {m['numpy']}, {m['platform']}"
    )
    lines.append(
        f"load average (1, 5, 15 min): {m['load_average_start']} at start, "
        f"{results['load_average_end']} at end"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer CLI runs and sweep runs")
    parser.add_argument(
        "--out",
        type=Path,
        # runs/ is untracked: a measurement never overwrites the committed bench/results.json.
        default=ROOT / "runs" / "bench" / "results.json",
        help="JSON output file [default: runs/bench/results.json]",
    )
    args = parser.parse_args(argv)

    repeats, warmup = 2000, 100
    cli_repeats = 2 if args.quick else 5
    sweep_runs = 2 if args.quick else 4  # x 2 controllers

    six = config.default_rover()
    twelve = twelve_wheel_rover()
    results = {
        "quick": args.quick,
        "machine": machine(),
        "steps": {
            "drive_s": DRIVE_S,
            "six_wheels": bench_steps(six, point_turn_for(six), repeats, warmup),
            "twelve_wheels": bench_steps(twelve, point_turn_for(twelve), repeats, warmup),
        },
        "cli_run": bench_cli_run(cli_repeats),
        "sweep": bench_sweep(sweep_runs),
    }
    results["load_average_end"] = _load()
    results["batch_engine"] = NO_BATCH
    print(table(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    part = args.out.with_name(args.out.name + ".part")
    part.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(part, args.out)
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
