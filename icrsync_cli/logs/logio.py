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
import warnings
import zlib
from collections.abc import Iterable, Iterator, Mapping
from collections.abc import Mapping as MappingABC
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from icrsync_cli import __version__
from icrsync_cli.files import AtomicFile, OutputError

from .contract import SCHEMAS, scrub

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
_CHUNK_SIZE = 1024 * 1024  # mcap's default; a chunk is also closed every flush_every_s
COMPRESSION = "zstd"
"""Chunk compression of the logs written: zstd (``zstandard``), deterministic for a
given input and library version, so identical runs still give identical bytes."""


SCHEMA_ENCODING = "jsonschema"
_MAGIC = b"\x89MCAP0\r\n"
_INF = math.inf


class LogError(Exception):
    """A file that cannot be read as an MCAP run log at all (e.g. bad magic)."""


class LogTruncatedWarning(UserWarning):
    """A log was unfinished or truncated and was read by a linear scan."""


# --------------------------------------------------------------------------- schemas

# The log contract (topic -> schema) is defined once, in contract.py.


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
        s = _strict_encode(scrub(msg))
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
    kept or deleted. Messages are JSON (see :func:`encode_message`) in zstd-compressed
    chunks (:data:`COMPRESSION`).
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

        # An existing log is replaced by a complete one only, never by the partial log
        # of a run that failed (see __exit__).
        self._had_target = os.path.lexists(self.path)
        self._out = AtomicFile(self.path)  # exclusive temporary file beside the target
        self.part_path = self._out.temp_path
        self._fh = self._out.file  # closed in _finish
        try:
            self._writer = Writer(
                self._fh, chunk_size=_CHUNK_SIZE, compression=CompressionType.ZSTD
            )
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
        self._writer.flush()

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
        self._writer.add_message(channel_id, ns, data, ns, seq)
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


class _Column:
    """One field of a topic's messages as a growing array: numbers (NaN for null or a
    missing field), lists of numbers of one width, or, for anything else, objects."""

    def __init__(self, capacity: int) -> None:
        self.capacity = max(int(capacity), 16)
        self.kind = ""  # "" (only nulls so far), "num", "vec" or "obj"
        self.values: Any = None

    def _grow(self, need: int) -> None:
        cap = self.capacity
        while cap < need:
            cap *= 2
        if self.kind in ("num", "vec") and cap != len(self.values):
            grown = np.full((cap, *self.values.shape[1:]), np.nan)
            grown[: len(self.values)] = self.values
            self.values = grown
        self.capacity = cap

    def put(self, i: int, v: Any) -> None:
        if v is None and self.kind != "obj":
            return  # NaN already (or still no kind)
        kind = _kind(v)
        if self.kind == "":
            self._start(kind, v, i)
        elif kind != self.kind or (kind == "vec" and len(v) != self.values.shape[1]):
            self._to_objects(i)
        if i >= self.capacity:
            self._grow(i + 1)
        if self.kind == "obj":
            self.values.extend([None] * (i + 1 - len(self.values)))
            self.values[i] = v
        else:
            self.values[i] = [math.nan if x is None else x for x in v] if kind == "vec" else v

    def _start(self, kind: str, v: Any, i: int) -> None:
        self.kind = kind
        if kind == "num":
            self.values = np.full(self.capacity, np.nan)
        elif kind == "vec":
            self.values = np.full((self.capacity, len(v)), np.nan)
        else:
            self.values = [None] * i

    def _to_objects(self, n: int) -> None:
        """Mixed kinds (a hostile or foreign log): keep exact values from here on."""
        self.values = [self.get(i) for i in range(n)]
        self.kind = "obj"

    def get(self, i: int) -> Any:
        if self.kind == "num":
            v = float(self.values[i])
            return None if v != v else v
        if self.kind == "vec":
            return [None if x != x else x for x in self.values[i].tolist()]
        if self.kind == "obj":
            return self.values[i] if i < len(self.values) else None
        return None

    def trimmed(self, n: int) -> None:
        if self.kind in ("num", "vec") and len(self.values) != n:
            self.values = self.values[:n].copy()
        elif self.kind == "obj":
            self.values.extend([None] * (n - len(self.values)))
        self.capacity = max(n, 1)

    def reorder(self, order: np.ndarray) -> None:
        if self.kind in ("num", "vec"):
            self.values = self.values[order]
        elif self.kind == "obj":
            self.values = [self.values[i] for i in order]


def _kind(v: Any) -> str:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return "num"
    if isinstance(v, list) and all(
        x is None or (isinstance(x, (int, float)) and not isinstance(x, bool)) for x in v
    ):
        return "vec"
    return "obj"


class MessageTable(SequenceABC):
    """The messages of one topic, kept as one array per requested field.

    A read-only sequence of mappings (``table[i].get("angle")``), as a list of decoded
    messages would be, but its memory is that of the arrays: ``column(name)`` gives a
    field as a float array, shape ``(M,)`` for numbers and ``(M, W)`` for lists of W
    numbers, NaN where a message has null or lacks the field. Fields that are not
    numbers (strings, objects, mixed lengths) are kept as Python values.
    """

    def __init__(self, fields: Iterable[str], capacity: int = 0) -> None:
        self.fields = tuple(dict.fromkeys(fields))
        self._n = 0
        self._cols = {f: _Column(capacity) for f in self.fields}
        self.log_times = np.zeros(max(int(capacity), 16), dtype=np.int64)
        """MCAP ``log_time`` of every message, ns, shape ``(M,)``."""

    def append(self, msg: Mapping[str, Any], log_time: int = 0) -> None:
        i = self._n
        for name, col in self._cols.items():
            col.put(i, msg.get(name))
        if i >= len(self.log_times):
            self.log_times = np.concatenate([self.log_times, np.zeros_like(self.log_times)])
        self.log_times[i] = log_time
        self._n = i + 1

    def column(self, name: str) -> np.ndarray | None:
        """A numeric field as a float array (NaN for null); None if it is not numeric."""
        col = self._cols.get(name)
        if col is None:
            return None
        if col.kind == "":
            return np.full(self._n, np.nan)
        if col.kind in ("num", "vec"):
            return col.values[: self._n]
        return None

    def _finish(self) -> None:
        """Trim to the messages read and put them in log-time order (stable)."""
        times = self.log_times[: self._n]
        order = None
        if np.any(times[1:] < times[:-1]):
            order = np.argsort(times, kind="stable")
        self.log_times = times.copy() if order is None else times[order]
        for col in self._cols.values():
            col.trimmed(self._n)
            if order is not None:
                col.reorder(order)

    @property
    def nbytes(self) -> int:
        """Bytes held by the numeric columns."""
        return sum(c.values.nbytes for c in self._cols.values() if c.kind in ("num", "vec"))

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(self._n))]
        if not -self._n <= i < self._n:
            raise IndexError(i)
        return _Row(self, i % self._n)


class _Row(MappingABC):
    """One message of a :class:`MessageTable` (its requested fields)."""

    def __init__(self, table: MessageTable, i: int) -> None:
        self._table, self._i = table, i

    def __getitem__(self, name: str) -> Any:
        col = self._table._cols.get(name)
        if col is None:
            raise KeyError(name)
        return col.get(self._i)

    def __iter__(self):
        return iter(self._table.fields)

    def __len__(self) -> int:
        return len(self._table.fields)


class _Collector:
    """Decodes and checks messages as they are read, keeping only what is asked for."""

    def __init__(
        self,
        path: Path,
        topics: Iterable[str] | None,
        fields: Mapping[str, Iterable[str]] | None = None,
        counts: Mapping[str, int] | None = None,
    ) -> None:
        self.path = path
        self.data = LogData()
        self.fields = dict(fields or {})
        self.wanted = None if topics is None else set(topics) | set(self.fields)
        self.counts = dict(counts or {})
        self.channels: dict[int, Channel] = {}
        self.count = 0

    def channel(self, ch: Channel) -> None:
        self.channels[ch.id] = ch
        topic = ch.topic
        if ch.message_encoding == MESSAGE_ENCODING and self._wants(topic):
            if topic in self.fields and topic not in self.data.topics:
                self.data.topics[topic] = MessageTable(
                    self.fields[topic], self.counts.get(topic, 0)
                )
            self.data.topics.setdefault(topic, [])
            self.data.log_times.setdefault(topic, [])

    def _wants(self, topic: str) -> bool:
        return self.wanted is None or topic in self.wanted

    @property
    def wants_messages(self) -> bool:
        return self.wanted is None or bool(self.wanted)

    def add(self, record: Any) -> None:
        if isinstance(record, Message):
            self.message(record)
        elif isinstance(record, Channel):
            self.channel(record)
        elif isinstance(record, (Metadata, Attachment)):
            self.record(record)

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
        kept = self.data.topics[ch.topic]
        if isinstance(kept, MessageTable):
            kept.append(msg, m.log_time)
        else:
            kept.append(msg)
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
            if isinstance(msgs, MessageTable):
                msgs._finish()
                self.data.log_times[topic] = msgs.log_times
                continue
            lts = self.data.log_times[topic]
            if any(a > b for a, b in zip(lts, lts[1:], strict=False)):
                order = sorted(range(len(lts)), key=lts.__getitem__)
                self.data.topics[topic] = [msgs[i] for i in order]
                self.data.log_times[topic] = [lts[i] for i in order]


MAX_CHUNK_BYTES = 64 * 1024 * 1024
"""Largest uncompressed chunk read, bytes (the writer closes its chunks at 1 MiB)."""
MAX_RECORD_BYTES = MAX_CHUNK_BYTES + 1024 * 1024
"""Largest record read as it is stored (a compressed chunk, an attachment), bytes."""
_CODECS = ("", "zstd", "lz4")


class _Damaged(Exception):
    """A chunk that cannot be read (bad compressed data or CRC): the file ends there."""


def _read_at_most(read, limit: int) -> bytes:
    """Up to ``limit + 1`` bytes from ``read``: one more than allowed shows an excess."""
    parts, n = [], 0
    while n <= limit:
        block = read(min(1 << 20, limit + 1 - n))
        if not block:
            break
        parts.append(block)
        n += len(block)
    return b"".join(parts)


def _inflate(chunk: Chunk, path: Path) -> bytes:
    """A chunk's records, decompressed with the size it declares as a hard bound.

    The declared size is checked before anything is decompressed, and decompression
    stops one byte past it: a chunk cannot make the reader allocate more than
    :data:`MAX_CHUNK_BYTES`, whatever its compressed data claim or contain.
    """
    declared = chunk.uncompressed_size
    if chunk.compression not in _CODECS:
        raise LogError(f"{path}: a chunk is compressed with {chunk.compression!r}, not zstd or lz4")
    if declared > MAX_CHUNK_BYTES:
        raise LogError(
            f"{path}: a chunk declares {declared} bytes uncompressed, more than the bound "
            f"of {MAX_CHUNK_BYTES}; not read"
        )
    try:
        if chunk.compression == "zstd":
            import zstandard

            reader = zstandard.ZstdDecompressor().stream_reader(chunk.data, read_across_frames=True)
            with reader:
                data = _read_at_most(reader.read, declared)
        elif chunk.compression == "lz4":
            import lz4.frame

            with lz4.frame.open(io.BytesIO(chunk.data), "rb") as reader:
                data = _read_at_most(reader.read, declared)
        else:
            data = chunk.data
    except Exception as e:  # zstd/lz4 errors on damaged data
        raise _Damaged(str(e)) from None
    if len(data) > declared:
        raise LogError(
            f"{path}: a chunk decompresses to more than the {declared} bytes it declares; not read"
        )
    if len(data) < declared or (
        chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc
    ):
        raise _Damaged("chunk size or CRC")
    return data


def _chunk_records(chunk: Chunk, path: Path) -> Iterator[Message | Channel]:
    """The Message and Channel records of a chunk, one at a time (a chunk of a million
    tiny messages never becomes a million objects at once)."""
    data = _inflate(chunk, path)
    end = len(data)
    stream = ReadDataStream(io.BytesIO(data))
    while stream.count < end:
        if end - stream.count < 9:
            raise _Damaged("a record header is cut off")
        opcode, length = stream.read1(), stream.read8()
        start = stream.count
        if length > end - start:
            raise _Damaged("a record runs past its chunk")
        if opcode == Opcode.MESSAGE:
            yield Message.read(stream, length)
        elif opcode == Opcode.CHANNEL:
            yield Channel.read(stream)
        padding = length - (stream.count - start)
        if padding < 0:
            raise _Damaged("a record is longer than its length")
        stream.read(padding)  # the rest of a record, or one this reader does not use


def _scan(f: io.BufferedReader, out: _Collector) -> bool:
    """Read every record from the start into ``out``; return whether the file was complete.

    One pass, chunk by chunk (:func:`_inflate` bounds each), so memory holds one chunk
    and what ``out`` keeps. A file that ends early or is damaged midway keeps every
    record before the damage.
    """
    f.seek(0)
    reader = StreamReader(
        f, emit_chunks=True, validate_crcs=True, record_size_limit=MAX_RECORD_BYTES
    )
    try:
        for record in reader.records:
            if isinstance(record, Chunk):
                if out.wants_messages:  # rerun needs the metadata only
                    for inner in _chunk_records(record, out.path):
                        out.add(inner)
            else:
                out.add(record)
        # StreamReader stops normally only after the footer and the closing magic.
        complete = True
    except LogError:
        raise
    except RecordLengthLimitExceeded:
        raise LogError(
            f"{out.path}: a record is larger than the bound of {MAX_RECORD_BYTES} bytes; not read"
        ) from None
    except Exception:  # any other error ends a truncated file: keep the prefix
        complete = False
    out.sort()
    return complete


_MAX_HINT = 4_000_000  # rows preallocated at most on a log's word (twice the period bound)


def _message_counts(f: io.BufferedReader, size: int) -> dict[str, int]:
    """Messages per topic from a finished file's statistics: capacity hints only, and
    a log's word is not trusted beyond its size (at most one row a byte of the file, at
    most :data:`_MAX_HINT`); the arrays grow if the hint was short."""
    try:
        if size < 2 * len(_MAGIC):
            return {}
        f.seek(size - len(_MAGIC))
        if f.read(len(_MAGIC)) != _MAGIC:
            return {}
        f.seek(0)
        summary = make_reader(f).get_summary()
        if summary is None or summary.statistics is None:
            return {}
        most = sum(min(c.uncompressed_size, MAX_CHUNK_BYTES) for c in summary.chunk_indexes)
        most = min(most // 31, size, _MAX_HINT)  # a Message record is at least 31 bytes
        counts = {}
        for cid, n in summary.statistics.channel_message_counts.items():
            ch = summary.channels.get(cid)
            if ch is not None and 0 < n <= most:
                counts[ch.topic] = min(most, counts.get(ch.topic, 0) + int(n))
        return counts
    except Exception:  # a damaged summary gives no hints
        return {}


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


def read_log(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
    fields: Mapping[str, Iterable[str]] | None = None,
) -> LogData:
    """Read a run log, as untrusted input, in one streaming pass.

    Every record is read in file order, chunk by chunk; a chunk's declared
    uncompressed size is checked against :data:`MAX_CHUNK_BYTES` before it is
    decompressed, and decompression stops at that size. A file that is unfinished,
    truncated or damaged midway (no footer, a bad CRC) keeps every record before the
    damage; then one :class:`LogTruncatedWarning` is emitted and ``truncated`` is set.
    Messages are decoded as they are read (:func:`decode_json`: size, depth and
    number bounds), must be JSON objects, and those of the topics of :data:`SCHEMAS`
    must match their schema. Each topic is in log-time order. FIFOs, devices and
    sockets are refused before they are opened for reading.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file.
    topics : iterable of str, optional
        Decode only these topics' messages (``()``: metadata and attachments only);
        None decodes every topic.
    fields : mapping of str to iterable of str, optional
        Topics whose messages are kept as a :class:`MessageTable` of these fields
        (arrays: memory that grows with the log only by what the arrays hold) instead
        of a list of dicts; their topics are decoded too.

    Returns
    -------
    LogData
        Metadata, attachments and decoded messages.

    Raises
    ------
    LogError
        If the file is not a regular MCAP file, a message is malformed (the message
        names the topic and the log time), or a chunk or record exceeds its bound.
    FileNotFoundError
        If the file does not exist.
    """
    path = Path(path)
    with _open_regular(path) as f:
        if f.read(len(_MAGIC)) != _MAGIC:
            raise LogError(f"{path}: not an MCAP file (bad magic)")
        size = f.seek(0, io.SEEK_END)
        counts = _message_counts(f, size) if fields else {}
        out = _Collector(path, topics, fields, counts)
        out.data.truncated = not _scan(f, out)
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
