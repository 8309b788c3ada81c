"""The minimum-time synchronized transition T* (icrsync_cli/optimum.py, docs/optimum.md).

The symbolic angle map that CasADi differentiates is checked against the numpy
kinematics (angles, rates J q̇ and accelerations J q̈ + g, eq. 1-4); a small solve
against the per-wheel bound and ``to``'s own plan; the shipped table against the
suite it claims to cover; and ``compare`` prints the ratio to T* from that table.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from icrsync_cli.core import kinematics as kin
from icrsync_cli.core.model import POINT_TURN, SteeringLimits, Wheel
from icrsync_cli.core.to_options import TOOptions
from icrsync_cli.core.to_plan import plan_transition
from icrsync_cli.inputs.config import default_rover, load_sequence, load_suite
from icrsync_cli.report.optimum_table import (
    DEFAULT_TABLE,
    load_table,
    rover_key,
    sequence_optimum,
    transition_id,
)

ca = pytest.importorskip("casadi")
from icrsync_cli import optimum as om  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ROVER = default_rover()
P = ROVER.positions
LIMITS = ROVER.steering

coord = st.floats(-2.0, 2.0)


@settings(max_examples=60, deadline=None)
@given(
    wheels=st.lists(st.tuples(coord, coord), min_size=3, max_size=8),
    chart=st.sampled_from(kin.CHARTS),
    q=st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
    v=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    a=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
)
def test_symbolic_map_matches_numpy_kinematics(wheels, chart, q, v, a) -> None:
    """eq. 1-4: the CasADi angles, J q̇ and J q̈ + g equal kinematics.py's."""
    positions = np.array(wheels, float)
    q = np.array(q)
    if chart == kin.UNISPHERE:
        assume(0.1 < q[0] < math.pi - 0.1)
    U, W = kin.chart_axis_terms(positions, q[0], q[1], chart)
    assume(np.all(np.abs(W) > 1e-3) and np.all(np.hypot(U, W) > 1e-2))
    sides = np.sign(W)
    f = om.wheel_rates_function(positions, chart, sides, 0.0)
    s, omega, alpha, side, _ = (np.asarray(x).ravel() for x in f(q, np.array(v), np.array(a)))
    J, g = kin.jacobian_and_second_order(positions, q, np.array(v), chart)
    np.testing.assert_allclose(s, kin.steering_angles(positions, q, chart), atol=1e-12)
    scale = 1.0 + np.max(np.abs(J)) + np.max(np.abs(g))
    np.testing.assert_allclose(omega, J @ np.array(v), atol=1e-9 * scale)
    np.testing.assert_allclose(alpha, J @ np.array(a) + g, atol=1e-9 * scale * scale)
    assert np.all(side > 0.0)


def test_frontier_crossing_is_refused() -> None:
    """Point turn from inside the strip to outside it: a wheel would pass its stop."""
    q0, q1 = np.array([0.0, 0.0]), np.array([0.0, 1.0])
    with pytest.raises(ValueError, match="crosses a frontier"):
        om.frontier_sides(P, q0, q1, kin.CARTESIAN)


@pytest.fixture(scope="module")
def small_solve():
    """(0, 0) → (1, 0) in point turn on 60 intervals (about a second)."""
    q0, q1 = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    options = om.OptimumOptions(nodes=60)
    best, tried = om.solve_transition(P, LIMITS, kin.CARTESIAN, q0, q1, options)
    return q0, q1, best, tried


def test_small_solve_is_feasible_and_between_bounds(small_solve) -> None:
    """T* lies between the per-wheel bound (which ignores synchronization) and the
    time of to's plan (a feasible synchronized transition under its margins); the
    dense check, with the numpy kinematics between the nodes, keeps both limits."""
    q0, q1, best, tried = small_solve
    assert best is not None and len(tried) >= 3
    bound = om.per_wheel_bound(P, LIMITS, kin.CARTESIAN, q0, q1)
    plan = plan_transition(P, LIMITS, kin.CARTESIAN, q0, np.zeros(2), q1, TOOptions())
    assert bound < best.total_time < plan.total_time
    assert best.check.rate_ratio <= 1.0 + om.DENSE_TOLERANCE
    assert best.check.accel_ratio <= 1.0 + om.DENSE_TOLERANCE
    assert max(best.check.rate_ratio, best.check.accel_ratio) > 0.999  # time-optimal: on a limit
    assert best.check.problem is None
    assert 0.0 < best.check.arrival_s < best.total_time
    # The solution starts and ends at rest on the right ICRs.
    np.testing.assert_allclose(best.q[0], q0, atol=1e-9)
    np.testing.assert_allclose(best.q[-1], q1, atol=1e-9)
    np.testing.assert_allclose(best.qdot[[0, -1]], 0.0, atol=1e-12)


def test_dense_check_catches_a_faster_clock(small_solve) -> None:
    """The same path run 2% faster breaks a limit, and the check says so (it is not
    a restatement of the solver's constraints)."""
    _, q1, best, _ = small_solve
    k = 1.02
    check = om.dense_check(
        P, LIMITS, kin.CARTESIAN, q1, best.total_time / k, best.q, best.qdot * k,
        best.qddot * k * k, om.OptimumOptions(nodes=60),
    )  # fmt: skip
    assert max(check.rate_ratio, check.accel_ratio) > 1.01


def test_shipped_table_covers_the_suite() -> None:
    """docs/optimum.json holds a verified T* for every transition of the shipped suite
    on the shipped rover, each above its bound."""
    table = load_table(DEFAULT_TABLE)
    raw = json.loads(DEFAULT_TABLE.read_text())
    for rover_file in (None,):
        for path in load_suite(ROOT / "sequences" / "transitions.yaml"):
            override = None if rover_file is None else ROOT / rover_file
            seq, rover, _ = load_sequence(path, rover_override=override)
            entry = raw["rovers"][rover_key(rover)]["transitions"]
            values = sequence_optimum(table, rover, seq)
            for i, (prev, ev) in enumerate(zip(seq.events, seq.events[1:], strict=False)):
                if prev.icr == ev.icr:
                    continue
                row = entry[transition_id(seq.mode, prev.icr, ev.icr)]
                assert row["bound_s"] <= row["t_star_s"] * (1 + 1e-9)
                assert row["t_star_arrival_s"] < row["t_star_s"]
                assert max(row["rate_ratio"], row["accel_ratio"]) <= 1 + om.DENSE_TOLERANCE
                assert values[i + 1] == row["t_star_arrival_s"]


def test_rover_key_ignores_names_and_order_but_not_limits() -> None:
    flipped = replace(
        ROVER, name="other", wheels=tuple(Wheel(w.name + "x", w.x, w.y) for w in ROVER.wheels[::-1])
    )
    assert rover_key(flipped) == rover_key(ROVER)
    slower = replace(ROVER, steering=SteeringLimits(0.15, LIMITS.max_accel))
    assert rover_key(slower) != rover_key(ROVER)


def test_foreign_or_missing_table_gives_no_ratio(tmp_path: Path) -> None:
    assert load_table(tmp_path / "absent.json") == {}
    (tmp_path / "t.json").write_text(json.dumps({"format": 99, "rovers": {"x": 1}}))
    assert load_table(tmp_path / "t.json") == {}
    seq, rover, _ = load_sequence(ROOT / "sequences" / "transitions_point_turn.yaml")
    assert all(v is None for v in sequence_optimum({}, rover, seq))


def test_compare_prints_ratio_to_t_star(tmp_path: Path) -> None:
    """compare ss on the point-turn suite: every transition started at rest has a
    T* column and an arrival/T* ratio."""
    from icrsync_cli.cli import main

    result = CliRunner().invoke(
        main,
        [
            "compare", "ss", "--sequence", str(ROOT / "sequences/transitions_point_turn.yaml"),
            "--out-dir", str(tmp_path), "--no-figures",
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "arrival/T*" in result.output and "dist. lost m" in result.output
    seq, rover, _ = load_sequence(ROOT / "sequences/transitions_point_turn.yaml")
    known = [v for v in sequence_optimum(load_table(), rover, seq) if v is not None]
    for v in known:
        assert f"{v:.2f}" in result.output
    assert POINT_TURN in seq.mode
