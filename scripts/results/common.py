"""Helpers shared by the built-in sections (no section is registered here)."""

from __future__ import annotations

import math
import statistics

from icrsync_cli.core.model import SensorNoise
from icrsync_cli.core.registry import CONTROLLERS

from . import ROOT

SEQUENCES = ROOT / "sequences"
TABLE_I = ("point_turn", "ackermann")
#: The tracking issue's sensor noise: angle 1σ in rad, rate 1σ in rad/s.
NOISE = SensorNoise(angle_noise=0.0087, rate_noise=0.005)


def controllers() -> list[str]:
    """Every registered synchronizing or naive controller whose dependencies import."""
    names = []
    for name in CONTROLLERS:
        if name == "ss":
            continue  # stop-and-steer has its own section, "choice"
        if name == "to":
            try:
                import icrsync_cli.core.to_controller  # noqa: F401
            except ImportError:
                continue
        names.append(name)
    return names


def table1_file(name: str):
    return SEQUENCES / f"{name}.yaml"


def dash(v, fmt: str) -> str:
    """``v`` formatted, or an en dash for None / NaN."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:{fmt}}"


def mean_ci95(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% Student-t interval (0 for one value)."""
    from scipy.stats import t

    mean = statistics.fmean(values)
    if len(values) < 2:
        return mean, 0.0
    half = t.ppf(0.975, len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values))
    return mean, half


def md_table(head: list[str], rows: list[list[str]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"
