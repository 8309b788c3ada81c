"""Controller variants on the command line: ``sm:saturation=paper,fault_detection=off``.

A variant is a controller name, optionally followed by ``:`` and comma-separated
``key=value`` pairs. The keys and their values are those of the table the caller
passes (``experiment.CONTROLLER_OPTIONS``, the options a log's metadata may hold), so
every variant can be replayed by ``rerun``. Flags take ``on``/``off``/``true``/``false``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

_TRUE = {"on", "true", "yes", "1"}
_FALSE = {"off", "false", "no", "0"}


class VariantError(ValueError):
    """A controller variant that names no controller or no option of it (one line)."""


def _value(text: str, choices: tuple, where: str):
    if isinstance(choices[0], bool):
        low = text.lower()
        if low in _TRUE | _FALSE:
            return low in _TRUE
        raise VariantError(f"{where}: expected on or off, got {text!r}")
    if text not in choices:
        raise VariantError(f"{where}: expected one of {', '.join(map(str, choices))}, got {text!r}")
    return text


def parse_variant(text: str, allowed: Mapping[str, Mapping[str, tuple]]) -> tuple[str, str, dict]:
    """``(label, controller name, options)`` of one command-line controller.

    ``allowed`` maps each controller name to its options and their allowed values.

    Raises
    ------
    VariantError
        Unknown controller or option, a malformed pair, or a value not allowed.
    """
    label = text.strip()
    name, sep, rest = label.partition(":")
    if name not in allowed:
        raise VariantError(f"unknown controller {name!r}; expected one of {', '.join(allowed)}")
    if not sep:
        return label, name, {}
    takes = allowed[name]
    if not takes:
        raise VariantError(f"{label}: controller {name!r} takes no options")
    options = {}
    for pair in rest.split(","):
        key, eq, value = pair.partition("=")
        key = key.strip()
        if not eq or not key:
            raise VariantError(f"{label}: expected key=value pairs after ':', got {pair!r}")
        if key not in takes:
            raise VariantError(
                f"{label}: {name} has no option {key!r}; options: {', '.join(takes)}"
            )
        options[key] = _value(value.strip(), takes[key], f"{label}: {key}")
    return label, name, options


def file_tag(label: str) -> str:
    """A file-name-safe form of a variant label: ``sm-saturation-paper``."""
    return re.sub(r"[^A-Za-z0-9_.]+", "-", label).strip("-")
