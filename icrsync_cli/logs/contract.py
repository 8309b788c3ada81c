"""The log contract, defined once: each topic's fields, their types, units and nulls.

:data:`SCHEMAS` (topic -> schema name and JSON Schema) is the definition. From it come
the schemas registered in every log (``logio.LogWriter``), the serializer the recorder
writes messages with (:func:`encode`), and the README's table of topics
(:func:`contract_table`, spliced in by ``scripts/make_results.py``). This module
imports neither mcap nor the core, so the recorder can use it without either.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from typing import Any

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


_PER_WHEEL = "; one item per wheel, in rover wheel order"


def _per_wheel(description: str, nullable: bool = False) -> dict[str, Any]:
    items = _NUMBER_OR_NULL if nullable else _NUMBER
    return _array(description + _PER_WHEEL, items)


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

#: The ICR as every ICR topic carries it: finite point (null at infinity) and ``n``.
_ICR_POINT = {"x": _num(_ICR_X, nullable=True), "y": _num(_ICR_Y, nullable=True), "n": _ICR_N}
#: A controller's state in its chart (plan and estimate).
_CHART_STATE = {"chart": _CHART, "q": _Q, "qdot": _QDOT}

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
            **_ICR_POINT,
        },
    ),
    "/icr/plan": _schema(
        "icrsync.IcrPlan",
        "Planned (reference) ICR and its motion in the chart used by the controller.",
        {
            **_ICR_POINT,
            **_CHART_STATE,
        },
    ),
    "/icr/estimate": _schema(
        "icrsync.IcrEstimate",
        "Estimated ICR from the measured steering angles, with its covariance.",
        {
            **_ICR_POINT,
            **_CHART_STATE,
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
            **_ICR_POINT,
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


# --------------------------------------------------------------------------- serializer

_float_repr = float.__repr__
_JSON_BOOL = {True: "true", False: "false"}


def _jnum(x) -> str:
    """A number (or None) as JSON; non-finite as ``null``."""
    if x is None or not math.isfinite(x):
        return "null"
    return _float_repr(float(x)) if isinstance(x, float) else json.dumps(x)


def _jfloats(values: list) -> str:
    """A list of floats as JSON; non-finite entries as ``null``."""
    try:
        text = ",".join(map(_float_repr, values))
    except TypeError:  # None or ints among them
        text = ",".join(_jnum(v) for v in values)
    if "n" in text:  # "nan" or "inf": finite reprs have no letter n
        text = ",".join(_jnum(v) for v in values)
    return "[" + text + "]"


def _jbools(values: list) -> str:
    return "[" + ",".join([_JSON_BOOL[bool(v)] for v in values]) + "]"


def _jmatrix(rows: list) -> str:
    return "[" + ",".join([_jfloats(row) for row in rows]) + "]"


def _jany(value) -> str:
    """Anything else, as ``logio.encode_message`` writes it."""
    text = json.dumps(value, separators=(",", ":"), allow_nan=True)
    if "NaN" in text or "Infinity" in text:
        text = json.dumps(scrub(value), separators=(",", ":"), allow_nan=False)
    return text


def scrub(o):
    """Return ``o`` with non-finite floats replaced by ``None`` and numpy arrays and
    scalars (anything with ``tolist``) converted, recursively (the log's JSON has no
    ``NaN``/``Infinity`` tokens; ``logio.encode_message`` uses this too)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: scrub(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [scrub(v) for v in o]
    if hasattr(o, "tolist"):  # numpy, duck-typed: this module imports no numpy
        return scrub(o.tolist())
    return o


def _types(schema: Mapping[str, Any]) -> set[str]:
    t = schema.get("type", ())
    return {t} if isinstance(t, str) else set(t)


def _field_encoder(schema: Mapping[str, Any]) -> Callable[[Any], str]:
    """The JSON writer of one field, chosen by its schema."""
    types = _types(schema)
    if types & {"number", "integer"}:
        return _jnum
    if types == {"boolean"}:
        return lambda v: _JSON_BOOL[bool(v)]
    if types == {"string"}:
        return json.dumps
    if types == {"array"}:
        items = schema.get("items", {})
        if _types(items) & {"number", "integer"}:
            return _jfloats
        if _types(items) == {"boolean"}:
            return _jbools
        if _types(items) == {"array"} and _types(items.get("items", {})) & {"number"}:
            return _jmatrix
    return _jany


_ENCODERS: dict[str, dict[str, tuple[str, Callable[[Any], str]]]] = {}


def _encoders(topic: str) -> dict[str, tuple[str, Callable[[Any], str]]]:
    """Key -> (its JSON prefix, its writer) for one topic, built from its schema once."""
    table = _ENCODERS.get(topic)
    if table is None:
        props = SCHEMAS[topic][1].get("properties", {})
        table = _ENCODERS[topic] = {
            key: (json.dumps(key) + ":", _field_encoder(schema)) for key, schema in props.items()
        }
    return table


def encode(topic: str, msg: Mapping[str, Any]) -> bytes:
    """One contract message as the compact JSON ``logio.encode_message`` writes.

    The same bytes (keys in the message's order, floats as ``repr``, non-finite
    numbers as ``null``), written field by field from the topic's schema. Values are
    plain Python (lists, not arrays); a key outside the schema is written generically.

    Parameters
    ----------
    topic : str
        A topic of :data:`SCHEMAS`.
    msg : mapping
        The message.

    Returns
    -------
    bytes
        ASCII JSON.
    """
    table = _encoders(topic)
    parts = []
    for key, value in msg.items():
        entry = table.get(key)
        if entry is None:
            parts.append(json.dumps(key) + ":" + _jany(value))
        else:
            parts.append(entry[0] + entry[1](value))
    return ("{" + ",".join(parts) + "}").encode("ascii")


# --------------------------------------------------------------------------- README table


def _field_label(key: str, schema: Mapping[str, Any]) -> str:
    """```key``` with its shape: ``[N]`` one per wheel, ``[3]`` a fixed length."""
    label, s = key, schema
    while _types(s) == {"array"}:
        size = s.get("maxItems")
        label += f"[{size}]" if size is not None and size == s.get("minItems") else "[N]"
        s = s.get("items", {})
    return f"`{label}`"


def contract_table(schemas: Mapping[str, tuple[str, dict]] | None = None) -> str:
    """The README's table of the log's topics, from :data:`SCHEMAS`: topic, schema
    name and description, then each field with its description (unit; null allowed).

    Returns
    -------
    str
        Markdown, ending in a newline.
    """
    schemas = SCHEMAS if schemas is None else schemas
    lines = ["| topic | schema | fields |", "|---|---|---|"]
    for topic, (name, schema) in schemas.items():
        required = set(schema.get("required", ()))
        fields = []
        for key, field in schema.get("properties", {}).items():
            description = field.get("description", "").replace(_PER_WHEEL, "")
            text = f"{_field_label(key, field)} {description}".strip()
            nullable = "null" in _types(field) or "null" in _types(field.get("items", {}))
            if nullable and "null" not in description:
                text += " (or null)"
            if key not in required:
                text += " (optional)"
            fields.append(text.replace("|", "\\|"))
        description = schema.get("description", "").replace("|", "\\|")
        lines.append(f"| `{topic}` | `{name}`: {description} | {'; '.join(fields)} |")
    return "\n".join(lines) + "\n"
