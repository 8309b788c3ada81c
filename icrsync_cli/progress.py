"""A progress line on a terminal that never stands in front of an error.

An error must be exactly one line on stderr. So the progress line appears only once
work has started (the first update), only on a terminal (a pipe or file gets no
progress at all), and it is erased when the section ends, normally or by an error,
before anything else is printed.
"""

from __future__ import annotations

import sys
from typing import TextIO

__all__ = ["Progress"]

_ERASE = "\r\x1b[K"  # back to the line start, clear to its end


class Progress:
    """``with Progress(total, "runs") as bar: ... bar.update(1)``.

    Parameters
    ----------
    total : int
        Number of steps.
    label : str
        Shown before the count.
    stream : text stream, optional
        Where to draw [default: ``sys.stderr``]; nothing is drawn unless it is a terminal.
    """

    def __init__(self, total: int, label: str, stream: TextIO | None = None) -> None:
        self.total = int(total)
        self.label = label
        self.pos = 0
        self._stream = stream if stream is not None else sys.stderr
        try:
            self._tty = bool(self._stream.isatty())
        except (AttributeError, ValueError, OSError):
            self._tty = False
        self._shown = False

    def update(self, steps: int = 1) -> None:
        """Advance by ``steps`` and redraw (on a terminal)."""
        self.pos = min(self.total, self.pos + int(steps))
        if not self._tty:
            return
        width = 30
        filled = width * self.pos // max(self.total, 1)
        bar = "#" * filled + "-" * (width - filled)
        self._write(f"{_ERASE}{self.label}  [{bar}]  {self.pos}/{self.total}")
        self._shown = True

    def reach(self, done: int, total: int | None = None) -> None:
        """Move to ``done`` steps, redrawing only when the bar has moved by 1/200 of it.

        The per-period callback of a run (``on_period(done, total)``): a long run has
        millions of periods, and a redraw for each would cost more than some periods.
        """
        if total is not None:
            self.total = int(total)
        step = max(self.total // 200, 1)
        if done >= self.total or done - self.pos >= step:
            self.update(done - self.pos)

    def clear(self) -> None:
        """Erase the line, if one was drawn."""
        if self._shown:
            self._write(_ERASE)
            self._shown = False

    def _write(self, text: str) -> None:
        try:
            self._stream.write(text)
            self._stream.flush()
        except (OSError, ValueError):  # a closed or broken terminal: no progress
            self._tty = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> bool:
        self.clear()
        return False
