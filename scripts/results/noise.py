"""Table I sequences under sensor noise: mean over seeds with a 95% interval."""

from __future__ import annotations

from . import section
from .common import NOISE, TABLE_I, md_table, mean_ci95, table1_file

SEEDS = range(3)


@section("noise")
def build(ctx) -> str:
    rows = []
    for name in TABLE_I:
        for ctrl in ("sm", "nm"):
            runs = [ctx.run(table1_file(name), ctrl, noise=NOISE, seed=s) for s in SEEDS]
            mean, half = mean_ci95([r.summary["steering_rmse_deg"]["mean"] for r in runs])
            sat = sum(r.summary["commands_saturated"] for r in runs)
            rows.append([name, ctrl, f"{mean:.4f}° ± {half:.4f}°", str(sat)])
    head = [
        "sequence",
        "controller",
        "true-angle RMSE mean (mean ± 95% CI over seeds)",
        "clipped commands (total)",
    ]
    return (
        f"Angle noise {NOISE.angle_noise} rad and rate noise {NOISE.rate_noise} rad/s "
        f"(1 σ), seeds {SEEDS.start}–{SEEDS.stop - 1}; RMSE of the *true* angles. `sm` "
        "closes the loop through the EKF.\n\n" + md_table(head, rows)
    )
