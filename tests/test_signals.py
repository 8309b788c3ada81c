"""SIGINT and SIGTERM at any moment, with real processes: exit 130/143, one line, no
traceback, finished logs. Each timing waits for a marker of the phase it targets (a
library mapped into the process, a file written), not for a fixed delay, so that the
test hits the phase on a loaded machine too."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

EXE = [sys.executable, "-m", "icrsync_cli"]
STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}


def _mapped(pid: int, needle: str) -> bool:
    try:
        return needle in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _start(cmd, cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd, env=env
    )


def _wait_for(proc, ready, what: str, limit: float = 240) -> None:
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if ready():
            return
        if proc.poll() is not None:
            pytest.fail(f"ended before {what}: {proc.communicate()}")
        time.sleep(0.01)
    proc.kill()
    pytest.fail(f"never reached {what}")


def _stopped_cleanly(proc, signum) -> str:
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=240)
    assert proc.returncode == STATUS[signum], stderr
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("icrsync:")]
    assert lines and all("interrupted" in ln for ln in lines), stderr
    return stderr


def _finished(log: Path) -> bool:
    with open(log, "rb") as f:
        return make_reader(f).get_summary() is not None


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_while_loading_the_inputs(tmp_path, signum):
    """During start-up: the YAML library is loaded and a large file is being read."""
    lines = [f"  - {{t: {i + 1}, icr: [1.0, 0.0], speed: 0.0}}" for i in range(9000)]
    seq = tmp_path / "big.yaml"
    seq.write_text("name: big\nmode: point_turn\nevents:\n" + "\n".join(lines) + "\n")
    proc = _start([*EXE, "run", str(seq), "--out", str(tmp_path / "x.mcap")], tmp_path)
    _wait_for(proc, lambda: _mapped(proc.pid, "_yaml"), "the YAML loader")
    _stopped_cleanly(proc, signum)
    assert not list(tmp_path.glob(".*.part"))


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_while_compare_draws_figures(tmp_path, point_turn_file, signum):
    proc = _start(
        [*EXE, "compare", "nm", "--sequence", str(point_turn_file), "--out-dir", str(tmp_path)],
        tmp_path,
    )
    _wait_for(proc, lambda: _mapped(proc.pid, "ft2font"), "the figures")
    _stopped_cleanly(proc, signum)
    assert _finished(tmp_path / "point_turn_nm.mcap")
    assert not list(tmp_path.rglob(".*.part"))  # no half-written figure


def test_signal_during_the_second_run_of_compare(tmp_path, point_turn_file):
    """Between and during compare's runs: the table and summary.json of what finished."""
    proc = _start(
        [
            *EXE,
            "compare",
            "nm",
            "sm",
            "--no-figures",
            "--sequence",
            str(point_turn_file),
            "--out-dir",
            str(tmp_path),
        ],
        tmp_path,
    )
    first = tmp_path / "point_turn_nm.mcap"
    _wait_for(proc, first.exists, "the end of the first run")
    _stopped_cleanly(proc, signal.SIGINT)
    assert _finished(first)
    assert (tmp_path / "summary.json").is_file()


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc")
def test_signal_while_a_large_sweep_runs(tmp_path, point_turn_file):
    """A million-run sweep starts at once; SIGTERM ends it with the rows that finished,
    and the pool's workers print nothing."""
    out = tmp_path / "rows.csv"
    proc = _start(
        [*EXE, "sweep", str(point_turn_file), "--runs", "1000000", "--workers", "2"]
        + ["--out", str(out)],
        tmp_path,
    )
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    _wait_for(proc, lambda: children.exists() and children.read_text().split(), "the pool")
    stderr = _stopped_cleanly(proc, signal.SIGTERM)
    done = int(stderr.split("interrupted after ")[1].split(" of ")[0])
    assert len([ln for ln in out.read_text().splitlines() if ln]) == (1 + done if done else 0)


# ------------------------------------------------------------------ start-up

#: Delays after the entry point's handlers are in place: the heavy imports (click,
#: numpy, scipy, the package), loading the inputs, the first periods.
START_UP_DELAYS = (0.0, 0.02, 0.05, 0.1, 0.2, 0.4, 0.8)


def _console_script(tmp_path: Path) -> list[str]:
    """The ``icrsync`` console script as pip generates it from pyproject's entry point."""
    text = (Path(__file__).resolve().parent.parent / "pyproject.toml").read_text()
    match = re.search(r'^icrsync = "([\w.]+):(\w+)"$', text, re.MULTILINE)
    assert match, "no icrsync entry point in pyproject.toml"
    script = tmp_path / "icrsync"
    script.write_text(
        f"import sys\nfrom {match[1]} import {match[2]}\n"
        f"if __name__ == '__main__':\n    sys.exit({match[2]}())\n"
    )
    return [sys.executable, str(script)]


def _catches_sigterm(pid: int) -> bool:
    """Whether the process has a handler for SIGTERM (the entry point installs it)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = next(ln for ln in status.splitlines() if ln.startswith("SigCgt:"))
    return bool(int(caught.split()[1], 16) >> (signal.SIGTERM - 1) & 1)


def _signal_after_handlers(proc, delay: float, signum, early: list) -> None:
    deadline = time.monotonic() + 60
    while not _catches_sigterm(proc.pid) and proc.poll() is None:
        if time.monotonic() > deadline:
            break
        time.sleep(0.001)
    # The handlers come before the heavy imports: numpy is not loaded yet.
    early.append(not _mapped(proc.pid, "_multiarray_umath"))
    time.sleep(delay)
    if proc.poll() is None:
        proc.send_signal(signum)


@pytest.fixture(scope="module")
def point_turn_log(tmp_path_factory, point_turn_file) -> Path:
    from click.testing import CliRunner

    from icrsync_cli.cli import main

    out = tmp_path_factory.mktemp("log") / "pt.mcap"
    assert CliRunner().invoke(main, ["run", str(point_turn_file), "--out", str(out)]).exit_code == 0
    return out


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
@pytest.mark.parametrize("command", ["run", "compare", "sweep", "plot", "rerun"])
def test_a_signal_at_any_moment_of_start_up(tmp_path, point_turn_file, command, request):
    """Through the console script, from the moment its handlers are in place: 130/143,
    one line, no traceback, and any log that exists is finished. The processes run side
    by side, each with its own delay and signal."""
    exe = _console_script(tmp_path)
    delays = START_UP_DELAYS if command == "run" else START_UP_DELAYS[::2]
    log = request.getfixturevalue("point_turn_log") if command in ("plot", "rerun") else None
    delays = delays[::2] if log else delays
    procs = []
    for k, delay in enumerate(delays):
        work = tmp_path / f"w{k}"
        work.mkdir()
        args = {
            "run": ["run", str(point_turn_file), "--out", str(work / "x.mcap")],
            "compare": ["compare", "nm", "--sequence", str(point_turn_file)]
            + ["--out-dir", str(work)],
            "sweep": ["sweep", str(point_turn_file), "--runs", "4", "--workers", "1"]
            + ["--out", str(work / "rows.csv"), "--logs", str(work / "logs")],
            "plot": ["plot", str(log), "--out-dir", str(work / "figures")],
            "rerun": ["rerun", str(log), "--out", str(work / "again.mcap")],
        }[command]
        signum = (signal.SIGINT, signal.SIGTERM)[k % 2]
        proc = _start([*exe, *args], work)
        early: list[bool] = []
        thread = threading.Thread(target=_signal_after_handlers, args=(proc, delay, signum, early))
        thread.start()
        procs.append((proc, thread, signum, work, early))
    for proc, thread, signum, work, early in procs:
        thread.join()
        assert early == [True]
        _, stderr = proc.communicate(timeout=240)
        assert proc.returncode == STATUS[signum], (work.name, stderr)
        assert "Traceback" not in stderr, stderr
        assert [ln for ln in stderr.splitlines() if ln.strip()], stderr
        assert all("interrupted" in ln for ln in stderr.splitlines() if ln.strip()), stderr
        for written in work.rglob("*.mcap"):
            assert _finished(written), written
        assert not list(work.rglob(".*.part"))


def test_the_console_script_installs_the_handlers_before_any_heavy_import(tmp_path):
    """Importing the entry point's module installs the handlers and loads neither click
    nor numpy (the slow part of start-up, where a signal used to give a traceback)."""
    text = (Path(__file__).resolve().parent.parent / "pyproject.toml").read_text()
    module = re.search(r'^icrsync = "([\w.]+):\w+"$', text, re.MULTILINE)[1]
    probe = (
        "import signal, sys\n"
        f"import {module}\n"
        "heavy = sorted({'click', 'numpy', 'scipy', 'yaml', 'mcap'} & set(sys.modules))\n"
        "handlers = {signal.getsignal(s).__module__ for s in (signal.SIGINT, signal.SIGTERM)}\n"
        "print(heavy, sorted(handlers))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert done.stdout.split("\n")[0] == "[] ['icrsync_cli.stopping']", done


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_between_the_handlers_and_main(tmp_path, signum):
    """The console script imports the entry module (which installs the handlers at its
    top) and only then calls ``main``: a signal in between is kept until ``main`` can
    turn it into one line, instead of escaping as a traceback with exit 1."""
    script = (
        "import os, sys\n"
        "from icrsync_cli.__main__ import main\n"
        f"os.kill(os.getpid(), {int(signum)})\n"
        "sys.argv = ['icrsync', '--help']\n"
        "sys.exit(main())\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert proc.returncode == STATUS[signum], proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip() == "icrsync: interrupted", proc.stderr
