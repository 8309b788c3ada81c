"""Read steering joint states from ROS 2 bags (an edge module: rosbags in, arrays out).

A bag is a rosbag2 directory (``metadata.yaml`` with ``.mcap`` or ``.db3`` storage) or a
bare ``.mcap`` file of CDR-encoded ROS 2 messages. The ``rosbags`` library
(``pip install 'icrsync[ros2]'``) does every read and the CDR decoding; this module
picks the ``sensor_msgs/msg/JointState`` messages of one topic, maps the rover's wheels
to joint names and returns ``core.analysis.JointSamples``.

Every failure is a :class:`BagError` whose text is one line that starts with the bag's
path: a bag is untrusted input.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.analysis import JointSamples

JOINT_STATE = "sensor_msgs/msg/JointState"
DEFAULT_TOPIC = "/joint_states"
#: Default joint names of a wheel, after the wheel name itself, in order of preference.
JOINT_SUFFIXES = ("_steering_joint", "_steer_joint")
#: The type store for bags that carry no message definitions (older sqlite3 bags).
ROS_DISTRO = "ROS2_JAZZY"


class BagError(Exception):
    """A bag that cannot be read or analysed; the message is one line naming the bag."""


@dataclass(frozen=True)
class JointMessages:
    """The JointState messages of one topic, as recorded.

    Attributes
    ----------
    stamp_ns : tuple of int
        Each message's time, ns: its ``header.stamp``, or its bag time when some
        message has a zero stamp.
    names : tuple of tuple of str
        Each message's joint names, in the message's own order.
    position, velocity : tuple of ndarray
        Each message's arrays; an array whose length differs from ``names`` carries
        no values (ROS leaves unreported fields empty).
    joints : tuple of str
        Every joint name of the topic, in order of first appearance.
    """

    stamp_ns: tuple[int, ...]
    names: tuple[tuple[str, ...], ...]
    position: tuple[np.ndarray, ...]
    velocity: tuple[np.ndarray, ...]
    joints: tuple[str, ...]


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:  # pragma: no cover - the extra is in the test extras
        raise BagError(
            "reading ROS 2 bags needs the ros2 extra: pip install 'icrsync[ros2]'"
        ) from None
    return AnyReader, get_typestore(getattr(Stores, ROS_DISTRO))


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def read_joint_messages(path: str | os.PathLike[str], topic: str = DEFAULT_TOPIC) -> JointMessages:
    """Every ``sensor_msgs/msg/JointState`` message of ``topic`` in a bag.

    Raises
    ------
    BagError
        No such path, not a bag, a truncated or corrupt file, no such topic, a topic
        of another type, or no messages on it.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    AnyReader, typestore = _rosbags()
    # rosbags raises its own errors, OSError, and for damaged files also struct,
    # index and decoding errors from deep inside; every one means a bad bag.
    try:
        with AnyReader([path], default_typestore=typestore) as reader:
            connections = _joint_connections(path, reader, topic)
            collected = _collect(reader, connections)
    except BagError:
        raise
    except Exception as err:
        raise BagError(f"{path}: not a readable ROS 2 bag: {_one_line(err)}") from None
    if not collected.stamp_ns:
        raise BagError(f"{path}: topic {topic} has no messages (an empty bag?)")
    return collected


def _joint_connections(path: Path, reader, topic: str) -> list:
    connections = [c for c in reader.connections if c.topic == topic]
    if not connections:
        found = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
        listing = ", ".join(found) if found else "none (an empty bag?)"
        raise BagError(f"{path}: no topic {topic}; the bag's topics: {listing}")
    wrong = sorted({c.msgtype for c in connections if c.msgtype != JOINT_STATE})
    if wrong:
        raise BagError(f"{path}: topic {topic} is {', '.join(wrong)}, expected {JOINT_STATE}")
    return connections


def _collect(reader, connections: list) -> JointMessages:
    stamps, bag_times, names, positions, velocities = [], [], [], [], []
    joints: dict[str, None] = {}
    for connection, bag_time, raw in reader.messages(connections=connections):
        msg = reader.deserialize(raw, connection.msgtype)
        stamp = msg.header.stamp
        stamps.append(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec))
        bag_times.append(int(bag_time))
        row = tuple(str(n) for n in msg.name)
        joints.update(dict.fromkeys(row))
        names.append(row)
        positions.append(np.asarray(msg.position, dtype=float))
        velocities.append(np.asarray(msg.velocity, dtype=float))
    # Drivers that leave header.stamp at zero are common; their bag time is then
    # the best time there is.
    use_stamps = bool(stamps) and all(s != 0 for s in stamps)
    return JointMessages(
        stamp_ns=tuple(stamps if use_stamps else bag_times),
        names=tuple(names),
        position=tuple(positions),
        velocity=tuple(velocities),
        joints=tuple(joints),
    )


def parse_joint_options(values: Iterable[str]) -> dict[str, str]:
    """``--joint WHEEL=JOINT_NAME`` values as a mapping.

    Raises
    ------
    ValueError
        A value without ``=``, an empty side, or a wheel given twice.
    """
    out: dict[str, str] = {}
    for value in values:
        wheel, sep, joint = value.partition("=")
        wheel, joint = wheel.strip(), joint.strip()
        if not sep or not wheel or not joint:
            raise ValueError(f"--joint {value!r}: expected WHEEL=JOINT_NAME")
        if wheel in out:
            raise ValueError(f"--joint {wheel}=...: given twice")
        out[wheel] = joint
    return out


def default_joint_names(wheel: str) -> tuple[str, ...]:
    """The joint names a wheel maps to by default, in order of preference."""
    return (wheel, *(wheel + suffix for suffix in JOINT_SUFFIXES))


def map_wheels(
    source: str, wheels: Sequence[str], joints: Sequence[str], explicit: Mapping[str, str]
) -> tuple[str, ...]:
    """The joint of every wheel, in wheel order.

    A wheel named in ``explicit`` takes that joint; any other takes the first of
    :func:`default_joint_names` that the bag has, compared case-insensitively.

    Raises
    ------
    BagError
        An explicit wheel the rover lacks or joint the bag lacks, an unmapped wheel,
        two joints equally good for one wheel, or two wheels on one joint; the text
        lists the bag's joints.
    """
    listing = ", ".join(joints) if joints else "none"
    unknown = [w for w in explicit if w not in wheels]
    if unknown:
        raise BagError(
            f"--joint {unknown[0]}=...: the rover has no wheel {unknown[0]}; "
            f"its wheels: {', '.join(wheels)}"
        )
    by_lower: dict[str, list[str]] = {}
    for j in joints:
        by_lower.setdefault(j.lower(), []).append(j)
    mapped = []
    for wheel in wheels:
        if wheel in explicit:
            joint = explicit[wheel]
            if joint not in joints:
                raise BagError(f"{source}: --joint {wheel}={joint}: no such joint; {listing}")
            mapped.append(joint)
            continue
        mapped.append(_default_joint(source, wheel, by_lower, listing))
    seen: dict[str, str] = {}
    for wheel, joint in zip(wheels, mapped, strict=True):
        if joint in seen:
            raise BagError(f"{source}: wheels {seen[joint]} and {wheel} both map to joint {joint}")
        seen[joint] = wheel
    return tuple(mapped)


def _default_joint(source: str, wheel: str, by_lower: dict[str, list[str]], listing: str) -> str:
    for name in default_joint_names(wheel):
        found = by_lower.get(name.lower(), [])
        if len(found) == 1:
            return found[0]
        if len(found) > 1:
            raise BagError(
                f"{source}: wheel {wheel} matches joints {', '.join(found)}; "
                f"choose one with --joint {wheel}=NAME"
            )
    tried = ", ".join(default_joint_names(wheel))
    raise BagError(
        f"{source}: no joint for wheel {wheel} (looked for {tried}, any case; "
        f"map it with --joint {wheel}=NAME); the bag's joints: {listing}"
    )


def joint_samples(messages: JointMessages, joints: Sequence[str]) -> tuple[JointSamples, int]:
    """The samples of the mapped ``joints``, sorted by time, relative to the first.

    A message that lacks a joint, or whose position for it is missing or not finite,
    gives that joint no sample there (a gap); velocities likewise.

    Returns
    -------
    samples : JointSamples
        Times in s from the first message; columns in ``joints`` order.
    start_ns : int
        The first message's time, ns.
    """
    order = np.argsort(np.asarray(messages.stamp_ns, dtype=np.int64), kind="stable")
    stamps = np.asarray(messages.stamp_ns, dtype=np.int64)[order]
    column = {j: i for i, j in enumerate(joints)}
    M, N = order.size, len(joints)
    position = np.full((M, N), np.nan)
    velocity = np.full((M, N), np.nan)
    for row, k in enumerate(order.tolist()):
        names = messages.names[k]
        pos, vel = messages.position[k], messages.velocity[k]
        has_pos, has_vel = pos.shape == (len(names),), vel.shape == (len(names),)
        for i, name in enumerate(names):
            j = column.get(name)
            if j is None:
                continue
            if has_pos:
                position[row, j] = pos[i]
            if has_vel:
                velocity[row, j] = vel[i]
    position[~np.isfinite(position)] = np.nan
    velocity[~np.isfinite(velocity)] = np.nan
    start = int(stamps[0])
    t = (stamps - start).astype(float) * 1e-9
    return JointSamples(t=t, position=position, velocity=velocity), start


def load_bag(
    path: str | os.PathLike[str],
    wheels: Sequence[str],
    topic: str = DEFAULT_TOPIC,
    explicit: Mapping[str, str] | None = None,
) -> tuple[JointSamples, tuple[str, ...], int]:
    """Read a bag's steering samples for the rover's wheels.

    Returns
    -------
    samples : JointSamples
        Columns in ``wheels`` order.
    joints : tuple of str
        The joint of each wheel.
    start_ns : int
        Time of the first message, ns.

    Raises
    ------
    BagError
        See :func:`read_joint_messages` and :func:`map_wheels`; also when no mapped
        joint ever has a position.
    """
    messages = read_joint_messages(path, topic)
    joints = map_wheels(str(path), wheels, messages.joints, explicit or {})
    samples, start = joint_samples(messages, joints)
    if not np.isfinite(samples.position).any():
        raise BagError(f"{path}: no message on {topic} has a position for the mapped joints")
    return samples, joints, start
