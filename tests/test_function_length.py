"""Functions stay short: none in the package is over MAX_LINES lines (its signature,
docstring and body), so that each fits in a reader's head.

``ALLOWED`` lists the functions still over the limit, each with its owner's plan; an
entry must go as soon as its function is short (the test fails on a stale entry).
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "icrsync_cli"

MAX_LINES = 80

#: (file below icrsync_cli, qualified name): functions still over MAX_LINES, for their
#: owner to split. None is left.
ALLOWED: set[tuple[str, str]] = set()


def _functions(tree: ast.AST, prefix: str = ""):
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            name = prefix + node.name
            yield name, node
            yield from _functions(node, name + ".")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, prefix + node.name + ".")


def _long_functions() -> dict[tuple[str, str], int]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for name, node in _functions(tree):
            lines = node.end_lineno - node.lineno + 1
            if lines > MAX_LINES:
                out[(path.relative_to(PACKAGE).as_posix(), name)] = lines
    return out


def test_no_function_is_over_the_limit():
    long = {k: v for k, v in _long_functions().items() if k not in ALLOWED}
    assert long == {}, f"functions over {MAX_LINES} lines (split them): {long}"


def test_the_allow_list_names_only_long_functions():
    stale = ALLOWED - set(_long_functions())
    assert not stale, f"now short (or gone): remove from ALLOWED: {sorted(stale)}"


def test_the_scan_sees_a_long_function(tmp_path):
    """The scan counts a method's lines, decorators aside, from its ``def`` to its end."""
    body = "\n".join(f"        x{i} = {i}" for i in range(MAX_LINES))
    tree = ast.parse(f"class C:\n    @staticmethod\n    def f():\n{body}\n")
    ((name, node),) = list(_functions(tree))
    assert name == "C.f" and node.end_lineno - node.lineno + 1 == MAX_LINES + 1
