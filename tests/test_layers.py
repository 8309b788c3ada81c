"""The layering rule: the pure core never imports I/O, CLI or plotting libraries."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "icrsync_cli"
# The pure core is a folder: every module in it is held to the rule, including new ones.
CORE = sorted(p.stem for p in (PACKAGE / "core").glob("*.py") if p.stem != "__init__")
FORBIDDEN_LIBRARIES = {"click", "yaml", "mcap", "matplotlib"}
# Inside the package the core may import only the core (and the package root's version).
ALLOWED_PROJECT = {"icrsync_cli", "icrsync_cli.core"}


def _imports(path: Path, package: str = "icrsync_cli") -> set[str]:
    """Absolute names of everything ``path`` imports, relative imports resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from .x import y, from ..logs import z
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                found.add(".".join([*base, *([node.module] if node.module else [])]))
            else:
                found.add(node.module or "")
    return found


@pytest.mark.parametrize("module", CORE)
def test_core_module_imports_no_io(module):
    """Pure core modules import no click/yaml/mcap/matplotlib and no edge module."""
    imports = _imports(PACKAGE / "core" / f"{module}.py", package="icrsync_cli.core")
    for name in imports:
        top = name.split(".")[0]
        assert top not in FORBIDDEN_LIBRARIES, f"{module} imports {name}"
        if top == "icrsync_cli":
            assert ".".join(name.split(".")[:2]) in ALLOWED_PROJECT, f"{module} imports {name}"


def test_the_rule_detects_a_violation(tmp_path):
    """The checker itself can fail: a file importing yaml is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy\nfrom yaml import safe_load\nfrom ..inputs.config import x\n")
    imports = _imports(bad, package="icrsync_cli.core")
    assert "yaml" in imports and "icrsync_cli.inputs.config" in imports
    assert "icrsync_cli.inputs" not in ALLOWED_PROJECT


def test_importing_the_core_loads_no_io_library():
    """At run time too: importing every core module pulls in none of them."""
    code = (
        "import sys\n"
        + "".join(f"import icrsync_cli.core.{m}\n" for m in CORE)
        + f"bad = {sorted(FORBIDDEN_LIBRARIES)!r}\n"
        "loaded = [m for m in bad if m in sys.modules]\n"
        "assert not loaded, loaded\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cli_help_does_not_import_matplotlib_or_scipy():
    """Lazy imports: `icrsync --help` stays fast."""
    code = (
        "import sys\nfrom click.testing import CliRunner\nfrom icrsync_cli.cli import main\n"
        "r = CliRunner().invoke(main, ['--help'])\nassert r.exit_code == 0\n"
        "assert 'matplotlib' not in sys.modules and 'scipy' not in sys.modules, "
        "[m for m in ('matplotlib', 'scipy') if m in sys.modules]\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _import_graph() -> dict[str, set[str]]:
    """Every ``icrsync_cli`` module and the package modules it imports (statically, via ast).

    A name imported from a module resolves to its submodule when there is one
    (``from .core import kinematics``), else to the module itself. Imports inside
    functions count too: a lazy import hides a cycle, it does not break it.
    """
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        tree = ast.parse(path.read_text(), filename=str(path))
        edges = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    module = ".".join([*base, *([node.module] if node.module else [])])
                else:
                    module = node.module or ""
                targets = [
                    f"{module}.{alias.name}" if f"{module}.{alias.name}" in paths else module
                    for alias in node.names
                ]
            else:
                continue
            edges.update(t for t in targets if t in paths and t != name)
        graph[name] = edges
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as a list of modules, or None (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_no_import_cycle_among_package_modules():
    """No module of the package imports itself through others (issue 16)."""
    graph = _import_graph()
    assert "icrsync_cli.core.registry" in graph, "the graph must see the package"
    assert "icrsync_cli.core.to_controller" in graph["icrsync_cli.core.registry"]
    assert _find_cycle(graph) is None, " -> ".join(_find_cycle(graph))


def test_the_cycle_finder_finds_a_cycle():
    """The checker itself can fail: a -> b -> c -> a is found, a tree is not."""
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None
