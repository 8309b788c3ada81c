"""Robustness: ``sm`` and ``to`` on plants that are not their model (noise free).

Three groups of plants, each run on both Table I sequences with seed 0:

* the seven plants the plant issue names, on the shipped six-wheel rover;
* the four plants of ``tests/test_imperfect_plants.py`` on the tests' 4- and 8-wheel
  rovers;
* a random sample of the same class: on each of the three rovers, plants that combine
  two of the five effects (slower acceleration or rate per wheel down to 0.8, a lag up
  to 0.1 s, a delay of one period, a backlash up to 0.0035 rad, an encoder step up to
  0.00035 rad), drawn from one seeded generator, so that the table is not tuned to the
  named cases.

A case meets the goal when its mean true-angle RMSE is <= 0.1°, its peak <= 0.5°, its
final error <= 0.5° and no healthy wheel is deactivated (README, "How sm and to cope").
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from . import ROOT, section
from .common import TABLE_I, md_table, table1_file

ROVERS = ROOT / "tests" / "rovers"
#: Thresholds of the goal: mean RMSE, peak RMSE, final error (degrees).
GOAL_DEG = (0.1, 0.5, 0.5)
RANDOM_SEED = 2026
RANDOM_PER_ROVER = 4
#: A wider sample of the same class, reported as counts and misses only.
WIDE_SEED = 7
WIDE_PER_ROVER = 20


def _plants():
    """(rover name, plant label, Plant keyword arguments) for every case."""
    issue = [
        ("max_accel_scale: 0.9", {"max_accel_scale": 0.9}),
        ("max_rate_scale: 0.9", {"max_rate_scale": 0.9}),
        ("max_accel_scale: [0.8, 1, 1, 1, 1, 0.8]", {"max_accel_scale": (0.8, 1, 1, 1, 1, 0.8)}),
        ("delay: 1", {"delay": 1}),
        ("lag: 0.1", {"lag": 0.1}),
        ("backlash: 0.0035", {"backlash": 0.0035}),
        ("quantization: 0.00035", {"quantization": 0.00035}),
    ]
    cases = [("exomars", label, kw) for label, kw in issue]
    cases += [
        (
            "four_wheel",
            "rate [1, 0.92, 1, 0.88], accel 0.85, lag 0.05",
            {"max_rate_scale": (1, 0.92, 1, 0.88), "max_accel_scale": 0.85, "lag": 0.05},
        ),
        (
            "four_wheel",
            "delay 1, backlash 0.003, quantization 0.0003",
            {"delay": 1, "backlash": 0.003, "quantization": 0.0003},
        ),
        (
            "eight_wheel",
            "accel [1, 1, 0.82, 1, 1, 1, 1, 0.85], lag 0.08",
            {"max_accel_scale": (1, 1, 0.82, 1, 1, 1, 1, 0.85), "lag": 0.08},
        ),
        ("eight_wheel", "delay 1, rate 0.9", {"delay": 1, "max_rate_scale": 0.9}),
    ]
    return cases + _random_plants(RANDOM_SEED, RANDOM_PER_ROVER)


def _random_plants(seed: int, per_rover: int) -> list:
    """``per_rover`` random plants on each of the three rovers, from one generator."""
    rng = np.random.default_rng(seed)
    return [
        (rover, *_random_plant(rng, wheels))
        for rover, wheels in (("exomars", 6), ("four_wheel", 4), ("eight_wheel", 8))
        for _ in range(per_rover)
    ]


def _random_plant(rng: np.random.Generator, wheels: int) -> tuple[str, dict]:
    """Two of the five effects, each at a size up to the issue's."""
    kinds = rng.choice(["accel", "rate", "lag", "delay", "backlash"], size=2, replace=False)
    kw, parts = {}, []
    for kind in kinds:
        if kind in ("accel", "rate"):
            scale = np.round(rng.uniform(0.8, 1.0, wheels), 2)
            kw[f"max_{kind}_scale"] = tuple(float(s) for s in scale)
            parts.append(f"{kind} [{', '.join(f'{s:g}' for s in scale)}]")
        elif kind == "lag":
            kw["lag"] = round(float(rng.uniform(0.02, 0.1)), 3)
            parts.append(f"lag {kw['lag']:g}")
        elif kind == "delay":
            kw["delay"] = 1
            parts.append("delay 1")
        else:
            kw["backlash"] = round(float(rng.uniform(0.0005, 0.0035)), 4)
            kw["quantization"] = round(float(rng.uniform(0.0001, 0.00035)), 5)
            parts.append(f"backlash {kw['backlash']:g}, quantization {kw['quantization']:g}")
    return ", ".join(parts), kw


def _one(case: tuple) -> dict:
    """Simulate one (rover, plant, controller, sequence) case; a picklable job."""
    from icrsync_cli.core.model import Plant
    from icrsync_cli.core.registry import make_controller
    from icrsync_cli.core.simulation import simulate
    from icrsync_cli.inputs.config import load_sequence

    rover_name, _, kw, controller, sequence = case
    override = None if rover_name == "exomars" else ROVERS / f"{rover_name}.yaml"
    seq, rover, _ = load_sequence(table1_file(sequence), rover_override=override)
    rover = replace(rover, plant=Plant(**kw))
    s = simulate(rover, seq, make_controller(controller, rover, seq.mode), np.random.default_rng(0))
    s = s.summary
    return {
        "mean": s["steering_rmse_deg"]["mean"],
        "peak": s["steering_rmse_deg"]["max"],
        "final": s["final_error_deg"],
        "deactivated": len(s["deactivations"]),
    }


def _meets(r: dict) -> bool:
    mean, peak, final = GOAL_DEG
    return r["mean"] <= mean and r["peak"] <= peak and r["final"] <= final and not r["deactivated"]


def _cell(r: dict) -> str:
    mark = "" if _meets(r) else " **miss**"
    deact = f", {r['deactivated']} off" if r["deactivated"] else ""
    return f"{r['mean']:.3f}° / {r['peak']:.3f}° / {r['final']:.3f}°{deact}{mark}"


_RESULTS: dict = {}


def _results(plants: list) -> dict:
    """Every case's figures, simulated once per invocation on two processes."""
    cases = [
        (rover, label, kw, controller, sequence)
        for rover, label, kw in plants
        for controller in ("sm", "to")
        for sequence in TABLE_I
        if (rover, label, controller, sequence) not in _RESULTS
    ]
    if cases:
        with ProcessPoolExecutor(max_workers=2) as pool:
            results = list(pool.map(_one, cases, chunksize=2))
        _RESULTS.update({c[:2] + c[3:]: r for c, r in zip(cases, results, strict=True)})
    return _RESULTS


def _table(plants: list | None = None) -> tuple[list[list[str]], dict, list[str]]:
    plants = _plants() if plants is None else plants
    by_case = _results(plants)
    rows, met, misses = [], {"sm": 0, "to": 0}, []
    for rover, label, _ in plants:
        for controller in ("sm", "to"):
            cells = [by_case[(rover, label, controller, q)] for q in TABLE_I]
            met[controller] += sum(_meets(r) for r in cells)
            misses += [
                f"`{controller}` on {rover}, {label}, {q} ({_cell(r).removesuffix(' **miss**')})"
                for q, r in zip(TABLE_I, cells, strict=True)
                if not _meets(r)
            ]
            rows.append([rover, label, controller, *(_cell(r) for r in cells)])
    return rows, met, misses


def _goal() -> str:
    return (
        f"mean <= {GOAL_DEG[0]}°, peak <= {GOAL_DEG[1]}°, final <= {GOAL_DEG[2]}° and no "
        "wheel deactivated"
    )


@section("robustness")
def build(ctx) -> str:
    rows, met, _ = _table()
    per = len(_plants()) * len(TABLE_I)
    head = ["rover", "plant", "controller", *(f"{q}: mean / peak / final" for q in TABLE_I)]
    return (
        f"No noise, seed 0; true-angle RMSE mean and peak and the final error, degrees. "
        f"The goal is {_goal()}; a cell that misses it is marked. The last "
        f"{3 * RANDOM_PER_ROVER} plants are drawn at random (seed {RANDOM_SEED}) from the "
        "same class: two of the effects at up to the sizes above. "
        f"`sm` meets the goal in {met['sm']} of {per} cases, `to` in {met['to']} of {per}.\n\n"
        + md_table(head, rows)
    )


@section("robustness_summary")
def summary(ctx) -> str:
    _, met, misses = _table()
    per = len(_plants()) * len(TABLE_I)
    text = (
        f"Measured without noise (seed 0, `scripts/make_results.py --only robustness`; "
        f'the table is in docs/results.md, "Robustness"): on {len(_plants())} plants, the '
        f"issue's seven, four on the tests' 4- and 8-wheel rovers and {3 * RANDOM_PER_ROVER} "
        f"drawn at random from the same class, each on both Table I sequences, `sm` meets "
        f"the goal ({_goal()}) in {met['sm']} of {per} cases and `to` in {met['to']} of {per}."
    )
    if misses:
        text += " The cases that miss it: " + "; ".join(misses) + "."
    wide = _random_plants(WIDE_SEED, WIDE_PER_ROVER)
    _, met, misses = _table(wide)
    per = len(wide) * len(TABLE_I)
    text += (
        f"\n\nOn a wider sample of the same class, {len(wide)} plants drawn the same way "
        f"(seed {WIDE_SEED}, {WIDE_PER_ROVER} on each rover), `sm` meets the goal in "
        f"{met['sm']} of {per} cases and `to` in {met['to']} of {per}."
    )
    if misses:
        text += " The cases that miss it: " + "; ".join(misses) + "."
    return text + "\n"
