"""The figures of the Table I runs, SM above NM."""

from __future__ import annotations

from icrsync_cli.report.plotting import plot_logs

from . import DOCS, FIGURES, section
from .common import TABLE_I, table1_file


@section("figures")
def build(ctx) -> str:
    out = []
    for name in TABLE_I:
        logs = [ctx.run(table1_file(name), ctrl, log=True).log for ctrl in ("sm", "nm")]
        written = plot_logs(logs, FIGURES / name)
        for stale in set((FIGURES / name).glob("*.png")) - set(written):
            stale.unlink()  # e.g. a figure this kind of log no longer gets
        out.append(f"### {name} (SM above, NM below)\n")
        out += [f"![{p.stem}]({p.relative_to(DOCS).as_posix()})\n" for p in written]
    return "\n".join(out)
