"""Turn simulation records into log messages, and validated inputs into metadata.

This is the edge between the pure core (``simulation.StepRecord``) and the MCAP log
(``logio.LogWriter``). The topic and field names are the log contract documented in
the README; other tools read logs by them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable

import numpy as np

from . import __version__, foxglove
from . import kinematics as kin
from .model import Rover, Sequence
from .simulation import StepRecord


def _xy(n: np.ndarray) -> tuple[float | None, float | None]:
    return kin.n_to_xy(n)


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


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
    }
    if rover.faults:
        d["faults"] = [
            {k: v for k, v in dataclasses.asdict(f).items() if v is not None} for f in rover.faults
        ]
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


# ---------------------------------------------------------------------------
# Messages
# ---------------------------------------------------------------------------


def _vec(a: np.ndarray) -> list:
    return a.tolist()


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

    def __call__(self, rec: StepRecord) -> None:
        w = self.write
        t, te = rec.t, rec.t_end
        for index in rec.events:
            ev = self.sequence.events[index]
            n = kin.icr_to_n(ev.icr)
            w(
                "/events",
                ev.t,
                {"t": ev.t, **_icr_fields(n), "speed": ev.speed, "mode": self.sequence.mode},
            )
        w(
            "/steering/measured",
            t,
            {"t": t, "angle": _vec(rec.measured_angle), "rate": _vec(rec.measured_rate)},
        )
        w(
            "/steering/command",
            t,
            {"t": t, "rate": _vec(rec.command_rate), "angle": _vec(rec.command_angle)},
        )
        w("/icr/target", t, {"t": t, **_icr_fields(rec.target_n)})
        w("/drive/command", t, {"t": t, "speed": _vec(rec.drive_speed)})
        w("/wheels/active", t, {"t": t, "active": rec.active.tolist()})
        w(
            "/controller/status",
            t,
            {"t": t, "saturated": rec.saturated, "infeasible": rec.infeasible},
        )
        w(
            "/steering/actual",
            te,
            {"t": te, "angle": _vec(rec.actual_angle), "rate": _vec(rec.actual_rate)},
        )
        if rec.plan is not None:
            p = rec.plan
            w(
                "/icr/plan",
                te,
                {
                    "t": te,
                    **_icr_fields(p.n),
                    "chart": p.chart,
                    "q": _vec(p.q),
                    "qdot": _vec(p.qdot),
                },
            )
        if rec.estimate is not None:
            e = rec.estimate
            w("/icr/estimate", t, {"t": t, **_icr_fields(e.n), "chart": e.chart,
                                   "q": _vec(e.q), "qdot": _vec(e.qdot),
                                   "cov": _vec(rec.estimate_cov)})
        for wheel, reason in rec.detections:
            w("/faults", t, {"t": t, "wheel": self.names[wheel], "reason": reason})
        w("/sync", te, {"t": te, "n": kin.canonical_n(rec.fit_n).tolist(), "rmse": rec.rmse})
        w(
            "/contact/forces",
            te,
            {"t": te, "lateral": _vec(rec.lateral), "longitudinal": _vec(rec.longitudinal)},
        )
        vx, vy, wz = rec.twist.tolist()
        w("/rover/twist", te, {"t": te, "vx": vx, "vy": vy, "wz": wz})
        x, y, yaw = rec.pose.tolist()
        w("/rover/pose", te, {"t": te, "x": x, "y": y, "yaw": yaw})
        for produce in self.extra:
            produce(rec, w)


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

    def register(self, writer) -> None:
        foxglove.register_topics(writer)

    def __call__(self, rec: StepRecord, write) -> None:
        te = rec.t_end
        pose = rec.pose.tolist()
        for tf in foxglove.frame_transforms(te, pose, self.names, self.positions, rec.actual_angle):
            write(foxglove.TF_TOPIC, te, tf)
        self.path.add(te, *pose)
        if te + 1e-9 >= self.next_scene_t:
            self.next_scene_t = te + self.period
            write(
                foxglove.SCENE_TOPIC,
                te,
                foxglove.scene_update(te, self.names, self.positions, rec.actual_angle, rec.fit_n),
            )
            write(foxglove.PATH_TOPIC, te, self.path.message(te))
