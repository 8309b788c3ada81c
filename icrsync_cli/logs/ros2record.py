"""Write a simulated run as a ROS 2 bag (``--format ros2``): rosbag2, MCAP storage, CDR.

ROS tools (``ros2 bag play``, rviz, PlotJuggler, Foxglove) then read a run as typed
messages. The ``rosbags`` library writes the bag and encodes every message
(``pip install 'icrsync[ros2]'``); each period gives, at the end of the period unless
noted:

* ``/joint_states`` (``sensor_msgs/msg/JointState``): ``<wheel>_steering_joint``
  positions (the true angles) and velocities, then ``<wheel>_drive_joint`` velocities
  (the commanded ground speed, m/s: the rover file has no wheel radius) with NaN
  positions;
* ``/steering/command`` (``std_msgs/msg/Float64MultiArray``, at the start of the
  period): the commanded steering rates in wheel order, the layout ``ros2_control``'s
  forward command controllers take;
* ``/tf`` (``tf2_msgs/msg/TFMessage``): ``odom`` → ``base_link`` and ``base_link`` →
  ``wheel_<name>``, the frames of the Foxglove ``/tf``;
* ``/odom`` (``nav_msgs/msg/Odometry``): the contact model's pose and body twist;
* ``/icr/n`` (``geometry_msgs/msg/Vector3Stamped``, ``base_link``): the unit
  homogeneous ICR fitted to the true angles, defined at infinity too;
* ``/icr`` (``geometry_msgs/msg/PointStamped``, ``base_link``): that ICR while finite.

Bag time and header stamps are the simulated time. The bag is written in
``<out>.part/`` and moved to ``out`` when finished, also when the run stops early.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..core import kinematics as kin
from ..core.model import Rover
from ..core.simulation import StepRecord
from . import foxglove
from .ros2bag import ROS_DISTRO, BagError

JOINT_STATES = "/joint_states"
TOPICS = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    "/steering/command": "std_msgs/msg/Float64MultiArray",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/odom": "nav_msgs/msg/Odometry",
    "/icr/n": "geometry_msgs/msg/Vector3Stamped",
    "/icr": "geometry_msgs/msg/PointStamped",
}
#: ``metadata.yaml`` ``custom_data`` key holding the run's ``icrsync.run`` record (JSON).
CUSTOM_DATA_KEY = "icrsync.run"


def steering_joint(wheel: str) -> str:
    """Joint name of a wheel's steering: ``<wheel>_steering_joint``."""
    return f"{wheel}_steering_joint"


def drive_joint(wheel: str) -> str:
    """Joint name of a wheel's drive: ``<wheel>_drive_joint``."""
    return f"{wheel}_drive_joint"


def _rosbags():
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError:  # pragma: no cover - the extra is in the test extras
        raise BagError("--format ros2 needs the ros2 extra: pip install 'icrsync[ros2]'") from None
    return Writer, StoragePlugin.MCAP, get_typestore(getattr(Stores, ROS_DISTRO))


#: Largest ``metadata.yaml`` read to tell an earlier run's bag from a recording, bytes.
MAX_METADATA_BYTES = 1 << 20


def check_bag_output(path: Path) -> None:
    """Refuse an output path that is something other than a bag of an earlier run.

    A bag that icrsync wrote (a directory with ``metadata.yaml`` and storage files
    only, whose ``custom_data`` holds the ``icrsync.run`` record) is replaced. Any
    other existing file or directory is left alone, a rosbag2 recording above all:
    ``ros2 bag record`` too refuses an existing output folder.

    Raises
    ------
    OSError
        ``EEXIST``, naming the path.
    """
    if not (path.exists() or path.is_symlink()):
        return
    if path.is_dir() and not path.is_symlink():
        names = {p.name for p in path.iterdir()}
        if "metadata.yaml" in names and all(
            n == "metadata.yaml" or n.endswith((".mcap", ".db3")) for n in names
        ):
            if _written_by_icrsync(path / "metadata.yaml"):
                return
            raise OSError(
                errno.EEXIST,
                "is a rosbag2 directory that icrsync did not write (a recording?); "
                "choose another --out",
                str(path),
            )
    raise OSError(
        errno.EEXIST, "exists and is not a rosbag2 directory; choose another --out", str(path)
    )


def _written_by_icrsync(metadata: Path) -> bool:
    """Whether a bag's ``metadata.yaml`` holds the ``icrsync.run`` custom data."""
    import yaml  # the log layer's reader of rosbag2 metadata

    try:
        if not metadata.is_file() or metadata.stat().st_size > MAX_METADATA_BYTES:
            return False
        info = yaml.safe_load(metadata.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    info = info.get("rosbag2_bagfile_information") if isinstance(info, dict) else None
    custom = info.get("custom_data") if isinstance(info, dict) else None
    return isinstance(custom, dict) and isinstance(custom.get(CUSTOM_DATA_KEY), str)


class Ros2BagWriter:
    """A run's sink that writes a rosbag2 directory; use as a context manager.

    Parameters
    ----------
    path : Path
        The bag directory. An earlier bag there is replaced once this one is finished
        (see :func:`check_bag_output`).
    rover : Rover
        Wheel names and positions (frames and joint names).
    metadata : dict of str to str
        The run's ``icrsync.run`` record, kept in ``metadata.yaml``'s ``custom_data``.
    """

    def __init__(self, path: Path, rover: Rover, metadata: dict[str, str]) -> None:
        Writer, mcap, self._ts = _rosbags()
        self.path = Path(path)
        check_bag_output(self.path)
        self.part = self.path.with_name(self.path.name + ".part")
        shutil.rmtree(self.part, ignore_errors=True)  # left by a killed run
        self.part.mkdir(parents=True)
        self._writer = Writer(self.part / self.path.name, version=9, storage_plugin=mcap)
        self._writer.set_custom_data(CUSTOM_DATA_KEY, json.dumps(metadata, sort_keys=True))
        self._writer.open()
        self._conns = {
            topic: self._writer.add_connection(topic, msgtype, typestore=self._ts)
            for topic, msgtype in TOPICS.items()
        }
        self.names = list(rover.wheel_names)
        self.positions = rover.positions
        self._joint_names = [steering_joint(w) for w in self.names] + [
            drive_joint(w) for w in self.names
        ]
        self._nan = np.full(len(self.names), np.nan)
        self._closed = False

    # ------------------------------------------------------------------ messages

    def _msg(self, typename: str) -> Callable:
        return self._ts.types[typename]

    def _header(self, t: float, frame: str):
        stamp = foxglove.time_stamp(t)
        Time = self._msg("builtin_interfaces/msg/Time")
        Header = self._msg("std_msgs/msg/Header")
        return Header(stamp=Time(sec=stamp["sec"], nanosec=stamp["nsec"]), frame_id=frame)

    def _write(self, topic: str, t: float, msg) -> None:
        data = self._ts.serialize_cdr(msg, TOPICS[topic])
        self._writer.write(self._conns[topic], round(t * 1e9), data)

    def _vector(self, x: float, y: float, z: float):
        return self._msg("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))

    def _quaternion(self, q: dict):
        return self._msg("geometry_msgs/msg/Quaternion")(x=q["x"], y=q["y"], z=q["z"], w=q["w"])

    def __call__(self, rec: StepRecord) -> None:
        """Write one period's messages."""
        t, te = rec.t, rec.t_end
        self._write(JOINT_STATES, te, self._joint_state(rec))
        Dim = self._msg("std_msgs/msg/MultiArrayDimension")
        Layout = self._msg("std_msgs/msg/MultiArrayLayout")
        N = len(self.names)
        command = self._msg("std_msgs/msg/Float64MultiArray")(
            layout=Layout(dim=[Dim(label="wheels", size=N, stride=N)], data_offset=0),
            data=np.asarray(rec.command_rate, dtype=np.float64),
        )
        self._write("/steering/command", t, command)
        self._write("/tf", te, self._tf(rec))
        self._write("/odom", te, self._odom(rec))
        n = kin.canonical_n(rec.fit_n)
        header = self._header(te, foxglove.BASE_FRAME)
        Vector3Stamped = self._msg("geometry_msgs/msg/Vector3Stamped")
        self._write("/icr/n", te, Vector3Stamped(header=header, vector=self._vector(*n)))
        x, y = kin.n_to_xy(n)
        if x is not None and math.isfinite(x) and math.isfinite(y):
            Point = self._msg("geometry_msgs/msg/Point")
            PointStamped = self._msg("geometry_msgs/msg/PointStamped")
            self._write("/icr", te, PointStamped(header=header, point=Point(x=x, y=y, z=0.0)))

    def _joint_state(self, rec: StepRecord):
        JointState = self._msg("sensor_msgs/msg/JointState")
        return JointState(
            header=self._header(rec.t_end, foxglove.BASE_FRAME),
            name=self._joint_names,
            position=np.concatenate([rec.actual_angle, self._nan]),
            velocity=np.concatenate([rec.actual_rate, rec.drive_speed]),
            effort=np.array([], dtype=np.float64),
        )

    def _tf(self, rec: StepRecord):
        Transform = self._msg("geometry_msgs/msg/Transform")
        TransformStamped = self._msg("geometry_msgs/msg/TransformStamped")
        out = []
        for tf in foxglove.frame_transforms(
            rec.t_end, rec.pose, self.names, self.positions, rec.actual_angle
        ):
            p = tf["translation"]
            out.append(
                TransformStamped(
                    header=self._header(rec.t_end, tf["parent_frame_id"]),
                    child_frame_id=tf["child_frame_id"],
                    transform=Transform(
                        translation=self._vector(p["x"], p["y"], p["z"]),
                        rotation=self._quaternion(tf["rotation"]),
                    ),
                )
            )
        return self._msg("tf2_msgs/msg/TFMessage")(transforms=out)

    def _odom(self, rec: StepRecord):
        x, y, yaw = rec.pose.tolist()
        vx, vy, wz = rec.twist.tolist()
        Pose = self._msg("geometry_msgs/msg/Pose")
        Twist = self._msg("geometry_msgs/msg/Twist")
        Point = self._msg("geometry_msgs/msg/Point")
        zeros = np.zeros(36)  # covariance unknown
        return self._msg("nav_msgs/msg/Odometry")(
            header=self._header(rec.t_end, foxglove.ODOM_FRAME),
            child_frame_id=foxglove.BASE_FRAME,
            pose=self._msg("geometry_msgs/msg/PoseWithCovariance")(
                pose=Pose(
                    position=Point(x=x, y=y, z=0.0),
                    orientation=self._quaternion(foxglove.yaw_quaternion(yaw)),
                ),
                covariance=zeros,
            ),
            twist=self._msg("geometry_msgs/msg/TwistWithCovariance")(
                twist=Twist(linear=self._vector(vx, vy, 0.0), angular=self._vector(0, 0, wz)),
                covariance=zeros,
            ),
        )

    # ------------------------------------------------------------------ finishing

    def discard(self) -> None:
        """Close the bag and delete it; ``path`` is left as it was. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()
        shutil.rmtree(self.part, ignore_errors=True)

    def close(self) -> None:
        """Finish the bag (``metadata.yaml``) and move it to ``path``. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()
        finished = self.part / self.path.name
        if self.path.exists():
            os.replace(self.path, self.part / "replaced")
        os.replace(finished, self.path)
        shutil.rmtree(self.part, ignore_errors=True)

    def __enter__(self) -> Ros2BagWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        # As the MCAP log: every completed period is kept, also on errors and signals.
        self.close()
        return False
