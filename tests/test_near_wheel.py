"""ICR paths that pass close to a wheel (README, "Steering angles").

Where the ICR passes a wheel at a distance d, that wheel's axis turns by nearly 180°
within a few d of ICR motion. Nearer than ``kinematics.WHEEL_CLEARANCE`` a move is
refused at load time with a one-line reason (exit status 2); beyond it, ``sm`` and
``to`` reach the target, slowly, with no clipped command. The class: a move past a
wheel of a 4-, 6- (plus one inner wheel, the issue's case) or 8-wheel rover, on
either side of it, at distances from 1 mm to just outside the clearance.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import (
    ConfigError,
    default_rover,
    rover_from_dict,
    sequence_from_dict,
)


def _wheels(xs, y):
    return [
        {"name": f"W{i}{side}", "x": x, "y": sy}
        for i, x in enumerate(xs)
        for side, sy in (("L", y), ("R", -y))
    ]


ROVERS = {
    "four": {
        "wheels": _wheels((0.5, -0.5), 0.45),
        "steering": {"max_rate": 0.2, "max_accel": 0.04},
    },
    "eight": {
        "wheels": _wheels((1.05, 0.35, -0.35, -1.05), 0.65),
        "steering": {"max_rate": 0.14, "max_accel": 0.025},
    },
    # The issue's rover: ExoMars plus a wheel at (0, 0.3) between the rows.
    "exomars-inner": None,
}

#: The wheel passed: (x, y) of a left wheel, m.
PASSED = {"four": (0.5, 0.45), "eight": (0.35, 0.65), "exomars-inner": (0.0, 0.3)}


def _rover(name):
    if ROVERS[name] is None:
        base = default_rover()
        wheels = [
            {"name": n, "x": float(x), "y": float(y)}
            for n, (x, y) in zip(base.wheel_names, base.positions, strict=True)
        ]
        wheels.append({"name": "MM", "x": 0.0, "y": 0.3})
        data = {"wheels": wheels, "steering": {"max_rate": 0.16, "max_accel": 0.0302}}
    else:
        data = ROVERS[name]
    return rover_from_dict({"name": name, **data}, f"{name}.yaml")


def _move(name, side, gap):
    """A point turn past the wheel ``PASSED[name]``, ``gap`` m from it on ``side``."""
    x, y = PASSED[name]
    y = y + side * gap
    return (x + 0.8, y), (x - 0.8, y)


def _sequence(name, side, gap, duration=150.0):
    a, b = _move(name, side, gap)
    return {
        "name": "near",
        "mode": "point_turn",
        "duration": duration,
        "events": [
            {"t": 1.0, "icr": list(a), "speed": 0.0},
            {"t": 2.0, "icr": list(b), "speed": 0.0},
        ],
    }


@pytest.mark.parametrize("name", list(ROVERS))
@pytest.mark.parametrize("side", [-1, 1], ids=["inside", "outside"])
@pytest.mark.parametrize("gap", [0.0, 0.001, 0.01, 0.03, 0.049])
def test_a_move_within_the_clearance_is_refused_naming_the_wheel(name, side, gap):
    rover = _rover(name)
    with pytest.raises(
        ConfigError,
        match=r"events\[1\]\.icr: .* (over|m from) wheel W?\w+, "
        r"closer than the 0\.05 m clearance",
    ):
        sequence_from_dict(_sequence(name, side, gap), "near.yaml", rover)


@pytest.mark.parametrize("name", list(ROVERS))
@pytest.mark.parametrize("side", [-1, 1], ids=["inside", "outside"])
@pytest.mark.parametrize("gap", [0.051, 0.1])
def test_a_move_beyond_the_clearance_is_accepted(name, side, gap):
    a, b = _move(name, side, gap)
    rover = _rover(name)
    assert kin.transition_problem(rover.positions, rover.steering, "point_turn", a, b) is None


@pytest.mark.parametrize("controller", ["sm", "to"])
@pytest.mark.parametrize(
    ("name", "side"),
    [("four", -1), ("eight", 1), ("exomars-inner", -1), ("exomars-inner", 1)],
)
def test_just_beyond_the_clearance_sm_and_to_reach_the_target(name, side, controller):
    """0.06 m from the wheel, which swings about 170°: reached within 0.5°, with no
    clipped command, no infeasible period and within the rate limit."""
    rover = _rover(name)
    sequence = sequence_from_dict(_sequence(name, side, 0.06), "near.yaml", rover)
    ctrl = make_controller(controller, rover, sequence.mode)
    s = simulate(rover, sequence, ctrl, np.random.default_rng(0)).summary
    assert s["arrivals"][1]["arrival_s"] is not None, s["arrivals"]
    assert s["final_error_deg"] <= 0.5
    assert s["commands_saturated"] == 0
    assert s["plan_infeasible"] == 0
    assert s["limits"]["max_rate_ratio"] <= 1.0 + 1e-9


def test_the_cli_refuses_the_issue_case_in_one_line(tmp_path):
    """ExoMars plus a wheel at (0, 0.3), (1, 0.31) -> (-1, 0.31): exit 2, one line."""
    rover = tmp_path / "r.yaml"
    lines = ["name: inner", "wheels:"]
    base = default_rover()
    for n, (x, y) in zip(base.wheel_names, base.positions, strict=True):
        lines.append(f"  - {{name: {n}, x: {x}, y: {y}}}")
    lines += ["  - {name: MM, x: 0.0, y: 0.3}", "steering: {max_rate: 0.16, max_accel: 0.0302}"]
    rover.write_text("\n".join(lines) + "\n")
    seq = tmp_path / "s.yaml"
    seq.write_text(
        "name: s\nmode: point_turn\nrover: r.yaml\nevents:\n"
        "  - {t: 1, icr: [1.0, 0.31], speed: 0.0}\n  - {t: 2, icr: [-1.0, 0.31], speed: 0.0}\n"
    )
    out = tmp_path / "o.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "icrsync_cli", "run", str(seq), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "events[1].icr" in proc.stderr and "0.01 m from wheel MM" in proc.stderr
    assert not out.exists()
