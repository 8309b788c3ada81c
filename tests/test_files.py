"""Safe outputs: never written through a link, never onto an input, never half-written.

Every output of every command goes through ``icrsync_cli.files``; these tests hold
each class of hostile path against each command that writes, not one example each.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from icrsync_cli import files
from icrsync_cli.cli import main
from icrsync_cli.files import AtomicFile, OutputError, check_outputs, output_path

SHORT = (
    "name: short\nmode: point_turn\nduration: 4\nevents:\n  - {t: 1, icr: [1.0, 0.0], speed: 0.0}\n"
)
VICTIM = b"precious bytes\n"


@pytest.fixture()
def short(tmp_path) -> Path:
    seq = tmp_path / "short.yaml"
    seq.write_text(SHORT)
    return seq


@pytest.fixture(scope="module")
def a_log(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("log")
    seq = folder / "short.yaml"
    seq.write_text(SHORT)
    out = folder / "short.mcap"
    result = CliRunner().invoke(main, ["run", str(seq), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def _invoke(args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _one_line_error(result, *needles):
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("icrsync: error:")]
    assert len(errors) == 1, result.output
    assert "Traceback" not in result.output
    for needle in needles:
        assert str(needle) in errors[0], errors[0]
    return errors[0]


def _commands(seq: Path, log: Path, target: Path) -> dict[str, list]:
    """Every way a command writes ``target`` (plot writes a figure named like it)."""
    return {
        "run --out": ["run", seq, "--out", target],
        "run --summary": ["run", seq, "--out", seq.parent / "ok.mcap", "--summary", target],
        "sweep --out": ["sweep", seq, "--runs", 1, "--workers", 1, "--out", target],
        "rerun --out": ["rerun", log, "--out", target],
    }


# --------------------------------------------------------------------- special targets


@pytest.mark.parametrize("command", ["run --out", "run --summary", "sweep --out", "rerun --out"])
@pytest.mark.parametrize("kind", ["fifo", "device", "link-to-device", "link-to-fifo"])
def test_special_files_are_never_replaced(tmp_path, short, a_log, command, kind):
    """A FIFO or a device (or a link to one) given as an output is refused, and left."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    target = {
        "fifo": fifo,
        "device": Path("/dev/null"),
        "link-to-device": tmp_path / "null-link",
        "link-to-fifo": tmp_path / "pipe-link",
    }[kind]
    if kind == "link-to-device":
        target.symlink_to("/dev/null")
    if kind == "link-to-fifo":
        target.symlink_to(fifo)
    before = os.lstat(target)
    result = _invoke(_commands(short, a_log, target)[command])
    _one_line_error(result, target, "not a regular file")
    after = os.lstat(target)
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)


def test_plot_refuses_a_fifo_where_a_figure_goes(tmp_path, a_log):
    figs = tmp_path / "figs"
    figs.mkdir()
    os.mkfifo(figs / "steering_rmse.png")
    result = _invoke(["plot", a_log, "--out-dir", figs])
    _one_line_error(result, "steering_rmse.png", "FIFO")
    assert not (figs / "steering_angles.png").exists()  # checked before any figure


# --------------------------------------------------------------------- links


@pytest.mark.parametrize("command", ["run --out", "run --summary", "sweep --out", "rerun --out"])
@pytest.mark.parametrize("points_to", ["regular file", "dangling"])
def test_a_link_is_refused_never_written_through_nor_replaced(
    tmp_path, short, a_log, command, points_to
):
    """An output that is a symlink, even to a regular file or to nothing: neither the
    link nor what it points to changes. Replacing the link was the old behaviour, and
    as root ``--out /dev/stdout`` with stdout redirected to a file then replaced the
    system's ``/dev/stdout`` link (to ``/proc/self/fd/1``) with the log."""
    victim = tmp_path / "victim.txt"
    if points_to == "regular file":
        victim.write_bytes(VICTIM)
    target = tmp_path / "out.dat"
    target.symlink_to(victim)
    (tmp_path / "out.dat.part").symlink_to(victim)
    result = _invoke(_commands(short, a_log, target)[command])
    _one_line_error(result, target, "symbolic link")
    assert target.is_symlink() and os.readlink(target) == str(victim)
    if points_to == "regular file":
        assert victim.read_bytes() == VICTIM
    else:
        assert not victim.exists()
    assert not list(tmp_path.glob(".*.part"))


def test_sweep_out_may_not_be_one_of_its_own_logs(tmp_path, short):
    """``--out L/short_run000_sm.mcap --logs L``: the log replaced the rows (or the
    rows the log), exit 0. Refused before any run, the file left as it was."""
    logs = tmp_path / "L"
    logs.mkdir()
    out = logs / "short_run000_sm.mcap"
    out.write_bytes(VICTIM)
    args = ["sweep", short, "--runs", 1, "--workers", 1, "--out", out, "--logs", logs]
    _one_line_error(_invoke(args), out, "--logs logs")
    assert out.read_bytes() == VICTIM and sorted(logs.iterdir()) == [out]


def test_sweep_refuses_a_log_name_that_is_a_hard_link_to_an_input(tmp_path, root):
    """``run --out`` refuses a hard link to an input; ``sweep --logs`` did not."""
    rover = tmp_path / "rover.yaml"
    rover.write_bytes((root / "configs" / "exomars.yaml").read_bytes())
    seq = tmp_path / "short.yaml"
    seq.write_text(SHORT.replace("mode:", "rover: rover.yaml\nmode:"))
    logs = tmp_path / "L"
    logs.mkdir()
    os.link(rover, logs / "short_run000_sm.mcap")
    before = rover.read_bytes()
    rows = tmp_path / "rows.csv"
    args = ["sweep", seq, "--runs", 1, "--workers", 1, "--out", rows, "--logs", logs]
    _one_line_error(_invoke(args), "hard link to an input")
    assert rover.read_bytes() == before and not rows.exists()


@pytest.mark.parametrize("kind", ["link", "fifo", "directory"])
def test_sweep_refuses_a_log_name_it_could_not_write_before_any_run(tmp_path, short, kind):
    """A ``--logs`` entry under the name of one of this sweep's logs that is not a
    regular file stops the sweep before its first run (it used to fail after the runs
    before it, losing their rows); entries under other runs' or controllers' names
    do not, and stay as they were."""
    logs = tmp_path / "logs"
    logs.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_bytes(VICTIM)
    blocking = logs / "short_run001_sm.mcap"
    {
        "link": lambda: blocking.symlink_to(victim),
        "fifo": lambda: os.mkfifo(blocking),
        "directory": blocking.mkdir,
    }[kind]()
    for other in ("short_run002_sm.mcap", "short_run001_to.mcap", "short_run1_sm.mcap"):
        (logs / other).symlink_to(victim)
    rows = tmp_path / "rows.csv"
    args = ["sweep", short, "--runs", 2, "--workers", 1, "--out", rows, "--logs", logs]
    _one_line_error(_invoke(args), blocking)
    assert not rows.exists() and not (logs / "short_run000_sm.mcap").exists()
    assert victim.read_bytes() == VICTIM
    (blocking.rmdir if kind == "directory" else blocking.unlink)()
    assert _invoke(args).exit_code == 0
    assert rows.exists() and (logs / "short_run001_sm.mcap").is_file()
    assert all((logs / o).is_symlink() for o in ("short_run002_sm.mcap", "short_run001_to.mcap"))
    assert victim.read_bytes() == VICTIM


def test_writing_a_file_refuses_a_link_planted_after_the_checks(tmp_path):
    """The target is checked again when the finished file replaces it."""
    victim = tmp_path / "victim.txt"
    victim.write_bytes(VICTIM)
    target = tmp_path / "out.bin"
    out = files.AtomicFile(target)
    out.file.write(b"new")
    target.symlink_to(victim)
    with pytest.raises(files.OutputError, match="symbolic link"):
        out.commit()
    assert victim.read_bytes() == VICTIM and target.is_symlink()
    assert not list(tmp_path.glob(".*.part"))


def test_temporary_files_are_exclusive_and_never_follow_links(tmp_path, monkeypatch):
    """Even a link planted at the exact temporary name is not followed: mkstemp uses
    O_EXCL, so it picks another name."""
    victim = tmp_path / "victim.txt"
    victim.write_bytes(VICTIM)
    names = iter(["planted", "planted", "fresh"])
    monkeypatch.setattr("tempfile._RandomNameSequence.__next__", lambda self: next(names))
    (tmp_path / ".out.bin.planted.part").symlink_to(victim)
    files.write_bytes(tmp_path / "out.bin", b"new")
    assert victim.read_bytes() == VICTIM
    assert (tmp_path / "out.bin").read_bytes() == b"new"


# --------------------------------------------------------------------- inputs and outputs


@pytest.mark.parametrize("alias", ["same", "symlink", "hardlink", "dotted"])
@pytest.mark.parametrize("command", ["run --out", "run --summary", "sweep --out"])
def test_an_output_that_resolves_to_an_input_is_refused(tmp_path, short, a_log, alias, command):
    """Whatever the spelling (a link, a hard link, ``./x/../``), an input is not an output."""
    target = {
        "same": short,
        "symlink": tmp_path / "alias.yaml",
        "hardlink": tmp_path / "hard.yaml",
        "dotted": tmp_path / "sub" / ".." / short.name,
    }[alias]
    (tmp_path / "sub").mkdir()
    if alias == "symlink":
        target.symlink_to(short)
    if alias == "hardlink":
        os.link(short, target)
    before = short.read_bytes()
    result = _invoke(_commands(short, a_log, target)[command])
    _one_line_error(result, "an input of this command")
    assert short.read_bytes() == before


def test_the_rover_file_is_an_input_too(tmp_path, root):
    rover = tmp_path / "rover.yaml"
    rover.write_bytes((root / "configs" / "exomars.yaml").read_bytes())
    seq = tmp_path / "seq.yaml"
    seq.write_text(SHORT.replace("mode:", "rover: rover.yaml\nmode:"))
    before = rover.read_bytes()
    for args in (["--out", rover], ["--summary", rover], ["--rover", rover, "--out", rover]):
        _one_line_error(_invoke(["run", seq, *args]), "an input of this command")
    assert rover.read_bytes() == before


def test_compare_removes_only_its_own_names_from_a_summary_it_did_not_write(tmp_path, root):
    """``compare`` clears the files its earlier summary.json lists; a listed input of
    this command (it deleted both, then failed), a file under another name, a path out
    of the folder, or a link are left as they were."""
    out = tmp_path / "out"
    out.mkdir()
    seq, rover = out / "my.yaml", out / "rover.yaml"
    rover.write_bytes((root / "configs" / "exomars.yaml").read_bytes())
    seq.write_text(SHORT.replace("mode:", "rover: rover.yaml\nmode:"))
    victim = tmp_path / "victim.txt"
    victim.write_bytes(VICTIM)
    (out / "notes.txt").write_text("mine")
    (out / "linked.mcap").symlink_to(victim)
    (out / "stale_sm.mcap").write_text("an old log")
    (out / "compare_rmse.png").write_text("an old figure")
    listed = ["my.yaml", "rover.yaml", "notes.txt", "../victim.txt", "sub/../my.yaml"]
    listed += ["linked.mcap", "stale_sm.mcap", "compare_rmse.png"]
    (out / "summary.json").write_text(json.dumps({"files": listed}))
    before = {p: p.read_bytes() for p in (seq, rover, victim, out / "notes.txt")}
    result = _invoke(["compare", "sm", "--sequence", seq, "--out-dir", out, "--no-figures"])
    assert result.exit_code == 0, result.output
    assert {p: p.read_bytes() for p in before} == before
    assert (out / "linked.mcap").is_symlink()
    assert not (out / "stale_sm.mcap").exists() and not (out / "compare_rmse.png").exists()


@pytest.mark.parametrize("name", ["summary.json", "compare_rmse.png", "short_sm.mcap"])
def test_compare_refuses_a_sequence_named_like_another_output(tmp_path, short, name):
    """A sequence's figures go to ``DIR/<name>/``: named ``summary.json``, a comparison
    figure or another sequence's log, that folder is another output's file. It gave
    a traceback (or every run, then an error and stray figures); now one line first."""
    other = tmp_path / "other.yaml"
    other.write_text(SHORT.replace("name: short", f"name: {name}"))
    out = tmp_path / "out"
    args = ["compare", "sm", "--sequence", short, "--sequence", other, "--out-dir", out]
    _one_line_error(_invoke(args), name, "as a file and as a folder")
    assert not out.exists()


@pytest.mark.parametrize(
    "summary",
    ["[" * 100_000, json.dumps({"files": ["a\u0000b.mcap"]}), "{" + " " * (17 * 2**20) + "}"],
    ids=["nested", "nul-byte", "huge"],
)
def test_compare_ignores_a_hostile_summary_it_did_not_write(tmp_path, short, summary):
    """An edited summary.json (nested 100,000 deep, a name with a NUL, 17 MiB) gave a
    RecursionError or ValueError traceback before any run; it is ignored now."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text(summary)
    result = _invoke(["compare", "sm", "--sequence", short, "--out-dir", out, "--no-figures"])
    assert result.exit_code == 0, result.output
    assert (out / "short_sm.mcap").is_file()


def test_compare_never_removes_through_a_linked_figure_folder(tmp_path, short):
    """A listed ``sub/icr_path.png`` whose folder ``sub`` is a link into the folder: the
    file behind the link was deleted, then compare failed on the link's rmdir."""
    out = tmp_path / "out"
    (out / "real").mkdir(parents=True)
    (out / "sub").symlink_to("real")
    victim = out / "real" / "icr_path.png"
    victim.write_bytes(VICTIM)
    (out / "summary.json").write_text(json.dumps({"files": ["sub/icr_path.png"]}))
    result = _invoke(["compare", "sm", "--sequence", short, "--out-dir", out, "--no-figures"])
    assert result.exit_code == 0, result.output
    assert victim.read_bytes() == VICTIM and (out / "sub").is_symlink()


def test_rerun_log_out_log_is_refused(a_log):
    before = a_log.read_bytes()
    _one_line_error(_invoke(["rerun", a_log, "--out", a_log]), a_log, "an input")
    assert a_log.read_bytes() == before


def test_plot_out_dir_holding_the_log_under_a_figure_name(tmp_path, a_log):
    log = tmp_path / "icr_path.png"
    log.write_bytes(a_log.read_bytes())
    _one_line_error(_invoke(["plot", log, "--out-dir", tmp_path]), "an input")
    assert log.read_bytes() == a_log.read_bytes()


def test_two_outputs_of_one_command_must_differ(tmp_path, short):
    out = tmp_path / "F"
    _one_line_error(_invoke(["run", short, "--out", out, "--summary", out]), "also --out")
    assert not out.exists()


def test_compare_checks_every_log_and_figure_against_its_inputs(tmp_path, short):
    clash = tmp_path / "short_sm.mcap"  # where compare would put sm's log
    clash.write_text(SHORT)
    _one_line_error(
        _invoke(["compare", "sm", "--sequence", clash, "--out-dir", tmp_path]), "an input"
    )
    assert clash.read_text() == SHORT


def test_sweep_logs_dir_cannot_overwrite_an_input(tmp_path):
    seq = tmp_path / "short_run000_sm.mcap"  # a sequence named like a --logs log
    seq.write_text(SHORT)
    result = _invoke(["sweep", seq, "--runs", 1, "--workers", 1, "--logs", tmp_path])
    _one_line_error(result, "--logs")
    assert seq.read_text() == SHORT


# --------------------------------------------------------------------- directories


@pytest.mark.parametrize(
    "command,default",
    [
        (["run", "{seq}", "--out", "{dir}"], "short_sm.mcap"),
        (["run", "{seq}", "--out", "{dir}/a.mcap", "--summary", "{dir}"], "short_sm.json"),
        (["sweep", "{seq}", "--runs", "1", "--workers", "1", "--out", "{dir}"], "short.csv"),
        (["rerun", "{log}", "--out", "{dir}"], "short.rerun.mcap"),
    ],
)
@pytest.mark.parametrize("existing", [True, False])
def test_a_directory_means_its_default_name(tmp_path, short, a_log, command, default, existing):
    """``--out DIR/`` (created) or an existing ``DIR`` gets ``DIR/<default name>``."""
    folder = tmp_path / "new"
    if existing:
        folder.mkdir()
    spelled = str(folder) if existing else str(folder) + "/"
    args = [a.format(seq=short, dir=spelled, log=a_log) for a in command]
    result = _invoke(args)
    assert result.exit_code in (0, 1), result.output
    assert (folder / default).is_file()


def test_output_path():
    assert output_path("a/b/", "x.mcap") == Path("a/b/x.mcap")
    assert output_path("a/b", "x.mcap") == Path("a/b")


# --------------------------------------------------------------------- errors are one line


def test_parent_is_a_file(tmp_path, short, a_log):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    target = blocker / "deeper" / "out.dat"
    for command in _commands(short, a_log, target).values():
        _one_line_error(_invoke(command), target, "not a directory")
    _one_line_error(_invoke(["plot", a_log, "--out-dir", blocker / "figs"]), "not a directory")
    assert blocker.read_text() == "x"


@pytest.mark.parametrize("where", ["name", "folder"])
def test_name_too_long(tmp_path, short, a_log, where):
    long = "n" * 300
    target = tmp_path / long if where == "name" else tmp_path / long / "out.dat"
    for command in _commands(short, a_log, target).values():
        _one_line_error(_invoke(command), "too long")


def test_no_space_left_keeps_the_old_file_and_no_temporary(tmp_path, short, monkeypatch):
    """ENOSPC at the final sync (the last moment a full disk can show): one line naming
    the path, exit 2, the old log intact, no temporary file left."""
    out = tmp_path / "run.mcap"
    out.write_bytes(VICTIM)

    real_fsync = os.fsync

    def full(fd):  # the disk is full for the temporary file of `out` only
        if f".{out.name}." in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(files.os, "fsync", full)
    for args in (["--out", out], ["--out", tmp_path / "x.mcap", "--summary", out]):
        line = _one_line_error(_invoke(["run", short, *args]), out, "No space left")
        assert line.startswith(f"icrsync: error: {out}:")
        assert out.read_bytes() == VICTIM
        assert not list(tmp_path.glob(".*.part"))


def test_no_space_in_the_middle_of_a_log(tmp_path, short, monkeypatch):
    """A write that fails mid-run (chunk flush) is the same one line, old file kept."""
    from icrsync_cli.logs import logio

    out = tmp_path / "run.mcap"
    out.write_bytes(VICTIM)

    def flush(self):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(logio.LogWriter, "_flush", flush)
    _one_line_error(_invoke(["run", short, "--out", out]), out, "No space left")
    assert out.read_bytes() == VICTIM
    assert not list(tmp_path.glob(".*.part"))


TINY_FS_BYTES = 16 * 1024


@pytest.fixture()
def tiny_fs(tmp_path):
    """A 16 KiB tmpfs (needs mount rights; skipped without them)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={TINY_FS_BYTES}", "tmpfs", str(mnt)],
        capture_output=True,
    )
    if done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)


def test_a_real_full_disk(tiny_fs, short, a_log):
    # The same run's (compressed) log is larger than the whole file system.
    assert a_log.stat().st_size > 2 * TINY_FS_BYTES
    out = tiny_fs / "run.mcap"
    out.write_bytes(VICTIM)
    _one_line_error(_invoke(["run", short, "--out", out]), out, "No space left")
    assert out.read_bytes() == VICTIM
    assert sorted(p.name for p in tiny_fs.iterdir()) == ["run.mcap"]


def test_a_real_read_only_file_system(tiny_fs, short, a_log):
    (tiny_fs / "old.csv").write_bytes(VICTIM)
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_fs)], check=True)
    target = tiny_fs / "old.csv"
    for command in _commands(short, a_log, target).values():
        _one_line_error(_invoke(command), target, "read-only")
    _one_line_error(_invoke(["plot", a_log, "--out-dir", tiny_fs / "f"]), "read-only")
    assert target.read_bytes() == VICTIM


# --------------------------------------------------------------------- crashes and races


def test_a_crashed_run_leaves_the_old_log(tmp_path, short, monkeypatch):
    """A run that fails after some periods does not replace a good log with its partial
    one; where there was no file, the partial log is kept (it helps debugging)."""
    from icrsync_cli import experiment

    good = tmp_path / "good.mcap"
    good.write_bytes(VICTIM)
    real = experiment.simulate

    def crash(*args, sink=None, **kwargs):
        calls = [0]

        def failing(rec):
            calls[0] += 1
            if calls[0] == 5:
                raise experiment.NonFiniteError("t = 1 s: pose became non-finite")
            sink(rec)

        return real(*args, sink=failing, **kwargs)

    monkeypatch.setattr(experiment, "simulate", crash)
    line = _one_line_error(_invoke(["run", short, "--out", good]), "left as it was")
    assert str(good) in line
    assert good.read_bytes() == VICTIM
    fresh = tmp_path / "fresh.mcap"
    _one_line_error(_invoke(["run", short, "--out", fresh]), f"is in {fresh}")
    with open(fresh, "rb") as f:
        assert make_reader(f).get_summary() is not None
    assert not list(tmp_path.glob(".*.part"))


def test_concurrent_writers_each_have_their_own_file(tmp_path):
    """Interleaved writers of one target: distinct temporary files, the last commit wins
    whole, the other's bytes never mix in."""
    target = tmp_path / "out.bin"
    a, b = AtomicFile(target), AtomicFile(target)
    assert a.temp_path != b.temp_path
    for k in range(100):
        a.file.write(b"A" * 1000)
        b.file.write(b"B" * 1000 if k < 50 else b"")
    b.commit()
    assert target.read_bytes() == b"B" * 50_000
    a.commit()
    assert target.read_bytes() == b"A" * 100_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_concurrent_runs_to_one_out_leave_one_whole_log(tmp_path, point_turn_file):
    """Two real processes write the same --out: the survivor is a complete, indexed log."""
    out = tmp_path / "run.mcap"
    cmd = [sys.executable, "-m", "icrsync_cli", "run", str(point_turn_file), "--out", str(out)]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)]
    procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env))
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    topic = {c.id: c.topic for c in summary.channels.values()}
    assert {topic[k]: v for k, v in counts.items()}["/steering/actual"] == 850
    assert not list(tmp_path.glob(".*.part"))


def test_threads_writing_one_target_never_mix(tmp_path):
    target = tmp_path / "t.txt"

    def write(k: int) -> None:
        for _ in range(20):
            files.write_text(target, str(k) * 10_000)

    threads = [threading.Thread(target=write, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    text = target.read_text()
    assert len(text) == 10_000 and len(set(text)) == 1


# --------------------------------------------------------------------- sweep


def test_sweep_checks_its_output_before_running(tmp_path, short, monkeypatch):
    from icrsync_cli import sweep

    def never(*args, **kwargs):
        raise AssertionError("the sweep ran before its output was checked")

    monkeypatch.setattr(sweep, "execute_sweep", never)
    monkeypatch.setattr(sweep, "plan_sweep", never)
    blocker = tmp_path / "f"
    blocker.write_text("x")
    _one_line_error(_invoke(["sweep", short, "--runs", 5, "--out", blocker / "x.csv"]))


def test_sweep_late_failure_keeps_the_rows_beside_the_target(tmp_path, short, monkeypatch):
    target = tmp_path / "rows.csv"
    real = files.AtomicFile.commit
    calls = [0]

    def fail_once(self):
        calls[0] += 1
        if calls[0] == 1:
            self.discard()
            raise OutputError(self.path, "No space left on device")
        return real(self)

    monkeypatch.setattr(files.AtomicFile, "commit", fail_once)
    result = _invoke(["sweep", short, "--runs", 2, "--workers", 1, "--out", target])
    line = _one_line_error(result, target, "No space left", "rows were written to")
    kept = Path(line.rsplit("written to ", 1)[1].split(" instead")[0])
    assert kept.parent == tmp_path and kept != target
    assert len(kept.read_text().splitlines()) == 1 + 2 * 2  # header + 2 runs x 2 controllers


def test_check_outputs_directly(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(OutputError, match="is a directory"):
        check_outputs([("--out", tmp_path / "d")])
    with pytest.raises(OutputError, match="also --a"):
        check_outputs([("--a", tmp_path / "x"), ("--b", tmp_path / "." / "x")])
    check_outputs([("--out", tmp_path / "new" / "deeper" / "x")])  # created later


# An existing bag at the target is the CLI's to judge (icrsync's own, or refused).
@pytest.mark.parametrize(
    ("log_format", "existing"),
    [("mcap", True), ("mcap", False), ("ros2", False)],
    ids=["mcap-existing", "mcap-none", "ros2-none"],
)
def test_a_run_stopped_before_its_first_period_writes_nothing(
    tmp_path, short, log_format, existing
):
    """A signal before the first period left a 0-period log, replacing a complete one
    (3 of 12 tries of SIGTERM at 0.5-0.6 s). Nothing is written now: the old log stays
    byte for byte, and where there was none there is none, nor a temporary file."""
    from icrsync_cli.experiment import RunRequest, execute
    from icrsync_cli.inputs.config import load_sequence

    seq, rover, _ = load_sequence(short)
    out = tmp_path / ("o.mcap" if log_format == "mcap" else "bag")
    if existing:
        out.write_bytes(VICTIM)
    request = RunRequest(seq, rover, "sm", 0, {}, out, log_format=log_format)
    result = execute(request, should_stop=lambda: True)
    assert result.periods == 0
    if existing:
        assert out.read_bytes() == VICTIM
    else:
        assert not out.exists()
    left = sorted(p.name for p in tmp_path.iterdir() if p != short)
    assert left == (["o.mcap"] if existing else [])


def test_run_interrupted_before_its_first_period_says_nothing_was_written(
    tmp_path, short, monkeypatch
):
    """The CLI side: one line, exit 143, no table and no summary; the old log stays."""
    import contextlib

    from icrsync_cli import cli

    class Stopped:
        exit_code = 143

        def __call__(self) -> bool:
            return True

    monkeypatch.setattr(cli, "_graceful_stop", lambda: contextlib.nullcontext(Stopped()))
    out, summary = tmp_path / "o.mcap", tmp_path / "o.json"
    out.write_bytes(VICTIM)
    result = _invoke(["run", short, "--out", out, "--summary", summary])
    assert result.exit_code == 143, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert lines == [
        f"icrsync: interrupted before the first period; nothing written; {out} was left as it was"
    ]
    assert out.read_bytes() == VICTIM and not summary.exists()


def test_a_figure_folder_icrsync_names_itself_is_never_a_link(tmp_path, a_log, short):
    """``plot LOG`` writes to ``LOG_figures/`` and ``compare`` to ``DIR/<sequence>/``;
    a link there wrote the figures wherever it pointed, replacing files. Refused in
    one line; an explicit ``--out-dir`` that is a link is the user's choice."""
    victim_dir = tmp_path / "elsewhere"
    victim_dir.mkdir()
    victim = victim_dir / "icr_path.png"
    victim.write_bytes(VICTIM)
    log = tmp_path / "run.mcap"
    log.write_bytes(a_log.read_bytes())
    (tmp_path / "run_figures").symlink_to(victim_dir)
    _one_line_error(_invoke(["plot", log]), "run_figures", "symbolic link")
    out = tmp_path / "cmp"
    out.mkdir()
    (out / "short").symlink_to(victim_dir)
    _one_line_error(
        _invoke(["compare", "sm", "--sequence", short, "--out-dir", out]), "symbolic link"
    )
    assert victim.read_bytes() == VICTIM and sorted(victim_dir.iterdir()) == [victim]
    assert _invoke(["plot", log, "--out-dir", tmp_path / "run_figures"]).exit_code == 0
