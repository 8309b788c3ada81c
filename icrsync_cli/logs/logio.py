"""MCAP I/O for run logs (an edge layer: the pure core never imports this module).

A run log is an MCAP file with profile ``""`` whose channels carry JSON messages
(message encoding ``json``) described by JSON Schemas (schema encoding
``jsonschema``, draft 2020-12). Every message has a ``t`` field, the simulated time
in seconds, and is logged with ``log_time = publish_time = round(t * 1e9)`` ns.

Writing goes to a temporary file created exclusively beside ``path``
(:class:`icrsync_cli.files.AtomicFile`); it is renamed to ``path`` only once it has
been finished (summary, indexes and footer written), so a finished name always
holds a finished, indexed log, and an existing file or link is never written
through. While writing, the current chunk is closed and the
file flushed at least every ``flush_every_s`` of simulated time, so a process that
is killed loses at most that much; such an unfinished file is still readable with
:func:`read_log`, which falls back to a linear scan.

The output holds no wall-clock time, host name or absolute path: identical inputs
give byte-identical files.
"""

from __future__ import annotations

import io
import json
import math
import os
import stat
import struct
import warnings
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import Any

import numpy as np
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, MessageIndex, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from icrsync_cli import __version__
from icrsync_cli.files import AtomicFile, OutputError

__all__ = [
    "LIBRARY",
    "RUN_METADATA_NAME",
    "SCHEMAS",
    "LogData",
    "LogError",
    "LogTruncatedWarning",
    "LogWriter",
    "decode_json",
    "encode_message",
    "read_log",
    "register_schema",
    "times",
    "topic_array",
]

LIBRARY = f"icrsync {__version__}"
"""Library string written to the MCAP header."""

RUN_METADATA_NAME = "icrsync.run"
"""Name of the metadata record holding the ``metadata`` passed to :class:`LogWriter`."""

MESSAGE_ENCODING = "json"
_DEFAULT_CHUNK_SIZE = 1024 * 1024  # mcap's default
_FALLBACK_CHUNK_SIZE = 16 * 1024


def _chunk_flush_kind() -> str | None:
    """How this mcap version lets us close the current chunk.

    mcap 1.6 has a public ``Writer.flush()`` (closes the chunk, writes it, flushes the
    stream). Versions without it have the private, name-mangled
    ``Writer.__finalize_chunk``; if neither exists the writer is given small chunks,
    which bounds what a kill loses by size rather than by simulated time.
    """
    if callable(getattr(Writer, "flush", None)):
        return "public"
    if callable(getattr(Writer, "_Writer__finalize_chunk", None)):  # pragma: no cover
        return "private"
    return None  # pragma: no cover


_CHUNK_FLUSH = _chunk_flush_kind()
SCHEMA_ENCODING = "jsonschema"
_MAGIC = b"\x89MCAP0\r\n"
_INF = math.inf


class LogError(Exception):
    """A file that cannot be read as an MCAP run log at all (e.g. bad magic)."""


class LogTruncatedWarning(UserWarning):
    """A log was unfinished or truncated and was read by a linear scan."""


# --------------------------------------------------------------------------- schemas

_DRAFT = "https://json-schema.org/draft/2020-12/schema"
_NUMBER = {"type": "number"}
_NUMBER_OR_NULL = {"type": ["number", "null"]}


def _num(description: str, nullable: bool = False) -> dict[str, Any]:
    return {**(_NUMBER_OR_NULL if nullable else _NUMBER), "description": description}


def _array(description: str, items: Mapping[str, Any], length: int | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "description": description, "items": dict(items)}
    if length is not None:
        out["minItems"] = length
        out["maxItems"] = length
    return out


def _per_wheel(description: str, nullable: bool = False) -> dict[str, Any]:
    items = _NUMBER_OR_NULL if nullable else _NUMBER
    return _array(description + "; one item per wheel, in rover wheel order", items)


def _schema(name: str, description: str, properties: dict[str, Any]) -> tuple[str, dict]:
    props = {"t": {"type": "number", "minimum": 0, "description": "simulated time, s"}}
    props.update(properties)
    return name, {
        "$schema": _DRAFT,
        "title": name,
        "description": description,
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": True,
    }


def _optional(key: str | tuple[str, ...], *args: Any) -> tuple[str, dict]:
    """``_schema(*args)`` with ``key`` (or keys) not required (older logs lack them)."""
    keys = (key,) if isinstance(key, str) else key
    name, schema = _schema(*args)
    schema["required"] = [k for k in schema["required"] if k not in keys]
    return name, schema


_ICR_N = _array(
    "ICR as a unit vector on the sphere (homogeneous coordinates n = [x, y, 1] / norm), "
    "dimensionless",
    _NUMBER,
    3,
)
_ICR_X = "ICR x in the body frame, m; null when the ICR is at infinity (straight motion)"
_ICR_Y = "ICR y in the body frame, m; null when the ICR is at infinity (straight motion)"
_CHART = {
    "type": "string",
    "enum": ["cartesian", "unisphere"],
    "description": "chart in which q and qdot are expressed (no unit)",
}
_Q = _array("ICR chart coordinates q; m (cartesian) or rad (unisphere)", _NUMBER, 2)
_QDOT = _array("rate of the chart coordinates; m/s (cartesian) or rad/s (unisphere)", _NUMBER, 2)

SCHEMAS: dict[str, tuple[str, dict]] = {
    "/steering/actual": _schema(
        "icrsync.SteeringState",
        "True steering state of every wheel (simulation ground truth).",
        {
            "angle": _per_wheel("steering angle, rad"),
            "rate": _per_wheel("steering rate, rad/s"),
        },
    ),
    "/steering/measured": _schema(
        "icrsync.SteeringMeasurement",
        "Measured steering state; null where a wheel has no valid measurement.",
        {
            "angle": _per_wheel("measured steering angle, rad", nullable=True),
            "rate": _per_wheel("measured steering rate, rad/s", nullable=True),
        },
    ),
    "/steering/command": _schema(
        "icrsync.SteeringCommand",
        "Steering command sent to every wheel; null where no command was sent.",
        {
            "rate": _per_wheel("commanded steering rate, rad/s", nullable=True),
            "angle": _per_wheel("commanded (reference) steering angle, rad", nullable=True),
        },
    ),
    "/icr/target": _schema(
        "icrsync.IcrTarget",
        "Target instantaneous centre of rotation (ICR) of the current sequence step.",
        {
            "x": _num(_ICR_X, nullable=True),
            "y": _num(_ICR_Y, nullable=True),
            "n": _ICR_N,
        },
    ),
    "/icr/plan": _schema(
        "icrsync.IcrPlan",
        "Planned (reference) ICR and its motion in the chart used by the controller.",
        {
            "x": _num(_ICR_X, nullable=True),
            "y": _num(_ICR_Y, nullable=True),
            "n": _ICR_N,
            "chart": _CHART,
            "q": _Q,
            "qdot": _QDOT,
        },
    ),
    "/icr/estimate": _schema(
        "icrsync.IcrEstimate",
        "Estimated ICR from the measured steering angles, with its covariance.",
        {
            "x": _num(_ICR_X, nullable=True),
            "y": _num(_ICR_Y, nullable=True),
            "n": _ICR_N,
            "chart": _CHART,
            "q": _Q,
            "qdot": _QDOT,
            "cov": _array(
                "covariance of the state [q, qdot], row-major 4x4; units are products of "
                "the units of q and qdot",
                _array("one row of the covariance", _NUMBER_OR_NULL, 4),
                4,
            ),
        },
    ),
    "/sync": _schema(
        "icrsync.Synchronization",
        "Synchronization error of the steering angles with respect to a common ICR.",
        {
            "n": _ICR_N,
            "rmse": {
                "type": "number",
                "minimum": 0,
                "description": "RMS of the wheels' angle errors with respect to the ICR n, rad",
            },
        },
    ),
    "/drive/command": _schema(
        "icrsync.DriveCommand",
        "Drive (wheel rolling) speed command.",
        {"speed": _per_wheel("commanded wheel ground speed, m/s")},
    ),
    "/events": _schema(
        "icrsync.Event",
        "Sequence event: a new target ICR, speed and steering mode.",
        {
            "x": _num(_ICR_X, nullable=True),
            "y": _num(_ICR_Y, nullable=True),
            "n": _ICR_N,
            "speed": _num("target rover speed, m/s"),
            "mode": {"type": "string", "description": "steering mode (no unit)"},
        },
    ),
    "/wheels/active": _schema(
        "icrsync.ActiveWheels",
        "Which wheels take part in the synchronization.",
        {
            "active": _array(
                "true where the wheel is active; one item per wheel, in rover wheel order",
                {"type": "boolean"},
            )
        },
    ),
    "/faults": _schema(
        "icrsync.Fault",
        "A wheel fault was detected or injected.",
        {
            "wheel": {"type": "string", "description": "wheel name (no unit)"},
            "reason": {"type": "string", "description": "fault kind or reason (no unit)"},
        },
    ),
    "/contact/forces": _schema(
        "icrsync.ContactForces",
        "Wheel-ground contact forces in each wheel's frame.",
        {
            "lateral": _per_wheel("lateral contact force, N"),
            "longitudinal": _per_wheel("longitudinal contact force, N"),
        },
    ),
    "/rover/twist": _schema(
        "icrsync.Twist",
        "Rover body twist in the body frame.",
        {
            "vx": _num("forward velocity, m/s"),
            "vy": _num("leftward velocity, m/s"),
            "wz": _num("yaw rate, rad/s"),
        },
    ),
    "/rover/pose": _schema(
        "icrsync.Pose2D",
        "Rover planar pose in the world frame.",
        {
            "x": _num("position x, m"),
            "y": _num("position y, m"),
            "yaw": _num("heading, rad"),
        },
    ),
    "/controller/status": _optional(
        ("route", "held", "reason"),
        "icrsync.ControllerStatus",
        "Controller status flags; further free-form fields may follow.",
        {
            "saturated": {
                "type": "boolean",
                "description": "true when a rate or acceleration limit was active (no unit)",
            },
            "infeasible": {
                "type": "boolean",
                "description": "true when the target could not be reached within limits (no unit)",
            },
            "route": {
                "type": "string",
                "enum": ["nearest", "other_way", "hold"],
                "description": (
                    "run-time frontier guard at the last new target: the nearest way, "
                    "the other way round (the nearest crosses a frontier), or hold"
                ),
            },
            "held": {
                "type": "boolean",
                "description": "true when the controller held its wheels (no unit)",
            },
            "reason": {
                "type": "string",
                "description": "why the controller held its wheels; empty when it steered",
            },
        },
    ),
}
"""Topic -> (schema name, JSON Schema) for the topics of a run log."""


def register_schema(topic: str, schema_name: str, schema: Mapping[str, Any]) -> None:
    """Add a topic to the module-wide :data:`SCHEMAS` registry.

    Parameters
    ----------
    topic : str
        Topic name.
    schema_name : str
        Name written to the MCAP schema record.
    schema : mapping
        JSON Schema of the topic's messages.

    Raises
    ------
    ValueError
        If the topic is already registered with a different name or schema.
    """
    entry = (schema_name, dict(schema))
    old = SCHEMAS.get(topic)
    if old is not None and old != entry:
        raise ValueError(f"topic {topic!r} is already registered with schema {old[0]!r}")
    SCHEMAS[topic] = entry


# --------------------------------------------------------------------------- encoding


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"object of type {type(o).__name__} is not JSON serializable")


def _scrub(o: Any) -> Any:
    """Return ``o`` with numpy converted and non-finite floats replaced by ``None``."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _scrub(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_scrub(v) for v in o]
    if isinstance(o, np.ndarray):
        return _scrub(o.tolist())
    if isinstance(o, np.generic):
        return _scrub(o.item())
    return o


_fast_encode = json.JSONEncoder(
    separators=(",", ":"), allow_nan=True, ensure_ascii=True, default=_default
).encode
_strict_encode = json.JSONEncoder(
    separators=(",", ":"), allow_nan=False, ensure_ascii=True, default=_default
).encode


def encode_message(msg: Mapping[str, Any]) -> bytes:
    """Encode a message as compact JSON with no ``NaN``/``Infinity`` tokens.

    Numpy arrays become lists (``ndarray.tolist``), numpy scalars Python scalars, and
    non-finite floats (NaN, +-inf) become ``null``.

    Parameters
    ----------
    msg : mapping
        The message: a dict of JSON-compatible values, numpy arrays and scalars.

    Returns
    -------
    bytes
        UTF-8 (ASCII) JSON.

    Raises
    ------
    TypeError
        If a value cannot be encoded.
    """
    # Fast path: encode with NaN allowed, and scrub only when a non-finite token might
    # be present. A string value containing "NaN"/"Infinity" merely costs a re-encode.
    s = _fast_encode(msg)
    if "NaN" in s or "Infinity" in s:
        s = _strict_encode(_scrub(msg))
    return s.encode("ascii")


def _schema_bytes(schema: Mapping[str, Any]) -> bytes:
    return json.dumps(schema, separators=(",", ":"), allow_nan=False).encode("utf-8")


def _media_type(name: str) -> str:
    if name.lower().endswith((".yaml", ".yml")):
        return "application/yaml"
    return "application/octet-stream"


def _check_str_dict(what: str, d: Mapping[str, str]) -> dict[str, str]:
    out = dict(d)
    for k, v in out.items():
        if not isinstance(k, str) or not isinstance(v, str):
            raise TypeError(f"{what}: keys and values must be str, got {k!r}: {v!r}")
    return out


_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, then Message fields
_MESSAGE_OPCODE = 0x05
_MESSAGE_FIXED = 2 + 4 + 8 + 8  # channel_id, sequence, log_time, publish_time


def _message_adder(writer: Writer):
    """``writer.add_message``, or an equivalent that writes the same bytes faster.

    mcap's ``Writer.add_message`` builds a ``Message`` record object and writes it
    field by field, about 6 µs a message, several times what the message itself
    costs. The equivalent below does the same bookkeeping (statistics, chunk times,
    message index) on the writer's own state and packs the record in one
    ``struct.pack``; the file is byte for byte the same. It relies on the internals
    of mcap 1.6, so it is used only when those are there and a sample record packs
    exactly as mcap's own ``Message.write`` writes it; otherwise the public method.
    """
    stats = getattr(writer, "_Writer__statistics", None)
    chunk = getattr(writer, "_Writer__chunk_builder", None)
    finalize = getattr(writer, "_Writer__finalize_chunk", None)
    chunk_size = getattr(writer, "_Writer__chunk_size", None)
    records = getattr(chunk, "record_writer", None)
    stat_fields = ("message_count", "message_start_time", "message_end_time")
    chunk_fields = ("num_messages", "message_start_time", "message_end_time")
    if (
        finalize is None
        or not isinstance(chunk_size, int)
        or not isinstance(getattr(records, "_buffer", None), io.BytesIO)
        or not all(hasattr(stats, a) for a in stat_fields)
        or not isinstance(getattr(stats, "channel_message_counts", None), defaultdict)
        or not all(hasattr(chunk, a) for a in chunk_fields)
        or not isinstance(getattr(chunk, "message_indices", None), dict)
        or not _MESSAGE_LAYOUT_OK
    ):
        return writer.add_message  # pragma: no cover - another mcap version
    pack = _MESSAGE_HEADER.pack
    counts = stats.channel_message_counts
    indices = chunk.message_indices

    def add(channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int):
        # Writer.add_message: the statistics (min/max written as comparisons)
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        counts[channel_id] += 1
        stats.message_count += 1
        # ChunkBuilder.add_message: chunk times, message index, the record
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        index = indices.get(channel_id)
        if not index:
            index = indices[channel_id] = _MessageIndex(channel_id=channel_id, records=[])
        buffer = records._buffer  # a new one after every finished chunk
        offset = buffer.tell()
        index.records.append((log_time, offset))
        chunk.num_messages += 1
        size = _MESSAGE_FIXED + len(data)
        buffer.write(pack(_MESSAGE_OPCODE, size, channel_id, sequence, log_time, publish_time))
        buffer.write(data)
        # Writer.__maybe_finalize_chunk
        if offset + 9 + size > chunk_size:
            finalize()

    return add


class _MessageIndex(MessageIndex):
    """mcap's ``MessageIndex`` record, its entries packed in one ``struct.pack``."""

    def write(self, stream) -> None:
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.records) * 16)
        stream.write(struct.pack(f"<{2 * len(self.records)}Q", *chain.from_iterable(self.records)))
        stream.finish_record()


def _message_layout_ok() -> bool:
    """Whether mcap writes a Message record as ``_MESSAGE_HEADER`` + data."""
    try:
        from mcap.data_stream import RecordBuilder

        builder = RecordBuilder()
        Message(channel_id=3, log_time=7, data=b"{}", publish_time=11, sequence=5).write(builder)
        expected = _MESSAGE_HEADER.pack(_MESSAGE_OPCODE, _MESSAGE_FIXED + 2, 3, 5, 7, 11) + b"{}"
        if builder.end() != expected:
            return False
        entries = [(7, 0), (9, 31), (2**40, 2**33)]
        MessageIndex(channel_id=4, records=entries).write(builder)
        _MessageIndex(channel_id=4, records=entries).write(builder)
        both = builder.end()
        return both[: len(both) // 2] == both[len(both) // 2 :]
    except Exception:  # pragma: no cover - another mcap version
        return False


_MESSAGE_LAYOUT_OK = _message_layout_ok()


# --------------------------------------------------------------------------- writer


class LogWriter:
    """Write a run log to an MCAP file, atomically.

    Use as a context manager::

        with LogWriter(path, {"config": "a.yaml"}) as log:
            log.write("/rover/pose", t, {"t": t, "x": x, "y": y, "yaw": yaw})

    Parameters
    ----------
    path : str or os.PathLike
        Final file name. Data go to an exclusive temporary file beside it
        (``part_path``, ``.<name>.<random>.part``) until the log is finished, then the
        file is renamed (``os.replace``) to ``path``. Parent directories are created.
    metadata : dict of str to str
        Written as the metadata record named :data:`RUN_METADATA_NAME` at open.
    attachments : iterable of (str, bytes)
        ``(name, data)`` pairs written at open; media type ``application/yaml`` for
        ``.yaml``/``.yml`` names, else ``application/octet-stream``; log and create
        times 0.
    flush_every_s : float, optional
        At least every this much *simulated* time (message ``t``), the current chunk is
        closed and written and the file flushed. Must be > 0 (``math.inf`` disables).
    keep_on_error : bool, optional
        What ``__exit__`` does on an ``Exception``: keep the finished partial log under
        ``path`` (default) or delete it. A partial log never replaces a file that
        existed before: that file is left as it was. An ``OSError`` of the log's own
        writes (a full disk) deletes the partial log and becomes an ``OutputError``.
        On ``KeyboardInterrupt``, ``SystemExit`` and other non-``Exception`` exits
        the partial log is always kept.

    Notes
    -----
    The MCAP writer is always finished (``finish()``), whether the log is closed,
    kept or deleted. Messages are JSON (see :func:`encode_message`), uncompressed.
    Callers that already hold a message's JSON bytes use :meth:`write_encoded`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: Mapping[str, str],
        attachments: Iterable[tuple[str, bytes]] = (),
        flush_every_s: float = 10.0,
        keep_on_error: bool = True,
    ) -> None:
        if not flush_every_s > 0:
            raise ValueError(f"flush_every_s must be > 0, got {flush_every_s!r}")
        run_meta = _check_str_dict("metadata", metadata)
        atts = [(str(name), bytes(data)) for name, data in attachments]
        self.path = Path(path)
        self.flush_every_s = float(flush_every_s)
        self.keep_on_error = keep_on_error
        self._schemas: dict[str, tuple[str, dict]] = {}
        self._schema_ids: dict[tuple[str, bytes], int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._next_flush_t = -_INF
        self._closed = False
        self._add = None  # set below: how a message record is added

        # An existing log is replaced by a complete one only, never by the partial log
        # of a run that failed (see __exit__).
        self._had_target = os.path.lexists(self.path)
        self._out = AtomicFile(self.path)  # exclusive temporary file beside the target
        self.part_path = self._out.temp_path
        self._fh = self._out.file  # closed in _finish
        try:
            self._writer = Writer(
                self._fh,
                chunk_size=_DEFAULT_CHUNK_SIZE if _CHUNK_FLUSH else _FALLBACK_CHUNK_SIZE,
                compression=CompressionType.NONE,
            )
            self._add = _message_adder(self._writer)
            self._writer.start(profile="", library=LIBRARY)
            self._writer.add_metadata(RUN_METADATA_NAME, run_meta)
            for name, data in atts:
                self._writer.add_attachment(
                    create_time=0, log_time=0, name=name, media_type=_media_type(name), data=data
                )
            self._fh.flush()
        except OSError as err:
            self._out.discard()
            raise OutputError(self.path, err.strerror or str(err)) from None
        except BaseException:
            self._out.discard()
            raise

    # ------------------------------------------------------------------ flushing

    def _flush(self) -> None:
        """Close the current chunk, write it and flush the file to the OS."""
        if _CHUNK_FLUSH == "public":
            self._writer.flush()
        elif _CHUNK_FLUSH == "private":  # mcap without a public flush()
            self._writer._Writer__finalize_chunk()  # type: ignore[attr-defined]
            self._fh.flush()
        else:  # pragma: no cover - no chunk flush at all: chunks are small instead
            self._fh.flush()

    # ------------------------------------------------------------------ API

    def register(self, topic: str, schema_name: str, schema: Mapping[str, Any]) -> None:
        """Register (or override) the schema of a topic for this writer only.

        Must be called before the first :meth:`write` on that topic.

        Parameters
        ----------
        topic : str
            Topic name.
        schema_name : str
            Name written to the MCAP schema record.
        schema : mapping
            JSON Schema of the messages.

        Raises
        ------
        ValueError
            If the topic's channel already exists with a different schema.
        """
        entry = (schema_name, dict(schema))
        if topic in self._channels and self._schemas.get(topic, SCHEMAS.get(topic)) != entry:
            raise ValueError(f"topic {topic!r} is already in use with another schema")
        self._schemas[topic] = entry

    def _open_channel(self, topic: str) -> int:
        self._check_open()
        entry = self._schemas.get(topic) or SCHEMAS.get(topic)
        if entry is None:
            raise ValueError(
                f"unknown topic {topic!r}: not in logio.SCHEMAS and not registered with "
                "LogWriter.register()"
            )
        name, schema = entry
        data = _schema_bytes(schema)
        schema_id = self._schema_ids.get((name, data))
        if schema_id is None:
            schema_id = self._writer.register_schema(name, SCHEMA_ENCODING, data)
            self._schema_ids[(name, data)] = schema_id
        channel_id = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
        self._channels[topic] = channel_id
        self._seq[channel_id] = 0
        return channel_id

    def write(self, topic: str, t: float, msg: Mapping[str, Any]) -> None:
        """Log one message.

        Parameters
        ----------
        topic : str
            Topic; must be in :data:`SCHEMAS` or registered with :meth:`register`.
        t : float
            Simulated time, s, >= 0; ``log_time = publish_time = round(t * 1e9)`` ns.
        msg : mapping
            The message (should contain ``t``); see :func:`encode_message`.

        Raises
        ------
        ValueError
            Unknown topic, non-finite or negative ``t``, or a closed writer.
        TypeError
            A value that cannot be encoded as JSON.
        """
        channel_id = self._channels.get(topic)
        if channel_id is None:
            channel_id = self._open_channel(topic)
        elif self._closed:
            self._check_open()
        if not 0.0 <= t < _INF:
            raise ValueError(f"{topic}: time must be finite and >= 0, got {t!r}")
        try:
            data = encode_message(msg)
        except (TypeError, ValueError) as e:
            raise TypeError(f"{topic}: cannot encode message at t={t}: {e}") from e
        self._write_data(channel_id, t, data)

    def write_encoded(self, topic: str, t: float, data: bytes) -> None:
        """Log one message that is already encoded.

        The same as :meth:`write` with ``data == encode_message(msg)``: ``data`` must
        be the compact JSON that :func:`encode_message` makes (the recorder's fast
        path builds it directly; see ``recording``).

        Parameters
        ----------
        topic : str
            Topic; must be in :data:`SCHEMAS` or registered with :meth:`register`.
        t : float
            Simulated time, s, >= 0.
        data : bytes
            The message's JSON.

        Raises
        ------
        ValueError
            Unknown topic, non-finite or negative ``t``, or a closed writer.
        """
        channel_id = self._channels.get(topic)
        if channel_id is None:
            channel_id = self._open_channel(topic)
        elif self._closed:
            self._check_open()
        if not 0.0 <= t < _INF:
            raise ValueError(f"{topic}: time must be finite and >= 0, got {t!r}")
        self._write_data(channel_id, t, data)

    def _write_data(self, channel_id: int, t: float, data: bytes) -> None:
        ns = round(t * 1e9)
        seq = self._seq[channel_id] + 1
        self._seq[channel_id] = seq
        self._add(channel_id, ns, data, ns, seq)
        if t >= self._next_flush_t:
            self._flush()
            self._next_flush_t = t + self.flush_every_s

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record.

        Parameters
        ----------
        name : str
            Record name (:data:`RUN_METADATA_NAME` is used by the constructor).
        data : dict of str to str
            Key-value pairs.
        """
        self._check_open()
        self._writer.add_metadata(name, _check_str_dict(f"metadata {name!r}", data))

    def close(self) -> None:
        """Finish the log and rename its temporary file to ``path``. Idempotent."""
        if self._closed:
            return
        self._finish(keep=True)

    def abort(self, keep_partial: bool) -> None:
        """Finish the log after an error or interrupt. Idempotent.

        Parameters
        ----------
        keep_partial : bool
            If true, the finished, indexed log of everything written so far is renamed
            to ``path``; else it is deleted.
        """
        if self._closed:
            return
        self._finish(keep=keep_partial)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` or :meth:`abort` has run."""
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: log writer is closed")

    def _finish(self, keep: bool) -> None:
        self._closed = True
        if not keep:
            try:
                self._writer.finish()
            except Exception:  # pragma: no cover - the file is deleted anyway
                pass
            self._out.discard()
            return
        try:
            self._writer.finish()
        except OSError as err:  # a full disk, typically: the old target stays
            self._out.discard()
            raise OutputError(self.path, err.strerror or str(err)) from None
        except BaseException:
            self._out.discard()
            raise
        self._out.commit()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, OSError) and exc.filename is None:
            # A write of this log failed (full disk, I/O error): nothing is renamed.
            self.abort(keep_partial=False)
            raise OutputError(self.path, exc.strerror or str(exc)) from None
        elif issubclass(exc_type, Exception):
            # A failed run may leave its partial log only where there was no file.
            self.abort(keep_partial=self.keep_on_error and not self._had_target)
        else:  # KeyboardInterrupt, SystemExit, ...: keep; the caller reports it
            self.abort(keep_partial=True)
        return False


# --------------------------------------------------------------------------- reader


@dataclass
class LogData:
    """A decoded run log.

    Attributes
    ----------
    metadata : dict of str to dict of str to str
        Metadata records by name.
    attachments : dict of str to bytes
        Attachment data by name.
    topics : dict of str to list of dict
        Decoded JSON messages per topic, in log-time order.
    truncated : bool
        True if the file was unfinished or truncated and was read by a linear scan.
    log_times : dict of str to list of int
        MCAP ``log_time`` (ns) of every message, parallel to ``topics``.
    """

    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    topics: dict[str, list[dict]] = field(default_factory=dict)
    truncated: bool = False
    log_times: dict[str, list[int]] = field(default_factory=dict)


MAX_MESSAGE_BYTES = 4 * 1024 * 1024
"""Largest JSON message or metadata value decoded, bytes (a /scene is ~50 KB)."""
MAX_JSON_DEPTH = 32
"""Deepest nesting of a decoded JSON value (the log contract needs 3)."""
_MAX_INT_DIGITS = 309  # wider integers have no float value
_FLOAT_MAX = float(np.finfo(float).max)


def _json_int(text: str) -> int | float:
    if len(text.lstrip("-")) >= _MAX_INT_DIGITS:
        raise ValueError(f"integer of {len(text.lstrip('-'))} digits is out of range")
    return int(text)


def _json_constant(name: str):
    raise ValueError(f"{name} is not JSON (the writer writes null)")


_bounded_decoder = json.JSONDecoder(parse_int=_json_int, parse_constant=_json_constant)


def _depth_problem(value: Any, limit: int) -> str | None:
    """Walk a decoded value without recursion; say what is wrong with its shape."""
    stack = [(value, 1)]
    while stack:
        v, depth = stack.pop()
        if isinstance(v, dict):
            items = v.values()
        elif isinstance(v, list):
            items = v
        elif isinstance(v, float) and not math.isfinite(v):
            return "a number out of range"
        else:
            continue
        if depth > limit:
            return f"nested more than {limit} levels deep"
        stack.extend((x, depth + 1) for x in items if isinstance(x, (dict, list, float)))
    return None


def decode_json(data: bytes | str, max_bytes: int = MAX_MESSAGE_BYTES, walk: bool = True) -> Any:
    """Decode untrusted JSON with bounds on size, depth and numbers.

    ``walk=False`` leaves out the walk that checks depth and float range (the
    decoder's own recursion limit still ends any nesting): messages are checked by
    their schema instead, which is cheaper.

    Raises
    ------
    ValueError
        Larger than ``max_bytes``, not JSON, nested deeper than :data:`MAX_JSON_DEPTH`,
        an integer or a number beyond the float range, or a NaN/Infinity token.
    """
    if len(data) > max_bytes:
        raise ValueError(f"larger than {max_bytes} bytes")
    try:
        text = data.decode("utf-8") if isinstance(data, (bytes, bytearray, memoryview)) else data
        value = _bounded_decoder.decode(text)
    except RecursionError:
        raise ValueError(f"nested more than {MAX_JSON_DEPTH} levels deep") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"not UTF-8 ({e.reason})") from None
    problem = _depth_problem(value, MAX_JSON_DEPTH) if walk else None
    if problem is not None:
        raise ValueError(problem)
    return value


def _schema_problem(value: Any, schema: Mapping[str, Any], where: str) -> str | None:
    """What in ``value`` the (subset of) JSON Schema of :data:`SCHEMAS` refuses."""
    kinds = schema.get("type")
    kinds = [kinds] if isinstance(kinds, str) else list(kinds or [])
    ok = not kinds
    for kind in kinds:
        if kind == "number":
            ok = isinstance(value, int) and not isinstance(value, bool)
            ok = ok or (isinstance(value, float) and math.isfinite(value))
        elif kind == "null":
            ok = value is None
        elif kind == "string":
            ok = isinstance(value, str)
        elif kind == "boolean":
            ok = isinstance(value, bool)
        elif kind == "array":
            ok = isinstance(value, list)
        elif kind == "object":
            ok = isinstance(value, dict)
        if ok:
            break
    if not ok:
        return f"{where} must be {' or '.join(kinds)}, got {type(value).__name__}"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if "minimum" in schema and value < schema["minimum"]:
            return f"{where} must be >= {schema['minimum']}"
    if "enum" in schema and value not in schema["enum"]:
        return f"{where} must be one of {', '.join(map(str, schema['enum']))}"
    if isinstance(value, list):
        if not schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", len(value)):
            return f"{where} has {len(value)} items"
        items = schema.get("items")
        if items:
            for k, item in enumerate(value):
                problem = _schema_problem(item, items, f"{where}[{k}]")
                if problem:
                    return problem
    if isinstance(value, dict):
        for key in schema.get("required", ()):
            if key not in value:
                return f"{where}.{key} is missing" if where else f"field {key!r} is missing"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                problem = _schema_problem(value[key], sub, f"{where}.{key}" if where else key)
                if problem:
                    return problem
    return None


class _Collector:
    """Decodes and checks messages as they are read, keeping only what is asked for."""

    def __init__(self, path: Path, truncated: bool, topics: Iterable[str] | None) -> None:
        self.path = path
        self.data = LogData(truncated=truncated)
        self.wanted = None if topics is None else set(topics)
        self.channels: dict[int, Channel] = {}
        self.count = 0

    def channel(self, ch: Channel) -> None:
        self.channels[ch.id] = ch
        if ch.message_encoding == MESSAGE_ENCODING and self._wants(ch.topic):
            self.data.topics.setdefault(ch.topic, [])
            self.data.log_times.setdefault(ch.topic, [])

    def _wants(self, topic: str) -> bool:
        return self.wanted is None or topic in self.wanted

    def message(self, m: Message) -> None:
        self.count += 1
        ch = self.channels.get(m.channel_id)
        if ch is None or ch.message_encoding != MESSAGE_ENCODING or not self._wants(ch.topic):
            return
        try:
            msg = decode_json(m.data, walk=False)
        except ValueError as e:
            self._fail(ch.topic, m.log_time, f"is not valid JSON: {e}")
        if not isinstance(msg, dict):
            self._fail(ch.topic, m.log_time, f"is JSON {type(msg).__name__}, not an object")
        known = SCHEMAS.get(ch.topic)
        if known is not None:
            problem = _schema_problem(msg, known[1], "")
            if problem:
                self._fail(ch.topic, m.log_time, f"does not match its schema: {problem}")
        self.data.topics[ch.topic].append(msg)
        self.data.log_times[ch.topic].append(m.log_time)

    def _fail(self, topic: str, log_time: int, what: str):
        raise LogError(f"{self.path}: message on {topic} at log time {log_time / 1e9:.9f} s {what}")

    def record(self, rec: Metadata | Attachment) -> None:
        if isinstance(rec, Metadata):
            self.data.metadata[rec.name] = dict(rec.metadata)
        else:
            self.data.attachments[rec.name] = bytes(rec.data)

    def sort(self) -> None:
        """Order each topic by log time (stable: file order within a time)."""
        for topic, msgs in self.data.topics.items():
            lts = self.data.log_times[topic]
            if any(a > b for a, b in zip(lts, lts[1:], strict=False)):
                order = sorted(range(len(lts)), key=lts.__getitem__)
                self.data.topics[topic] = [msgs[i] for i in order]
                self.data.log_times[topic] = [lts[i] for i in order]


def _read_indexed(f: io.BufferedReader, size: int, out: _Collector) -> bool:
    """Read a finished file through its summary; False if it is unfinished."""
    if size < 2 * len(_MAGIC):
        return False
    f.seek(size - len(_MAGIC))
    if f.read(len(_MAGIC)) != _MAGIC:
        return False
    f.seek(0)
    reader = make_reader(f, validate_crcs=True)
    summary = reader.get_summary()
    if summary is None:
        return False
    for ch in sorted(summary.channels.values(), key=lambda c: c.id):
        out.channel(ch)
    if out.wanted is None or out.wanted:
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.id not in out.channels:
                out.channel(channel)
            out.message(message)
    for rec in chain(reader.iter_metadata(), reader.iter_attachments()):
        out.record(rec)
    return True


def _read_linear(f: io.BufferedReader, out: _Collector) -> bool:
    """Scan records from the start into ``out``; return whether the file was complete."""
    f.seek(0)
    try:
        for record in StreamReader(f, validate_crcs=True).records:
            if isinstance(record, Message):
                out.message(record)
            elif isinstance(record, Channel):
                out.channel(record)
            elif isinstance(record, (Metadata, Attachment)):
                out.record(record)
        # StreamReader stops normally only after the footer and the closing magic.
        complete = True
    except LogError:
        raise
    except Exception:  # any other error ends a truncated file: keep the prefix
        complete = False
    out.sort()
    return complete


def _open_regular(path: Path) -> io.BufferedReader:
    """Open a regular file for reading; refuse FIFOs, devices and sockets without blocking.

    ``O_NONBLOCK`` makes opening a FIFO return at once instead of waiting for a writer,
    and ``fstat`` judges the file actually opened, not a name that may have changed.
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise LogError(f"{path}: is a directory, not a log file")
        if not stat.S_ISREG(mode):
            raise LogError(f"{path}: is not a regular file (a FIFO, device or socket); not read")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_log(path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> LogData:
    """Read a run log, as untrusted input.

    A finished file is read through its index. An unfinished or truncated one (no
    footer, or an error midway) is read by a linear scan that keeps every record
    decoded before the damage; then one :class:`LogTruncatedWarning` is emitted and
    ``truncated`` is set. Messages are decoded as they are read (:func:`decode_json`:
    size, depth and number bounds), must be JSON objects, and those of the topics of
    :data:`SCHEMAS` must match their schema. FIFOs, devices and sockets are refused
    before they are opened for reading.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file.
    topics : iterable of str, optional
        Decode only these topics' messages (``()``: metadata and attachments only);
        None decodes every topic.

    Returns
    -------
    LogData
        Metadata, attachments and decoded messages.

    Raises
    ------
    LogError
        If the file is not a regular MCAP file, or a message is malformed (the message
        names the topic and the log time).
    FileNotFoundError
        If the file does not exist.
    """
    path = Path(path)
    with _open_regular(path) as f:
        if f.read(len(_MAGIC)) != _MAGIC:
            raise LogError(f"{path}: not an MCAP file (bad magic)")
        size = f.seek(0, io.SEEK_END)
        out = _Collector(path, False, topics)
        try:
            indexed = _read_indexed(f, size, out)
        except LogError:
            raise
        except Exception:  # a damaged index: fall back to a scan
            indexed = False
        if not indexed:
            out = _Collector(path, False, topics)
            out.data.truncated = not _read_linear(f, out)
    if out.data.truncated:
        warnings.warn(
            f"{path}: log is unfinished or truncated; read {out.count} messages by a linear scan",
            LogTruncatedWarning,
            stacklevel=2,
        )
    return out.data


def topic_array(data: LogData, topic: str, field: str) -> np.ndarray:
    """Stack one field of a topic's messages into a float array.

    Parameters
    ----------
    data : LogData
        A log read by :func:`read_log`.
    topic : str
        Topic name; a topic absent from the log gives an empty array.
    field : str
        Message field. Scalars give shape ``(M,)``, lists ``(M, N)``, and so on;
        ``None`` (and a field missing from a message) becomes NaN, booleans 0/1.

    Returns
    -------
    numpy.ndarray
        Float array with one row per message.

    Raises
    ------
    ValueError
        If the field is ragged or not numeric.
    """
    msgs = data.topics.get(topic, [])
    if not msgs:
        return np.empty((0,), dtype=float)
    try:
        return np.array([m.get(field) for m in msgs], dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{topic}.{field}: not a regular numeric field: {e}") from e


def times(data: LogData, topic: str) -> np.ndarray:
    """Times of a topic's messages, s.

    Parameters
    ----------
    data : LogData
        A log read by :func:`read_log`.
    topic : str
        Topic name; a topic absent from the log gives an empty array.

    Returns
    -------
    numpy.ndarray
        The messages' ``t`` field, or ``log_time / 1e9`` for a message without a
        numeric ``t``; shape ``(M,)``.
    """
    msgs = data.topics.get(topic, [])
    lts = data.log_times.get(topic, [])
    out = np.empty(len(msgs), dtype=float)
    for i, m in enumerate(msgs):
        t = m.get("t")
        if isinstance(t, (int, float)) and not isinstance(t, bool):
            out[i] = t
        else:
            out[i] = lts[i] / 1e9 if i < len(lts) else math.nan
    return out
