"""`--format ros2`: runs as rosbag2 directories that ROS tools read as typed messages.

Read back with ``rosbags``' own ``AnyReader``; compared with the JSON log of the same
run and seed, and analysed again with ``icrsync analyze`` (the round trip).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from rosbags.highlevel import AnyReader

from icrsync_cli.cli import main
from icrsync_cli.logs.logio import read_log

ROOT = Path(__file__).resolve().parent.parent
WHEELS = ["FL", "FR", "CL", "CR", "RL", "RR"]
TYPES = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/steering/command": "std_msgs/msg/Float64MultiArray",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/odom": "nav_msgs/msg/Odometry",
    "/icr/n": "geometry_msgs/msg/Vector3Stamped",
    "/icr": "geometry_msgs/msg/PointStamped",
}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A short Ackermann sequence (straight, so the ICR goes to infinity, then turns) on
    the breadboard with sensor noise, so that the seed changes the run."""
    tmp = tmp_path_factory.mktemp("inputs")
    rover = tmp / "noisy.yaml"
    text = (ROOT / "configs" / "exomars.yaml").read_text()
    rover.write_text(text.replace("angle_noise: 0.0 ", "angle_noise: 0.003 "))
    assert "angle_noise: 0.003" in rover.read_text()
    seq = tmp / "short.yaml"
    seq.write_text(
        "name: short\nmode: ackermann\nrover: noisy.yaml\nduration: 40\nevents:\n"
        "  - {t: 1, icr: [0.0, .inf], speed: 0.02}\n"
        "  - {t: 8, icr: [0.0, 0.7], speed: 0.02}\n"
        "  - {t: 24, icr: [0.92, -1.09], speed: 0.02}\n"
    )
    return seq, rover


def _run(args, tmp):
    result = CliRunner().invoke(main, ["run", *map(str, args)])
    assert result.exit_code == 0, result.output + result.stderr
    return result


def _messages(bag: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        topics = {t: info.msgtype for t, info in reader.topics.items()}
        assert topics == TYPES
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


@pytest.fixture(scope="module")
def pair(inputs, tmp_path_factory):
    """The same run and seed as a JSON log and as a ROS 2 bag, with both summaries."""
    seq, _ = inputs
    tmp = tmp_path_factory.mktemp("pair")
    for fmt in ("mcap", "ros2"):
        out = tmp / ("run.mcap" if fmt == "mcap" else "bag")
        _run(
            [
                seq,
                "--controller",
                "nm",
                "--seed",
                7,
                "--format",
                fmt,
                "--out",
                out,
                "--summary",
                tmp / f"{fmt}.json",
            ],
            tmp,
        )
    summaries = {f: json.loads((tmp / f"{f}.json").read_text()) for f in ("mcap", "ros2")}
    return read_log(tmp / "run.mcap"), _messages(tmp / "bag"), summaries, tmp / "bag"


def _field(data, topic, key):
    return np.array([[np.nan if v is None else v for v in m[key]] for m in data.topics[topic]])


def test_every_topic_is_typed_and_joint_states_are_the_actual_angles(pair):
    log, bag, summaries, _ = pair
    assert summaries["mcap"]["steering_rmse_deg"] == summaries["ros2"]["steering_rmse_deg"]
    states = bag["/joint_states"]
    names = [f"{w}_steering_joint" for w in WHEELS] + [f"{w}_drive_joint" for w in WHEELS]
    assert all(list(m.name) == names for _, m in states)
    position = np.array([m.position[:6] for _, m in states])
    velocity = np.array([m.velocity[:6] for _, m in states])
    assert np.array_equal(position, _field(log, "/steering/actual", "angle"))
    assert np.array_equal(velocity, _field(log, "/steering/actual", "rate"))
    drive = np.array([m.velocity[6:] for _, m in states])
    assert np.array_equal(drive, _field(log, "/drive/command", "speed"))
    assert all(np.isnan(m.position[6:]).all() for _, m in states)
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in states])
    assert np.allclose(stamps, [m["t"] for m in log.topics["/steering/actual"]], atol=1e-9)
    assert [t for t, _ in states] == [round(m["t"] * 1e9) for m in log.topics["/steering/actual"]]


def test_another_seed_gives_other_angles(pair, inputs, tmp_path):
    """The equality above is no accident of a noise-free run."""
    seq, _ = inputs
    _run(
        [seq, "--controller", "nm", "--seed", 8, "--format", "ros2", "--out", tmp_path / "b"],
        tmp_path,
    )
    other = np.array([m.position[:6] for _, m in _messages(tmp_path / "b")["/joint_states"]])
    mine = np.array([m.position[:6] for _, m in pair[1]["/joint_states"]])
    assert not np.array_equal(other, mine)


def test_commands_odometry_frames_and_icr(pair):
    log, bag, _, _ = pair
    command = np.array([m.data for _, m in bag["/steering/command"]])
    assert np.array_equal(command, _field(log, "/steering/command", "rate"), equal_nan=True)
    dims = bag["/steering/command"][0][1].layout.dim
    assert [(d.label, d.size) for d in dims] == [("wheels", 6)]
    pose = [(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in bag["/odom"]]
    assert np.allclose(pose, [(p["x"], p["y"]) for p in log.topics["/rover/pose"]], atol=1e-12)
    yaw = [
        2 * math.atan2(m.pose.pose.orientation.z, m.pose.pose.orientation.w)
        for _, m in bag["/odom"]
    ]
    assert np.allclose(np.unwrap(yaw), [p["yaw"] for p in log.topics["/rover/pose"]], atol=1e-9)
    twist = [m.twist.twist.angular.z for _, m in bag["/odom"]]
    assert np.allclose(twist, [p["wz"] for p in log.topics["/rover/twist"]], atol=1e-12)
    # /tf: odom -> base_link, then base_link -> wheel_<name> turned by the actual angle.
    _, tf = bag["/tf"][-1]
    frames = [(t.header.frame_id, t.child_frame_id) for t in tf.transforms]
    assert frames == [("odom", "base_link")] + [("base_link", f"wheel_{w}") for w in WHEELS]
    angles = [2 * math.atan2(t.transform.rotation.z, t.transform.rotation.w) for t in tf.transforms]
    assert np.allclose(angles[1:], log.topics["/steering/actual"][-1]["angle"], atol=1e-12)
    # /icr/n: the unit fitted ICR of /sync; /icr only while it is finite.
    n = np.array([[m.vector.x, m.vector.y, m.vector.z] for _, m in bag["/icr/n"]])
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.allclose(n, _field(log, "/sync", "n"), atol=1e-12)
    _icr_only_while_finite(bag)


def _icr_only_while_finite(bag):
    n = np.array([[m.vector.x, m.vector.y, m.vector.z] for _, m in bag["/icr/n"]])
    finite = np.abs(n[:, 2]) > 1e-12
    at = {t for t, _ in bag["/icr"]}
    assert at == {t for (t, _), f in zip(bag["/icr/n"], finite, strict=True) if f}
    for (_, m), (_, p) in zip([x for x in bag["/icr/n"] if x[0] in at], bag["/icr"], strict=True):
        assert p.point.x == pytest.approx(m.vector.x / m.vector.z)
        assert p.point.y == pytest.approx(m.vector.y / m.vector.z)
    return finite


def test_no_icr_point_while_driving_straight(inputs, tmp_path):
    """Without noise the wheels stand exactly parallel on the straight: ICR at infinity."""
    seq, _ = inputs
    out = tmp_path / "b"
    _run(
        [seq, "--rover", ROOT / "configs" / "exomars.yaml", "--format", "ros2", "--out", out],
        tmp_path,
    )
    finite = _icr_only_while_finite(_messages(out))
    assert not finite[:30].any() and finite[-30:].all()


def test_round_trip_analyze_gives_the_runs_rmse(pair, inputs, tmp_path):
    """analyze at the control rate on a --format ros2 bag: the RMSE run reported."""
    _, _, summaries, bag = pair
    _, rover = inputs
    out = tmp_path / "a.json"
    result = CliRunner().invoke(
        main,
        [
            "analyze",
            str(bag),
            "--rover",
            str(rover),
            "--rate-hz",
            "5",
            "--summary",
            str(out),
            "--out",
            str(tmp_path / "a.mcap"),
        ],
    )
    assert result.exit_code == 0, result.output + result.stderr
    analysed, ran = json.loads(out.read_text()), summaries["ros2"]
    assert ran["steering_rmse_deg"]["mean"] > 0.05  # nm: far from synchronized
    assert abs(analysed["steering_rmse_deg"]["mean"] - ran["steering_rmse_deg"]["mean"]) < 1e-6
    assert abs(analysed["steering_rmse_deg"]["max"] - ran["steering_rmse_deg"]["max"]) < 1e-6
    assert analysed["samples"] == ran["periods"]


def test_metadata_and_replacing_an_earlier_bag(pair, inputs, tmp_path):
    seq, _ = inputs
    bag = pair[3]
    meta = (bag / "metadata.yaml").read_text()
    assert "icrsync.run" in meta and "mcap" in meta
    out = tmp_path / "again"
    for _ in range(2):  # the second run replaces the first bag
        _run([seq, "--format", "ros2", "--out", out], tmp_path)
    assert sorted(p.name for p in out.iterdir()) == ["again.mcap", "metadata.yaml"]
    assert not out.with_name("again.part").exists()


def test_an_output_that_is_not_a_bag_is_refused(inputs, tmp_path):
    seq, _ = inputs
    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "notes.txt").write_text("precious")
    result = CliRunner().invoke(main, ["run", str(seq), "--format", "ros2", "--out", str(keep)])
    assert result.exit_code == 2 and "not a rosbag2 directory" in result.stderr
    assert (keep / "notes.txt").read_text() == "precious"
    afile = tmp_path / "file"
    afile.write_text("x")
    result = CliRunner().invoke(main, ["run", str(seq), "--format", "ros2", "--out", str(afile)])
    assert result.exit_code == 2 and afile.read_text() == "x"


@pytest.mark.parametrize("custom_data", ["recorded", "another tool's"])
def test_a_rosbag2_recording_is_never_replaced(inputs, tmp_path, custom_data):
    """A bag icrsync did not write (the shipped breadboard recording, or one whose
    custom data is someone else's) is refused, byte for byte as it was, as
    ``ros2 bag record`` refuses an existing folder; only an earlier run's bag is
    replaced (``test_metadata_and_replacing_an_earlier_bag``)."""
    import shutil

    seq, _ = inputs
    bag = tmp_path / "field_bag"
    shutil.copytree(ROOT / "icrsync_cli" / "examples" / "breadboard_bag", bag)
    if custom_data == "another tool's":
        meta = bag / "metadata.yaml"
        text = meta.read_text()
        assert "custom_data: null" in text
        meta.write_text(text.replace("custom_data: null", "custom_data: {recorder: x}"))
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    result = CliRunner().invoke(main, ["run", str(seq), "--format", "ros2", "--out", str(bag)])
    assert result.exit_code == 2, result.output
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("icrsync: error:")]
    assert len(errors) == 1 and "did not write" in errors[0] and str(bag) in errors[0]
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


def test_compare_writes_bags(inputs, tmp_path):
    seq, _ = inputs
    result = CliRunner().invoke(
        main,
        [
            "compare",
            "sm",
            "nm",
            "--sequence",
            str(seq),
            "--format",
            "ros2",
            "--out-dir",
            str(tmp_path),
            "--no-per-transition",
        ],
    )
    assert result.exit_code == 0, result.output + result.stderr
    for ctrl in ("sm", "nm"):
        assert len(_messages(tmp_path / f"short_{ctrl}")["/joint_states"]) == 200
    assert (tmp_path / "summary.json").exists()
