"""Tests of the MCAP run-log I/O (``icrsync_cli.logs.logio``)."""

from __future__ import annotations

import io
import json
import math
import shutil
import socket
import warnings
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from icrsync_cli import __version__
from icrsync_cli.logs import logio
from icrsync_cli.logs.logio import (
    RUN_METADATA_NAME,
    SCHEMAS,
    LogData,
    LogError,
    LogTruncatedWarning,
    LogWriter,
    encode_message,
    read_log,
    register_schema,
    times,
    topic_array,
)

NAN = float("nan")
INF = float("inf")
N = 4  # wheels

META = {"config": "configs/a.yaml", "seed": "7", "sequence": "s-curve"}
ATTACHMENTS = [("rover.yaml", b"wheels: 4\n"), ("blob.bin", b"\x00\x01\x02")]


def sample_messages(t: float) -> dict[str, dict]:
    """One realistic message per topic of ``SCHEMAS`` (numpy inputs, some NaN)."""
    k = t + 1.0
    a = np.array([0.1, -0.2, 0.3, -0.4]) * k
    return {
        "/steering/actual": {"t": t, "angle": a, "rate": np.full(N, 0.5)},
        "/steering/measured": {
            "t": t,
            "angle": np.array([0.1 * k, NAN, 0.3, -0.4]),
            "rate": [0.5, None, np.float32(0.25), -INF],
        },
        "/steering/command": {"t": t, "rate": [0.1, 0.2, NAN, 0.4], "angle": a.tolist()},
        "/icr/target": {"t": t, "x": INF, "y": NAN, "n": [0.0, 1.0, 0.0]},
        "/icr/plan": {
            "t": t,
            "x": 1.0,
            "y": 2.0 * k,
            "n": np.array([1.0, 2.0, 1.0]) / math.sqrt(6.0),
            "chart": "cartesian",
            "q": (1.0, 2.0),
            "qdot": np.zeros(2),
        },
        "/icr/estimate": {
            "t": t,
            "x": None,
            "y": None,
            "n": [0.0, 1.0, 0.0],
            "chart": "unisphere",
            "q": [0.5, -0.25],
            "qdot": [0.0, 0.125],
            "cov": np.eye(4) * 0.01,
        },
        "/sync": {"t": t, "n": [0.0, 0.0, 1.0], "rmse": np.float64(0.01 * k)},
        "/drive/command": {"t": t, "speed": np.linspace(0.1, 0.4, N)},
        "/events": {
            "t": t,
            "x": 3.0,
            "y": -1.0,
            "n": [0.3, -0.1, 0.1],
            "speed": 0.2,
            "mode": "ackermann",
        },
        "/wheels/active": {"t": t, "active": np.array([True, True, False, True])},
        "/faults": {"t": t, "wheel": "front_left", "reason": "blocked"},
        "/contact/forces": {
            "t": t,
            "lateral": np.arange(N, dtype=np.float32),
            "longitudinal": [1, 2, 3, np.int64(4)],
        },
        "/rover/twist": {"t": t, "vx": 0.2, "vy": 0.0, "wz": np.float32(0.5)},
        "/rover/pose": {"t": t, "x": k, "y": -k, "yaw": 0.1},
        "/controller/status": {
            "t": t,
            "saturated": np.bool_(True),
            "infeasible": False,
            "iterations": np.int64(3),
            "note": "ok",
        },
    }


def plain(o):
    """Reference conversion: numpy -> Python, non-finite -> None."""
    if isinstance(o, np.ndarray):
        return plain(o.tolist())
    if isinstance(o, np.generic):
        return plain(o.item())
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [plain(v) for v in o]
    return o


def write_log(path: Path, t_end: float = 2.0, dt: float = 0.5, **kw) -> dict[str, list[dict]]:
    """Write every topic at ``0, dt, ..., t_end``; return the expected decoded topics."""
    expected: dict[str, list[dict]] = {topic: [] for topic in SCHEMAS}
    with LogWriter(path, META, ATTACHMENTS, **kw) as w:
        for i in range(round(t_end / dt) + 1):
            t = i * dt
            for topic, msg in sample_messages(t).items():
                w.write(topic, t, msg)
                expected[topic].append(plain(msg))
    return expected


def read_ok(path: Path) -> LogData:
    """``read_log`` that must not warn."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return read_log(path)


def read_truncated(path: Path) -> tuple[LogData, str]:
    """``read_log`` that must warn exactly once; return data and the warning text."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        data = read_log(path)
    assert [w.category for w in caught] == [LogTruncatedWarning], [str(w.message) for w in caught]
    return data, str(caught[0].message)


def no_constants(s: str) -> None:
    def bad(token: str):
        raise AssertionError(f"JSON token {token} in {s!r}")

    json.loads(s, parse_constant=bad)


# ------------------------------------------------------------------------ round trip


def test_round_trip(tmp_path):
    path = tmp_path / "run.mcap"
    expected = write_log(path)
    data = read_ok(path)
    assert not data.truncated
    assert data.topics == expected
    assert data.metadata == {RUN_METADATA_NAME: META}
    assert data.attachments == dict(ATTACHMENTS)
    # NaN -> null and numpy inputs, spelled out for two messages:
    m = data.topics["/steering/measured"][0]
    assert m["angle"] == [0.1, None, 0.3, -0.4]
    assert m["rate"] == [0.5, None, 0.25, None]
    assert data.topics["/icr/target"][0]["x"] is None
    assert data.topics["/wheels/active"][1]["active"] == [True, True, False, True]
    assert data.topics["/controller/status"][0]["iterations"] == 3


@pytest.mark.parametrize("finished", [True, False])
def test_add_metadata_and_log_time_order(tmp_path, finished):
    path = tmp_path / "run.mcap"
    with LogWriter(path, {}, flush_every_s=0.5) as w:
        for t in (2.0, 1.0, 3.0, 0.5):  # out of order, across chunks
            w.write("/rover/pose", t, {"t": t, "x": 0.0, "y": 0.0, "yaw": 0.0})
        w.add_metadata("result", {"rmse": "0.1"})
    if finished:
        data = read_ok(path)
    else:  # drop the closing magic: read by the linear scan
        path.write_bytes(path.read_bytes()[:-1])
        data, _ = read_truncated(path)
    assert [m["t"] for m in data.topics["/rover/pose"]] == [0.5, 1.0, 2.0, 3.0]
    assert data.log_times["/rover/pose"] == [5 * 10**8, 10**9, 2 * 10**9, 3 * 10**9]
    assert data.metadata == {RUN_METADATA_NAME: {}, "result": {"rmse": "0.1"}}


def test_mcap_records(tmp_path):
    """Header, encodings, schema names, attachment media types, timestamps."""
    path = tmp_path / "run.mcap"
    write_log(path, t_end=1.0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.profile == ""
        assert header.library == f"icrsync {__version__}"
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} == set(SCHEMAS)
        for channel in summary.channels.values():
            assert channel.message_encoding == "json"
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            assert schema.name == SCHEMAS[channel.topic][0]
            assert schema.name.startswith("icrsync.")
            assert json.loads(schema.data) == SCHEMAS[channel.topic][1]
        for _, _channel, message in reader.iter_messages():
            t = json.loads(message.data)["t"]
            assert message.log_time == message.publish_time == round(t * 1e9)
        media = {
            a.name: (a.media_type, a.log_time, a.create_time) for a in reader.iter_attachments()
        }
    assert media == {
        "rover.yaml": ("application/yaml", 0, 0),
        "blob.bin": ("application/octet-stream", 0, 0),
    }


def test_every_message_validates_against_its_schema(tmp_path):
    path = tmp_path / "run.mcap"
    write_log(path, t_end=1.0)
    seen = set()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            schema_dict = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(schema_dict)
            validator = jsonschema.Draft202012Validator(schema_dict)
            msg = json.loads(message.data)
            validator.validate(msg)
            # The schema is not vacuous: its required fields are enforced.
            for required in schema_dict["required"]:
                broken = {k: v for k, v in msg.items() if k != required}
                assert not validator.is_valid(broken), (channel.topic, required)
            seen.add(channel.topic)
    assert seen == set(SCHEMAS)


def test_schemas_describe_every_field():
    for topic, (name, schema) in SCHEMAS.items():
        assert name.startswith("icrsync."), topic
        assert schema["type"] == "object"
        assert schema["additionalProperties"] is True
        assert "t" in schema["required"]
        for field, prop in schema["properties"].items():
            assert prop.get("description"), (topic, field)


def test_schema_rejects_wrong_types():
    def valid(topic, msg):
        return jsonschema.Draft202012Validator(SCHEMAS[topic][1]).is_valid(msg)

    assert valid("/steering/measured", {"t": 0, "angle": [None, 1.0], "rate": [0.0, None]})
    assert not valid("/steering/actual", {"t": 0, "angle": [None, 1.0], "rate": [0.0, 0.0]})
    assert not valid("/icr/plan", {"t": 0, "x": 1, "y": 1, "n": [0, 0, 1], "chart": "polar",
                                   "q": [0, 0], "qdot": [0, 0]})  # fmt: skip
    assert not valid("/icr/target", {"t": 0, "x": 1, "y": 1, "n": [0, 1]})
    assert not valid("/wheels/active", {"t": 0, "active": [1, 0]})
    assert valid("/controller/status", {"t": 0, "saturated": True, "infeasible": False, "k": 1})


def test_no_nan_or_infinity_tokens(tmp_path):
    path = tmp_path / "run.mcap"
    write_log(path)
    raw = path.read_bytes()
    assert b"NaN" not in raw
    assert b"Infinity" not in raw
    assert b"null" in raw  # the non-finite values were written, as null
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages():
            no_constants(message.data.decode())


@settings(max_examples=200, deadline=None)
@given(
    st.dictionaries(
        st.text(max_size=8),
        st.one_of(
            st.floats(),
            st.integers(-(2**53), 2**53),
            st.booleans(),
            st.none(),
            st.text(alphabet="NaInfity- ", max_size=12),
            st.lists(st.floats(), max_size=6),
            st.lists(st.floats(), max_size=6).map(np.array),
            st.lists(st.lists(st.floats(width=32), min_size=2, max_size=2), max_size=3).map(
                lambda x: np.array(x, dtype=np.float32).reshape(-1, 2)
            ),
            st.floats().map(np.float64),
            st.floats(width=32).map(np.float32),
        ),
        max_size=6,
    )
)
def test_encode_message_property(msg):
    s = encode_message(msg).decode("ascii")
    no_constants(s)
    assert json.loads(s) == plain(msg)
    assert json.dumps(json.loads(s), separators=(",", ":")) == s  # compact


def test_encode_message_is_compact_and_rejects_objects():
    assert encode_message({"a": [1.0, NAN], "b": "x"}) == b'{"a":[1.0,null],"b":"x"}'
    with pytest.raises(TypeError):
        encode_message({"a": object()})


# ------------------------------------------------------------------------ determinism


def test_byte_identical_output(tmp_path):
    a = tmp_path / "one" / "run.mcap"
    b = tmp_path / "two" / "deeper" / "other-name.mcap"
    write_log(a, flush_every_s=0.7)
    write_log(b, flush_every_s=0.7)
    raw = a.read_bytes()
    assert raw == b.read_bytes()
    assert str(tmp_path).encode() not in raw
    assert b"run.mcap" not in raw
    host = socket.gethostname().encode()
    assert len(host) < 3 or host not in raw


# ------------------------------------------------------------------------ lifecycle


def test_part_file_during_writing(tmp_path):
    path = tmp_path / "sub" / "dir" / "run.mcap"
    with LogWriter(path, META) as w:
        part = w.part_path  # exclusive, random, beside the target
        assert part.parent == path.parent and part.name.startswith(".run.mcap.")
        assert part.name.endswith(".part")
        w.write("/sync", 0.0, {"t": 0.0, "n": [0, 0, 1], "rmse": 0.0})
        assert part.exists()
        assert not path.exists()
    assert path.exists()
    assert not part.exists()
    assert w.closed
    assert len(read_ok(path).topics["/sync"]) == 1


def test_close_replaces_existing_file(tmp_path):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"old")
    with LogWriter(path, META):
        pass
    assert read_ok(path).metadata == {RUN_METADATA_NAME: META}


def _write_some(w: LogWriter, n: int = 30) -> None:
    for i in range(n):
        t = 0.5 * i
        w.write("/rover/pose", t, {"t": t, "x": float(i), "y": 0.0, "yaw": 0.0})


@pytest.mark.parametrize("keep", [True, False])
def test_abort(tmp_path, keep):
    path = tmp_path / "run.mcap"
    w = LogWriter(path, META, flush_every_s=1e9)
    _write_some(w)
    w.abort(keep_partial=keep)
    w.abort(keep_partial=not keep)  # idempotent
    assert not w.part_path.exists()
    assert path.exists() == keep
    if keep:
        data = read_ok(path)  # finished and indexed: no linear-scan warning
        assert not data.truncated
        assert len(data.topics["/rover/pose"]) == 30
        with open(path, "rb") as f:
            assert make_reader(f).get_summary() is not None


def test_exit_on_error_keeps_by_default(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError, match="boom"):
        with LogWriter(path, META) as w:
            _write_some(w)
            raise RuntimeError("boom")
    assert len(read_ok(path).topics["/rover/pose"]) == 30
    assert not w.part_path.exists()


def test_exit_on_error_deletes_when_asked(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError):
        with LogWriter(path, META, keep_on_error=False) as w:
            _write_some(w)
            raise RuntimeError("boom")
    assert not path.exists()
    assert not w.part_path.exists()


@pytest.mark.parametrize("exc", [KeyboardInterrupt, SystemExit])
def test_exit_on_interrupt_always_keeps(tmp_path, exc):
    path = tmp_path / "run.mcap"
    with pytest.raises(exc):
        with LogWriter(path, META, keep_on_error=False) as w:
            _write_some(w)
            raise exc()
    assert len(read_ok(path).topics["/rover/pose"]) == 30


def test_write_after_close_raises(tmp_path):
    w = LogWriter(tmp_path / "run.mcap", META)
    _write_some(w, 1)
    w.close()
    with pytest.raises(ValueError, match="closed"):
        _write_some(w, 1)
    with pytest.raises(ValueError, match="closed"):
        w.write("/sync", 0.0, {"t": 0.0, "n": [0, 0, 1], "rmse": 0.0})


# ------------------------------------------------------------------------ validation


def test_unknown_topic_raises(tmp_path):
    with LogWriter(tmp_path / "run.mcap", META) as w:
        with pytest.raises(ValueError, match="/nope"):
            w.write("/nope", 0.0, {"t": 0.0})


def test_register_topic(tmp_path):
    path = tmp_path / "run.mcap"
    schema = {"type": "object", "properties": {"t": {"type": "number"}}}
    with LogWriter(path, META) as w:
        w.register("/foxglove/scene", "foxglove.SceneUpdate", schema)
        w.write("/foxglove/scene", 1.0, {"t": 1.0, "entities": []})
        w.register("/foxglove/scene", "foxglove.SceneUpdate", schema)  # same: fine
        with pytest.raises(ValueError, match="already in use"):
            w.register("/foxglove/scene", "foxglove.Other", schema)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    (channel,) = summary.channels.values()
    assert summary.schemas[channel.schema_id].name == "foxglove.SceneUpdate"
    assert read_ok(path).topics["/foxglove/scene"] == [{"t": 1.0, "entities": []}]
    assert "/foxglove/scene" not in SCHEMAS  # per-writer only


def test_register_schema_module_wide(tmp_path):
    schema = {"type": "object"}
    register_schema("/test/extra", "test.Extra", schema)
    try:
        register_schema("/test/extra", "test.Extra", schema)  # same: fine
        with pytest.raises(ValueError):
            register_schema("/test/extra", "test.Other", schema)
        with LogWriter(tmp_path / "run.mcap", META) as w:
            w.write("/test/extra", 0.0, {"t": 0.0})
    finally:
        del SCHEMAS["/test/extra"]
    assert read_ok(tmp_path / "run.mcap").topics["/test/extra"] == [{"t": 0.0}]


@pytest.mark.parametrize("t", [NAN, INF, -1.0])
def test_bad_time_raises(tmp_path, t):
    with LogWriter(tmp_path / "run.mcap", META) as w:
        with pytest.raises(ValueError, match="time"):
            w.write("/sync", t, {"t": 0.0, "n": [0, 0, 1], "rmse": 0.0})


def test_metadata_must_be_strings(tmp_path):
    with pytest.raises(TypeError):
        LogWriter(tmp_path / "run.mcap", {"seed": 7})
    assert not list(tmp_path.iterdir())
    with LogWriter(tmp_path / "run.mcap", META) as w:
        with pytest.raises(TypeError):
            w.add_metadata("x", {"a": 1.0})


def test_flush_every_must_be_positive(tmp_path):
    with pytest.raises(ValueError):
        LogWriter(tmp_path / "run.mcap", META, flush_every_s=0.0)


# ------------------------------------------------------------------------ damaged files


def _assert_prefix(data: LogData, full: LogData) -> int:
    count = 0
    for topic, msgs in data.topics.items():
        assert msgs == full.topics[topic][: len(msgs)], topic
        count += len(msgs)
    return count


@pytest.fixture(scope="module")
def long_log(tmp_path_factory) -> tuple[bytes, LogData]:
    path = tmp_path_factory.mktemp("long") / "run.mcap"
    write_log(path, t_end=100.0, dt=0.25, flush_every_s=10.0)
    return path.read_bytes(), read_ok(path)


@pytest.mark.parametrize("fraction", [0.3, 0.6, 0.9])
def test_truncated_file_reads_prefix(tmp_path, long_log, fraction):
    raw, full = long_log
    total = sum(len(m) for m in full.topics.values())
    path = tmp_path / "cut.mcap"
    path.write_bytes(raw[: int(len(raw) * fraction)])
    data, text = read_truncated(path)
    assert data.truncated
    count = _assert_prefix(data, full)
    assert 0 < count < total
    assert f"read {count} messages by a linear scan" in text
    assert str(path) in text
    assert data.metadata == full.metadata
    assert data.attachments == full.attachments
    # loses at most ~10 s of simulated time (one chunk) beyond the cut point
    t_max = max(times(data, "/rover/pose"))
    assert t_max >= fraction * 100.0 - 15.0


@pytest.mark.parametrize("cut", [4, 12, 30])
def test_truncated_in_summary_or_footer_keeps_all_messages(tmp_path, long_log, cut):
    raw, full = long_log
    path = tmp_path / "cut.mcap"
    path.write_bytes(raw[:-cut])
    data, _ = read_truncated(path)
    assert data.truncated
    assert data.topics == full.topics


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.floats(0.0, 1.0))
def test_truncated_anywhere_never_raises(tmp_path, long_log, fraction):
    raw, full = long_log
    path = tmp_path / "cut.mcap"
    path.write_bytes(raw[: max(8, int(len(raw) * fraction) - 1)])
    data, _ = read_truncated(path)
    assert data.truncated
    _assert_prefix(data, full)


def _write_and_snapshot(tmp_path: Path, stop_at: float, flush_every_s: float) -> Path:
    """Write 0..100 s but copy the ``.part`` bytes after ``stop_at`` (no finish)."""
    path = tmp_path / "run.mcap"
    snapshot = tmp_path / f"killed-{stop_at}.mcap"
    dt = 0.1
    with LogWriter(path, META, flush_every_s=flush_every_s) as w:
        for i in range(1001):
            t = i * dt
            for topic in ("/rover/pose", "/sync", "/steering/actual"):
                w.write(topic, t, sample_messages(t)[topic])
            if abs(t - stop_at) < dt / 2:
                shutil.copyfile(w.part_path, snapshot)
    return snapshot


@pytest.mark.parametrize("stop_at", [100.0, 64.3, 37.1])
@pytest.mark.parametrize("flush_every_s", [10.0, 3.0])
def test_killed_writer_loses_at_most_flush_interval(tmp_path, stop_at, flush_every_s):
    snapshot = _write_and_snapshot(tmp_path, stop_at, flush_every_s)
    data, _ = read_truncated(snapshot)
    assert data.truncated
    assert data.metadata == {RUN_METADATA_NAME: META}
    for topic in ("/rover/pose", "/sync", "/steering/actual"):
        ts = times(data, topic)
        assert ts.size > 0
        assert ts.max() >= stop_at - flush_every_s - 1e-9, topic
        np.testing.assert_allclose(ts, np.arange(ts.size) * 0.1, atol=1e-9)


def test_without_time_flush_a_killed_writer_loses_data(tmp_path):
    """Control for the test above: the retained data come from the time flush."""
    snapshot = _write_and_snapshot(tmp_path, 100.0, math.inf)
    data, _ = read_truncated(snapshot)
    assert times(data, "/rover/pose").max() < 50.0


def test_not_mcap_raises_log_error(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("hello, this is not an MCAP file at all\n")
    with pytest.raises(LogError, match="notes.mcap") as info:
        read_log(path)
    assert "\n" not in str(info.value)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="empty.mcap"):
        read_log(empty)


def test_missing_file_raises(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_log(tmp_path / "absent.mcap")


# ------------------------------------------------------------------------ helpers


def test_topic_array_and_times(tmp_path):
    path = tmp_path / "run.mcap"
    write_log(path, t_end=1.0, dt=0.5)
    data = read_ok(path)
    angle = topic_array(data, "/steering/measured", "angle")
    assert angle.shape == (3, N)
    assert angle.dtype == float
    assert np.isnan(angle[:, 1]).all()
    np.testing.assert_allclose(angle[:, 0], [0.1, 0.15, 0.2])
    x = topic_array(data, "/icr/target", "x")
    assert x.shape == (3,) and np.isnan(x).all()
    assert topic_array(data, "/icr/estimate", "cov").shape == (3, 4, 4)
    np.testing.assert_array_equal(topic_array(data, "/wheels/active", "active")[0], [1, 1, 0, 1])
    assert np.isnan(topic_array(data, "/rover/pose", "missing")).all()
    np.testing.assert_array_equal(times(data, "/sync"), [0.0, 0.5, 1.0])
    assert topic_array(data, "/absent", "t").shape == (0,)
    assert times(data, "/absent").shape == (0,)
    with pytest.raises(ValueError, match="wheel"):
        topic_array(data, "/faults", "wheel")


def test_times_falls_back_to_log_time():
    data = LogData(
        topics={"/a": [{"t": 1.5}, {}]}, log_times={"/a": [1_500_000_000, 2_250_000_000]}
    )
    np.testing.assert_array_equal(times(data, "/a"), [1.5, 2.25])


def test_damaged_index_falls_back_to_a_complete_scan(tmp_path, long_log):
    """A bad summary pointer in an otherwise complete file: all data, no warning."""
    raw, full = long_log
    footer_summary_start = len(raw) - 8 - 29 + 9  # magic 8, footer record 1 + 8 + 20
    bad = bytearray(raw)
    bad[footer_summary_start : footer_summary_start + 8] = (2**40).to_bytes(8, "little")
    path = tmp_path / "bad-index.mcap"
    path.write_bytes(bytes(bad))
    data = read_ok(path)
    assert not data.truncated
    assert data.topics == full.topics
    assert data.metadata == full.metadata


def _middle_chunk(raw: bytes) -> tuple[int, int]:
    """Start and length of the middle chunk record of a finished log."""
    summary = make_reader(io.BytesIO(raw)).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    middle = chunks[len(chunks) // 2]
    return middle.chunk_start_offset, middle.chunk_length


@pytest.mark.parametrize("finished", [True, False])
def test_corrupt_chunk_ends_the_scan(tmp_path, long_log, finished):
    """A flipped byte in a chunk's compressed data (a decompression error or a failed
    chunk CRC): the messages before that chunk are kept, none of its own."""
    raw, full = long_log
    start, length = _middle_chunk(raw)
    at = start + length - 16  # inside the compressed data, past the chunk's header
    bad = bytearray(raw if finished else raw[: start + length + 100])
    bad[at] ^= 0x5A
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(bad))
    data, _ = read_truncated(path)
    count = _assert_prefix(data, full)
    assert 0 < count < sum(len(m) for m in full.topics.values())
    assert all(m["yaw"] == 0.1 for m in data.topics["/rover/pose"])


def test_a_finished_file_is_read_in_one_pass_without_its_index(tmp_path, long_log, monkeypatch):
    """Reading never needs the summary's index (a hostile one can't steer the reader):
    a finished file is one linear pass, complete and without a warning."""
    raw, full = long_log
    path = tmp_path / "run.mcap"
    path.write_bytes(raw)

    def no_index(*args, **kwargs):
        raise AssertionError("the index was used")

    monkeypatch.setattr(logio, "make_reader", no_index)
    data = read_ok(path)
    assert not data.truncated and data.topics == full.topics


def test_register_overrides_a_known_topic_for_one_writer(tmp_path):
    path = tmp_path / "run.mcap"
    with LogWriter(path, META) as w:
        w.register("/sync", "custom.Sync", {"type": "object"})
        w.write("/sync", 0.0, {"t": 0.0, "n": [0, 0, 1], "rmse": 0.0})
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert [s.name for s in summary.schemas.values()] == ["custom.Sync"]
    assert SCHEMAS["/sync"][0] == "icrsync.Synchronization"
