"""Tests of the YAML edge layer, :mod:`icrsync_cli.inputs.config`.

The bulk is one table of bad inputs, one row per kind of mistake, each checked for
the exception type, the message and the key path it names. Then the shipped files are
checked against the paper's Tables I and II, and a hypothesis fuzz test makes sure
arbitrary parsed YAML only ever raises :class:`ConfigError`.
"""

from __future__ import annotations

import math
import os
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from icrsync_cli.core.model import (
    ContactParams,
    ControllerGains,
    DriveLimits,
    Event,
    Fault,
    SensorNoise,
    SteeringLimits,
    Wheel,
)
from icrsync_cli.inputs.config import (
    ConfigError,
    default_rover,
    load_rover,
    load_sequence,
    rover_from_dict,
    sequence_from_dict,
)

REPO = Path(__file__).parent.parent
EXOMARS = REPO / "configs" / "exomars.yaml"
ACKERMANN_SEQ = REPO / "sequences" / "ackermann.yaml"
POINT_TURN_SEQ = REPO / "sequences" / "point_turn.yaml"

INF = math.inf
NAN = math.nan

# ---------------------------------------------------------------------------------------
# Base documents that the table mutates


def base_rover() -> dict[str, Any]:
    """A valid rover: the Table II breadboard without optional blocks."""
    return {
        "name": "test-rover",
        "wheels": [
            {"name": "FL", "x": 0.68, "y": 0.60},
            {"name": "FR", "x": 0.68, "y": -0.60},
            {"name": "CL", "x": 0.0, "y": 0.60},
            {"name": "CR", "x": 0.0, "y": -0.60},
            {"name": "RL", "x": -0.68, "y": 0.60},
            {"name": "RR", "x": -0.68, "y": -0.60},
        ],
        "steering": {"max_rate": 0.16, "max_accel": 0.0302},
        "controller": {"rate_hz": 5, "kv": 0.5, "ka": 3.0, "repulsion": 0.5},
        "sensors": {"angle_noise": 0.0, "rate_noise": 0.0},
        "contact": {"lateral_stiffness": 2000.0},
        "drive": {"max_speed": 0.05, "max_accel": 0.01},
        "faults": [{"wheel": "CL", "kind": "blocked", "t": 45.0}],
    }


def base_point_turn() -> dict[str, Any]:
    """A valid point-turn sequence (rover key filled in by the runner)."""
    return {
        "name": "pt",
        "mode": "point_turn",
        "events": [
            {"t": 1, "icr": [0.0, 0.0], "speed": 0.0},
            {"t": 10, "icr": [1.0, 0.0], "speed": 0.01},
            {"t": 30, "icr": [-1.0, 0.0], "speed": -0.01},
        ],
    }


def base_ackermann() -> dict[str, Any]:
    """A valid Ackermann sequence (rover key filled in by the runner)."""
    return {
        "name": "ack",
        "mode": "ackermann",
        "events": [
            {"t": 1, "icr": [0.0, INF], "speed": 0.02},
            {"t": 10, "icr": [0.0, 0.7], "speed": 0.02},
            {"t": 20, "icr": [0.0, -0.7], "speed": 0.02},
        ],
    }


# ---------------------------------------------------------------------------------------
# The table

Mutator = Callable[[Any, Path], Any]


@dataclass(frozen=True)
class Case:
    """One bad input.

    ``target`` is ``rover``, ``pt`` (point-turn sequence) or ``ack``. ``payload`` is
    raw file content (bytes) or a function ``f(doc, tmp_path)`` that edits the base
    document in place or returns a replacement. ``key`` is the expected key path.
    """

    id: str
    target: str
    payload: bytes | Mutator
    key: str
    match: str


def setv(path: str, value: Any) -> Mutator:
    """Set ``a.b[2].c`` in the document to ``value``."""

    def f(doc: Any, tmp: Path) -> None:
        parts = path.replace("[", ".[").split(".")
        node = doc
        for p in parts[:-1]:
            node = node[int(p[1:-1])] if p.startswith("[") else node[p]
        last = parts[-1]
        if last.startswith("["):
            node[int(last[1:-1])] = value
        else:
            node[last] = value

    return f


def delv(path: str) -> Mutator:
    """Delete ``a.b`` from the document."""

    def f(doc: Any, tmp: Path) -> None:
        parts = path.split(".")
        node = doc
        for p in parts[:-1]:
            node = node[p]
        del node[parts[-1]]

    return f


def rename(path: str, new: str) -> Mutator:
    """Rename key ``a.b`` to ``a.new`` (a typo)."""

    def f(doc: Any, tmp: Path) -> None:
        parts = path.split(".")
        node = doc
        for p in parts[:-1]:
            node = node[p]
        node[new] = node.pop(parts[-1])

    return f


def events(*evs: tuple[float, Any, float]) -> Mutator:
    """Replace the events with ``(t, icr, speed)`` rows."""
    return setv("events", [{"t": t, "icr": list(icr), "speed": s} for t, icr, s in evs])


def rover_path_dir(doc: Any, tmp: Path) -> None:
    (tmp / "adir").mkdir()
    doc["rover"] = "adir"


def rover_path_loop(doc: Any, tmp: Path) -> None:
    os.symlink(tmp / "loop_b.yaml", tmp / "loop_a.yaml")
    os.symlink(tmp / "loop_a.yaml", tmp / "loop_b.yaml")
    doc["rover"] = "loop_a.yaml"


def collinear(doc: Any, tmp: Path) -> None:
    doc["wheels"] = [{"name": f"W{i}", "x": 0.5 * i, "y": 0.25 * i} for i in range(4)]
    doc["faults"] = []


def too_many_wheels(doc: Any, tmp: Path) -> None:
    doc["wheels"] = [{"name": f"W{i}", "x": (i % 8) * 0.1, "y": (i // 8) * 0.1} for i in range(65)]
    doc["faults"] = []


WHEEL0 = {"name": "FL", "x": 0.68, "y": 0.60}

CASES = [
    # --- whole-file problems ----------------------------------------------------------
    Case("yaml-syntax", "rover", b"name: x\nwheels: [1, 2\nsteering: {}\n", "", r"line \d+"),
    Case("doc-list", "rover", b"- 1\n- 2\n", "", "expected a mapping at the top level, got list"),
    Case("doc-scalar", "rover", b"hello\n", "", "top level, got string 'hello'"),
    Case("python-tag", "rover", b"!!python/object/apply:os.system ['true']\n", "", "tag"),
    Case("python-tag-nested", "rover", b"name: !!python/name:os.system\n", "", "tag"),
    Case("empty-file", "rover", b"", "", "empty"),
    Case("comments-only", "rover", b"# nothing here\n", "", "empty"),
    Case("binary-garbage", "rover", b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x01", "", "UTF-8"),
    Case("nul-byte", "rover", b"name: a\x00b\n", "", "not a YAML text file"),
    Case("two-documents", "rover", b"a: 1\n---\nb: 2\n", "", "single document"),
    Case("non-string-key", "rover", b"1: 2\n", "", "keys must be strings"),
    # --- rover keys -------------------------------------------------------------------
    Case(
        "unknown-top-key",
        "rover",
        rename("steering", "steerin"),
        "steerin",
        "did you mean 'steering'",
    ),
    Case(
        "unknown-nested-key",
        "rover",
        rename("steering.max_rate", "max_rat"),
        "steering.max_rat",
        "did you mean 'max_rate'",
    ),
    Case(
        "unknown-key-no-match",
        "rover",
        setv("colour", "red"),
        "colour",
        "allowed keys: name, wheels",
    ),
    Case("missing-name", "rover", delv("name"), "name", "required key is missing"),
    Case("missing-steering", "rover", delv("steering"), "steering", "required key is missing"),
    Case(
        "missing-max-accel",
        "rover",
        delv("steering.max_accel"),
        "steering.max_accel",
        "required key is missing",
    ),
    Case(
        "missing-wheel-y",
        "rover",
        setv("wheels[2]", {"name": "CL", "x": 0.0}),
        "wheels[2].y",
        "required key is missing",
    ),
    Case(
        "name-not-string",
        "rover",
        setv("name", 123),
        "name",
        "expected a rover name.*got integer 123",
    ),
    Case("name-bad-chars", "rover", setv("name", "../etc/passwd"), "name", "letters, digits"),
    Case(
        "steering-not-mapping",
        "rover",
        setv("steering", 5),
        "steering",
        "expected a mapping, got integer 5",
    ),
    Case(
        "controller-null",
        "rover",
        setv("controller", None),
        "controller",
        "expected a mapping, got null",
    ),
    Case(
        "wheels-not-list", "rover", setv("wheels", {"FL": 1}), "wheels", "expected a list of wheels"
    ),
    Case(
        "wheel-not-mapping",
        "rover",
        setv("wheels[1]", "FR"),
        "wheels[1]",
        "expected a mapping, got string",
    ),
    Case(
        "wheel-name-empty",
        "rover",
        setv("wheels[0].name", ""),
        "wheels[0].name",
        "wheel name '' must be",
    ),
    Case(
        "string-for-number",
        "rover",
        setv("wheels[3].x", "zero"),
        "wheels[3].x",
        "expected a number, got string 'zero'",
    ),
    Case(
        "exponent-string",
        "rover",
        setv("steering.max_accel", "3e-2"),
        "steering.max_accel",
        r"1\.0e\+3",
    ),
    Case(
        "bool-for-number",
        "rover",
        setv("steering.max_rate", True),
        "steering.max_rate",
        "expected a number, got boolean",
    ),
    Case(
        "null-for-number",
        "rover",
        setv("controller.kv", None),
        "controller.kv",
        "expected a number, got null",
    ),
    Case(
        "list-for-number",
        "rover",
        setv("wheels[0].y", [1, 2]),
        "wheels[0].y",
        "expected a number, got list",
    ),
    Case("nan-limit", "rover", setv("steering.max_accel", NAN), "steering.max_accel", "NaN"),
    Case(
        "inf-coordinate", "rover", setv("wheels[0].x", INF), "wheels[0].x", "finite number, got inf"
    ),
    Case(
        "neg-inf-noise",
        "rover",
        setv("sensors.angle_noise", -INF),
        "sensors.angle_noise",
        "finite number, got -inf",
    ),
    Case(
        "negative-max-rate",
        "rover",
        setv("steering.max_rate", -0.1),
        "steering.max_rate",
        r"must be > 0 rad/s .*got -0\.1",
    ),
    Case(
        "zero-max-accel",
        "rover",
        setv("steering.max_accel", 0),
        "steering.max_accel",
        "must be > 0",
    ),
    Case(
        "huge-max-rate",
        "rover",
        setv("steering.max_rate", 1e6),
        "steering.max_rate",
        "must be <= 100",
    ),
    Case(
        "huge-rate-hz",
        "rover",
        setv("controller.rate_hz", 1e9),
        "controller.rate_hz",
        "must be <= 1000 Hz",
    ),
    Case(
        "zero-rate-hz", "rover", setv("controller.rate_hz", 0), "controller.rate_hz", "must be > 0"
    ),
    Case(
        "huge-int-coordinate",
        "rover",
        setv("wheels[5].y", 10**400),
        "wheels[5].y",
        "must be <= 100 m",
    ),
    Case("zero-gain", "rover", setv("controller.ka", 0.0), "controller.ka", "must be > 0"),
    Case(
        "negative-repulsion",
        "rover",
        setv("controller.repulsion", -1),
        "controller.repulsion",
        "must be >= 0",
    ),
    Case(
        "huge-noise", "rover", setv("sensors.rate_noise", 2.0), "sensors.rate_noise", "must be <= 1"
    ),
    Case(
        "zero-stiffness",
        "rover",
        setv("contact.lateral_stiffness", 0),
        "contact.lateral_stiffness",
        "must be > 0",
    ),
    Case("zero-drive-accel", "rover", setv("drive.max_accel", 0), "drive.max_accel", "must be > 0"),
    Case(
        "negative-drive-speed",
        "rover",
        setv("drive", {"max_speed": -0.05}),
        "drive.max_speed",
        "must be > 0",
    ),
    Case("drive-not-number", "rover", setv("drive.max_speed", "fast"), "drive.max_speed", "number"),
    Case(
        "drive-unknown-key", "rover", setv("drive.max_jerk", 1.0), "drive.max_jerk", "unknown key"
    ),
    Case("drive-not-mapping", "rover", setv("drive", [0.05]), "drive", "mapping"),
    Case(
        "angle-out-of-range", "rover", setv("steering.max_angle", 2.0), "steering.max_angle", "pi/2"
    ),
    Case(
        "angle-min-ge-max",
        "rover",
        setv("steering", {"max_rate": 0.1, "max_accel": 0.1, "min_angle": 0.5, "max_angle": 0.2}),
        "steering.max_angle",
        "less than max_angle",
    ),
    Case(
        "too-few-wheels",
        "rover",
        setv("wheels", [WHEEL0, {"name": "FR", "x": 0.68, "y": -0.6}]),
        "wheels",
        "at least 3 wheels, got 2",
    ),
    Case("too-many-wheels", "rover", too_many_wheels, "wheels", "at most 64 wheels, got 65"),
    Case(
        "duplicate-wheel-name",
        "rover",
        setv("wheels[3].name", "FL"),
        "wheels[3].name",
        "duplicate wheel name 'FL'",
    ),
    Case(
        "coincident-wheels",
        "rover",
        setv("wheels[2]", {"name": "XX", "x": 0.68, "y": 0.6000000001}),
        "wheels[2]",
        "coincides with wheels\\[0\\]",
    ),
    Case("collinear-wheels", "rover", collinear, "wheels", "one line"),
    # --- faults -----------------------------------------------------------------------
    Case(
        "faults-not-list",
        "rover",
        setv("faults", {"wheel": "CL"}),
        "faults",
        "expected a list of faults",
    ),
    Case(
        "fault-bad-kind",
        "rover",
        setv("faults[0].kind", "bloked"),
        "faults[0].kind",
        "did you mean 'blocked'",
    ),
    Case(
        "fault-unknown-wheel",
        "rover",
        setv("faults[0].wheel", "XL"),
        "faults[0].wheel",
        "no wheel named 'XL'",
    ),
    Case(
        "fault-slow-no-scale",
        "rover",
        setv("faults[0]", {"wheel": "FR", "kind": "slow", "t": 3}),
        "faults[0].rate_scale",
        "required for a 'slow' fault",
    ),
    Case(
        "fault-scale-not-slow",
        "rover",
        setv("faults[0].rate_scale", 0.5),
        "faults[0].rate_scale",
        "only allowed for a 'slow' fault",
    ),
    Case(
        "fault-scale-one",
        "rover",
        setv("faults[0]", {"wheel": "FR", "kind": "slow", "t": 3, "rate_scale": 1.0}),
        "faults[0].rate_scale",
        "must be < 1",
    ),
    Case(
        "fault-dropout-no-until",
        "rover",
        setv("faults[0]", {"wheel": "RR", "kind": "dropout", "t": 60}),
        "faults[0].until",
        "required for a 'dropout' fault",
    ),
    Case(
        "fault-until-before-t",
        "rover",
        setv("faults[0]", {"wheel": "RR", "kind": "dropout", "t": 60, "until": 60}),
        "faults[0].until",
        "later than t = 60",
    ),
    Case("fault-negative-t", "rover", setv("faults[0].t", -1.0), "faults[0].t", "must be >= 0"),
    # --- sequence keys ----------------------------------------------------------------
    Case("mode-typo", "pt", setv("mode", "point-turn"), "mode", "did you mean 'point_turn'"),
    Case("mode-unknown", "pt", setv("mode", "crab"), "mode", "use one of point_turn, ackermann"),
    Case("unknown-seq-key", "pt", rename("events", "evnts"), "evnts", "did you mean 'events'"),
    Case("missing-events", "pt", delv("events"), "events", "required key is missing"),
    Case("empty-events", "pt", setv("events", []), "events", "at least one"),
    Case("seq-name-path", "pt", setv("name", "a/b"), "name", "used in file names"),
    Case(
        "event-unknown-key",
        "pt",
        setv("events[0]", {"t": 1, "icrs": [0, 0], "speed": 0}),
        "events[0].icrs",
        "did you mean 'icr'",
    ),
    Case(
        "event-missing-speed",
        "pt",
        setv("events[1]", {"t": 10, "icr": [1, 0]}),
        "events[1].speed",
        "required key is missing",
    ),
    Case(
        "events-out-of-order",
        "pt",
        setv("events[2].t", 5),
        "events[2].t",
        "later than events\\[1\\].t = 10",
    ),
    Case(
        "events-duplicate-time", "pt", setv("events[2].t", 10), "events[2].t", "duplicate time 10"
    ),
    Case("event-negative-t", "pt", setv("events[0].t", -1), "events[0].t", "must be >= 0"),
    Case("event-huge-t", "pt", setv("events[2].t", 1e7), "events[2].t", "must be <= 100000 s"),
    Case("event-bool-t", "pt", setv("events[1].t", False), "events[1].t", "got boolean"),
    Case(
        "event-huge-speed", "pt", setv("events[1].speed", 1e3), "events[1].speed", "must be <= 100"
    ),
    Case(
        "icr-not-list",
        "pt",
        setv("events[1].icr", "1, 0"),
        "events[1].icr",
        "expected a list \\[x, y\\]",
    ),
    Case(
        "icr-three-numbers",
        "pt",
        setv("events[1].icr", [1, 0, 0]),
        "events[1].icr",
        "exactly two numbers",
    ),
    Case(
        "icr-string-element",
        "pt",
        setv("events[1].icr", [1, "a"]),
        "events[1].icr",
        "y coordinate: expected a number",
    ),
    Case("icr-nan", "ack", setv("events[1].icr", [NAN, 0.7]), "events[1].icr", "x is NaN"),
    Case(
        "icr-inf-point-turn",
        "pt",
        setv("events[1].icr", [0.0, INF]),
        "events[1].icr",
        "only possible in ackermann mode",
    ),
    Case(
        "icr-both-inf",
        "ack",
        setv("events[1].icr", [INF, INF]),
        "events[1].icr",
        "both coordinates are infinite",
    ),
    Case("icr-huge", "ack", setv("events[1].icr", [1e12, 0.7]), "events[1].icr", "write .inf"),
    Case(
        "icr-on-wheel",
        "pt",
        events((1, (0, 0), 0), (10, (0.68, 0.6), 0.01)),
        "events[1].icr",
        "on wheel FL",
    ),
    Case(
        "pt-target-outside-strip",
        "pt",
        events((1, (0, 0), 0), (10, (0.0, 0.9), 0.01)),
        "events[1].icr",
        "not reachable",
    ),
    Case(
        "pt-target-0.7",
        "pt",
        events((1, (0, 0), 0), (10, (0.0, 0.7), 0.01)),
        "events[1].icr",
        "not reachable",
    ),
    Case(
        "ack-target-inside-strip",
        "ack",
        events((1, (0, INF), 0), (10, (0.0, 0.3), 0.01)),
        "events[1].icr",
        "not reachable",
    ),
    Case(
        "duration-before-last", "pt", setv("duration", 30), "duration", "later than the last event"
    ),
    Case("duration-huge", "pt", setv("duration", 1e12), "duration", "must be <= 100000 s"),
    Case("duration-bool", "pt", setv("duration", True), "duration", "got boolean"),
    Case("duration-string", "pt", setv("duration", "3 min"), "duration", "got string"),
    # --- the rover: path --------------------------------------------------------------
    Case("rover-path-missing", "pt", setv("rover", "nope/rover.yaml"), "rover", "not found"),
    Case("rover-path-directory", "pt", rover_path_dir, "rover", "is a directory"),
    Case("rover-path-loop", "pt", rover_path_loop, "rover", "symlink loop"),
    Case("rover-path-not-string", "pt", setv("rover", 5), "rover", "expected a rover file path"),
    Case("rover-path-empty", "pt", setv("rover", ""), "rover", "is empty"),
]


def run_case(case: Case, tmp_path: Path) -> ConfigError:
    """Write the case's files under ``tmp_path``, load them, return the ConfigError."""
    rover_file = tmp_path / "rover.yaml"
    if case.target == "rover":
        target_file = rover_file
        doc: Any = base_rover()
    else:
        rover_file.write_text(yaml.safe_dump(base_rover()), encoding="utf-8")
        target_file = tmp_path / "seq.yaml"
        doc = base_point_turn() if case.target == "pt" else base_ackermann()
        doc["rover"] = "rover.yaml"
    if isinstance(case.payload, bytes):
        target_file.write_bytes(case.payload)
    else:
        new = case.payload(doc, tmp_path)
        doc = doc if new is None else new
        target_file.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    loader = load_rover if case.target == "rover" else load_sequence
    with pytest.raises(ConfigError, match=case.match) as info:
        loader(target_file)
    err = info.value
    assert err.path == str(target_file)
    return err


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, tmp_path: Path) -> None:
    """Each kind of bad input gives a one-line ConfigError naming the right key."""
    err = run_case(case, tmp_path)
    assert err.key == case.key, str(err)
    assert "\n" not in str(err)
    prefix = f"{err.path}: {err.key}: " if err.key else f"{err.path}: "
    assert str(err) == prefix + err.message


def test_case_table_is_large_and_unique() -> None:
    assert len(CASES) >= 45
    assert len({c.id for c in CASES}) == len(CASES)


# ---------------------------------------------------------------------------------------
# Errors that need more than one file or a special call


def test_periods_bound_uses_rover_rate(tmp_path: Path) -> None:
    """``duration * rate_hz`` beyond 2e6 periods is refused, stating the bound."""
    rover = base_rover()
    rover["controller"]["rate_hz"] = 1000
    (tmp_path / "rover.yaml").write_text(yaml.safe_dump(rover), encoding="utf-8")
    seq = base_point_turn() | {"rover": "rover.yaml", "duration": 5000}
    (tmp_path / "seq.yaml").write_text(yaml.safe_dump(seq), encoding="utf-8")
    with pytest.raises(ConfigError, match="2000000") as info:
        load_sequence(tmp_path / "seq.yaml")
    assert info.value.key == "duration"


def test_error_in_referenced_rover_names_rover_file(tmp_path: Path) -> None:
    rover = base_rover()
    rover["steering"]["max_rate"] = -1
    (tmp_path / "r.yaml").write_text(yaml.safe_dump(rover), encoding="utf-8")
    seq = base_point_turn() | {"rover": "r.yaml"}
    (tmp_path / "seq.yaml").write_text(yaml.safe_dump(seq), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_sequence(tmp_path / "seq.yaml")
    assert info.value.key == "steering.max_rate"
    assert info.value.path == str(tmp_path / "r.yaml")


def test_rover_file_missing_directory_and_loop(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found") as info:
        load_rover(tmp_path / "none.yaml")
    assert info.value.key == ""
    with pytest.raises(ConfigError, match="is a directory"):
        load_rover(tmp_path)
    os.symlink(tmp_path / "b", tmp_path / "a")
    os.symlink(tmp_path / "a", tmp_path / "b")
    with pytest.raises(ConfigError, match="symlink loop"):
        load_rover(tmp_path / "a")


def test_dict_entry_points_reject_non_mappings() -> None:
    with pytest.raises(ConfigError, match="top level") as info:
        rover_from_dict([1, 2], "<test>")
    assert (info.value.path, info.value.key) == ("<test>", "")
    with pytest.raises(ConfigError, match="top level"):
        sequence_from_dict("x", "<test>", default_rover())


def test_error_format_and_pickle() -> None:
    """``str`` is ``path: key: message`` on one line; ``key`` omitted when empty."""
    e = ConfigError("r.yaml", "steering.max_rate", "must be > 0, got -0.1")
    assert str(e) == "r.yaml: steering.max_rate: must be > 0, got -0.1"
    assert str(ConfigError("r.yaml", "", "file is empty")) == "r.yaml: file is empty"
    assert str(ConfigError("r.yaml", "k", "two\nlines")) == "r.yaml: k: two lines"
    back = pickle.loads(pickle.dumps(e))
    assert (back.path, back.key, back.message) == (e.path, e.key, e.message)


# ---------------------------------------------------------------------------------------
# Shipped files and defaults


def test_exomars_matches_table_ii() -> None:
    """configs/exomars.yaml is the breadboard of the paper's Table II.

    Width 1.2 m and length 1.36 m as track and wheelbase (docs/theory.md §12), Omega_max
    0.16 rad/s, A_max 0.0302 rad/s^2; controller at 5 Hz.
    """
    r = load_rover(EXOMARS)
    assert r.name == "exomars-breadboard"
    assert r.wheels == (
        Wheel("FL", 0.68, 0.60),
        Wheel("FR", 0.68, -0.60),
        Wheel("CL", 0.0, 0.60),
        Wheel("CR", 0.0, -0.60),
        Wheel("RL", -0.68, 0.60),
        Wheel("RR", -0.68, -0.60),
    )
    assert r.steering == SteeringLimits(max_rate=0.16, max_accel=0.0302)
    assert r.steering.min_angle == -math.pi / 2
    assert r.steering.max_angle == math.pi / 2
    assert r.controller == ControllerGains()
    assert r.controller.T == pytest.approx(0.2)
    assert r.sensors == SensorNoise()
    assert r.contact == ContactParams()
    assert r.faults == ()
    width = max(w.y for w in r.wheels) - min(w.y for w in r.wheels)
    length = max(w.x for w in r.wheels) - min(w.x for w in r.wheels)
    assert (width, length) == pytest.approx((1.2, 1.36))


def test_default_rover_equals_exomars_file() -> None:
    assert default_rover() == load_rover(EXOMARS)
    assert isinstance(default_rover().controller.rate_hz, float)


def test_ackermann_sequence_matches_table_i() -> None:
    """sequences/ackermann.yaml is the Ackermann column of the paper's Table I."""
    seq, rover, path = load_sequence(ACKERMANN_SEQ)
    rows = [
        (1, (0.0, INF), 0.02),
        (10, (0.0, 0.70), 0.02),
        (20, (0.0, -0.70), 0.02),
        (40, (0.0, 0.70), 0.02),
        (60, (0.0, -0.70), 0.02),
        (80, (0.92, 1.09), 0.02),
        (100, (-0.92, 1.09), 0.02),
        (120, (0.92, -1.09), 0.02),
        (140, (-0.92, -1.09), 0.02),
        (160, (0.0, INF), 0.02),
        (170, (0.0, INF), 0.0),
    ]
    assert seq.events == tuple(Event(float(t), icr, s) for t, icr, s in rows)
    assert (seq.name, seq.mode) == ("ackermann", "ackermann")
    assert seq.duration == 190.0  # default: last event + 20 s
    assert seq.rover == "../configs/exomars.yaml"
    assert path == EXOMARS.resolve()
    assert rover == default_rover()


def test_point_turn_sequence_matches_table_i() -> None:
    """sequences/point_turn.yaml is the point-turn column of the paper's Table I."""
    seq, rover, path = load_sequence(POINT_TURN_SEQ)
    rows = [
        (1, (0.0, 0.0), 0.0),
        (10, (1.0, 0.0), 0.01),
        (30, (-1.0, 0.0), -0.01),
        (60, (1.0, 0.30), 0.01),
        (90, (-1.0, -0.30), -0.01),
        (130, (0.0, 0.0), 0.01),
        (150, (0.0, 0.0), 0.0),
    ]
    assert seq.events == tuple(Event(float(t), icr, s) for t, icr, s in rows)
    assert (seq.name, seq.mode) == ("point_turn", "point_turn")
    assert seq.duration == 170.0
    assert path == EXOMARS.resolve()
    assert rover == default_rover()


def test_defaults_applied() -> None:
    """Absent optional keys take the dataclass defaults."""
    d = base_rover()
    for k in ("controller", "sensors", "contact", "drive", "faults"):
        del d[k]
    r = rover_from_dict(d, "<test>")
    assert r.drive == DriveLimits()
    # The defaults ramp the breadboard's 0.02 m/s drive (Table I) to rest in 2 s.
    assert 0.02 / r.drive.max_accel == pytest.approx(2.0)
    assert r.controller == ControllerGains()
    assert r.sensors == SensorNoise()
    assert r.contact == ContactParams()
    assert r.faults == ()
    assert r.steering.min_angle == -math.pi / 2
    d["controller"] = {"kv": 2.0}
    r = rover_from_dict(d, "<test>")
    assert r.controller == ControllerGains(kv=2.0)


def test_angle_limits_snap_to_half_pi() -> None:
    d = base_rover()
    d["steering"] |= {"min_angle": -1.5707963, "max_angle": math.pi / 2 + 5e-7}
    s = rover_from_dict(d, "<test>").steering
    assert (s.min_angle, s.max_angle) == (-math.pi / 2, math.pi / 2)
    d["steering"] |= {"min_angle": -1.0, "max_angle": 1.2}
    s = rover_from_dict(d, "<test>").steering
    assert (s.min_angle, s.max_angle) == (-1.0, 1.2)


def test_faults_parsed() -> None:
    d = base_rover()
    d["faults"] = [
        {"wheel": "CL", "kind": "blocked", "t": 45.0},
        {"wheel": "FR", "kind": "slow", "t": 30, "rate_scale": 0.3},
        {"wheel": "RR", "kind": "dropout", "t": 60.0, "until": 62.0},
    ]
    assert rover_from_dict(d, "<test>").faults == (
        Fault("CL", "blocked", 45.0),
        Fault("FR", "slow", 30.0, rate_scale=0.3),
        Fault("RR", "dropout", 60.0, until=62.0),
    )


def test_rover_override_and_builtin_default(tmp_path: Path) -> None:
    other = base_rover() | {"name": "other"}
    (tmp_path / "other.yaml").write_text(yaml.safe_dump(other), encoding="utf-8")
    seq = base_point_turn() | {"rover": "does-not-exist.yaml"}
    (tmp_path / "seq.yaml").write_text(yaml.safe_dump(seq), encoding="utf-8")
    s, r, p = load_sequence(tmp_path / "seq.yaml", rover_override=tmp_path / "other.yaml")
    assert r.name == "other"
    assert p == (tmp_path / "other.yaml").resolve()
    assert s.rover == "does-not-exist.yaml"

    (tmp_path / "seq2.yaml").write_text(yaml.safe_dump(base_point_turn()), encoding="utf-8")
    s, r, p = load_sequence(str(tmp_path / "seq2.yaml"))
    assert (r, p, s.rover) == (default_rover(), None, None)
    assert s.duration == 50.0


def test_ackermann_icr_at_infinity_forms() -> None:
    """``[0, .inf]`` and ``[0, -.inf]`` are the same straight-ahead ICR (docs/theory.md §2)."""
    d = base_ackermann()
    d["events"].append({"t": 30, "icr": [0.0, -INF], "speed": 0.0})
    d["events"].insert(0, {"t": 0, "icr": [0.0, INF], "speed": 0.0})
    d["events"][3]["icr"] = [0.0, INF]
    s = sequence_from_dict(d, "<test>", default_rover())
    assert s.events[-1].icr == (0.0, -INF)


# ---------------------------------------------------------------------------------------
# Fuzz: arbitrary parsed YAML only ever raises ConfigError

ROVER_KEYS = [
    "name", "wheels", "steering", "controller", "sensors", "contact", "drive", "faults",
]  # fmt: skip
INNER_KEYS = [
    "name", "x", "y", "max_rate", "max_accel", "min_angle", "max_angle", "rate_hz", "kv",
    "ka", "repulsion", "angle_noise", "rate_noise", "lateral_stiffness", "wheel", "kind",
    "t", "until", "rate_scale", "icr", "speed", "max_speed",
]  # fmt: skip
SEQ_KEYS = ["name", "mode", "rover", "duration", "events"]

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.5, 0.6, 0.68, 1e9, "FL", "CL", "slow", "point_turn"]),
    st.text(max_size=8),
)
keys = st.one_of(st.sampled_from(ROVER_KEYS + INNER_KEYS + SEQ_KEYS), st.text(max_size=6))
yaml_values = st.recursive(
    scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=7), st.dictionaries(keys, kids, max_size=6)),
    max_leaves=12,
)


def _mutate(doc: Any, path: list[int], value: Any) -> Any:
    """Replace (or, for a dict, add to) the node chosen by ``path`` with ``value``."""
    if not path or not isinstance(doc, (dict, list)) or not doc:
        return value
    if isinstance(doc, dict):
        ks = list(doc)
        k = ks[path[0] % len(ks)]
        doc[k] = _mutate(doc[k], path[1:], value)
    else:
        i = path[0] % len(doc)
        doc[i] = _mutate(doc[i], path[1:], value)
    return doc


mutation = st.tuples(st.lists(st.integers(0, 20), max_size=4), yaml_values)
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


ROVER = default_rover()


@st.composite
def rover_docs(draw: st.DrawFn) -> Any:
    """Arbitrary values, mappings with rover keys, or the base rover with one node changed."""
    kind = draw(st.integers(0, 2))
    if kind == 0:
        return draw(yaml_values)
    if kind == 1:
        return draw(st.dictionaries(st.sampled_from(ROVER_KEYS), yaml_values, max_size=7))
    return _mutate(base_rover(), *draw(mutation))


@st.composite
def sequence_docs(draw: st.DrawFn) -> Any:
    """As :func:`rover_docs`, for sequences of either mode."""
    kind = draw(st.integers(0, 2))
    if kind == 0:
        return draw(yaml_values)
    if kind == 1:
        return draw(st.dictionaries(st.sampled_from(SEQ_KEYS), yaml_values, max_size=5))
    base = draw(st.sampled_from([base_point_turn, base_ackermann]))()
    return _mutate(base, *draw(mutation))


@FUZZ
@given(rover_docs())
def test_fuzz_rover_from_dict(doc: Any) -> None:
    """``rover_from_dict`` returns a Rover or raises ConfigError, nothing else."""
    try:
        rover_from_dict(doc, "<fuzz>")
    except ConfigError as e:
        assert "\n" not in str(e)


@FUZZ
@given(sequence_docs())
def test_fuzz_sequence_from_dict(doc: Any) -> None:
    """``sequence_from_dict`` returns a Sequence or raises ConfigError, nothing else."""
    try:
        sequence_from_dict(doc, "<fuzz>", ROVER)
    except ConfigError as e:
        assert "\n" not in str(e)


finite = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(
    st.sampled_from(["point_turn", "ackermann"]),
    st.lists(
        st.tuples(
            st.one_of(finite, st.sampled_from([INF, -INF, 0.0, 0.6, -0.6, 0.68, -0.68])),
            st.one_of(finite, st.sampled_from([INF, -INF, 0.0, 0.6, -0.6, 0.68, -0.68])),
        ),
        min_size=1,
        max_size=5,
    ),
)
def test_fuzz_sequence_icrs(mode: str, icrs: list[tuple[float, float]]) -> None:
    """Plausible sequences with random ICRs: loaded or refused, never a crash."""
    doc = {
        "name": "fuzz",
        "mode": mode,
        "events": [{"t": i, "icr": list(icr), "speed": 0.0} for i, icr in enumerate(icrs)],
    }
    try:
        s = sequence_from_dict(doc, "<fuzz>", ROVER)
    except ConfigError as e:
        assert e.key.startswith("events[")
    else:
        assert len(s.events) == len(icrs)


@pytest.mark.parametrize(
    ("rate_hz", "kv", "ka"),
    [(0.5, 1.0, 4.0), (1.99, 1.0, 4.0), (5.0, 10.5, 1.0), (5.0, 0.5, 10.0)],
)
def test_an_unstable_nested_loop_is_refused(rate_hz, kv, ka):
    """rate_hz 0.5 with the default gains put a pole at -13.9 (``icrsync poles``) and
    the run ended 12° off, exit 0. A loop that ``closed_loop_poles`` calls unstable
    is one line naming the controller block; just inside the bound it is accepted."""
    d = base_rover()
    d["controller"] = {"rate_hz": rate_hz, "kv": kv, "ka": ka}
    with pytest.raises(ConfigError, match=r"controller: .*nested P loop unstable"):
        rover_from_dict(d, "r.yaml")
    d["controller"] = {
        "rate_hz": 2.01 if rate_hz < 2 else rate_hz,
        "kv": min(kv, 9.9),
        "ka": min(ka, 9.9),
    }
    assert rover_from_dict(d, "r.yaml").controller.rate_hz == d["controller"]["rate_hz"]
