"""Write the analysis of a recorded bag as an icrsync-contract log.

The same topics and fields as a simulated run's log, as far as a recording has them:
``/steering/measured`` (the resampled angles and rates), ``/sync`` (the fitted ICR and
the RMSE), ``/tf`` and ``/scene`` (Foxglove's 3-D view, from ``foxglove``). So
``icrsync plot`` and Foxglove show a real robot as they show a simulated one.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .. import __version__
from ..core import kinematics as kin
from ..core.analysis import Analysis
from ..core.model import Rover
from . import foxglove
from .logio import LogWriter
from .recording import rover_to_dict


def analysis_metadata(
    rover: Rover, bag: str, topic: str, joints: tuple[str, ...], start_ns: int, rate_hz: float
) -> dict[str, str]:
    """The ``icrsync.run`` record of an analysis log: string values, no host or time.

    ``source`` is ``analyze``; there is no controller, seed or sequence. ``wheels`` and
    ``rover`` are as in a run's log; ``joints`` maps each wheel to its bag joint and
    ``start_time_ns`` is the bag time of the log's ``t = 0``.
    """
    return {
        "version": __version__,
        "source": "analyze",
        "bag": bag,
        "topic": topic,
        "joints": json.dumps(dict(zip(rover.wheel_names, joints, strict=True))),
        "start_time_ns": str(int(start_ns)),
        "rate_hz": repr(float(rate_hz)),
        "wheels": json.dumps(list(rover.wheel_names)),
        "rover": json.dumps(rover_to_dict(rover), sort_keys=True),
    }


def write_analysis_log(
    path: Path,
    analysis: Analysis,
    rover: Rover,
    metadata: dict[str, str],
    attachments: tuple[tuple[str, bytes], ...] = (),
    scene_hz: float = 1.0,
) -> None:
    """Write ``analysis`` to ``path`` (via ``path.part``; nothing is left on error).

    Parameters
    ----------
    path : Path
        The MCAP log.
    analysis : Analysis
        Grid times in s from the bag's first message.
    rover : Rover
        Wheel names and positions of the frames and the scene.
    metadata : dict
        The ``icrsync.run`` record (:func:`analysis_metadata`).
    attachments : tuple of (str, bytes)
        Input files to embed (the rover file).
    scene_hz : float
        Rate of ``/scene``, Hz; 0 writes none.
    """
    names = list(rover.wheel_names)
    positions = rover.positions
    period = 1.0 / scene_hz if scene_hz > 0 else math.inf
    next_scene = 0.0
    origin = np.zeros(3)  # no odometry in a joint-state bag: base_link stays at odom
    with LogWriter(path, metadata, attachments=attachments, keep_on_error=False) as log:
        foxglove.register_topics(log)
        for k, t in enumerate(analysis.t.tolist()):
            angle = analysis.angle[k]
            log.write("/steering/measured", t, {"t": t, "angle": angle, "rate": analysis.rate[k]})
            if not np.isfinite(angle).all():
                continue
            for tf in foxglove.frame_transforms(t, origin, names, positions, angle):
                log.write(foxglove.TF_TOPIC, t, tf)
            if not analysis.fitted[k]:
                continue
            n = analysis.n[k]
            log.write("/sync", t, {"t": t, "n": kin.canonical_n(n), "rmse": analysis.rmse[k]})
            if t + 1e-9 >= next_scene:
                next_scene = t + period
                scene = foxglove.scene_update(t, names, positions, angle, n)
                log.write(foxglove.SCENE_TOPIC, t, scene)
