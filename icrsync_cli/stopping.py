"""SIGINT and SIGTERM at any moment: exit 130 or 143, no traceback, finished files.

The command line installs :func:`handlers` before it imports anything heavy. A signal
then does one of two things:

- inside :func:`cooperative` (a run loop, a sweep waiting for results) it only sets a
  flag; the loop polls it, finishes the current period and closes its log, and the
  command exits with :func:`exit_code`;
- anywhere else (start-up, loading, between runs, drawing figures) it raises
  :class:`Interrupted`, which unwinds through the ``with`` blocks (a log being written
  is finished, a temporary output deleted) to the command line, which prints one line
  and exits 130 (SIGINT) or 143 (SIGTERM).

Standard library only, so that it can be imported first.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["Interrupted", "arm", "cooperative", "exit_code", "handlers", "install", "requested"]

EXIT_SIGINT = 130
EXIT_SIGTERM = 143
_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """Raised by the handler outside a cooperative section.

    A ``BaseException``, like ``KeyboardInterrupt``: ``except Exception`` clauses let
    it through.
    """

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)

    @property
    def exit_code(self) -> int:
        return EXIT_SIGTERM if self.signum == signal.SIGTERM else EXIT_SIGINT


class _State:
    signum: int | None = None
    depth = 0  # nesting of cooperative sections
    raised = False  # Interrupted is raised once: a second signal can't break the unwinding


_state = _State()


def _handler(signum, frame) -> None:
    first = _state.signum is None
    if first:
        _state.signum = signum
    if _state.depth == 0 and not _state.raised:
        _state.raised = True
        raise Interrupted(_state.signum)


def requested() -> bool:
    """Whether SIGINT or SIGTERM has arrived (the run loops poll this)."""
    return _state.signum is not None


def error() -> Interrupted:
    """The exception for the signal that arrived (for code that waits and sees the flag)."""
    return Interrupted(_state.signum if _state.signum is not None else signal.SIGINT)


def exit_code() -> int:
    """130 after SIGINT, 143 after SIGTERM (the first signal decides)."""
    return EXIT_SIGTERM if _state.signum == signal.SIGTERM else EXIT_SIGINT


def install() -> None:
    """Install the handlers for good (``python -m icrsync_cli``, before the imports).

    Until :func:`arm` a signal only sets the flag: the entry module installs them at
    its top, and an exception raised there, before ``main`` has entered the block that
    turns it into one line, would be a traceback (exit 1).
    """
    _state.depth += 1
    for s in _SIGNALS:
        signal.signal(s, _handler)


def arm() -> None:
    """End :func:`install`'s deferral; a signal that came meanwhile raises now."""
    _state.depth = max(_state.depth - 1, 0)
    if _state.signum is not None and _state.depth == 0 and not _state.raised:
        _state.raised = True
        raise Interrupted(_state.signum)


@contextmanager
def handlers() -> Iterator[None]:
    """Install the handlers for the duration of a command; restore the old ones after."""
    previous = {}
    try:
        for s in _SIGNALS:
            previous[s] = signal.signal(s, _handler)
    except ValueError:  # not the main thread: leave signals alone
        pass
    if any(h is not _handler for h in previous.values()):
        # A fresh command. (A signal during start-up, after install(), is kept: the
        # command then stops before its first run.)
        _state.signum, _state.depth, _state.raised = None, 0, False
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextmanager
def cooperative() -> Iterator[Callable[[], bool]]:
    """A section where a signal only sets the flag; yields :func:`requested`.

    If a signal arrived before the section, it still counts: the loop stops at once.
    """
    _state.depth += 1
    try:
        yield requested
    finally:
        _state.depth -= 1


def ignore_in_worker() -> None:
    """Pool initializer: a worker leaves SIGINT to its parent (a terminal's Ctrl-C
    reaches the whole process group), which stops the sweep cleanly."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
