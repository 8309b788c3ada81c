"""Tracking in the loop: the EKF's consistency (NEES, NIS) over seeds, and sweeps of
``sm`` and ``to`` with and without the estimator, as means with 95% intervals.

Both sections are slow. ``tracking_sweeps`` keeps each sweep's rows in
``runs/results/sweeps/`` (the CSV ``icrsync sweep`` writes for the same plan) and
reuses a file that is there; delete the folder to run them again.
``ICRSYNC_MC_SEEDS`` sets the seeds of the consistency Monte Carlo (default 100).
"""

from __future__ import annotations

import csv
import dataclasses
import os

import numpy as np

from . import ROOT, section
from .common import NOISE, SEQUENCES, TABLE_I, md_table, mean_ci95

SWEEP_FILES = ("ackermann", "point_turn", "transitions_point_turn", "transitions_ackermann")
SWEEP_RUNS = 40
SWEEP_DIR = ROOT / "runs" / "results" / "sweeps"
NOISE_SCALES = (1, 2)
#: The tracking issue's per-run goals: mean true-angle RMSE and final error, degrees.
RMSE_GOAL_DEG = 0.05
FINAL_GOAL_DEG = 0.5


def _rover(name: str, scale: float):
    from icrsync_cli.core.model import SensorNoise
    from icrsync_cli.inputs.config import load_sequence

    sequence, rover, _ = load_sequence(SEQUENCES / f"{name}.yaml")
    noise = SensorNoise(scale * NOISE.angle_noise, scale * NOISE.rate_noise)
    return sequence, dataclasses.replace(rover, sensors=noise)


@section("tracking_consistency")
def consistency(ctx) -> str:
    from icrsync_cli.core.consistency import monte_carlo, run_consistency

    seeds = range(int(os.environ.get("ICRSYNC_MC_SEEDS", "100")))
    rows = []
    for name in TABLE_I:
        sequence, rover = _rover(name, 1)
        runs = [run_consistency(rover, sequence, "sm", np.random.default_rng(s)) for s in seeds]
        mc = monte_carlo(runs)
        nis, pos, full, gate = mc["nis"], mc["nees_position"], mc["nees"], mc["gate"]
        rate = mc["nees_rate_given_position"]
        rows.append(
            [
                name,
                str(mc["runs"]),
                f"{nis['pooled']:.4f} [{nis['pooled_band'][0]:.4f}, {nis['pooled_band'][1]:.4f}]",
                f"{nis['inside']:.0%}",
                f"{full['mean']:.2f} [{full['band'][0]:.2f}, {full['band'][1]:.2f}]",
                f"{full['inside']:.0%}",
                f"{pos['mean']:.2f} [{pos['band'][0]:.2f}, {pos['band'][1]:.2f}]",
                f"{rate['mean']:.4f} (≤ {rate['bound']:.2f})",
                f"{gate['alpha_0.01']:.4f} / {gate['alpha_0.001']:.5f} ({gate['windows']})",
            ]
        )
    head = [
        "sequence",
        "seeds",
        "NIS / dof, pooled [95% band]",
        "runs inside their NIS band",
        f"NEES of [q, q̇], {full['dof']} random dof [95% band]",
        "periods inside",
        "of which position, 2 dof [95% band]",
        "rate error beyond the position's (bound)",
        "gate exceedances at α = 0.01 / 0.001 (windows)",
    ]
    return (
        f"`sm` in the loop on the ideal plant (no process noise), sensor noise "
        f"{NOISE.angle_noise} rad / {NOISE.rate_noise} rad/s, seeds 0–{seeds.stop - 1}, "
        "every period after the first (`icrsync_cli.core.consistency`).\n\n" + md_table(head, rows)
    )


def _tag(name: str, controller: str, scale: int, estimator: bool) -> str:
    return f"{name}_{controller}_{'est' if estimator else 'noest'}_n{scale}"


def _sweep_rows(name: str, controller: str, scale: int, estimator: bool) -> list[dict]:
    path = SWEEP_DIR / f"{_tag(name, controller, scale, estimator)}.csv"
    if not path.exists():
        from icrsync_cli.sweep import SweepPlan, execute_sweep, write_rows

        sequence, rover = _rover(name, scale)
        options = {} if estimator else {"estimator": False}
        plan = SweepPlan(sequence, rover, [controller], SWEEP_RUNS, [], 0, options=options)
        SWEEP_DIR.mkdir(parents=True, exist_ok=True)
        workers = int(os.environ.get("ICRSYNC_SWEEP_WORKERS", "2"))
        write_rows(execute_sweep(plan, workers), path)
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _values(rows: list[dict], key: str) -> list[float]:
    return [float(r[key]) for r in rows if r.get(key) not in (None, "")]


def _ci(values: list[float], digits: int = 5) -> str:
    mean, half = mean_ci95(values)
    return f"{mean:.{digits}f}° ± {half:.{digits}f}°"


def available(name: str, controller: str, scale: int, estimator: bool) -> bool:
    return (SWEEP_DIR / f"{_tag(name, controller, scale, estimator)}.csv").exists()


def _cells():
    """Every (noise scale, sequence, controller) cell, ``sm`` first (it is cheaper)."""
    for controller in ("sm", "to"):
        for scale in NOISE_SCALES:
            for name in SWEEP_FILES:
                yield scale, name, controller


def _diffs(est: list[dict], plain: list[dict]) -> list[float]:
    """Per-seed RMSE mean, EKF minus ``--no-estimator``, degrees."""
    by_run = {r["run"]: float(r["rmse_mean_deg"]) for r in plain if r.get("rmse_mean_deg")}
    return [float(r["rmse_mean_deg"]) - by_run[r["run"]] for r in est if r["run"] in by_run]


def _paired(diff: list[float]) -> str:
    """Mean and 95% interval of the per-seed differences."""
    if not diff:
        return "–"
    # Scientific: with the rate-tracking fix the two differ by 1e-7° in some cells,
    # which a fixed five decimals would print as a signless zero.
    mean, half = mean_ci95(diff)
    return f"{mean:+.1e}° ± {half:.1e}°"


def _outside(cells: list[str]) -> str:
    """The issue's first two tests: every run's mean RMSE and final error."""
    if not cells:
        return (
            f"Every run has a mean RMSE of at most {RMSE_GOAL_DEG}° and a final error of at most "
            f"{FINAL_GOAL_DEG}°.\n"
        )
    return (
        f"Runs with a mean RMSE above {RMSE_GOAL_DEG}° or a final error above {FINAL_GOAL_DEG}°: "
        + "; ".join(cells)
        + ". Every other cell keeps every run within both.\n"
    )


def _verdict(higher: list[str], cells: int) -> str:
    """The issue's third test: the EKF's mean RMSE no higher than ``--no-estimator``."""
    if not higher:
        return (
            f"In all {cells} measured cells the EKF's mean RMSE is no higher than "
            "`--no-estimator`'s.\n"
        )
    return (
        f"In {cells - len(higher)} of {cells} measured cells the EKF's mean RMSE is no higher "
        "than `--no-estimator`'s; higher in " + "; ".join(higher) + ".\n"
    )


@section("tracking_sweeps")
def sweeps(ctx) -> str:
    # With ICRSYNC_SWEEPS_CACHED set, only the sweeps already in SWEEP_DIR are used;
    # a cell without one is listed as not run.
    cached = bool(os.environ.get("ICRSYNC_SWEEPS_CACHED"))
    rows, higher, paired, outside = [], [], 0, []
    for scale, name, controller in _cells():
        if cached and not available(name, controller, scale, True):
            rows.append([f"{scale}×", name, controller, "0", "not run", *["–"] * 5])
            continue
        est = _sweep_rows(name, controller, scale, True)
        rmse = _values(est, "rmse_mean_deg")
        final = _values(est, "final_error_deg")
        deact = sum(1 for v in _values(est, "deactivations_count") if v > 0)
        over = sum(v > RMSE_GOAL_DEG for v in rmse), sum(v > FINAL_GOAL_DEG for v in final)
        if any(over):
            outside.append(
                f"{scale}× {name} `{controller}`: {over[0]} run(s) above {RMSE_GOAL_DEG}° mean "
                f"RMSE, {over[1]} above {FINAL_GOAL_DEG}° final error"
            )
        plain, diff = "–", "–"
        if not cached or available(name, controller, scale, False):
            plain_rows = _sweep_rows(name, controller, scale, False)
            plain = _ci(_values(plain_rows, "rmse_mean_deg"))
            d = _diffs(est, plain_rows)
            diff, paired = _paired(d), paired + 1
            if d and mean_ci95(d)[0] > 0:
                zero = (
                    "its interval contains 0"
                    if mean_ci95(d)[1] >= mean_ci95(d)[0]
                    else "0 is outside its interval"
                )
                higher.append(f"{scale}× {name} `{controller}` (by {_paired(d)}; {zero})")
        rows.append(
            [
                f"{scale}×",
                name,
                controller,
                str(len(est)),
                _ci(rmse),
                plain,
                diff,
                str(deact),
                f"{max(rmse):.4f}°",
                f"{max(final):.3f}°",
            ]
        )
    rows.sort(key=lambda r: (r[0], SWEEP_FILES.index(r[1]), r[2]))
    head = [
        "noise",
        "sequence",
        "controller",
        "runs",
        "RMSE mean, EKF (mean ± 95% CI)",
        "RMSE mean, `--no-estimator`",
        "EKF − `--no-estimator`, same seeds",
        "runs with a deactivation",
        "largest run RMSE mean",
        "largest final error",
    ]
    return (
        f"`icrsync sweep SEQUENCE --runs {SWEEP_RUNS}` (seed 0) per controller, with and "
        f"without `--no-estimator`; noise 1× is {NOISE.angle_noise} rad / "
        f"{NOISE.rate_noise} rad/s (1 σ). RMSE of the *true* angles, degrees; the "
        "difference column pairs the runs of the same seed.\n\n"
        + md_table(head, rows)
        + "\n"
        + _verdict(higher, paired)
        + _outside(outside)
    )
