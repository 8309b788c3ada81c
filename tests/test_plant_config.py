"""The ``plant:`` block of the rover file: validation, round trips, sweeps, the CLI."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from icrsync_cli.cli import main
from icrsync_cli.core.model import Plant
from icrsync_cli.inputs.config import ConfigError, load_rover, load_sequence, rover_from_dict
from icrsync_cli.logs.recording import rover_to_dict
from icrsync_cli.sweep import SweepError, parse_vary, plan_sweep

ROOT = Path(__file__).resolve().parent.parent


def _rover(plant) -> dict:
    return {
        "name": "r4",
        "wheels": [
            {"name": "FL", "x": 0.5, "y": 0.4},
            {"name": "FR", "x": 0.5, "y": -0.4},
            {"name": "RL", "x": -0.5, "y": 0.4},
            {"name": "RR", "x": -0.5, "y": -0.4},
        ],
        "steering": {"max_rate": 0.16, "max_accel": 0.0302},
        "plant": plant,
    }


BAD = [
    ({"max_accel_scale": [0.8, 1, 1]}, "plant.max_accel_scale", "a list of 4 .* got a list of 3"),
    ({"max_accel_scale": [0.8, 1, 1, 0]}, r"plant.max_accel_scale[3]", "must be > 0"),
    ({"max_rate_scale": 11}, "plant.max_rate_scale", "<= 10"),
    ({"max_rate_scale": float("nan")}, "plant.max_rate_scale", "got NaN"),
    ({"delay": 1.5}, "plant.delay", "whole number of control periods"),
    ({"delay": True}, "plant.delay", "got boolean"),
    ({"delay": -1}, "plant.delay", ">= 0"),
    ({"delay": 10**30}, "plant.delay", "<= 100 control periods"),
    ({"lag": -0.1}, "plant.lag", ">= 0 s"),
    ({"lag": "0.1"}, "plant.lag", "got string"),
    ({"backlash": [0.1, 0.1, 0.1, 1.0]}, r"plant.backlash[3]", "<= 0.5 rad"),
    ({"quantization": {"a": 1}}, "plant.quantization", "expected a number, got mapping"),
    ({"max_accel_sacle": 0.9}, "plant.max_accel_sacle", "did you mean 'max_accel_scale'"),
    ([0.9], "plant", "expected a mapping"),
]


@pytest.mark.parametrize(("plant", "key", "match"), BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_plant_block_names_file_and_key(plant, key, match):
    with pytest.raises(ConfigError, match=match) as info:
        rover_from_dict(_rover(plant), "rover.yaml")
    assert info.value.key == key and info.value.path == "rover.yaml"
    assert "\n" not in str(info.value)


def test_plant_block_scalar_and_per_wheel_forms_round_trip():
    rover = rover_from_dict(
        _rover({"max_accel_scale": [0.8, 1, 1, 0.8], "max_rate_scale": 0.9, "delay": 2}), "r"
    )
    assert rover.plant == Plant(max_rate_scale=0.9, max_accel_scale=(0.8, 1.0, 1.0, 0.8), delay=2)
    assert rover.plant.per_wheel("max_accel_scale", 4).tolist() == [0.8, 1.0, 1.0, 0.8]
    assert rover.plant.per_wheel("max_rate_scale", 4).tolist() == [0.9] * 4
    again = rover_from_dict(copy.deepcopy(rover_to_dict(rover)), "log")
    assert again == rover
    # Every key is optional and the defaults are the ideal plant.
    assert rover_from_dict(_rover({}), "r").plant == Plant()
    ideal = dict(_rover({}))
    del ideal["plant"]
    assert "plant" not in rover_to_dict(rover_from_dict(ideal, "r"))


def test_nominal_rover_has_neither_plant_nor_faults():
    doc = _rover({"lag": 0.1})
    doc["faults"] = [{"wheel": "FL", "kind": "blocked", "t": 3.0}]
    rover = rover_from_dict(doc, "r")
    assert rover.nominal.plant == Plant() and rover.nominal.faults == ()
    assert rover.nominal.steering == rover.steering and rover.nominal.wheels == rover.wheels


def test_sweep_varies_a_plant_scale_and_one_wheel_of_it():
    seq, rover, _ = load_sequence(ROOT / "sequences" / "point_turn.yaml")
    varies = [parse_vary("plant.max_accel_scale=0.8:1.0"), parse_vary("plant.lag[ 2 ]=0:0.1")]
    assert varies[1].key == "plant.lag[2]"
    tasks = plan_sweep(seq, rover, ["sm"], 3, varies, seed=1)
    for task in tasks:
        scale = task.params["plant.max_accel_scale"]
        assert 0.8 <= scale <= 1.0 and task.rover.plant.max_accel_scale == scale
        lag = task.rover.plant.per_wheel("lag", 6)
        assert lag[2] == task.params["plant.lag[2]"] and lag[[0, 1, 3, 4, 5]].tolist() == [0] * 5
    one = plan_sweep(seq, rover, ["sm"], 2, [parse_vary("plant.max_rate_scale[5]=0.7:0.9")], 2)
    scales = one[0].rover.plant.per_wheel("max_rate_scale", 6)
    assert scales[:5].tolist() == [1.0] * 5 and 0.7 <= scales[5] <= 0.9


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("plant.max_accel_scale[6]=0.8:0.9", r"has 6 wheels, \[0\] to \[5\]"),
        ("plant.max_accel_scale=0:0.9", "LO = 0.0 is not a valid value: must be > 0"),
        ("plant.lag=-1:0", "LO = -1.0 is not a valid value"),
    ],
)
def test_sweep_refuses_bad_plant_ranges(spec, match):
    seq, rover, _ = load_sequence(ROOT / "sequences" / "point_turn.yaml")
    with pytest.raises(SweepError, match=match):
        plan_sweep(seq, rover, ["sm"], 1, [parse_vary(spec)], seed=0)


def test_sweep_cli_with_a_per_wheel_plant_key(tmp_path):
    seq = tmp_path / "short.yaml"
    seq.write_text(
        "name: short\nmode: point_turn\nduration: 12\n"
        "events:\n  - {t: 1, icr: [0, 0], speed: 0}\n  - {t: 2, icr: [1, 0], speed: 0.01}\n"
    )
    out = tmp_path / "rows.csv"
    result = CliRunner().invoke(
        main,
        [
            "sweep",
            str(seq),
            "--runs",
            "2",
            "--workers",
            "1",
            "--controller",
            "sm",
            "--vary",
            "plant.max_accel_scale=0.8:1.0",
            "--vary",
            "plant.backlash[0]=0:0.003",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    header = out.read_text().splitlines()[0].split(",")
    assert "plant.max_accel_scale" in header and "plant.backlash[0]" in header


def test_bad_plant_block_on_the_command_line(tmp_path, point_turn_file):
    """One line on stderr naming the rover file and key, exit 2, no log (CLI and process)."""
    rover = tmp_path / "bad_plant.yaml"
    rover.write_text(yaml.safe_dump(_rover({"delay": 0.5})))
    out = tmp_path / "x.mcap"
    args = ["run", str(point_turn_file), "--rover", str(rover), "--out", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad_plant.yaml" in lines[0] and "plant.delay" in lines[0]
    proc = subprocess.run(
        [sys.executable, "-m", "icrsync_cli", *args], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "plant.delay" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_a_rover_file_with_a_plant_loads(tmp_path):
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump(_rover({"quantization": 0.00035, "delay": 1})))
    assert load_rover(path).plant == Plant(quantization=0.00035, delay=1)
