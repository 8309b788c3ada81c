"""Tests of icrsync_cli.report.plotting on small synthetic MCAP logs.

The logs are written with the plain ``mcap`` writer (JSON messages, jsonschema
schemas), independent of ``logio.LogWriter``.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from icrsync_cli.report.plotting import FIGURES, PlotError, plot_comparison, plot_logs

WHEELS = [
    ("FL", 0.68, 0.60),
    ("FR", 0.68, -0.60),
    ("CL", 0.0, 0.60),
    ("CR", 0.0, -0.60),
    ("RL", -0.68, 0.60),
    ("RR", -0.68, -0.60),
]
POS = np.array([[x, y] for _, x, y in WHEELS])
ROVER = {
    "name": "test-rover",
    "wheels": [{"name": n, "x": x, "y": y} for n, x, y in WHEELS],
    "steering": {"max_rate": 0.16, "max_accel": 0.0302, "min_angle": -1.57, "max_angle": 1.57},
    "controller": {"rate_hz": 5, "kv": 1.0, "ka": 4.0, "repulsion": 0.5},
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------- fixtures


def _angles(n: np.ndarray) -> np.ndarray:
    """Steering angles (rad, in [-pi/2, pi/2]) whose axes pass through the ICR ``n``."""
    # Wheel axis (-sin a, cos a) parallel to c - p, homogeneously: (n_xy - n_z p).
    d = n[:2][None, :] - n[2] * POS
    a = np.arctan2(-d[:, 0], d[:, 1])
    return (a + math.pi / 2) % math.pi - math.pi / 2


def _n(x: float, y: float) -> np.ndarray:
    if not (math.isfinite(x) and math.isfinite(y)):
        v = np.array([0.0 if math.isfinite(x) else math.copysign(1, x), 1.0, 0.0])
        return v / np.linalg.norm(v)
    v = np.array([x, y, 1.0])
    return v / np.linalg.norm(v)


def _xy(v: float) -> float | None:
    return v if math.isfinite(v) else None


class _Log:
    """Minimal MCAP JSON log writer for the tests."""

    def __init__(self, path: Path, chunk_size: int = 1024 * 1024) -> None:
        self.fh = open(path, "wb")  # noqa: SIM115 - closed in close()
        self.w = Writer(self.fh, chunk_size=chunk_size)
        self.w.start(profile="", library="test")
        self.channels: dict[str, int] = {}
        self.schema = self.w.register_schema(
            "test", "jsonschema", json.dumps({"type": "object"}).encode()
        )

    def meta(self, name: str, data: dict) -> None:
        self.w.add_metadata(name, data)

    def msg(self, topic: str, m: dict) -> None:
        cid = self.channels.get(topic)
        if cid is None:
            cid = self.channels[topic] = self.w.register_channel(topic, "json", self.schema)
        ns = round(m["t"] * 1e9)
        self.w.add_message(cid, ns, json.dumps(m).encode(), ns)

    def close(self) -> None:
        self.w.finish()
        self.fh.close()


def write_log(
    path: Path,
    controller: str = "sm",
    mode: str = "point_turn",
    events: list[tuple[float, float, float]] | None = None,
    duration: float = 6.0,
    contact: bool = True,
    steering: bool = True,
    meta_name: str = "icrsync.run",
    seed: int = 0,
    chunk_size: int = 1024 * 1024,
) -> Path:
    """A synthetic run: the ICR moves toward each event's target, wheels slightly off."""
    if events is None:
        events = [(0.5, 0.0, 0.0), (1.0, 1.0, 0.3), (3.5, -1.0, -0.3)]
    rng = np.random.default_rng(seed)
    seq = {
        "name": mode,
        "mode": mode,
        "events": [
            {
                "t": t,
                "icr": [x if math.isfinite(x) else None, y if math.isfinite(y) else "inf"],
                "speed": 0.01,
            }
            for t, x, y in events
        ],
        "duration": duration,
    }
    log = _Log(path, chunk_size)
    log.meta(
        meta_name,
        {
            "version": "0.1.0",
            "controller": controller,
            "seed": str(seed),
            "wheels": json.dumps([w[0] for w in WHEELS]),
            "rover": json.dumps(ROVER),
            "sequence": json.dumps(seq),
        },
    )
    n_cur = _n(0.0, 0.0) if mode == "point_turn" else _n(0.0, math.inf)
    ev = 0
    dt = 0.2
    for k in range(int(round(duration / dt)) + 1):
        t = round(k * dt, 9)
        while ev < len(events) and events[ev][0] <= t + 1e-9:
            _, x, y = events[ev]
            target = _n(x, y)
            if not (math.isfinite(x) and math.isfinite(y)):
                x = y = math.inf  # at infinity: both null
            log.msg(
                "/events",
                {
                    "t": t,
                    "x": _xy(x),
                    "y": _xy(y),
                    "n": target.tolist(),
                    "speed": 0.01,
                    "mode": mode,
                },
            )
            log.msg("/icr/target", {"t": t, "x": _xy(x), "y": _xy(y), "n": target.tolist()})
            ev += 1
        if ev:
            gain = 0.25 if controller == "sm" else 0.4
            tx, ty = events[ev - 1][1], events[ev - 1][2]
            if mode == "point_turn":  # move in the plane, pulled toward y = 0 (SM)
                x, y = n_cur[0] / n_cur[2], n_cur[1] / n_cur[2]
                pull = 0.1 * y if controller == "sm" else 0.0
                n_cur = _n(x + gain * (tx - x), y + gain * (ty - y) - pull)
            else:  # move on the sphere, through infinity if need be
                target = _n(tx, ty)
                if target @ n_cur < 0:
                    target = -target
                n_cur = n_cur + gain * (target - n_cur)
                n_cur /= np.linalg.norm(n_cur)
        base = _angles(n_cur)
        err = 0.02 * rng.standard_normal(len(WHEELS)) * (1.0 if controller == "nm" else 0.3)
        angle = base + err
        if steering:
            log.msg("/steering/actual", {"t": t, "angle": angle.tolist(), "rate": [0.0] * 6})
            log.msg("/steering/measured", {"t": t, "angle": angle.tolist(), "rate": [0.0] * 6})
        log.msg("/sync", {"t": t, "n": n_cur.tolist(), "rmse": float(np.sqrt(np.mean(err**2)))})
        if contact:
            lat = (200.0 * err + rng.normal(0, 0.5, 6)).tolist()
            log.msg("/contact/forces", {"t": t, "lateral": lat, "longitudinal": [1.0] * 6})
        log.msg("/drive/command", {"t": t, "speed": [0.01] * 6})
    log.close()
    return path


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture
def sm_log(tmp_path):
    return write_log(tmp_path / "sm.mcap", controller="sm")


@pytest.fixture
def nm_log(tmp_path):
    return write_log(tmp_path / "nm.mcap", controller="nm", seed=1, meta_name="run")


# --------------------------------------------------------------------------- plot_logs


def test_one_png_file_per_figure(sm_log, tmp_path):
    out = tmp_path / "fig"
    paths = plot_logs([sm_log], out)
    assert [p.name for p in paths] == [f"{s}.png" for s in FIGURES]
    for p in paths:
        assert p.parent == out and p.is_file()
        w, h = png_size(p)
        assert w >= 800 and h >= 400, (p.name, w, h)


def test_png_readable_by_matplotlib(sm_log, tmp_path):
    import matplotlib.image as mpimg

    for p in plot_logs([sm_log], tmp_path / "fig"):
        img = mpimg.imread(p)
        assert img.ndim == 3 and img.shape[1] >= 800
        # Not a blank canvas.
        assert float(np.std(img[..., :3])) > 0.01, p.name


def test_dpi_scales_size(sm_log, tmp_path):
    w150, _ = png_size(plot_logs([sm_log], tmp_path / "a", dpi=150)[0])
    w75, _ = png_size(plot_logs([sm_log], tmp_path / "b", dpi=75)[0])
    assert w150 == pytest.approx(2 * w75, rel=0.02)


@pytest.mark.parametrize(("fmt", "magics"), [("svg", (b"<?xml", b"<svg")), ("pdf", (b"%PDF",))])
def test_vector_formats(sm_log, tmp_path, fmt, magics):
    paths = plot_logs([sm_log], tmp_path / fmt, fmt=fmt)
    assert len(paths) == len(FIGURES)
    for p in paths:
        assert p.suffix == f".{fmt}"
        assert p.read_bytes().lstrip().startswith(magics), p.name


def test_bad_format(sm_log, tmp_path):
    with pytest.raises(PlotError, match="format"):
        plot_logs([sm_log], tmp_path, fmt="bmp")


def test_deterministic_png(sm_log, tmp_path):
    a = plot_logs([sm_log], tmp_path / "a")
    b = plot_logs([sm_log], tmp_path / "b")
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes(), pa.name


@pytest.mark.parametrize("fmt", ["svg", "pdf"])
def test_deterministic_vector(sm_log, tmp_path, fmt):
    a = plot_logs([sm_log], tmp_path / "a", fmt=fmt)
    b = plot_logs([sm_log], tmp_path / "b", fmt=fmt)
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes(), pa.name


def test_two_logs_stack_time_series(sm_log, nm_log, tmp_path):
    one = {p.stem: png_size(p) for p in plot_logs([sm_log], tmp_path / "one")}
    two = {p.stem: png_size(p) for p in plot_logs([sm_log, nm_log], tmp_path / "two")}
    for stem in ("steering_angles", "steering_rates", "steering_rmse", "lateral_forces"):
        assert two[stem][1] > 1.8 * one[stem][1], stem
        assert two[stem][0] == one[stem][0]
    # Overlaid, not stacked.
    assert two["icr_path"] == one["icr_path"]
    assert two["potential_field"] == one["potential_field"]


def test_without_contact_forces(tmp_path):
    log = write_log(tmp_path / "nocontact.mcap", contact=False)
    paths = plot_logs([log], tmp_path / "fig")
    assert len(paths) == len(FIGURES)
    w, h = png_size(tmp_path / "fig" / "lateral_forces.png")
    assert w >= 800 and h >= 400


def test_contact_model_labels(sm_log, tmp_path, monkeypatch):
    """The lateral-force figures say they come from a contact model."""
    import icrsync_cli.report.plotting as plotting

    saved = []
    real = plotting._save

    def spy(fig, out_dir, stem, fmt, dpi):
        texts = [fig.get_suptitle()] + [
            t for ax in fig.axes for t in (ax.get_title(), ax.get_ylabel())
        ]
        texts += [t.get_text() for ax in fig.axes for t in ax.texts]
        saved.append((stem, " ".join(texts)))
        return real(fig, out_dir, stem, fmt, dpi)

    monkeypatch.setattr(plotting, "_save", spy)
    log2 = write_log(tmp_path / "nocontact.mcap", contact=False, controller="nm")
    plot_logs([sm_log, log2], tmp_path / "fig")
    texts = dict(saved)
    assert "contact model" in texts["lateral_forces"]
    assert "no contact-model data in this log" in texts["lateral_forces"]
    assert "SM" in texts["steering_angles"] and "NM" in texts["steering_angles"]
    assert "(deg)" in texts["steering_angles"] and "(deg)" in texts["steering_rmse"]
    assert "(N)" in texts["lateral_forces"]
    plot_comparison(_cells(), tmp_path / "cmp")
    texts = dict(saved)
    assert "contact model" in texts["compare_lateral_force"]


def test_icr_at_infinity(tmp_path):
    """Ackermann log through straight motion: nulls in x/y, n_z = 0 in /sync."""
    log = write_log(
        tmp_path / "ack.mcap",
        mode="ackermann",
        events=[(0.5, 0.0, math.inf), (1.5, 0.0, 0.7), (3.5, 0.0, -0.7), (5.0, 0.0, math.inf)],
        duration=7.0,
    )
    from icrsync_cli.logs.logio import read_log

    data = read_log(log)
    assert data.topics["/events"][0]["x"] is None
    assert data.topics["/sync"][0]["n"][2] == 0.0
    paths = plot_logs([log], tmp_path / "fig")
    # Every figure but the potential field, which exists for point turns only.
    assert [p.stem for p in paths] == [s for s in FIGURES if s != "potential_field"]
    for p in paths:
        png_size(p)


def test_sequence_json_with_string_infinity(tmp_path):
    """Sequence metadata may carry "inf" strings; without /events they give targets."""
    log = write_log(
        tmp_path / "ack.mcap",
        mode="ackermann",
        events=[(0.5, 0.0, math.inf), (1.5, 0.0, 0.7)],
        duration=3.0,
    )
    from icrsync_cli.report import plotting

    run = plotting._load(log)
    assert run.mode == "ackermann"
    target, found = run.field_target()
    assert not found and tuple(target) == (1.0, 0.3)


def test_potential_field_target(sm_log):
    from icrsync_cli.report import plotting

    run = plotting._load(sm_log)
    target, found = run.field_target()
    assert found and target.tolist() == [1.0, 0.3]  # first point-turn target off the origin
    assert run.repulsion == 0.5
    assert run.wheels == ["FL", "FR", "CL", "CR", "RL", "RR"]


def test_truncated_log_still_plots(tmp_path):
    # Small chunks, so that a prefix of the file holds complete chunks.
    data = write_log(tmp_path / "full.mcap", chunk_size=2048).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    from icrsync_cli.logs.logio import LogTruncatedWarning
    from icrsync_cli.report import plotting

    with pytest.warns(LogTruncatedWarning):  # left to the caller to report
        run = plotting._load(cut)
    assert run.truncated and len(run.t_angle) > 0
    with pytest.warns(LogTruncatedWarning):
        paths = plot_logs([cut], tmp_path / "fig")
    assert len(paths) == len(FIGURES)


def test_missing_steering_topic(tmp_path):
    log = write_log(tmp_path / "nosteer.mcap", steering=False)
    with pytest.raises(PlotError, match="/steering/actual") as exc:
        plot_logs([log], tmp_path / "fig")
    assert "\n" not in str(exc.value)
    assert not (tmp_path / "fig" / "steering_angles.png").exists()


def test_not_a_log(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello")
    with pytest.raises(PlotError):
        plot_logs([bad], tmp_path / "fig")
    with pytest.raises(PlotError, match="no such"):
        plot_logs([tmp_path / "missing.mcap"], tmp_path / "fig")
    with pytest.raises(PlotError):
        plot_logs([], tmp_path / "fig")


def test_time_marks():
    from icrsync_cli.report.plotting import _time_marks

    t = np.arange(0.0, 6.01, 0.2)
    idx = _time_marks(t, 2.0)
    np.testing.assert_allclose(t[idx], [0.0, 2.0, 4.0, 6.0], atol=1e-9)


def test_clip_infinity():
    from icrsync_cli.report.plotting import _clip

    xy = np.array([[0.5, 0.5], [np.nan, np.nan], [10.0, 0.0], [-1.0, 2.9]])
    out = _clip(xy, 3.0)
    assert np.isfinite(out[0]).all() and np.isfinite(out[3]).all()
    assert np.isnan(out[1]).all() and np.isnan(out[2]).all()


# --------------------------------------------------------------------------- comparison


def _cells():
    out = []
    for seq in ("point_turn", "ackermann"):
        for ctrl, f in (("sm", 1.0), ("nm", 1.4)):
            out.append(
                {
                    "sequence": seq,
                    "controller": ctrl,
                    "rmse_mean_deg": 0.5 * f,
                    "rmse_max_deg": 2.0 * f,
                    "lateral_force_mean_n": 10.0 * f,
                    "drive_effort": 300.0 * f,
                    "arrival_ratio_mean": None if ctrl == "nm" else 1.1,
                    "commands_saturated": 3,
                }
            )
    return out


def test_comparison_bars(tmp_path):
    paths = plot_comparison(_cells(), tmp_path / "cmp")
    assert [p.name for p in paths] == [
        "compare_rmse.png",
        "compare_lateral_force.png",
        "compare_drive_effort.png",
    ]
    for p in paths:
        w, h = png_size(p)
        assert w >= 800 and h >= 400


def test_comparison_none_and_duplicates(tmp_path):
    cells = _cells()
    cells[0] = {**cells[0], "drive_effort": None}
    cells.append({**cells[1], "rmse_mean_deg": 0.9})  # a second seed of one cell
    paths = plot_comparison(cells, tmp_path / "cmp", fmt="svg")
    assert all(p.read_bytes().startswith(b"<?xml") for p in paths)


def test_comparison_spreads_and_percent(tmp_path):
    """Cells as reporting.comparison_cells writes them: *_spread and % of max."""
    cells = [
        {
            **c,
            "rmse_mean_deg_spread": 0.1,
            "drive_effort_spread": 5.0,
            "drive_effort_pct_of_max": 100.0 * c["drive_effort"] / 420.0,
        }
        for c in _cells()
    ]
    paths = plot_comparison(cells, tmp_path / "cmp", fmt="pdf")
    assert [p.read_bytes()[:4] for p in paths] == [b"%PDF"] * 3


def test_comparison_errors(tmp_path):
    with pytest.raises(PlotError):
        plot_comparison([], tmp_path)
    with pytest.raises(PlotError, match="sequence"):
        plot_comparison([{"controller": "sm"}], tmp_path)


# --------------------------------------------------------------------------- imports


def test_only_plotting_imports_matplotlib():
    code = (
        "import sys\n"
        "import icrsync_cli, icrsync_cli.core.kinematics, icrsync_cli.core.controllers, "
        "icrsync_cli.core.simulation, icrsync_cli.logs.logio, icrsync_cli.core.contact, "
        "icrsync_cli.core.estimation, icrsync_cli.core.actuators, icrsync_cli.core.model\n"
        "assert 'matplotlib' not in sys.modules, 'core imported matplotlib'\n"
        "import icrsync_cli.report.plotting\n"
        "assert 'matplotlib' not in sys.modules, 'plotting imports matplotlib eagerly'\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_no_other_module_mentions_matplotlib():
    pkg = Path(__file__).resolve().parents[1] / "icrsync_cli"
    offenders = []
    for p in sorted(pkg.glob("*.py")):
        text = p.read_text(encoding="utf-8")
        if p.name != "plotting.py" and ("import matplotlib" in text or "from matplotlib" in text):
            offenders.append(p.name)
    assert offenders == []
