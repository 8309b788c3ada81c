"""Build ROS 2 bags for the tests with the rosbags library's own writer.

Nothing here uses icrsync code: the bags stand for recordings made by other tools.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
JOINT_STATE = "sensor_msgs/msg/JointState"


def _stamp(ns: int):
    Time = TYPESTORE.types["builtin_interfaces/msg/Time"]
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def joint_state(ns: int, names, position=(), velocity=(), stamp_ns: int | None = None):
    """A serialized sensor_msgs/msg/JointState."""
    Header = TYPESTORE.types["std_msgs/msg/Header"]
    JointState = TYPESTORE.types[JOINT_STATE]
    msg = JointState(
        header=Header(stamp=_stamp(ns if stamp_ns is None else stamp_ns), frame_id=""),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.array([], dtype=np.float64),
    )
    return TYPESTORE.serialize_cdr(msg, JOINT_STATE)


def write_bag(path: Path, topics: dict[str, tuple[str, list[tuple[int, bytes]]]], storage="mcap"):
    """A rosbag2 directory: ``topics`` maps topic -> (msgtype, [(ns, cdr bytes)])."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {
            topic: writer.add_connection(topic, msgtype, typestore=TYPESTORE)
            for topic, (msgtype, _) in topics.items()
        }
        messages = [(ns, topic, data) for topic, (_, msgs) in topics.items() for ns, data in msgs]
        for ns, topic, data in sorted(messages, key=lambda m: m[0]):
            writer.write(conns[topic], ns, data)
    return path


def axis_angles(positions: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Steering angles whose axes meet at the homogeneous ICR ``n``, in (-pi/2, pi/2].

    A wheel at w rolls perpendicular to the line from the ICR to it:
    ``s = atan2(w_x n_z - n_x, n_y - w_y n_z)`` modulo pi.
    """
    nx, ny, nz = n
    s = np.arctan2(positions[:, 0] * nz - nx, ny - positions[:, 1] * nz)
    return s - math.pi * np.ceil(s / math.pi - 0.5)


def independent_fit(positions: np.ndarray, angles: np.ndarray, n0: np.ndarray):
    """ICR and RMSE by scipy's least squares over homogeneous 3-vectors (not icrsync's fit).

    Returns the unit ICR with ``n_z >= 0`` and ``sqrt(mean(wrap(s(n) - s)^2))``, rad.
    """
    from scipy.optimize import least_squares

    def folded(n):
        d = axis_angles(positions, n) - angles
        return d - math.pi * np.round(d / math.pi)

    def residual(n):
        return np.append(folded(n), np.dot(n, n) - 1.0)

    def jacobian(n):
        # s = atan2(a, b), a = w_x n_z - n_x, b = n_y - w_y n_z; the fold has slope 1.
        nx, ny, nz = n
        a = positions[:, 0] * nz - nx
        b = ny - positions[:, 1] * nz
        r2 = a * a + b * b
        rows = np.stack([-b, -a, b * positions[:, 0] + a * positions[:, 1]], axis=1)
        return np.vstack([rows / r2[:, None], 2.0 * n])

    best = None
    for start in (n0, np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])):
        # MINPACK's Levenberg-Marquardt: the same minimum as the default trust region
        # (to 1e-16 in RMSE), at a fraction of its Python overhead on 7 residuals.
        sol = least_squares(
            residual, start, jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15
        )
        r = folded(sol.x)
        if best is None or r @ r < best[1]:
            best = (sol.x, float(r @ r))
    n = best[0] / np.linalg.norm(best[0])
    n = n if n[2] >= 0 else -n
    return n, math.sqrt(best[1] / angles.size)
