"""The ``icrsync`` command line. It parses, calls the library, and prints or writes."""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import traceback
from contextlib import contextmanager
from pathlib import Path

import click

from . import __version__, stopping
from .progress import Progress

EXIT_BAD_INPUT = 2

#: The examples ``compare`` runs by default (the two columns of the paper's Table I).
SHIPPED_SEQUENCES = ("point_turn", "ackermann")


@contextmanager
def _graceful_stop():
    """A section where SIGINT/SIGTERM only ask the run loop to stop (``stopping``).

    A signal that came before (during start-up) stops the command here: no run starts.
    """
    if stopping.requested():
        raise stopping.error()
    with stopping.cooperative() as stop:
        yield _Stop(stop)


class _Stop:
    """The run loops' ``should_stop``; ``exit_code`` is 130 or 143."""

    def __init__(self, requested) -> None:
        self._requested = requested

    def __call__(self) -> bool:
        return self._requested()

    @property
    def exit_code(self) -> int:
        return stopping.exit_code()


def _finite(ctx, param, value):
    """Click callback: refuse NaN and infinity, which FloatRange lets through."""
    if value is not None and not math.isfinite(value):
        raise click.BadParameter(f"must be a finite number, got {value}")
    return value


def _input_file(ctx, param, value):
    """Click callback: a path, or the name of a shipped example (``icrsync examples``)."""
    if value is None:
        return None
    from .inputs.examples import resolve_input

    if isinstance(value, tuple):
        return tuple(resolve_input(v) for v in value)
    return resolve_input(value)


def _fail(message: str) -> None:
    click.echo(f"icrsync: error: {message}", err=True)
    sys.exit(EXIT_BAD_INPUT)


@contextmanager
def _user_errors(ctx: click.Context):
    """Turn the project's own input errors into one line on stderr and exit 2."""
    from .files import OutputError
    from .inputs.config import ConfigError

    try:
        yield
    except (ConfigError, OutputError) as err:
        if ctx.obj and ctx.obj.get("debug"):
            traceback.print_exc()
        _fail(str(err))
    except OSError as err:
        if ctx.obj and ctx.obj.get("debug"):
            traceback.print_exc()
        where = err.filename if err.filename is not None else "output"
        _fail(f"{where}: {err.strerror or err}")


def _attachments(*paths: Path | None) -> tuple[tuple[str, bytes], ...]:
    out = []
    for p in paths:
        if p is not None:
            out.append((Path(p).name, Path(p).read_bytes()))
    return tuple(out)


def _check_outputs(outputs, inputs=()) -> None:
    """Refuse unsafe outputs before any work (see ``files.check_outputs``)."""
    from .files import OutputError, check_outputs

    try:
        check_outputs(outputs, inputs)
    except OutputError as err:
        _fail(str(err))


def _interrupted() -> None:
    """Exit 130/143 after a signal, once every ``with`` block has closed its files.

    ``os._exit`` skips the interpreter's finalization: an exception raised inside a C
    library (matplotlib's font code) can leave it in a state that aborts there.
    """
    click.echo("icrsync: interrupted", err=True)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(stopping.exit_code())


class _OneLineErrors(click.Group):
    """A group whose usage errors are one line on stderr with exit status 2.

    Click's default prints the usage and a hint over three lines; bad input of any
    kind should read like the loaders' own errors.
    """

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        args = _debug_first(sys.argv[1:] if args is None else list(args))
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, False, **extra)
        with stopping.handlers():
            try:
                self._main(args, prog_name, complete_var, **extra)
            except SystemExit as done:
                # A signal that some library swallowed still ends in 130/143.
                if stopping.requested() and done.code in (0, 1, None):
                    _interrupted()
                raise
            except BaseException:
                # Interrupted, or what a library made of it (enum wraps it in a
                # RuntimeError, click in Abort): after a signal, one line and 130/143.
                if not stopping.requested():
                    raise
                _interrupted()

    def _main(self, args, prog_name, complete_var, **extra):
        try:
            rv = super().main(args, prog_name, complete_var, False, **extra)
        except click.exceptions.NoArgsIsHelpError:
            names = ", ".join(self.list_commands(click.Context(self)))
            click.echo(f"icrsync: error: give a command ({names}); see icrsync --help", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except click.UsageError as err:
            where = f"{err.ctx.command_path}: " if err.ctx is not None else ""
            message = " ".join(err.format_message().split())  # one line, always
            click.echo(f"icrsync: error: {where}{message}", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except click.ClickException as err:
            click.echo(f"icrsync: error: {err.format_message()}", err=True)
            sys.exit(err.exit_code)
        except click.exceptions.Abort as err:
            if stopping.requested() or isinstance(err.__context__, KeyboardInterrupt):
                click.echo("icrsync: interrupted", err=True)
                sys.exit(stopping.exit_code())
            click.echo("icrsync: aborted", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


def _debug_first(args: list[str]) -> list[str]:
    """Move ``--debug`` to the front, so it works before or after the subcommand."""
    head = args[: args.index("--")] if "--" in args else args
    if "--debug" not in head:
        return args
    rest = list(head)
    rest.remove("--debug")
    return ["--debug", *rest, *args[len(head) :]]


@click.group(cls=_OneLineErrors, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="icrsync")
@click.option("--debug", is_flag=True, help="Show tracebacks for errors.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """Steering synchronization experiments for rovers with steerable wheels.

    Implements the synchronized method (sm) of the ExoMars breadboard paper and its
    naive baseline (nm) on a simulated, acceleration-limited rover, and writes MCAP
    logs that `icrsync plot` and Foxglove can open.

    \b
    Start with (from any folder; `icrsync examples` lists the shipped inputs):
      icrsync run point_turn
      icrsync compare sm nm
      icrsync plot runs/point_turn_sm.mcap
      icrsync examples --copy my-inputs
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


_max_log_option = click.option(
    "--max-log-bytes",
    type=click.IntRange(1, 2**63 - 1),
    default=2 * 1000**3,
    show_default=True,
    metavar="BYTES",
    help="Refuse, before it starts, a run whose log is estimated larger than this "
    "(before compression).",
)


_log_format_option = click.option(
    "--format",
    "log_format",
    type=click.Choice(["mcap", "ros2"]),
    default="mcap",
    show_default=True,
    help="mcap: icrsync's JSON log (plot, rerun, Foxglove); ros2: a rosbag2 directory "
    "(MCAP storage) of CDR ROS 2 messages for ROS tools (pip install 'icrsync[ros2]').",
)


def _bag_out(path: Path) -> Path:
    """A ``--format ros2`` output directory, refused now if it holds anything but a bag."""
    from .logs.ros2record import check_bag_output

    try:
        check_bag_output(path)
    except OSError as err:
        _fail(f"{path}: {err.strerror}")
    return path


def _check_budget(source, request, max_log_bytes: int) -> None:
    """One line naming the sequence file when a run's log would be too large."""
    from .experiment import LogBudgetError, check_log_budget

    try:
        check_log_budget(request, max_log_bytes)
    except LogBudgetError as err:
        _fail(f"{source}: duration: {err}")


_rover_option = click.option(
    "--rover",
    "rover_path",
    type=click.Path(path_type=Path),
    callback=_input_file,
    help="Rover file or example name; overrides the sequence's `rover:` key.",
)

CONTROLLER_HELP = (
    "sm: the paper's synchronized method; nm: its naive baseline (eq. 15); "
    "to: time-optimal synchronized (beyond the paper)."
)
#: Kept in step with ``registry.CONTROLLERS`` by a test; importing the
#: controllers here would load numpy before `--help`.
CONTROLLER_NAMES = ["sm", "nm", "to", "ss"]


@main.command()
@click.argument("sequence", type=click.Path(dir_okay=False, path_type=Path), callback=_input_file)
@_rover_option
@click.option(
    "--controller",
    type=click.Choice(CONTROLLER_NAMES),
    default="sm",
    show_default=True,
    help=CONTROLLER_HELP,
)
@click.option(
    "--saturation",
    type=click.Choice(["polygon", "paper"]),
    default=None,
    help="sm only: polygon (default, docs/theory.md §4) or the paper's scale-after rule.",
)
@click.option(
    "--out",
    type=click.Path(),  # a str: a trailing "/" means a directory
    help="MCAP log file, or a directory for <sequence name>_<controller>.mcap "
    "[default: runs/<sequence name>_<controller>.mcap].",
)
@click.option(
    "--seed",
    type=click.IntRange(0, 2**63 - 1),
    default=0,
    show_default=True,
    help="Seed of the sensor noise.",
)
@click.option(
    "--summary",
    "summary_path",
    type=click.Path(),  # a str: a trailing "/" means a directory
    help="Also write the summary metrics as JSON here (a directory: "
    "<sequence name>_<controller>.json in it).",
)
@click.option(
    "--fault-detection/--no-fault-detection",
    default=True,
    show_default=True,
    help="sm and to: deactivate a wheel whose angle persistently disagrees with the "
    "estimated ICR, and let it back when it agrees again.",
)
@click.option(
    "--estimator/--no-estimator",
    default=True,
    show_default=True,
    help="sm and to: close the loop through the ICR EKF; --no-estimator closes it on the "
    "controller's own plan, each drive on its own measured angle.",
)
@click.option(
    "--scene-hz",
    type=click.FloatRange(0, 1000),
    default=1.0,
    callback=_finite,
    show_default=True,
    help="Rate of the Foxglove /scene and /rover/path channels (0: none).",
)
@_max_log_option
@_log_format_option
@click.pass_context
def run(
    ctx,
    sequence,
    rover_path,
    controller,
    saturation,
    out,
    seed,
    summary_path,
    fault_detection,
    estimator,
    scene_hz,
    max_log_bytes,
    log_format,
):
    """Run SEQUENCE (a YAML event sequence) against one controller.

    Writes an MCAP log and prints a short metrics table. Stop it with Ctrl-C or
    SIGTERM: the log then holds every completed period.
    """
    from .experiment import NonFiniteError, RunRequest, default_log_path, execute, summary_json
    from .files import output_path, write_text
    from .inputs.config import load_sequence
    from .report.reporting import run_table

    with _user_errors(ctx):
        seq, rover, resolved_rover = load_sequence(sequence, rover_override=rover_path)
    options = _controller_options(controller, saturation, fault_detection, estimator)
    bag = Path(out) if out else default_log_path(seq, controller).with_suffix("")
    out = output_path(out, default_log_path(seq, controller).name) if out else None
    out = out or default_log_path(seq, controller)
    outputs = [("--out", out)]
    if log_format == "ros2":  # --out names the bag directory
        out, outputs = _bag_out(bag), []
    if summary_path is not None:
        summary_path = output_path(summary_path, f"{seq.name}_{controller}.json")
        outputs.append(("--summary", summary_path))
    _check_outputs(outputs, inputs=(sequence, resolved_rover))
    replaces = os.path.lexists(out)
    request = RunRequest(
        sequence=seq,
        rover=rover,
        controller=controller,
        seed=seed,
        options=options,
        out=out,
        attachments=_attachments(sequence, resolved_rover),
        scene_hz=scene_hz,
        log_format=log_format,
    )
    _check_budget(sequence, request, max_log_bytes)
    with (
        _graceful_stop() as stop,
        _user_errors(ctx),
        Progress(_periods(request), "periods") as bar,  # erased before any error line
    ):
        try:
            result = execute(
                request, should_stop=stop, on_period=bar.reach, max_log_bytes=max_log_bytes
            )
        except NonFiniteError as err:
            where = f"{out} was left as it was" if replaces else f"the log up to then is in {out}"
            _fail(f"{sequence}: {err}; {where}")
    _interrupted_before_a_period(stop, result, out, replaces)
    click.echo(run_table(result.summary))
    click.echo(f"log: {out}")
    if summary_path is not None:
        with _user_errors(ctx):
            write_text(summary_path, summary_json(result.summary))
        click.echo(f"summary: {summary_path}")
    if stop():
        click.echo(f"icrsync: interrupted; {out} holds {result.periods} periods", err=True)
        sys.exit(stop.exit_code)


def _implicit_folder(folder: Path) -> Path:
    """A folder icrsync names itself (not given by the user): never a symbolic link.

    Writing through it would put files wherever the link points; a link given
    explicitly (``--out-dir``) is the user's choice.
    """
    if folder.is_symlink():
        _fail(
            f"{folder}: is a symbolic link, and icrsync chose this folder's name itself; "
            "refusing to write through it (give --out-dir, or remove the link)"
        )
    return folder


def _interrupted_before_a_period(stop, result, out: Path, replaces: bool) -> None:
    """Exit 130/143 with one line when a signal came before the first period: no log
    was written (``experiment.execute``), so there is no table or log to show."""
    if stop() and result.periods == 0:
        kept = f"; {out} was left as it was" if replaces else ""
        click.echo(f"icrsync: interrupted before the first period; nothing written{kept}", err=True)
        sys.exit(stop.exit_code)


def _periods(request) -> int:
    """Controller periods of a run (the progress line's total)."""
    from .core.model import period_count

    return period_count(request.sequence.duration, request.rover.controller.T)


def _controller_options(
    controller: str, saturation: str | None, fault_detection: bool, estimator: bool = True
) -> dict:
    options = {}
    if saturation is not None:
        if controller != "sm":
            _fail("--saturation applies to the sm controller only")
        options["saturation"] = saturation
    if not fault_detection:
        if controller not in ("sm", "to"):
            _fail("--no-fault-detection applies to the sm and to controllers only")
        options["fault_detection"] = False
    if not estimator:
        if controller not in ("sm", "to"):
            _fail("--no-estimator applies to the sm and to controllers only")
        options["estimator"] = False
    return options


#: Controllers that take the estimator options (``--no-estimator``).
ESTIMATOR_CONTROLLERS = ("sm", "to")


def _variants(ctx, param, values):
    """Click callback: ``sm``, ``sm:saturation=paper``, ``to:fault_detection=off``, ...

    Returns ``(label, name, options)`` per controller; the label is the text as
    given, so tables, logs and figures name the variant.
    """
    from .experiment import CONTROLLER_OPTIONS
    from .inputs.variants import VariantError, parse_variant

    try:
        return tuple(parse_variant(v, CONTROLLER_OPTIONS) for v in dict.fromkeys(values))
    except VariantError as err:
        raise click.BadParameter(str(err)) from None


@main.command()
@click.argument("controllers", nargs=-1, required=True, callback=_variants)
@click.option(
    "--sequence",
    "sequences",
    multiple=True,
    type=click.Path(dir_okay=False, path_type=Path),
    callback=_input_file,
    help="Sequence file or example name; repeat for several "
    "[default: point_turn and ackermann, the paper's Table I].",
)
@click.option(
    "--rover",
    "rover_path",
    type=click.Path(path_type=Path),
    callback=_input_file,
    help="Rover file or example name for every sequence.",
)
@click.option(
    "--out-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("runs/compare"),
    show_default=True,
    help="Where logs, summary.json and figures go.",
)
@click.option(
    "--seed",
    type=click.IntRange(0, 2**63 - 1),
    default=0,
    show_default=True,
    help="First seed; repeats use seed, seed+1, ...",
)
@click.option(
    "--repeats",
    type=click.IntRange(1, 1000),
    default=1,
    show_default=True,
    help="Seeds per cell; the table shows mean ± standard deviation.",
)
@click.option("--no-figures", is_flag=True, help="Skip the comparison figures.")
@click.option(
    "--no-estimator",
    is_flag=True,
    help="sm and to run without the ICR EKF (closed on their own plan); nm is unchanged.",
)
@click.option(
    "--per-transition/--no-per-transition",
    default=True,
    show_default=True,
    help="Also print arrival, lower bound, ratio, RMSE and clipped commands per "
    "transition, controllers side by side.",
)
@_max_log_option
@_log_format_option
@click.pass_context
def compare(
    ctx,
    controllers,
    sequences,
    rover_path,
    out_dir,
    seed,
    repeats,
    no_figures,
    no_estimator,
    per_transition,
    max_log_bytes,
    log_format,
):
    """Run CONTROLLERS side by side and print a wider Table III.

    A controller is sm, nm or to, or a variant with options, e.g.
    sm:saturation=paper or to:fault_detection=off (comma-separated pairs).
    Files this command wrote into --out-dir before (listed in its summary.json)
    are removed first, so the folder holds this invocation's output only.

    Example: icrsync compare sm sm:saturation=paper nm
    """
    from .experiment import RunRequest, summary_json
    from .files import write_text
    from .report.optimum_table import load_table, sequence_optimum
    from .report.reporting import comparison_cells, comparison_table, transition_table

    loaded = _compare_inputs(ctx, sequences, rover_path)
    jobs = [
        (path, seq, rover, rpath, ctrl, seed + r)
        for path, seq, rover, rpath in loaded
        for ctrl in controllers
        for r in range(repeats)
    ]
    bags = log_format == "ros2"
    _check_figure_folders(out_dir, loaded, figures=not no_figures and not bags)
    _check_outputs(
        _compare_outputs(jobs, out_dir, repeats, seed, figures=not no_figures, logs=not bags),
        inputs=[p for path, _, _, rpath in loaded for p in (path, rpath)],
    )
    if bags:
        for _, seq, _, _, ctrl, s in jobs:
            _bag_out(_compare_log(out_dir, seq.name, ctrl, s, repeats).with_suffix(""))
    for path, seq, rover, rpath in loaded:
        probe = RunRequest(seq, rover, "sm", 0, {}, out_dir, _attachments(path, rpath))
        _check_budget(path, probe, max_log_bytes)
    with _user_errors(ctx):
        _remove_stale(out_dir, [p for path, _, _, rpath in loaded for p in (path, rpath) if p])
    results, logs, stop = _compare_runs(
        ctx, jobs, out_dir, repeats, seed, no_estimator, log_format, max_log_bytes
    )
    table = load_table()
    optimum = {seq.name: sequence_optimum(table, rover, seq) for _, seq, rover, _ in loaded}
    cells = comparison_cells(results, optimum)
    click.echo(comparison_table(cells))
    if per_transition:
        click.echo("")
        click.echo(transition_table(results, optimum))
    written = [_compare_log(out_dir, seq.name, c, s, repeats) for _, seq, _, _, c, s in jobs]
    if not no_figures and cells and not stop():
        figures = _compare_figures(cells, {} if bags else logs, out_dir)  # figures read JSON logs
        written += figures
        click.echo(f"figures: {len(figures)} files in {out_dir}")
    with _user_errors(ctx):
        write_text(
            out_dir / "summary.json",
            summary_json(
                {
                    "cells": cells,
                    "runs": [s for v in results.values() for s in v],
                    "files": sorted(p.relative_to(out_dir).as_posix() for p in written),
                }
            ),
        )
    click.echo(f"logs and summary.json: {out_dir}")
    if stop():
        click.echo("icrsync: interrupted; finished logs are complete", err=True)
        sys.exit(stop.exit_code)


def _compare_inputs(ctx, sequences, rover_path) -> list[tuple]:
    """``compare``'s sequences (suites expanded), each as ``(path, sequence, rover,
    rover path)``; two sequences of one name are refused (their logs would collide)."""
    from .inputs.config import load_sequence, load_suite

    sequences = sequences or _input_file(None, None, SHIPPED_SEQUENCES)
    loaded = []
    with _user_errors(ctx):
        expanded = []
        for path in sequences:
            expanded.extend(load_suite(path) or [path])
        for path in expanded:
            loaded.append((path, *load_sequence(path, rover_override=rover_path)))
    names = [s.name for _, s, _, _ in loaded]
    if len(set(names)) != len(names):
        _fail(f"two sequences share a name ({', '.join(names)}); their logs would collide")
    return loaded


def _compare_runs(ctx, jobs, out_dir, repeats, seed, no_estimator, log_format, max_log_bytes):
    """Run ``compare``'s jobs until done or stopped: the summaries by (sequence,
    label), the first seed's log paths by sequence, and the stop flag."""
    from .experiment import NonFiniteError, RunRequest, execute

    bags = log_format == "ros2"
    results: dict[tuple[str, str], list[dict]] = {}
    logs: dict[str, list[Path]] = {}
    with (
        _graceful_stop() as stop,
        _user_errors(ctx),
        Progress(len(jobs), "runs") as bar,  # erased before any error line
    ):
        for path, seq, rover, rpath, ctrl, s in jobs:
            if stop():
                break
            label, name, options = ctrl
            out = _compare_log(out_dir, seq.name, ctrl, s, repeats)
            out = out.with_suffix("") if bags else out
            if no_estimator and name in ESTIMATOR_CONTROLLERS:
                options = {**options, "estimator": False}
            request = RunRequest(
                seq,
                rover,
                name,
                s,
                options,
                out,
                _attachments(path, rpath),
                log_format=log_format,
            )
            try:
                result = execute(request, should_stop=stop, max_log_bytes=max_log_bytes)
            except NonFiniteError as err:
                _fail(f"{path}: {err}")
            results.setdefault((seq.name, label), []).append(result.summary)
            if s == seed:
                logs.setdefault(seq.name, []).append(out)
            bar.update(1)
    return results, logs, stop


def _compare_log(out_dir: Path, name: str, ctrl, seed: int, repeats: int) -> Path:
    from .inputs.variants import file_tag

    suffix = f"_seed{seed}" if repeats > 1 else ""
    return out_dir / f"{name}_{file_tag(ctrl[0])}{suffix}.mcap"


def _compare_figures(cells, logs: dict[str, list[Path]], out_dir: Path) -> list[Path]:
    """Draw the comparison's figures, one line on stderr per file (the slow part)."""
    from .report.plotting import plot_comparison, plot_logs

    def shown(path: Path) -> None:
        click.echo(f"figure: {path}", err=True)

    written = plot_comparison(cells, out_dir, progress=shown)
    for name, paths in logs.items():
        written += plot_logs(paths, out_dir / name, progress=shown)
    return written


def _remove_stale(out_dir: Path, inputs: list[Path]) -> None:
    """Remove the files an earlier ``compare`` listed in ``out_dir/summary.json``.

    The list is not trusted (a summary copied with a folder, or edited, may name
    anything): a listed file is removed only when it is inside ``out_dir``, is a
    regular file and not a link, has a name ``compare`` writes (:func:`_compare_name`)
    and is not an input of this command. Anything else in the folder is the user's.
    """
    from .files import same_file
    from .logs.logio import decode_json

    summary = out_dir / "summary.json"
    try:
        with open(summary, "rb") as f:
            # Read with the log reader's bounds on size and depth: it is untrusted.
            files = decode_json(f.read(SUMMARY_BYTES + 1), SUMMARY_BYTES).get("files", [])
    except (OSError, ValueError, AttributeError):
        return
    root = out_dir.resolve()
    for rel in files if isinstance(files, list) else []:
        if not isinstance(rel, str) or "\0" in rel or not _compare_name(rel):
            continue
        path = out_dir / rel
        # Never through a link: neither the file nor its per-sequence folder may be one.
        if path.parent != out_dir and path.parent.is_symlink():
            continue
        if any(same_file(path, src) for src in inputs):
            continue
        if root in path.resolve().parents and path.is_file() and not path.is_symlink():
            path.unlink()
            if path.parent != out_dir and not any(path.parent.iterdir()):
                path.parent.rmdir()  # a per-sequence figure folder it emptied
    summary.unlink()


#: The largest ``compare`` summary.json that its stale-file removal reads, bytes.
SUMMARY_BYTES = 16 * 2**20


def _compare_name(rel: str) -> bool:
    """Whether ``rel`` (relative to ``--out-dir``) has the form of a file ``compare`` writes.

    A log ``<name>.mcap``, a comparison figure ``compare_*.png``, or a per-sequence
    figure ``<sequence>/<figure>.png`` (``report.plotting``'s names).
    """
    from .report.plotting import COMPARISON_FIGURES, FIGURES

    parts = rel.split("/")
    if any(part in ("", ".", "..") for part in parts):
        return False
    if len(parts) == 1:
        return rel.endswith(".mcap") or rel in {f"{s}.png" for s in COMPARISON_FIGURES}
    return len(parts) == 2 and parts[1] in {f"{f}.png" for f in FIGURES}


def _check_figure_folders(out_dir: Path, loaded, figures: bool) -> None:
    """The per-sequence figure folders ``DIR/<sequence>`` are named by icrsync:
    refuse one that is a link (:func:`_implicit_folder`)."""
    if figures:
        for name in dict.fromkeys(seq.name for _, seq, _, _ in loaded):
            _implicit_folder(out_dir / name)


def _compare_outputs(jobs, out_dir: Path, repeats: int, seed: int, figures: bool, logs=True):
    """Every file ``compare`` writes: the logs (MCAP ones), summary.json and the figures."""
    from .report.plotting import COMPARISON_FIGURES, FIGURES

    outputs = [
        ("a log", _compare_log(out_dir, seq.name, ctrl, s, repeats))
        for _, seq, _, _, ctrl, s in jobs
        if logs
    ]
    outputs.append(("the summary", out_dir / "summary.json"))
    if figures:
        outputs += [("a figure", out_dir / f"{stem}.png") for stem in COMPARISON_FIGURES]
        names = dict.fromkeys(seq.name for _, seq, *_ in jobs) if logs else {}
        outputs += [("a figure", out_dir / n / f"{f}.png") for n in names for f in FIGURES]
    return outputs


@main.command()
@click.option(
    "--copy",
    "copy_to",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Write every example into this folder, side by side, for editing.",
)
@click.pass_context
def examples(ctx, copy_to):
    """List the shipped example sequences and rovers, or copy them out.

    A command that takes a sequence or rover file also takes an example's name
    (`icrsync run point_turn`) when no such file exists.
    """
    from .inputs.examples import copy_examples
    from .inputs.examples import examples as shipped

    if copy_to is None:
        for e in shipped():
            click.echo(f"{e.name:<24} {e.kind:<10} {e.summary}")
        return
    with _user_errors(ctx):
        written = copy_examples(copy_to)
    for p in written:
        click.echo(str(p))


@contextlib.contextmanager
def _log_warnings():
    """Report a truncated log as one ``icrsync: warning:`` line, not Python's warning text.

    The line is printed when the block ends, also when it ends in an error.
    """
    import warnings

    from .logs.logio import LogTruncatedWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LogTruncatedWarning)
        try:
            yield
        finally:
            for w in caught:
                if issubclass(w.category, LogTruncatedWarning):
                    click.echo(f"icrsync: warning: {w.message}", err=True)


@main.command()
@click.argument(
    "logs", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path)
)
@click.option(
    "--out-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Where the figures go [default: next to the first log, in <name>_figures/].",
)
@click.option(
    "--format", "fmt", type=click.Choice(["png", "svg", "pdf"]), default="png", show_default=True
)
@click.pass_context
def plot(ctx, logs, out_dir, fmt):
    """Draw the paper's figures 5 and 8-11 and the steering rates from one or more LOGS.

    Several logs are stacked the paper's way (first on top) or overlaid.
    """
    from .files import OutputError
    from .logs.logio import LogError
    from .report.plotting import FIGURES, PlotError, plot_logs

    if out_dir is None:
        out_dir = _implicit_folder(logs[0].with_name(logs[0].stem + "_figures"))
    _check_outputs([("a figure", out_dir / f"{stem}.{fmt}") for stem in FIGURES], inputs=logs)
    with _log_warnings():
        try:
            written = plot_logs(list(logs), out_dir, fmt=fmt)
        except (LogError, PlotError, OutputError) as err:
            _fail(str(err))
    for p in written:
        click.echo(str(p))


@main.command()
@click.argument("bag", type=click.Path(path_type=Path))
@click.option(
    "--rover",
    "rover_path",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Rover file: wheel names, positions and steering limits.",
)
@click.option(
    "--joints",
    "topic",
    default="/joint_states",
    show_default=True,
    metavar="TOPIC",
    help="The sensor_msgs/msg/JointState topic.",
)
@click.option(
    "--joint",
    "joint_map",
    multiple=True,
    metavar="WHEEL=JOINT_NAME",
    help="Map a wheel to a joint; repeatable [default: the joint named WHEEL, "
    "WHEEL_steering_joint or WHEEL_steer_joint, any case].",
)
@click.option(
    "--rate-hz",
    type=click.FloatRange(0, 1000, min_open=True),
    default=20.0,
    callback=_finite,
    show_default=True,
    help="Resampling rate; gaps over 0.5 s are not bridged.",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    help="icrsync log (MCAP) of the analysis [default: runs/<bag name>_analysis.mcap].",
)
@click.option(
    "--summary",
    "summary_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Also write the summary metrics as JSON here.",
)
@click.pass_context
def analyze(ctx, bag, rover_path, topic, joint_map, rate_hz, out, summary_path):
    """Measure the steering synchronization recorded in BAG (ROS 2).

    BAG is a rosbag2 directory (MCAP or sqlite3 storage) or a bare .mcap file with
    sensor_msgs/msg/JointState messages. Prints the steering RMSE against the fitted
    ICR and writes an icrsync log that `icrsync plot` and Foxglove open.
    Needs the ros2 extra: pip install 'icrsync[ros2]'.
    """
    from .analyze import AnalyzeRequest, bag_name, default_analysis_path, run_analysis
    from .experiment import summary_json
    from .files import output_path, write_text
    from .inputs.config import load_rover
    from .logs.ros2bag import BagError, parse_joint_options
    from .report.reporting import analysis_table

    try:
        joints = parse_joint_options(joint_map)
    except ValueError as err:
        _fail(str(err))
    with _user_errors(ctx):
        rover = load_rover(rover_path)
    default = default_analysis_path(bag)
    out = output_path(out, default.name) if out else default
    outputs = [("--out", out)]
    if summary_path is not None:
        summary_path = output_path(summary_path, f"{bag_name(bag)}_analysis.json")
        outputs.append(("--summary", summary_path))
    try:  # the bag's own files are inputs: --out must not overwrite one
        bag_files = list(bag.iterdir()) if bag.is_dir() else [bag]
    except OSError:
        bag_files = [bag]  # unreadable: the reader reports it
    _check_outputs(outputs, inputs=[rover_path, *bag_files])
    request = AnalyzeRequest(bag, rover, topic, joints, rate_hz, out, _attachments(rover_path))
    with _user_errors(ctx):
        try:
            summary = run_analysis(request)
        except BagError as err:
            _fail(str(err))
    click.echo(analysis_table(summary))
    click.echo(f"log: {out}")
    if summary_path is not None:
        with _user_errors(ctx):
            write_text(summary_path, summary_json(summary))
        click.echo(f"summary: {summary_path}")


@main.command()
@click.argument("kv", type=float)
@click.argument("ka", type=float)
@click.option("--rate-hz", type=float, default=5.0, show_default=True)
@click.option(
    "--json",
    "as_json",
    is_flag=True,
    help="Print JSON: kv, ka, T, poles [[re, im]], stable, no_overshoot.",
)
def poles(kv, ka, rate_hz, as_json):
    """Show the closed-loop poles of the nested P-controller for gains KV and KA.

    The transfer function is the paper's eq. 8 (docs/theory.md §5)."""
    from .core.controllers import closed_loop_poles
    from .inputs.config import MAX_GAIN, MAX_RATE_HZ
    from .report.reporting import poles_table

    # The rover file's bounds: finite, > 0, at most MAX_GAIN and MAX_RATE_HZ.
    for name, value, hi in (
        ("KV", kv, MAX_GAIN),
        ("KA", ka, MAX_GAIN),
        ("--rate-hz", rate_hz, MAX_RATE_HZ),
    ):
        if not 0.0 < value <= hi:  # NaN fails too
            _fail(f"poles: {name} must be a number in (0, {hi:g}], got {value}")
    info = closed_loop_poles(kv, ka, 1.0 / rate_hz)
    click.echo(json.dumps(info, indent=2) if as_json else poles_table(info))


@main.command()
@click.argument("log", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--out",
    type=click.Path(),  # a str: a trailing "/" means a directory
    help="Where the re-run's log goes, a file or a directory [default: <log>.rerun.mcap]; "
    "never LOG itself.",
)
@_max_log_option
@click.pass_context
def rerun(ctx, log, out, max_log_bytes):
    """Re-run LOG from its metadata alone and report whether the result is identical.

    Exit status 0 when the new log is byte-identical to LOG, 1 when it differs.
    """
    from .experiment import execute, request_from_log
    from .files import output_path, same_bytes
    from .logs.logio import LogError, read_log

    try:
        with _log_warnings():
            data = read_log(log, topics=())  # the metadata and attachments are all it needs
    except LogError as err:
        _fail(str(err))
    except OSError as err:
        _fail(f"{log}: cannot read log: {err.strerror or err}")
    default = log.with_name(log.stem + ".rerun.mcap")
    out = output_path(out, default.name) if out else default
    _check_outputs([("--out", out)], inputs=[log])
    with _user_errors(ctx):
        request = request_from_log(data, str(log), out)
    _check_budget(log, request, max_log_bytes)
    meta_version = data.metadata.get("icrsync.run", {}).get("version")
    if meta_version != __version__:
        click.echo(
            f"icrsync: warning: {log} was written by icrsync {meta_version}, this is {__version__}",
            err=True,
        )
    with (
        _graceful_stop() as stop,
        _user_errors(ctx),
        Progress(_periods(request), "periods") as bar,  # erased before any error line
    ):
        result = execute(
            request, should_stop=stop, on_period=bar.reach, max_log_bytes=max_log_bytes
        )
    _interrupted_before_a_period(stop, result, out, out.exists())
    if stop():
        # As `run` does: a signal is always one line, naming what the log holds.
        click.echo(f"icrsync: interrupted; {out} holds {result.periods} periods", err=True)
        sys.exit(stop.exit_code)
    with _user_errors(ctx):
        same = same_bytes(log, out)
    click.echo(f"re-ran {request.sequence.name} with {request.controller}, seed {request.seed}")
    click.echo(f"new log: {out} ({result.periods} periods)")
    click.echo("identical: yes" if same else "identical: NO (the logs differ)")
    sys.exit(0 if same else 1)


def _parse_varies(ctx, param, values):
    from .sweep import SweepError, parse_vary

    try:
        return [parse_vary(v) for v in values]
    except SweepError as err:
        raise click.BadParameter(str(err)) from None


@main.command()
@click.argument("sequence", type=click.Path(dir_okay=False, path_type=Path), callback=_input_file)
@_rover_option
@click.option(
    "--controller",
    "controllers",
    multiple=True,
    type=click.Choice(CONTROLLER_NAMES),
    help="Controller to run; repeat for several [default: sm and nm, paired].",
)
@click.option(
    "--runs",
    type=click.IntRange(1, 1_000_000),
    required=True,
    help="Monte Carlo runs (each controller runs every draw).",
)
@click.option(
    "--vary",
    "varies",
    multiple=True,
    callback=_parse_varies,
    metavar="KEY=LO:HI",
    help="Draw a rover-file value uniformly from [LO, HI], e.g. sensors.angle_noise=0:0.01, "
    "controller.kv=0.5:2, steering.max_accel=0.02:0.04, faults[0].t=30:60. Repeatable.",
)
@click.option(
    "--seed",
    type=click.IntRange(0, 2**63 - 1),
    default=0,
    show_default=True,
    help="Seed of the draws and of every run's noise.",
)
@click.option(
    "--workers",
    type=click.IntRange(1, 1024),
    default=None,
    help="Local worker processes [default: the number of cores].",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Send the runs to an existing Dask cluster, e.g. tcp://host:8786 "
    "(pip install 'icrsync[dask]'; every worker needs this icrsync version).",
)
@click.option(
    "--out",
    type=click.Path(),  # a str: a trailing "/" means a directory
    default=None,
    help="Rows of drawn parameters and metrics, .csv or .parquet, or a directory for "
    "<sequence name>.csv [default: runs/sweep/<sequence name>.csv].",
)
@click.option(
    "--logs",
    "logs_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Also write one MCAP log per run here (on the workers' "
    "file systems when --scheduler is used).",
)
@_max_log_option
@click.option(
    "--no-estimator",
    is_flag=True,
    help="sm and to run without the ICR EKF (closed on their own plan), to compare.",
)
@click.pass_context
def sweep(
    ctx,
    sequence,
    rover_path,
    controllers,
    runs,
    varies,
    seed,
    workers,
    scheduler,
    out,
    logs_dir,
    max_log_bytes,
    no_estimator,
):
    """Run Monte Carlo variations of SEQUENCE and print mean and 95% intervals.

    Example: icrsync sweep sequences/point_turn.yaml --runs 200 --workers 2
    --vary sensors.angle_noise=0:0.01
    """
    from .experiment import RunRequest
    from .files import output_path
    from .inputs.config import load_sequence
    from .sweep import SweepError, SweepPlan, check_log_dir, execute_sweep, interval_table

    with _user_errors(ctx):
        seq, rover, resolved_rover = load_sequence(sequence, rover_override=rover_path)
    controllers = list(dict.fromkeys(controllers or ("sm", "nm")))
    options = {}
    if no_estimator:
        if not set(controllers) <= set(ESTIMATOR_CONTROLLERS):
            _fail("--no-estimator applies to the sm and to controllers only; pass --controller")
        options["estimator"] = False
    out = output_path(out or "runs/sweep/", f"{seq.name}.csv")
    inputs = (sequence, resolved_rover)
    _check_outputs([("--out", out)], inputs=inputs)
    if logs_dir is not None:
        with _user_errors(ctx):
            check_log_dir(logs_dir, seq.name, runs, controllers, inputs, [out])
        _check_budget(sequence, RunRequest(seq, rover, "sm", 0, {}, logs_dir), max_log_bytes)
    workers = workers or os.cpu_count() or 1
    try:
        tasks = SweepPlan(
            seq, rover, controllers, runs, varies, seed, logs=logs_dir, options=options
        )
        with (
            _graceful_stop() as stop,
            _user_errors(ctx),
            Progress(len(tasks), "runs") as bar,  # from the first result; erased before errors
        ):
            rows = execute_sweep(
                tasks,
                workers,
                scheduler,
                progress=lambda done, total: bar.update(done - bar.pos),
                should_stop=stop,
            )
        _write_rows_or_keep(rows, out)
    except SweepError as err:
        _fail(str(err))
    click.echo(interval_table(rows))
    click.echo(f"rows: {out} ({len(rows)} runs)")
    if stop():
        click.echo(f"icrsync: interrupted after {len(rows)} of {len(tasks)} runs", err=True)
        sys.exit(stop.exit_code)


def _write_rows_or_keep(rows: list[dict], out: Path) -> None:
    """Write the rows; if the target fails late, keep them beside it (or in the temp dir)."""
    import tempfile

    from .files import OutputError
    from .sweep import write_rows

    try:
        write_rows(rows, out)
        return
    except OutputError as err:
        failure = err
    name = f"{out.stem}.rescued-{os.getpid()}{out.suffix or '.csv'}"
    for folder in (out.parent, Path(tempfile.gettempdir())):
        try:
            kept = write_rows(rows, folder / name)
        except (OutputError, OSError):
            continue
        _fail(f"{failure}; the {len(rows)} rows were written to {kept} instead")
    _fail(f"{failure}; the rows could not be written anywhere")
