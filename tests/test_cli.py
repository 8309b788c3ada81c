"""The command line: through click's CliRunner and as a real subprocess.

Also checks the log contract of the README against a log written by ``run``,
reading it with the plain ``mcap`` reader.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import jsonschema
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from icrsync_cli import __version__
from icrsync_cli.cli import main

CONTRACT = {
    "/steering/actual": {"t", "angle", "rate"},
    "/steering/measured": {"t", "angle", "rate"},
    "/steering/command": {"t", "rate", "angle"},
    "/icr/target": {"t", "x", "y", "n"},
    "/icr/plan": {"t", "x", "y", "n", "chart", "q", "qdot"},
    "/sync": {"t", "n", "rmse"},
    "/drive/command": {"t", "speed"},
    "/events": {"t", "x", "y", "n", "speed", "mode"},
}


@pytest.fixture(scope="module")
def ackermann_log(tmp_path_factory, ackermann_file):
    out = tmp_path_factory.mktemp("run") / "ack.mcap"
    summary = out.with_suffix(".json")
    result = CliRunner().invoke(
        main, ["run", str(ackermann_file), "--out", str(out), "--summary", str(summary)]
    )
    assert result.exit_code == 0, result.output
    return out, summary, result.output


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        messages = {}
        schemas = {}
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            schemas[channel.topic] = json.loads(schema.data)
            messages.setdefault(channel.topic, []).append(
                (message.log_time, json.loads(message.data))
            )
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    return messages, schemas, metadata, attachments


def test_run_writes_the_log_contract(ackermann_log):
    """README log contract: every fixed topic and field is present, json-encoded
    with a jsonschema schema that every message validates against; log_time is
    simulation time in ns and equals t; arrays are N long."""
    out, _, _ = ackermann_log
    messages, schemas, metadata, attachments = _read(out)
    for topic, fields in CONTRACT.items():
        assert topic in messages, topic
        validator = jsonschema.Draft202012Validator(schemas[topic])
        for log_time, msg in messages[topic][:50]:
            assert fields <= msg.keys(), (topic, msg.keys())
            validator.validate(msg)
            assert log_time == round(msg["t"] * 1e9)
    for _, msg in messages["/steering/actual"][:5]:
        assert len(msg["angle"]) == 6 and len(msg["rate"]) == 6
    assert len(messages["/events"]) == 11  # Table I, Ackermann column
    # The first Ackermann event is the ICR at infinity: x and y are null, n is given.
    first = messages["/events"][0][1]
    assert first["x"] is None and first["y"] is None
    assert first["n"] == pytest.approx([0.0, 1.0, 0.0])
    run = metadata["icrsync.run"]
    assert {"version", "controller", "seed", "wheels", "rover", "sequence"} <= run.keys()
    assert run["version"] == __version__
    assert json.loads(run["wheels"]) == ["FL", "FR", "CL", "CR", "RL", "RR"]
    assert json.loads(run["rover"])["steering"]["max_rate"] == 0.16
    assert json.loads(run["sequence"])["mode"] == "ackermann"
    assert "ackermann.yaml" in attachments and "exomars.yaml" in attachments


def test_run_log_has_no_nan_or_infinity_tokens(ackermann_log):
    """Strict JSON readers must parse every message (null for missing values)."""
    data = ackermann_log[0].read_bytes()
    assert b"NaN" not in data and b"Infinity" not in data


def test_run_summary_json(ackermann_log):
    """The --summary JSON holds the metrics the foundation issue names."""
    _, summary_path, output = ackermann_log
    s = json.loads(summary_path.read_text())
    assert s["steering_rmse_deg"]["mean"] <= 0.05
    assert {"mean", "max"} <= s["steering_rmse_deg"].keys()
    assert {"max_rate_ratio", "max_accel_ratio"} <= s["limits"].keys()
    assert s["commands_saturated"] == 0
    assert len(s["arrivals"]) == 11
    assert {"t", "arrival_s", "lower_bound_s"} <= s["arrivals"][0].keys()
    assert "steering RMSE" in output and "commands clipped" in output


def test_run_default_log_path(tmp_path, monkeypatch, point_turn_file):
    """Without --out the log goes to runs/<sequence name>_<controller>.mcap."""
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, ["run", str(point_turn_file), "--controller", "nm"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "runs" / "point_turn_nm.mcap").is_file()
    assert not list((tmp_path / "runs").glob("*.part"))


BAD_INPUTS = [
    ("syntax", "name: [unclosed\n", r"line \d+"),
    ("missing key", "name: x\nmode: point_turn\n", r"events"),
    ("wrong type", "name: x\nmode: point_turn\nevents: 3\n", r"events"),
    (
        "nan time",
        "name: x\nmode: point_turn\nevents:\n  - {t: .nan, icr: [0, 0], speed: 0}\n",
        r"events\[0\]\.t",
    ),
    (
        "non-increasing",
        "name: x\nmode: point_turn\nevents:\n  - {t: 2, icr: [0, 0], speed: 0}\n"
        "  - {t: 1, icr: [0.5, 0], speed: 0}\n",
        r"events\[1\]\.t",
    ),
    (
        "unreachable",
        "name: x\nmode: point_turn\nevents:\n  - {t: 1, icr: [0, 0], speed: 0}\n"
        "  - {t: 5, icr: [0, 0.9], speed: 0}\n",
        r"events\[1\]\.icr",
    ),
    (
        "icr on a wheel",
        "name: x\nmode: point_turn\nevents:\n  - {t: 1, icr: [0.68, 0.6], speed: 0}\n",
        r"events\[0\]\.icr",
    ),
]


@pytest.mark.parametrize("case,text,key", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_sequence_one_line_exit_2_no_output(tmp_path, case, text, key):
    """Bad input: one line naming the file and key, exit status 2, no traceback,
    and no output file created."""
    seq = tmp_path / "bad.yaml"
    seq.write_text(text)
    out = tmp_path / "out" / "log.mcap"
    summary = tmp_path / "s.json"
    result = CliRunner().invoke(
        main, ["run", str(seq), "--out", str(out), "--summary", str(summary)]
    )
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "bad.yaml" in lines[0]
    assert __import__("re").search(key, lines[0]), lines[0]
    assert "Traceback" not in result.output + result.stderr
    assert not out.exists() and not out.parent.exists() and not summary.exists()


def test_bad_rover_file_names_the_rover_file(tmp_path, point_turn_file):
    """A rover with fewer than three wheels is refused, naming the rover file."""
    rover = tmp_path / "tiny.yaml"
    rover.write_text(
        "name: tiny\nwheels:\n  - {name: A, x: 0, y: 1}\n  - {name: B, x: 0, y: -1}\n"
        "steering: {max_rate: 0.1, max_accel: 0.1}\n"
    )
    result = CliRunner().invoke(
        main,
        ["run", str(point_turn_file), "--rover", str(rover), "--out", str(tmp_path / "x.mcap")],
    )
    assert result.exit_code == 2
    assert "tiny.yaml" in result.stderr and "wheels" in result.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_missing_sequence_file_is_a_usage_error(tmp_path):
    result = CliRunner().invoke(main, ["run", str(tmp_path / "nope.yaml")])
    assert result.exit_code == 2
    assert "nope.yaml" in result.stderr
    assert "Traceback" not in result.stderr


def test_saturation_option_only_for_sm(point_turn_file, tmp_path):
    result = CliRunner().invoke(
        main,
        [
            "run",
            str(point_turn_file),
            "--controller",
            "nm",
            "--saturation",
            "paper",
            "--out",
            str(tmp_path / "x.mcap"),
        ],
    )
    assert result.exit_code == 2
    assert "--saturation" in result.stderr


def test_to_takes_no_estimator_and_no_fault_detection(root, tmp_path):
    """`to` accepts --no-estimator and --no-fault-detection; the options reach the
    controller (they are in the summary) and a plan-only `to` carries no estimate."""
    seq = tmp_path / "short.yaml"
    seq.write_text(
        "name: short\nmode: point_turn\n"
        f"rover: {root / 'configs' / 'exomars.yaml'}\nduration: 4\n"
        "events:\n  - {t: 1, icr: [0.0, 0.0], speed: 0.0}\n"
    )
    for flag, key in (("--no-estimator", "estimator"), ("--no-fault-detection", "fault_detection")):
        summary = tmp_path / f"{key}.json"
        argv = ["run", str(seq), "--controller", "to", flag, "--out", str(tmp_path / f"{key}.mcap")]
        result = CliRunner().invoke(main, [*argv, "--summary", str(summary)])
        assert result.exit_code == 0, result.output
        s = json.loads(summary.read_text())
        assert s["controller_options"] == {key: False}
        assert ("estimate_error_deg" in s) == (key != "estimator")


def test_poles_command_reports_real_stable_poles():
    """Eq. 8 (docs/theory.md §5): the default gains give real poles inside the unit circle."""
    result = CliRunner().invoke(main, ["poles", "1.0", "4.0", "--json"])
    assert result.exit_code == 0
    info = json.loads(result.output)
    assert info["stable"] and info["no_overshoot"]
    assert all(abs(complex(*p)) < 1 for p in info["poles"])
    bad = json.loads(CliRunner().invoke(main, ["poles", "40", "1", "--json"]).output)
    assert not bad["stable"]
    table = CliRunner().invoke(main, ["poles", "1.0", "4.0"]).output
    assert "+0.7433" in table and "+0.3767" in table  # README: z = 0.743 and 0.377
    assert "stable (every |z| < 1): yes" in table
    assert "no overshoot (poles real and positive): yes" in table


def test_subprocess_version_help_and_run(tmp_path, point_turn_file):
    """The installed console script works as a real process."""
    exe = [sys.executable, "-m", "icrsync_cli"]
    version = subprocess.run([*exe, "--version"], capture_output=True, text=True, check=True)
    assert __version__ in version.stdout
    helptext = subprocess.run([*exe, "run", "--help"], capture_output=True, text=True, check=True)
    assert "--controller" in helptext.stdout and "--seed" in helptext.stdout
    out = tmp_path / "pt.mcap"
    summary = tmp_path / "pt.json"
    proc = subprocess.run(
        [*exe, "run", str(point_turn_file), "--out", str(out), "--summary", str(summary)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert out.stat().st_size <= 2_000_000  # a default point-turn log: at most 2 MB
    s = json.loads(summary.read_text())
    assert s["steering_rmse_deg"]["mean"] <= 0.05
    assert math.isfinite(s["drive_effort"])
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\x00\xff\xfe garbage")
    proc = subprocess.run([*exe, "run", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "bad.yaml" in proc.stderr


def test_cli_offers_every_controller():
    """The CLI's controller choices are the library's controllers."""
    from icrsync_cli.cli import CONTROLLER_NAMES
    from icrsync_cli.core.registry import CONTROLLERS

    assert list(CONTROLLER_NAMES) == list(CONTROLLERS)


def test_a_suite_is_refused_by_run_and_expanded_by_compare(root, tmp_path):
    """sequences/transitions.yaml lists one file per mode: run refuses it with a
    hint, compare runs every listed sequence."""
    suite = root / "sequences" / "transitions.yaml"
    result = CliRunner().invoke(main, ["run", str(suite), "--out", str(tmp_path / "x.mcap")])
    assert result.exit_code == 2 and "icrsync compare" in result.stderr
    assert not (tmp_path / "x.mcap").exists()
    from icrsync_cli.inputs.config import load_suite

    names = [p.name for p in load_suite(suite)]
    assert names == ["transitions_point_turn.yaml", "transitions_ackermann.yaml"]


def test_run_log_opens_in_foxglove(ackermann_log, root):
    """Foxglove issue: the log of `run` carries /tf, /scene and /rover/path with
    Foxglove's built-in schema names and json encoding; every message validates
    against the schema registered in the file; each wheel frame's origin is the
    wheel position of the rover file; stamps equal log_time."""
    import yaml

    out, _, _ = ackermann_log
    expected = {
        "/tf": "foxglove.FrameTransform",
        "/scene": "foxglove.SceneUpdate",
        "/rover/path": "foxglove.PosesInFrame",
    }
    seen = {}
    with open(out, "rb") as f:
        reader = make_reader(f)
        validators = {}
        for schema, channel, message in reader.iter_messages(topics=list(expected)):
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            seen[channel.topic] = schema.name
            if channel.topic not in validators:
                validators[channel.topic] = jsonschema.Draft202012Validator(json.loads(schema.data))
            msg = json.loads(message.data)
            validators[channel.topic].validate(msg)
            stamps = [msg["timestamp"]] if "timestamp" in msg else []
            stamps += [e["timestamp"] for e in msg.get("entities", [])]
            assert stamps
            for stamp in stamps:
                assert stamp["sec"] * 10**9 + stamp["nsec"] == message.log_time
            if channel.topic == "/tf":
                seen.setdefault("tf", []).append(msg)
    assert {k: v for k, v in seen.items() if k in expected} == expected
    wheels = yaml.safe_load((root / "configs" / "exomars.yaml").read_text())["wheels"]
    by_frame = {}
    for tf in seen["tf"]:
        by_frame.setdefault(tf["child_frame_id"], tf)
    assert by_frame["base_link"]["parent_frame_id"] == "odom"
    for w in wheels:
        tf = by_frame[f"wheel_{w['name']}"]
        assert tf["parent_frame_id"] == "base_link"
        assert tf["translation"]["x"] == pytest.approx(w["x"])
        assert tf["translation"]["y"] == pytest.approx(w["y"])
        assert tf["translation"]["z"] == pytest.approx(0.0)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["run", "sequences/point_turn.yaml", "--seed", "-1"], "--seed"),
        (["run", "sequences/point_turn.yaml", "--scene-hz", "nan"], "--scene-hz"),
        (["plot", "missing.mcap"], "missing.mcap"),
        (["sweep", "sequences/point_turn.yaml", "--runs", "1", "--vary", "foo=1:2"], "--vary"),
        (["compare", "xx"], "xx"),
        (["run", "sequences/point_turn.yaml", "--controller", "nm", "--no-estimator"], "sm and to"),
        (["sweep", "sequences/point_turn.yaml", "--runs", "1", "--no-estimator"], "sm and to"),
    ],
)
def test_bad_options_are_one_line_with_exit_2(root, argv, needle):
    """Numeric and choice options are bad input too: one line, exit 2, no usage dump."""
    proc = subprocess.run(
        [sys.executable, "-m", "icrsync_cli", *argv], capture_output=True, text=True, cwd=root
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
