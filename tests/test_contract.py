"""One definition of the log contract: the schemas, the serializer and the README table.

``logs.contract.SCHEMAS`` is the definition. The serializer the recorder writes with
(``contract.encode``) must give the bytes of the generic encoder
(``logio.encode_message``), and every message the recorder makes must validate against
its topic's schema, through both sinks (``LogWriter.write`` and any other). The
README's table is ``contract_table()`` (``tests/test_results_docs.py`` checks the
splice; this checks it is there).
"""

from __future__ import annotations

import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from icrsync_cli.core.registry import make_controller
from icrsync_cli.core.simulation import simulate
from icrsync_cli.inputs.config import default_rover, sequence_from_dict
from icrsync_cli.logs import contract, logio
from icrsync_cli.logs.recording import MessageRecorder

ROOT = Path(__file__).resolve().parent.parent


def _messages(controller: str) -> list[tuple[str, float, dict]]:
    """Every contract message of a short run with a fault, through a plain sink."""
    rover = default_rover()
    data = {
        "name": "contract",
        "mode": "ackermann",
        "events": [
            {"t": 1.0, "icr": [0.0, math.inf], "speed": 0.1},
            {"t": 4.0, "icr": [2.0, 1.5], "speed": -0.05},
        ],
        "duration": 9.0,
    }
    sequence = sequence_from_dict(data, "contract.yaml", rover)
    out: list[tuple[str, float, dict]] = []
    recorder = MessageRecorder(lambda *m: out.append(m), sequence, rover.wheel_names)
    ctrl = make_controller(controller, rover, sequence.mode)
    simulate(rover, sequence, ctrl, np.random.default_rng(0), sink=recorder)
    return out


@pytest.mark.parametrize("controller", ["sm", "nm"])
def test_every_message_is_in_the_contract_and_encodes_as_the_generic_encoder(controller):
    messages = _messages(controller)
    topics = {topic for topic, _, _ in messages}
    assert topics <= set(contract.SCHEMAS)
    assert {"/steering/actual", "/sync", "/events", "/controller/status"} <= topics
    for topic, _, msg in messages:
        jsonschema.validate(msg, contract.SCHEMAS[topic][1])
        assert contract.encode(topic, msg) == logio.encode_message(msg), topic


@pytest.mark.parametrize(
    "topic, msg",
    [
        ("/steering/measured", {"t": 0.2, "angle": [math.nan, 1e-300, -0.0], "rate": [math.inf]}),
        ("/icr/target", {"t": 1.0, "x": None, "y": None, "n": [0.0, 1.0, 0.0]}),
        ("/icr/estimate", {"t": 1.0, "cov": [[1.0, math.nan], [-math.inf, 2.5e-17]]}),
        ("/wheels/active", {"t": 3.0, "active": [True, False, np.True_]}),
        ("/faults", {"t": 2.0, "wheel": 'F"L\u00e9', "reason": "stuck \\ NaN"}),
        ("/controller/status", {"t": 0.0, "saturated": np.False_, "extra": {"k": [1, math.nan]}}),
        ("/sync", {"t": 7, "rmse": np.float64(0.1), "n": [1, 2, 3]}),
    ],
)
def test_the_serializer_writes_hostile_values_as_the_generic_encoder(topic, msg):
    """Non-finite numbers as null, ints, numpy scalars, escapes, keys outside the schema."""
    assert contract.encode(topic, msg) == logio.encode_message(msg)


def test_the_log_registers_the_contract_and_the_readme_shows_it():
    assert logio.SCHEMAS is contract.SCHEMAS
    table = contract.contract_table()
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert table in readme
    for topic, (name, schema) in contract.SCHEMAS.items():
        row = next(line for line in table.splitlines() if line.startswith(f"| `{topic}` |"))
        assert f"`{name}`" in row
        for key in schema["properties"]:
            assert f"`{key}" in row, (topic, key)


def test_the_table_follows_the_definition():
    """A field added to a schema shows in the table, with its shape and nulls."""
    schemas = {
        "/x": (
            "icrsync.X",
            {
                "description": "An example.",
                "properties": {
                    "v": {"type": "array", "items": {"type": ["number", "null"]}},
                    "m": {
                        "type": "array",
                        "minItems": 2,
                        "maxItems": 2,
                        "items": {"type": "array", "minItems": 2, "maxItems": 2},
                        "description": "a matrix",
                    },
                },
                "required": ["v"],
            },
        )
    }
    row = contract.contract_table(schemas).splitlines()[2]
    assert (
        row
        == "| `/x` | `icrsync.X`: An example. | `v[N]` (or null); `m[2][2]` a matrix (optional) |"
    )
