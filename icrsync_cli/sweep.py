"""Parameter sweeps: many runs over drawn rover parameters, in parallel, as one table.

Edge layer (no click). The CLI's ``icrsync sweep`` parses its options with
:func:`parse_vary`, plans with :func:`plan_sweep`, runs with :func:`execute_sweep`
(a local process pool, or a Dask cluster given by its scheduler address), writes
:func:`write_rows` and prints :func:`interval_table`.

Reproducibility
---------------
:func:`plan_sweep` draws everything from ONE ``numpy.random.default_rng(seed)``: for
run ``i`` = 0, 1, ... it draws each ``--vary`` value in the order given
(``Generator.uniform(lo, hi)``), then the run's simulation seed
(``Generator.integers(2**63 - 1)``). Every controller is run on the same drawn rover
and seed (a paired comparison), and the first ``k`` runs of a plan do not depend on
how many runs follow. A row depends only on its task, so the local pool, the
in-process loop and a Dask cluster give the same rows on the same software stack.

Rows
----
One row per (run, controller), columns in this order: ``run``, ``controller``,
``seed``, each varied key (named as written, e.g. ``sensors.angle_noise``), the
metrics of :data:`METRIC_COLUMNS`, the other flat numbers of the summary in
alphabetical order (e.g. ``estimate_error_deg_mean``), and ``error`` (None, or the
message of a run that became non-finite; its metrics are then None).
:func:`execute_sweep` gives every row the same columns, None where a controller
does not report one.
"""

from __future__ import annotations

import csv
import difflib
import io
import math
import os
import re
import statistics
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from . import stopping as signals
from .core.model import Plant, Rover, Sequence
from .core.registry import CONTROLLERS
from .experiment import NonFiniteError, RunRequest, execute
from .files import AtomicFile, OutputError, check_target, same_file
from .inputs.config import ConfigError, rover_from_dict
from .logs.recording import rover_to_dict
from .report.reporting import arrival_ratios, unreached
from .stopping import ignore_in_worker

__all__ = [
    "METRIC_COLUMNS",
    "VARY_KEYS",
    "SweepError",
    "SweepPlan",
    "check_log_dir",
    "Task",
    "Vary",
    "execute_sweep",
    "interval_table",
    "normalize_rows",
    "parse_vary",
    "plan_sweep",
    "read_rows",
    "run_task",
    "write_rows",
]

#: Rover-file keys that ``--vary`` accepts, besides ``faults[i].t``.
VARY_KEYS = (
    "sensors.angle_noise",
    "sensors.rate_noise",
    "controller.kv",
    "controller.ka",
    "controller.repulsion",
    "steering.max_rate",
    "steering.max_accel",
    "contact.lateral_stiffness",
    "contact.longitudinal_stiffness",
    "contact.rolling_resistance",
    "plant.max_rate_scale",
    "plant.max_accel_scale",
    "plant.lag",
    "plant.backlash",
    "plant.quantization",
)
_FAULT_KEY_RE = re.compile(r"faults\[(\d+)\]\.t")
#: One wheel's entry of a per-wheel plant key, ``plant.max_accel_scale[2]``.
_WHEEL_KEY_RE = re.compile(
    r"(plant\.(?:max_rate_scale|max_accel_scale|lag|backlash|quantization))\[(\d+)\]"
)
_FAULT_ANY_RE = re.compile(r"faults\[(.*)\](?:\.(.*))?")

#: Identity columns of a row.
ID_COLUMNS = ("run", "controller", "seed")

#: Summary metrics of every row, in column order.
METRIC_COLUMNS = (
    "rmse_mean_deg",
    "rmse_max_deg",
    "max_rate_ratio",
    "max_accel_ratio",
    "commands_saturated",
    "plan_infeasible",
    "final_error_deg",
    "lateral_force_mean_n",
    "drive_effort",
    "arrival_ratio_mean",
    "transitions_timed",
    "transitions_unreached",
)

# Summary paths of the metrics above that are copied as they are.
_SUMMARY_PATHS = {
    "rmse_mean_deg": ("steering_rmse_deg", "mean"),
    "rmse_max_deg": ("steering_rmse_deg", "max"),
    "max_rate_ratio": ("limits", "max_rate_ratio"),
    "max_accel_ratio": ("limits", "max_accel_ratio"),
    "commands_saturated": ("commands_saturated",),
    "plan_infeasible": ("plan_infeasible",),
    "final_error_deg": ("final_error_deg",),
    "lateral_force_mean_n": ("lateral_force_n", "mean"),
    "drive_effort": ("drive_effort",),
}
_CONSUMED = {path for path in _SUMMARY_PATHS.values()} | {("seed",)}

#: Row columns that are bookkeeping, not metrics: left out of :func:`interval_table`.
_NOT_METRICS = {"run", "controller", "seed", "error", "periods", "duration_s"}

_SEED_BOUND = 2**63 - 1


class SweepError(Exception):
    """A problem with a sweep's options, with the key or option it concerns.

    Parameters
    ----------
    key : str
        The ``--vary`` key (``sensors.angle_noise``), or an option such as
        ``--scheduler``; ``""`` when nothing narrower applies.
    message : str
        What is wrong and what to do.

    Notes
    -----
    ``str(err)`` is one line, ``"{key}: {message}"`` (or the message alone).
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = " ".join(str(key).split())
        self.message = " ".join(str(message).split())
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.key}: {self.message}" if self.key else self.message

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.key, self.message))


# ---------------------------------------------------------------------------------------
# --vary KEY=LO:HI


@dataclass(frozen=True)
class Vary:
    """One varied rover parameter: drawn uniformly from ``[lo, hi]``.

    ``key`` is the dotted rover-file path (``steering.max_rate``, ``faults[0].t``),
    in the file's units (SI, radians).
    """

    key: str
    lo: float
    hi: float

    @property
    def fault_index(self) -> int | None:
        """``i`` of a ``faults[i].t`` key, else None."""
        m = _FAULT_KEY_RE.fullmatch(self.key)
        return int(m.group(1)) if m else None


def _is_vary_key(key: str) -> bool:
    return (
        key in VARY_KEYS
        or _FAULT_KEY_RE.fullmatch(key) is not None
        or _WHEEL_KEY_RE.fullmatch(key) is not None
    )


def _canonical_key(raw: str) -> str:
    key = "".join(raw.split())
    wheel = _WHEEL_KEY_RE.fullmatch(key)
    if wheel is not None:
        return f"{wheel.group(1)}[{int(wheel.group(2))}]"
    m = _FAULT_ANY_RE.fullmatch(key)
    if m is None:
        if key in VARY_KEYS:
            return key
        hint = difflib.get_close_matches(key, [*VARY_KEYS, "faults[0].t"], n=1, cutoff=0.6)
        if not hint:
            lowered = {k.lower(): k for k in VARY_KEYS}
            hint = [lowered[key.lower()]] if key.lower() in lowered else []
        did = f"; did you mean {hint[0]!r}?" if hint else ""
        raise SweepError(
            key or raw,
            f"unknown key{did} (keys: {', '.join(VARY_KEYS)}, faults[i].t; one wheel of a "
            "plant key as plant.max_accel_scale[i])",
        )
    index, attr = m.group(1), m.group(2)
    if not index.isdigit():
        raise SweepError(
            key, f"fault index {index!r} must be a whole number >= 0, as in faults[0].t"
        )
    if attr != "t":
        raise SweepError(key, f"only fault times can be varied: write faults[{int(index)}].t (s)")
    return f"faults[{int(index)}].t"


def _bound(text: str, which: str, key: str) -> float:
    text = text.strip()
    try:
        value = float(text)
    except ValueError:
        raise SweepError(key, f"{which} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise SweepError(key, f"{which} must be a finite number, got {text}")
    return value


def parse_vary(spec: str) -> Vary:
    """Parse one ``--vary KEY=LO:HI``.

    Parameters
    ----------
    spec : str
        ``KEY=LO:HI`` with a key of :data:`VARY_KEYS` or ``faults[i].t`` and finite
        numbers ``LO <= HI`` (``LO == HI`` holds the value fixed).

    Returns
    -------
    Vary

    Raises
    ------
    SweepError
        For a malformed spec, an unknown key (with a did-you-mean), a bound that is
        not a finite number, or ``LO > HI``. Whether the range suits the rover (say
        ``steering.max_rate`` must be > 0, or the rover has no ``faults[2]``) is
        checked by :func:`plan_sweep`.
    """
    if "=" not in spec:
        raise SweepError(spec.strip(), "expected KEY=LO:HI, for example sensors.angle_noise=0:0.01")
    raw_key, _, rng = spec.partition("=")
    key = _canonical_key(raw_key)
    parts = rng.split(":")
    if len(parts) != 2 or not all(p.strip() for p in parts):
        raise SweepError(key, f"expected a range LO:HI after '=', got {rng.strip()!r}")
    lo = _bound(parts[0], "LO", key)
    hi = _bound(parts[1], "HI", key)
    if lo > hi:
        raise SweepError(key, f"LO ({parts[0].strip()}) must not exceed HI ({parts[1].strip()})")
    return Vary(key, lo, hi)


# ---------------------------------------------------------------------------------------
# Planning


@dataclass(frozen=True)
class Task:
    """One simulation of a sweep; picklable, and all a worker needs.

    Attributes
    ----------
    run : int
        Run index; every controller of a run shares ``rover``, ``params`` and ``seed``.
    controller : str
        ``sm`` or ``nm``.
    seed : int
        Simulation seed (``RunRequest.seed``).
    params : dict
        Drawn value of each varied key, in ``--vary`` order.
    sequence, rover : Sequence, Rover
        Validated inputs; ``rover`` already carries the drawn values.
    options : dict
        Controller options (``RunRequest.options``).
    log : Path or None
        MCAP log to write; None writes none.
    """

    run: int
    controller: str
    seed: int
    params: dict = field(hash=False)
    sequence: Sequence
    rover: Rover
    options: dict = field(default_factory=dict, hash=False)
    log: Path | None = None


def _with_values(rover: Rover, values: dict[str, float], source: str) -> Rover:
    """``rover`` with ``values`` set, re-validated through the rover-file reader."""
    d = rover_to_dict(rover)
    for key, value in values.items():
        m = _FAULT_KEY_RE.fullmatch(key)
        wheel = _WHEEL_KEY_RE.fullmatch(key)
        if m is not None:
            d["faults"][int(m.group(1))]["t"] = float(value)
        elif wheel is not None:
            # One wheel's entry: a single number in the file becomes a per-wheel list.
            name = wheel.group(1).split(".")[1]
            plant = d.setdefault("plant", {})
            entry = plant.get(name, getattr(Plant(), name))
            entries = list(entry) if isinstance(entry, list) else [entry] * len(d["wheels"])
            entries[int(wheel.group(2))] = float(value)
            plant[name] = entries
        else:
            section, name = key.split(".")
            d.setdefault(section, {})[name] = float(value)
    return rover_from_dict(d, source)


def _check_ranges(rover: Rover, varies: list[Vary]) -> None:
    seen: set[str] = set()
    for v in varies:
        if not _is_vary_key(v.key):
            raise SweepError(v.key, "unknown key; build Vary values with parse_vary")
        if v.key in seen:
            raise SweepError(v.key, "is varied twice; give each key one --vary")
        seen.add(v.key)
        i = v.fault_index
        if i is not None and i >= len(rover.faults):
            have = (
                f"has {len(rover.faults)} fault(s), faults[0] to faults[{len(rover.faults) - 1}]"
                if rover.faults
                else "has no faults"
            )
            raise SweepError(v.key, f"the rover {have}")
        wheel = _WHEEL_KEY_RE.fullmatch(v.key)
        if wheel is not None and int(wheel.group(2)) >= rover.n_wheels:
            raise SweepError(
                v.key,
                f"the rover has {rover.n_wheels} wheels, [0] to [{rover.n_wheels - 1}] "
                f"({', '.join(rover.wheel_names)})",
            )
        # Every bound of the rover file is an interval and only fault times interact
        # (with the fault's fixed `until`), so valid ends mean every draw is valid.
        for which, value in (("LO", v.lo), ("HI", v.hi)):
            try:
                _with_values(rover, {v.key: value}, "<sweep>")
            except ConfigError as err:
                raise SweepError(
                    v.key, f"{which} = {value!r} is not a valid value: {err.message}"
                ) from None


class SweepPlan:
    """The tasks of a sweep, drawn lazily: planning costs nothing per run.

    Iterating yields :class:`Task` values ordered by (run, controller); run ``i``'s
    values are drawn (and its rover validated) only when it is reached, from the one
    generator in the order of the module docstring, so a plan of a million runs is
    ready at once and the tasks are the same as :func:`plan_sweep`'s list.
    ``len(plan)`` is ``runs * len(controllers)``. See :func:`plan_sweep` for the
    parameters; they are checked here, before anything runs.
    """

    def __init__(
        self,
        sequence: Sequence,
        rover: Rover,
        controllers: list[str],
        runs: int,
        varies: list[Vary],
        seed: int,
        *,
        logs: Path | None = None,
        options: dict | None = None,
    ) -> None:
        self.controllers = list(dict.fromkeys(controllers))
        if not self.controllers:
            raise SweepError("--controller", "give at least one controller")
        for c in self.controllers:
            if c not in CONTROLLERS:
                raise SweepError(
                    "--controller", f"unknown controller {c!r}; use one of {', '.join(CONTROLLERS)}"
                )
        if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
            raise SweepError("--runs", f"must be a whole number >= 1, got {runs!r}")
        self.runs = int(runs)
        self.varies = list(varies)
        _check_ranges(rover, self.varies)
        self.sequence, self.rover, self.seed = sequence, rover, seed
        self.logs = None if logs is None else Path(logs)
        self.options = dict(options or {})

    def __len__(self) -> int:
        return self.runs * len(self.controllers)

    def __iter__(self):
        rng = np.random.default_rng(self.seed)
        for i in range(self.runs):
            params = {v.key: float(rng.uniform(v.lo, v.hi)) for v in self.varies}
            run_seed = int(rng.integers(_SEED_BOUND))
            try:
                drawn = (
                    _with_values(self.rover, params, f"<sweep run {i}>") if params else self.rover
                )
            except ConfigError as err:  # not expected after _check_ranges
                raise SweepError(err.key, f"run {i}: {err.message}") from None
            for c in self.controllers:
                log = None
                if self.logs is not None:
                    log = self.logs / log_name(self.sequence.name, i, self.runs, c)
                yield Task(
                    run=i,
                    controller=c,
                    seed=run_seed,
                    params=dict(params),
                    sequence=self.sequence,
                    rover=drawn,
                    options=dict(self.options),
                    log=log,
                )


def plan_sweep(
    sequence: Sequence,
    rover: Rover,
    controllers: list[str],
    runs: int,
    varies: list[Vary],
    seed: int,
    *,
    logs: Path | None = None,
    options: dict | None = None,
) -> list[Task]:
    """Draw every run's parameters and seed and list the tasks, run by run.

    The list of a :class:`SweepPlan` (which the CLI uses, to start at once).

    Parameters
    ----------
    sequence, rover : Sequence, Rover
        Validated inputs (``config.load_sequence``).
    controllers : list of str
        Controllers to run on every drawn rover, in row order; duplicates are dropped.
    runs : int
        Number of draws, >= 1.
    varies : list of Vary
        Varied keys; none gives a Monte-Carlo over the sensor-noise seed alone.
    seed : int
        Seed of the one ``numpy.random.Generator`` everything is drawn from.
    logs : Path, optional
        Directory for one MCAP log per task,
        ``<sequence name>_run<i>_<controller>.mcap``; None writes no logs.
    options : dict, optional
        Controller options passed to every run.

    Returns
    -------
    list of Task
        ``runs * len(controllers)`` tasks ordered by (run, controller).

    Raises
    ------
    SweepError
        Unknown controller, ``runs < 1``, a key varied twice, a fault index the rover
        does not have, or a range end the rover file would refuse.
    """
    plan = SweepPlan(sequence, rover, controllers, runs, varies, seed, logs=logs, options=options)
    return list(plan)


def log_name(sequence_name: str, run: int, runs: int, controller: str) -> str:
    """The file name of one task's log: ``<sequence>_run<i>_<controller>.mcap``.

    The run index is zero-padded to the width of the sweep's last index (at least 3),
    so that the logs of one sweep sort in run order.
    """
    width = max(3, len(str(runs - 1)))
    return f"{sequence_name}_run{run:0{width}d}_{controller}.mcap"


def log_name_pattern(sequence_name: str) -> re.Pattern[str]:
    """File names :func:`log_name` gives the logs of ``sequence_name`` (run index and
    controller as groups 1 and 2)."""
    return re.compile(re.escape(sequence_name) + r"_run(\d+)_([A-Za-z0-9]+)\.mcap")


def check_log_dir(
    logs: str | os.PathLike[str],
    sequence_name: str,
    runs: int,
    controllers: Iterable[str],
    inputs: Iterable[Any] = (),
    outputs: Iterable[Any] = (),
) -> None:
    """Refuse a ``--logs`` directory that is a file, or whose logs could not be written.

    Checking every task's log path would cost as much as planning a million runs, so
    the folder is read once instead: an input is hit, or a log refused when written
    (a link, FIFO, device or directory under a log's name, ``files.check_target``, or
    a hard link to an input), only by an entry of the folder with the name of one of
    this sweep's logs (run index below ``runs``, one of ``controllers``;
    :func:`log_name_pattern`). An output of the command (``outputs``, its ``--out``)
    may not have a log's name in the folder either: the log would replace it.

    Raises
    ------
    OutputError
        When ``logs`` exists and is not a directory, or an input, an output, an entry
        that is not a regular file or a hard link to an input has a log's name in it.
    """
    folder = Path(logs)
    if folder.exists() and not folder.is_dir():
        raise OutputError(folder, "--logs is not a directory")
    pattern = log_name_pattern(sequence_name)
    wanted = set(controllers)

    def is_log(name: str) -> bool:
        match = pattern.fullmatch(name)
        if not (match and match[2] in wanted and int(match[1]) < runs):
            return False
        return name == log_name(sequence_name, int(match[1]), runs, match[2])

    here = Path(os.path.realpath(folder))
    inputs = [src for src in inputs if src is not None]
    for src in inputs:
        real = Path(os.path.realpath(src))
        if real.parent == here and pattern.fullmatch(real.name):
            raise OutputError(real, "an input of this sweep would be overwritten by a --logs log")
    for out in outputs:
        real = Path(os.path.realpath(out))
        if real.parent == here and is_log(real.name):
            raise OutputError(out, "is also the name of one of the --logs logs")
    if not folder.is_dir():
        return
    with os.scandir(folder) as entries:
        for entry in entries:
            if is_log(entry.name):
                check_target(Path(entry.path))
                if any(same_file(entry.path, src) for src in inputs):
                    raise OutputError(Path(entry.path), "a hard link to an input of this sweep")


# ---------------------------------------------------------------------------------------
# One run → one row


def _number(value: Any) -> int | float | None:
    """A plain int or float for a numeric summary value, else None (bools excluded)."""
    if isinstance(value, (bool, np.bool_)):
        return None
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    return None


def _metrics(summary: dict) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for column, path in _SUMMARY_PATHS.items():
        value: Any = summary
        for part in path:
            value = value[part]
        row[column] = _number(value)
    ratios = arrival_ratios(summary)
    row["arrival_ratio_mean"] = statistics.fmean(ratios) if ratios else math.nan
    row["transitions_timed"] = len(ratios)
    row["transitions_unreached"] = unreached(summary)
    extras: dict[str, int | float] = {}
    for key, value in summary.items():
        if (key,) in _CONSUMED:
            continue
        num = _number(value)
        if num is not None:
            extras[key] = num
        elif isinstance(value, list) and key != "arrivals":
            extras[f"{key}_count"] = len(value)  # e.g. deactivations_count
        elif isinstance(value, dict):
            for sub, v in value.items():
                num = _number(v)
                if num is not None and (key, sub) not in _CONSUMED:
                    extras[f"{key}_{sub}"] = num
    for key in sorted(extras):
        if key not in row and key not in ID_COLUMNS:
            row[key] = extras[key]
    return row


def run_task(task: Task) -> dict:
    """Simulate one task and return its row (see the module docstring).

    A run that becomes non-finite is not an exception here: its row has ``error`` set
    and None metrics, so one bad draw does not end the sweep.
    """
    request = RunRequest(
        sequence=task.sequence,
        rover=task.rover,
        controller=task.controller,
        seed=task.seed,
        options=dict(task.options),
        out=task.log,
    )
    row: dict[str, Any] = {"run": task.run, "controller": task.controller, "seed": task.seed}
    row.update(task.params)
    try:
        summary = execute(request, max_log_bytes=None).summary  # the CLI checked the budget
    except NonFiniteError as err:
        row.update(dict.fromkeys(METRIC_COLUMNS))
        row["error"] = str(err)
        return row
    row.update(_metrics(summary))
    row["error"] = None
    return row


def _worker_version() -> str:
    return __version__


# ---------------------------------------------------------------------------------------
# Executing


def _in_row_order(tasks: Iterable[Task]) -> tuple[int, Iterator[tuple[int, Task]]]:
    """``(total, (rank, task) pairs in (run, controller) order)``; a plan is already
    in that order and is not materialized."""
    if isinstance(tasks, SweepPlan):
        return len(tasks), enumerate(tasks)
    tasks = list(tasks)
    rank = {c: k for k, c in enumerate(dict.fromkeys(t.controller for t in tasks))}
    ordered = sorted(tasks, key=lambda t: (t.run, rank[t.controller]))
    return len(ordered), enumerate(ordered)


def execute_sweep(
    tasks: Iterable[Task],
    workers: int,
    scheduler: Any = None,
    progress: Callable[[int, int], None] | None = None,
    *,
    should_stop: Callable[[], bool] | None = None,
    batch: int | None = None,
) -> list[dict]:
    """Run every task and return the rows ordered by (run, controller).

    Parameters
    ----------
    tasks : iterable of Task
        A :class:`SweepPlan` (drawn as the runs are submitted) or any list of tasks.
    workers : int
        Local worker processes, >= 1; 1 runs in this process without a pool.
        Ignored with ``scheduler`` (the cluster has its own workers).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address such as ``"tcp://10.0.0.5:8786"`` (or a connected
        ``Client``, which is left open). Needs ``pip install 'icrsync[dask]'`` here
        and the same icrsync installed on every worker.
    progress : callable, optional
        ``progress(done, total)``, called in this process after each finished task.
    should_stop : callable, optional
        Polled while waiting; when it returns True no new task starts and the rows
        finished so far are returned (running local tasks are let finish).
    batch : int, optional
        Tasks submitted per batch; at most two batches are in flight. Default: twice
        the number of workers (or of the cluster's threads).

    Returns
    -------
    list of dict
        One row per finished task, in (run, controller) order whatever the order of
        completion.

    Raises
    ------
    SweepError
        ``workers < 1``, dask missing, or a scheduler that cannot be reached or whose
        workers run another icrsync.
    """
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise SweepError("--workers", f"must be a whole number >= 1, got {workers!r}")
    if batch is not None and batch < 1:
        raise SweepError("batch", f"must be >= 1, got {batch!r}")
    total, jobs = _in_row_order(tasks)
    results: dict[int, dict] = {}

    def finished(i: int, row: dict) -> None:
        results[i] = row
        if progress is not None:
            progress(len(results), total)

    def stopping() -> bool:
        return should_stop is not None and should_stop()

    if scheduler is not None:
        _run_dask(jobs, scheduler, batch, finished, stopping)
    elif workers == 1 or total <= 1:
        for i, task in jobs:
            if stopping():
                break
            finished(i, run_task(task))
    else:
        _run_pool(jobs, min(int(workers), total), batch, finished, stopping)
    return normalize_rows([results[i] for i in sorted(results)])


def _run_pool(jobs, workers, batch, finished, stopping) -> None:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    chunk = batch or 2 * workers
    pending: dict[Any, int] = {}
    with ProcessPoolExecutor(max_workers=workers, initializer=ignore_in_worker) as pool:

        def top_up() -> None:
            if len(pending) > chunk:
                return
            for i, task in islice(jobs, chunk):
                pending[pool.submit(run_task, task)] = i

        top_up()
        try:
            while pending:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for fut in done:
                    finished(pending.pop(fut), fut.result())
                if stopping():
                    break
                top_up()
        finally:
            for fut in pending:
                fut.cancel()


#: Deadlines of the Dask path, s: connecting (handshake included), each later call
#: (worker check, versions), and the longest wait for any one result.
DASK_CONNECT_S = 10.0
DASK_CALL_S = 30.0
DASK_RESULT_S = 3600.0
_POLL_S = 0.2
_SCHEMES = ("tcp",)  # what a bare address can use: TLS needs a security setup


def _with_deadline(fn, seconds: float, what: str, stopping):
    """Call ``fn()`` in a daemon thread; give up after ``seconds`` or on a signal.

    A peer that accepts and never answers would block ``Client`` or ``client.run``
    forever (their own timeouts do not cover every stage of the handshake); here the
    main thread only waits, polling the stop flag, so the command always ends.
    """
    import threading

    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["value"] = fn()
        except BaseException as err:  # reported in the main thread
            box["error"] = err

    worker = threading.Thread(target=target, daemon=True, name=f"icrsync {what}")
    worker.start()
    deadline = time.monotonic() + seconds
    while worker.is_alive():
        if stopping():
            if signals.requested():  # SIGINT/SIGTERM: 130/143 like everywhere else
                raise signals.error()
            raise SweepError("--scheduler", f"interrupted while waiting for {what}")
        if time.monotonic() > deadline:
            raise SweepError("--scheduler", f"no answer to {what} within {seconds:g} s")
        worker.join(_POLL_S)
    if "error" in box:
        raise box["error"]
    return box.get("value")


def _connect(scheduler: str, stopping):
    import socket

    from distributed import Client

    _check_address(scheduler)
    host, port = _host_port(scheduler)
    try:  # a plain TCP connect first: a closed port or a dead host is one line at once
        socket.create_connection((host, port), timeout=DASK_CONNECT_S).close()
    except OSError as err:
        raise SweepError(
            "--scheduler", f"cannot connect to {scheduler}: {err.strerror or err}"
        ) from None
    try:
        return _with_deadline(
            lambda: Client(scheduler, timeout=f"{DASK_CONNECT_S:g}s"),
            DASK_CONNECT_S + 5.0,
            f"the Dask handshake with {scheduler}",
            stopping,
        )
    except SweepError:
        raise
    except Exception as err:  # garbage bytes: any error (even a huge allocation) is one line
        raise SweepError(
            "--scheduler",
            f"{scheduler} did not answer as a Dask scheduler ({type(err).__name__}: "
            f"{str(err)[:200]})",
        ) from None


def _host_port(address: str) -> tuple[str, int]:
    from distributed.comm import parse_address, parse_host_port

    _, location = parse_address(address)
    host, port = parse_host_port(location)
    return host, int(port)


def _run_dask(jobs, scheduler, batch, finished, stopping) -> None:
    try:
        import distributed
    except ImportError:
        raise SweepError(
            "--scheduler",
            "running on a Dask cluster needs dask.distributed: pip install 'icrsync[dask]'",
        ) from None
    own = isinstance(scheduler, str)
    client = _connect(scheduler, stopping) if own else scheduler
    try:
        _check_workers(client, stopping=stopping)
        threads = _with_deadline(
            lambda: sum(client.nthreads().values()) or 1, DASK_CALL_S, "nthreads", stopping
        )
        chunk = batch or 2 * threads
        index: dict[Any, int] = {}

        def submit() -> None:
            part = list(islice(jobs, chunk))
            if part:
                futs = client.map(run_task, [task for _, task in part], pure=False)
                for (i, _), fut in zip(part, futs, strict=True):
                    index[fut] = i

        submit()
        submit()
        last = time.monotonic()
        while index:
            try:  # a short wait, so that a signal or the deadline is seen in time
                done, _ = distributed.wait(
                    list(index), timeout=_POLL_S, return_when="FIRST_COMPLETED"
                )
            except TimeoutError:
                done = set()
            for fut in sorted(done, key=index.get):
                finished(index.pop(fut), fut.result(timeout=DASK_CALL_S))
                fut.release()
                last = time.monotonic()
            if stopping():
                client.cancel(list(index))
                break
            if time.monotonic() - last > DASK_RESULT_S:
                raise SweepError("--scheduler", f"no result for {DASK_RESULT_S:g} s")
            if len(index) <= chunk:
                submit()
    finally:
        if own:
            try:
                _with_deadline(client.close, DASK_CALL_S, "closing the client", lambda: False)
            except SweepError:
                pass  # a peer that stopped answering: the daemon thread goes with us


def _check_address(address: str) -> None:
    """Refuse a malformed address or a scheme we cannot use before ``Client``."""
    from distributed.comm import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address)
        if scheme not in _SCHEMES:
            raise ValueError(f"scheme {scheme!r} is not supported; use tcp://HOST:PORT")
        parse_host_port(location)
    except (ValueError, TypeError) as err:
        raise SweepError(
            "--scheduler",
            f"{address!r} is not a Dask scheduler address like tcp://HOST:8786 ({err})",
        ) from None


def _check_workers(client, wait_s: float = 30.0, stopping=lambda: False) -> None:
    try:
        _with_deadline(
            lambda: client.wait_for_workers(1, timeout=wait_s), wait_s + 5.0, "workers", stopping
        )
    except TimeoutError:
        raise SweepError(
            "--scheduler", f"the Dask cluster has no workers (waited {wait_s:g} s)"
        ) from None
    try:
        versions = _with_deadline(
            lambda: client.run(_worker_version), DASK_CALL_S, "the workers' versions", stopping
        )
    except SweepError:
        raise
    except Exception as err:  # any worker-side failure means the same to the user
        raise SweepError(
            "--scheduler",
            f"the Dask workers cannot run icrsync tasks ({type(err).__name__}: {err}); "
            f"install icrsync {__version__} on every worker",
        ) from None
    wrong = {addr: v for addr, v in versions.items() if v != __version__}
    if wrong:
        addr, v = next(iter(wrong.items()))
        raise SweepError(
            "--scheduler",
            f"worker {addr} runs icrsync {v}, this is {__version__}; install the same "
            "version on every worker",
        )
    if not versions:
        raise SweepError("--scheduler", "the Dask cluster has no workers")


# ---------------------------------------------------------------------------------------
# Writing and reading rows


def _columns(rows: list[dict]) -> list[str]:
    """Canonical column order of rows that may differ in their extra columns."""
    seen = list(dict.fromkeys(k for row in rows for k in row))
    fixed = set(ID_COLUMNS) | set(METRIC_COLUMNS) | {"error"}
    params = [k for k in seen if _is_vary_key(k) and k not in fixed]
    extras = sorted(k for k in seen if k not in fixed and k not in params)
    head = [k for k in ID_COLUMNS if k in seen]
    metrics = [k for k in METRIC_COLUMNS if k in seen]
    return head + params + metrics + extras + (["error"] if "error" in seen else [])


def normalize_rows(rows: list[dict]) -> list[dict]:
    """Every row with the same columns in the canonical order, None where absent.

    Controllers report different extras (only an estimator-backed ``sm`` has
    ``estimate_error_deg_*``); :func:`execute_sweep` returns rows normalized this way.
    """
    columns = _columns(rows)
    return [{c: row.get(c) for c in columns} for row in rows]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def write_rows(rows: list[dict], path: str | os.PathLike[str]) -> Path:
    """Write rows as CSV, or as Parquet when ``path`` ends in ``.parquet``.

    Columns are in the canonical order of the module docstring, a row without a
    column leaving it empty. CSV floats are written with ``repr`` (exact round trip, ``nan``
    and ``inf`` as such), None as an empty cell. The file is written to an exclusive
    temporary file beside ``path`` and renamed when complete
    (:class:`icrsync_cli.files.AtomicFile`).

    Raises
    ------
    SweepError
        Parquet without pyarrow installed.
    OutputError
        When ``path`` cannot be written (one line naming it).
    """
    path = Path(path)
    columns = _columns(rows)
    parquet = path.suffix.lower() == ".parquet"
    if parquet:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise SweepError(
                "--out", "writing Parquet needs pyarrow (pip install pyarrow); or give a .csv file"
            ) from None
    with AtomicFile(path) as out:  # the old file stays until the new one is complete
        if parquet:
            arrays = {c: _arrow_column(pa, [row.get(c) for row in rows]) for c in columns}
            pq.write_table(pa.table(arrays), out.file)
        else:
            text = io.TextIOWrapper(out.file, encoding="utf-8", newline="")
            writer = csv.writer(text)
            writer.writerow(columns)
            for row in rows:
                writer.writerow([_cell(row.get(c)) for c in columns])
            text.flush()
            text.detach()  # AtomicFile closes the binary file
    return path


def _arrow_column(pa, values: list[Any]):
    present = [v for v in values if v is not None]
    if present and all(
        isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in present
    ):
        return pa.array(values, type=pa.int64())
    if present and all(_number(v) is not None for v in present):
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else str(v) for v in values], type=pa.string())


def _parse_cell(text: str) -> Any:
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def read_rows(path: str | os.PathLike[str]) -> list[dict]:
    """Read rows written by :func:`write_rows` (CSV or Parquet), typed as written."""
    path = Path(path)
    if path.suffix.lower() == ".parquet":
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise SweepError(
                "--out", "reading Parquet needs pyarrow (pip install pyarrow)"
            ) from None
        return pq.read_table(path).to_pylist()
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return []
        return [
            {
                c: (cell if c in ("controller", "error") and cell else _parse_cell(cell))
                for c, cell in zip(header, line, strict=True)
            }
            for line in reader
        ]


# ---------------------------------------------------------------------------------------
# Interval table


def _metric_columns(rows: list[dict]) -> list[str]:
    out = []
    for c in _columns(rows):
        if c in _NOT_METRICS or _is_vary_key(c):
            continue
        if any(_number(r.get(c)) is not None for r in rows):
            out.append(c)
    return out


def _finite(values: Iterable[Any]) -> list[float]:
    out = []
    for v in values:
        num = _number(v)
        if num is not None and math.isfinite(num):
            out.append(float(num))
    return out


def _t_interval(values: list[float]) -> tuple[float, float, float]:
    """Mean and the 95% t-interval of the mean (NaN ends for fewer than 2 values)."""
    n = len(values)
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = statistics.fmean(values)
    if n < 2:
        return mean, math.nan, math.nan
    from scipy import stats

    half = float(stats.t.ppf(0.975, n - 1)) * statistics.stdev(values) / math.sqrt(n)
    return mean, mean - half, mean + half


def _fmt(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.4g}"


def _fmt_range(lo: float, hi: float) -> str:
    return "n/a" if not (math.isfinite(lo) and math.isfinite(hi)) else f"[{lo:.4g}, {hi:.4g}]"


def _render(header: list[str], lines: list[list[str]]) -> list[str]:
    widths = [max(len(r[k]) for r in [header, *lines]) for k in range(len(header))]
    fmt = [
        (lambda s, w: s.ljust(w)) if k == 0 else (lambda s, w: s.rjust(w))
        for k in range(len(header))
    ]
    return [
        "  ".join(f(cell, w) for f, cell, w in zip(fmt, r, widths, strict=True)).rstrip()
        for r in [header, *lines]
    ]


def interval_table(rows: list[dict]) -> str:
    """Per controller, the mean of each metric with two 95% ranges, as text.

    ``95% CI of mean (t)`` is ``mean ± t(0.975, n-1) · sd / √n`` (how well the sweep
    pins down the average); ``2.5-97.5% of runs`` is the percentile range of the
    runs themselves (how much the metric varies over the drawn parameters). ``n``
    counts the finite values (a run with no timed transition has no arrival ratio).
    With two or more controllers, a paired block gives ``controller - first
    controller`` per run (same parameters and seed) with its t-interval.
    """
    if not rows:
        return "no runs"
    metrics = _metric_columns(rows)
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    header = ["metric", "n", "mean", "95% CI of mean (t)", "2.5-97.5% of runs"]
    out: list[str] = []
    for c in ctrls:
        group = [r for r in rows if r["controller"] == c]
        failed = sum(1 for r in group if r.get("error"))
        lines = []
        for m in metrics:
            vals = _finite(r.get(m) for r in group)
            mean, lo, hi = _t_interval(vals)
            if vals:
                p_lo, p_hi = (float(x) for x in np.percentile(vals, [2.5, 97.5]))
            else:
                p_lo = p_hi = math.nan
            lines.append(
                [m, str(len(vals)), _fmt(mean), _fmt_range(lo, hi), _fmt_range(p_lo, p_hi)]
            )
        note = f", {failed} non-finite" if failed else ""
        out.append(f"controller {c}: {len(group)} runs{note}")
        out.extend(_render(header, lines))
        out.append("")
    if len(ctrls) > 1:
        ref = ctrls[0]
        by_run = {(r["run"], r["controller"]): r for r in rows}
        for c in ctrls[1:]:
            lines = []
            for m in metrics:
                diffs = []
                for (run, ctrl), r in by_run.items():
                    if ctrl != c or (run, ref) not in by_run:
                        continue
                    pair = _finite([r.get(m), by_run[(run, ref)].get(m)])
                    if len(pair) == 2:
                        diffs.append(pair[0] - pair[1])
                mean, lo, hi = _t_interval(diffs)
                lines.append([m, str(len(diffs)), _fmt(mean), _fmt_range(lo, hi)])
            out.append(f"paired difference {c} - {ref} (same parameters and seed per run)")
            out.extend(_render(["metric", "n", "mean diff", "95% CI of mean (t)"], lines))
            out.append("")
    return "\n".join(out).rstrip() + "\n"
