"""A rounding-level change to a run moves sm's and to's figures by a rounding-level amount.

The first version's loop through the EKF was chaotic: scaling the sensor noise by
``1 + 1e-12`` changed ``sm``'s clipped count from 64 to 59 and the order of its
deactivations, so its exact figures said nothing about another BLAS, CPU or numpy
(tracking issue). Here the same scaling, under the README's noise, must leave every
count, label and event of a run's summary as it was and move each number by at most
``TOLERANCE`` of itself: a factor of 100 below the four significant digits the
tables print, so a figure that passes reads the same on any machine.

The naive method fails that test: its command is normalised by the largest angle
error, so near a target it dithers on the noise and a rounding-level change grows to
a visible one. Its per-seed figures under noise are therefore not portable, and only
its distributions over seeds are (README, "Tracking under noise and wheel faults").
The nm case also shows that the comparison can fail.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from icrsync_cli.core.model import SensorNoise
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import load_sequence

ROOT = Path(__file__).resolve().parent.parent
ROVERS = Path(__file__).resolve().parent / "rovers"

#: The README's sensor noise: 0.0087 rad and 0.005 rad/s, 1 sigma.
README_NOISE = SensorNoise(angle_noise=0.0087, rate_noise=0.005)

#: The relative perturbation of the noise: a few ulps of each noise draw.
PERTURBATION = 1e-12

#: Largest relative change allowed in a figure: 100 times below 4 significant digits.
TOLERANCE = 1e-6


def _flat(value, path: str = ""):
    """(path, leaf) pairs of a summary's nested dicts and lists."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _flat(item, f"{path}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _flat(item, f"{path}[{i}]")
    else:
        yield path, value


def _largest_change(a: dict, b: dict) -> tuple[float, str]:
    """The largest relative change between two summaries, and where (inf: not a number).

    Numbers whose size is under ``TOLERANCE`` in their own unit (a rounding-level RMSE
    of an ideal run, 1e-15°) are compared absolutely, as changes of at most
    ``TOLERANCE**2``.
    """
    fa, fb = dict(_flat(a)), dict(_flat(b))
    worst, where = 0.0, ""
    if fa.keys() != fb.keys():
        return math.inf, f"fields {sorted(fa.keys() ^ fb.keys())[:3]}"
    for key, x in fa.items():
        y = fb[key]
        numbers = all(isinstance(v, float) for v in (x, y))
        if not numbers:
            if x != y:  # counts, labels, None (an unreached event) must not move at all
                return math.inf, f"{key}: {x!r} -> {y!r}"
            continue
        if x == y or (math.isnan(x) and math.isnan(y)):
            continue
        change = abs(x - y) / max(abs(x), abs(y), TOLERANCE)
        if change > worst:
            worst, where = change, f"{key}: {x!r} -> {y!r}"
    return worst, where


def _pair(controller: str, sequence: str, rover_file: Path | None, seed: int):
    """Summaries of one run under the README noise and under that noise scaled."""
    seq, rover, _ = load_sequence(ROOT / "sequences" / sequence, rover_override=rover_file)
    scaled = SensorNoise(
        README_NOISE.angle_noise * (1.0 + PERTURBATION),
        README_NOISE.rate_noise * (1.0 + PERTURBATION),
    )
    out = []
    for noise in (README_NOISE, scaled):
        noisy = replace(rover, sensors=noise)
        ctrl = make_controller(controller, noisy, seq.mode)
        out.append(simulate(noisy, seq, ctrl, np.random.default_rng(seed)).summary)
    return out


@pytest.mark.parametrize(
    ("controller", "sequence", "rover_file"),
    [
        ("sm", "point_turn.yaml", None),
        ("sm", "ackermann.yaml", ROVERS / "four_wheel.yaml"),
        ("to", "point_turn.yaml", None),
    ],
    ids=["sm-point_turn", "sm-ackermann-four_wheel", "to-point_turn"],
)
def test_a_rounding_level_change_moves_no_figure_visibly(controller, sequence, rover_file):
    base, perturbed = _pair(controller, sequence, rover_file, seed=0)
    assert base != perturbed  # the perturbation reached the run
    change, where = _largest_change(base, perturbed)
    assert change <= TOLERANCE, where


def test_the_naive_method_is_sensitive_at_rounding_level_under_noise():
    """The comparison can fail: nm's per-seed figures move visibly (see the docstring)."""
    base, perturbed = _pair("nm", "point_turn.yaml", None, seed=0)
    change, where = _largest_change(base, perturbed)
    assert change > TOLERANCE, where
