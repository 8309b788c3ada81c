#!/usr/bin/env python
"""Regenerate the numbers and figures of the README and the docs.

Run from anywhere:

    python scripts/make_results.py                 # every section
    python scripts/make_results.py --only table1   # one section (repeatable)
    python scripts/make_results.py --list          # the sections
    python scripts/make_results.py --check         # rebuild, compare, write nothing

Each section writes ``docs/generated/<name>.md``; ``README.md`` and ``docs/*.md``
include it between ``<!-- make_results:NAME -->`` markers, and the script splices
the new text in. The sections live in ``scripts/results/`` (one module per topic);
nothing in a generated block is typed by hand except the paper's published values.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import results  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    sections = results.load_sections()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="SECTION",
        help="regenerate only this section (repeatable, or comma-separated)",
    )
    parser.add_argument("--list", action="store_true", help="list the sections and exit")
    parser.add_argument(
        "--check",
        action="store_true",
        help="rebuild and compare with docs/generated; write nothing; exit 1 if anything differs",
    )
    args = parser.parse_args(argv)
    if args.list:
        for name, s in sorted(sections.items()):
            print(f"{name}  ({s.cost})")
        return 0
    names = [n for item in args.only for n in item.split(",") if n] or sorted(sections)
    unknown = [n for n in names if n not in sections]
    if unknown:
        parser.error(f"unknown section {', '.join(unknown)}; known: {', '.join(sorted(sections))}")
    for name in names:
        print(f"section {name} ...", file=sys.stderr, flush=True)
    texts = results.build(names)
    if args.check:
        stale = [
            n
            for n, t in texts.items()
            if not results.generated_path(n).exists()
            or results.generated_path(n).read_text(encoding="utf-8") != t
        ]
        stale += [
            f"{p.name}: {b}"
            for p in results.INCLUDERS
            for b in results.stale_blocks(p.read_text(encoding="utf-8"))
        ]
        for item in stale:
            print(f"stale: {item}", file=sys.stderr)
        return 1 if stale else 0
    for path in results.write(texts):
        print(f"wrote {path.relative_to(results.ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
