"""Parameter sweeps (``icrsync_cli.sweep``): parsing, planning, executing, writing.

The runs use a short point-turn sequence (one 0.3 m ICR step, 16 s) so that every
execution backend can be compared row for row within seconds.
"""

from __future__ import annotations

import dataclasses
import math
import pickle
import sys

import pytest

from icrsync_cli import sweep as sw
from icrsync_cli.core.model import Fault
from icrsync_cli.experiment import NonFiniteError
from icrsync_cli.inputs.config import load_sequence, rover_from_dict, sequence_from_dict
from icrsync_cli.logs.recording import rover_to_dict
from icrsync_cli.sweep import SweepError, Vary, parse_vary, plan_sweep

RUNS = 3
CONTROLLERS = ["sm", "nm"]
VARIES = ["sensors.angle_noise=0:0.005", "controller.kv=0.7:1.5", "steering.max_rate=0.12:0.2"]


@pytest.fixture(scope="module")
def inputs(point_turn_file):
    sequence, rover, _ = load_sequence(point_turn_file)
    first = sequence.events[0]
    short = sequence_from_dict(
        {
            "name": "short_turn",
            "mode": sequence.mode,
            "duration": 16.0,
            "events": [
                {"t": first.t, "icr": list(first.icr), "speed": first.speed},
                {"t": 2.0, "icr": [0.3, 0.0], "speed": 0.01},
            ],
        },
        "<test>",
        rover,
    )
    return short, rover


@pytest.fixture(scope="module")
def tasks(inputs):
    sequence, rover = inputs
    return plan_sweep(sequence, rover, CONTROLLERS, RUNS, [parse_vary(v) for v in VARIES], 7)


@pytest.fixture(scope="module")
def serial_rows(tasks):
    return sw.execute_sweep(tasks, workers=1)


def same_rows(a: list[dict], b: list[dict]) -> bool:
    """Row lists equal in order, keys, types and values (NaN equal to NaN)."""

    def same(x, y):
        if type(x) is not type(y):
            return False
        if isinstance(x, float) and math.isnan(x):
            return math.isnan(y)
        return x == y

    return len(a) == len(b) and all(
        list(ra) == list(rb) and all(same(ra[k], rb[k]) for k in ra)
        for ra, rb in zip(a, b, strict=True)
    )


# ---------------------------------------------------------------------------------------
# parse_vary


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("sensors.angle_noise=0:0.01", Vary("sensors.angle_noise", 0.0, 0.01)),
        (" controller.kv = 0.5 : 2 ", Vary("controller.kv", 0.5, 2.0)),
        ("contact.lateral_stiffness=5e3:2.0e4", Vary("contact.lateral_stiffness", 5e3, 2e4)),
        ("faults[02].t=-1:3", Vary("faults[2].t", -1.0, 3.0)),
        ("steering.max_rate=0.1:0.1", Vary("steering.max_rate", 0.1, 0.1)),
    ],
)
def test_parse_vary_accepts(spec, expected):
    assert parse_vary(spec) == expected


def test_every_listed_key_parses():
    for key in sw.VARY_KEYS:
        assert parse_vary(f"{key}=1:2").key == key
    assert parse_vary("faults[0].t=1:2").fault_index == 0


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("sensors.angle_nosie=0:1", r"unknown key; did you mean 'sensors\.angle_noise'\?"),
        ("Controller.KV=0:1", r"did you mean 'controller\.kv'"),
        ("wheels[0].x=0:1", r"unknown key.*faults\[i\]\.t"),
        ("faults[0].until=1:2", r"only fault times can be varied: write faults\[0\]\.t"),
        ("faults[a].t=1:2", r"fault index 'a' must be a whole number"),
        ("controller.kv=2:1", r"^controller\.kv: LO \(2\) must not exceed HI \(1\)$"),
        ("controller.kv=nan:1", r"LO must be a finite number, got nan"),
        ("controller.kv=0:inf", r"HI must be a finite number, got inf"),
        ("controller.kv=0:abc", r"HI 'abc' is not a number"),
        ("controller.kv=0", r"expected a range LO:HI after '=', got '0'"),
        ("controller.kv=0:1:2", r"expected a range LO:HI"),
        ("controller.kv=:1", r"expected a range LO:HI"),
        ("controller.kv", r"expected KEY=LO:HI"),
    ],
)
def test_parse_vary_errors(spec, match):
    with pytest.raises(SweepError, match=match) as info:
        parse_vary(spec)
    assert "\n" not in str(info.value)


def test_sweep_error_is_one_line_and_pickles():
    err = SweepError("controller.kv", "bad\nvalue")
    assert str(err) == "controller.kv: bad value"
    back = pickle.loads(pickle.dumps(err))
    assert (back.key, back.message, str(back)) == (err.key, err.message, str(err))
    assert str(SweepError("", "plain")) == "plain"


# ---------------------------------------------------------------------------------------
# plan_sweep


def test_plan_is_deterministic(inputs, tasks):
    sequence, rover = inputs
    varies = [parse_vary(v) for v in VARIES]
    again = plan_sweep(sequence, rover, CONTROLLERS, RUNS, varies, 7)
    assert again == tasks
    assert [t.params for t in again] == [t.params for t in tasks]
    other = plan_sweep(sequence, rover, CONTROLLERS, RUNS, varies, 8)
    assert [t.seed for t in other] != [t.seed for t in tasks]
    assert [t.params for t in other] != [t.params for t in tasks]


def test_more_runs_extend_a_plan(inputs, tasks):
    sequence, rover = inputs
    varies = [parse_vary(v) for v in VARIES]
    longer = plan_sweep(sequence, rover, CONTROLLERS, RUNS + 2, varies, 7)
    assert longer[: len(tasks)] == tasks


def test_plan_order_and_drawn_values(tasks):
    assert [(t.run, t.controller) for t in tasks] == [
        (i, c) for i in range(RUNS) for c in CONTROLLERS
    ]
    varies = [parse_vary(v) for v in VARIES]
    for t in tasks:
        assert list(t.params) == [v.key for v in varies]
        for v in varies:
            assert v.lo <= t.params[v.key] <= v.hi
        assert t.rover.sensors.angle_noise == t.params["sensors.angle_noise"]
        assert t.rover.controller.kv == t.params["controller.kv"]
        assert t.rover.steering.max_rate == t.params["steering.max_rate"]
        # the drawn rover is a valid rover-file rover
        assert rover_from_dict(rover_to_dict(t.rover), "<again>") == t.rover
        assert 0 <= t.seed < 2**63
        assert t.log is None
    assert len({t.seed for t in tasks}) == RUNS


def test_controllers_are_paired(tasks):
    by_run: dict[int, list] = {}
    for t in tasks:
        by_run.setdefault(t.run, []).append(t)
    for group in by_run.values():
        assert [t.controller for t in group] == CONTROLLERS
        first = group[0]
        for t in group[1:]:
            assert (t.params, t.seed, t.rover, t.sequence) == (
                first.params,
                first.seed,
                first.rover,
                first.sequence,
            )


def test_tasks_pickle(tasks):
    assert pickle.loads(pickle.dumps(tasks)) == tasks


def test_plan_without_varies_and_with_logs(inputs, tmp_path):
    sequence, rover = inputs
    plan = plan_sweep(sequence, rover, ["sm", "sm", "nm"], 2, [], 0, logs=tmp_path)
    assert [(t.run, t.controller) for t in plan] == [(0, "sm"), (0, "nm"), (1, "sm"), (1, "nm")]
    assert all(t.rover == rover and t.params == {} for t in plan)
    assert plan[3].log == tmp_path / "short_turn_run001_nm.mcap"


def test_fault_times_vary(inputs):
    sequence, rover = inputs
    faulty = dataclasses.replace(
        rover,
        faults=(Fault("FL", "blocked", 5.0), Fault("CR", "dropout", 3.0, until=8.0)),
    )
    plan = plan_sweep(sequence, faulty, ["sm"], 4, [parse_vary("faults[1].t=1:6")], 3)
    for t in plan:
        assert 1.0 <= t.rover.faults[1].t <= 6.0
        assert t.rover.faults[1].t == t.params["faults[1].t"]
        assert t.rover.faults[0] == faulty.faults[0]
    with pytest.raises(SweepError, match=r"faults\[1\]\.t: HI = 9\.0 is not a valid value: .*8"):
        plan_sweep(sequence, faulty, ["sm"], 2, [parse_vary("faults[1].t=1:9")], 3)
    with pytest.raises(SweepError, match=r"faults\[2\]\.t: the rover has 2 fault\(s\)"):
        plan_sweep(sequence, faulty, ["sm"], 2, [parse_vary("faults[2].t=1:2")], 3)
    with pytest.raises(SweepError, match=r"the rover has no faults"):
        plan_sweep(sequence, rover, ["sm"], 2, [parse_vary("faults[0].t=1:2")], 3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (
            {"varies": ["steering.max_rate=0:0.2"]},
            r"steering\.max_rate: LO = 0\.0 is not a valid value: must be > 0",
        ),
        ({"varies": ["sensors.angle_noise=0:2"]}, r"HI = 2\.0 is not a valid value: must be <= 1"),
        (
            {"varies": ["controller.kv=1:2", "controller.kv=2:3"]},
            r"controller\.kv: is varied twice",
        ),
        ({"controllers": ["sm", "xx"]}, r"--controller: unknown controller 'xx'"),
        ({"controllers": []}, r"--controller: give at least one controller"),
        ({"runs": 0}, r"--runs: must be a whole number >= 1, got 0"),
    ],
)
def test_plan_errors(inputs, kwargs, match):
    sequence, rover = inputs
    args = {"controllers": ["sm"], "runs": 2, "varies": []} | kwargs
    varies = [parse_vary(v) for v in args.pop("varies")]
    with pytest.raises(SweepError, match=match):
        plan_sweep(sequence, rover, varies=varies, seed=0, **args)


# ---------------------------------------------------------------------------------------
# run_task and execute_sweep


def test_rows_have_the_documented_columns(serial_rows):
    row = serial_rows[0]
    keys = list(row)
    assert keys[:3] == ["run", "controller", "seed"]
    assert keys[3:6] == [parse_vary(v).key for v in VARIES]
    assert keys[6 : 6 + len(sw.METRIC_COLUMNS)] == list(sw.METRIC_COLUMNS)
    assert keys[-1] == "error"
    for r in serial_rows:
        assert r["error"] is None
        assert isinstance(r["commands_saturated"], int)
        for c in sw.METRIC_COLUMNS:
            value = r[c]
            assert isinstance(value, (int, float))
            assert math.isfinite(value) or c == "arrival_ratio_mean"
        assert r["periods"] == 80
    assert {r["controller"] for r in serial_rows} == set(CONTROLLERS)
    assert any(math.isfinite(r["arrival_ratio_mean"]) for r in serial_rows)


def test_rows_share_one_set_of_columns(serial_rows):
    assert all(list(r) == list(serial_rows[0]) for r in serial_rows)


def test_normalize_rows_orders_and_fills_columns():
    nm = {"run": 0, "controller": "nm", "seed": 1, "controller.kv": 1.0, "zeta": 2, "error": None}
    sm = dict(nm, controller="sm", estimate_error_mean=0.1, alpha=3)
    rows = sw.normalize_rows([nm, sm])
    assert (
        list(rows[0])
        == list(rows[1])
        == [
            "run",
            "controller",
            "seed",
            "controller.kv",
            "alpha",
            "estimate_error_mean",
            "zeta",
            "error",
        ]
    )
    assert rows[0]["estimate_error_mean"] is None and rows[1]["estimate_error_mean"] == 0.1


def test_run_task_row_matches_summary(tasks, serial_rows):
    from icrsync_cli.experiment import RunRequest, execute

    t = tasks[1]
    summary = execute(RunRequest(t.sequence, t.rover, t.controller, t.seed)).summary
    row = serial_rows[1]
    assert row["rmse_mean_deg"] == summary["steering_rmse_deg"]["mean"]
    assert row["max_accel_ratio"] == summary["limits"]["max_accel_ratio"]
    assert row["drive_effort"] == summary["drive_effort"]


def test_run_task_writes_a_log_only_when_asked(inputs, tmp_path):
    sequence, rover = inputs
    (task,) = plan_sweep(sequence, rover, ["nm"], 1, [], 0, logs=tmp_path / "logs")
    row = sw.run_task(task)
    assert task.log.is_file() and not list(task.log.parent.glob("*.part"))
    assert row["run"] == 0 and row["error"] is None


def test_non_finite_run_becomes_an_error_row(tasks, monkeypatch):
    def boom(request, **_):
        raise NonFiniteError("t = 1.000 s: actual angle became non-finite ([nan])")

    monkeypatch.setattr(sw, "execute", boom)
    row = sw.run_task(tasks[0])
    assert row["error"].startswith("t = 1.000 s")
    assert all(row[c] is None for c in sw.METRIC_COLUMNS)
    assert "1 non-finite" in sw.interval_table([row])


def test_pool_rows_equal_in_process_rows(tasks, serial_rows):
    seen = []
    shuffled = sorted(tasks, key=lambda t: -t.run)  # runs reversed, controllers in order
    rows = sw.execute_sweep(shuffled, workers=2, progress=lambda d, n: seen.append((d, n)))
    assert same_rows(rows, serial_rows)
    assert seen == [(k, len(tasks)) for k in range(1, len(tasks) + 1)]


def test_rows_follow_run_then_controller(tasks, serial_rows):
    assert [(r["run"], r["controller"]) for r in serial_rows] == [
        (t.run, t.controller) for t in tasks
    ]


def test_stop_returns_the_finished_rows(tasks, serial_rows):
    done = []
    rows = sw.execute_sweep(
        tasks, workers=1, progress=lambda d, n: done.append(d), should_stop=lambda: len(done) >= 2
    )
    assert same_rows(rows, serial_rows[:2])


def test_bad_workers(tasks):
    with pytest.raises(SweepError, match=r"--workers: must be a whole number >= 1"):
        sw.execute_sweep(tasks, workers=0)


def test_missing_dask_is_a_clear_error(tasks, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(SweepError, match=r"pip install 'icrsync\[dask\]'"):
        sw.execute_sweep(tasks, workers=1, scheduler="tcp://127.0.0.1:1")


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:notaport", "bogus://x:1", "tcp://host"])
def test_bad_scheduler_address(tasks, address):
    pytest.importorskip("distributed")
    with pytest.raises(SweepError, match=r"--scheduler: .* is not a Dask scheduler address"):
        sw.execute_sweep(tasks, workers=1, scheduler=address)


def test_dask_rows_equal_pool_rows(tasks, serial_rows):
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        seen = []
        rows = sw.execute_sweep(
            tasks,
            workers=1,
            scheduler=cluster.scheduler_address,
            progress=lambda d, n: seen.append(d),
            batch=2,
        )
    assert same_rows(rows, serial_rows)
    assert seen == list(range(1, len(tasks) + 1))


# ---------------------------------------------------------------------------------------
# Writing rows and the interval table


def test_csv_round_trip(serial_rows, tmp_path):
    path = tmp_path / "out" / "sweep.csv"
    assert sw.write_rows(serial_rows, path) == path
    assert not list(path.parent.glob("*.part"))
    header = path.read_text().splitlines()[0].split(",")
    assert header == list(serial_rows[0])
    assert same_rows(sw.read_rows(path), serial_rows)


def test_parquet_round_trip(serial_rows, tmp_path):
    pytest.importorskip("pyarrow")
    path = tmp_path / "sweep.parquet"
    sw.write_rows(serial_rows, path)
    assert same_rows(sw.read_rows(path), serial_rows)


def test_parquet_without_pyarrow_is_a_clear_error(serial_rows, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    with pytest.raises(SweepError, match=r"--out: writing Parquet needs pyarrow"):
        sw.write_rows(serial_rows, tmp_path / "sweep.parquet")
    assert not list(tmp_path.iterdir())


def test_interval_table(serial_rows):
    text = sw.interval_table(serial_rows)
    assert "controller sm: 3 runs" in text and "controller nm: 3 runs" in text
    assert "95% CI of mean (t)" in text and "2.5-97.5% of runs" in text
    assert "paired difference nm - sm" in text
    for c in ("rmse_mean_deg", "drive_effort", "arrival_ratio_mean"):
        assert c in text
    for key in ("sensors.angle_noise", "seed", "periods"):
        assert key not in text.split("paired")[0].split("\n", 1)[1]


def test_interval_values():
    rows = [
        {"run": i, "controller": "sm", "seed": 0, "x": float(v), "error": None}
        for i, v in enumerate([1, 2, 3, 4])
    ]
    line = next(s for s in sw.interval_table(rows).splitlines() if s.startswith("x "))
    # mean 2.5, sd 1.291, t(0.975, 3) = 3.182: half width 2.054
    assert "2.5" in line and "[0.4457, 4.554]" in line and "[1.075, 3.925]" in line
    single = sw.interval_table(rows[:1])
    assert "n/a" in single
    assert sw.interval_table([]) == "no runs"
