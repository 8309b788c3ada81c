"""Bounded inputs, checked before the work: file size, YAML budget, huge numbers, the
size of the log a run would write, and sweep plans that start at once."""

from __future__ import annotations

import copy
import math
import time
from itertools import islice
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner
from mcap.reader import make_reader

from icrsync_cli.cli import main
from icrsync_cli.experiment import (
    DEFAULT_MAX_LOG_BYTES,
    LogBudgetError,
    RunRequest,
    check_log_budget,
    execute,
)
from icrsync_cli.inputs import config
from icrsync_cli.inputs.config import ConfigError, load_rover, load_sequence
from icrsync_cli.sweep import SweepPlan, parse_vary, plan_sweep

HUGE = "9" * 309  # the first integer width with no float value


def _rover_doc() -> dict:
    return copy.deepcopy(config._EXOMARS)


def _seq_doc() -> dict:
    return {
        "name": "b",
        "mode": "point_turn",
        "duration": 10,
        "events": [{"t": 1, "icr": [1.0, 0.0], "speed": 0.0}],
    }


def _write(path: Path, doc) -> Path:
    text = yaml.safe_dump(doc, sort_keys=False)
    path.write_text(text.replace("'@HUGE@'", HUGE).replace("@HUGE@", HUGE))
    return path


ROVER_KEYS = [
    ("wheels", 0, "x"),
    ("steering", "min_angle"),  # a value with no range check of its own
    ("steering", "max_rate"),
    ("controller", "rate_hz"),
    ("sensors", "angle_noise"),
    ("contact", "rolling_resistance"),
]


@pytest.mark.parametrize("path", ROVER_KEYS, ids=lambda p: ".".join(map(str, p)))
@pytest.mark.parametrize("sign", ["", "-"])
def test_huge_integers_in_a_rover_are_one_line(tmp_path, path, sign):
    doc = _rover_doc()
    node = doc
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = f"{sign}@HUGE@"
    f = _write(tmp_path / "r.yaml", doc)
    with pytest.raises(ConfigError, match=r"(finite number|must be [<>]=?)") as info:
        load_rover(f)
    assert "\n" not in str(info.value) and str(f) in str(info.value)


@pytest.mark.parametrize("where", ["duration", "t", "icr-x", "icr-y", "speed"])
def test_huge_integers_in_a_sequence_are_one_line(tmp_path, where):
    doc = _seq_doc()
    event = doc["events"][0]
    if where == "duration":
        doc["duration"] = "@HUGE@"
    elif where.startswith("icr"):
        event["icr"]["xy".index(where[-1])] = "@HUGE@"
    else:
        event[where] = "@HUGE@"
    f = _write(tmp_path / "s.yaml", doc)
    with pytest.raises(ConfigError) as info:
        load_sequence(f)
    assert "\n" not in str(info.value)


def test_the_cli_reports_a_huge_integer_with_exit_2(tmp_path):
    doc = _seq_doc()
    doc["events"][0]["icr"][0] = "@HUGE@"
    f = _write(tmp_path / "s.yaml", doc)
    result = CliRunner().invoke(main, ["run", str(f), "--out", str(tmp_path / "x.mcap")])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "events[0].icr" in result.output


# --------------------------------------------------------------------- YAML budget


def _events_file(tmp_path: Path, n: int) -> Path:
    lines = [f"  - {{t: {i + 1}, icr: [1.0, 0.0], speed: 0.0}}" for i in range(n)]
    f = tmp_path / "many.yaml"
    f.write_text("name: many\nmode: point_turn\nevents:\n" + "\n".join(lines) + "\n")
    return f


def test_too_many_nodes_are_refused_before_the_document_is_built(tmp_path, monkeypatch):
    """Well over the event bound: refused by the scan, the loader never runs."""
    n = config.MAX_YAML_NODES // 8
    f = _events_file(tmp_path, n)
    assert f.stat().st_size < config.MAX_FILE_BYTES

    def never(*args, **kwargs):
        raise AssertionError("the document was built")

    monkeypatch.setattr(config.yaml, "load", never)
    with pytest.raises(ConfigError, match=f"more than {config.MAX_YAML_NODES} YAML nodes"):
        load_sequence(f)


def test_an_alias_counts_as_what_it_repeats(tmp_path):
    """'Billion laughs': nine levels of nine aliases is 387 million nodes."""
    lines = ["a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for k in range(1, 10):
        prev, name = chr(96 + k), chr(97 + k)
        lines.append(f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    f = tmp_path / "laughs.yaml"
    f.write_text("\n".join(lines) + "\n")
    start = time.monotonic()
    with pytest.raises(ConfigError, match="aliases counted"):
        load_sequence(f)
    assert time.monotonic() - start < 30  # the scan, not the expansion


@pytest.mark.parametrize("bracket", ["[", "{a: "])
def test_deep_nesting_is_refused(tmp_path, bracket):
    close = "]" if bracket == "[" else "}"
    f = tmp_path / "deep.yaml"
    f.write_text("events: " + bracket * 100_000 + "1" + close * 100_000 + "\n")
    with pytest.raises(ConfigError, match=f"more than {config.MAX_YAML_DEPTH} levels"):
        load_sequence(f)


def test_the_size_is_checked_before_parsing(tmp_path, monkeypatch):
    f = tmp_path / "big.yaml"
    f.write_bytes(b"# " + b"x" * config.MAX_FILE_BYTES + b"\n")

    def never(*args, **kwargs):
        raise AssertionError("parsed")

    monkeypatch.setattr(config.yaml, "parse", never)
    with pytest.raises(ConfigError, match="larger than"):
        load_sequence(f)


def test_the_most_events_allowed_still_load(tmp_path):
    """The bound is not a wall in front of legal input: MAX_EVENTS events load."""
    f = _events_file(tmp_path, config.MAX_EVENTS)
    seq, _, _ = load_sequence(f)
    assert len(seq.events) == config.MAX_EVENTS
    f = _events_file(tmp_path, config.MAX_EVENTS + 1)
    with pytest.raises(ConfigError, match="at most"):
        load_sequence(f)


# --------------------------------------------------------------------- log size


def _ring_rover(n: int):
    d = _rover_doc()
    d["wheels"] = [
        {
            "name": f"W{i}",
            "x": round(math.cos(2 * math.pi * i / n + 0.1), 6),
            "y": round(math.sin(2 * math.pi * i / n + 0.1), 6),
        }
        for i in range(n)
    ]
    return config.rover_from_dict(d, "<ring>")


@pytest.mark.parametrize(
    "wheels,controller,scene_hz,duration",
    [(4, "sm", 0.0, 30), (6, "nm", 1.0, 30), (8, "to", 5.0, 30), (3, "sm", 1.0, 260)],
)
def test_the_log_estimate_bounds_the_written_log(tmp_path, wheels, controller, scene_hz, duration):
    """The estimate is an upper bound of the log's size before chunk compression, and
    not a loose one (within 2x), for other rovers, controllers, scene rates and a path
    that fills up (260 s at 1 Hz); the compressed file is smaller still."""
    rover = _ring_rover(wheels)
    doc = {**_seq_doc(), "duration": duration}
    doc["events"] = [
        {"t": 1, "icr": [3.0, 0.0], "speed": 0.05},
        {"t": 15, "icr": [0.0, 0.0], "speed": -0.05},
    ]
    seq = config.sequence_from_dict(doc, "<seq>", rover)
    out = tmp_path / "m.mcap"
    request = RunRequest(seq, rover, controller, 0, {}, out, (), scene_hz)
    estimate = check_log_budget(request)
    execute(request)
    written = out.stat().st_size
    with open(out, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    actual = written + sum(c.uncompressed_size - c.compressed_size for c in chunks)
    assert written <= actual <= estimate <= 2 * actual, (written, actual, estimate)


def test_a_run_whose_log_would_be_too_large_is_refused_before_it_starts(tmp_path):
    doc = {**_seq_doc(), "duration": 100_000}
    f = _write(tmp_path / "s.yaml", doc)
    out = tmp_path / "x.mcap"
    start = time.monotonic()
    result = CliRunner().invoke(main, ["run", str(f), "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert f"{f}: duration: the log would be about" in result.output
    assert "--max-log-bytes" in result.output and not out.exists()
    assert time.monotonic() - start < 30
    small = CliRunner().invoke(
        main, ["run", str(_write(tmp_path / "t.yaml", _seq_doc())), "--max-log-bytes", "1000"]
    )
    assert small.exit_code == 2 and "more than the bound" in small.output


@pytest.mark.parametrize("command", ["compare", "sweep", "rerun"])
def test_every_command_that_writes_logs_has_the_bound(tmp_path, command):
    doc = {**_seq_doc(), "duration": 100_000}
    f = _write(tmp_path / "s.yaml", doc)
    args = {
        "compare": ["compare", "sm", "--sequence", str(f), "--out-dir", str(tmp_path / "c")],
        "sweep": ["sweep", str(f), "--runs", "2", "--logs", str(tmp_path / "logs")],
    }
    if command == "rerun":
        log = tmp_path / "short.mcap"
        short = _write(tmp_path / "short.yaml", _seq_doc())
        assert CliRunner().invoke(main, ["run", str(short), "--out", str(log)]).exit_code == 0
        args["rerun"] = ["rerun", str(log), "--max-log-bytes", "1000"]
    result = CliRunner().invoke(main, args[command])
    assert result.exit_code == 2, result.output
    assert "more than the bound" in result.output


def test_budget_error_type():
    rover = config.default_rover()
    seq = config.sequence_from_dict({**_seq_doc(), "duration": 99_000}, "<s>", rover)
    with pytest.raises(LogBudgetError, match="GB"):
        check_log_budget(RunRequest(seq, rover, "sm", out=Path("x")), DEFAULT_MAX_LOG_BYTES)
    assert check_log_budget(RunRequest(seq, rover, "sm", out=None)) > 0  # no log: no bound


# --------------------------------------------------------------------- lazy sweep plans


def test_a_plan_of_a_million_runs_is_ready_at_once():
    rover = config.default_rover()
    seq = config.sequence_from_dict(_seq_doc(), "<s>", rover)
    varies = [parse_vary("sensors.angle_noise=0:0.01")]
    start = time.monotonic()
    plan = SweepPlan(seq, rover, ["sm", "nm"], 1_000_000, varies, 3)
    first = list(islice(plan, 4))
    assert time.monotonic() - start < 5
    assert len(plan) == 2_000_000
    assert first == plan_sweep(seq, rover, ["sm", "nm"], 2, varies, 3)


def test_the_cli_sweep_starts_without_planning_every_run(tmp_path, monkeypatch):
    from icrsync_cli import sweep

    seen = {}

    def fake(tasks, *args, **kwargs):
        seen["len"] = len(tasks)
        return [sweep.run_task(next(iter(tasks)))]

    monkeypatch.setattr(sweep, "execute_sweep", fake)
    f = _write(tmp_path / "s.yaml", _seq_doc())
    start = time.monotonic()
    result = CliRunner().invoke(
        main, ["sweep", str(f), "--runs", "1000000", "--out", str(tmp_path / "r.csv")]
    )
    assert result.exit_code == 0, result.output
    assert seen["len"] == 2_000_000 and time.monotonic() - start < 30


# --------------------------------------------------------------------- misc


@pytest.mark.parametrize(
    "args", [["inf", "inf"], ["1e308", "1e308"], ["nan", "1"], ["1", "4", "--rate-hz", "inf"]]
)
def test_poles_takes_the_rover_file_bounds(args):
    result = CliRunner().invoke(main, ["poles", *args])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "must be a number in" in result.output


def test_transition_table_of_an_interrupted_compare():
    """The second controller stopped early: fewer arrivals; the table still prints."""
    from icrsync_cli.report.reporting import transition_table

    arrival = {
        "t": 1.0,
        "arrival_s": 5.0,
        "lower_bound_s": 4.0,
        "rmse_mean_deg": 0.1,
        "commands_saturated": 0,
    }
    results = {
        ("s", "sm"): [{"arrivals": [arrival, {**arrival, "t": 30.0}]}],
        ("s", "nm"): [{"arrivals": [arrival]}],
    }
    table = transition_table(results)
    assert table.count("\n") >= 4 and "t=30 s" in table


def test_transition_table_when_another_controller_starts_at_its_target():
    """The first controller's bound times the event, but the second was already on
    the target at the event (its own bound 0): no ratio for it, no division by 0."""
    from icrsync_cli.report.reporting import transition_table

    arrival = {
        "t": 1.0,
        "arrival_s": 5.0,
        "lower_bound_s": 4.0,
        "rmse_mean_deg": 0.1,
        "commands_saturated": 0,
    }
    results = {
        ("s", "sm"): [{"arrivals": [arrival]}],
        ("s", "to"): [{"arrivals": [{**arrival, "arrival_s": 0.2, "lower_bound_s": 0.0}]}],
    }
    table = transition_table(results)
    row = next(line for line in table.splitlines() if " to " in line)
    assert "0.2" in row and "1.25" in table and "inf" not in table
