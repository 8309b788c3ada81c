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
