"""Foxglove visualization messages for run logs (pure: builds dicts, writes nothing).

The functions here turn the rover state into messages of Foxglove's built-in schemas,
so that a run log opened in Foxglove shows the rover in a 3D panel:

* ``/tf`` (``foxglove.FrameTransform``): ``odom -> base_link`` and
  ``base_link -> wheel_<name>``;
* ``/scene`` (``foxglove.SceneUpdate``): chassis, wheels, ICR sphere and wheel axis
  lines;
* ``/rover/path`` (``foxglove.PosesInFrame``): thinned trail of ``base_link`` poses in
  ``odom``.

The caller writes them, e.g. with :class:`icrsync_cli.logs.logio.LogWriter` after
:func:`register_topics`::

    register_topics(log)
    for tf in frame_transforms(t, pose, names, positions, angles):
        log.write(TF_TOPIC, t, tf)
    log.write(SCENE_TOPIC, t, scene_update(t, names, positions, angles, icr_n))

Schema choice for ``/tf``: a ``foxglove.FrameTransform`` message carries exactly one
transform (fields ``timestamp``, ``parent_frame_id``, ``child_frame_id``,
``translation``, ``rotation``); Foxglove's ``foxglove.FrameTransforms`` (field
``transforms``) is the array form. The topic is specified with
``foxglove.FrameTransform``, so every period publishes ``1 + N`` messages on ``/tf``,
one per child frame, all with the same timestamp and log time. The 3D panel accepts
either schema and keeps one transform per (parent, child) pair, so the result is the
same as one ``FrameTransforms`` message.

The JSON Schemas are written from Foxglove's published field definitions for the JSON
encoding (timestamps and durations are ``{"sec", "nsec"}`` integer objects, enums are
integers, colours are RGBA floats in 0..1); all fields are required, as in the
published schemas, so every message fills every field (empty lists where unused).

Frames follow REP 105: ``odom`` is the world-fixed frame, ``base_link`` the rover body
(x forward, y left, z up), and ``wheel_<name>`` each wheel's steering frame, at the
steering axis on the ground (z = 0) and rotated about z by the wheel's actual steering
angle, so the wheel rolls along its x axis and its rolling axis is its y axis.

All outputs are plain JSON values (``float``, ``int``, ``str``, ``bool``, lists and
dicts): no numpy scalars, no NaN or infinity (non-finite inputs raise ``ValueError``,
except an unknown ICR, which is simply not drawn).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "BASE_FRAME",
    "DELETE_ALL",
    "DELETE_MATCHING_ID",
    "LINE_LIST",
    "LINE_LOOP",
    "LINE_STRIP",
    "ODOM_FRAME",
    "PATH_TOPIC",
    "SCENE_TOPIC",
    "SCHEMAS",
    "TF_TOPIC",
    "PathThinner",
    "frame_transforms",
    "icr_point",
    "register_topics",
    "scene_update",
    "time_stamp",
    "wheel_frame",
    "yaw_quaternion",
]

TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
PATH_TOPIC = "/rover/path"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"

_NS_PER_S = 1_000_000_000

# --------------------------------------------------------------------------- schemas

_DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _obj(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    """An object schema in which every listed property is required."""
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(properties),
    }


def _number(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _array(description: str, items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items, "description": description}


def _enum(title: str, description: str, values: Sequence[tuple[str, int, str]]) -> dict:
    return {
        "title": title,
        "description": description,
        "oneOf": [{"title": n, "const": v, "description": d} for n, v, d in values],
    }


def _time_schema(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": _NS_PER_S - 1},
        },
        "required": ["sec", "nsec"],
        "description": description,
    }


def _duration_schema(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "duration",
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": _NS_PER_S - 1},
        },
        "required": ["sec", "nsec"],
        "description": description,
    }


def _vector3_schema(description: str) -> dict[str, Any]:
    return _obj(
        "foxglove.Vector3",
        description,
        {a: _number(f"{a} coordinate length") for a in "xyz"},
    )


def _point3_schema(description: str) -> dict[str, Any]:
    return _obj(
        "foxglove.Point3",
        description,
        {a: _number(f"{a} coordinate position") for a in "xyz"},
    )


def _quaternion_schema(description: str) -> dict[str, Any]:
    return _obj("foxglove.Quaternion", description, {a: _number(f"{a} value") for a in "xyzw"})


def _pose_schema(description: str) -> dict[str, Any]:
    return _obj(
        "foxglove.Pose",
        description,
        {
            "position": _vector3_schema("Point denoting position in 3D space"),
            "orientation": _quaternion_schema("Quaternion denoting orientation in 3D space"),
        },
    )


def _color_schema(description: str) -> dict[str, Any]:
    names = {"r": "Red", "g": "Green", "b": "Blue", "a": "Alpha"}
    return _obj(
        "foxglove.Color",
        description,
        {k: _number(f"{v} value between 0 and 1") for k, v in names.items()},
    )


def _index_array(description: str) -> dict[str, Any]:
    return _array(description, {"type": "integer", "minimum": 0})


def _arrow_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.ArrowPrimitive",
        "A primitive representing an arrow",
        {
            "pose": _pose_schema(
                "Position of the arrow's tail and orientation of the arrow. Identity "
                "orientation means the arrow points in the +x direction."
            ),
            "shaft_length": _number("Length of the arrow shaft"),
            "shaft_diameter": _number("Diameter of the arrow shaft"),
            "head_length": _number("Length of the arrow head"),
            "head_diameter": _number("Diameter of the arrow head"),
            "color": _color_schema("Color of the arrow"),
        },
    )


def _cube_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.CubePrimitive",
        "A primitive representing a cube or rectangular prism",
        {
            "pose": _pose_schema("Position of the center of the cube and orientation of the cube"),
            "size": _vector3_schema("Size of the cube along each axis"),
            "color": _color_schema("Color of the cube"),
        },
    )


def _sphere_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.SpherePrimitive",
        "A primitive representing a sphere or ellipsoid",
        {
            "pose": _pose_schema(
                "Position of the center of the sphere and orientation of the sphere"
            ),
            "size": _vector3_schema("Size (diameter) of the sphere along each axis"),
            "color": _color_schema("Color of the sphere"),
        },
    )


def _cylinder_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.CylinderPrimitive",
        "A primitive representing a cylinder, elliptic cylinder, or truncated cone",
        {
            "pose": _pose_schema(
                "Position of the center of the cylinder and orientation of the cylinder. "
                "The flat face(s) are perpendicular to the z-axis."
            ),
            "size": _vector3_schema("Size of the cylinder's bounding box"),
            "bottom_scale": _number(
                "0-1, ratio of the diameter of the cylinder's bottom face (min z) to the "
                "bottom of the bounding box"
            ),
            "top_scale": _number(
                "0-1, ratio of the diameter of the cylinder's top face (max z) to the top "
                "of the bounding box"
            ),
            "color": _color_schema("Color of the cylinder"),
        },
    )


LINE_STRIP = 0
LINE_LOOP = 1
LINE_LIST = 2


def _line_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.LinePrimitive",
        "A primitive representing a series of points connected by lines",
        {
            "type": _enum(
                "foxglove.LineType",
                "Drawing primitive to use for lines",
                [
                    ("LINE_STRIP", LINE_STRIP, "Connected line segments: 0-1, 1-2, ..., (n-1)-n"),
                    ("LINE_LOOP", LINE_LOOP, "Closed polygon: 0-1, 1-2, ..., (n-1)-n, n-0"),
                    ("LINE_LIST", LINE_LIST, "Individual line segments: 0-1, 2-3, 4-5, ..."),
                ],
            ),
            "pose": _pose_schema("Origin of lines relative to reference frame"),
            "thickness": _number("Line thickness"),
            "scale_invariant": {
                "type": "boolean",
                "description": "Indicates whether `thickness` is a fixed size in screen "
                "pixels (true), or specified in world coordinates and scales with distance "
                "from the camera (false)",
            },
            "points": _array("Points along the line", _point3_schema("A point in 3D space")),
            "color": _color_schema(
                "Solid color to use for the whole line. Ignored if `colors` is non-empty."
            ),
            "colors": _array(
                "Per-point colors (if non-empty, must have the same length as `points`).",
                _color_schema("A color in RGBA format"),
            ),
            "indices": _index_array(
                "Indices into the `points` and `colors` attribute arrays; if empty, "
                "indexing is not used."
            ),
        },
    )


def _triangles_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.TriangleListPrimitive",
        "A primitive representing a set of triangles or a surface tiled by triangles",
        {
            "pose": _pose_schema("Origin of triangles relative to reference frame"),
            "points": _array(
                "Vertices to use for triangles, interpreted as a list of triples "
                "(0-1-2, 3-4-5, ...)",
                _point3_schema("A point in 3D space"),
            ),
            "color": _color_schema(
                "Solid color to use for the whole shape. Ignored if `colors` is non-empty."
            ),
            "colors": _array(
                "Per-vertex colors (if specified, must have the same length as `points`).",
                _color_schema("A color in RGBA format"),
            ),
            "indices": _index_array(
                "Indices into the `points` and `colors` attribute arrays; if empty, "
                "indexing is not used."
            ),
        },
    )


def _text_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.TextPrimitive",
        "A primitive representing a text label",
        {
            "pose": _pose_schema(
                "Position of the center of the text box and orientation of the text. "
                "Identity orientation means the text is oriented in the xy-plane and flows "
                "from -x to +x."
            ),
            "billboard": {
                "type": "boolean",
                "description": "Whether the text should respect `pose.orientation` (false) "
                "or always face the camera (true)",
            },
            "font_size": _number("Font size (height of one line of text)"),
            "scale_invariant": {
                "type": "boolean",
                "description": "Indicates whether `font_size` is a fixed size in screen "
                "pixels (true), or specified in world coordinates and scales with distance "
                "from the camera (false)",
            },
            "color": _color_schema("Color of the text"),
            "text": {"type": "string", "description": "Text"},
        },
    )


def _model_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.ModelPrimitive",
        "A primitive representing a 3D model file loaded from an external URL or embedded data",
        {
            "pose": _pose_schema("Origin of model relative to reference frame"),
            "scale": _vector3_schema("Scale factor to apply to the model along each axis"),
            "color": _color_schema(
                "Solid color to use for the whole model if `override_color` is true."
            ),
            "override_color": {
                "type": "boolean",
                "description": "Whether to use the color specified in `color` instead of "
                "any materials embedded in the original model.",
            },
            "url": {
                "type": "string",
                "description": "URL pointing to model file. One of `url` or `data` should "
                "be non-empty.",
            },
            "media_type": {
                "type": "string",
                "description": "Media type of embedded model (e.g. `model/gltf-binary`).",
            },
            "data": {
                "type": "string",
                "contentEncoding": "base64",
                "description": "Embedded model. One of `url` or `data` should be non-empty.",
            },
        },
    )


def _key_value_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.KeyValuePair",
        "A key with its associated value",
        {
            "key": {"type": "string", "description": "Key"},
            "value": {"type": "string", "description": "Value"},
        },
    )


def _entity_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.SceneEntity",
        "A visual element in a 3D scene. An entity may be composed of multiple primitives "
        "which all share the same frame of reference.",
        {
            "timestamp": _time_schema("Timestamp of the entity"),
            "frame_id": {"type": "string", "description": "Frame of reference"},
            "id": {
                "type": "string",
                "description": "Identifier for the entity. A entity will replace any prior "
                "entity on the same topic with the same `id`.",
            },
            "lifetime": _duration_schema(
                "Length of time (relative to `timestamp`) after which the entity should be "
                "automatically removed. Zero value indicates the entity should remain "
                "visible until it is replaced or deleted."
            ),
            "frame_locked": {
                "type": "boolean",
                "description": "Whether the entity should keep its location in the fixed "
                "frame (false) or follow the frame specified in `frame_id` as it moves "
                "relative to the fixed frame (true)",
            },
            "metadata": _array(
                "Additional user-provided metadata associated with the entity. Keys must be "
                "unique.",
                _key_value_schema(),
            ),
            "arrows": _array("Arrow primitives", _arrow_schema()),
            "cubes": _array("Cube primitives", _cube_schema()),
            "spheres": _array("Sphere primitives", _sphere_schema()),
            "cylinders": _array("Cylinder primitives", _cylinder_schema()),
            "lines": _array("Line primitives", _line_schema()),
            "triangles": _array("Triangle list primitives", _triangles_schema()),
            "texts": _array("Text primitives", _text_schema()),
            "models": _array("Model primitives", _model_schema()),
        },
    )


DELETE_MATCHING_ID = 0
DELETE_ALL = 1


def _deletion_schema() -> dict[str, Any]:
    return _obj(
        "foxglove.SceneEntityDeletion",
        "Command to remove previously published entities",
        {
            "timestamp": _time_schema(
                "Timestamp of the deletion. Only matching entities earlier than this "
                "timestamp will be deleted."
            ),
            "type": _enum(
                "foxglove.SceneEntityDeletionType",
                "Type of deletion action to perform",
                [
                    (
                        "MATCHING_ID",
                        DELETE_MATCHING_ID,
                        "Delete the existing entity on the same topic that has the provided `id`",
                    ),
                    ("ALL", DELETE_ALL, "Delete all existing entities on the same topic"),
                ],
            ),
            "id": {
                "type": "string",
                "description": "Identifier which must match if `type` is `MATCHING_ID`.",
            },
        },
    )


def _top(schema: dict[str, Any]) -> dict[str, Any]:
    """A top-level message schema: the ``$schema`` keyword first, then the object."""
    return {"$schema": _DRAFT, **schema}


_FRAME_TRANSFORM = _top(
    _obj(
        "foxglove.FrameTransform",
        "A transform between two reference frames in 3D space: the position and "
        "orientation of the child frame within the parent frame",
        {
            "timestamp": _time_schema("Timestamp of transform"),
            "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
            "child_frame_id": {"type": "string", "description": "Name of the child frame"},
            "translation": _vector3_schema(
                "Translation component of the transform: the position of the child frame's "
                "origin in the parent frame"
            ),
            "rotation": _quaternion_schema(
                "Rotation component of the transform: the orientation of the child frame "
                "in the parent frame"
            ),
        },
    )
)

_SCENE_UPDATE = _top(
    _obj(
        "foxglove.SceneUpdate",
        "An update to the entities displayed in a 3D scene",
        {
            "deletions": _array("Scene entities to delete", _deletion_schema()),
            "entities": _array("Scene entities to add or replace", _entity_schema()),
        },
    )
)

_POSES_IN_FRAME = _top(
    _obj(
        "foxglove.PosesInFrame",
        "An array of timestamped poses for an object or reference frame in 3D space",
        {
            "timestamp": _time_schema("Timestamp of pose"),
            "frame_id": {
                "type": "string",
                "description": "Frame of reference for pose position and orientation",
            },
            "poses": _array(
                "Poses in 3D space",
                _pose_schema(
                    "A position and orientation for an object or reference frame in 3D space"
                ),
            ),
        },
    )
)

SCHEMAS: dict[str, tuple[str, dict]] = {
    TF_TOPIC: ("foxglove.FrameTransform", _FRAME_TRANSFORM),
    SCENE_TOPIC: ("foxglove.SceneUpdate", _SCENE_UPDATE),
    PATH_TOPIC: ("foxglove.PosesInFrame", _POSES_IN_FRAME),
}
"""Topic -> (Foxglove schema name, JSON Schema draft 2020-12) of the visualization topics."""


def register_topics(writer: Any) -> None:
    """Register the visualization topics with a log writer.

    Parameters
    ----------
    writer : object
        Anything with ``register(topic, schema_name, schema)``, e.g.
        :class:`icrsync_cli.logs.logio.LogWriter`; called once per topic of :data:`SCHEMAS`.
    """
    for topic, (name, schema) in SCHEMAS.items():
        writer.register(topic, name, schema)


# --------------------------------------------------------------------------- values


def time_stamp(t: float) -> dict[str, int]:
    """Foxglove time of a simulated time, consistent with the MCAP log time.

    Parameters
    ----------
    t : float
        Simulated time, s; finite and >= 0.

    Returns
    -------
    dict
        ``{"sec": int, "nsec": int}`` with ``sec * 10**9 + nsec == round(t * 1e9)``
        (the ``log_time`` that :meth:`icrsync_cli.logs.logio.LogWriter.write` uses) and
        ``0 <= nsec < 10**9``.

    Raises
    ------
    ValueError
        If ``t`` is negative or not finite.
    """
    t = float(t)
    if not 0.0 <= t < math.inf:
        raise ValueError(f"time must be finite and >= 0, got {t!r}")
    sec, nsec = divmod(round(t * 1e9), _NS_PER_S)
    return {"sec": int(sec), "nsec": int(nsec)}


_ZERO_DURATION = {"sec": 0, "nsec": 0}


def wheel_frame(name: str) -> str:
    """Frame id of a wheel's steering frame: ``wheel_<name>``."""
    return f"wheel_{name}"


def yaw_quaternion(yaw: float) -> dict[str, float]:
    """Unit quaternion ``{x, y, z, w}`` of a rotation by ``yaw`` rad about z."""
    h = 0.5 * float(yaw)
    return {"x": 0.0, "y": 0.0, "z": math.sin(h), "w": math.cos(h)}


def _vec(x: float, y: float, z: float = 0.0) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
# Rotation by +90 deg about x: takes a cylinder's z axis onto -y, i.e. the wheel's
# rolling axis, so the wheel rolls along x.
_CYLINDER_ON_Y = {"x": math.sqrt(0.5), "y": 0.0, "z": 0.0, "w": math.sqrt(0.5)}

CHASSIS_COLOR = _color(0.55, 0.6, 0.68, 0.45)
WHEEL_COLOR = _color(0.15, 0.15, 0.17, 0.95)
ICR_COLOR = _color(0.9, 0.1, 0.1, 1.0)
AXIS_COLOR = _color(1.0, 0.6, 0.0, 0.9)


def _finite(what: str, a: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be finite, got {a.tolist()!r}")
    return a


def _wheels(
    wheel_names: Sequence[str], wheel_positions: Any, steering_angles: Any
) -> tuple[list[str], np.ndarray, np.ndarray]:
    names = [str(n) for n in wheel_names]
    pos = np.asarray(wheel_positions, dtype=float)
    ang = np.asarray(steering_angles, dtype=float)
    n = len(names)
    if pos.shape != (n, 2):
        raise ValueError(f"wheel_positions must have shape ({n}, 2), got {pos.shape}")
    if ang.shape != (n,):
        raise ValueError(f"steering_angles must have shape ({n},), got {ang.shape}")
    if len(set(names)) != n or not all(names):
        raise ValueError(f"wheel names must be unique and non-empty, got {names!r}")
    return names, _finite("wheel_positions", pos), _finite("steering_angles", ang)


def _transform(stamp: dict, parent: str, child: str, x: float, y: float, yaw: float) -> dict:
    return {
        "timestamp": dict(stamp),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": _vec(x, y, 0.0),
        "rotation": yaw_quaternion(yaw),
    }


def frame_transforms(
    t: float,
    pose_xy_yaw: Any,
    wheel_names: Sequence[str],
    wheel_positions: Any,
    steering_angles: Any,
) -> list[dict]:
    """The ``/tf`` messages of one period: one ``foxglove.FrameTransform`` per frame.

    Parameters
    ----------
    t : float
        Simulated time, s (see :func:`time_stamp`).
    pose_xy_yaw : array_like, shape (3,)
        Rover pose in ``odom``: x, y (m) and yaw about z (rad).
    wheel_names : sequence of str, length N
        Wheel names; wheel ``i`` gets the frame ``wheel_<name>``.
    wheel_positions : array_like, shape (N, 2)
        Steering-axis positions in ``base_link``, m.
    steering_angles : array_like, shape (N,)
        Actual steering angles, rad (positive about +z).

    Returns
    -------
    list of dict
        ``odom -> base_link`` first, then ``base_link -> wheel_<name>`` in wheel order:
        translation ``(x_i, y_i, 0)`` and rotation by ``s_i`` about z.

    Raises
    ------
    ValueError
        Bad shapes, duplicate names, or non-finite values.
    """
    stamp = time_stamp(t)
    pose = np.asarray(pose_xy_yaw, dtype=float)
    if pose.shape != (3,):
        raise ValueError(f"pose_xy_yaw must have shape (3,), got {pose.shape}")
    _finite("pose_xy_yaw", pose)
    names, pos, ang = _wheels(wheel_names, wheel_positions, steering_angles)
    out = [_transform(stamp, ODOM_FRAME, BASE_FRAME, pose[0], pose[1], pose[2])]
    for name, (x, y), s in zip(names, pos, ang, strict=True):
        out.append(_transform(stamp, BASE_FRAME, wheel_frame(name), x, y, s))
    return out


def icr_point(icr_n: Any, max_distance: float = 50.0) -> tuple[float, float] | None:
    """The ICR as a point of ``base_link``, or None when it is not drawn.

    Parameters
    ----------
    icr_n : array_like, shape (3,)
        ICR in homogeneous coordinates ``n ~ (x, y, 1)`` (any non-zero scale or sign).
    max_distance : float, optional
        An ICR farther than this from the ``base_link`` origin, m, is not drawn.

    Returns
    -------
    (float, float) or None
        ``(n_x / n_z, n_y / n_z)``; None when ``n`` is not finite or zero, when
        ``|n_z| <= 1e-9 |n|`` (ICR at infinity: straight motion), or beyond
        ``max_distance``.
    """
    n = np.asarray(icr_n, dtype=float)
    if n.shape != (3,):
        raise ValueError(f"icr_n must have shape (3,), got {n.shape}")
    norm = float(np.linalg.norm(n))
    if not math.isfinite(norm) or norm == 0.0 or abs(n[2]) <= 1e-9 * norm:
        return None
    x, y = float(n[0] / n[2]), float(n[1] / n[2])
    if not math.hypot(x, y) <= max_distance:
        return None
    return x, y


_PRIMITIVE_KINDS = (
    "arrows",
    "cubes",
    "spheres",
    "cylinders",
    "lines",
    "triangles",
    "texts",
    "models",
)


def _entity(stamp: dict, frame: str, eid: str, metadata: dict[str, str], **prims) -> dict:
    ent = {
        "timestamp": dict(stamp),
        "frame_id": frame,
        "id": eid,
        "lifetime": dict(_ZERO_DURATION),
        "frame_locked": True,
        "metadata": [{"key": k, "value": v} for k, v in metadata.items()],
    }
    for kind in _PRIMITIVE_KINDS:
        ent[kind] = prims.pop(kind, [])
    if prims:
        raise TypeError(f"unknown primitive kinds {sorted(prims)}")
    return ent


def _pose(x: float, y: float, z: float, q: dict[str, float]) -> dict:
    return {"position": _vec(x, y, z), "orientation": dict(q)}


def _axis_segment(
    p: np.ndarray, s: float, icr: tuple[float, float] | None, length: float
) -> list[dict]:
    """End points of a wheel's axis line: wheel -> foot of the ICR, or +-length."""
    u = np.array([-math.sin(s), math.cos(s)])
    if icr is None:
        a, b = p - length * u, p + length * u
    else:
        a = p
        b = p + float(np.dot(np.asarray(icr) - p, u)) * u
    return [_vec(a[0], a[1]), _vec(b[0], b[1])]


def scene_update(
    t: float,
    wheel_names: Sequence[str],
    wheel_positions: Any,
    steering_angles: Any,
    icr_n: Any,
    chassis_size: tuple[float, float] | None = None,
    *,
    wheel_radius: float = 0.15,
    wheel_width: float = 0.12,
    chassis_margin: float = 0.1,
    chassis_thickness: float = 0.05,
    icr_max_distance: float = 50.0,
    axis_length: float = 5.0,
    line_thickness: float = 0.015,
) -> dict:
    """The ``/scene`` message of one period (a ``foxglove.SceneUpdate``).

    Entities (stable ids, ``frame_locked`` true, zero lifetime, so each replaces the
    previous one of the same id):

    * ``chassis`` in ``base_link``: a translucent cube centred on the wheels' bounding
      box, ``chassis_size`` (length along x, width along y) or the bounding box plus
      ``chassis_margin`` on each side, ``chassis_thickness`` thick, resting on top of
      the wheels;
    * ``wheel/<name>`` in ``wheel_<name>``: a cylinder of ``wheel_radius`` and
      ``wheel_width`` standing on the ground, its axis along the frame's y axis (the
      wheel rolls along x);
    * ``axis/<name>`` in ``base_link``: the wheel's rolling axis on the ground, a
      segment from the wheel along ``(-sin s, cos s)`` to the foot of the ICR on that
      axis (so the axes of synchronized wheels all end at the ICR and misaligned ones
      miss each other), or ``axis_length`` both ways when the ICR is not drawn;
    * ``icr`` in ``base_link``: a sphere at the ICR on the ground, see
      :func:`icr_point`. When it is not drawn the entity is absent and the message
      carries a ``MATCHING_ID`` deletion of ``icr``, which removes a sphere published
      earlier.

    Parameters
    ----------
    t : float
        Simulated time, s.
    wheel_names, wheel_positions, steering_angles
        As for :func:`frame_transforms`.
    icr_n : array_like, shape (3,)
        ICR in homogeneous coordinates (e.g. the planned or estimated ``n``).
    chassis_size : (float, float), optional
        Chassis length and width, m; default from the wheel positions.
    wheel_radius, wheel_width, chassis_margin, chassis_thickness : float, optional
        Drawing dimensions, m.
    icr_max_distance : float, optional
        ICR farther than this from ``base_link``, m, is treated as at infinity.
    axis_length : float, optional
        Half length of an axis line when the ICR is not drawn, m.
    line_thickness : float, optional
        Axis line thickness, m (world units).

    Returns
    -------
    dict
        ``{"deletions": [...], "entities": [...]}``.
    """
    stamp = time_stamp(t)
    names, pos, ang = _wheels(wheel_names, wheel_positions, steering_angles)
    icr = icr_point(icr_n, icr_max_distance)
    size = (wheel_radius, chassis_margin, chassis_thickness)
    entities = [_chassis_entity(stamp, pos, chassis_size, *size)]
    entities += [
        _wheel_entity(stamp, name, s, wheel_radius, wheel_width)
        for name, s in zip(names, ang, strict=True)
    ]
    entities += [
        _axis_entity(stamp, name, p, s, icr, axis_length, line_thickness)
        for name, p, s in zip(names, pos, ang, strict=True)
    ]
    deletions = []
    if icr is None:
        deletions.append({"timestamp": dict(stamp), "type": DELETE_MATCHING_ID, "id": "icr"})
    else:
        entities.append(_icr_entity(stamp, icr, line_thickness))
    return {"deletions": deletions, "entities": entities}


def _chassis_entity(stamp, pos, chassis_size, wheel_radius, margin, thickness) -> dict:
    """``scene_update``'s ``chassis`` cube, resting on top of the wheels."""
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    cx, cy = 0.5 * (lo + hi)
    if chassis_size is None:
        length, width = hi - lo + 2.0 * margin
    else:
        length, width = (float(v) for v in chassis_size)
    return _entity(
        stamp,
        BASE_FRAME,
        "chassis",
        {"kind": "chassis"},
        cubes=[
            {
                "pose": _pose(cx, cy, 2.0 * wheel_radius + 0.5 * thickness, _IDENTITY),
                "size": _vec(length, width, thickness),
                "color": dict(CHASSIS_COLOR),
            }
        ],
    )


def _wheel_entity(stamp, name: str, s, wheel_radius: float, wheel_width: float) -> dict:
    """``scene_update``'s ``wheel/<name>`` cylinder in the wheel's frame."""
    return _entity(
        stamp,
        wheel_frame(name),
        f"wheel/{name}",
        {"wheel": name, "steering_angle_rad": repr(float(s))},
        cylinders=[
            {
                "pose": _pose(0.0, 0.0, wheel_radius, _CYLINDER_ON_Y),
                "size": _vec(2.0 * wheel_radius, 2.0 * wheel_radius, wheel_width),
                "bottom_scale": 1.0,
                "top_scale": 1.0,
                "color": dict(WHEEL_COLOR),
            }
        ],
    )


def _axis_entity(stamp, name: str, p, s, icr, axis_length: float, thickness: float) -> dict:
    """``scene_update``'s ``axis/<name>`` line: the wheel's rolling axis on the ground."""
    return _entity(
        stamp,
        BASE_FRAME,
        f"axis/{name}",
        {"wheel": name},
        lines=[
            {
                "type": LINE_STRIP,
                "pose": _pose(0.0, 0.0, 0.0, _IDENTITY),
                "thickness": float(thickness),
                "scale_invariant": False,
                "points": _axis_segment(p, float(s), icr, axis_length),
                "color": dict(AXIS_COLOR),
                "colors": [],
                "indices": [],
            }
        ],
    )


def _icr_entity(stamp, icr, line_thickness: float) -> dict:
    """``scene_update``'s ``icr`` sphere on the ground."""
    d = 4.0 * float(line_thickness) + 0.06
    return _entity(
        stamp,
        BASE_FRAME,
        "icr",
        {"x": repr(icr[0]), "y": repr(icr[1])},
        spheres=[
            {
                "pose": _pose(icr[0], icr[1], 0.0, _IDENTITY),
                "size": _vec(d, d, d),
                "color": dict(ICR_COLOR),
            }
        ],
    )


# --------------------------------------------------------------------------- path


class PathThinner:
    """Bounded trail of rover poses in ``odom`` for a ``foxglove.PosesInFrame``.

    Every ``stride``-th pose added is kept (the first one always). When the kept list
    reaches ``max_poses``, every other kept pose is dropped and the stride doubles, so
    the trail stays evenly spaced in pose index and covers the whole run. The latest
    pose is always appended to the message, which therefore never has more than
    ``max_poses`` poses.

    Parameters
    ----------
    max_poses : int, optional
        Bound on the number of poses in a message, >= 2.
    """

    def __init__(self, max_poses: int = 500) -> None:
        if int(max_poses) != max_poses or max_poses < 2:
            raise ValueError(f"max_poses must be an integer >= 2, got {max_poses!r}")
        self.max_poses = int(max_poses)
        self._kept: list[tuple[float, float, float, float]] = []
        self._latest: tuple[float, float, float, float] | None = None
        self._count = 0
        self._stride = 1

    def add(self, t: float, x: float, y: float, yaw: float) -> None:
        """Add the pose ``(x, y, yaw)`` of ``base_link`` in ``odom`` at time ``t``.

        Raises
        ------
        ValueError
            If a value is not finite.
        """
        pose = (float(t), float(x), float(y), float(yaw))
        if not all(math.isfinite(v) for v in pose):
            raise ValueError(f"pose must be finite, got {pose!r}")
        if self._count % self._stride == 0:
            self._kept.append(pose)
            if len(self._kept) >= self.max_poses:
                self._kept = self._kept[::2]
                self._stride *= 2
        self._count += 1
        self._latest = pose

    @property
    def stride(self) -> int:
        """Current spacing of the kept poses, in poses added."""
        return self._stride

    def poses(self) -> list[tuple[float, float, float, float]]:
        """The ``(t, x, y, yaw)`` poses a message would hold, oldest first."""
        out = list(self._kept)
        if self._latest is not None and (not out or out[-1] is not self._latest):
            out.append(self._latest)
        return out

    def __len__(self) -> int:
        return len(self.poses())

    def message(self, t: float) -> dict:
        """The ``/rover/path`` message: ``timestamp`` from ``t``, frame ``odom``."""
        return {
            "timestamp": time_stamp(t),
            "frame_id": ODOM_FRAME,
            "poses": [_pose(x, y, 0.0, yaw_quaternion(yaw)) for _t, x, y, yaw in self.poses()],
        }
