"""The repository stands alone: what it cites is in it, and it says how it is licensed."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
THEORY = ROOT / "docs" / "theory.md"


def _tracked_text_files() -> list[Path]:
    try:
        names = subprocess.run(
            ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    paths = [ROOT / n for n in names]
    return [
        p
        for p in paths
        if p.is_file()
        and not p.is_symlink()
        and p.suffix in {".py", ".md", ".yaml", ".toml", ".json", ""}
    ]


def test_no_file_cites_a_document_outside_the_repository():
    bad = []
    needles = ("shared" + "/", "MATH" + ".md")  # split, so this file does not match itself
    for path in _tracked_text_files():
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if any(n in line for n in needles):
                bad.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert bad == []


def test_every_theory_section_cited_exists():
    headings = set(re.findall(r"^## (\d+)\. ", THEORY.read_text(encoding="utf-8"), re.M))
    cited = {}
    for path in _tracked_text_files():
        for number in re.findall(r"theory\.md §(\d+)", path.read_text(encoding="utf-8")):
            cited.setdefault(number, path.relative_to(ROOT))
    assert cited, "nothing cites docs/theory.md"
    missing = {n: str(p) for n, p in cited.items() if n not in headings}
    assert missing == {}


def test_every_docs_file_cited_exists():
    missing = set()
    for path in _tracked_text_files():
        for name in re.findall(r"\bdocs/([\w./-]+\.(?:md|json|png))", path.read_text("utf-8")):
            if "NAME" not in name and not (ROOT / "docs" / name).exists():
                missing.add((str(path.relative_to(ROOT)), name))
    assert missing == set()


def test_license_and_runtime_dependencies():
    tomllib = pytest.importorskip("tomllib")
    assert (ROOT / "LICENSE").read_text(encoding="utf-8").startswith("MIT License")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    runtime = {re.split(r"[<>=\[ ]", d)[0] for d in project["dependencies"]}
    assert "pytest" not in runtime
    assert any(d.startswith("pytest") for d in project["optional-dependencies"]["test"])
