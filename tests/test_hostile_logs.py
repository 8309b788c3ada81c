"""Logs are untrusted input: rerun and plot validate every metadata value and message
with the same bounds as the command line, and never block on special files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from icrsync_cli.cli import main
from icrsync_cli.core.registry import CONTROLLERS
from icrsync_cli.experiment import CONTROLLER_OPTIONS, check_controller
from icrsync_cli.inputs.config import ConfigError
from icrsync_cli.logs import logio
from icrsync_cli.logs.logio import RUN_METADATA_NAME, LogError, LogWriter, decode_json, read_log

SHORT = (
    "name: short\nmode: point_turn\nduration: 4\nevents:\n  - {t: 1, icr: [1.0, 0.0], speed: 0.0}\n"
)


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("good")
    seq = folder / "short.yaml"
    seq.write_text(SHORT)
    out = folder / "short.mcap"
    assert CliRunner().invoke(main, ["run", str(seq), "--out", str(out)]).exit_code == 0
    return out


@pytest.fixture(scope="module")
def meta(good) -> dict[str, str]:
    return dict(read_log(good, topics=()).metadata[RUN_METADATA_NAME])


def _edited(tmp_path: Path, meta: dict, **changes) -> Path:
    edited = {**meta, **changes}
    edited = {k: v for k, v in edited.items() if v is not None}
    path = tmp_path / "edited.mcap"
    with LogWriter(path, edited):
        pass
    return path


def _one_line(result, *needles) -> str:
    assert result.exit_code == 2, result.output
    errors = [ln for ln in result.output.splitlines() if ln.startswith("icrsync: error:")]
    assert len(errors) == 1 and "Traceback" not in result.output, result.output
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]


def _rover_with(meta: dict, path: list, value_json: str) -> str:
    """The metadata's rover JSON with one value replaced by raw JSON text."""
    rover = json.loads(meta["rover"])
    node = rover
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = "@@"
    return json.dumps(rover).replace('"@@"', value_json)


BAD_METADATA = {
    "unknown controller": ({"controller": "xx"}, "metadata.controller"),
    "controller with a space": ({"controller": "sm "}, "metadata.controller"),
    "nm with options": (
        {"controller": "nm", "controller_options": '{"saturation": "paper"}'},
        "metadata.controller_options.saturation",
    ),
    "to grid of 1e7": (
        {"controller": "to", "controller_options": '{"grid": 10000000}'},
        "metadata.controller_options.grid",
    ),
    "to grid of 1e9": (
        {"controller": "to", "controller_options": '{"grid": 1000000000}'},
        "metadata.controller_options.grid",
    ),
    "margin 1.0": ({"controller_options": '{"margin": 1.0}'}, "controller_options.margin"),
    "truthy string": (
        {"controller_options": '{"fault_detection": "no"}'},
        "controller_options.fault_detection",
    ),
    "integer for a flag": (
        {"controller_options": '{"fault_detection": 0}'},
        "controller_options.fault_detection",
    ),
    "unknown saturation": (
        {"controller_options": '{"saturation": "fast"}'},
        "controller_options.saturation",
    ),
    "options not an object": ({"controller_options": "[1, 2]"}, "controller_options"),
    "options nested deep": (
        {"controller_options": "[" * 100_000 + "]" * 100_000},
        "controller_options",
    ),
    "negative seed": ({"seed": "-1"}, "metadata.seed"),
    "seed of 2**70": ({"seed": str(2**70)}, "metadata.seed"),
    "seed in exponent form": ({"seed": "1e3"}, "metadata.seed"),
    "scene_hz NaN": ({"scene_hz": "nan"}, "metadata.scene_hz"),
    "scene_hz inf": ({"scene_hz": "inf"}, "metadata.scene_hz"),
    "scene_hz too high": ({"scene_hz": "1e9"}, "metadata.scene_hz"),
    "rover not JSON": ({"rover": "{name: x"}, "metadata.rover"),
    "rover nested deep": ({"rover": "[" * 100_000 + "]" * 100_000}, "metadata.rover"),
    "rover a list": ({"rover": "[1, 2, 3]"}, "metadata.rover"),
    "missing seed": ({"seed": None}, "metadata.seed"),
}


@pytest.mark.parametrize("case", list(BAD_METADATA), ids=list(BAD_METADATA))
def test_rerun_validates_every_metadata_value(tmp_path, meta, case):
    changes, key = BAD_METADATA[case]
    log = _edited(tmp_path, meta, **changes)
    out = tmp_path / "new.mcap"
    result = CliRunner().invoke(main, ["rerun", str(log), "--out", str(out)])
    line = _one_line(result, str(log))
    assert key.split(".")[-1] in line
    assert not out.exists()


@pytest.mark.parametrize(
    "path,value",
    [
        (["wheels", 0, "x"], "1" + "0" * 308),  # 309 digits: no float value
        (["wheels", 0, "x"], "1" + "0" * 500),  # refused by the decoder
        (["steering", "min_angle"], "-1" + "0" * 400),
        (["steering", "max_rate"], "1e400"),
        (["controller", "rate_hz"], "NaN"),
        (["sensors", "angle_noise"], '"0.1"'),
    ],
)
def test_rerun_runs_the_rover_validators_on_the_metadata(tmp_path, meta, path, value):
    log = _edited(tmp_path, meta, rover=_rover_with(meta, path, value))
    result = CliRunner().invoke(main, ["rerun", str(log), "--out", str(tmp_path / "n.mcap")])
    _one_line(result, str(log), "metadata.rover")


def test_rerun_of_a_duration_the_cli_would_refuse(tmp_path, meta):
    seq = json.loads(meta["sequence"])
    seq["duration"] = 1e9
    log = _edited(tmp_path, meta, sequence=json.dumps(seq))
    result = CliRunner().invoke(main, ["rerun", str(log), "--out", str(tmp_path / "n.mcap")])
    _one_line(result, "metadata.sequence", "duration")


def test_every_option_the_cli_writes_is_accepted(tmp_path, root):
    """The strict table does not refuse logs the CLI writes itself."""
    seq = tmp_path / "s.yaml"
    seq.write_text(SHORT)
    for args in (["--saturation", "paper"], ["--no-fault-detection"], ["--controller", "nm"]):
        out = tmp_path / "a.mcap"
        assert CliRunner().invoke(main, ["run", str(seq), "--out", str(out), *args]).exit_code == 0
        rerun = CliRunner().invoke(main, ["rerun", str(out), "--out", str(tmp_path / "b.mcap")])
        assert rerun.exit_code == 0, rerun.output
        assert "identical: yes" in rerun.output


def test_check_controller_table():
    # Every controller, so that rerun replays a log of any (ss takes no options).
    assert set(CONTROLLER_OPTIONS) == set(CONTROLLERS)
    assert check_controller("sm", {"saturation": "paper"}, "x", "k") == {"saturation": "paper"}
    with pytest.raises(ConfigError, match=r"k_options\.estimator: must be one of true, false"):
        check_controller("sm", {"estimator": 1}, "x", "k")


# --------------------------------------------------------------------- messages


def _log_with_message(tmp_path: Path, meta: dict, topic: str, data: bytes, t: float = 1.5):
    path = tmp_path / "hostile.mcap"
    with LogWriter(path, meta) as w:
        good = b'{"t":0.0,"angle":[0.1,0.2,0.3,0.4,0.5,0.6],"rate":[0,0,0,0,0,0]}'
        w.write_encoded("/steering/actual", 0.0, good)
        w.write_encoded(topic, t, data)
    return path


BAD_MESSAGES = {
    "a JSON list": b"[1, 2, 3]",
    "a JSON string": b'"angle"',
    "a JSON number": b"42",
    "nested 100,000 deep": b'{"t": 1.5, "angle": ' + b"[" * 100_000 + b"]" * 100_000 + b"}",
    "an angle of 10**400": b'{"t": 1.5, "angle": [1' + b"0" * 400 + b'], "rate": [0]}',
    "an angle of 1e400": b'{"t": 1.5, "angle": [1e400], "rate": [0]}',
    "a NaN token": b'{"t": 1.5, "angle": [NaN], "rate": [0]}',
    "a string angle": b'{"t": 1.5, "angle": ["a"], "rate": [0]}',
    "no angle": b'{"t": 1.5, "rate": [0]}',
    "negative time": b'{"t": -1, "angle": [0], "rate": [0]}',
    "not UTF-8": b'{"t": 1.5, "angle": [0], "rate": [0], "x": "\xff"}',
    "larger than the bound": b'{"t": 1.5, "angle": [0], "rate": [0], "pad": "'
    + b"x" * logio.MAX_MESSAGE_BYTES
    + b'"}',
}


@pytest.mark.parametrize("case", list(BAD_MESSAGES), ids=list(BAD_MESSAGES))
def test_plot_names_the_topic_and_log_time_of_a_malformed_message(tmp_path, meta, case):
    log = _log_with_message(tmp_path, meta, "/steering/actual", BAD_MESSAGES[case])
    result = CliRunner().invoke(main, ["plot", str(log), "--out-dir", str(tmp_path / "f")])
    _one_line(result, str(log), "/steering/actual", "log time 1.500000000 s")
    assert not (tmp_path / "f").exists() or not list((tmp_path / "f").iterdir())


PLOT_BAD_METADATA = {
    "a wheel x of 401 digits": ("rover", ["wheels", 0, "x"], "1" + "0" * 400),
    "a wheel y of 309 digits": ("rover", ["wheels", 5, "y"], "-1" + "0" * 308),
    "a repulsion of 1e400": ("rover", ["controller", "repulsion"], "1e400"),
    "options nested 100,000 deep": ("controller_options", None, "[" * 100_000 + "]" * 100_000),
    "sequence not JSON": ("sequence", None, "{duration: 1"),
    "wheel names with a NaN token": ("wheels", None, "[NaN]"),
    # Finite, so past the decoder, but beyond the rover loader's 100 m: the figures'
    # extents overflowed to inf in matplotlib (a traceback).
    "a wheel x of 1e308": ("rover", ["wheels", 0, "x"], "1e308"),
    "a wheel y of -1e300": ("rover", ["wheels", 3, "y"], "-1e300"),
}


@pytest.mark.parametrize("case", list(PLOT_BAD_METADATA), ids=list(PLOT_BAD_METADATA))
def test_plot_decodes_the_metadata_as_rerun_does(tmp_path, meta, case):
    """The metadata values plot reads (wheel names and positions, repulsion, options,
    sequence) are decoded with the reader's bounds: one line naming the key, where
    an integer beyond the float range and deep nesting used to raise a traceback."""
    key, path, value = PLOT_BAD_METADATA[case]
    text = _rover_with(meta, path, value) if path is not None else value
    good = b'{"t":1.5,"angle":[0.1,0.2,0.3,0.4,0.5,0.6],"rate":[0,0,0,0,0,0]}'
    log = _log_with_message(tmp_path, {**meta, key: text}, "/steering/actual", good)
    result = CliRunner().invoke(main, ["plot", str(log), "--out-dir", str(tmp_path / "f")])
    _one_line(result, str(log), f"metadata.{key}")


@pytest.mark.parametrize("xy", [(1e308, -1e308), (2e6, 0.0)], ids=["1e308", "2e6"])
def test_plot_refuses_a_target_icr_beyond_the_sequence_bound(tmp_path, meta, xy):
    """An ``/events`` ICR that is finite but beyond the loader's ±1e6 m: the field
    figure's size overflowed (a matplotlib traceback); one line naming the topic."""
    x, y = xy
    event = {"t": 1.5, "x": x, "y": y, "n": [x, y, 1.0], "speed": 0.0, "mode": "point_turn"}
    log = _log_with_message(tmp_path, meta, "/events", json.dumps(event).encode())
    result = CliRunner().invoke(main, ["plot", str(log), "--out-dir", str(tmp_path / "f")])
    _one_line(result, str(log), "/events", "beyond")


@pytest.mark.parametrize("topic", ["/sync", "/icr/plan", "/events", "/contact/forces"])
def test_every_topic_the_figures_read_is_checked(tmp_path, meta, topic):
    log = _log_with_message(tmp_path, meta, topic, b'{"t": 1.5, "n": "x", "x": []}')
    result = CliRunner().invoke(main, ["plot", str(log), "--out-dir", str(tmp_path / "f")])
    _one_line(result, topic, "log time 1.5")


def test_decode_json_bounds():
    assert decode_json(b'{"a": [1, 2.5, null]}') == {"a": [1, 2.5, None]}
    for bad, match in [
        (b"[" * 50 + b"]" * 50, "levels deep"),
        (b"[1e999]", "out of range"),
        (b"[" + b"9" * 309 + b"]", "309 digits"),
        (b"[Infinity]", "not JSON"),
        (b"x" * 100, "larger than"),
    ]:
        with pytest.raises(ValueError, match=match):
            decode_json(bad, max_bytes=90 if match == "larger than" else 10**6)


# --------------------------------------------------------------------- special files


@pytest.mark.parametrize("command", ["plot", "rerun"])
@pytest.mark.parametrize("kind", ["fifo", "link-to-fifo", "device"])
def test_special_files_are_refused_before_they_are_opened(tmp_path, command, kind):
    """A real process with a deadline: a FIFO nobody writes would block open() forever."""
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    target = {"fifo": fifo, "link-to-fifo": tmp_path / "link.mcap", "device": Path("/dev/zero")}
    if kind == "link-to-fifo":
        target[kind].symlink_to(fifo)
    start = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "icrsync_cli", command, str(target[kind])],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert done.returncode == 2, done.stderr
    assert "not a regular file" in done.stderr and "Traceback" not in done.stderr
    assert time.monotonic() - start < 60


def test_read_log_refuses_a_directory(tmp_path):
    with pytest.raises(LogError, match="directory"):
        read_log(tmp_path)


# --------------------------------------------------------------------- memory


def test_rerun_reads_no_messages(good, monkeypatch):
    def never(*args, **kwargs):
        raise AssertionError("a message was decoded")

    monkeypatch.setattr(logio, "decode_json", never)
    data = read_log(good, topics=())
    assert RUN_METADATA_NAME in data.metadata and data.topics == {}


def _peak_bytes(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def _content_bytes(path) -> int:
    """The log's size before chunk compression: what a reader goes through."""
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    packed = sum(c.compressed_size - c.uncompressed_size for c in chunks)
    return path.stat().st_size - packed


def test_rerun_memory_does_not_grow_with_the_log(tmp_path, good):
    """A log 15 times longer is read for rerun in about the same memory."""
    seq = tmp_path / "long.yaml"
    seq.write_text(SHORT.replace("duration: 4", "duration: 60"))
    long = tmp_path / "long.mcap"
    assert CliRunner().invoke(main, ["run", str(seq), "--out", str(long)]).exit_code == 0
    assert _content_bytes(long) > 10 * _content_bytes(good)
    short_peak = _peak_bytes(lambda: read_log(good, topics=()))
    long_peak = _peak_bytes(lambda: read_log(long, topics=()))
    assert long_peak < 1.5 * short_peak + 64 * 1024, (short_peak, long_peak)


def test_plot_decodes_only_the_topics_it_draws(good):
    from icrsync_cli.report.plotting import _TOPICS

    data = read_log(good, topics=_TOPICS)
    assert set(data.topics) <= set(_TOPICS) and "/scene" not in data.topics
    assert len(data.topics["/steering/actual"]) == 20


# --------------------------------------------------------------------- compressed bombs


def _bomb_data(kind: str, size: int) -> bytes:
    """``size`` zero bytes compressed, built in pieces (the test holds no big buffer)."""
    piece = b"\0" * (1 << 20)
    if kind == "zstd":
        import zstandard

        packer = zstandard.ZstdCompressor().compressobj()
        out = [packer.compress(piece) for _ in range(size // len(piece))]
        return b"".join(out) + packer.flush()
    import lz4.frame

    packer = lz4.frame.LZ4FrameCompressor()
    out = [packer.begin()] + [packer.compress(piece) for _ in range(size // len(piece))]
    return b"".join(out) + packer.flush()


def _with_chunk(tmp_path: Path, good: Path, change) -> Path:
    """``good`` with its largest chunk replaced by ``change(chunk)``, written with mcap's
    own record classes (the data-section CRC is left out: 0 means none)."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk, DataEnd
    from mcap.stream_reader import StreamReader

    with open(good, "rb") as f:
        records = list(StreamReader(f, emit_chunks=True).records)
    largest = max((r for r in records if isinstance(r, Chunk)), key=lambda c: c.uncompressed_size)
    builder = RecordBuilder()
    for r in records:
        r = change(r) if r is largest else r
        r = DataEnd(data_section_crc=0) if isinstance(r, DataEnd) else r
        r.write(builder)
    path = tmp_path / "bomb.mcap"
    magic = b"\x89MCAP0\r\n"
    path.write_bytes(magic + builder.end() + magic)
    return path


def _chunk_like(chunk, **fields):
    from mcap.records import Chunk

    keep = ("compression", "data", "message_start_time", "message_end_time")
    values = {k: getattr(chunk, k) for k in keep}
    values.update(uncompressed_crc=0, uncompressed_size=chunk.uncompressed_size)
    return Chunk(**{**values, **fields})


def test_a_rewritten_log_reads_like_the_original(tmp_path, good):
    """The control of the bomb tests: rewriting a chunk unchanged changes nothing."""
    same = _with_chunk(tmp_path, good, lambda c: c)
    assert read_log(same).topics == read_log(good).topics


@pytest.mark.parametrize("kind", ["zstd", "lz4"])
def test_a_chunk_that_decompresses_beyond_its_declared_size_is_refused(tmp_path, good, kind):
    """200 MB of zeros behind a chunk that declares 4 KB: one line naming the file, and
    the reader never holds more than the declared size."""
    data = _bomb_data(kind, 200 << 20)
    log = _with_chunk(
        tmp_path,
        good,
        lambda c: _chunk_like(c, compression=kind, data=data, uncompressed_size=4096),
    )
    start = time.monotonic()

    def read() -> None:
        with pytest.raises(LogError, match="more than the 4096 bytes"):
            read_log(log)

    peak = _peak_bytes(read)
    assert peak < 8 << 20 and time.monotonic() - start < 10, peak
    result = CliRunner().invoke(main, ["plot", str(log), "--out-dir", str(tmp_path / "f")])
    _one_line(result, str(log), "decompresses to more than")


def test_a_chunk_that_declares_a_huge_size_is_refused_before_decompressing(tmp_path, good):
    log = _with_chunk(tmp_path, good, lambda c: _chunk_like(c, uncompressed_size=2**62))
    result = CliRunner().invoke(main, ["plot", str(log), "--out-dir", str(tmp_path / "f")])
    _one_line(result, str(log), "declares 4611686018427387904 bytes uncompressed")


def test_a_chunk_with_an_unknown_compression_is_one_line(tmp_path, good):
    log = _with_chunk(tmp_path, good, lambda c: _chunk_like(c, compression="brotli"))
    result = CliRunner().invoke(main, ["plot", str(log), "--out-dir", str(tmp_path / "f")])
    _one_line(result, str(log), "'brotli'")


def test_a_record_that_claims_a_huge_length_is_one_line(tmp_path, good):
    """A record length of 2**40 right after the header: refused, nothing allocated."""
    raw = bytearray(good.read_bytes())
    header_len = int.from_bytes(raw[9:17], "little")
    at = 8 + 9 + header_len  # the second record's opcode, then its length
    raw[at + 1 : at + 9] = (2**40).to_bytes(8, "little")
    log = tmp_path / "huge-record.mcap"
    log.write_bytes(bytes(raw))
    with pytest.raises(LogError, match="larger than the bound"):
        read_log(log)


@pytest.mark.parametrize("command", ["rerun", "plot"])
def test_a_truncated_log_is_one_warning_line_not_python_warning_text(tmp_path, good, command):
    """A cut log is read as far as it goes; the user sees icrsync's line, not a
    ``file.py:NNN: LogTruncatedWarning`` with a source line."""
    cut = tmp_path / "cut.mcap"
    data = good.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    if command == "rerun":
        args = [str(cut), "--out", str(tmp_path / "r.mcap")]
    else:
        args = [str(cut), "--out-dir", str(tmp_path / "fig")]
    proc = subprocess.run(
        [sys.executable, "-m", "icrsync_cli", command, *args],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=tmp_path,
    )
    assert proc.returncode in (0, 1), proc.stderr  # rerun: 1 = "not identical"
    lines = proc.stderr.splitlines()
    assert any(ln.startswith("icrsync: warning:") and "truncated" in ln for ln in lines), lines
    assert "Warning:" not in proc.stderr and ".py:" not in proc.stderr, proc.stderr
