"""The README's and the docs' generated blocks are what scripts/make_results.py writes.

Every block between ``<!-- make_results:NAME -->`` markers must equal
``docs/generated/NAME.md``, and rebuilding a fast section must reproduce its file,
so a number typed into a block, or a generated file left stale after a behaviour
change, fails here.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

sys.path.insert(0, str(ROOT / "scripts"))
import results  # noqa: E402

SECTIONS = results.load_sections()


@pytest.mark.parametrize("doc", results.INCLUDERS, ids=lambda p: p.name)
def test_every_block_equals_its_generated_file(doc):
    assert results.stale_blocks(doc.read_text(encoding="utf-8")) == []


def test_every_section_has_a_file_and_is_included():
    included = {
        name for doc in results.INCLUDERS for name, _ in results.blocks(doc.read_text("utf-8"))
    }
    for name in SECTIONS:
        assert results.generated_path(name).exists(), f"run scripts/make_results.py --only {name}"
        assert name in included, f"section {name} is included by no document"
    assert included <= set(SECTIONS), "a block names no section"


def test_a_changed_number_in_a_block_is_caught():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    name, body = results.blocks(text)[0]
    digit = next(ch for ch in body if ch.isdigit())
    tampered = text.replace(body, body.replace(digit, str((int(digit) + 1) % 10), 1), 1)
    assert results.stale_blocks(tampered) == [name]
    unclosed = text.replace(f"<!-- /make_results:{name} -->", "", 1)
    assert f"{name} (unclosed)" in results.stale_blocks(unclosed)


def test_splice_restores_a_tampered_block():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    name, body = results.blocks(text)[0]
    assert results.splice(text.replace(body, "hand-typed 1.23°\n", 1)) == text


@pytest.fixture(scope="module")
def shared_runs(tmp_path_factory):
    """One cache of runs for the fast sections, as one make_results invocation has."""
    return results.Context(tmp_path_factory.mktemp("results-logs"))


@pytest.mark.parametrize("name", sorted(n for n, s in SECTIONS.items() if s.cost == "fast"))
def test_fast_sections_regenerate_to_their_files(name, shared_runs):
    built = results.build([name], shared_runs)[name]
    assert built == results.generated_path(name).read_text(encoding="utf-8"), (
        f"docs/generated/{name}.md is stale: run python scripts/make_results.py --only {name}"
    )
