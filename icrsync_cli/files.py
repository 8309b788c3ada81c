"""Output files that are checked before the work and replaced only when complete.

Every file icrsync writes (run logs, summaries, sweep rows, figures) goes through
this module, so the guarantees of the README's "Files" section hold in one place:

- An output is refused, before any work, when it is a directory-as-file, a device,
  a FIFO or a socket, when it resolves to an input of the command or to another
  output of the same command, when its parent is not a directory, or when the
  folder it goes in cannot be written.
- The new content goes to a temporary file created exclusively
  (``tempfile.mkstemp``: ``O_CREAT | O_EXCL | O_NOFOLLOW``, random name) in the
  target's own folder, so an existing file or link is never written through, and
  two writers of one target each have their own temporary file.
- The target is replaced (``os.replace``) only once the new file is complete; an
  error or a crash before that leaves the old target as it was. Of concurrent
  writers, the last to finish wins.
- Every failure is an :class:`OutputError`: one line that names the path.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path

__all__ = [
    "AtomicFile",
    "OutputError",
    "check_outputs",
    "check_target",
    "output_path",
    "same_bytes",
    "same_file",
    "write_bytes",
    "write_text",
]

TEMP_SUFFIX = ".part"
"""Suffix of the temporary files (``.<target name>.<random>.part``)."""

_TEMP_STEM_CHARS = 64  # a long target name must not make the temporary name too long


class OutputError(Exception):
    """An output file that cannot or must not be written.

    ``str(err)`` is one line, ``"{path}: {message}"``.
    """

    def __init__(self, path: str | os.PathLike[str], message: str) -> None:
        self.path = str(path)
        self.message = " ".join(str(message).split())
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"

    def __reduce__(self):
        return (type(self), (self.path, self.message))


def _reason(err: OSError) -> str:
    return err.strerror or str(err) or type(err).__name__


def output_path(path: str | os.PathLike[str], default_name: str) -> Path:
    """``path``, or ``path/default_name`` when it names a directory.

    A directory is named by a trailing separator (``runs/new/``, created later) or by
    an existing directory (not followed through a symbolic link's target type: a link
    to a directory counts as the directory, as the shell treats it).
    """
    text = os.fspath(path)
    p = Path(text)
    if text.endswith((os.sep, "/")) or os.path.isdir(p):  # isdir never raises
        return p / default_name
    return p


def _kind(mode: int) -> str | None:
    """What a non-regular file is, or None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "is a directory; give a file name"
    if stat.S_ISFIFO(mode):
        return "is a FIFO, not a regular file; refusing to replace it"
    if stat.S_ISSOCK(mode):
        return "is a socket, not a regular file; refusing to replace it"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "is a device, not a regular file; refusing to replace it"
    return "is not a regular file; refusing to replace it"


def check_target(path: Path) -> None:
    """Refuse a target that exists and is not a regular file, or that is a link.

    A link is named by what it points to when that is not a regular file (a link to
    ``/dev/null`` is a device). A link to a regular file, or a dangling one, is refused
    too: replacing the link would destroy a file that is not the user's to lose
    (``/dev/stdout`` is a link to ``/proc/self/fd/1``, a regular file when stdout is
    redirected to one), and writing through it is what the safe writes exist to avoid.
    """
    try:
        st = os.stat(path)  # follows links
    except FileNotFoundError:
        st = None  # absent, or a dangling link
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise OutputError(path, "is a symbolic link loop") from None
        if err.errno == errno.ENAMETOOLONG:
            raise OutputError(path, "file name too long") from None
        if err.errno == errno.ENOTDIR:
            raise OutputError(path, "a parent of this path is not a directory") from None
        raise OutputError(path, _reason(err)) from None
    problem = None if st is None else _kind(st.st_mode)
    if problem is not None:
        raise OutputError(path, problem)
    if os.path.islink(path):
        raise OutputError(
            path,
            "is a symbolic link; refusing to replace it (name the file it points to, "
            "or a new file)",
        )


def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def _check_folder(path: Path) -> None:
    """The nearest existing ancestor must be a writable directory; names must fit."""
    ancestor = path.parent
    missing = []
    while not os.path.lexists(ancestor) and ancestor != ancestor.parent:
        missing.append(ancestor.name)
        ancestor = ancestor.parent
    if not os.path.isdir(ancestor):
        raise OutputError(path, f"parent {str(ancestor)!r} is not a directory")
    limit = _name_max(ancestor)
    for name in [path.name, *missing]:
        if len(os.fsencode(name)) > limit:
            raise OutputError(path, f"file name too long (more than {limit} bytes)")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        try:
            readonly = bool(os.statvfs(ancestor).f_flag & os.ST_RDONLY)
        except OSError:
            readonly = False
        why = "read-only file system" if readonly else "permission denied"
        raise OutputError(path, f"cannot write in {str(ancestor)!r}: {why}")


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Whether two paths name one file: the same resolved path, or hard links."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)  # hard links
    except OSError:
        return False


def check_outputs(
    outputs: Iterable[tuple[str, str | os.PathLike[str]]],
    inputs: Iterable[str | os.PathLike[str] | None] = (),
) -> None:
    """Check, before any work, that every output of a command can be written safely.

    Parameters
    ----------
    outputs : iterable of (str, path)
        ``(what, path)``: ``what`` names the option in messages (``--out``).
    inputs : iterable of path or None
        Files the command reads; None entries are skipped.

    Raises
    ------
    OutputError
        For the first output that resolves to an input or to another output, that
        would be a folder of another output or inside one, that is a directory,
        device, FIFO, socket or symbolic link, whose parent is not a writable directory
        or whose name is too long.
    """
    ins = [Path(p) for p in inputs if p is not None]
    seen: list[tuple[str, Path]] = []
    for what, raw in outputs:
        path = Path(raw)
        for src in ins:
            if same_file(path, src):
                raise OutputError(
                    path, f"{what} is an input of this command; refusing to overwrite it"
                )
        real = Path(os.path.realpath(path))
        for other_what, other in seen:
            if same_file(path, other):
                raise OutputError(
                    path, f"{what} is also {other_what}; give each output its own file"
                )
            # One output inside another's name (compare's figure folder named by a
            # sequence such as "summary.json"): the second to be written would fail.
            other_real = Path(os.path.realpath(other))
            if other_real in real.parents or real in other_real.parents:
                inner, outer = (path, other) if other_real in real.parents else (other, path)
                raise OutputError(
                    path,
                    f"{what} and {other_what} need {outer} as a file and as a folder "
                    f"(for {inner}); rename the sequence or choose another folder",
                )
        # After the comparisons: a link to an input is named as the input it is.
        check_target(path)
        _check_folder(path)
        seen.append((what, path))


_UMASK: int | None = None


def _file_mode() -> int:
    """0o666 less the process umask: what ``open(path, "w")`` would have given."""
    global _UMASK
    if _UMASK is None:
        _UMASK = os.umask(0o022)
        os.umask(_UMASK)
    return 0o666 & ~_UMASK


class AtomicFile:
    """A binary file that replaces ``path`` only when committed.

    Use as a context manager (commit on success, discard on an exception), or call
    :meth:`commit` / :meth:`discard` yourself. ``file`` is the open binary handle;
    ``temp_path`` is where the bytes are until the commit.

    Raises
    ------
    OutputError
        When the target must not be replaced, its folder cannot be created, or the
        temporary file cannot be created, written or renamed (full disk, read-only
        file system, ...).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.done = False
        check_target(self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(
                dir=self.path.parent,
                prefix=f".{self.path.name[:_TEMP_STEM_CHARS]}.",
                suffix=TEMP_SUFFIX,
            )
        except OSError as err:
            raise OutputError(self.path, _open_reason(err)) from None
        self.temp_path = Path(tmp)
        try:
            os.fchmod(fd, _file_mode())
            self.file = os.fdopen(fd, "wb")
        except BaseException:
            os.close(fd)
            self.temp_path.unlink(missing_ok=True)
            raise

    def commit(self) -> Path:
        """Flush, sync and rename the temporary file over the target."""
        if self.done:
            return self.path
        self.done = True
        try:
            try:
                self.file.flush()
                os.fsync(self.file.fileno())
            finally:
                self.file.close()
            check_target(self.path)  # it may have changed since the work began
            os.replace(self.temp_path, self.path)
        except OutputError:
            self.temp_path.unlink(missing_ok=True)
            raise
        except OSError as err:
            self.temp_path.unlink(missing_ok=True)
            raise OutputError(self.path, _reason(err)) from None
        except BaseException:
            self.temp_path.unlink(missing_ok=True)
            raise
        return self.path

    def discard(self) -> None:
        """Close and delete the temporary file; the target is left as it was."""
        if self.done:
            return
        self.done = True
        try:
            self.file.close()
        except OSError:
            pass  # a full disk fails the final flush too; the file goes anyway
        finally:
            self.temp_path.unlink(missing_ok=True)

    def __enter__(self) -> AtomicFile:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.commit()
            return False
        self.discard()
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(self.path, _reason(exc)) from None
        return False


def _open_reason(err: OSError) -> str:
    if err.errno == errno.ENOTDIR:
        return "a parent of this path is not a directory"
    if err.errno == errno.ENAMETOOLONG:
        return "file name too long"
    return _reason(err)


def same_bytes(a: str | os.PathLike[str], b: str | os.PathLike[str], block: int = 1 << 20) -> bool:
    """Whether two files hold the same bytes, read a block at a time (bounded memory)."""
    if os.path.getsize(a) != os.path.getsize(b):
        return False
    with open(a, "rb") as fa, open(b, "rb") as fb:
        while True:
            x, y = fa.read(block), fb.read(block)
            if x != y:
                return False
            if not x:
                return True


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Replace ``path`` with ``data`` atomically (see the module docstring)."""
    with AtomicFile(path) as out:
        out.file.write(data)
    return Path(path)


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Replace ``path`` with UTF-8 ``text`` atomically."""
    return write_bytes(path, text.encode("utf-8"))
