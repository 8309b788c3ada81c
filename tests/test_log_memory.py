"""Reading a log for `icrsync plot` streams it into arrays: memory grows with the log's
length only by the arrays the figures need, at most twice their size, not by decoded
JSON objects (a list of dicts costs about ten times the arrays)."""

from __future__ import annotations

import json
import tracemalloc

import numpy as np
import pytest
from mcap.reader import make_reader

from icrsync_cli.logs.logio import LogWriter, MessageTable, read_log
from icrsync_cli.report import plotting

WHEELS = 6
ARRAYS = ("t_angle", "angle", "t_sync", "rmse", "sync_xy")


def _log(path, periods: int):
    meta = {"controller": "sm", "wheels": json.dumps([f"W{i}" for i in range(WHEELS)])}
    with LogWriter(path, meta) as w:
        for k in range(periods):
            t = k * 0.2
            angle = [0.001 * ((7 * k + i) % 97) for i in range(WHEELS)]
            w.write("/steering/actual", t, {"t": t, "angle": angle, "rate": angle})
            w.write("/sync", t, {"t": t, "n": [0.1, 0.2, 1.0], "rmse": 0.001 * (k % 13)})
    return path


def _load(path) -> tuple[int, int, int]:
    """Peak bytes allocated while ``plot`` loads a log, bytes of the arrays the reader
    returns (the fields the figures use, and the log times), and of the figures' own."""
    tracemalloc.start()
    try:
        run = plotting._load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    data = read_log(path, topics=plotting._TOPICS, fields=plotting._FIELDS)
    read = sum(t.nbytes + t.log_times.nbytes for t in data.topics.values() if len(t))
    return peak, read, sum(getattr(run, name).nbytes for name in ARRAYS)


def test_plot_memory_grows_only_by_the_arrays(tmp_path):
    short, long = _log(tmp_path / "short.mcap", 1_000), _log(tmp_path / "long.mcap", 10_000)
    peak_short, read_short, figure_short = _load(short)
    peak_long, read_long, figure_long = _load(long)
    assert figure_long > 9 * figure_short
    grown, needed = peak_long - peak_short, read_long - read_short
    assert grown <= 2 * needed, (grown, needed, figure_long - figure_short)


def test_a_message_table_reads_like_the_decoded_messages(tmp_path):
    """The arrays hold what the dicts hold: nulls, missing fields, wider and narrower
    lists, strings and a log whose messages are out of time order."""
    path = tmp_path / "odd.mcap"
    messages = [
        (2.0, {"t": 2.0, "angle": [1.0, None, 3.0], "x": 1, "mode": "a"}),
        (1.0, {"t": 1.0, "angle": [4.0, 5.0, 6.0], "x": None}),
        (3.0, {"t": 3.0, "angle": [7.0, 8.0], "mode": None}),
        (4.0, {"t": 4.0, "angle": None, "x": True, "mode": "b"}),
    ]
    with LogWriter(path, {"a": "b"}) as w:
        w.register("/odd", "odd", {"type": "object"})
        for t, m in messages:
            w.write("/odd", t, m)
    fields = ("t", "angle", "x", "mode", "absent")
    table = read_log(path, fields={"/odd": fields}).topics["/odd"]
    dicts = read_log(path).topics["/odd"]
    assert isinstance(table, MessageTable) and len(table) == len(dicts) == 4
    for row, msg in zip(table, dicts, strict=True):
        assert {f: row.get(f) for f in fields} == {f: msg.get(f) for f in fields}
    np.testing.assert_array_equal(table.column("t"), [1.0, 2.0, 3.0, 4.0])
    assert table.column("mode") is None  # strings are not numbers
    assert np.isnan(table.column("absent")).all()
    with pytest.raises(IndexError):
        table[4]


def _with_claimed_counts(src, dst, count: int):
    """``src`` with every channel's message count in its statistics set to ``count``
    (in place; the summary CRC is cleared, 0 meaning none)."""
    raw = bytearray(src.read_bytes())
    footer = len(raw) - 8 - 20  # the footer's fields: summary start, offsets, CRC
    at = int.from_bytes(raw[footer : footer + 8], "little")
    raw[footer + 16 : footer + 20] = bytes(4)
    while raw[at] != 0x0B:  # the Statistics record
        at += 9 + int.from_bytes(raw[at + 1 : at + 9], "little")
    entries = at + 9 + 42  # past opcode, length and the fixed fields
    size = int.from_bytes(raw[entries : entries + 4], "little")
    for k in range(entries + 4, entries + 4 + size, 10):
        raw[k + 2 : k + 10] = count.to_bytes(8, "little")
    dst.write_bytes(bytes(raw))
    return dst


def test_a_log_that_claims_huge_counts_does_not_make_the_reader_allocate(tmp_path):
    """Statistics claiming 2**62 messages a channel: the arrays follow the messages
    actually read, not the claim."""
    honest = _log(tmp_path / "honest.mcap", 500)
    liar = _with_claimed_counts(honest, tmp_path / "liar.mcap", 2**62)
    with open(liar, "rb") as f:
        claimed = make_reader(f).get_summary().statistics.channel_message_counts
    assert set(claimed.values()) == {2**62}
    tracemalloc.start()
    try:
        data = read_log(liar, fields=plotting._FIELDS)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(data.topics["/steering/actual"]) == 500
    assert peak < 8 << 20, peak


def test_the_figures_get_the_same_arrays_as_from_the_decoded_messages(tmp_path):
    """Every array a figure draws is the same whether the reader kept the messages as
    dicts or as arrays (a field missing from ``plotting._FIELDS`` would show here)."""
    from click.testing import CliRunner

    from icrsync_cli.cli import main

    seq = tmp_path / "s.yaml"
    seq.write_text(
        "name: s\nmode: point_turn\nduration: 6\nevents:\n  - {t: 1, icr: [1.0, 0.0], speed: 0.0}\n"
    )
    log = tmp_path / "s.mcap"
    done = CliRunner().invoke(main, ["run", str(seq), "--out", str(log)])
    assert done.exit_code == 0, done.output
    tables = plotting._load(log)
    dicts = plotting._Run(log, read_log(log, topics=plotting._TOPICS))
    arrays = {k: v for k, v in vars(dicts).items() if isinstance(v, np.ndarray)}
    assert {"angle", "rate", "rmse", "sync_xy", "lateral"} <= set(arrays)
    for name, expected in arrays.items():
        np.testing.assert_array_equal(getattr(tables, name), expected, err_msg=name)
    assert np.isfinite(tables.rate).any()


def test_a_chunk_of_many_tiny_messages_is_read_one_record_at_a_time(tmp_path):
    """100,000 empty messages on a topic plot does not draw, in one uncompressed chunk:
    reading holds the chunk, not 100,000 record objects at once (those would take
    about ten times the chunk)."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message

    builder = RecordBuilder()
    Header(profile="", library="hostile").write(builder)
    inner = RecordBuilder()
    Channel(id=1, topic="/noise", message_encoding="json", schema_id=0, metadata={}).write(inner)
    Message(channel_id=1, log_time=0, data=b"{}", publish_time=0, sequence=0).write(inner)
    one = inner.end()
    header, record = one[: len(one) - 33], one[len(one) - 33 :]
    records = header + record * 100_000
    Chunk(
        compression="",
        data=records,
        message_start_time=0,
        message_end_time=0,
        uncompressed_crc=0,
        uncompressed_size=len(records),
    ).write(builder)
    DataEnd(data_section_crc=0).write(builder)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
    log = tmp_path / "tiny.mcap"
    log.write_bytes(b"\x89MCAP0\r\n" + builder.end() + b"\x89MCAP0\r\n")
    tracemalloc.start()
    try:
        data = read_log(log, topics=plotting._TOPICS, fields=plotting._FIELDS)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert not data.truncated and "/noise" not in data.topics
    assert peak < 3 * len(records) + (2 << 20), (peak, len(records))
