"""The shipped examples: the paper's rover and sequences, installed with the package.

They live in ``icrsync_cli/examples/`` (``sequences/*.yaml`` and ``configs/*.yaml``,
the repository's own ``sequences/`` and ``configs/`` folders) and are read through
:mod:`importlib.resources`, so ``icrsync run point_turn`` works from any folder.
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ..files import write_text

#: The example folders, as they are laid out relative to each other (a sequence's
#: ``rover: ../configs/exomars.yaml`` resolves inside the copy too).
KINDS = ("sequences", "configs")


@dataclass(frozen=True)
class Example:
    """One shipped file.

    Attributes
    ----------
    name : str
        The file's stem, e.g. ``point_turn``: what a command line may give instead of
        a path.
    kind : str
        ``sequences`` or ``configs``.
    path : Path
        The installed file.
    summary : str
        The first line of its leading comment.
    """

    name: str
    kind: str
    path: Path
    summary: str


_EXTRACTED: Path | None = None


def _root() -> Path:
    """The examples folder as a real directory (copied out of a zip import if need be)."""
    found = resources.files("icrsync_cli") / "examples"
    if isinstance(found, Path):
        return found
    global _EXTRACTED
    if _EXTRACTED is None:
        _EXTRACTED = Path(tempfile.mkdtemp(prefix="icrsync-examples-"))
        for kind in KINDS:
            for item in (found / kind).iterdir():
                target = _EXTRACTED / kind / item.name
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(item.read_bytes())
    return _EXTRACTED


def _summary(path: Path) -> str:
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
        if line.strip():
            break
    return ""


def examples() -> list[Example]:
    """Every shipped example, sequences first, by name."""
    root = _root()
    return [
        Example(p.stem, kind, p, _summary(p))
        for kind in KINDS
        for p in sorted((root / kind).glob("*.yaml"))
    ]


def resolve_input(arg: str | Path) -> Path:
    """The file a command-line argument means.

    An existing path is itself. A bare name (no folder part) that is no file but
    names an example, with or without ``.yaml``, is that example. Anything else is
    returned unchanged, so the loader reports it as not found.
    """
    path = Path(arg)
    if path.exists() or len(path.parts) != 1:
        return path
    stem = path.name[: -len(".yaml")] if path.name.endswith(".yaml") else path.name
    for example in examples():
        if example.name == stem:
            return example.path
    return path


def copy_examples(directory: Path) -> list[Path]:
    """Write every example into ``directory`` (flat), for editing; never overwrites.

    The copies sit side by side, so a sequence's ``rover: ../configs/NAME.yaml`` is
    written as ``rover: NAME.yaml``; nothing else changes.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    FileExistsError
        A target file exists already (nothing is written then).
    """
    directory = Path(directory)
    pairs = [(e, directory / e.path.name) for e in examples()]
    clash = [t for _, t in pairs if t.exists()]
    if clash:
        raise FileExistsError(17, "exists already; choose an empty folder", str(clash[0]))
    directory.mkdir(parents=True, exist_ok=True)
    for example, target in pairs:
        text = example.path.read_text(encoding="utf-8")
        if example.kind == "sequences":
            text = _FLAT_ROVER.sub(r"\1", text)
        write_text(target, text)
    return [t for _, t in pairs]


#: A sequence's ``rover:`` key pointing at the sibling configs folder.
_FLAT_ROVER = re.compile(r"^(rover:\s*['\"]?)\.\./configs/", re.MULTILINE)
