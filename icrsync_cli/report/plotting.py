"""Figures of run logs and comparisons (the only module that imports matplotlib).

matplotlib is imported lazily, inside the functions, with the non-interactive
``Agg`` backend; figures are built as :class:`matplotlib.figure.Figure` objects (no
pyplot state), so nothing leaks between calls. Output is deterministic: the files
carry no creation date or software version, and SVG ids are salted with a constant.

:func:`plot_logs` reproduces the paper's result figures from one or more logs:

============================  ==============================================
file                          content
============================  ==============================================
``steering_angles.<fmt>``     Fig. 10: steering angle per wheel vs time, deg
``steering_rmse.<fmt>``       Fig. 9: steering RMSE vs time, deg
``lateral_forces.<fmt>``      Fig. 8: \\|lateral force\\| per wheel, N (contact model)
``icr_path.<fmt>``            Fig. 11: ICR path over the chassis, m
``potential_field.<fmt>``     Fig. 5: point-turn potential field, m
============================  ==============================================

Time series get one row per log (first log on top, as the paper shows SM above
NM), sharing the time axis; the ICR path overlays all logs; the potential field
uses the first log. :func:`plot_comparison` draws grouped bar charts of a
comparison's cells.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from icrsync_cli.files import AtomicFile, OutputError
from icrsync_cli.inputs.config import MAX_COORD, MAX_ICR_COORD

__all__ = ["FIGURES", "COMPARISON_FIGURES", "PlotError", "plot_comparison", "plot_logs"]

FIGURES = (
    "steering_angles",
    "steering_rates",
    "steering_rmse",
    "lateral_forces",
    "icr_path",
    "potential_field",
)
"""Stems of the files written by :func:`plot_logs`, in order."""

COMPARISON_FIGURES = ("compare_rmse", "compare_lateral_force", "compare_drive_effort")
"""Stems of the files written by :func:`plot_comparison`, in order."""

FORMATS = ("png", "svg", "pdf")

_ROW_SIZE = (8.0, 4.5)  # in, per subplot row
_VIEW_LIMIT = 3.0  # m, half-size of the largest ICR view box
_MARKER_STEP = 2.0  # s, ICR path markers at equal time increments
_ARROW_STEP = 6.0  # s, direction arrows along the ICR path
_DEFAULT_FIELD_TARGET = (1.0, 0.3)  # m, potential-field target for a non-point-turn log
_CONTROLLER_NAMES = {
    "sm": "SM (synchronized)",
    "nm": "NM (naive)",
    "to": "TO (time-optimal)",
    "ss": "SS (stop and steer)",
}
_PATH_COLORS = ("C0", "C1", "C4", "C3", "C5", "C6", "C7", "C8", "C9")  # no C2: green = target
_RUN_METADATA = ("icrsync.run", "run")
_POINT_TURN = "point_turn"


class PlotError(Exception):
    """A log or comparison that cannot be plotted (one-line message)."""


# --------------------------------------------------------------------------- matplotlib


def _mpl():
    """Import matplotlib with the Agg backend; return ``(matplotlib, Figure)``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return matplotlib, Figure


def _rc() -> dict[str, Any]:
    return {
        "svg.hashsalt": "icrsync",
        "svg.fonttype": "path",
        "pdf.compression": 6,
        "font.size": 10,
        "axes.titlesize": 11,
        "legend.fontsize": 9,
        "axes.grid": True,
        "grid.alpha": 0.3,
    }


def _save_metadata(fmt: str) -> dict[str, Any] | None:
    if fmt == "png":
        return {"Software": None}
    if fmt == "svg":
        return {"Date": None, "Creator": None}
    if fmt == "pdf":
        return {"CreationDate": None, "ModDate": None, "Producer": None, "Creator": None}
    return None


def _check_format(fmt: str) -> str:
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in FORMATS:
        raise PlotError(f"unsupported figure format {fmt!r}; use one of {', '.join(FORMATS)}")
    return fmt


def _save(fig, out_dir: Path, stem: str, fmt: str, dpi: int) -> Path:
    path = out_dir / f"{stem}.{fmt}"
    with AtomicFile(path) as out:  # checked, exclusive, replaces the old file when complete
        fig.savefig(out.file, format=fmt, dpi=dpi, metadata=_save_metadata(fmt))
    return path


def _make_dir(out_dir: Path) -> Path:
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(out_dir, err.strerror or str(err)) from None
    return out_dir


# --------------------------------------------------------------------------- log decoding


def _num(v: Any) -> float:
    """A JSON value as a float: None -> NaN, ``"inf"``/``"-inf"`` strings accepted."""
    if v is None or isinstance(v, bool):
        return math.nan
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, str):
        try:
            return float(v.strip())
        except ValueError:
            return math.nan
    return math.nan


def _column(msgs: Sequence[Mapping[str, Any]], key: str, ndim: int) -> np.ndarray | None:
    """A numeric field straight from the reader's arrays (``logio.MessageTable``)."""
    column = getattr(msgs, "column", None)
    values = column(key) if column is not None else None
    return values if values is not None and values.ndim == ndim else None


def _rows(msgs: Sequence[Mapping[str, Any]], key: str, width: int) -> np.ndarray:
    """Per-wheel field of every message as an (M, width) float array, NaN-padded."""
    values = _column(msgs, key, 2)
    if values is not None and values.shape[1] == width:
        return values
    out = np.full((len(msgs), width), np.nan)
    if values is not None:
        k = min(width, values.shape[1])
        out[:, :k] = values[:, :k]
        return out
    for i, m in enumerate(msgs):
        vals = m.get(key)
        if isinstance(vals, (list, tuple)):
            for j, v in enumerate(vals[:width]):
                out[i, j] = _num(v)
    return out


def _times(msgs: Sequence[Mapping[str, Any]]) -> np.ndarray:
    return _scalars(msgs, "t")


def _scalars(msgs: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    values = _column(msgs, key, 1)
    if values is not None:
        return values
    return np.array([_num(m.get(key)) for m in msgs], dtype=float)


def _n_rows(msgs: Sequence[Mapping[str, Any]]) -> np.ndarray:
    """The homogeneous ICR ``n`` of every message, (M, 3); NaN where it is not 3 values."""
    values = _column(msgs, "n", 2)
    if values is not None and values.shape[1] == 3:
        return values
    out = np.full((len(msgs), 3), np.nan)
    if values is None:  # not every n is a list of numbers: message by message
        for i, m in enumerate(msgs):
            n = m.get("n")
            if isinstance(n, (list, tuple)) and len(n) == 3:
                out[i] = [_num(v) for v in n]
    return out


def _xy_from_n(n: np.ndarray) -> np.ndarray:
    """Cartesian ICRs of homogeneous ``n`` rows (M, 3) -> (M, 2); NaN at (or near)
    infinity, and where ``n`` is not finite."""
    norm = np.linalg.norm(n, axis=1)
    # A finite norm means finite entries; |n_z| > 1e-9 |n| also excludes n = 0.
    ok = np.isfinite(norm) & (np.abs(n[:, 2]) > 1e-9 * norm)
    out = np.full((len(n), 2), np.nan)
    np.divide(n[:, :2], n[:, 2:3], out=out, where=ok[:, None])
    return out


def _msg_xy(msgs: Sequence[Mapping[str, Any]]) -> np.ndarray:
    """ICRs (M, 2) of messages with ``x``, ``y`` (null at infinity) and/or ``n``."""
    xy = np.column_stack([_scalars(msgs, "x"), _scalars(msgs, "y")]).reshape(-1, 2)
    given = np.isfinite(xy).all(axis=1)
    if given.all():
        return xy
    xy[~given] = _xy_from_n(_n_rows(msgs))[~given]
    return xy


def _json(meta: Mapping[str, str], key: str, path: Path) -> Any:
    """A metadata value decoded with the log reader's bounds; None when absent.

    Decoded as ``rerun`` decodes it (``logio.decode_json``: size, depth, integers
    beyond the float range, NaN tokens), so a value ``rerun`` refuses is refused here
    too, in one line, instead of raising deep in the figures.
    """
    from icrsync_cli.inputs.config import MAX_FILE_BYTES
    from icrsync_cli.logs.logio import decode_json

    raw = meta.get(key)
    if not isinstance(raw, str):
        return None
    try:
        return decode_json(raw, max_bytes=MAX_FILE_BYTES)
    except ValueError as err:
        raise PlotError(f"{path}: metadata.{key}: unreadable JSON: {err}") from None


def _wheels_of(meta: Mapping[str, str], rover: Any, width: int, path: Path):
    """Wheel names (from the metadata, else ``W1``...) and positions ((N, 2) m, or None
    unless every one is known) of a log's rover with ``width`` wheels."""
    rover_wheels = rover.get("wheels") if isinstance(rover, dict) else None
    names = _json(meta, "wheels", path)
    if not (isinstance(names, list) and len(names) == width):
        names = None
        if isinstance(rover_wheels, list) and len(rover_wheels) == width:
            names = [w.get("name") if isinstance(w, dict) else None for w in rover_wheels]
    if names is None or any(not isinstance(n, str) for n in names):
        names = [f"W{i + 1}" for i in range(width)]
    positions = None
    if isinstance(rover_wheels, list) and len(rover_wheels) == width:
        pos = np.array(
            [
                [_num(w.get("x")), _num(w.get("y"))] if isinstance(w, dict) else [np.nan] * 2
                for w in rover_wheels
            ]
        )
        if np.all(np.isfinite(pos)):
            positions = pos
    if positions is not None and np.any(np.abs(positions) > MAX_COORD):
        # The rover loader's bound: beyond it the figures' extents overflow.
        raise PlotError(f"{path}: metadata.rover: a wheel position is beyond ±{MAX_COORD:g} m")
    return list(names), positions


class _Run:
    """The parts of one log that the figures use."""

    def __init__(self, path: Path, data: Any) -> None:
        self.path = path
        self.show_file = False  # set when another plotted log has the same label
        self.truncated = bool(getattr(data, "truncated", False))
        topics: Mapping[str, list] = getattr(data, "topics", {}) or {}
        metadata: Mapping[str, Mapping[str, str]] = getattr(data, "metadata", {}) or {}
        meta: Mapping[str, str] = {}
        for name in _RUN_METADATA:
            if name in metadata:
                meta = metadata[name]
                break
        else:
            meta = next((m for m in metadata.values() if "controller" in m), {})

        # A recorded robot's log (icrsync analyze) has only what was measured.
        actual = topics.get("/steering/actual") or topics.get("/steering/measured") or []
        if not actual:
            raise PlotError(
                f"{path}: no /steering/actual or /steering/measured messages; "
                "cannot plot steering angles"
            )
        width = max(
            (len(m["angle"]) for m in actual if isinstance(m.get("angle"), list)), default=0
        )
        if width == 0:
            raise PlotError(f"{path}: /steering/actual has no 'angle' arrays")

        rover = _json(meta, "rover", path) or {}
        self.wheels, self.positions = _wheels_of(meta, rover, width, path)

        controller = rover.get("controller") if isinstance(rover, dict) else None
        eps = _num(controller.get("repulsion")) if isinstance(controller, dict) else math.nan
        self.repulsion = eps if math.isfinite(eps) else None

        self.controller = str(meta.get("controller") or "").strip()
        options = _json(meta, "controller_options", path)
        self.options: dict = options if isinstance(options, dict) else {}
        seq = _json(meta, "sequence", path)
        self.sequence: dict = seq if isinstance(seq, dict) else {}
        self.sequence_name = str(self.sequence.get("name") or meta.get("sequence_name") or "")

        self.t_angle = _times(actual)
        self.angle = _rows(actual, "angle", width)
        self.rate = _rows(actual, "rate", width)
        steering = rover.get("steering") if isinstance(rover, dict) else None
        max_rate = _num(steering.get("max_rate")) if isinstance(steering, dict) else math.nan
        self.max_rate = max_rate if math.isfinite(max_rate) and max_rate > 0 else None

        sync = topics.get("/sync") or []
        self.t_sync = _times(sync)
        self.rmse = _scalars(sync, "rmse")
        self.sync_xy = _xy_from_n(_n_rows(sync))
        plan = topics.get("/icr/plan") or []
        self.t_plan = _times(plan)
        self.plan_xy = _msg_xy(plan)

        forces = topics.get("/contact/forces") or []
        self.t_force = _times(forces)
        self.lateral = np.abs(_rows(forces, "lateral", width))

        self._read_events(topics)

    def _read_events(self, topics: Mapping[str, list]) -> None:
        """Event times, target ICRs and modes: from ``/events``, else the sequence in
        the metadata, else ``/icr/target``."""
        events = topics.get("/events") or []
        seq_events = self.sequence.get("events")
        seq_events = seq_events if isinstance(seq_events, list) else []
        seq_events = [e for e in seq_events if isinstance(e, dict)]
        if events:
            self.t_events = _times(events)
            self.targets = _msg_xy(events)
            modes = [str(m.get("mode") or "") for m in events]
            source = "/events"
        else:
            self.t_events = _times(seq_events)
            self.targets = np.array([_seq_icr(e) for e in seq_events]).reshape(-1, 2)
            modes = [""] * len(seq_events)
            source = "metadata.sequence"
        if not self.targets.size:
            target_msgs = topics.get("/icr/target") or []
            self.targets = _msg_xy(target_msgs)
            modes = [""] * len(self.targets)
            source = "/icr/target"
        finite = self.targets[np.isfinite(self.targets)]
        if np.any(np.abs(finite) > MAX_ICR_COORD):
            # The sequence loader's bound (an ICR farther is at infinity there).
            raise PlotError(
                f"{self.path}: {source}: a target ICR is beyond ±{MAX_ICR_COORD:g} m "
                "(the sequence loader's bound)"
            )
        self.t_events = self.t_events[np.isfinite(self.t_events)]
        seq_mode = str(self.sequence.get("mode") or "")
        self.mode = seq_mode or next((m for m in modes if m), "")
        self.target_modes = [m or seq_mode for m in modes]

    # ------------------------------------------------------------------ labels

    @property
    def label(self) -> str:
        """Controller name for a title or legend (the file name when unknown)."""
        c = self.controller
        name = controller_label(c, self.options) if c else self.path.stem
        return f"{name} [{self.path.name}]" if self.show_file and c else name

    @property
    def title(self) -> str:
        parts = [self.label]
        if self.sequence_name:
            parts.append(self.sequence_name)
        if self.truncated:
            parts.append("truncated log")
        return " · ".join(parts)

    @property
    def t_end(self) -> float:
        ts = [a[np.isfinite(a)] for a in (self.t_angle, self.t_sync, self.t_force)]
        return max((float(a.max()) for a in ts if a.size), default=0.0)

    def icr_path(self) -> tuple[np.ndarray, np.ndarray, str]:
        """``(t, xy, source)`` of the ICR path: /sync, or /icr/plan without /sync."""
        if len(self.t_sync):
            return self.t_sync, self.sync_xy, "/sync (ICR fitted to actual angles)"
        if len(self.t_plan):
            return self.t_plan, self.plan_xy, "/icr/plan"
        return np.empty(0), np.empty((0, 2)), ""

    def field_target(self) -> tuple[np.ndarray, bool]:
        """First point-turn target off the origin; ``(target, found)``."""
        if self.mode == _POINT_TURN or _POINT_TURN in self.target_modes:
            for (x, y), m in zip(self.targets, self.target_modes, strict=False):
                if m in ("", _POINT_TURN) and np.isfinite([x, y]).all() and math.hypot(x, y) > 1e-6:
                    return np.array([x, y]), True
        return np.array(_DEFAULT_FIELD_TARGET), False


def controller_label(name: str, options: Mapping[str, Any] | None = None) -> str:
    """One label per controller, everywhere: ``SM (synchronized)``, ``TO (time-optimal)``.

    A variant (``sm:saturation=paper``, or a log's ``controller_options``) appends its
    options: ``SM (synchronized) saturation=paper``. Unknown names are upper-cased.
    """
    base, _, variant = str(name).partition(":")
    label = _CONTROLLER_NAMES.get(base.lower(), base.upper())
    extra = [variant] if variant else []
    extra += [f"{k}={_option_text(v)}" for k, v in sorted((options or {}).items())]
    return " ".join([label, *extra])


def _option_text(v: Any) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    return str(v)


def _seq_icr(e: Mapping[str, Any]) -> tuple[float, float]:
    icr = e.get("icr")
    if isinstance(icr, (list, tuple)) and len(icr) == 2:
        x, y = _num(icr[0]), _num(icr[1])
        if math.isfinite(x) and math.isfinite(y):
            return x, y
    return math.nan, math.nan


#: The topics the figures read (``_Run``); the others are not decoded.
_TOPICS = (
    "/steering/actual",
    "/steering/measured",
    "/sync",
    "/icr/plan",
    "/contact/forces",
    "/events",
    "/icr/target",
)


#: The fields of the large topics that the figures use: the reader keeps them as arrays
#: (``logio.MessageTable``), so memory grows with the log only by these arrays.
_FIELDS = {
    "/steering/actual": ("t", "angle", "rate"),
    "/steering/measured": ("t", "angle", "rate"),
    "/sync": ("t", "rmse", "n"),
    "/icr/plan": ("t", "x", "y", "n"),
    "/contact/forces": ("t", "lateral"),
    "/icr/target": ("t", "x", "y", "n"),
}


def _load(path: Path) -> _Run:
    from icrsync_cli.logs.logio import LogError, read_log

    path = Path(path)
    try:
        # A truncated log is plotted as far as it goes; its LogTruncatedWarning is
        # left to the caller (the CLI reports it).
        data = read_log(path, topics=_TOPICS, fields=_FIELDS)  # only what the figures use
    except FileNotFoundError as e:
        raise PlotError(f"{path}: no such log file") from e
    except LogError as e:
        raise PlotError(str(e).splitlines()[0]) from e
    except OSError as e:
        raise PlotError(f"{path}: cannot read log: {e.strerror or e}") from e
    return _Run(path, data)


# --------------------------------------------------------------------------- helpers


def _event_lines(ax, run: _Run) -> None:
    for i, t in enumerate(run.t_events):
        ax.axvline(t, color="k", lw=0.8, alpha=0.7, zorder=1, label="event" if i == 0 else None)


def _note(ax, text: str) -> None:
    ax.text(
        0.5,
        0.5,
        text,
        transform=ax.transAxes,
        ha="center",
        va="center",
        fontsize=11,
        color="0.3",
        bbox={"boxstyle": "round", "fc": "0.95", "ec": "0.7"},
    )


def _wheel_colors(n: int) -> list:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _legend_right(ax) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)


def _time_series(
    runs: list[_Run], Figure, draw, title: str, ylabel: str, from_zero=False, sharey=True
):
    """One row per run, sharing the time axis.

    ``sharey`` puts every row on one scale (angles, which compare at a glance);
    without it each row scales to its own data, so that 0.001° under one controller
    and 5° under another both show (RMSE, forces).
    """
    fig = Figure(figsize=(_ROW_SIZE[0], _ROW_SIZE[1] * len(runs)), layout="constrained")
    axes = fig.subplots(len(runs), 1, sharex=True, sharey=sharey, squeeze=False)[:, 0]
    t_end = max(r.t_end for r in runs)
    for ax, run in zip(axes, runs, strict=True):
        draw(ax, run)
        ax.set_title(run.title)
        ax.set_ylabel(ylabel)
        _legend_right(ax)
    axes[-1].set_xlabel("time (s)")
    if from_zero:  # after every row is drawn (shared or not)
        for ax in axes[:1] if sharey else axes:
            ax.autoscale_view()
            bottom, top = ax.get_ylim()
            ax.set_ylim(0.0, max(top, 1e-6))
    if t_end > 0:
        axes[-1].set_xlim(0.0, t_end)
    fig.suptitle(title, fontsize=12)
    return fig


# --------------------------------------------------------------------------- figures


def _fig_angles(runs: list[_Run], Figure):
    def draw(ax, run: _Run) -> None:
        _event_lines(ax, run)
        for j, (name, c) in enumerate(zip(run.wheels, _wheel_colors(len(run.wheels)), strict=True)):
            ax.plot(run.t_angle, np.degrees(run.angle[:, j]), color=c, lw=1.4, label=name)

    return _time_series(
        runs, Figure, draw, "Steering angles (paper Fig. 10)", "steering angle (deg)"
    )


def _fig_rates(runs: list[_Run], Figure):
    """Steering rates over Omega_max (deg/s when the log has no rover limits)."""

    def scale(run: _Run) -> float:
        return 1.0 / run.max_rate if run.max_rate else math.degrees(1.0)

    def draw(ax, run: _Run) -> None:
        _event_lines(ax, run)
        if not np.isfinite(run.rate).any():
            _note(ax, "no steering rates in this log")
            return
        for j, (name, c) in enumerate(zip(run.wheels, _wheel_colors(len(run.wheels)), strict=True)):
            ax.plot(run.t_angle, run.rate[:, j] * scale(run), color=c, lw=1.2, label=name)
        if run.max_rate:
            for sign in (-1.0, 1.0):
                ax.axhline(sign, color="0.3", ls="--", lw=0.9)
            peak = np.nanmax(np.abs(run.rate)) * scale(run)
            ax.text(
                0.99,
                0.95,
                f"peak {peak:.2f} Ω_max",
                transform=ax.transAxes,
                ha="right",
                va="top",
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.7", "alpha": 0.9},
            )

    known = all(r.max_rate for r in runs)
    return _time_series(
        runs,
        Figure,
        draw,
        "Steering rates" + (" over the rover's Ω_max (dashed: ±Ω_max)" if known else ""),
        "rate / Ω_max" if known else "steering rate (deg/s)",
    )


def _fig_rmse(runs: list[_Run], Figure):
    def draw(ax, run: _Run) -> None:
        ok = np.isfinite(run.t_sync) & np.isfinite(run.rmse)
        if not ok.any():
            _event_lines(ax, run)
            _note(ax, "no /sync data in this log")
            return
        _event_lines(ax, run)
        deg = np.degrees(run.rmse[ok])
        ax.plot(run.t_sync[ok], deg, color="C3", lw=1.4, label="RMSE")
        ax.text(
            0.99,
            0.95,
            f"mean {deg.mean():.3g}°, max {deg.max():.3g}°",
            transform=ax.transAxes,
            ha="right",
            va="top",
            bbox={"boxstyle": "round", "fc": "white", "ec": "0.7", "alpha": 0.9},
        )

    return _time_series(
        runs,
        Figure,
        draw,
        "Steering synchronization error (paper Fig. 9)"
        + ("; each row has its own y scale" if len(runs) > 1 else ""),
        "steering RMSE (deg)",
        from_zero=True,
        sharey=False,
    )


def _fig_lateral(runs: list[_Run], Figure):
    def draw(ax, run: _Run) -> None:
        _event_lines(ax, run)
        ok = np.isfinite(run.t_force)
        if not ok.any():
            _note(ax, "no contact-model data in this log")
            return
        lat = run.lateral[ok]
        for j, (name, c) in enumerate(zip(run.wheels, _wheel_colors(len(run.wheels)), strict=True)):
            ax.plot(run.t_force[ok], lat[:, j], color=c, lw=1.2, label=name)
        if np.isfinite(lat).any():
            ax.text(
                0.99,
                0.95,
                f"mean |F_lat| {np.nanmean(lat):.3g} N",
                transform=ax.transAxes,
                ha="right",
                va="top",
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.7", "alpha": 0.9},
            )

    return _time_series(
        runs,
        Figure,
        draw,
        "Lateral wheel forces, contact model — modelled, not measured (cf. paper Fig. 8)"
        + ("\neach row has its own y scale" if len(runs) > 1 else ""),
        "|lateral force| (N), contact model",
        from_zero=True,
        sharey=False,
    )


def _chassis(ax, run: _Run, label_wheels: bool = True) -> np.ndarray:
    """Draw the chassis and wheels; return the wheel positions (N, 2), m."""
    from matplotlib.patches import Rectangle

    pos = run.positions
    if pos is None:
        return np.empty((0, 2))
    (x0, y0), (x1, y1) = pos.min(axis=0), pos.max(axis=0)
    ax.add_patch(
        Rectangle((x0, y0), x1 - x0, y1 - y0, fc="0.8", ec="0.5", lw=1.0, zorder=0, label="chassis")
    )
    ax.plot(pos[:, 0], pos[:, 1], "s", color="0.25", ms=7, zorder=3, label="wheels")
    if label_wheels:
        for (x, y), name in zip(pos, run.wheels, strict=True):
            ax.annotate(
                name,
                (x, y),
                # Inside the chassis: ICR targets often sit just outside the wheels.
                xytext=(0, -8 if y >= 0 else 8),
                textcoords="offset points",
                ha="center",
                va="top" if y >= 0 else "bottom",
                fontsize=9,
                color="0.15",
                zorder=4,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
            )
    return pos


def _clip(xy: np.ndarray, half: float) -> np.ndarray:
    """Points outside the view box (or at infinity) become NaN, breaking the line."""
    out = np.array(xy, dtype=float).reshape(-1, 2)
    bad = ~np.all(np.isfinite(out), axis=1) | np.any(np.abs(out) > half, axis=1)
    out[bad] = np.nan
    return out


def _view_half(points: list[np.ndarray], floor: float) -> float:
    """Half-size of a square view box that shows the given points, capped at 3 m."""
    half = floor
    for p in points:
        p = np.asarray(p, dtype=float).reshape(-1, 2)
        p = p[np.all(np.isfinite(p), axis=1)]
        p = p[np.all(np.abs(p) <= _VIEW_LIMIT, axis=1)]
        if p.size:
            half = max(half, float(np.abs(p).max()) * 1.1 + 0.1)
    return min(half, _VIEW_LIMIT)


def _fig_icr(runs: list[_Run], Figure):
    fig = Figure(figsize=(9.0, 6.5), layout="constrained")
    ax = fig.add_subplot()
    base = next((r for r in runs if r.positions is not None), runs[0])
    pos = _chassis(ax, base)
    paths = [r.icr_path() for r in runs]
    targets = np.vstack([r.targets for r in runs]) if runs else np.empty((0, 2))
    floor = float(np.abs(pos).max()) * 1.3 if pos.size else 1.0
    half = _view_half([p[1] for p in paths] + [targets], floor)

    sources = set()
    any_path = False
    for k, (run, (t, xy, source)) in enumerate(zip(runs, paths, strict=True)):
        color = _PATH_COLORS[k % len(_PATH_COLORS)]
        if not len(t):
            continue
        sources.add(source)
        clipped = _clip(xy, half)
        if np.isfinite(clipped).any():
            any_path = True
        ax.plot(clipped[:, 0], clipped[:, 1], "-", color=color, lw=1.6, label=run.label, zorder=2)
        marks = _time_marks(t, _MARKER_STEP)
        mxy = clipped[marks]
        ax.plot(
            mxy[:, 0],
            mxy[:, 1],
            "o",
            ms=4,
            mfc="white",
            mec=color,
            zorder=3,
        )
        _direction_arrows(ax, t, clipped, color, 0.05 * half)
    if any_path:  # neutral legend entries for the markers and arrows of all logs
        ax.plot(
            [], [], "o", ms=4, mfc="white", mec="0.3", label=f"markers every {_MARKER_STEP:g} s"
        )
        ax.plot(
            [], [], marker=r"$\rightarrow$", ls="", ms=10, color="0.3", label="direction of travel"
        )
    tgt = _clip(targets, half)
    tgt = tgt[np.all(np.isfinite(tgt), axis=1)]
    if tgt.size:
        tgt = np.unique(np.round(tgt, 9), axis=0)
        ax.plot(
            tgt[:, 0],
            tgt[:, 1],
            "o",
            color="tab:green",
            ms=9,
            mec="darkgreen",
            zorder=5,
            label="target ICR",
        )
    if not any_path:
        ax.text(
            0.5,
            0.1,
            "no finite ICR inside the view (no /sync or /icr/plan data)"
            if not sources
            else "ICR outside the view or at infinity throughout",
            transform=ax.transAxes,
            ha="center",
            color="0.3",
            bbox={"boxstyle": "round", "fc": "0.95", "ec": "0.7"},
        )
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("ICR x, body frame (m), forward")
    ax.set_ylabel("ICR y, body frame (m), left")
    src = ", ".join(sorted(sources)) or "no ICR data"
    ax.set_title(
        f"ICR path (paper Fig. 11)\nfrom {src}; points at infinity or beyond ±{half:.2g} m clipped",
        fontsize=10,
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    return fig


def _direction_arrows(ax, t: np.ndarray, xy: np.ndarray, color, length: float) -> None:
    """Arrowheads along a path every ``_ARROW_STEP`` s, pointing the way the ICR moves.

    ``xy`` is the clipped path (NaN outside the view); an arrow is drawn where the
    path moves between a mark and the next sample, with a fixed length in data units.
    """
    idx = _time_marks(t, _ARROW_STEP)
    idx = idx[idx + 1 < len(xy)]
    d = xy[idx + 1] - xy[idx]
    norm = np.hypot(d[:, 0], d[:, 1])
    ok = np.isfinite(norm) & (norm > 1e-9) & np.all(np.isfinite(xy[idx]), axis=1)
    if not ok.any():
        return
    u = d[ok] / norm[ok, None] * length
    p = xy[idx[ok]]
    ax.quiver(
        p[:, 0],
        p[:, 1],
        u[:, 0],
        u[:, 1],
        color=color,
        angles="xy",
        scale_units="xy",
        scale=1.0,
        width=0.004,
        headwidth=4.5,
        headlength=5.0,
        headaxislength=4.5,
        pivot="mid",
        zorder=4,
    )


def _time_marks(t: np.ndarray, step: float) -> np.ndarray:
    """Indices of the first sample at or after every multiple of ``step`` (t sorted)."""
    t = np.asarray(t, dtype=float)
    good = np.flatnonzero(np.isfinite(t))
    if not good.size:
        return np.zeros(0, dtype=int)
    tg = t[good]
    ticks = np.arange(math.ceil(tg[0] / step - 1e-9) * step, tg[-1] + 1e-9, step)
    idx = np.searchsorted(tg, ticks - 1e-9)
    return np.unique(good[idx[idx < len(tg)]])


def _fig_field(run: _Run, Figure):
    import matplotlib
    from matplotlib.colors import Normalize

    from icrsync_cli.core.controllers import potential_field

    target, found = run.field_target()
    eps = run.repulsion if run.repulsion is not None else 0.5
    ref = float(np.hypot(*target))

    pos = run.positions if run.positions is not None else np.zeros((0, 2))
    ext = np.vstack([np.abs(pos), np.abs(target)[None, :], [[0.7, 0.5]]])
    hx, hy = (ext.max(axis=0) * 1.35).tolist()
    fig = Figure(figsize=(9.0, max(4.5, 6.6 * hy / hx + 2.0)), layout="constrained")
    ax = fig.add_subplot()
    _chassis(ax, run)
    xs = np.linspace(-hx, hx, 25)
    ys = np.linspace(-hy, hy, 17)
    X, Y = np.meshgrid(xs, ys)
    q = np.stack([X, Y], axis=-1)
    f = potential_field(q, target, eps, ref)
    mag = np.hypot(f[..., 0], f[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        U = np.where(mag > 0, f[..., 0] / mag, 0.0)
        V = np.where(mag > 0, f[..., 1] / mag, 0.0)
    cmap = matplotlib.colormaps["magma_r"]
    vmax = float(mag.max()) or 1.0
    norm = Normalize(vmin=-0.15 * vmax, vmax=vmax)  # the weakest arrows stay visible
    step = min(xs[1] - xs[0], ys[1] - ys[0])
    quiv = ax.quiver(
        X,
        Y,
        U * step * 0.8,
        V * step * 0.8,
        mag,
        cmap=cmap,
        norm=norm,
        angles="xy",
        scale_units="xy",
        scale=1.0,
        width=0.003,
        pivot="mid",
        zorder=2,
    )
    cbar = fig.colorbar(quiv, ax=ax, label="|force| (m)", fraction=0.04, pad=0.02, shrink=0.8)
    cbar.ax.set_ylim(0.0, vmax)
    ax.plot(
        target[0],
        target[1],
        "o",
        color="tab:green",
        ms=11,
        mec="darkgreen",
        zorder=5,
        label="target ICR",
    )
    ax.set_xlim(-hx, hx)
    ax.set_ylim(-hy, hy)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("ICR x, body frame (m), forward")
    ax.set_ylabel("ICR y, body frame (m), left")
    where = "first point-turn target" if found else "default target"
    why = "" if found else " (log is not a point turn)"
    ax.set_title(
        f"Point-turn potential field (paper Fig. 5)\n{where} ({target[0]:.2f}, {target[1]:.2f}) m"
        f"{why}, ε = {eps:g}; arrows: direction, colour: magnitude",
        fontsize=10,
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, frameon=False)
    return fig


# --------------------------------------------------------------------------- public API


def plot_logs(
    paths: Sequence[Path],
    out_dir: Path,
    fmt: str = "png",
    dpi: int = 150,
    progress: Callable[[Path], None] | None = None,
) -> list[Path]:
    """Write the paper's result figures for one or more run logs.

    Parameters
    ----------
    paths : sequence of Path
        MCAP run logs. With several, the time series get one row per log (first log
        on top) and the ICR path overlays them; the potential field uses the first,
        and is drawn only when it is a point turn with a target off the origin (the
        field of eq. 7 exists in point-turn mode only).
    out_dir : Path
        Output directory, created if missing.
    fmt : str
        ``png``, ``svg`` or ``pdf``.
    dpi : int
        Resolution (png) and rasterisation resolution.
    progress : callable, optional
        Called with each file's path once it is written.

    Returns
    -------
    list of Path
        The files, in the order of :data:`FIGURES` (without the potential field
        unless the first log is a point turn).

    Raises
    ------
    PlotError
        No logs, an unreadable log, a log without ``/steering/actual``, or a bad
        format.
    """
    fmt = _check_format(fmt)
    paths = [Path(p) for p in paths]
    if not paths:
        raise PlotError("no logs to plot")
    runs = [_load(p) for p in paths]
    labels = [r.label for r in runs]
    for r in runs:
        r.show_file = labels.count(r.label) > 1
    matplotlib, Figure = _mpl()
    out_dir = _make_dir(out_dir)
    builders = {
        "steering_angles": lambda: _fig_angles(runs, Figure),
        "steering_rates": lambda: _fig_rates(runs, Figure),
        "steering_rmse": lambda: _fig_rmse(runs, Figure),
        "lateral_forces": lambda: _fig_lateral(runs, Figure),
        "icr_path": lambda: _fig_icr(runs, Figure),
        "potential_field": lambda: _fig_field(runs[0], Figure),
    }
    if not runs[0].field_target()[1]:
        del builders["potential_field"]
    written = []
    with matplotlib.rc_context(_rc()):
        for stem in FIGURES:
            if stem in builders:
                written.append(_save(builders[stem](), out_dir, stem, fmt, dpi))
                if progress is not None:
                    progress(written[-1])
    return written


def _cell_value(cell: Mapping[str, Any], key: str) -> float:
    v = cell.get(key)
    return _num(v)


def _fmt_value(v: float) -> str:
    """A bar label: 3 significant digits, thousands without an exponent."""
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    return f"{v:.3g}"


def _bars(
    ax,
    seqs: list[str],
    ctrls: list[str],
    values: dict,
    ylabel: str,
    title: str,
    legend: bool = True,
    spreads: dict | None = None,
    percent: dict | None = None,
) -> None:
    """Grouped bars on a log scale: one group per sequence, one bar per controller.

    ``values`` and ``spreads`` map (sequence, controller) to lists (one item per
    cell); several cells are averaged and shown as dots, a spread as an error bar.
    ``percent`` (same keys) adds a "(x %)" to the value labels, e.g. % of the maximum.
    The log scale shows 0.001° beside 5°; every bar carries its value, and a zero
    (which a log axis cannot draw) is labelled at the bottom of the axis.
    """
    n = max(len(ctrls), 1)
    width = 0.8 / n
    top = 0.0  # highest bar, error bar or dot
    low = math.inf  # smallest positive value
    zeros = []  # x of bars whose value is exactly 0
    x = np.arange(len(seqs), dtype=float)
    for k, c in enumerate(ctrls):
        means, errs, singles, texts = [], [], [], []  # per sequence
        for s in seqs:
            present = (s, c) in values  # absent: no such cell; present but NaN: "n/a"
            vals = [v for v in values.get((s, c), []) if math.isfinite(v)]
            sp = [v for v in (spreads or {}).get((s, c), []) if math.isfinite(v)]
            means.append(float(np.mean(vals)) if vals else math.nan)
            errs.append(float(np.mean(sp)) if vals and sp else 0.0)
            singles.append(vals)
            pc = [v for v in (percent or {}).get((s, c), []) if math.isfinite(v)]
            text = _fmt_value(means[-1]) if vals else ("n/a" if present else "")
            if vals and pc:
                text += f"\n({np.mean(pc):.1f} %)"
            texts.append(text)
        xk = x - 0.4 + width * (k + 0.5)
        label = controller_label(c)
        yerr = errs if any(e > 0 for e in errs) else None
        bars = ax.bar(
            xk,
            np.nan_to_num(means),
            width * 0.92,
            label=label,
            color=f"C{k}",
            yerr=yerr,
            capsize=4 if yerr else 0,
            error_kw={"elinewidth": 1.0},
        )
        ax.bar_label(bars, labels=texts, fontsize=8, padding=2)
        for xi, vals in zip(xk, singles, strict=True):
            if len(vals) > 1:
                ax.plot([xi] * len(vals), vals, "k.", ms=4, zorder=3)
            top = max([top, *vals])
            low = min([low, *(v for v in vals if v > 0)])
            if vals and float(np.mean(vals)) == 0.0:
                zeros.append(xi)
        top = max([top] + [m + e for m, e in zip(means, errs, strict=True) if math.isfinite(m)])
    ax.set_xticks(x, seqs)
    ax.set_xlabel("sequence")
    ax.set_ylabel(ylabel + ", log scale")
    ax.set_title(title)
    ax.set_yscale("log")
    if top > 0:
        # A decade below the smallest bar; room above the largest for its labels.
        bottom = (low if math.isfinite(low) else top) / 10.0
        ax.set_ylim(bottom, top * (8.0 if percent else 5.0))
        for xi in zeros:
            ax.text(xi, bottom, "0", ha="center", va="bottom", fontsize=8)
    ax.grid(axis="x", visible=False)
    if legend:
        ax.legend(title="controller", loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)


def _comparison_keys(cells: list) -> tuple[list[str], list[str]]:
    """The sequences and the controllers of comparison cells, in first-seen order."""
    if not cells:
        raise PlotError("no comparison cells to plot")
    seqs: list[str] = []
    ctrls: list[str] = []
    for i, c in enumerate(cells):
        if not isinstance(c, Mapping) or "sequence" not in c or "controller" not in c:
            raise PlotError(f"comparison cell {i} has no 'sequence' or 'controller'")
        s, k = str(c["sequence"]), str(c["controller"])
        if s not in seqs:
            seqs.append(s)
        if k not in ctrls:
            ctrls.append(k)
    return seqs, ctrls


def _comparison_figures(Figure, width, seqs, ctrls, collect, has_pct, save) -> None:
    """``plot_comparison``'s three figures: RMSE, lateral force, drive effort."""
    fig = Figure(figsize=(1.5 * width + 1.5, 4.5), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for ax, key, what in ((ax1, "rmse_mean_deg", "mean"), (ax2, "rmse_max_deg", "max")):
        _bars(
            ax,
            seqs,
            ctrls,
            collect(key),
            "steering RMSE (deg)",
            f"{what} RMSE",
            legend=ax is ax2,
            spreads=collect(f"{key}_spread"),
        )
    fig.suptitle("Steering synchronization error by sequence and controller", fontsize=12)
    save(fig, "compare_rmse")

    fig = Figure(figsize=(width + 2.0, 4.5), layout="constrained")
    _bars(
        fig.add_subplot(),
        seqs,
        ctrls,
        collect("lateral_force_mean_n"),
        "mean |lateral force| (N), contact model",
        "Mean lateral wheel force, contact model (modelled, not measured)",
        spreads=collect("lateral_force_mean_n_spread"),
    )
    save(fig, "compare_lateral_force")

    fig = Figure(figsize=(width + 2.0, 4.5), layout="constrained")
    _bars(
        fig.add_subplot(),
        seqs,
        ctrls,
        collect("drive_effort"),
        "drive effort (N·s), contact model",
        "Drive effort ∫Σ(|F_long| + rolling resistance) dt, contact model (modelled)"
        + (
            "\nlabels: N·s (% of the largest in its sequence, cf. paper Table III)"
            if has_pct
            else ""
        ),
        spreads=collect("drive_effort_spread"),
        percent=collect("drive_effort_pct_of_max") if has_pct else None,
    )
    save(fig, "compare_drive_effort")


def plot_comparison(
    cells: Sequence[Mapping[str, Any]],
    out_dir: Path,
    fmt: str = "png",
    dpi: int = 150,
    progress: Callable[[Path], None] | None = None,
) -> list[Path]:
    """Write grouped bar charts of a comparison, one bar per controller per sequence.

    Parameters
    ----------
    cells : sequence of dict
        Each with ``sequence``, ``controller``, ``rmse_mean_deg``, ``rmse_max_deg``,
        ``lateral_force_mean_n`` and ``drive_effort`` (both from the contact model),
        ``arrival_ratio_mean`` (may be None) and ``commands_saturated``. Several
        cells for the same (sequence, controller) are averaged, and shown as dots.
    out_dir : Path
        Output directory, created if missing.
    fmt : str
        ``png``, ``svg`` or ``pdf``.
    dpi : int
        Resolution.
    progress : callable, optional
        Called with each file's path once it is written.

    Returns
    -------
    list of Path
        The files, in the order of :data:`COMPARISON_FIGURES`.

    Raises
    ------
    PlotError
        No cells, a cell without ``sequence``/``controller``, or a bad format.
    """
    fmt = _check_format(fmt)
    cells = list(cells)
    seqs, ctrls = _comparison_keys(cells)

    def collect(key: str) -> dict:
        out: dict[tuple[str, str], list[float]] = {}
        for c in cells:
            out.setdefault((str(c["sequence"]), str(c["controller"])), []).append(
                _cell_value(c, key)
            )
        return out

    has_pct = any("drive_effort_pct_of_max" in c for c in cells)
    matplotlib, Figure = _mpl()
    out_dir = _make_dir(out_dir)
    width = max(6.0, 2.0 + 1.2 * len(seqs) * max(1, len(ctrls)) * 0.6)
    written = []

    def save(fig, name: str) -> None:
        written.append(_save(fig, out_dir, name, fmt, dpi))
        if progress is not None:
            progress(written[-1])

    with matplotlib.rc_context(_rc()):
        _comparison_figures(Figure, width, seqs, ctrls, collect, has_pct, save)
    return written
