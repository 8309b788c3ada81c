"""Readable figures (per-row scales, arrows, log bars, labels) and compare's variants,
progress and stale-file handling, on short real runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from icrsync_cli.cli import main
from icrsync_cli.experiment import CONTROLLER_OPTIONS, RunRequest, execute
from icrsync_cli.inputs.config import load_sequence
from icrsync_cli.inputs.variants import VariantError, file_tag, parse_variant
from icrsync_cli.report import plotting

ROOT = Path(__file__).resolve().parent.parent
ROVER = (ROOT / "configs" / "exomars.yaml").as_posix()


def _sequence(tmp: Path, mode: str) -> Path:
    events = (
        "  - {t: 1, icr: [0.0, 0.0], speed: 0.0}\n  - {t: 2, icr: [1.0, 0.0], speed: 0.01}\n"
        if mode == "point_turn"
        else "  - {t: 1, icr: [0.0, .inf], speed: 0.02}\n"
        "  - {t: 2, icr: [0.92, 1.09], speed: 0.02}\n"
    )
    path = tmp / f"short_{mode}.yaml"
    path.write_text(
        f"name: short_{mode}\nmode: {mode}\nrover: {ROVER}\nduration: 16\nevents:\n{events}"
    )
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("runs")
    out = {}
    for mode in ("point_turn", "ackermann"):
        seq, rover, _ = load_sequence(_sequence(tmp, mode))
        for ctrl in ("sm", "nm"):
            path = tmp / f"{mode}_{ctrl}.mcap"
            execute(RunRequest(seq, rover, ctrl, out=path))
            out[(mode, ctrl)] = path
    return out


def _figures(monkeypatch):
    """Capture the Figure objects that plotting saves."""
    figs = {}
    save = plotting._save

    def keep(fig, out_dir, stem, fmt, dpi):
        figs[stem] = fig
        return save(fig, out_dir, stem, fmt, dpi)

    monkeypatch.setattr(plotting, "_save", keep)
    return figs


def test_no_potential_field_for_ackermann_and_progress(logs, tmp_path):
    seen = []
    ack = plotting.plot_logs([logs[("ackermann", "sm")]], tmp_path / "a", progress=seen.append)
    assert [p.stem for p in ack] == [s for s in plotting.FIGURES if s != "potential_field"]
    assert seen == ack
    pt = plotting.plot_logs([logs[("point_turn", "sm")]], tmp_path / "p")
    assert [p.stem for p in pt] == list(plotting.FIGURES)


def test_rmse_rows_scale_to_their_own_data(logs, tmp_path, monkeypatch):
    """SM's 0.001° and NM's degrees both show: each row has its own y range."""
    figs = _figures(monkeypatch)
    plotting.plot_logs([logs[("point_turn", "sm")], logs[("point_turn", "nm")]], tmp_path)
    for stem in ("steering_rmse", "lateral_forces"):
        sm_ax, nm_ax = (ax for ax in figs[stem].axes if ax.get_title())
        assert sm_ax.get_ylim()[1] < 0.2 * nm_ax.get_ylim()[1], stem
    angles = [ax for ax in figs["steering_angles"].axes if ax.get_title()]
    assert angles[0].get_ylim() == angles[1].get_ylim()  # angles compare on one scale


def test_icr_path_has_direction_arrows(logs, tmp_path, monkeypatch):
    from matplotlib.quiver import Quiver

    figs = _figures(monkeypatch)
    plotting.plot_logs([logs[("point_turn", "nm")]], tmp_path)
    (ax,) = figs["icr_path"].axes
    arrows = [c for c in ax.collections if isinstance(c, Quiver)]
    assert arrows and len(arrows[0].U) >= 1
    u, v = np.asarray(arrows[0].U)[0], np.asarray(arrows[0].V)[0]
    assert u > 0 and abs(v) < abs(u)  # the ICR moves from (0, 0) toward (1, 0)


def test_bars_are_log_scale_with_every_value(tmp_path, monkeypatch):
    figs = _figures(monkeypatch)
    cells = [
        {
            "sequence": "s",
            "controller": c,
            "rmse_mean_deg": v,
            "rmse_max_deg": 10 * v,
            "lateral_force_mean_n": v,
            "drive_effort": 100.0,
        }
        for c, v in (("sm", 0.0005), ("nm", 4.6), ("to", 0.002))
    ]
    plotting.plot_comparison(cells, tmp_path)
    ax = figs["compare_rmse"].axes[0]
    assert ax.get_yscale() == "log"
    assert {"0.0005", "4.6", "0.002"} <= {t.get_text() for t in ax.texts}  # bar labels
    assert ax.get_ylim()[0] < 0.0005 < 4.6 < ax.get_ylim()[1]
    legend = [t.get_text() for t in figs["compare_rmse"].axes[1].get_legend().get_texts()]
    assert legend == ["SM (synchronized)", "NM (naive)", "TO (time-optimal)"]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("sm", ("sm", "sm", {})),
        ("sm:saturation=paper", ("sm:saturation=paper", "sm", {"saturation": "paper"})),
        ("to:fault_detection=off", ("to:fault_detection=off", "to", {"fault_detection": False})),
        (
            "sm:estimator=off,fault_detection=on",
            (
                "sm:estimator=off,fault_detection=on",
                "sm",
                {"estimator": False, "fault_detection": True},
            ),
        ),
    ],
)
def test_parse_variant(text, expected):
    assert parse_variant(text, CONTROLLER_OPTIONS) == expected
    assert "/" not in file_tag(text) and ":" not in file_tag(text)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("xx", "unknown controller"),
        ("nm:saturation=paper", "takes no options"),
        ("sm:nosuch=1", "no option 'nosuch'"),
        ("sm:fault_detection=maybe", "on or off"),
        ("sm:margin=0.2", "no option 'margin'"),  # rerun could not replay it
        ("sm:saturation=best", "one of polygon, paper"),
        ("sm:saturation", "key=value"),
    ],
)
def test_bad_variants(text, match):
    with pytest.raises(VariantError, match=match):
        parse_variant(text, CONTROLLER_OPTIONS)


def test_labels_are_consistent():
    assert plotting.controller_label("to") == "TO (time-optimal)"
    assert plotting.controller_label("sm:saturation=paper") == "SM (synchronized) saturation=paper"
    assert plotting.controller_label("sm", {"fault_detection": False}) == (
        "SM (synchronized) fault_detection=off"
    )


def test_compare_variants_fresh_folder_and_progress(tmp_path):
    out = tmp_path / "cmp"
    pt, ack = _sequence(tmp_path, "point_turn"), _sequence(tmp_path, "ackermann")
    runner = CliRunner()
    first = runner.invoke(
        main,
        [
            "compare",
            "sm",
            "sm:saturation=paper",
            "--sequence",
            str(ack),
            "--out-dir",
            str(out),
            "--no-per-transition",
        ],
    )
    assert first.exit_code == 0, first.output
    assert "figure: " in first.stderr  # progress while drawing
    cells = json.loads((out / "summary.json").read_text())["cells"]
    assert [c["controller"] for c in cells] == ["sm", "sm:saturation=paper"]
    variant_log = out / "short_ackermann_sm-saturation-paper.mcap"
    assert variant_log.is_file()
    # The variant's options are in the log, and rerun replays them byte for byte.
    again = runner.invoke(main, ["rerun", str(variant_log), "--out", str(tmp_path / "re.mcap")])
    assert again.exit_code == 0 and "identical: yes" in again.output, again.output
    (out / "notes.txt").write_text("mine")
    second = runner.invoke(
        main,
        ["compare", "nm", "--sequence", str(pt), "--out-dir", str(out), "--no-figures"],
    )
    assert second.exit_code == 0, second.output
    left = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    assert left == ["notes.txt", "short_point_turn_nm.mcap", "summary.json"]


@pytest.mark.parametrize("args", [[], ["compare"], ["compare", "sm:nosuch=1"], ["run"]])
def test_usage_errors_are_one_line(args):
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr


def test_debug_is_accepted_after_the_subcommand(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nmode: point_turn\nevents: 3\n")
    for args in (["--debug", "run", str(bad)], ["run", str(bad), "--debug"]):
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 2, result.output
        assert "Traceback" in result.stderr, args
