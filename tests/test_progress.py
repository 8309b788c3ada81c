"""Progress never stands in front of an error: it starts with the work, only on a
terminal, and is erased before anything else is printed."""

from __future__ import annotations

import io
import os
import socket
import subprocess
import sys

import pytest

from icrsync_cli.progress import Progress

EXE = [sys.executable, "-m", "icrsync_cli"]


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _visible(raw: str) -> list[str]:
    """The lines a terminal shows: a carriage return or an erase starts the line over."""
    lines = [part.split("\r")[-1] for part in raw.replace("\x1b[K", "\r").split("\n")]
    return [ln for ln in lines if ln]


def test_nothing_is_drawn_before_the_work_starts_and_all_is_erased_after():
    term = _Terminal()
    with pytest.raises(RuntimeError), Progress(5, "runs", term) as bar:
        assert term.getvalue() == ""
        bar.update(2)
        assert "2/5" in term.getvalue()
        raise RuntimeError("late failure")
    assert _visible(term.getvalue()) == []


def test_a_pipe_gets_no_progress():
    pipe = io.StringIO()
    with Progress(3, "runs", pipe) as bar:
        bar.update(3)
    assert pipe.getvalue() == ""


def _on_terminal(cmd: list[str], timeout: float) -> tuple[int, str]:
    """Run ``cmd`` with stderr on a pseudo-terminal: its exit status and what it drew."""
    master, slave = os.openpty()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    while True:  # read while it runs: a full terminal buffer would block it
        try:
            chunk = os.read(master, 65536)
        except OSError:  # the terminal's other side is closed
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(master)
    return proc.wait(timeout=timeout), b"".join(chunks).decode()


def _closed_port() -> int:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    return port


@pytest.mark.parametrize("stderr", ["pipe", "terminal"])
def test_a_sweep_error_is_exactly_one_line(tmp_path, point_turn_file, stderr):
    """On a pipe and on a terminal, the error of a sweep is the only line on stderr."""
    pytest.importorskip("distributed")
    cmd = [*EXE, "sweep", str(point_turn_file), "--runs", "2"]
    cmd += ["--scheduler", f"tcp://127.0.0.1:{_closed_port()}", "--out", str(tmp_path / "r.csv")]
    if stderr == "pipe":
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        code, text = done.returncode, done.stderr
    else:
        code, text = _on_terminal(cmd, timeout=120)
    lines = _visible(text.replace("\r\n", "\n"))
    assert code == 2, text
    assert len(lines) == 1 and lines[0].startswith("icrsync: error:"), text


def test_a_run_shows_its_periods_on_a_terminal_and_erases_them(tmp_path, point_turn_file):
    """`run` and `rerun` draw a progress line of periods on a terminal (a long `to`
    run takes minutes); it is gone when the table is printed, and a pipe gets none."""
    log = tmp_path / "r.mcap"
    code, raw = _on_terminal([*EXE, "run", str(point_turn_file), "--out", str(log)], timeout=300)
    assert code == 0, raw[-300:]
    assert "periods  [" in raw and "/850" in raw, raw[-300:]
    assert _visible(raw.replace("\r\n", "\n")) == [], raw[-300:]
    piped = subprocess.run([*EXE, "rerun", str(log)], capture_output=True, text=True, timeout=300)
    assert piped.returncode == 0 and piped.stderr == "", piped.stderr


def test_reach_redraws_at_most_two_hundred_times():
    term = _Terminal()
    with Progress(100_000, "periods", term) as bar:
        for done in range(1, 100_001):
            bar.reach(done, 100_000)
        assert term.getvalue().count("\r") <= 2 * 201
        assert "100000/100000" in term.getvalue()
