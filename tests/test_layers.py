"""The layering rule: the pure core never imports I/O, CLI or plotting libraries."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "icrsync_cli"
CORE = [
    "model",
    "kinematics",
    "controllers",
    "estimation",
    "actuators",
    "contact",
    "simulation",
    "tracking",
    "optimal",
]
FORBIDDEN_LIBRARIES = {"click", "yaml", "mcap", "matplotlib"}
FORBIDDEN_PROJECT = {"config", "logio", "cli", "plotting", "recording", "experiment"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from .x import y
                found.add("icrsync_cli." + (node.module or ""))
            else:
                found.add(node.module or "")
    return found


@pytest.mark.parametrize("module", CORE)
def test_core_module_imports_no_io(module):
    """Pure core modules import no click/yaml/mcap/matplotlib and no edge module."""
    imports = _imports(PACKAGE / f"{module}.py")
    for name in imports:
        top = name.split(".")[0]
        assert top not in FORBIDDEN_LIBRARIES, f"{module} imports {name}"
        if top == "icrsync_cli" and "." in name:
            assert name.split(".")[1] not in FORBIDDEN_PROJECT, f"{module} imports {name}"


def test_the_rule_detects_a_violation(tmp_path):
    """The checker itself can fail: a file importing yaml is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy\nfrom yaml import safe_load\nfrom .config import x\n")
    imports = _imports(bad)
    assert "yaml" in imports and "icrsync_cli.config" in imports


def test_importing_the_core_loads_no_io_library():
    """At run time too: importing every core module pulls in none of them."""
    code = (
        "import sys\n"
        + "".join(f"import icrsync_cli.{m}\n" for m in CORE)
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
