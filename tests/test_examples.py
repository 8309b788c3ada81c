"""Shipped examples: package data that works from any folder, and are the repo's files."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from click.testing import CliRunner

from icrsync_cli.cli import main
from icrsync_cli.inputs.config import load_sequence
from icrsync_cli.inputs.examples import copy_examples, examples, resolve_input

ROOT = Path(__file__).resolve().parent.parent
REPO_FILES = sorted([*(ROOT / "sequences").glob("*.yaml"), *(ROOT / "configs").glob("*.yaml")])


def test_the_examples_are_the_repositorys_files():
    """Not copies that drift: the same set of files with the same bytes."""
    shipped = {e.path.name: e.path.read_bytes() for e in examples()}
    assert shipped == {p.name: p.read_bytes() for p in REPO_FILES}
    assert {e.kind for e in examples()} == {"sequences", "configs"}


def test_a_bare_name_is_an_example_only_when_no_such_file_exists(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert (
        resolve_input("point_turn").read_bytes()
        == (ROOT / "sequences/point_turn.yaml").read_bytes()
    )
    assert resolve_input("ackermann.yaml").name == "ackermann.yaml"
    Path("point_turn").write_text("mine")
    assert resolve_input("point_turn") == Path("point_turn")
    assert resolve_input("sub/point_turn") == Path("sub/point_turn")
    assert resolve_input("no_such_example") == Path("no_such_example")


def test_examples_lists_every_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, ["examples"])
    assert result.exit_code == 0, result.output
    names = [line.split()[0] for line in result.output.splitlines()]
    assert names == [e.name for e in examples()]
    assert {"point_turn", "ackermann", "transitions", "exomars"} <= set(names)


def test_copied_examples_load_and_refuse_to_overwrite(tmp_path):
    written = copy_examples(tmp_path / "ex")
    assert sorted(p.name for p in written) == sorted(p.name for p in REPO_FILES)
    for p in written:
        if p.name.startswith(("point_turn", "ackermann", "transitions_")):
            sequence, rover, rover_path = load_sequence(p)
            assert rover_path == (tmp_path / "ex" / "exomars.yaml").resolve()
    again = CliRunner().invoke(main, ["examples", "--copy", str(tmp_path / "ex")])
    assert again.exit_code == 2
    assert len(again.stderr.strip().splitlines()) == 1
    assert "exists already" in again.stderr


def test_run_compare_and_copy_from_an_empty_folder(tmp_path):
    """As a user would, in a folder with no inputs, through the real entry point."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    exe = [sys.executable, "-m", "icrsync_cli"]

    def ok(*args):
        proc = subprocess.run([*exe, *args], cwd=tmp_path, env=env, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout

    ok("run", "point_turn", "--scene-hz", "0")
    assert (tmp_path / "runs" / "point_turn_sm.mcap").is_file()
    ok("compare", "nm", "--no-figures", "--no-per-transition", "--sequence", "ackermann")
    ok("examples", "--copy", "ex")
    ok("run", "ex/point_turn.yaml", "--controller", "nm", "--scene-hz", "0")


def test_the_wheel_carries_the_examples(tmp_path):
    """Build a wheel from a copy of the tree (so no build folder lands in the repo)."""
    src = tmp_path / "src"
    (src / "docs").mkdir(parents=True)
    shutil.copy(ROOT / "docs" / "optimum.json", src / "docs" / "optimum.json")
    for name in ("icrsync_cli", "sequences", "configs", "pyproject.toml", "README.md"):
        target = src / name
        if (ROOT / name).is_dir():
            shutil.copytree(
                ROOT / name, target, symlinks=True, ignore=shutil.ignore_patterns("__pycache__")
            )
        else:
            shutil.copy(ROOT / name, target)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(src),
        ],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        pytest.skip(f"cannot build a wheel here: {proc.stderr.strip()[-200:]}")
    (wheel,) = (tmp_path / "dist").glob("*.whl")
    with zipfile.ZipFile(wheel) as z:
        for p in REPO_FILES:
            member = f"icrsync_cli/examples/{p.parent.name}/{p.name}"
            assert z.read(member) == p.read_bytes(), member
        # The T* table, so that compare prints ratios to T* outside a clone.
        optimum = ROOT / "docs" / "optimum.json"
        assert z.read("icrsync_cli/examples/optimum.json") == optimum.read_bytes()
