"""Run one experiment end to end: validated inputs → simulation → MCAP log + summary.

Shared by ``icrsync run``, ``compare``, ``rerun`` and ``sweep``. The CLI parses and
prints; this module wires the pure core to the log writer.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from .core.model import Rover, Sequence, period_count
from .core.registry import make_controller
from .core.simulation import RunResult, simulate
from .logs.recording import FoxgloveChannels, MessageRecorder, run_metadata


class NonFiniteError(RuntimeError):
    """A period produced a non-finite value; the message names the time and quantity."""


class LogBudgetError(ValueError):
    """A run's log would be larger than allowed; refused before the run starts."""


DEFAULT_MAX_LOG_BYTES = 2 * 1000**3
"""Largest estimated log a run may write, bytes (``--max-log-bytes`` raises it)."""


def check_log_budget(request: RunRequest, max_log_bytes: int | None = DEFAULT_MAX_LOG_BYTES) -> int:
    """Refuse a run whose log would exceed ``max_log_bytes``; return the estimate.

    Raises
    ------
    LogBudgetError
        With the estimate, the periods and wheels it comes from, and what to change.
    """
    from .logs.recording import estimate_log_bytes

    size = estimate_log_bytes(request.rover, request.sequence, request.scene_hz)
    size += sum(len(data) for _, data in request.attachments)
    if max_log_bytes is not None and request.out is not None and size > max_log_bytes:
        periods = math.ceil(request.sequence.duration * request.rover.controller.rate_hz)
        raise LogBudgetError(
            f"the log would be about {size / 1e9:.3g} GB before compression ({periods} periods of "
            f"{len(request.rover.wheels)} wheels, scene at {request.scene_hz:g} Hz), more "
            f"than the bound of {max_log_bytes / 1e9:.3g} GB; shorten the duration, lower "
            "--scene-hz or raise --max-log-bytes"
        )
    return size


@dataclass(frozen=True)
class RunRequest:
    """Everything that determines a run.

    Attributes
    ----------
    sequence, rover : Sequence, Rover
        Validated inputs.
    controller : str
        ``sm`` or ``nm``.
    seed : int
        Seed of the run's only ``numpy.random.Generator``.
    options : dict
        Controller options (e.g. ``{"saturation": "paper"}`` for ``sm``).
    out : Path or None
        Log file; None writes no log.
    attachments : tuple of (str, bytes)
        Input files to embed in the log, by base name.
    scene_hz : float
        Rate of the Foxglove ``/scene`` and ``/rover/path`` channels, Hz.
    log_format : str
        ``mcap`` (the JSON log of the log contract) or ``ros2`` (a rosbag2 directory
        of CDR messages, ``logs.ros2record``; ``out`` names the directory).
    """

    sequence: Sequence
    rover: Rover
    controller: str
    seed: int = 0
    options: dict = field(default_factory=dict)
    out: Path | None = None
    attachments: tuple[tuple[str, bytes], ...] = ()
    scene_hz: float = 1.0
    log_format: str = "mcap"


def default_log_path(sequence: Sequence, controller: str, directory: Path = Path("runs")) -> Path:
    """``runs/<sequence name>_<controller>.mcap``."""
    return directory / f"{sequence.name}_{controller}.mcap"


def _check_finite(rec) -> None:
    for name in ("actual_angle", "actual_rate", "command_rate", "drive_speed", "pose"):
        value = getattr(rec, name)
        if not np.all(np.isfinite(value)):
            raise NonFiniteError(
                f"t = {rec.t:.3f} s: {name.replace('_', ' ')} became non-finite "
                f"({np.asarray(value).tolist()})"
            )
    if not math.isfinite(rec.rmse):
        raise NonFiniteError(f"t = {rec.t:.3f} s: steering RMSE became non-finite")


def execute(
    request: RunRequest,
    should_stop: Callable[[], bool] | None = None,
    on_period: Callable[[int, int], None] | None = None,
    max_log_bytes: int | None = DEFAULT_MAX_LOG_BYTES,
) -> RunResult:
    """Simulate ``request`` and write its log.

    The log goes to an exclusive temporary file beside ``out`` while running and is
    renamed when finished, also when the run is stopped early (``should_stop``): a
    finished log of every completed period is left under ``out``, unless no period
    completed, when nothing is written and an existing ``out`` is kept. A run that fails
    leaves its partial log only where no file was; an existing one is kept.

    Parameters
    ----------
    request : RunRequest
    should_stop : callable, optional
        Polled every period (signal handling lives in the CLI).
    on_period : callable, optional
        ``on_period(done, total)`` progress callback.
    max_log_bytes : int or None
        Refuse (:class:`LogBudgetError`, before anything runs) a log estimated larger;
        None: no bound.

    Returns
    -------
    RunResult
        Its ``summary`` has ``interrupted`` set when the run stopped early.
    """
    check_log_budget(request, max_log_bytes)
    rover, sequence = request.rover, request.sequence
    controller = make_controller(request.controller, rover, sequence.mode, **request.options)
    rng = np.random.default_rng(request.seed)
    total = period_count(sequence.duration, rover.controller.T)

    def run(sink):
        done = [0]

        def step_sink(rec):
            _check_finite(rec)
            if sink is not None:
                sink(rec)
            done[0] += 1
            if on_period is not None:
                on_period(done[0], total)

        # One BLAS thread: the per-period algebra is on 4×4 and (N, 2) arrays, where
        # threads cost more than they save, and far more on a loaded machine.
        with threadpool_limits(limits=1, user_api="blas"):
            return simulate(
                rover, sequence, controller, rng, sink=step_sink, should_stop=should_stop
            )

    if request.out is None:
        result = run(None)
    elif request.log_format == "ros2":
        from .logs.ros2record import Ros2BagWriter

        meta = run_metadata(rover, sequence, request.controller, request.seed, request.options)
        with Ros2BagWriter(request.out, rover, meta) as bag:
            result = run(bag)
            if _stopped_before_a_period(result, should_stop):
                bag.discard()
    else:
        from .logs.logio import LogWriter  # the core path without a log needs no mcap

        meta = run_metadata(rover, sequence, request.controller, request.seed, request.options)
        meta["scene_hz"] = repr(float(request.scene_hz))
        with LogWriter(request.out, meta, attachments=request.attachments) as log:
            channels = FoxgloveChannels(rover, scene_hz=request.scene_hz)
            channels.register(log)
            result = run(MessageRecorder(log.write, sequence, rover.wheel_names, extra=[channels]))
            if _stopped_before_a_period(result, should_stop):
                log.abort(keep_partial=False)
    result.summary["seed"] = request.seed
    result.summary["controller_options"] = dict(request.options)
    result.summary["interrupted"] = result.periods < total
    return result


def _stopped_before_a_period(result: RunResult, should_stop) -> bool:
    """A run stopped before its first period: its log would hold nothing, and would
    replace an existing one, so it is not written (README, "Files, signals and bounds")."""
    return result.periods == 0 and should_stop is not None and bool(should_stop())


def summary_json(summary: dict) -> str:
    """Deterministic JSON text of a summary (sorted keys, no NaN tokens)."""
    return json.dumps(_jsonable(summary), indent=2, sort_keys=True, allow_nan=False) + "\n"


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if dataclasses.is_dataclass(obj):
        return _jsonable(dataclasses.asdict(obj))
    return obj


#: The controller options a command line can set, with their allowed values. A log's
#: metadata may hold only these: ``rerun`` refuses anything else, as ``run`` would.
CONTROLLER_OPTIONS: dict[str, dict[str, tuple]] = {
    "sm": {
        "saturation": ("polygon", "paper"),
        "fault_detection": (True, False),
        "estimator": (True, False),
    },
    "nm": {},
    "to": {"fault_detection": (True, False), "estimator": (True, False)},
    "ss": {},
}

_SEED_RE = re.compile(r"[0-9]{1,19}")
_MAX_SEED = 2**63 - 1
_MAX_SCENE_HZ = 1000.0


def check_controller(controller: Any, options: Any, source: str, key: str) -> dict:
    """Validate a controller name and its options as the command line would.

    Raises
    ------
    config.ConfigError
        An unknown controller, options that are not a mapping, an option the
        controller does not take, or a value of the wrong type (``"no"`` is not
        ``false``) or outside its choices.
    """
    from .inputs.config import ConfigError

    if not isinstance(controller, str) or controller not in CONTROLLER_OPTIONS:
        shown = repr(controller)[:40]
        raise ConfigError(
            source, key, f"unknown controller {shown}; use one of {', '.join(CONTROLLER_OPTIONS)}"
        )
    if not isinstance(options, dict):
        raise ConfigError(source, f"{key}_options", "must be a JSON object")
    allowed = CONTROLLER_OPTIONS[controller]
    for name, value in options.items():
        where = f"{key}_options.{name}"
        if name not in allowed:
            takes = ", ".join(allowed) or "no options"
            raise ConfigError(source, where, f"not an option of {controller} (it takes {takes})")
        choices = allowed[name]
        if type(value) is not type(choices[0]) or value not in choices:
            shown = json.dumps(value)[:40] if isinstance(value, (str, bool, int)) else "a value"
            raise ConfigError(
                source, where, f"must be one of {', '.join(map(json.dumps, choices))}, got {shown}"
            )
    return dict(options)


def _meta_seed(text: str, source: str) -> int:
    from .inputs.config import ConfigError

    if not _SEED_RE.fullmatch(text) or int(text) > _MAX_SEED:
        raise ConfigError(
            source, "metadata.seed", f"must be a whole number in [0, 2**63 - 1], got {text[:40]!r}"
        )
    return int(text)


def _meta_scene_hz(text: str, source: str) -> float:
    from .inputs.config import ConfigError

    try:
        value = float(text) if len(text) <= 40 else math.nan
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= _MAX_SCENE_HZ:  # NaN fails too
        raise ConfigError(
            source, "metadata.scene_hz", f"must be a number in [0, 1000] Hz, got {text[:40]!r}"
        )
    return value


def request_from_log(data, source: str, out: Path | None) -> RunRequest:
    """Rebuild the ``RunRequest`` of a logged run from its metadata alone.

    The metadata is untrusted input: every value goes through the same loaders and
    bounds as the command line's (:func:`check_controller`, the rover and sequence
    validators, seeds and rates), and its JSON through ``logio.decode_json``.

    Parameters
    ----------
    data : logio.LogData
        A read log.
    source : str
        The log's name, for error messages.
    out : Path or None
        Where the re-run writes its log.

    Raises
    ------
    config.ConfigError
        When the metadata is missing or does not validate; one line naming the key.
    """
    from .inputs.config import MAX_FILE_BYTES, ConfigError, rover_from_dict, sequence_from_dict
    from .logs.logio import RUN_METADATA_NAME, decode_json
    from .logs.recording import decode_infinities

    meta = data.metadata.get(RUN_METADATA_NAME)
    if meta is None:
        raise ConfigError(
            source, "", f"no '{RUN_METADATA_NAME}' metadata record; not an icrsync log"
        )
    for key in ("controller", "seed", "rover", "sequence"):
        if key not in meta:
            raise ConfigError(source, f"metadata.{key}", "missing")

    def parsed(key: str, default: str | None = None) -> Any:
        try:
            return decode_json(meta.get(key, default), max_bytes=MAX_FILE_BYTES)
        except ValueError as err:
            raise ConfigError(source, f"metadata.{key}", f"unreadable JSON: {err}") from None

    options = check_controller(
        meta["controller"], parsed("controller_options", "{}"), source, "metadata.controller"
    )
    seed = _meta_seed(meta["seed"], source)
    scene_hz = _meta_scene_hz(meta.get("scene_hz", "1.0"), source)
    rover = rover_from_dict(decode_infinities(parsed("rover")), f"{source} (metadata.rover)")
    sequence = sequence_from_dict(
        decode_infinities(parsed("sequence")), f"{source} (metadata.sequence)", rover
    )
    attachments = tuple(data.attachments.items())
    if len(attachments) > 8 or any(len(blob) > MAX_FILE_BYTES for _, blob in attachments):
        raise ConfigError(
            source, "attachments", f"more than 8, or one larger than {MAX_FILE_BYTES} bytes"
        )
    return RunRequest(
        sequence=sequence,
        rover=rover,
        controller=meta["controller"],
        seed=seed,
        options=options,
        out=out,
        attachments=attachments,
        scene_hz=scene_hz,
    )
