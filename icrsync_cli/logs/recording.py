"""Turn simulation records into log messages, and validated inputs into metadata.

This is the edge between the pure core (``simulation.StepRecord``) and the MCAP log
(``logio.LogWriter``). The topic and field names are the log contract documented in
the README; other tools read logs by them.

About 20 messages a period are logged. ``MessageRecorder`` builds each period's
messages once, as dicts in the order of their schema (``contract.SCHEMAS``). When the
sink is a ``LogWriter``'s ``write`` they go to ``LogWriter.write_encoded`` through the
contract's serializer (``contract.encode``: the bytes ``logio.encode_message`` would
make, in a fraction of the time); any other sink gets the dicts. The Foxglove
channels, whose schemas are Foxglove's, keep their own templates below.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable

import numpy as np

from .. import __version__
from ..core import kinematics as kin
from ..core.model import Plant, Rover, Sequence
from ..core.simulation import StepRecord
from . import contract, foxglove


def _xy(n: np.ndarray) -> tuple[float | None, float | None]:
    return kin.n_to_xy(n)


def _icr_fields(n: np.ndarray) -> dict:
    x, y = _xy(n)
    return {"x": x, "y": y, "n": kin.canonical_n(n).tolist()}


# ---------------------------------------------------------------------------
# Metadata: the exact validated inputs, so that a log alone can be re-run
# ---------------------------------------------------------------------------


def _json_number(v: float):
    """Infinite floats as the strings ``"inf"``/``"-inf"`` (JSON has no infinity)."""
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def rover_to_dict(rover: Rover) -> dict:
    """The validated rover as a rover-file mapping (``config.rover_from_dict`` reads it)."""
    d = {
        "name": rover.name,
        "wheels": [{"name": w.name, "x": w.x, "y": w.y} for w in rover.wheels],
        "steering": dataclasses.asdict(rover.steering),
        "controller": dataclasses.asdict(rover.controller),
        "sensors": dataclasses.asdict(rover.sensors),
        "contact": dataclasses.asdict(rover.contact),
        "drive": dataclasses.asdict(rover.drive),
    }
    if rover.faults:
        d["faults"] = [
            {k: v for k, v in dataclasses.asdict(f).items() if v is not None} for f in rover.faults
        ]
    if rover.plant != Plant():
        d["plant"] = {
            k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(rover.plant).items()
        }
    return d


def sequence_to_dict(sequence: Sequence) -> dict:
    """The validated sequence as a sequence-file mapping, infinities as strings."""
    return {
        "name": sequence.name,
        "mode": sequence.mode,
        "duration": sequence.duration,
        "events": [
            {"t": e.t, "icr": [_json_number(c) for c in e.icr], "speed": e.speed}
            for e in sequence.events
        ],
    }


def decode_infinities(obj):
    """Inverse of the string encoding of infinities in ``sequence_to_dict``."""
    if isinstance(obj, dict):
        return {k: decode_infinities(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode_infinities(v) for v in obj]
    if obj == "inf":
        return math.inf
    if obj == "-inf":
        return -math.inf
    return obj


def run_metadata(
    rover: Rover, sequence: Sequence, controller: str, seed: int, options: dict
) -> dict[str, str]:
    """The ``icrsync.run`` metadata record: string values only, no host or time."""
    return {
        "version": __version__,
        "controller": controller,
        "controller_options": json.dumps(options, sort_keys=True),
        "seed": str(seed),
        "wheels": json.dumps(list(rover.wheel_names)),
        "rover": json.dumps(rover_to_dict(rover), sort_keys=True),
        "sequence": json.dumps(sequence_to_dict(sequence), sort_keys=True),
    }


# Upper estimates of what a log holds, from logs of 3 to 32 wheels (tests/test_bounds.py
# checks them against written logs), bytes: one period's messages (fixed, per wheel),
# one /scene (fixed, per wheel), one /rover/path (fixed, per pose kept).
_PERIOD_BYTES = (3_000, 500)
_SCENE_BYTES = (1_500, 1_300)
_PATH_BYTES = (300, 150)
_FIXED_BYTES = 64 * 1024  # header, schemas, metadata, summary and indexes


def _path_poses(scenes: int, periods_per_scene: float, max_poses: int) -> float:
    """Poses summed over the /rover/path messages: scene k holds min(max, k*r + 1)."""
    growing = min(scenes, math.ceil((max_poses - 1) / periods_per_scene))
    grown = growing * (growing - 1) / 2 * periods_per_scene + growing
    return grown + (scenes - growing) * max_poses


def estimate_log_bytes(
    rover: Rover, sequence: Sequence, scene_hz: float, max_path_poses: int = 200
) -> int:
    """An upper estimate of the size of a run's log, bytes, before it is written.

    It estimates the log before chunk compression (``logio.COMPRESSION``), what a
    reader must go through; the file on disk, whose JSON chunks compress about
    sevenfold, is smaller still, so the estimate bounds both.

    Parameters
    ----------
    rover, sequence : Rover, Sequence
        Validated inputs; the periods are ``duration * rate_hz``.
    scene_hz : float
        Rate of ``/scene`` and ``/rover/path``, Hz (at most one each per period).
    max_path_poses : int
        Bound on the poses of one ``/rover/path`` (:class:`FoxgloveChannels`).

    Returns
    -------
    int
        Bytes, without the attachments (the caller adds their sizes).
    """
    n = len(rover.wheels)
    rate = rover.controller.rate_hz
    periods = math.ceil(sequence.duration * rate)
    total = _FIXED_BYTES + periods * (_PERIOD_BYTES[0] + _PERIOD_BYTES[1] * n)
    if scene_hz > 0:
        per_scene = max(1.0, rate / scene_hz)  # periods between scenes
        scenes = min(periods, math.ceil(sequence.duration * scene_hz)) + 1
        total += scenes * (_SCENE_BYTES[0] + _SCENE_BYTES[1] * n + _PATH_BYTES[0])
        total += _PATH_BYTES[1] * _path_poses(scenes, per_scene, max_path_poses)
    return int(total)


# ---------------------------------------------------------------------------
# Messages
# ---------------------------------------------------------------------------


def _vec(a: np.ndarray) -> list:
    return a.tolist()


# ---------------------------------------------------------------------------
# JSON text of message parts, exactly as logio.encode_message writes them
# ---------------------------------------------------------------------------

_float_repr = float.__repr__


def _encoded_writer(write: Callable) -> Callable[[str, float, bytes], None] | None:
    """``LogWriter.write_encoded`` when ``write`` is a ``LogWriter.write``, else None.

    Duck-typed: this module does not import ``logio`` (and so ``mcap``).
    """
    owner = getattr(write, "__self__", None)
    encoded = getattr(owner, "write_encoded", None)
    if encoded is not None and getattr(owner, "write", None) == write:
        return encoded
    return None


class MessageRecorder:
    """Sink for ``simulate``: writes each period's messages through ``write``.

    Parameters
    ----------
    write : callable
        ``write(topic, t, msg)``, e.g. ``LogWriter.write``.
    sequence : Sequence
        For the ``/events`` messages.
    names : sequence of str
        Wheel names, for ``/faults``.
    extra : list of callable, optional
        Further message producers ``f(record, write)`` (e.g. Foxglove channels).
    """

    def __init__(
        self,
        write: Callable[[str, float, dict], None],
        sequence: Sequence,
        names: list[str] | tuple[str, ...],
        extra: list[Callable[[StepRecord, Callable], None]] | None = None,
    ) -> None:
        self.write = write
        self.sequence = sequence
        self.names = list(names)
        self.extra = extra or []
        self._encoded = _encoded_writer(write)
        self._target: tuple[np.ndarray, dict] | None = None  # last /icr/target fields

    def __call__(self, rec: StepRecord) -> None:
        raw = self._encoded
        for topic, t, msg in self._messages(rec):
            if raw is None:
                self.write(topic, t, msg)
            else:
                raw(topic, t, contract.encode(topic, msg))
        for produce in self.extra:
            produce(rec, self.write)

    def _messages(self, rec: StepRecord) -> list[tuple[str, float, dict]]:
        """Every contract message of one period: ``(topic, time, message)``."""
        t, te = rec.t, rec.t_end
        out = [
            (
                "/events",
                self.sequence.events[i].t,
                {
                    "t": self.sequence.events[i].t,
                    **_icr_fields(kin.icr_to_n(self.sequence.events[i].icr)),
                    "speed": self.sequence.events[i].speed,
                    "mode": self.sequence.mode,
                },
            )
            for i in rec.events
        ]
        angle, rate = _vec(rec.measured_angle), _vec(rec.measured_rate)
        out.append(("/steering/measured", t, {"t": t, "angle": angle, "rate": rate}))
        rate, angle = _vec(rec.command_rate), _vec(rec.command_angle)
        out.append(("/steering/command", t, {"t": t, "rate": rate, "angle": angle}))
        out.append(("/icr/target", t, {"t": t, **self._target_fields(rec.target_n)}))
        out.append(("/drive/command", t, {"t": t, "speed": _vec(rec.drive_speed)}))
        out.append(("/wheels/active", t, {"t": t, "active": rec.active.tolist()}))
        status = {
            "t": t,
            "saturated": bool(rec.saturated),
            "infeasible": bool(rec.infeasible),
            "route": rec.route,
            "held": bool(rec.status),
            "reason": rec.status,
        }
        out.append(("/controller/status", t, status))
        angle, rate = _vec(rec.actual_angle), _vec(rec.actual_rate)
        out.append(("/steering/actual", te, {"t": te, "angle": angle, "rate": rate}))
        if rec.plan is not None:
            p = rec.plan
            plan = {"t": te, **_icr_fields(p.n), "chart": p.chart, "q": _vec(p.q)}
            out.append(("/icr/plan", te, {**plan, "qdot": _vec(p.qdot)}))
        if rec.estimate is not None:
            e = rec.estimate
            estimate = {"t": t, **_icr_fields(e.n), "chart": e.chart, "q": _vec(e.q)}
            estimate.update(qdot=_vec(e.qdot), cov=_vec(rec.estimate_cov))
            out.append(("/icr/estimate", t, estimate))
        for wheel, reason in rec.detections:
            out.append(("/faults", t, {"t": t, "wheel": self.names[wheel], "reason": reason}))
        for wheel, _ in rec.reactivations:
            fault = {"t": t, "wheel": self.names[wheel], "reason": "reactivated"}
            out.append(("/faults", t, fault))
        sync = {"t": te, "n": kin.canonical_n(rec.fit_n).tolist(), "rmse": rec.rmse}
        out.append(("/sync", te, sync))
        lateral, longitudinal = _vec(rec.lateral), _vec(rec.longitudinal)
        forces = {"t": te, "lateral": lateral, "longitudinal": longitudinal}
        out.append(("/contact/forces", te, forces))
        vx, vy, wz = rec.twist.tolist()
        out.append(("/rover/twist", te, {"t": te, "vx": vx, "vy": vy, "wz": wz}))
        x, y, yaw = rec.pose.tolist()
        out.append(("/rover/pose", te, {"t": te, "x": x, "y": y, "yaw": yaw}))
        return out

    def _target_fields(self, n: np.ndarray) -> dict:
        """``_icr_fields`` of the target, computed again only when the target changes."""
        if self._target is None or self._target[0] is not n:
            self._target = (n, _icr_fields(n))
        return self._target[1]


class FoxgloveChannels:
    """The Foxglove 3-D channels of every log: ``/tf``, ``/scene``, ``/rover/path``.

    ``/tf`` is published every period (one ``foxglove.FrameTransform`` per frame);
    the scene and the path, which are larger, at ``scene_hz``.

    Parameters
    ----------
    rover : Rover
    scene_hz : float
        Publication rate of ``/scene`` and ``/rover/path``, Hz; 0 disables them.
    max_path_poses : int
        Bound on the poses kept in ``/rover/path``.
    """

    def __init__(self, rover: Rover, scene_hz: float = 1.0, max_path_poses: int = 200) -> None:
        self.names = list(rover.wheel_names)
        self.positions = rover.positions
        self.period = 1.0 / scene_hz if scene_hz > 0 else math.inf
        self.next_scene_t = 0.0
        self.path = foxglove.PathThinner(max_poses=max_path_poses)
        self._write: Callable | None = None  # the last sink, and its write_encoded
        self._encoded: Callable | None = None
        self._pose_json: dict[tuple[float, float, float, float], str] = {}
        self._scene = _SceneTemplate.build(self.names, self.positions)
        # The fixed JSON of every /tf message: up to the timestamp, and from the
        # frame ids to the rotation's z (foxglove.frame_transforms, field order kept).
        self._tf_parts: list[str] | None = None
        if len(set(self.names)) == len(self.names) and all(self.names):
            self._tf_parts = [_tf_middle(foxglove.ODOM_FRAME, foxglove.BASE_FRAME, None, None)] + [
                _tf_middle(foxglove.BASE_FRAME, foxglove.wheel_frame(name), x, y)
                for name, (x, y) in zip(self.names, self.positions.tolist(), strict=True)
            ]

    def register(self, writer) -> None:
        foxglove.register_topics(writer)

    def __call__(self, rec: StepRecord, write) -> None:
        te = rec.t_end
        pose = rec.pose.tolist()
        if write is not self._write:
            self._write, self._encoded = write, _encoded_writer(write)
        angles = rec.actual_angle.tolist()
        fast = (
            self._encoded is not None
            and len(angles) == len(self.names)
            and 0.0 <= te < math.inf
            and all(math.isfinite(v) for v in pose)
            and all(math.isfinite(v) for v in angles)
        )
        if fast and self._tf_parts is not None:
            self._write_tf(te, pose, angles)
        else:
            for tf in foxglove.frame_transforms(
                te, pose, self.names, self.positions, rec.actual_angle
            ):
                write(foxglove.TF_TOPIC, te, tf)
        self.path.add(te, *pose)
        if te + 1e-9 >= self.next_scene_t:
            self.next_scene_t = te + self.period
            if fast and self._scene is not None:
                self._encoded(foxglove.SCENE_TOPIC, te, self._scene.render(te, angles, rec.fit_n))
            else:
                scene = foxglove.scene_update(
                    te, self.names, self.positions, rec.actual_angle, rec.fit_n
                )
                write(foxglove.SCENE_TOPIC, te, scene)
            if self._encoded is not None:
                self._write_path(te)
            else:
                write(foxglove.PATH_TOPIC, te, self.path.message(te))

    def _write_path(self, te: float) -> None:
        """``PathThinner.message`` as JSON text; each kept pose is encoded once."""
        cache = self._pose_json
        fresh = {}
        texts = []
        for pose in self.path.poses():
            text = cache.get(pose)
            if text is None:
                _t, x, y, yaw = pose
                text = f'{{"position":{{"x":{_float_repr(x)},"y":{_float_repr(y)},"z":0.0}},'
                text += '"orientation":' + _jrotation(yaw)  # closes the pose too
            fresh[pose] = text
            texts.append(text)
        self._pose_json = fresh  # only the poses still kept
        sec, nsec = divmod(round(te * 1e9), 1_000_000_000)  # foxglove.time_stamp
        data = (
            f'{{"timestamp":{{"sec":{sec},"nsec":{nsec}}},'
            f'"frame_id":{json.dumps(foxglove.ODOM_FRAME)},"poses":[{",".join(texts)}]}}'
        )
        self._encoded(foxglove.PATH_TOPIC, te, data.encode())

    def _write_tf(self, te: float, pose: list[float], angles: list[float]) -> None:
        """``foxglove.frame_transforms`` as JSON text, one message per frame."""
        sec, nsec = divmod(round(te * 1e9), 1_000_000_000)  # foxglove.time_stamp
        head = f'{{"timestamp":{{"sec":{sec},"nsec":{nsec}}},'
        parts = self._tf_parts
        raw = self._encoded
        x, y, yaw = pose
        translation = f'{{"x":{_float_repr(x)},"y":{_float_repr(y)},"z":0.0}},'
        raw(foxglove.TF_TOPIC, te, (head + parts[0] % translation + _jrotation(yaw)).encode())
        for part, s in zip(parts[1:], angles, strict=True):
            raw(foxglove.TF_TOPIC, te, (head + part + _jrotation(s)).encode())


class _SceneTemplate:
    """``foxglove.scene_update`` (default drawing) as JSON text, from a template.

    Only the timestamps, the wheel angles, the axis end points and the ICR change
    from one scene to the next. The template is the JSON of a real scene with those
    values replaced by markers, split at them; ``render`` fills them in with the
    values ``scene_update`` would compute (its own ``icr_point`` and
    ``_axis_segment``). ``build`` checks the result against ``scene_update`` and
    gives None if they differ in any byte.
    """

    MARK = re.compile(r'"@@(\w+)@@"')

    def __init__(self, names: list[str], positions: np.ndarray) -> None:
        self.rows = [positions[i] for i in range(positions.shape[0])]
        self.parts = {drawn: self._split(names, positions, drawn) for drawn in (True, False)}

    @classmethod
    def build(cls, names: list[str], positions: np.ndarray) -> _SceneTemplate | None:
        try:
            template = cls(names, positions)
            samples = [
                (0.0, [0.0] * len(names), np.array([0.0, 0.0, 1.0])),
                (12.2, [0.1 * (i + 1) for i in range(len(names))], np.array([0.3, -0.2, 0.9])),
                (7.0, [-0.05 * i for i in range(len(names))], np.array([1.0, 0.2, 0.0])),
            ]
            for t, angles, n in samples:
                scene = foxglove.scene_update(t, names, positions, np.array(angles), n)
                if template.render(t, angles, n) != _encode_json(scene):
                    return None  # pragma: no cover - scene_update changed shape
            return template
        except Exception:  # pragma: no cover - names or positions scene_update rejects
            return None

    @classmethod
    def _split(cls, names, positions, drawn: bool) -> list[str]:
        n = np.array([0.0, 0.0, 1.0]) if drawn else np.array([1.0, 0.0, 0.0])
        scene = foxglove.scene_update(0.0, names, positions, np.zeros(len(names)), n)
        for deletion in scene["deletions"]:
            deletion["timestamp"] = "@@T@@"
        wheel = axis = 0
        for entity in scene["entities"]:
            entity["timestamp"] = "@@T@@"
            if entity["id"].startswith("wheel/"):
                entity["metadata"][1]["value"] = f"@@A{wheel}@@"
                wheel += 1
            elif entity["id"].startswith("axis/"):
                entity["lines"][0]["points"] = f"@@P{axis}@@"
                axis += 1
            elif entity["id"] == "icr":
                entity["metadata"] = [
                    {"key": "x", "value": "@@IX@@"},
                    {"key": "y", "value": "@@IY@@"},
                ]
                entity["spheres"][0]["pose"]["position"]["x"] = "@@X@@"
                entity["spheres"][0]["pose"]["position"]["y"] = "@@Y@@"
        return cls.MARK.split(_encode_json(scene).decode("ascii"))

    def render(self, t: float, angles: list[float], icr_n: np.ndarray) -> bytes:
        """The ``/scene`` message of ``foxglove.scene_update(t, .., angles, icr_n)``."""
        stamp = foxglove.time_stamp(t)
        icr = foxglove.icr_point(icr_n)
        values = {"T": f'{{"sec":{stamp["sec"]},"nsec":{stamp["nsec"]}}}'}
        for i, (row, a) in enumerate(zip(self.rows, angles, strict=True)):
            values[f"A{i}"] = '"' + _float_repr(float(a)) + '"'
            points = foxglove._axis_segment(row, float(a), icr, 5.0)
            values[f"P{i}"] = (
                "["
                + ",".join(
                    f'{{"x":{_float_repr(q["x"])},"y":{_float_repr(q["y"])},"z":'
                    f"{_float_repr(q['z'])}}}"
                    for q in points
                )
                + "]"
            )
        if icr is not None:
            x, y = _float_repr(icr[0]), _float_repr(icr[1])
            values.update(IX=f'"{x}"', IY=f'"{y}"', X=x, Y=y)
        parts = self.parts[icr is not None]
        text = [parts[0]]
        for k in range(1, len(parts), 2):
            text.append(values[parts[k]])
            text.append(parts[k + 1])
        return "".join(text).encode()


def _encode_json(msg) -> bytes:
    """JSON as ``logio.encode_message`` writes a finite message (compact, ASCII)."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode("ascii")


def _tf_middle(parent: str, child: str, x: float | None, y: float | None) -> str:
    """The frame ids and translation of a /tf message as JSON (``%s`` for a translation
    that changes, i.e. ``x`` None), ending where the rotation starts."""
    if x is None:
        translation = "%s"
    else:
        translation = f'{{"x":{_float_repr(float(x))},"y":{_float_repr(float(y))},"z":0.0}},'
    return (
        f'"parent_frame_id":{json.dumps(parent)},"child_frame_id":{json.dumps(child)},'
        f'"translation":{translation}"rotation":'
    )


def _jrotation(yaw: float) -> str:
    """``foxglove.yaw_quaternion(yaw)`` as JSON, closing the /tf message."""
    h = 0.5 * float(yaw)
    return f'{{"x":0.0,"y":0.0,"z":{_float_repr(math.sin(h))},"w":{_float_repr(math.cos(h))}}}}}'
