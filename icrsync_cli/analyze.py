"""Analyse a recorded ROS 2 bag end to end: bag → joint samples → analysis → log + summary.

The ``icrsync analyze`` counterpart of ``experiment``: the CLI parses and prints, this
module wires the bag reader (``logs.ros2bag``), the pure analysis (``core.analysis``)
and the log writer (``logs.analysis_log``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .core.analysis import AnalysisError, analyse, analysis_summary
from .core.model import Rover
from .logs.ros2bag import DEFAULT_TOPIC, BagError, load_bag


@dataclass(frozen=True)
class AnalyzeRequest:
    """Everything that determines an analysis.

    Attributes
    ----------
    bag : Path
        A rosbag2 directory or a bare ``.mcap``.
    rover : Rover
        Validated rover: wheel names, positions and steering limits.
    topic : str
        The ``sensor_msgs/msg/JointState`` topic.
    joints : dict of str to str
        Explicit wheel → joint names (``--joint``); other wheels map by default rules.
    rate_hz : float
        Resampling rate, Hz.
    out : Path or None
        The icrsync log to write; None writes none.
    attachments : tuple of (str, bytes)
        Input files to embed in the log.
    scene_hz : float
        Rate of the log's ``/scene``, Hz.
    """

    bag: Path
    rover: Rover
    topic: str = DEFAULT_TOPIC
    joints: dict = field(default_factory=dict)
    rate_hz: float = 20.0
    out: Path | None = None
    attachments: tuple[tuple[str, bytes], ...] = ()
    scene_hz: float = 1.0


def bag_name(bag: Path) -> str:
    """A bag's name: the directory's, or the ``.mcap`` file's without the suffix."""
    bag = Path(bag)
    return bag.stem if bag.suffix in (".mcap", ".db3") else bag.name


def default_analysis_path(bag: Path, directory: Path = Path("runs")) -> Path:
    """``runs/<bag name>_analysis.mcap``."""
    return directory / f"{bag_name(bag)}_analysis.mcap"


def run_analysis(request: AnalyzeRequest) -> dict:
    """Analyse ``request.bag`` and write its log; return the summary.

    The whole bag is read and analysed before the log is opened, so a bad bag leaves
    no output.

    Raises
    ------
    BagError
        An unreadable bag, a missing or wrong topic, unmapped wheels, or samples
        with nothing to analyse; one line naming the bag.
    """
    rover = request.rover
    samples, joints, start_ns = load_bag(
        request.bag, rover.wheel_names, request.topic, request.joints
    )
    try:
        analysis = analyse(samples, rover.positions, request.rate_hz)
        summary = analysis_summary(analysis, rover.steering)
    except AnalysisError as err:
        raise BagError(f"{request.bag}: {request.topic}: {err}") from None
    summary.update(
        bag=str(request.bag),
        topic=request.topic,
        joints=dict(zip(rover.wheel_names, joints, strict=True)),
        start_time_ns=start_ns,
        messages=int(samples.t.size),
    )
    if request.out is not None:
        from .logs.analysis_log import analysis_metadata, write_analysis_log

        meta = analysis_metadata(
            rover, bag_name(request.bag), request.topic, joints, start_ns, request.rate_hz
        )
        write_analysis_log(
            request.out, analysis, rover, meta, request.attachments, request.scene_hz
        )
    return summary
