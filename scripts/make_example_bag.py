"""Write the shipped example ROS 2 bag: a recording as a real rover would make it.

Usage::

    python scripts/make_example_bag.py [OUT_DIR]

The bag is a rosbag2 directory (MCAP storage, zstd chunks) with
``sensor_msgs/msg/JointState`` on ``/joint_states`` from the ExoMars breadboard
(``configs/exomars.yaml``), written with the ``rosbags`` library alone, as
``ros2 bag record -s mcap /joint_states`` on the robot would: 50 Hz with timing jitter,
wall-clock header stamps, the joints in the driver's own order with the drive joints
among them, encoder noise, and one wheel (``RR``) mounted the other way round so that
it reads its angle ± pi.

The rover steers from straight ahead to a point turn about (0.8, 0) m, to an
Ackermann turn about (0, 1.2) m and back to straight. The wheels do not move in step:
each drives its own angle to the new target at its own top speed (0.10 to 0.15 rad/s,
within the breadboard's 0.16 rad/s, with its 0.0302 rad/s² acceleration), as
unsynchronized wheel controllers do, so ``icrsync analyze`` has something to find.
The same seed gives the same bag. ``icrsync analyze`` of it is the README's example.
"""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "icrsync_cli" / "examples" / "breadboard_bag"
SEED = 2026
RATE_HZ = 50.0
DURATION_S = 60.0
EPOCH_NS = 1_765_800_000 * 10**9  # a wall clock: 2025-12-15
NOISE_RAD = math.radians(0.05)  # encoder noise, 1 sigma
WHEELS = ("FL", "FR", "CL", "CR", "RL", "RR")
POSITIONS = np.array(
    [[0.68, 0.6], [0.68, -0.6], [0.0, 0.6], [0.0, -0.6], [-0.68, 0.6], [-0.68, -0.6]]
)
TOP_RATE = np.array([0.15, 0.12, 0.14, 0.10, 0.13, 0.11])  # rad/s, per wheel
MAX_ACCEL = 0.0302  # rad/s^2
FLIPPED = "RR"


def axis_angle(icr: tuple[float, float]) -> np.ndarray:
    """Angles (-pi/2, pi/2] whose axes meet at a finite ICR, or 0 at infinity (None)."""
    if icr is None:
        return np.zeros(len(WHEELS))
    x, y = icr
    s = np.arctan2(POSITIONS[:, 0] - x, y - POSITIONS[:, 1])
    return s - math.pi * np.ceil(s / math.pi - 0.5)


def targets(t: float) -> np.ndarray:
    """The commanded angles at time t: point turn, then Ackermann turn, then straight."""
    if t < 2.0:
        return axis_angle(None)
    if t < 22.0:
        return axis_angle((0.8, 0.0))
    if t < 42.0:
        return axis_angle((0.0, 1.2))
    return axis_angle(None)


def main(out: Path) -> Path:
    rng = np.random.default_rng(SEED)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    names = [f"{w}_steering_joint" for w in WHEELS] + [f"{w}_drive_joint" for w in WHEELS]
    order = rng.permutation(len(names))  # the driver's order, fixed
    period = 1.0 / RATE_HZ
    angle = np.zeros(len(WHEELS))
    rate = np.zeros(len(WHEELS))
    drive = np.zeros(len(WHEELS))
    if out.exists():
        shutil.rmtree(out)
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    flip = np.array([w == FLIPPED for w in WHEELS]) * math.pi
    with writer:
        conn = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        t = 0.0
        while t < DURATION_S:
            dt = period * (1.0 + 0.3 * rng.uniform(-1.0, 1.0))
            t += dt
            # Each wheel on its own: full speed, braking in time to stop on its target.
            error = targets(t) - angle
            wanted = np.sign(error) * np.minimum(TOP_RATE, np.sqrt(MAX_ACCEL * np.abs(error)))
            rate = rate + np.clip(wanted - rate, -MAX_ACCEL * dt, MAX_ACCEL * dt)
            angle = angle + rate * dt
            drive += 0.1 * dt / 0.15  # 0.1 m/s on a 0.15 m wheel
            reading = angle + flip + NOISE_RAD * rng.standard_normal(len(WHEELS))
            reading = np.angle(np.exp(1j * reading))  # an encoder reads (-pi, pi]
            position = np.concatenate([reading, drive])
            velocity = np.concatenate([rate, np.full(len(WHEELS), 0.1 / 0.15)])
            ns = EPOCH_NS + round(t * 1e9)
            sec, nsec = divmod(ns, 10**9)
            msg = JointState(
                header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""),
                name=[names[i] for i in order],
                position=position[order],
                velocity=velocity[order],
                effort=np.array([], dtype=np.float64),
            )
            # The bag time is when the recorder got the message: a little later.
            received = ns + int(rng.uniform(0.2e6, 2e6))
            writer.write(conn, received, ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    return out


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_OUT
    written = main(target)
    size = sum(p.stat().st_size for p in written.iterdir())
    print(f"{written}: {size / 1024:.0f} KiB")
