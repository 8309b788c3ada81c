"""The ICR filter is consistent in the closed loop: NEES and NIS over seeds.

A reduced Monte Carlo of the one ``scripts/make_results.py`` runs for
``docs/results.md`` ("Tracking in the loop"): the same statistics on a 40 s slice of
each Table I sequence, five seeds per mode, on the ideal plant with the README's
sensor noise; every band is the one for five seeds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from icrsync_cli.core.consistency import IDEAL_PLANT_DOF, monte_carlo, run_consistency
from icrsync_cli.core.estimation import chi2_band
from icrsync_cli.core.model import Plant, SensorNoise
from icrsync_cli.inputs.config import load_sequence

NOISE = SensorNoise(angle_noise=0.0087, rate_noise=0.005)
SEEDS = range(5)


def _runs(path, seeds=SEEDS, duration=40.0):
    sequence, rover, _ = load_sequence(path)
    sequence = dataclasses.replace(
        sequence, events=tuple(e for e in sequence.events if e.t < duration), duration=duration
    )
    rover = dataclasses.replace(rover, sensors=NOISE)
    return [run_consistency(rover, sequence, "sm", np.random.default_rng(s)) for s in seeds]


@pytest.fixture(scope="module", params=["point_turn", "ackermann"])
def stats(request, root):
    return monte_carlo(_runs(root / "sequences" / f"{request.param}.yaml"))


def test_nis_is_inside_its_band(stats):
    """Innovations are white: the NIS pooled over seeds and periods lies in the 95%
    band of its summed dof, and so does every run's own time average."""
    nis = stats["nis"]
    lo, hi = nis["pooled_band"]
    assert lo <= nis["pooled"] <= hi, nis
    assert nis["inside"] == 1.0, nis


def test_state_nees_is_inside_the_band_of_its_random_dof(stats):
    """``eᵀ P⁻¹ e`` of the whole state ``[q, q̇]``, run-averaged and then averaged over
    time, lies in the 95% band of the mean of five chi-square draws with the state's
    random dof: 2 on the ideal plant, whose rates are the drives' known ramps."""
    nees = stats["nees"]
    assert nees["dof"] == IDEAL_PLANT_DOF == 2
    assert nees["band"] == pytest.approx(chi2_band(2, len(SEEDS)))
    lo, hi = nees["band"]
    assert lo <= nees["mean"] <= hi, nees


def test_the_rate_error_is_the_position_errors_response(stats):
    """What the position error does not explain of the rate error stays under its
    2-dof bound: the rate part of the covariance covers it (it is not a random dof)."""
    rate = stats["nees_rate_given_position"]
    assert 0.0 <= rate["mean"] <= rate["bound"], rate


def test_position_nees_is_inside_its_band(stats):
    """The run-averaged NEES of the ICR position (2 dof), averaged over time, lies in
    the 95% band of the mean of five chi-square(2) draws."""
    nees = stats["nees_position"]
    lo, hi = nees["band"]
    assert lo <= nees["mean"] <= hi, nees


def test_the_gate_false_alarm_rate_is_as_nominal(stats):
    """10-period windows of one wheel's normalized prior innovations exceed the 99%
    chi-square(10) quantile about 1% of the time: within three binomial standard
    deviations of 0.01."""
    gate = stats["gate"]
    n = gate["windows"]
    assert abs(gate["alpha_0.01"] - 0.01) <= 3.0 * math.sqrt(0.01 * 0.99 / n), gate


def test_the_checks_catch_a_wrong_noise_model(root):
    """The same statistics fail when the model is wrong: sensors 1.5 times noisier
    than the filter assumes put the pooled NIS far above its band (the checks are
    not true by construction)."""
    sequence, rover, _ = load_sequence(root / "sequences" / "point_turn.yaml")
    sequence = dataclasses.replace(
        sequence, events=tuple(e for e in sequence.events if e.t < 40.0), duration=40.0
    )
    believed = dataclasses.replace(rover, sensors=NOISE)
    actual = dataclasses.replace(
        rover, sensors=SensorNoise(1.5 * NOISE.angle_noise, 1.5 * NOISE.rate_noise)
    )
    runs = [
        run_consistency(actual, sequence, "sm", np.random.default_rng(s), believed=believed)
        for s in range(2)
    ]
    nis = monte_carlo(runs)["nis"]
    assert nis["pooled"] > nis["pooled_band"][1], nis


def test_the_checks_catch_rates_that_are_not_the_ramps(root):
    """On a plant whose drives lag their ramps (0.05 s first-order rate loop, unknown to
    the controller) the rates carry their own error: the part of the rate error the
    position does not explain, and the whole NEES, leave their bands. The rank-2
    reading of the NEES is a property of the ideal plant, not of the statistic."""
    sequence, rover, _ = load_sequence(root / "sequences" / "point_turn.yaml")
    sequence = dataclasses.replace(
        sequence, events=tuple(e for e in sequence.events if e.t < 40.0), duration=40.0
    )
    believed = dataclasses.replace(rover, sensors=NOISE)
    actual = dataclasses.replace(believed, plant=Plant(lag=0.05))
    runs = [
        run_consistency(actual, sequence, "sm", np.random.default_rng(s), believed=believed)
        for s in range(2)
    ]
    mc = monte_carlo(runs)
    assert mc["nees_rate_given_position"]["mean"] > mc["nees_rate_given_position"]["bound"], mc
    assert mc["nees"]["mean"] > mc["nees"]["band"][1], mc
