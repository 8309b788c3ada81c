"""`icrsync analyze`: ROS 2 bags written by rosbags itself, analysed against independent fits.

The bags are built with ``rosbags``' own writer (``rosbag_helpers``), never with icrsync
code; the reference fits use scipy, not ``kinematics``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from rosbag_helpers import (
    JOINT_STATE,
    TYPESTORE,
    axis_angles,
    independent_fit,
    joint_state,
    write_bag,
)

from icrsync_cli.cli import main
from icrsync_cli.logs.logio import read_log

ROOT = Path(__file__).resolve().parent.parent
EXOMARS = ROOT / "configs" / "exomars.yaml"
WHEELS6 = ["FL", "FR", "CL", "CR", "RL", "RR"]
POS6 = np.array([[0.68, 0.6], [0.68, -0.6], [0.0, 0.6], [0.0, -0.6], [-0.68, 0.6], [-0.68, -0.6]])
#: The analysis must match the independent fit of the same recording to this, deg.
RMSE_MATCH_DEG = 0.002


def icr_path(t: np.ndarray) -> np.ndarray:
    """A known ICR path, (M, 3) unit vectors: a loop through point-turn and Ackermann
    ICRs that also crosses straight-ahead motion (the ICR at infinity, n_z = 0)."""
    phi = 0.9 * np.sin(0.11 * t) + 0.75  # rad from the body z axis; > pi/2 crosses infinity
    theta = 1.2 * np.sin(0.05 * t) + 0.4
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


def recording(seed=0, rate_hz=50.0, duration=40.0, jitter=0.2, noise_deg=0.1, positions=POS6):
    """Message times (ns), the true ICRs and noisy steering angles of the known path."""
    rng = np.random.default_rng(seed)
    period = 1.0 / rate_hz
    steps = period * (1.0 + jitter * rng.uniform(-1.0, 1.0, int(duration * rate_hz)))
    t = 0.5 + np.cumsum(steps)
    n = icr_path(t)
    angles = np.array([axis_angles(positions, row) for row in n])
    angles = angles + math.radians(noise_deg) * rng.standard_normal(angles.shape)
    ns = np.round(t * 1e9).astype(np.int64) + 1_700_000_000 * 10**9  # a wall-clock epoch
    return ns, n, angles, rng


def joint_bag(path, ns, angles, names, rng, shuffle=True, extra=True, velocity=None, **kw):
    """A rosbag2 of JointState messages: steering joints ``names`` (+ drive joints)."""
    msgs = []
    for k, stamp in enumerate(ns.tolist()):
        joint = list(names)
        pos = list(angles[k])
        vel = [] if velocity is None else list(velocity[k])
        if extra:  # drive joints: velocity only, position unknown
            joint += [f"{w}_drive_joint" for w in WHEELS6[: len(names)]]
            pos += [math.nan] * len(names)
            if velocity is not None:
                vel += list(rng.uniform(-1, 1, len(names)))
        order = rng.permutation(len(joint)) if shuffle else np.arange(len(joint))
        msgs.append(
            (
                stamp,
                joint_state(
                    stamp,
                    [joint[i] for i in order],
                    [pos[i] for i in order],
                    [vel[i] for i in order] if vel else [],
                ),
            )
        )
    return write_bag(path, {"/joint_states": (JOINT_STATE, msgs)}, **kw)


def analyze(args, tmp_path, name="a"):
    out, summary = tmp_path / f"{name}.mcap", tmp_path / f"{name}.json"
    result = CliRunner().invoke(
        main, ["analyze", *map(str, args), "--out", str(out), "--summary", str(summary)]
    )
    assert result.exit_code == 0, result.output + result.stderr
    return json.loads(summary.read_text()), read_log(out), result


def sync(data):
    """(t, n (K, 3), rmse (K,)) of a log's /sync."""
    msgs = data.topics["/sync"]
    return (
        np.array([m["t"] for m in msgs]),
        np.array([m["n"] for m in msgs]),
        np.array([m["rmse"] for m in msgs]),
    )


def sphere_angle(a, b):
    """Angle between projective points, rad, row by row."""
    cross = np.linalg.norm(np.cross(a, b), axis=1)
    return np.arctan2(cross, np.abs(np.sum(a * b, axis=1)))


@pytest.fixture(scope="module")
def jittered(tmp_path_factory):
    """The Done-when bag: 50 Hz with jitter, shuffled joints, drive joints, noise."""
    tmp = tmp_path_factory.mktemp("jittered")
    ns, n_true, angles, rng = recording(seed=3)
    bag = joint_bag(tmp / "bag", ns, angles, [f"{w}_steering_joint" for w in WHEELS6], rng)
    summary, data, result = analyze([bag, "--rover", EXOMARS], tmp)
    return ns, n_true, angles, summary, data, result, tmp / "a.mcap"


def test_rmse_and_icr_path_match_an_independent_fit(jittered):
    ns, n_true, angles, summary, data, _, _ = jittered
    fits = [independent_fit(POS6, a, n) for a, n in zip(angles, n_true, strict=True)]
    n_ref = np.array([f[0] for f in fits])
    rmse_ref_deg = np.degrees([f[1] for f in fits])
    # Over the whole recording: the mean RMSE of every message's own fit.
    assert abs(summary["steering_rmse_deg"]["mean"] - rmse_ref_deg.mean()) < RMSE_MATCH_DEG
    # Point by point: each grid point is its nearest message, fitted alike.
    t, n, rmse = sync(data)
    t_msg = (ns - ns[0]) * 1e-9
    nearest = np.abs(t_msg[None, :] - t[:, None]).argmin(axis=1)
    assert np.abs(np.degrees(rmse) - rmse_ref_deg[nearest]).max() < 1e-6
    assert sphere_angle(n, n_ref[nearest]).max() < 1e-6
    # And the path is the known one, to within what 0.1° of noise allows.
    assert np.median(sphere_angle(n, n_true[nearest])) < math.radians(0.5)
    assert summary["samples_fitted"] == summary["samples"] == len(t)


def test_summary_and_log_follow_the_contract(jittered):
    _, _, _, summary, data, result, _ = jittered
    for key in ("steering_rmse_deg", "limits", "time_above_0_5_deg_s", "duration_s"):
        assert key in summary
    assert summary["joints"] == {w: f"{w}_steering_joint" for w in WHEELS6}
    assert summary["rate_hz"] == pytest.approx(20.0)
    assert 39.0 < summary["duration_s"] < 41.0
    for topic in ("/steering/measured", "/sync", "/tf", "/scene"):
        assert data.topics.get(topic), topic
    measured = data.topics["/steering/measured"]
    assert len(measured[0]["angle"]) == 6
    assert np.all(np.abs(np.array([m["angle"] for m in measured])) <= math.pi / 2)
    meta = data.metadata["icrsync.run"]
    assert json.loads(meta["wheels"]) == WHEELS6
    assert int(meta["start_time_ns"]) > 0
    assert "steering RMSE" in result.output


def test_plot_draws_an_analysis_log(jittered, tmp_path):
    """`icrsync plot` shows the analysed robot as it shows a simulated run."""
    log = jittered[-1]
    result = CliRunner().invoke(main, ["plot", str(log), "--out-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output + result.stderr
    assert len(result.output.split()) == 5
    assert all(Path(p).stat().st_size > 0 for p in result.output.split())


def test_rate_does_not_change_the_rmse_of_recorded_samples(tmp_path):
    """Every grid point is a recorded sample, whatever the rate: no RMSE is invented."""
    ns, n_true, angles, rng = recording(seed=5, rate_hz=100.0, duration=8.0)
    bag = joint_bag(tmp_path / "bag", ns, angles, WHEELS6, rng, extra=False)
    fits = np.degrees([independent_fit(POS6, a, n)[1] for a, n in zip(angles, n_true, strict=True)])
    t_msg = (ns - ns[0]) * 1e-9
    for rate in (5, 20, 100, 250):
        summary, data, _ = analyze(
            [bag, "--rover", EXOMARS, "--rate-hz", rate], tmp_path, f"r{rate}"
        )
        t, _, rmse = sync(data)
        nearest = np.abs(t_msg[None, :] - t[:, None]).argmin(axis=1)
        assert np.abs(np.degrees(rmse) - fits[nearest]).max() < 1e-6
        # The mean over K of the messages (some twice under jitter): 3 standard errors.
        bound = 3 * fits.std() / math.sqrt(len(t))
        assert abs(summary["steering_rmse_deg"]["mean"] - fits.mean()) < bound
        assert summary["rate_hz"] == pytest.approx(rate)


def test_flipped_wheels_and_wrapping_angles(tmp_path):
    """A wheel mounted the other way reads angle ± pi, wrapping at ±pi: same analysis."""
    ns, n_true, angles, rng = recording(seed=7, duration=20.0)
    flipped = angles.copy()
    flipped[:, 1] += math.pi
    flipped[:, 4] -= math.pi
    flipped[:, 1] = np.angle(np.exp(1j * flipped[:, 1]))  # wrapped into (-pi, pi]
    plain = joint_bag(tmp_path / "plain", ns, angles, WHEELS6, rng)
    turned = joint_bag(tmp_path / "turned", ns, flipped, WHEELS6, rng)
    a, da, _ = analyze([plain, "--rover", EXOMARS], tmp_path, "plain")
    b, db, _ = analyze([turned, "--rover", EXOMARS], tmp_path, "turned")
    assert b["steering_rmse_deg"]["mean"] == pytest.approx(a["steering_rmse_deg"]["mean"], abs=1e-9)
    assert b["limits"]["max_rate_ratio"] == pytest.approx(a["limits"]["max_rate_ratio"], rel=1e-6)
    _, na, ra = sync(da)
    _, nb, rb = sync(db)
    assert sphere_angle(na, nb).max() < 1e-9


def test_joint_names_by_option_and_other_rovers(tmp_path):
    """A 4-wheel rover whose joints have names of their own, mapped with --joint."""
    rover = tmp_path / "four.yaml"
    rover.write_text(
        "name: four\nwheels:\n"
        "  - {name: fl, x: 0.4, y: 0.3}\n  - {name: fr, x: 0.4, y: -0.3}\n"
        "  - {name: rl, x: -0.4, y: 0.3}\n  - {name: rr, x: -0.4, y: -0.3}\n"
        "steering: {max_rate: 1.0, max_accel: 2.0, min_angle: -1.5, max_angle: 1.5}\n"
    )
    pos4 = np.array([[0.4, 0.3], [0.4, -0.3], [-0.4, 0.3], [-0.4, -0.3]])
    ns, n_true, angles, rng = recording(seed=11, rate_hz=33.0, duration=20.0, positions=pos4)
    names = ["j_a", "j_b", "j_c", "j_d"]
    bag = joint_bag(tmp_path / "bag", ns, angles, names, rng)
    mapping = [f"--joint={w}={j}" for w, j in zip(["fl", "fr", "rl", "rr"], names, strict=True)]
    summary, _, _ = analyze([bag, "--rover", rover, *mapping], tmp_path)
    fits = np.degrees([independent_fit(pos4, a, n)[1] for a, n in zip(angles, n_true, strict=True)])
    assert abs(summary["steering_rmse_deg"]["mean"] - fits.mean()) < RMSE_MATCH_DEG
    assert summary["joints"] == dict(zip(["fl", "fr", "rl", "rr"], names, strict=True))


def test_default_names_any_case_and_steer_suffix(tmp_path):
    ns, _, angles, rng = recording(seed=2, duration=5.0)
    names = ["fl_STEER_JOINT", "FR", "Cl_Steering_Joint", "cr", "RL_steer_joint", "rr"]
    bag = joint_bag(tmp_path / "bag", ns, angles, names, rng)
    summary, _, _ = analyze([bag, "--rover", EXOMARS], tmp_path)
    assert summary["joints"] == dict(zip(WHEELS6, names, strict=True))


def test_gaps_are_not_bridged(tmp_path):
    """No RMSE inside a gap over 0.5 s; short gaps are taken from the nearest sample."""
    ns, n_true, angles, rng = recording(seed=4, duration=20.0)
    t = (ns - ns[0]) * 1e-9
    drop = (t > 5.0) & (t < 7.0)  # a 2 s gap for every joint
    short = (t > 12.0) & (t < 12.3)  # 0.3 s without one joint's position
    angles = angles.copy()
    angles[short, 2] = math.nan
    keep = ~drop
    bag = joint_bag(tmp_path / "bag", ns[keep], angles[keep], WHEELS6, rng)
    summary, data, _ = analyze([bag, "--rover", EXOMARS], tmp_path)
    ts, _, _ = sync(data)
    assert not np.any((ts > 5.0 + 0.03) & (ts < 7.0 - 0.03))
    assert np.any((ts > 12.05) & (ts < 12.25))  # bridged: 0.3 s < 0.5 s
    assert summary["samples_fitted"] < summary["samples"]
    measured = data.topics["/steering/measured"]
    in_gap = [m for m in measured if 5.1 < m["t"] < 6.9]
    assert in_gap and all(a is None for m in in_gap for a in m["angle"])


def test_velocity_is_used_when_present(tmp_path):
    ns, _, angles, rng = recording(seed=9, duration=10.0, noise_deg=0.0)
    velocity = np.full_like(angles, 0.08)  # 0.5 of the rover's 0.16 rad/s
    bag = joint_bag(tmp_path / "bag", ns, angles, WHEELS6, rng, velocity=velocity)
    summary, data, _ = analyze([bag, "--rover", EXOMARS], tmp_path)
    assert summary["limits"]["max_rate_ratio"] == pytest.approx(0.5)
    rates = np.array([m["rate"] for m in data.topics["/steering/measured"]], dtype=float)
    assert np.allclose(rates[np.isfinite(rates)], 0.08)


def test_rates_differentiate_positions_without_velocity(tmp_path):
    """A wheel turning at a constant 0.1 rad/s: rate 0.1, acceleration 0."""
    t = np.arange(0, 10, 0.02)
    ns = np.round(t * 1e9).astype(np.int64) + 10**9
    angles = np.zeros((t.size, 6)) + 0.1 * t[:, None] - 0.5
    rng = np.random.default_rng(0)
    bag = joint_bag(tmp_path / "bag", ns, angles, WHEELS6, rng, extra=False)
    summary, _, _ = analyze([bag, "--rover", EXOMARS], tmp_path)
    assert summary["limits"]["max_rate_ratio"] == pytest.approx(0.1 / 0.16, rel=1e-6)
    assert summary["limits"]["max_accel_ratio"] < 1e-6
    assert summary["steering_rmse_deg"]["max"] < 1e-6  # parallel wheels are synchronized


def test_sqlite3_and_bare_mcap_bags(tmp_path):
    ns, _, angles, rng = recording(seed=1, duration=5.0)
    db3 = joint_bag(tmp_path / "db3", ns, angles, WHEELS6, rng, storage="sqlite3")
    mcap = joint_bag(tmp_path / "mc", ns, angles, WHEELS6, np.random.default_rng(1))
    bare = next(mcap.glob("*.mcap"))
    a, _, _ = analyze([db3, "--rover", EXOMARS], tmp_path, "db3")
    b, _, _ = analyze([bare, "--rover", EXOMARS], tmp_path, "bare")
    assert a["steering_rmse_deg"] == b["steering_rmse_deg"]


# --------------------------------------------------------------------- bad bags


def _error(args, tmp_path):
    out = tmp_path / "bad.mcap"
    result = CliRunner().invoke(main, ["analyze", *map(str, args), "--out", str(out)])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert not out.exists() and not out.with_name(out.name + ".part").exists()
    return lines[0]


def _small_bag(path, names=WHEELS6, topic="/joint_states", **kw):
    ns, _, angles, rng = recording(seed=0, duration=2.0)
    msgs = [(s, joint_state(s, names, a)) for s, a in zip(ns.tolist(), angles, strict=True)]
    return write_bag(path, {topic: (JOINT_STATE, msgs)}, **kw)


def test_no_such_topic(tmp_path):
    bag = _small_bag(tmp_path / "bag", topic="/robot/joint_states")
    line = _error([bag, "--rover", EXOMARS], tmp_path)
    assert "no topic /joint_states" in line and "/robot/joint_states" in line


def test_wrong_message_type(tmp_path):
    String = TYPESTORE.types["std_msgs/msg/String"]
    msgs = [(10**9, TYPESTORE.serialize_cdr(String(data="hi"), "std_msgs/msg/String"))]
    bag = write_bag(tmp_path / "bag", {"/joint_states": ("std_msgs/msg/String", msgs)})
    line = _error([bag, "--rover", EXOMARS], tmp_path)
    assert "std_msgs/msg/String" in line and JOINT_STATE in line


def test_no_mapped_joints_lists_the_bags_joints(tmp_path):
    bag = _small_bag(tmp_path / "bag", names=["arm_1", "arm_2", "FL", "x", "y", "z"])
    line = _error([bag, "--rover", EXOMARS], tmp_path)
    assert "wheel FR" in line and "arm_1, arm_2, FL, x, y, z" in line


def test_bad_joint_options(tmp_path):
    bag = _small_bag(tmp_path / "bag")
    assert "WHEEL=JOINT_NAME" in _error([bag, "--rover", EXOMARS, "--joint", "FL"], tmp_path)
    assert "no wheel XX" in _error([bag, "--rover", EXOMARS, "--joint", "XX=FL"], tmp_path)
    line = _error([bag, "--rover", EXOMARS, "--joint", "FL=nope"], tmp_path)
    assert "nope" in line and "FL, FR" in line
    line = _error([bag, "--rover", EXOMARS, "--joint", "FR=FL"], tmp_path)
    assert "both map to joint FL" in line


def test_empty_bag(tmp_path):
    bag = write_bag(tmp_path / "bag", {"/joint_states": (JOINT_STATE, [])})
    assert "no messages" in _error([bag, "--rover", EXOMARS], tmp_path)
    empty = write_bag(tmp_path / "none", {})
    assert "no topic /joint_states" in _error([empty, "--rover", EXOMARS], tmp_path)


def test_no_positions_for_the_mapped_joints(tmp_path):
    msgs = [(10**9 + k, joint_state(10**9 + k, WHEELS6, [], [0.0] * 6)) for k in range(5)]
    bag = write_bag(tmp_path / "bag", {"/joint_states": (JOINT_STATE, msgs)})
    assert "no message" in _error([bag, "--rover", EXOMARS], tmp_path)


def test_one_message_is_not_enough(tmp_path):
    msgs = [(10**9, joint_state(10**9, WHEELS6, [0.0] * 6))]
    bag = write_bag(tmp_path / "bag", {"/joint_states": (JOINT_STATE, msgs)})
    assert "two distinct sample times" in _error([bag, "--rover", EXOMARS], tmp_path)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("keep", [0.0, 0.5, 0.9])
def test_truncated_file(tmp_path, storage, keep):
    bag = _small_bag(tmp_path / "bag", storage=storage)
    data_file = next(p for p in bag.iterdir() if p.name != "metadata.yaml")
    raw = data_file.read_bytes()
    data_file.write_bytes(raw[: int(len(raw) * keep)])
    line = _error([bag, "--rover", EXOMARS], tmp_path)
    assert str(bag) in line


def test_truncated_bare_mcap(tmp_path):
    bag = _small_bag(tmp_path / "bag")
    bare = tmp_path / "cut.mcap"
    bare.write_bytes(next(bag.glob("*.mcap")).read_bytes()[:-200])
    assert "cut.mcap" in _error([bare, "--rover", EXOMARS], tmp_path)


def test_not_a_bag(tmp_path):
    (tmp_path / "dir").mkdir()
    assert "dir" in _error([tmp_path / "dir", "--rover", EXOMARS], tmp_path)
    assert "no such file" in _error([tmp_path / "missing", "--rover", EXOMARS], tmp_path)
    text = tmp_path / "x.mcap"
    text.write_text("not an mcap file at all")
    assert "x.mcap" in _error([text, "--rover", EXOMARS], tmp_path)


def test_as_a_subprocess(jittered, tmp_path):
    """The installed entry point, not just CliRunner: one-line error, exit 2."""
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "icrsync_cli",
            "analyze",
            str(tmp_path / "nope"),
            "--rover",
            str(EXOMARS),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "nope" in result.stderr


def test_out_must_not_be_the_bag(tmp_path):
    bag = _small_bag(tmp_path / "bag")
    bare = next(bag.glob("*.mcap"))
    before = bare.read_bytes()
    for target in (bare, bag / "metadata.yaml"):
        result = CliRunner().invoke(
            main,
            [
                "analyze",
                str(bag if target.name.endswith("yaml") else bare),
                "--rover",
                str(EXOMARS),
                "--out",
                str(target),
            ],
        )
        assert result.exit_code == 2 and "input" in result.stderr, result.stderr
    assert bare.read_bytes() == before
