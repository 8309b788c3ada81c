"""Numerical safety at run time: near wheels, frontiers, the equator; non-finite steps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.experiment import NonFiniteError, RunRequest, execute
from icrsync_cli.inputs.config import default_rover, sequence_from_dict
from icrsync_cli.logs.logio import read_log

EDGE_CASES = {
    # Point turn: as close to the frontiers y = ±0.6 and to the wheels as the
    # loaders accept and the potential field allows.
    "point_turn_frontiers": (
        "point_turn",
        [[0.0, 0.0], [0.0, 0.57], [0.66, 0.55], [-0.66, -0.55], [0.0, -0.57], [0.0, 0.0]],
    ),
    # Ackermann: just outside the strip, far out (almost at the equator), through
    # infinity and back.
    "ackermann_edges": (
        "ackermann",
        [[0.0, math.inf], [0.0, 0.62], [0.0, 80.0], [0.7, -0.63], [-0.7, 0.63], [0.0, math.inf]],
    ),
}


def _sequence(mode, icrs, gap=25.0):
    events = [{"t": 1.0 + gap * i, "icr": icr, "speed": 0.0} for i, icr in enumerate(icrs)]
    data = {"name": "edges", "mode": mode, "events": events}
    return sequence_from_dict(data, "edges.yaml", default_rover())


@pytest.mark.parametrize("case", sorted(EDGE_CASES))
@pytest.mark.parametrize("controller", ["sm", "nm"])
def test_edge_targets_stay_finite_and_in_range(case, controller):
    """The controller never divides by zero near a wheel, at a frontier or at the
    equator: every quantity stays finite and every wheel inside its range."""
    mode, icrs = EDGE_CASES[case]
    rover = default_rover()
    sequence = _sequence(mode, icrs)
    ctrl = make_controller(controller, rover, mode)
    result = simulate(rover, sequence, ctrl, np.random.default_rng(0), keep_records=True)
    for rec in result.records:
        for name in ("actual_angle", "actual_rate", "command_rate", "drive_speed", "fit_n"):
            assert np.all(np.isfinite(getattr(rec, name))), (rec.t, name)
        assert np.all(np.abs(rec.actual_angle) <= math.pi / 2 + 1e-12)
        assert math.isfinite(rec.rmse)
    if controller == "sm":
        s = result.summary
        assert s["commands_saturated"] == 0
        assert s["steering_rmse_deg"]["max"] < 1.0


class _Poisoned:
    """Wraps a controller and makes its command non-finite from ``t_bad`` on."""

    def __init__(self, inner, t_bad):
        self.inner = inner
        self.t_bad = t_bad
        self.name = inner.name

    def reset(self, angles, target):
        self.inner.reset(angles, target)

    def set_target(self, target):
        self.inner.set_target(target)

    def step(self, measurement):
        command = self.inner.step(measurement)
        if measurement.t >= self.t_bad:
            rate = command.rate.copy()
            rate[1] = math.nan
            import dataclasses

            command = dataclasses.replace(command, rate=rate)
        return command


def test_non_finite_step_stops_with_a_clear_error_and_keeps_the_log(
    tmp_path, monkeypatch, point_turn_file
):
    """A non-finite value stops the run with an error naming the time and the
    quantity, and the log up to that point is kept, finished and readable."""
    import icrsync_cli.experiment as experiment
    from icrsync_cli.inputs.config import load_sequence

    real = experiment.make_controller
    monkeypatch.setattr(
        experiment, "make_controller", lambda *a, **k: _Poisoned(real(*a, **k), 12.0)
    )
    sequence, rover, _ = load_sequence(point_turn_file)
    out = tmp_path / "poisoned.mcap"
    with pytest.raises(NonFiniteError, match=r"t = 12\.000 s: .*command rate"):
        execute(RunRequest(sequence, rover, "sm", out=out))
    assert out.is_file() and not list(tmp_path.glob("*.part"))
    log = read_log(out)
    assert not log.truncated
    times = [m["t"] for m in log.topics["/steering/actual"]]
    assert times and max(times) == pytest.approx(12.0)


def test_a_run_keeps_blas_to_one_thread():
    """The per-period algebra runs on one BLAS thread, whatever the environment asks:
    threads on 4×4 systems cost more than they save, most on a loaded machine."""
    threadpoolctl = pytest.importorskip("threadpoolctl")

    def blas_threads():
        info = threadpoolctl.threadpool_info()
        return [i["num_threads"] for i in info if i["user_api"] == "blas"]

    seen = []
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        sequence = _sequence("point_turn", [[0.0, 0.0], [1.0, 0.0]], gap=1.0)
        execute(
            RunRequest(sequence, default_rover(), "sm"),
            on_period=lambda done, total: seen.extend(blas_threads()),
        )
        assert blas_threads() == before  # the limit is lifted after the run
    assert seen and set(seen) == {1}
