"""Correct at the edges: inputs the tool accepts must give a correct result or a
one-line error, never a silently wrong one."""

from __future__ import annotations

import math
import re
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from icrsync_cli.core import controllers as ctl

# ---------------------------------------------------------------------------
# --saturation paper respects both ends of the admissible interval (docs/theory.md §4)
# ---------------------------------------------------------------------------


def test_paper_saturation_respects_the_lower_admissible_bound():
    """The issue's example: J = [[1, 0], [0.5, 0]], g = [-1.5, 0], A = 1 and a desired
    magnitude 0.1 along +x. Wheel 0 needs alpha in [0.5, 2.5], wheel 1 in [-2, 2]:
    0.1 would give wheel 0 an acceleration of -1.4; the rule takes 0.5."""
    J = np.array([[1.0, 0.0], [0.5, 0.0]])
    g = np.array([-1.5, 0.0])
    assert ctl.accel_interval_along(J, g, np.array([1.0, 0.0]), 1.0) == pytest.approx((0.5, 2.0))
    a, infeasible = ctl.paper_saturation(J, g, np.array([0.1, 0.0]), 1.0)
    assert not infeasible
    np.testing.assert_allclose(a, [0.5, 0.0])
    assert np.all(np.abs(g + J @ a) <= 1.0 + 1e-12)


def test_paper_saturation_marks_an_empty_interval_infeasible():
    """No magnitude along d is admissible: the period is reported infeasible."""
    J = np.array([[1.0, 0.0], [1.0, 0.0]])
    g = np.array([-1.5, 0.0])
    A = 0.4  # wheel 0 needs alpha in [1.1, 1.9], wheel 1 in [-0.4, 0.4]: disjoint
    lo, hi = ctl.accel_interval_along(J, g, np.array([1.0, 0.0]), A)
    assert lo > hi
    assert ctl.max_accel_along(J, g, np.array([1.0, 0.0]), A) < 0.0
    _, infeasible = ctl.paper_saturation(J, g, np.array([0.1, 0.0]), A)
    assert infeasible


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 8),
    magnitude=st.floats(0.0, 3.0),
    beta=st.floats(-math.pi, math.pi),
)
def test_paper_saturation_never_exceeds_the_limit_without_saying_so(seed, n, magnitude, beta):
    """Any J, any g (up to twice the limit) and any desired acceleration: either every
    wheel's |g_i + J_i a| <= A_max, or the period is flagged infeasible."""
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(n, 2))
    g = rng.uniform(-2.0, 2.0, size=n)
    a_des = magnitude * np.array([math.cos(beta), math.sin(beta)])
    a, infeasible = ctl.paper_saturation(J, g, a_des, 1.0)
    if not infeasible:
        assert np.all(np.abs(g + J @ a) <= 1.0 + 1e-9)
        if magnitude > 1e-12:  # along the desired direction
            cos = float(a @ a_des) / (np.linalg.norm(a) * magnitude + 1e-300)
            assert np.linalg.norm(a) == 0.0 or cos == pytest.approx(1.0, abs=1e-9)


# ---------------------------------------------------------------------------
# Nothing dropped or accepted silently: one-line errors naming file and key
# ---------------------------------------------------------------------------

ROVER_YAML = """\
name: r
wheels:
  - {name: A, x: 0.5, y: 0.4}
  - {name: B, x: 0.5, y: -0.4}
  - {name: C, x: -0.5, y: 0.4}
  - {name: D, x: -0.5, y: -0.4}
steering: {max_rate: 0.3, max_accel: 0.1}
controller: {rate_hz: RATE}
"""

EVENTS = """\
events:
  - {t: 1, icr: [0.0, 0.0], speed: 0.0}
  - {t: LAST, icr: [1.0, 0.0], speed: 0.0}
"""


def _files(tmp_path, sequence, rover=ROVER_YAML, rate="5"):
    (tmp_path / "r.yaml").write_text(rover.replace("RATE", rate))
    seq = tmp_path / "s.yaml"
    seq.write_text(sequence)
    return seq


SILENT_CASES = {
    # A second name: renamed the sequence.
    "duplicate-top-key": (
        "name: a\nmode: point_turn\nrover: r.yaml\nname: b\n" + EVENTS.replace("LAST", "3"),
        "5",
        "s.yaml",
        "name",
        r"duplicate key 'name' at line 4, column 1 \(first at line 1, column 1\)",
    ),
    # {t: 1, t: 2}: t = 2.
    "duplicate-event-key": (
        "name: a\nmode: point_turn\nrover: r.yaml\n" + EVENTS.replace("{t: LAST,", "{t: 2, t: 3,"),
        "5",
        "s.yaml",
        r"events\[1\]\.t",
        "duplicate key 't'",
    ),
    # The event at 4.95 s with duration 5 s at 5 Hz: never dispatched.
    "event-after-last-period": (
        "name: a\nmode: point_turn\nrover: r.yaml\nduration: 5.0\n"
        + EVENTS.replace("LAST", "4.95"),
        "5",
        "s.yaml",
        r"events\[1\]\.t",
        r"after the last control period starts \(4\.8 s",
    ),
    "zero-periods-duration": (
        "name: a\nmode: point_turn\nrover: r.yaml\nduration: 0.01\n"
        "events:\n  - {t: 0.001, icr: [0.0, 0.0], speed: 0.0}\n",
        "5",
        "s.yaml",
        "duration",
        "rounds to none",
    ),
    "zero-periods-rate": (
        "name: a\nmode: point_turn\nrover: r.yaml\n" + EVENTS.replace("LAST", "3"),
        # Gains a loop at 0.01 Hz can be stable with (below 2 rate_hz; config refuses
        # an unstable loop first).
        "0.01, kv: 0.01, ka: 0.01",
        "s.yaml",
        "duration",
        r"rate_hz 0\.01 Hz .* rounds to none",
    ),
}


@pytest.mark.parametrize("case", list(SILENT_CASES))
def test_silently_dropped_or_accepted_inputs_are_errors(tmp_path, case):
    """Each class of the issue's silent inputs is a ConfigError naming file and key."""
    from icrsync_cli.inputs.config import ConfigError, load_sequence

    text, rate, file, key, match = SILENT_CASES[case]
    seq = _files(tmp_path, text, rate=rate)
    with pytest.raises(ConfigError, match=match) as info:
        load_sequence(seq)
    assert info.value.path.endswith(file)
    assert re.fullmatch(key, info.value.key)
    assert "\n" not in str(info.value)


def test_duplicate_key_in_the_rover_file_names_the_rover_file(tmp_path):
    from icrsync_cli.inputs.config import ConfigError, load_sequence

    rover = ROVER_YAML.replace(
        "steering: {max_rate: 0.3,", "steering: {max_rate: 0.3, max_rate: 9,"
    )
    seq = _files(
        tmp_path, "name: a\nmode: point_turn\nrover: r.yaml\n" + EVENTS.replace("LAST", "3"), rover
    )
    with pytest.raises(ConfigError, match="duplicate key 'max_rate'") as info:
        load_sequence(seq)
    assert info.value.path.endswith("r.yaml") and info.value.key == "steering.max_rate"


def test_a_merge_key_and_an_alias_are_not_duplicates(tmp_path):
    """YAML's own repetition (an anchor reused, a ``<<`` merge) is not a duplicate."""
    from icrsync_cli.inputs.config import load_sequence

    text = (
        "name: a\nmode: point_turn\nrover: r.yaml\nevents:\n"
        "  - &e {t: 1, icr: [0.0, 0.0], speed: 0.0}\n"
        "  - {<<: *e, t: 3}\n"
    )
    sequence, _, _ = load_sequence(_files(tmp_path, text))
    assert [e.t for e in sequence.events] == [1.0, 3.0]


@pytest.mark.parametrize(
    "case", ["duplicate-event-key", "event-after-last-period", "zero-periods-rate"]
)
def test_cli_exits_2_with_one_line_and_no_log(tmp_path, case):
    """As a subprocess: exit status 2, one line on stderr naming file and key, no log."""

    text, rate, file, key, _ = SILENT_CASES[case]
    seq = _files(tmp_path, text, rate=rate)
    out = tmp_path / "run.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "icrsync_cli", "run", str(seq), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and file in lines[0] and "Traceback" not in proc.stderr
    assert re.search(key.replace(r"\.", "."), lines[0])
    assert not out.exists()
