"""Load rover and sequence YAML files into validated frozen dataclasses.

This is the edge layer: everything the user writes is checked here, once, so the
pure core can trust the :mod:`icrsync_cli.core.model` values it receives. Every problem is
reported as a :class:`ConfigError` that names the file, the key path (such as
``wheels[3].x`` or ``events[7].icr``) and what to fix, on a single line.

Only PyYAML's safe loader is used, after a size check and a budget scan of nodes and
depth (:data:`MAX_FILE_BYTES`, :data:`MAX_YAML_NODES`, :data:`MAX_YAML_DEPTH`); files
are read as bytes and decoded as UTF-8 here, so binary input, YAML tags such as
``!!python/object`` and syntax errors all become a :class:`ConfigError` rather than
some other exception.

Units are SI and radians in the body frame (x forward, y left), as in the paper.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import difflib
import errno
import math
import os
import re
import stat
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from icrsync_cli.core.controllers import closed_loop_poles
from icrsync_cli.core.model import (
    ACKERMANN,
    FAULT_DROPOUT,
    FAULT_KINDS,
    FAULT_SLOW,
    MODES,
    ContactParams,
    ControllerGains,
    DriveLimits,
    Event,
    Fault,
    Plant,
    Rover,
    SensorNoise,
    Sequence,
    SteeringLimits,
    Wheel,
    event_due,
    period_count,
)

__all__ = [
    "ConfigError",
    "default_rover",
    "load_rover",
    "load_sequence",
    "rover_from_dict",
    "sequence_from_dict",
]

# ---------------------------------------------------------------------------------------
# Bounds. Each one is stated in the error message that enforces it.

MAX_FILE_BYTES = 4 * 1024 * 1024
"""Largest YAML file read, bytes (checked before parsing; MAX_EVENTS events take ~0.5 MB)."""
MAX_YAML_NODES = 200_000
"""Most YAML nodes in one file, aliases counted as the nodes they repeat (checked by a
fast scan before the file is built: MAX_EVENTS events are about 90,000 nodes)."""
MAX_YAML_DEPTH = 32
"""Deepest nesting of YAML mappings and lists (a rover or sequence needs 4)."""

MIN_WHEELS = 3
MAX_WHEELS = 64
MAX_COORD = 100.0
"""Largest ``|x|`` or ``|y|`` of a wheel, m."""
COINCIDENT_TOL = 1e-6
"""Two wheels closer than this, m, are the same point."""
COLLINEAR_RTOL = 1e-9
"""Second singular value of the centred positions below this times the first: collinear."""

MAX_RATE = 100.0
MAX_ACCEL = 1000.0
HALF_PI = math.pi / 2
ANGLE_SNAP = 1e-6
"""Angle limits within this of +-pi/2 are taken as +-pi/2 exactly."""

MAX_RATE_HZ = 1000.0
MAX_GAIN = 100.0
MAX_NOISE = 1.0
MAX_STIFFNESS = 1e9
MAX_ROLLING_RESISTANCE = 1e6
MAX_FAULTS = 1000
MAX_PLANT_SCALE = 10.0
"""Largest ``plant.*_scale``: the true limit over the declared one."""
MAX_DELAY = 100
"""Largest ``plant.delay``, control periods."""
MAX_LAG = 10.0
"""Largest ``plant.lag``, s."""
MAX_PLAY = 0.5
"""Largest ``plant.backlash`` and ``plant.quantization``, rad."""

MAX_TIME = 1e5
"""Largest event time, fault time and sequence duration, s."""
MAX_EVENTS = 10_000
"""Most events in a sequence (the paper's have eleven); bounds parsing to seconds."""
MAX_SPEED = 100.0
MAX_DRIVE_SPEED = 100.0
"""Largest drive speed limit, m/s, and acceleration limit, m/s^2, of a rover file."""
MAX_DRIVE_ACCEL = 1000.0
MAX_ICR_COORD = 1e6
"""Largest finite ICR coordinate, m; farther ICRs are written with ``.inf``."""
MAX_PERIODS = 2_000_000
"""Largest ``duration * rate_hz``, controller periods per run."""
DEFAULT_DURATION_MARGIN = 20.0
"""Default duration is the last event time plus this, s."""

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_WHEEL_NAME_RE = re.compile(r"[A-Za-z0-9_.-]{1,32}")
_IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_WHEEL_INDEX_RE = re.compile(r"\bwheel (\d+)\b")

_BUILTIN_SOURCE = "<built-in exomars-breadboard>"

# The paper's Table II breadboard; identical to configs/exomars.yaml.
_EXOMARS: dict[str, Any] = {
    "name": "exomars-breadboard",
    "wheels": [
        {"name": "FL", "x": 0.68, "y": 0.60},
        {"name": "FR", "x": 0.68, "y": -0.60},
        {"name": "CL", "x": 0.0, "y": 0.60},
        {"name": "CR", "x": 0.0, "y": -0.60},
        {"name": "RL", "x": -0.68, "y": 0.60},
        {"name": "RR", "x": -0.68, "y": -0.60},
    ],
    "steering": {
        "max_rate": 0.16,
        "max_accel": 0.0302,
        "min_angle": -1.5707963,
        "max_angle": 1.5707963,
    },
    "controller": {"rate_hz": 5, "kv": 1.0, "ka": 4.0, "repulsion": 0.5},
    "sensors": {"angle_noise": 0.0, "rate_noise": 0.0},
    "contact": {
        "lateral_stiffness": 10000.0,
        "longitudinal_stiffness": 10000.0,
        "rolling_resistance": 50.0,
    },
    "drive": {"max_speed": 0.05, "max_accel": 0.01},
}


# ---------------------------------------------------------------------------------------
# The error type


class ConfigError(Exception):
    """A problem in a rover or sequence file, with where it is and how to fix it.

    Parameters
    ----------
    path : str
        The file, as the user gave it (or a description such as ``<dict>``).
    key : str
        Key path inside the file, such as ``wheels[3].x``, ``events[7].icr`` or
        ``steering.max_rate``; ``""`` for problems with the whole file.
    message : str
        What is wrong and what to do about it.

    Notes
    -----
    ``str(err)`` is one line, ``"{path}: {key}: {message}"``, or ``"{path}: {message}"``
    when ``key`` is empty.
    """

    def __init__(self, path: str, key: str, message: str) -> None:
        self.path = str(path)
        self.key = _one_line(str(key))
        self.message = _one_line(str(message))
        super().__init__(str(self))

    def __str__(self) -> str:
        if self.key:
            return f"{self.path}: {self.key}: {self.message}"
        return f"{self.path}: {self.message}"

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.path, self.key, self.message))


def _one_line(text: str) -> str:
    return " ".join(text.splitlines()) if ("\n" in text or "\r" in text) else text


# ---------------------------------------------------------------------------------------
# Formatting helpers (never repr a container: YAML aliases can make them enormous)


def _typename(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, Mapping):
        return "mapping"
    if isinstance(value, (list, tuple)):
        return "list"
    if isinstance(value, (set, frozenset)):
        return "set"
    if isinstance(value, (bytes, bytearray)):
        return "binary data"
    if isinstance(value, (datetime.date, datetime.datetime)):
        return "date"
    return type(value).__name__


def _fmt_num(value: float | int) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        if abs(value) < 10**15:
            return str(value)
        return f"an integer of {value.bit_length()} bits"
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.10g}"


def _fmt_str(value: str, limit: int = 40) -> str:
    if len(value) > limit:
        return repr(value[:limit]) + "..."
    return repr(value)


def _describe(value: Any) -> str:
    """Name a value's type and, for scalars, show it: ``string 'abc'``."""
    name = _typename(value)
    if isinstance(value, (bool, int, float)):
        return f"{name} {_fmt_num(value)}"
    if isinstance(value, str):
        return f"{name} {_fmt_str(value)}"
    if isinstance(value, (list, tuple, Mapping)):
        return f"{name} of {len(value)} item{'s' if len(value) != 1 else ''}"
    return name


def _join(prefix: str, key: str) -> str:
    part = key if _IDENT_RE.fullmatch(key) else f"[{_fmt_str(key)}]"
    if not prefix:
        return part
    return f"{prefix}{part}" if part.startswith("[") else f"{prefix}.{part}"


def _did_you_mean(word: str, choices: Any) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    if not close:
        lowered = {c.lower(): c for c in choices}
        if word.lower() in lowered:
            close = [lowered[word.lower()]]
    return f"; did you mean {close[0]!r}?" if close else ""


# ---------------------------------------------------------------------------------------
# Scalar validators


def _number(
    value: Any,
    src: str,
    key: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
) -> float:
    """Check a finite number against ``[lo, hi]`` (ends open as asked); return a float.

    Parameters
    ----------
    value : Any
        The value read from YAML.
    src, key : str
        File and key path for the error.
    lo, hi : float or None
        Bounds; None means unbounded on that side.
    lo_open, hi_open : bool
        Whether the bound itself is excluded.
    unit : str
        Unit appended to bounds in messages.

    Returns
    -------
    float
        The value as a float.

    Raises
    ------
    ConfigError
        If the value is not a finite number within the bounds.
    """
    _require_number(value, src, key)
    if isinstance(value, float) and math.isnan(value):
        raise ConfigError(src, key, "must be a number, got NaN")
    if isinstance(value, float) and math.isinf(value):
        raise ConfigError(src, key, f"must be a finite number, got {_fmt_num(value)}")
    u = f" {unit}" if unit else ""
    if lo is not None and (value <= lo if lo_open else value < lo):
        op = ">" if lo_open else ">="
        if hi is not None:
            raise ConfigError(
                src,
                key,
                f"must be {op} {_fmt_num(lo)}{u} (and {'<' if hi_open else '<='} "
                f"{_fmt_num(hi)}{u}), got {_fmt_num(value)}",
            )
        raise ConfigError(src, key, f"must be {op} {_fmt_num(lo)}{u}, got {_fmt_num(value)}")
    if hi is not None and (value >= hi if hi_open else value > hi):
        op = "<" if hi_open else "<="
        raise ConfigError(src, key, f"must be {op} {_fmt_num(hi)}{u}, got {_fmt_num(value)}")
    return _to_float(value, src, key)


def _to_float(value: int | float, src: str, key: str) -> float:
    """``float(value)``; an integer beyond the float range is an error, not OverflowError."""
    if isinstance(value, int) and not -_FLOAT_MAX <= value <= _FLOAT_MAX:
        raise ConfigError(src, key, f"must be a finite number, got {_fmt_num(value)}")
    return float(value)


def _require_number(value: Any, src: str, key: str) -> None:
    if isinstance(value, bool):
        raise ConfigError(
            src, key, f"expected a number, got boolean {_fmt_num(value)}; write a number"
        )
    if isinstance(value, (int, float)):
        return
    if isinstance(value, str):
        hint = ""
        try:
            float(value)
        except ValueError:
            pass
        else:
            hint = (
                " (YAML reads quoted numbers, and exponents without a dot and sign such "
                "as 1e3, as text: write 1000 or 1.0e+3)"
            )
        raise ConfigError(src, key, f"expected a number, got string {_fmt_str(value)}{hint}")
    raise ConfigError(src, key, f"expected a number, got {_describe(value)}")


_FLOAT_MAX = int(np.finfo(float).max)  # larger integers have no float value


def _string(value: Any, src: str, key: str, what: str = "a string") -> str:
    if not isinstance(value, str):
        raise ConfigError(src, key, f"expected {what}, got {_describe(value)}")
    return value


def _mapping(value: Any, src: str, key: str) -> dict[str, Any]:
    """Check that ``value`` is a mapping with string keys and return it."""
    if not isinstance(value, Mapping):
        where = "at the top level" if not key else ""
        text = f"expected a mapping {where}".rstrip()
        raise ConfigError(src, key, f"{text}, got {_describe(value)}")
    for k in value:
        if not isinstance(k, str):
            raise ConfigError(
                src, key, f"keys must be strings, got {_describe(k)}; check the indentation"
            )
    return dict(value)


def _list(value: Any, src: str, key: str, lo: int, hi: int, what: str) -> list[Any]:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(src, key, f"expected a list of {what}, got {_describe(value)}")
    if len(value) < lo:
        if lo == 1:
            raise ConfigError(src, key, f"must not be empty; list at least one of the {what}")
        raise ConfigError(src, key, f"must list at least {lo} {what}, got {len(value)}")
    if len(value) > hi:
        raise ConfigError(src, key, f"must list at most {hi} {what}, got {len(value)}")
    return list(value)


def _check_keys(
    d: Mapping[str, Any], src: str, prefix: str, allowed: list[str], required: list[str]
) -> None:
    """Refuse unknown keys (with a did-you-mean) and report missing required ones."""
    for k in d:
        if k not in allowed:
            hint = _did_you_mean(k, allowed)
            if not hint:
                hint = f"; allowed keys: {', '.join(allowed)}"
            raise ConfigError(src, _join(prefix, k), f"unknown key {_fmt_str(k)}{hint}")
    for k in required:
        if k not in d:
            raise ConfigError(src, _join(prefix, k), "required key is missing")


def _required_fields(cls: type) -> list[str]:
    """Names of the dataclass fields of ``cls`` that have no default."""
    return [
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]


Validator = Callable[[Any, str], Any]


def _build_block(
    cls: type, value: Any, src: str, prefix: str, validators: dict[str, Validator]
) -> Any:
    """Validate a mapping field by field and build ``cls`` from it.

    Keys absent from the file are not passed, so the dataclass field defaults apply.
    Required keys are the fields of ``cls`` without a default.
    """
    d = _mapping(value, src, prefix)
    allowed = list(validators)
    _check_keys(d, src, prefix, allowed, [n for n in _required_fields(cls) if n in validators])
    kwargs = {
        name: fn(d[name], _join(prefix, name)) for name, fn in validators.items() if name in d
    }
    return cls(**kwargs)


# ---------------------------------------------------------------------------------------
# Reading files


def _read_yaml(path: str | os.PathLike[str]) -> Any:
    """Read one YAML document with the safe loader, turning every failure into ConfigError."""
    src = str(path)
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise ConfigError(src, "", "file not found") from None
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise ConfigError(src, "", "cannot read file: symlink loop") from None
        raise ConfigError(src, "", f"cannot read file: {e.strerror or e}") from None
    except (RuntimeError, ValueError) as e:
        raise ConfigError(src, "", f"cannot read file: {e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError(src, "", "is a directory, expected a YAML file")
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(src, "", "is not a regular file, expected a YAML file")
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise ConfigError(src, "", f"cannot read file: {e.strerror or e}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(src, "", f"file is larger than {MAX_FILE_BYTES} bytes")
    return _parse_yaml(raw, src)


def _parse_yaml(raw: bytes, src: str) -> Any:
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ConfigError(
            src,
            "",
            f"not a UTF-8 text file (invalid byte 0x{raw[e.start]:02x} at offset {e.start}); "
            "expected a YAML file",
        ) from None
    _check_budget(text, src)
    try:
        data = _load_unique(text, src)
    except yaml.constructor.ConstructorError as e:
        what = "YAML tag not allowed" if "tag" in str(e.problem) else "unsupported YAML"
        raise ConfigError(src, "", _yaml_message(e, what)) from None
    except yaml.reader.ReaderError as e:
        raise ConfigError(
            src,
            "",
            f"not a YAML text file (unacceptable character #x{e.character:04x} "
            f"at position {e.position})",
        ) from None
    except yaml.YAMLError as e:
        raise ConfigError(src, "", _yaml_message(e, "YAML syntax error")) from None
    except RecursionError:
        raise ConfigError(src, "", "YAML nested too deeply") from None
    except (ValueError, OverflowError, TypeError, MemoryError) as e:
        raise ConfigError(src, "", f"cannot parse YAML: {e}") from None
    if data is None:
        raise ConfigError(src, "", "file is empty; expected a YAML mapping")
    return data


#: PyYAML's safe loader, built on libyaml when available: about eight times faster on a
#: large sequence file, and the same documents, values and errors.
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _check_budget(text: str, src: str) -> None:
    """Refuse a document too deep or with too many nodes before it is built.

    The scan runs on the parser's events (libyaml's, when PyYAML has it), which is
    about a hundred times cheaper than building the objects; an alias counts as every
    node of what it repeats, so "billion laughs" documents are refused too. Syntax
    errors are left to the loader, which reports them with their line.
    """
    nodes = depth = 0
    sizes: dict[str, int] = {}  # anchor -> nodes it stands for
    open_anchors: list[tuple[str | None, int]] = []
    try:
        for event in yaml.parse(text, Loader=_SAFE_LOADER):
            if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                nodes += 1
                depth += 1
                open_anchors.append((event.anchor, nodes))
                if depth > MAX_YAML_DEPTH:
                    raise ConfigError(
                        src, "", f"YAML nested more than {MAX_YAML_DEPTH} levels deep"
                    )
            elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
                anchor, start = open_anchors.pop()
                if anchor is not None:
                    sizes[anchor] = nodes - start + 1
            elif isinstance(event, yaml.ScalarEvent):
                nodes += 1
                if event.anchor is not None:
                    sizes[event.anchor] = 1
            elif isinstance(event, yaml.AliasEvent):
                nodes += sizes.get(event.anchor, 1)
            if nodes > MAX_YAML_NODES:
                raise ConfigError(
                    src,
                    "",
                    f"more than {MAX_YAML_NODES} YAML nodes (aliases counted as what they "
                    f"repeat); a sequence has at most {MAX_EVENTS} events",
                )
    except yaml.YAMLError as e:
        # libyaml 0.2.5 (PyYAML >= 6.0.4 wheels) has its own flow-nesting limit, which its
        # scanner's look-ahead reaches before our depth count does: same refusal, one message.
        if "nesting depth" in str(e):
            raise ConfigError(
                src, "", f"YAML nested more than {MAX_YAML_DEPTH} levels deep"
            ) from None
        return  # the loader reports it, with its position


def _load_unique(text: str, src: str) -> Any:
    """``yaml.load`` with ``_SAFE_LOADER``, refusing a key that appears twice in a mapping.

    PyYAML keeps the last of duplicate keys; a second ``name:`` or ``{t: 1, t: 2}``
    would then be accepted silently. The document is composed, checked, then
    constructed by the same safe loader.
    """
    loader = _SAFE_LOADER(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_unique_keys(node, src)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _check_unique_keys(root: yaml.Node, src: str) -> None:
    """ConfigError naming the key path of the first duplicate key under ``root``."""
    stack: list[tuple[yaml.Node, str]] = [(root, "")]
    seen_nodes: set[int] = set()  # an alias repeats a node; check it once
    while stack:
        node, path = stack.pop()
        if id(node) in seen_nodes:
            continue
        seen_nodes.add(id(node))
        if isinstance(node, yaml.MappingNode):
            first: dict[tuple[str, str], str] = {}
            children = []
            for key, value in node.value:
                if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                    ident = (key.tag, key.value)
                    mark = key.start_mark
                    line = f"line {mark.line + 1}, column {mark.column + 1}"
                    if ident in first:
                        raise ConfigError(
                            src,
                            _join(path, str(key.value)),
                            f"duplicate key {_fmt_str(str(key.value))} at {line} (first at "
                            f"{first[ident]}); each key may appear once",
                        )
                    first[ident] = line
                    children.append((value, _join(path, str(key.value))))
                else:
                    children.append((value, path))
            stack.extend(reversed(children))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((v, f"{path}[{i}]") for i, v in reversed(list(enumerate(node.value))))


def _yaml_message(e: yaml.YAMLError, what: str) -> str:
    mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = getattr(e, "problem", None) or str(e)
    context = getattr(e, "context", None)
    detail = f"{context}; {problem}" if context else problem
    msg = f"{what}{where}: {detail}"
    if isinstance(e, yaml.constructor.ConstructorError) and "tag" in str(detail):
        msg += " (only plain YAML is accepted: mappings, lists, numbers and strings)"
    return msg


# ---------------------------------------------------------------------------------------
# Rover


def default_rover() -> Rover:
    """The built-in ExoMars breadboard of the paper's Table II.

    Identical to ``configs/exomars.yaml`` and built from the same values in code, so
    no file is needed once the package is installed.

    Returns
    -------
    Rover
        Six wheels FL, FR, CL, CR, RL, RR at ``x in {0.68, 0, -0.68}``, ``y = +-0.6``;
        ``max_rate`` 0.16 rad/s, ``max_accel`` 0.0302 rad/s^2.
    """
    return rover_from_dict(copy.deepcopy(_EXOMARS), _BUILTIN_SOURCE)


def load_rover(path: str | os.PathLike[str]) -> Rover:
    """Load and validate a rover YAML file.

    Parameters
    ----------
    path : str or path-like
        The rover file; it also names the file in error messages.

    Returns
    -------
    Rover
        The validated rover.

    Raises
    ------
    ConfigError
        On any problem with the file or its content.
    """
    return rover_from_dict(_read_yaml(path), str(path))


def rover_from_dict(data: Any, source: str) -> Rover:
    """Validate a rover given as a parsed YAML mapping.

    Parameters
    ----------
    data : dict
        The parsed document (any value is accepted and checked).
    source : str
        Names the origin in error messages.

    Returns
    -------
    Rover
        The validated rover.

    Raises
    ------
    ConfigError
        On any problem, naming the key path.
    """
    src = source
    d = _mapping(data, src, "")
    allowed = [f.name for f in dataclasses.fields(Rover)]
    _check_keys(d, src, "", allowed, _required_fields(Rover))

    name = _name(d["name"], src, "name", "rover name")
    wheels = _wheels(d["wheels"], src)
    steering = _steering(d["steering"], src)
    kwargs: dict[str, Any] = {}
    if "controller" in d:
        kwargs["controller"] = _controller(d["controller"], src)
    if "sensors" in d:
        kwargs["sensors"] = _sensors(d["sensors"], src)
    if "contact" in d:
        kwargs["contact"] = _contact(d["contact"], src)
    if "drive" in d:
        kwargs["drive"] = _drive(d["drive"], src)
    if "faults" in d:
        kwargs["faults"] = _faults(d["faults"], src, wheels)
    if "plant" in d:
        kwargs["plant"] = _plant(d["plant"], src, len(wheels))
    return Rover(name=name, wheels=wheels, steering=steering, **kwargs)


def _name(value: Any, src: str, key: str, what: str) -> str:
    name = _string(value, src, key, f"a {what} (string)")
    if not _NAME_RE.fullmatch(name):
        raise ConfigError(
            src,
            key,
            f"{what} {_fmt_str(name)} must be 1-64 characters of letters, digits, '.', "
            "'_' or '-', starting with a letter or digit (it is used in file names)",
        )
    return name


def _wheels(value: Any, src: str) -> tuple[Wheel, ...]:
    items = _list(value, src, "wheels", MIN_WHEELS, MAX_WHEELS, "wheels")
    coord = {"lo": -MAX_COORD, "hi": MAX_COORD, "unit": "m"}

    def wheel_name(v: Any, key: str) -> str:
        n = _string(v, src, key, "a wheel name (string)")
        if not _WHEEL_NAME_RE.fullmatch(n):
            raise ConfigError(
                src,
                key,
                f"wheel name {_fmt_str(n)} must be 1-32 characters of letters, digits, "
                "'.', '_' or '-'",
            )
        return n

    validators: dict[str, Validator] = {
        "name": wheel_name,
        "x": lambda v, k: _number(v, src, k, **coord),
        "y": lambda v, k: _number(v, src, k, **coord),
    }
    wheels = tuple(
        _build_block(Wheel, item, src, f"wheels[{i}]", validators) for i, item in enumerate(items)
    )

    seen: dict[str, int] = {}
    for j, w in enumerate(wheels):
        if w.name in seen:
            raise ConfigError(
                src,
                f"wheels[{j}].name",
                f"duplicate wheel name {w.name!r} (also wheels[{seen[w.name]}].name); "
                "wheel names must be unique",
            )
        seen[w.name] = j
    for j, wj in enumerate(wheels):
        for i in range(j):
            wi = wheels[i]
            if math.hypot(wj.x - wi.x, wj.y - wi.y) <= COINCIDENT_TOL:
                raise ConfigError(
                    src,
                    f"wheels[{j}]",
                    f"wheel {wj.name!r} at ({_fmt_num(wj.x)}, {_fmt_num(wj.y)}) coincides "
                    f"with wheels[{i}] {wi.name!r} (closer than {COINCIDENT_TOL:g} m); "
                    "give each wheel its own position",
                )
    pos = np.array([[w.x, w.y] for w in wheels], dtype=float)
    sv = np.linalg.svd(pos - pos.mean(axis=0), compute_uv=False)
    if sv[1] <= COLLINEAR_RTOL * sv[0]:
        raise ConfigError(
            src,
            "wheels",
            "all wheels lie on one line, so their steering angles cannot fix the ICR; "
            "place at least three wheels off a common line",
        )
    return wheels


def _angle_limit(value: Any, src: str, key: str) -> float:
    a = _number(value, src, key)
    if not -HALF_PI - ANGLE_SNAP <= a <= HALF_PI + ANGLE_SNAP:
        raise ConfigError(
            src,
            key,
            f"must be within [-pi/2, pi/2] rad (+-{_fmt_num(HALF_PI)}; steering axes are "
            f"folded to that range), got {_fmt_num(a)}",
        )
    if abs(a - HALF_PI) <= ANGLE_SNAP:
        return HALF_PI
    if abs(a + HALF_PI) <= ANGLE_SNAP:
        return -HALF_PI
    return a


def _steering(value: Any, src: str) -> SteeringLimits:
    validators: dict[str, Validator] = {
        "max_rate": lambda v, k: _number(
            v, src, k, lo=0.0, lo_open=True, hi=MAX_RATE, unit="rad/s"
        ),
        "max_accel": lambda v, k: _number(
            v, src, k, lo=0.0, lo_open=True, hi=MAX_ACCEL, unit="rad/s^2"
        ),
        "min_angle": lambda v, k: _angle_limit(v, src, k),
        "max_angle": lambda v, k: _angle_limit(v, src, k),
    }
    limits = _build_block(SteeringLimits, value, src, "steering", validators)
    if not limits.min_angle < limits.max_angle:
        key = "steering.max_angle" if "max_angle" in value else "steering.min_angle"
        raise ConfigError(
            src,
            key,
            f"min_angle ({_fmt_num(limits.min_angle)}) must be less than max_angle "
            f"({_fmt_num(limits.max_angle)})",
        )
    return limits


def _controller(value: Any, src: str) -> ControllerGains:
    gain = {"lo": 0.0, "lo_open": True, "hi": MAX_GAIN, "unit": "1/s"}
    validators: dict[str, Validator] = {
        "rate_hz": lambda v, k: _number(v, src, k, lo=0.0, lo_open=True, hi=MAX_RATE_HZ, unit="Hz"),
        "kv": lambda v, k: _number(v, src, k, **gain),
        "ka": lambda v, k: _number(v, src, k, **gain),
        "repulsion": lambda v, k: _number(v, src, k, lo=0.0, hi=MAX_GAIN, unit="1/m"),
    }
    gains = _build_block(ControllerGains, value, src, "controller", validators)
    # sm's nested P loop (eq. 8) must be stable at the rate it runs: with the default
    # gains, 0.5 Hz put a pole at -13.9 and the run ended 12 degrees off, exit 0.
    if not closed_loop_poles(gains.kv, gains.ka, 1.0 / gains.rate_hz)["stable"]:
        raise ConfigError(
            src,
            "controller",
            f"kv = {_fmt_num(gains.kv)} and ka = {_fmt_num(gains.ka)} 1/s at rate_hz = "
            f"{_fmt_num(gains.rate_hz)} Hz make the nested P loop unstable (docs/theory.md "
            "§5: each gain must stay below 2 rate_hz; see icrsync poles)",
        )
    return gains


def _sensors(value: Any, src: str) -> SensorNoise:
    validators: dict[str, Validator] = {
        "angle_noise": lambda v, k: _number(v, src, k, lo=0.0, hi=MAX_NOISE, unit="rad"),
        "rate_noise": lambda v, k: _number(v, src, k, lo=0.0, hi=MAX_NOISE, unit="rad/s"),
    }
    return _build_block(SensorNoise, value, src, "sensors", validators)


def _contact(value: Any, src: str) -> ContactParams:
    stiff = {"lo": 0.0, "lo_open": True, "hi": MAX_STIFFNESS, "unit": "N*s/m"}
    validators: dict[str, Validator] = {
        "lateral_stiffness": lambda v, k: _number(v, src, k, **stiff),
        "longitudinal_stiffness": lambda v, k: _number(v, src, k, **stiff),
        "rolling_resistance": lambda v, k: _number(
            v, src, k, lo=0.0, hi=MAX_ROLLING_RESISTANCE, unit="N"
        ),
    }
    return _build_block(ContactParams, value, src, "contact", validators)


def _per_wheel(
    n_wheels: int, src: str, **bounds: Any
) -> Callable[[Any, str], float | tuple[float, ...]]:
    """A validator of one number, or a list of one number per wheel."""

    def check(value: Any, key: str) -> float | tuple[float, ...]:
        if not isinstance(value, (list, tuple)):
            return _number(value, src, key, **bounds)
        if len(value) != n_wheels:
            raise ConfigError(
                src,
                key,
                f"expected one number for every wheel or a list of {n_wheels} (one per "
                f"wheel, in wheel order), got a list of {len(value)}",
            )
        return tuple(_number(v, src, f"{key}[{i}]", **bounds) for i, v in enumerate(value))

    return check


def _whole(value: Any, src: str, key: str, hi: int, unit: str) -> int:
    _require_number(value, src, key)
    if not isinstance(value, int):
        raise ConfigError(src, key, f"must be a whole number of {unit}, got {_describe(value)}")
    if not 0 <= value <= hi:
        raise ConfigError(src, key, f"must be >= 0 and <= {hi} {unit}, got {_fmt_num(value)}")
    return int(value)


def _plant(value: Any, src: str, n_wheels: int) -> Plant:
    scale = {"lo": 0.0, "lo_open": True, "hi": MAX_PLANT_SCALE}
    validators: dict[str, Validator] = {
        "max_rate_scale": _per_wheel(n_wheels, src, **scale),
        "max_accel_scale": _per_wheel(n_wheels, src, **scale),
        "delay": lambda v, k: _whole(v, src, k, MAX_DELAY, "control periods"),
        "lag": _per_wheel(n_wheels, src, lo=0.0, hi=MAX_LAG, unit="s"),
        "backlash": _per_wheel(n_wheels, src, lo=0.0, hi=MAX_PLAY, unit="rad"),
        "quantization": _per_wheel(n_wheels, src, lo=0.0, hi=MAX_PLAY, unit="rad"),
    }
    return _build_block(Plant, value, src, "plant", validators)


def _drive(value: Any, src: str) -> DriveLimits:
    validators: dict[str, Validator] = {
        "max_speed": lambda v, k: _number(
            v, src, k, lo=0.0, lo_open=True, hi=MAX_DRIVE_SPEED, unit="m/s"
        ),
        "max_accel": lambda v, k: _number(
            v, src, k, lo=0.0, lo_open=True, hi=MAX_DRIVE_ACCEL, unit="m/s^2"
        ),
    }
    return _build_block(DriveLimits, value, src, "drive", validators)


def _faults(value: Any, src: str, wheels: tuple[Wheel, ...]) -> tuple[Fault, ...]:
    items = _list(value, src, "faults", 0, MAX_FAULTS, "faults")
    names = [w.name for w in wheels]

    def wheel(v: Any, key: str) -> str:
        n = _string(v, src, key, "a wheel name (string)")
        if n not in names:
            hint = _did_you_mean(n, names) or f"; wheels are {', '.join(names)}"
            raise ConfigError(src, key, f"no wheel named {_fmt_str(n)}{hint}")
        return n

    def kind(v: Any, key: str) -> str:
        k = _string(v, src, key, "a fault kind (string)")
        if k not in FAULT_KINDS:
            hint = _did_you_mean(k, FAULT_KINDS)
            raise ConfigError(
                src,
                key,
                f"unknown fault kind {_fmt_str(k)} (use one of {', '.join(FAULT_KINDS)}){hint}",
            )
        return k

    time = {"lo": 0.0, "hi": MAX_TIME, "unit": "s"}
    validators: dict[str, Validator] = {
        "wheel": wheel,
        "kind": kind,
        "t": lambda v, k: _number(v, src, k, **time),
        "until": lambda v, k: _number(v, src, k, **time),
        "rate_scale": lambda v, k: _number(v, src, k, lo=0.0, hi=1.0, hi_open=True),
    }
    faults = []
    for i, item in enumerate(items):
        prefix = f"faults[{i}]"
        f = _build_block(Fault, item, src, prefix, validators)
        for opt, needed_kind in (("rate_scale", FAULT_SLOW), ("until", FAULT_DROPOUT)):
            given = getattr(f, opt) is not None
            if f.kind == needed_kind and not given:
                raise ConfigError(
                    src, f"{prefix}.{opt}", f"required for a {needed_kind!r} fault; add {opt}"
                )
            # A slow unit may recover (until: optional); a blocked one never does.
            optional = opt == "until" and f.kind == FAULT_SLOW
            if f.kind != needed_kind and given and not optional:
                raise ConfigError(
                    src,
                    f"{prefix}.{opt}",
                    f"only allowed for a {needed_kind!r} fault, not {f.kind!r}; remove it",
                )
        if f.until is not None and not f.until > f.t:
            raise ConfigError(
                src,
                f"{prefix}.until",
                f"must be later than t = {_fmt_num(f.t)} s, got {_fmt_num(f.until)}",
            )
        faults.append(f)
    return tuple(faults)


# ---------------------------------------------------------------------------------------
# Sequence


def load_sequence(
    path: str | os.PathLike[str], rover_override: str | os.PathLike[str] | None = None
) -> tuple[Sequence, Rover, Path | None]:
    """Load and validate a sequence file and the rover it runs on.

    The rover is ``rover_override`` if given, else the file's ``rover:`` key resolved
    relative to the sequence file's directory, else :func:`default_rover`.

    Parameters
    ----------
    path : str or path-like
        The sequence file.
    rover_override : str or path-like, optional
        A rover file that replaces the sequence's ``rover:`` key.

    Returns
    -------
    sequence : Sequence
        The validated sequence (its ``rover`` is the key as written, or None).
    rover : Rover
        The resolved rover.
    rover_path : Path or None
        The resolved rover file, or None for the built-in default.

    Raises
    ------
    ConfigError
        On any problem with either file; a missing, directory or looping ``rover:``
        path is reported against the sequence file and key ``rover``.
    """
    src = str(path)
    d = _mapping(_read_yaml(path), src, "")
    if "sequences" in d and "events" not in d:
        raise ConfigError(
            src,
            "sequences",
            "this is a suite of sequence files, not one sequence; run them together "
            "with `icrsync compare CONTROLLER... --sequence " + src + "`",
        )
    _check_keys(d, src, "", _SEQUENCE_KEYS, _SEQUENCE_REQUIRED)

    rover_path: Path | None
    if rover_override is not None:
        rover = load_rover(rover_override)
        rover_path = _resolve(Path(rover_override))
    elif "rover" in d:
        rel = _rover_key(d["rover"], src)
        candidate = Path(path).parent / rel
        rover_path = _check_rover_path(candidate, rel, src)
        rover = load_rover(candidate)
    else:
        rover = default_rover()
        rover_path = None
    return sequence_from_dict(d, src, rover), rover, rover_path


def _resolve(p: Path) -> Path:
    try:
        return p.resolve()
    except (OSError, RuntimeError):
        return p.absolute()


def _rover_key(value: Any, src: str) -> str:
    rel = _string(value, src, "rover", "a rover file path (string)")
    if not rel.strip():
        raise ConfigError(src, "rover", "is empty; give a rover file path or remove the key")
    if "\x00" in rel:
        raise ConfigError(src, "rover", "path contains a NUL character")
    return rel


def _check_rover_path(candidate: Path, rel: str, src: str) -> Path:
    shown = f"{_fmt_str(rel, 200)} (looked for {str(candidate)!r})"
    try:
        resolved = candidate.resolve(strict=True)
    except FileNotFoundError:
        raise ConfigError(
            src, "rover", f"rover file {shown} not found; paths are relative to this file"
        ) from None
    except RuntimeError:
        raise ConfigError(src, "rover", f"rover file {shown} is a symlink loop") from None
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise ConfigError(src, "rover", f"rover file {shown} is a symlink loop") from None
        raise ConfigError(
            src, "rover", f"rover file {shown} cannot be read: {e.strerror or e}"
        ) from None
    if resolved.is_dir():
        raise ConfigError(src, "rover", f"rover file {shown} is a directory, expected a file")
    if not resolved.is_file():
        raise ConfigError(src, "rover", f"rover file {shown} is not a regular file")
    return resolved


_SEQUENCE_KEYS = ["name", "mode", "rover", "duration", "events"]
_SEQUENCE_REQUIRED = ["name", "mode", "events"]


def sequence_from_dict(data: Any, source: str, rover: Rover) -> Sequence:
    """Validate a sequence given as a parsed YAML mapping, against a rover.

    Besides types and ranges this checks that event times strictly increase, that
    ``duration * rover.controller.rate_hz`` stays within the period bound, and that
    every target ICR is reachable from the previous one
    (:func:`icrsync_cli.core.kinematics.transition_problem`).

    Parameters
    ----------
    data : dict
        The parsed document (any value is accepted and checked). Its ``rover`` key is
        validated as a string and kept, but not resolved here.
    source : str
        Names the origin in error messages.
    rover : Rover
        The rover the sequence runs on.

    Returns
    -------
    Sequence
        The validated sequence.

    Raises
    ------
    ConfigError
        On any problem, naming the key path.
    """
    src = source
    d = _mapping(data, src, "")
    _check_keys(d, src, "", _SEQUENCE_KEYS, _SEQUENCE_REQUIRED)
    name = _name(d["name"], src, "name", "sequence name")
    mode = _mode(d["mode"], src)
    rover_key = _rover_key(d["rover"], src) if "rover" in d else None

    events = _events(d["events"], src, mode)
    duration = _duration(d, events, src, rover)
    _check_periods(events, duration, rover.controller, src, "duration" in d)
    _check_reachable(events, src, rover, mode)
    return Sequence(name=name, mode=mode, events=tuple(events), duration=duration, rover=rover_key)


def _events(value: Any, src: str, mode: str) -> list[Event]:
    """The ``events`` list, each event validated, their times strictly increasing."""
    items = _list(value, src, "events", 1, MAX_EVENTS, "events")
    events: list[Event] = []
    for k, item in enumerate(items):
        ev = _event(item, src, f"events[{k}]", mode)
        if events and not ev.t > events[-1].t:
            prev = events[-1].t
            if ev.t == prev:
                msg = (
                    f"duplicate time {_fmt_num(ev.t)} s (same as events[{k - 1}].t); "
                    "times must be strictly increasing"
                )
            else:
                msg = (
                    f"must be later than events[{k - 1}].t = {_fmt_num(prev)} s, got "
                    f"{_fmt_num(ev.t)}; list events in time order"
                )
            raise ConfigError(src, f"events[{k}].t", msg)
        events.append(ev)
    return events


def _duration(d: dict, events: list[Event], src: str, rover: Rover) -> float:
    """The sequence's duration, s: given (after the last event) or the default margin
    past the last event; at most ``MAX_PERIODS`` control periods of ``rover``."""
    last_t = events[-1].t
    if "duration" in d:
        duration = _number(d["duration"], src, "duration", lo=0.0, hi=MAX_TIME, unit="s")
        if not duration > last_t:
            raise ConfigError(
                src,
                "duration",
                f"must be later than the last event (events[{len(events) - 1}].t = "
                f"{_fmt_num(last_t)} s), got {_fmt_num(duration)}",
            )
    else:
        duration = last_t + DEFAULT_DURATION_MARGIN
        if duration > MAX_TIME:
            raise ConfigError(
                src,
                "duration",
                f"the default (last event t + {_fmt_num(DEFAULT_DURATION_MARGIN)} s = "
                f"{_fmt_num(duration)} s) exceeds {_fmt_num(MAX_TIME)} s; end the events "
                "earlier",
            )
    rate = rover.controller.rate_hz
    periods = duration * rate
    if periods > MAX_PERIODS:
        raise ConfigError(
            src,
            "duration",
            f"duration {_fmt_num(duration)} s at controller.rate_hz {_fmt_num(rate)} Hz is "
            f"{_fmt_num(periods)} periods, more than the bound of {_fmt_num(MAX_PERIODS)}; "
            "shorten the sequence or lower rate_hz",
        )
    return duration


def _check_periods(
    events: list[Event], duration: float, gains: ControllerGains, src: str, given: bool
) -> None:
    """At least one control period, and every event due at one of them (no silent drop)."""
    T = gains.T
    n = period_count(duration, T)
    where = f"duration {_fmt_num(duration)} s" + ("" if given else " (the default)")
    if n < 1:
        raise ConfigError(
            src,
            "duration",
            f"{where} at controller.rate_hz {_fmt_num(gains.rate_hz)} Hz is "
            f"{_fmt_num(duration / T)} periods of {_fmt_num(T)} s, which rounds to none; "
            "lengthen the sequence or raise rate_hz",
        )
    last_start = (n - 1) * T
    k = len(events) - 1
    if not event_due(events[k].t, last_start):
        raise ConfigError(
            src,
            f"events[{k}].t",
            f"event at {_fmt_num(events[k].t)} s comes after the last control period starts "
            f"({_fmt_num(last_start)} s: {where} at {_fmt_num(gains.rate_hz)} Hz), so it "
            "would never take effect; lengthen duration or move the event earlier",
        )


def _mode(value: Any, src: str) -> str:
    mode = _string(value, src, "mode", "a mode (string)")
    if mode not in MODES:
        hint = _did_you_mean(mode, MODES)
        raise ConfigError(
            src, "mode", f"unknown mode {_fmt_str(mode)} (use one of {', '.join(MODES)}){hint}"
        )
    return mode


def _event(value: Any, src: str, prefix: str, mode: str) -> Event:
    validators: dict[str, Validator] = {
        "t": lambda v, k: _number(v, src, k, lo=0.0, hi=MAX_TIME, unit="s"),
        "icr": lambda v, k: _icr(v, src, k, mode),
        "speed": lambda v, k: _number(
            v,
            src,
            k,
            lo=-MAX_SPEED,
            hi=MAX_SPEED,
            unit="m/s" if mode == ACKERMANN else "rad/s",
        ),
    }
    return _build_block(Event, value, src, prefix, validators)


def _icr(value: Any, src: str, key: str, mode: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(
            src, key, f"expected a list [x, y] of two numbers, got {_describe(value)}"
        )
    if len(value) != 2:
        raise ConfigError(
            src, key, f"expected exactly two numbers [x, y], got a list of {len(value)}"
        )
    out = []
    for axis, v in zip("xy", value, strict=True):
        try:
            _require_number(v, src, key)
        except ConfigError as e:
            raise ConfigError(src, key, f"{axis} coordinate: {e.message}") from None
        try:
            v = _to_float(v, src, key)
        except ConfigError as e:
            raise ConfigError(src, key, f"{axis} coordinate: {e.message}") from None
        if math.isnan(v):
            raise ConfigError(src, key, f"{axis} is NaN; give a number")
        if math.isinf(v):
            if mode != ACKERMANN:
                raise ConfigError(
                    src,
                    key,
                    f"{axis} is infinite; an ICR at infinity is only possible in "
                    f"{ACKERMANN} mode, {mode} needs a finite ICR",
                )
        elif abs(v) > MAX_ICR_COORD:
            raise ConfigError(
                src,
                key,
                f"{axis} must be within +-{_fmt_num(MAX_ICR_COORD)} m, got {_fmt_num(v)}; "
                "write .inf for an ICR at infinity",
            )
        out.append(float(v))
    x, y = out
    if math.isinf(x) and math.isinf(y):
        raise ConfigError(
            src,
            key,
            "both coordinates are infinite; write [0, .inf] for wheels straight or "
            "[.inf, 0] for wheels sideways",
        )
    return (x, y)


def _fmt_icr(icr: tuple[float, float]) -> str:
    return f"({_fmt_num(icr[0])}, {_fmt_num(icr[1])})"


def _check_reachable(events: list[Event], src: str, rover: Rover, mode: str) -> None:
    from icrsync_cli.core.kinematics import transition_route

    positions = rover.positions
    limits = rover.steering
    names = rover.wheel_names

    def name_wheel(m: re.Match[str]) -> str:
        i = int(m.group(1))
        return f"wheel {names[i]}" if 0 <= i < len(names) else m.group(0)

    # transition_route is pure and costs milliseconds; sequences repeat transitions.
    # The wheels' angles are followed along the sequence: which side of a stop they
    # are on decides which way they can leave it.
    seen: dict[tuple[Any, ...], tuple[str | None, Any]] = {}
    prev: tuple[float, float] | None = None
    angles = None
    for k, ev in enumerate(events):
        key = (prev, ev.icr, None if angles is None else angles.tobytes())
        if key not in seen:
            seen[key] = transition_route(positions, limits, mode, prev, ev.icr, reference=angles)
        problem, angles = seen[key]
        if problem is not None:
            problem = _WHEEL_INDEX_RE.sub(name_wheel, problem)
            if prev is None:
                msg = f"target ICR {_fmt_icr(ev.icr)} is not reachable in {mode} mode: {problem}"
            else:
                msg = (
                    f"target ICR {_fmt_icr(ev.icr)} is not reachable in {mode} mode from "
                    f"the previous target {_fmt_icr(prev)} (events[{k - 1}]): {problem}"
                )
            raise ConfigError(src, f"events[{k}].icr", msg)
        prev = ev.icr


_SUITE_KEYS = ("name", "sequences")


def load_suite(path: str | os.PathLike[str]) -> list[Path] | None:
    """The sequence files of a suite, or None when ``path`` is a plain sequence.

    A suite is a YAML mapping ``{name: ..., sequences: [file, ...]}`` whose files are
    relative to the suite's directory; ``icrsync compare`` runs them all. A suite
    cannot nest.

    Raises
    ------
    ConfigError
        For a malformed suite or a listed file that does not exist.
    """
    src = str(path)
    d = _mapping(_read_yaml(path), src, "")
    if "sequences" not in d or "events" in d:
        return None
    _check_keys(d, src, "", _SUITE_KEYS, ("sequences",))
    if "name" in d:
        _name(d["name"], src, "name", "suite name")
    items = _list(d["sequences"], src, "sequences", 1, 100, "sequence files")
    out = []
    for i, item in enumerate(items):
        key = f"sequences[{i}]"
        rel = _string(item, src, key, "a sequence file path (string)")
        candidate = Path(path).parent / rel
        if not candidate.is_file():
            raise ConfigError(src, key, f"{rel!r} is not a file (looked for {str(candidate)!r})")
        out.append(candidate)
    return out
