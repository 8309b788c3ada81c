"""ICR tracking in the closed loop (paper §III) and wheel faults (paper §IV).

SM takes its ICR position and velocity from the EKF; these tests check the noise
criterion, the blocked-wheel case the paper only simulated (with and without
automatic deactivation), the other faults and the log additions.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.model import Fault, SensorNoise
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.experiment import RunRequest, execute
from icrsync_cli.inputs.config import load_sequence
from icrsync_cli.logs.logio import read_log

NOISE = SensorNoise(angle_noise=0.0087, rate_noise=0.005)


def _simulate(path, controller, seed=0, noise=None, faults=(), **options):
    sequence, rover, _ = load_sequence(path)
    rover = dataclasses.replace(rover, faults=tuple(faults))
    if noise is not None:
        rover = dataclasses.replace(rover, sensors=noise)
    ctrl = make_controller(controller, rover, sequence.mode, **options)
    result = simulate(rover, sequence, ctrl, np.random.default_rng(seed), keep_records=True)
    return result, rover


@pytest.mark.parametrize("sequence,seed", [("point_turn", 0), ("ackermann", 1)])
def test_sm_under_noise_beats_nm_fivefold_without_clipping(root, sequence, seed):
    """Paper §III with the tracking issue's noise (0.0087 rad, 0.005 rad/s): SM's
    mean RMSE of the *true* angles is at most a fifth of NM's under the same noise
    and seed, and SM's commands are never clipped."""
    path = root / "sequences" / f"{sequence}.yaml"
    sm = _simulate(path, "sm", seed, NOISE)[0].summary
    nm = _simulate(path, "nm", seed, NOISE)[0].summary
    assert sm["commands_saturated"] == 0
    assert sm["steering_rmse_deg"]["mean"] <= nm["steering_rmse_deg"]["mean"] / 5
    assert sm["deactivations"] == []  # no false alarm from the noise
    assert sm["estimate_error_deg"]["mean"] < 2.0


@pytest.fixture(scope="module")
def blocked(point_turn_file):
    """CL blocked at 45 s, in the middle of the (1, 0) -> (-1, 0) transition."""
    fault = [Fault(wheel="CL", kind="blocked", t=45.0)]
    on = _simulate(point_turn_file, "sm", faults=fault)
    off = _simulate(point_turn_file, "sm", faults=fault, fault_detection=False)
    return on, off


def _record_at(result, t):
    return min(result.records, key=lambda r: abs(r.t - t))


def test_blocked_wheel_is_deactivated_within_3_s(blocked):
    """Paper §IV, blocked wheel: detection within 3 s of the block, logged once."""
    (result, _), _ = blocked
    deactivations = result.summary["deactivations"]
    assert [d["wheel"] for d in deactivations] == ["CL"]
    assert 45.0 <= deactivations[0]["t"] <= 48.0
    assert any(r.detections for r in result.records)


def test_remaining_wheels_stay_synchronized_and_reach_the_next_target(blocked):
    """After deactivation the other five wheels keep RMSE <= 0.2° and reach the
    next target (-1, 0) within 0.5° before the following event at 60 s."""
    (result, rover), _ = blocked
    t_off = result.summary["deactivations"][0]["t"]
    after = [r for r in result.records if r.t > t_off + 0.2]
    assert max(math.degrees(r.rmse) for r in after) <= 0.2
    rec = _record_at(result, 59.8)
    goal = kin.steering_angles_from_n(rover.positions, rec.target_n)
    healthy = rec.active
    assert not healthy[2] and np.count_nonzero(healthy) == 5
    assert np.max(np.abs(rec.actual_angle - goal)[healthy]) <= math.radians(0.5)


def test_without_detection_the_blocked_wheel_pulls_the_estimate(blocked):
    """The paper's failure with detection switched off: the blocked wheel drags
    the estimated ICR toward itself and the target is never reached."""
    (on, rover), (off, _) = blocked
    rec_on, rec_off = _record_at(on, 59.8), _record_at(off, 59.8)
    target = rec_off.target_n
    assert kin.sphere_distance(rec_on.estimate.n, target) < math.radians(0.5)
    assert kin.sphere_distance(rec_off.estimate.n, target) > math.radians(5.0)
    # Pulled toward the blocked wheel: the estimate explains CL's stuck angle
    # better than the target does.
    cl_stuck = rec_off.actual_angle[2]
    cl_by_estimate = kin.steering_angles_from_n(rover.positions, rec_off.estimate.n)[2]
    cl_by_target = kin.steering_angles_from_n(rover.positions, target)[2]
    assert abs(cl_by_estimate - cl_stuck) < abs(cl_by_target - cl_stuck)
    goal = kin.steering_angles_from_n(rover.positions, target)
    assert np.max(np.abs(rec_off.actual_angle - goal)) > math.radians(5.0)
    assert off.summary["deactivations"] == []


@pytest.mark.parametrize(
    "fault",
    [
        Fault(wheel="RR", kind="dropout", t=60.0, until=62.0),
        Fault(wheel="FR", kind="slow", t=30.0, rate_scale=0.3),
    ],
    ids=["dropout", "slow"],
)
def test_other_faults_complete_without_clipping_and_log_strict_json(
    tmp_path, point_turn_file, fault
):
    """Dropout and slow wheels: the run completes, SM is never clipped, and the log
    holds no NaN or Infinity token (a missing measurement is null)."""
    sequence, rover, _ = load_sequence(point_turn_file)
    rover = dataclasses.replace(rover, faults=(fault,), sensors=NOISE)
    out = tmp_path / "fault.mcap"
    result = execute(RunRequest(sequence, rover, "sm", seed=3, out=out))
    assert result.summary["commands_saturated"] == 0
    assert result.periods == round(sequence.duration * rover.controller.rate_hz)
    data = out.read_bytes()
    assert b"NaN" not in data and b"Infinity" not in data
    if fault.kind == "dropout":
        log = read_log(out)
        missing = [m for m in log.topics["/steering/measured"] if 60.0 <= m["t"] < 62.0 - 1e-9]
        assert missing and all(m["angle"][5] is None for m in missing)
        assert all(m["angle"][0] is not None for m in missing)


def test_log_holds_estimate_active_wheels_and_faults(tmp_path, point_turn_file):
    """Tracking issue, log additions: /icr/estimate with a 4x4 covariance,
    /wheels/active booleans, one /faults message per detection; the summary holds
    estimate_error_deg and deactivations."""
    sequence, rover, _ = load_sequence(point_turn_file)
    rover = dataclasses.replace(rover, faults=(Fault("CL", "blocked", 45.0),))
    out = tmp_path / "blocked.mcap"
    result = execute(RunRequest(sequence, rover, "sm", out=out))
    log = read_log(out)
    estimate = log.topics["/icr/estimate"]
    assert len(estimate) == result.periods
    first = estimate[0]
    assert {"t", "x", "y", "n", "chart", "q", "qdot", "cov"} <= first.keys()
    assert np.asarray(first["cov"]).shape == (4, 4) and first["chart"] == "cartesian"
    faults = log.topics["/faults"]
    assert len(faults) == 1 and faults[0]["wheel"] == "CL" and faults[0]["reason"]
    active = log.topics["/wheels/active"]
    assert active[0]["active"] == [True] * 6
    assert active[-1]["active"] == [True, True, False, True, True, True]
    summary = json.loads(json.dumps(result.summary))
    assert summary["deactivations"][0]["wheel"] == "CL"
    assert {"mean", "max"} <= summary["estimate_error_deg"].keys()


def test_estimate_tracks_the_truth_without_noise(point_turn_file):
    """With exact sensors the EKF estimate stays on the fitted ICR of the true
    angles (summary estimate_error_deg, on the unit sphere)."""
    result, _ = _simulate(point_turn_file, "sm")
    assert result.summary["estimate_error_deg"]["max"] < 2.0
    assert result.summary["estimate_error_deg"]["mean"] < 0.5


# ---------------------------------------------------------------------------
# Tracking that never hurts (issue: tracking in the loop)
# ---------------------------------------------------------------------------


def _rmse(path, controller, seed, noise=NOISE, faults=(), **options):
    return _simulate(path, controller, seed, noise, faults, **options)[0].summary[
        "steering_rmse_deg"
    ]["mean"]


@pytest.mark.parametrize("controller", ["sm", "to"])
def test_the_estimator_is_no_worse_than_the_plan_alone_under_noise(point_turn_file, controller):
    """README noise, paired seeds: the true-angle RMSE with the EKF in the loop is, on
    average, no higher than with --no-estimator (the plan alone), within twice the
    standard error of the paired difference."""
    seeds = range(3)
    diff = np.array(
        [
            _rmse(point_turn_file, controller, s)
            - _rmse(point_turn_file, controller, s, estimator=False)
            for s in seeds
        ]
    )
    se = diff.std(ddof=1) / math.sqrt(len(diff))
    assert diff.mean() <= 2.0 * se, diff


def test_under_a_blocked_wheel_the_estimator_is_clearly_better(point_turn_file):
    """With CL blocked at 45 s and README noise, the EKF with fault detection keeps the
    other wheels synchronized; the plan alone cannot tell and drags all six: its mean
    RMSE is more than five times higher, on every seed."""
    fault = [Fault(wheel="CL", kind="blocked", t=45.0)]
    for seed in (0, 1):
        on = _rmse(point_turn_file, "sm", seed, faults=fault)
        off = _rmse(point_turn_file, "sm", seed, faults=fault, estimator=False)
        assert on * 5.0 < off, (seed, on, off)


def test_a_blocked_wheel_is_never_reactivated(blocked):
    """A blocked unit cannot follow the plan, so it never agrees with the estimate."""
    (result, _), _ = blocked
    assert result.summary["reactivations"] == []
    assert not result.records[-1].active[2]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_slow_wheel_that_recovers_is_reactivated_within_5_s(point_turn_file, seed):
    """FR reaches 30% of its commands from 30 s to 45 s (README noise): it is
    deactivated, and reactivated within 5 s of its true angle coming back within
    0.5° of the estimated ICR's."""
    fault = Fault(wheel="FR", kind="slow", t=30.0, rate_scale=0.3, until=45.0)
    result, rover = _simulate(point_turn_file, "sm", seed, NOISE, [fault])
    s = result.summary
    assert [d["wheel"] for d in s["deactivations"]] == ["FR"]
    assert [r["wheel"] for r in s["reactivations"]] == ["FR"]
    back = s["reactivations"][0]["t"]
    agree = next(
        r.t
        for r in result.records
        if r.t >= 45.0
        and abs(r.actual_angle[1] - kin.steering_angles_from_n(rover.positions, r.estimate.n)[1])
        <= math.radians(0.5)
    )
    assert agree <= back <= agree + 5.0, (agree, back)
    assert result.records[-1].active.all()


def test_reactivation_is_logged(tmp_path, point_turn_file):
    """/faults gets a message with reason 'reactivated'; the summary lists it."""
    sequence, rover, _ = load_sequence(point_turn_file)
    fault = Fault(wheel="FR", kind="slow", t=30.0, rate_scale=0.3, until=45.0)
    rover = dataclasses.replace(rover, faults=(fault,), sensors=NOISE)
    out = tmp_path / "slow.mcap"
    result = execute(RunRequest(sequence, rover, "sm", seed=0, out=out))
    faults = read_log(out).topics["/faults"]
    assert [(f["wheel"], f["reason"] == "reactivated") for f in faults] == [
        ("FR", False),
        ("FR", True),
    ]
    assert result.summary["reactivations"][0]["t"] == faults[1]["t"]


@pytest.mark.parametrize("controller", ["sm", "to"])
def test_five_of_six_wheels_in_dropout_from_the_start_hold_then_run(
    tmp_path, point_turn_file, controller
):
    """FL..RL give no measurement for the first 5 s: the filter cannot start, the
    controller holds its wheels and says why in /controller/status, then starts and
    completes the run."""
    sequence, rover, _ = load_sequence(point_turn_file)
    faults = tuple(
        Fault(wheel=w, kind="dropout", t=0.0, until=5.0) for w in ("FL", "FR", "CL", "CR", "RL")
    )
    rover = dataclasses.replace(rover, faults=faults, sensors=NOISE)
    out = tmp_path / "dropout.mcap"
    result = execute(RunRequest(sequence, rover, controller, seed=0, out=out))
    assert result.periods == round(sequence.duration * rover.controller.rate_hz)
    status = read_log(out).topics["/controller/status"]
    held = [m for m in status if m["held"]]
    assert held and held[0]["t"] == 0.0 and max(m["t"] for m in held) < 5.0
    assert "1 of 6 wheels measured" in held[0]["reason"]
    assert all(not m["held"] and m["reason"] == "" for m in status if m["t"] >= 5.0)
    s = result.summary
    assert s["final_error_deg"] <= 0.5 and s["deactivations"] == []
    assert s["steering_rmse_deg"]["mean"] <= 0.05


def test_a_slow_fault_may_end_a_blocked_one_may_not(root, tmp_path):
    """`until:` is optional for a slow fault (the unit recovers) and refused for a
    blocked one (one line naming the key)."""
    from icrsync_cli.inputs.config import ConfigError, load_rover

    base = (root / "configs" / "exomars.yaml").read_text()
    slow = tmp_path / "slow.yaml"
    fault = "{wheel: FR, kind: slow, t: 30, rate_scale: 0.3, until: 45}"
    slow.write_text(base + f"faults:\n  - {fault}\n")
    assert load_rover(slow).faults[0].until == 45.0
    blocked = tmp_path / "blocked.yaml"
    blocked.write_text(base + "faults:\n  - {wheel: CL, kind: blocked, t: 45, until: 50}\n")
    with pytest.raises(ConfigError, match=r"faults\[0\]\.until"):
        load_rover(blocked)
