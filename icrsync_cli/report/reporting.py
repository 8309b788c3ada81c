"""Tables of run summaries: the single-run metrics table and the comparison table.

Pure data in, text out; the CLI prints what these return.
"""

from __future__ import annotations

import math
import statistics

#: Events whose lower bound is shorter than this are not transitions worth timing
#: (e.g. the first event, which the wheels start aligned to).
MIN_TIMED_TRANSITION_S = 1.0


def arrival_ratios(summary: dict) -> list[float]:
    """``arrival_s / lower_bound_s`` of every timed event that arrived."""
    return [
        a["arrival_s"] / a["lower_bound_s"]
        for a in summary["arrivals"]
        if a["arrival_s"] is not None and a["lower_bound_s"] >= MIN_TIMED_TRANSITION_S
    ]


def optimum_ratios(summary: dict, optimum: list[float | None] | None) -> list[float]:
    """``arrival_s / T*`` of every event with a known optimum that started at rest.

    ``optimum`` holds ``T*`` at 0.5° arrival per event (``optimum_table``); ``T*`` is a
    rest-to-rest figure, so an event counts only when the previous one had arrived.
    """
    if not optimum:
        return []
    arrivals = summary["arrivals"]
    out = []
    for i, a in enumerate(arrivals):
        t_star = optimum[i] if i < len(optimum) else None
        rested = i > 0 and arrivals[i - 1]["arrival_s"] is not None
        if t_star and rested and a["arrival_s"] is not None:
            out.append(a["arrival_s"] / t_star)
    return out


def unreached(summary: dict) -> int:
    """Timed events not reached before the next one."""
    return sum(
        1
        for a in summary["arrivals"]
        if a["arrival_s"] is None and a["lower_bound_s"] >= MIN_TIMED_TRANSITION_S
    )


def too_short(summary: dict) -> int:
    """Events whose lower bound is under ``MIN_TIMED_TRANSITION_S``: not timed."""
    return sum(1 for a in summary["arrivals"] if a["lower_bound_s"] < MIN_TIMED_TRANSITION_S)


def arrival_counts(summary: dict) -> str:
    """``timed + unreached + too short = events``, as text with the cut-off stated."""
    timed, missed, short = len(arrival_ratios(summary)), unreached(summary), too_short(summary)
    return (
        f"{timed} timed + {missed} not reached before the next event + {short} too short "
        f"(bound < {MIN_TIMED_TRANSITION_S:g} s) = {timed + missed + short} events"
    )


def run_table(summary: dict) -> str:
    """A short metrics table for one run."""
    ratios = arrival_ratios(summary)
    rows = [
        ("controller", summary["controller"]),
        ("sequence", f"{summary['sequence']} ({summary['mode']})"),
        ("simulated", f"{summary['duration_s']:.1f} s, {summary['periods']} periods"),
        (
            "steering RMSE",
            f"mean {summary['steering_rmse_deg']['mean']:.4f}°, "
            f"max {summary['steering_rmse_deg']['max']:.4f}°",
        ),
        (
            "peak rate / accel",
            f"{summary['limits']['max_rate_ratio']:.3f} Ω_max, "
            f"{summary['limits']['max_accel_ratio']:.3f} A_max",
        ),
        ("commands clipped", str(summary["commands_saturated"])),
        ("final error", f"{summary['final_error_deg']:.4f}°"),
        (
            "arrival / bound",
            (f"mean {statistics.fmean(ratios):.2f}" if ratios else "none timed")
            + f"; {arrival_counts(summary)}",
        ),
        ("lateral force*", f"mean {summary['lateral_force_n']['mean']:.3f} N"),
        ("drive effort*", f"{summary['drive_effort']:.2f} N·s"),
    ]
    if "estimate_error_deg" in summary:
        e = summary["estimate_error_deg"]
        rows.append(
            (
                "estimate error",
                f"mean {e['mean']:.4f}°, max {e['max']:.4f}° on the sphere",
            )
        )
    if summary.get("deactivations"):
        rows.append(
            (
                "deactivated",
                ", ".join(f"{d['wheel']} at {d['t']:.1f} s" for d in summary["deactivations"]),
            )
        )
    if summary.get("interrupted"):
        rows.append(("interrupted", "yes: the log holds every completed period"))
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    lines.append("* contact model output (docs/theory.md §10), not a hardware measurement")
    return "\n".join(lines)


def poles_table(info: dict) -> str:
    """The closed-loop poles of eq. 8 (docs/theory.md §5) as a labelled table.

    ``info`` is what ``controllers.closed_loop_poles`` returns.
    """
    rows = [
        (f"z{i + 1}", f"{re:+.4f}", f"{im:+.4f}", f"{math.hypot(re, im):.4f}")
        for i, (re, im) in enumerate(info["poles"])
    ]
    yes = {True: "yes", False: "no"}
    head = f"nested P-controller, eq. 8: Kv {info['kv']:g}, Ka {info['ka']:g}, T {info['T']:g} s\n"
    return (
        head
        + _table(("pole", "real", "imaginary", "|z|"), rows, "")
        + f"stable (every |z| < 1): {yes[bool(info['stable'])]}\n"
        + f"no overshoot (poles real and positive): {yes[bool(info['no_overshoot'])]}"
    )


def _mean_spread(values: list[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    mean = statistics.fmean(values)
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    return mean, spread


def comparison_cells(
    results: dict[tuple[str, str], list[dict]], optimum: dict[str, list] | None = None
) -> list[dict]:
    """Aggregate per (sequence, controller) over repeats, with relative figures.

    Parameters
    ----------
    results : dict
        ``{(sequence name, controller): [summary, ...]}`` in display order; the first
        controller of each sequence is the reference for the lateral-force change.
    optimum : dict, optional
        ``{sequence name: [T* per event or None]}`` (``optimum_table``), s.

    Returns
    -------
    list of dict
        One cell per key, JSON-ready.
    """
    cells = []
    for (seq, ctrl), summaries in results.items():
        rmse_mean = _mean_spread([s["steering_rmse_deg"]["mean"] for s in summaries])
        rmse_max = _mean_spread([s["steering_rmse_deg"]["max"] for s in summaries])
        lat = _mean_spread([s["lateral_force_n"]["mean"] for s in summaries])
        eff = _mean_spread([s["drive_effort"] for s in summaries])
        ratios = [r for s in summaries for r in arrival_ratios(s)]
        best = (optimum or {}).get(seq)
        t_star = [r for s in summaries for r in optimum_ratios(s, best)]
        lost = _mean_spread([s["distance_lost_m"] for s in summaries])
        cells.append(
            {
                "sequence": seq,
                "controller": ctrl,
                "repeats": len(summaries),
                "seeds": [s["seed"] for s in summaries],
                "rmse_mean_deg": rmse_mean[0],
                "rmse_mean_deg_spread": rmse_mean[1],
                "rmse_max_deg": rmse_max[0],
                "rmse_max_deg_spread": rmse_max[1],
                "lateral_force_mean_n": lat[0],
                "lateral_force_mean_n_spread": lat[1],
                "drive_effort": eff[0],
                "drive_effort_spread": eff[1],
                "arrival_ratio_mean": statistics.fmean(ratios) if ratios else None,
                "t_star_ratio_mean": statistics.fmean(t_star) if t_star else None,
                "t_star_ratio_max": max(t_star) if t_star else None,
                "t_star_timed": len(t_star),
                "distance_lost_m": lost[0],
                "distance_lost_m_spread": lost[1],
                "rmse_rolling_deg": statistics.fmean(
                    [s["steering_rmse_rolling_deg"] for s in summaries]
                ),
                "transitions_timed": len(ratios),
                "transitions_unreached": sum(unreached(s) for s in summaries),
                "transitions_too_short": sum(too_short(s) for s in summaries),
                "events": sum(len(s["arrivals"]) for s in summaries),
                "commands_saturated": sum(s["commands_saturated"] for s in summaries),
            }
        )
    for seq in dict.fromkeys(c["sequence"] for c in cells):
        group = [c for c in cells if c["sequence"] == seq]
        ref = group[0]["lateral_force_mean_n"]
        top = max(c["drive_effort"] for c in group)
        for c in group:
            c["lateral_force_change_pct"] = (
                100.0 * (c["lateral_force_mean_n"] - ref) / ref if ref > 0 else None
            )
            c["drive_effort_pct_of_max"] = 100.0 * c["drive_effort"] / top if top > 0 else None
    return cells


def comparison_table(cells: list[dict]) -> str:
    """The wide Table III: one row per sequence and controller."""
    head = (
        "sequence",
        "ctrl",
        "RMSE mean°",
        "RMSE max°",
        "lat. force* N",
        "Δ vs 1st",
        "effort* %max",
        "arrival/bound",
        "arrival/T*",
        "dist. lost m",
        "clipped",
    )

    def pm(v, s, fmt):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return "–"
        return f"{v:{fmt}}" + (f" ±{s:{fmt}}" if s else "")

    rows = []
    for c in cells:
        ratio = c["arrival_ratio_mean"]
        rows.append(
            (
                c["sequence"],
                c["controller"],
                pm(c["rmse_mean_deg"], c["rmse_mean_deg_spread"], ".4f"),
                pm(c["rmse_max_deg"], c["rmse_max_deg_spread"], ".3f"),
                pm(c["lateral_force_mean_n"], c["lateral_force_mean_n_spread"], ".3f"),
                "–"
                if c["lateral_force_change_pct"] is None
                else f"{c['lateral_force_change_pct']:+.1f}%",
                "–"
                if c["drive_effort_pct_of_max"] is None
                else f"{c['drive_effort_pct_of_max']:.2f}%",
                ("–" if ratio is None else f"{ratio:.2f}")
                + f" ({c['transitions_timed']} timed, {c['transitions_unreached']} unreached, "
                f"{c['transitions_too_short']} short, of {c['events']})",
                "–"
                if c["t_star_ratio_mean"] is None
                else f"{c['t_star_ratio_mean']:.3f} (max {c['t_star_ratio_max']:.3f}, "
                f"{c['t_star_timed']} timed)",
                pm(c["distance_lost_m"], c["distance_lost_m_spread"], ".3f"),
                str(c["commands_saturated"]),
            )
        )
    return _table(
        head,
        rows,
        "* contact model output (docs/theory.md §10), not a hardware measurement; "
        "± is the standard deviation over repeats; arrival/bound over the timed events "
        f"(short: bound < {MIN_TIMED_TRANSITION_S:g} s, not timed); T*: the minimum-time "
        "synchronized transition from rest (docs/optimum.md); dist. lost: the rover "
        "centre's path at the commanded speed minus the path it covered",
    )


def transition_table(
    results: dict[tuple[str, str], list[dict]], optimum: dict[str, list] | None = None
) -> str:
    """Per transition and controller: arrival, lower bound, ratios, RMSE, clipped.

    Uses the first repeat of each cell; ``optimum`` as in :func:`comparison_cells`
    (the ratio to ``T*`` is shown where the transition started at rest). A transition
    is an event whose lower bound (README, "Arrival and its lower bound") is at least
    ``MIN_TIMED_TRANSITION_S``.
    """
    head = (
        "sequence",
        "event",
        "target",
        "ctrl",
        "arrival s",
        "bound s",
        "ratio",
        "T* s",
        "arrival/T*",
        "RMSE mean°",
        "clipped",
    )
    rows = []
    sequences = list(dict.fromkeys(seq for seq, _ in results))
    for seq in sequences:
        cells = [(ctrl, summaries[0]) for (s, ctrl), summaries in results.items() if s == seq]
        first = cells[0][1]["arrivals"]
        best = (optimum or {}).get(seq) or []
        for i, ref in enumerate(first):
            if ref["lower_bound_s"] < MIN_TIMED_TRANSITION_S:
                continue
            for ctrl, summary in cells:
                if i >= len(summary["arrivals"]):  # an interrupted run ends early
                    continue
                a = summary["arrivals"][i]
                arrival = a["arrival_s"]
                t_star = best[i] if i < len(best) else None
                rested = i > 0 and summary["arrivals"][i - 1]["arrival_s"] is not None
                shown = t_star is not None and rested and arrival is not None
                rows.append(
                    (
                        seq,
                        f"{i} (t={a['t']:g} s)",
                        a.get("target", "–"),
                        ctrl,
                        "–" if arrival is None else f"{arrival:.1f}",
                        f"{a['lower_bound_s']:.1f}",
                        # Each run's own bound: another controller's state at the
                        # event may leave this one a bound under the cut-off (even 0).
                        "–"
                        if arrival is None or a["lower_bound_s"] < MIN_TIMED_TRANSITION_S
                        else f"{arrival / a['lower_bound_s']:.2f}",
                        "–" if t_star is None else f"{t_star:.2f}",
                        f"{arrival / t_star:.3f}" if shown else "–",
                        f"{a['rmse_mean_deg']:.4f}",
                        str(a["commands_saturated"]),
                    )
                )
    if not rows:
        return "no timed transitions"
    return _table(
        head,
        rows,
        "– : not reached before the next event (within 0.5° and slower than "
        "0.005 rad/s); bound: least time from the state at the event (README); events "
        f"with a bound under {MIN_TIMED_TRANSITION_S:g} s are not listed; T*: the "
        "optimum at the same arrival criterion from rest (docs/optimum.md), compared "
        "only after a rest",
    )


def _table(head: tuple[str, ...], rows: list[tuple[str, ...]], footnote: str) -> str:
    """Left-aligned text columns with a rule under the header and a footnote."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    lines += [fmt.format(*r) for r in rows]
    lines.append(footnote)
    return "\n".join(lines)


def analysis_table(summary: dict) -> str:
    """A short metrics table for the analysis of a recorded bag (``icrsync analyze``)."""
    joints = ", ".join(f"{w}={j}" for w, j in summary["joints"].items())
    rows = [
        ("bag", f"{summary['bag']} ({summary['topic']})"),
        ("joints", joints),
        (
            "analysed",
            f"{summary['duration_s']:.1f} s at {summary['rate_hz']:g} Hz, "
            f"{summary['samples_fitted']} of {summary['samples']} points with every joint",
        ),
        (
            "steering RMSE",
            f"mean {summary['steering_rmse_deg']['mean']:.4f}°, "
            f"max {summary['steering_rmse_deg']['max']:.4f}°",
        ),
        ("RMSE above 0.5°", f"{summary['time_above_0_5_deg_s']:.2f} s"),
        (
            "peak rate / accel",
            f"{summary['limits']['max_rate_ratio']:.3f} Ω_max, "
            f"{summary['limits']['max_accel_ratio']:.3f} A_max",
        ),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
