"""A scheduler address cannot hang or crash a sweep: deadlines on every call, one line
for unsupported schemes and for peers that are not Dask schedulers."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip("distributed")

EXE = [sys.executable, "-m", "icrsync_cli"]


def _peer(reply: bytes | None) -> int:
    """A TCP server on 127.0.0.1 that accepts, sends ``reply`` (or nothing), and holds on."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(16)
    held = []

    def serve() -> None:
        while True:
            conn, _ = server.accept()
            held.append(conn)
            if reply:
                conn.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    return server.getsockname()[1]


def _sweep(point_turn_file, tmp_path, address, **popen):
    cmd = [*EXE, "sweep", str(point_turn_file), "--runs", "2", "--scheduler", address]
    return cmd + ["--out", str(tmp_path / "rows.csv")]


@pytest.mark.parametrize(
    "reply",
    [None, b"\xff" * 64, b"HTTP/1.1 400 Bad Request\r\n\r\n" * 4, b"\x00" * 8 + b"\xff" * 8],
    ids=["silent", "0xff", "http", "huge-length"],
)
def test_a_peer_that_is_not_a_dask_scheduler_is_one_line_in_bounded_time(
    tmp_path, point_turn_file, reply
):
    port = _peer(reply)
    start = time.monotonic()
    done = subprocess.run(
        _sweep(point_turn_file, tmp_path, f"tcp://127.0.0.1:{port}"),
        capture_output=True,
        text=True,
        timeout=180,
    )
    elapsed = time.monotonic() - start
    assert done.returncode == 2, done.stderr
    errors = [ln for ln in done.stderr.splitlines() if ln.startswith("icrsync: error:")]
    assert len(errors) == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"127.0.0.1:{port}" in errors[0]
    assert elapsed < 120  # connect deadline + handshake deadline + start-up
    assert not (tmp_path / "rows.csv").exists()


@pytest.mark.parametrize("signum,status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_ends_the_wait_for_a_silent_peer(tmp_path, point_turn_file, signum, status):
    port = _peer(None)
    proc = subprocess.Popen(
        _sweep(point_turn_file, tmp_path, f"tcp://127.0.0.1:{port}"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(4)  # started, connected, waiting for the handshake (15 s deadline)
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == status, stderr
    assert "Traceback" not in stderr


@pytest.mark.parametrize(
    "address", ["ucx://127.0.0.1:8786", "tls://127.0.0.1:8786", "ws://127.0.0.1:1", "inproc://x"]
)
def test_unsupported_schemes_are_one_line(tmp_path, point_turn_file, address):
    done = subprocess.run(
        _sweep(point_turn_file, tmp_path, address), capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert "is not supported" in done.stderr or "not a Dask scheduler address" in done.stderr


def test_a_closed_port_is_one_line(tmp_path, point_turn_file):
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    done = subprocess.run(
        _sweep(point_turn_file, tmp_path, f"tcp://127.0.0.1:{port}"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "cannot connect" in done.stderr, done.stderr
