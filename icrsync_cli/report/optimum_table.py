"""The table of minimum-time synchronized transitions ``T*`` (docs/optimum.md).

``scripts/optimum.py`` solves the transitions and writes ``docs/optimum.json``; this
module reads it back so that ``compare`` can print each arrival's ratio to ``T*``
without the optional CasADi extra. Entries are keyed by a hash of what ``T*``
depends on (wheel positions and steering limits, :func:`rover_key`) and by the
transition (:func:`transition_id`).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from ..core.model import Rover, Sequence

#: The table shipped with the package: in the repository ``examples/optimum.json`` is a
#: link to docs/optimum.json (the file ``scripts/optimum.py`` writes), and the wheel
#: carries its bytes, so ``compare`` finds ``T*`` outside a clone too.
DEFAULT_TABLE = Path(__file__).resolve().parents[1] / "examples" / "optimum.json"

#: Format version of the table file.
TABLE_FORMAT = 1


def rover_key(rover: Rover) -> str:
    """A hash of the wheel positions (as a set) and the steering limits.

    Names, controller gains, sensors and contact do not change ``T*``; the wheel
    order does not either, so the positions are sorted first.
    """
    positions = sorted((round(w.x, 9), round(w.y, 9)) for w in rover.wheels)
    s = rover.steering
    data = {
        "positions": positions,
        "limits": [round(v, 12) for v in (s.max_rate, s.max_accel, s.min_angle, s.max_angle)],
    }
    text = json.dumps(data, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _coord(c: float) -> str:
    return "inf" if c == math.inf else "-inf" if c == -math.inf else repr(float(c))


def transition_id(mode: str, icr_from: tuple[float, float], icr_to: tuple[float, float]) -> str:
    """``"mode:(x, y)->(x, y)"`` with exact float text (``inf`` for infinity)."""
    a = ", ".join(_coord(c) for c in icr_from)
    b = ", ".join(_coord(c) for c in icr_to)
    return f"{mode}:({a})->({b})"


def load_table(path: Path = DEFAULT_TABLE) -> dict:
    """The table's ``rovers`` mapping, or ``{}`` when the file is absent or foreign.

    A table in another format is ignored rather than misread.
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict) or data.get("format") != TABLE_FORMAT:
        return {}
    rovers = data.get("rovers")
    return rovers if isinstance(rovers, dict) else {}


def sequence_optimum(table: dict, rover: Rover, sequence: Sequence) -> list[float | None]:
    """``T*`` at 0.5° arrival, s, per event of ``sequence`` (None where unknown).

    Event ``i`` has one when the table holds the transition from event ``i - 1``'s
    ICR to event ``i``'s for this rover. ``T*`` is a rest-to-rest figure: the caller
    should only compare it with an arrival that started at rest.
    """
    entry = table.get(rover_key(rover), {})
    transitions = entry.get("transitions", {}) if isinstance(entry, dict) else {}
    out: list[float | None] = [None]
    for prev, ev in zip(sequence.events, sequence.events[1:], strict=False):
        row = transitions.get(transition_id(sequence.mode, prev.icr, ev.icr))
        value = row.get("t_star_arrival_s") if isinstance(row, dict) else None
        ok = isinstance(value, (int, float)) and np.isfinite(value) and value > 0
        out.append(float(value) if ok else None)
    return out
