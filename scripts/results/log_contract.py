"""The README's table of the log's topics, from the one definition of the contract."""

from __future__ import annotations

from icrsync_cli.logs.contract import contract_table

from . import section


@section("log_contract", cost="fast")
def build(ctx) -> str:
    return contract_table()
