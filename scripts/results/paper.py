"""The model's figures beside the paper's published ones, and what they mean."""

from __future__ import annotations

from . import section
from .common import dash, md_table
from .table1 import table1_cells

#: The paper's published values (hardware, in sand): Table III and §IV.
PAPER_LATERAL_CHANGE_POINT_TURN_PCT = -26.0
PAPER_EFFORT = {"point_turn": (83.96, 100.0), "ackermann": (100.0, 98.57)}


def _change(by, seq):
    sm, nm = by[(seq, "sm")]["lateral_force_mean_n"], by[(seq, "nm")]["lateral_force_mean_n"]
    return 100.0 * (sm - nm) / nm


def _effort(by, seq):
    sm, nm = by[(seq, "sm")]["drive_effort"], by[(seq, "nm")]["drive_effort"]
    top = max(sm, nm)
    return 100 * sm / top, 100 * nm / top


def _arrival_text(by, seq):
    sm, nm = by[(seq, "sm")], by[(seq, "nm")]
    return (
        f"{seq}: SM {dash(sm['arrival_ratio_mean'], '.2f')} ({sm['transitions_timed']} timed), "
        f"NM {dash(nm['arrival_ratio_mean'], '.2f')} ({nm['transitions_timed']} timed)"
    )


@section("paper", cost="fast")
def build(ctx) -> str:
    by = table1_cells(ctx)
    pt, ack = _change(by, "point_turn"), _change(by, "ackermann")
    pt_eff, ack_eff = _effort(by, "point_turn"), _effort(by, "ackermann")
    p_pt, p_ack = PAPER_EFFORT["point_turn"], PAPER_EFFORT["ackermann"]
    rows = [
        [
            "mean lateral force, SM vs NM, point turn",
            f"{PAPER_LATERAL_CHANGE_POINT_TURN_PCT:+.0f} %",
            f"{pt:+.1f} %",
        ],
        ["mean lateral force, SM vs NM, Ackermann", "not reported", f"{ack:+.1f} %"],
        [
            "drive effort SM / NM, point turn (Table III)",
            f"{p_pt[0]} % / {p_pt[1]:g} %",
            f"{pt_eff[0]:.2f} % / {pt_eff[1]:.2f} %",
        ],
        [
            "drive effort SM / NM, Ackermann (Table III)",
            f"{p_ack[0]:g} % / {p_ack[1]} %",
            f"{ack_eff[0]:.2f} % / {ack_eff[1]:.2f} %",
        ],
        [
            "steering RMSE, point turn, SM / NM (Fig. 9)",
            "SM much lower",
            f"{by[('point_turn', 'sm')]['rmse_mean_deg']:.4f}° / "
            f"{by[('point_turn', 'nm')]['rmse_mean_deg']:.3f}°",
        ],
        [
            "transition time (arrival / lower bound)",
            "SM slower than NM",
            "; ".join(_arrival_text(by, s) for s in ("point_turn", "ackermann")),
        ],
    ]
    out = [md_table(["quantity", "paper (hardware)", "icrsync (model)"], rows)]
    add = out.append
    add("What agrees and what cannot:\n")
    add(f"* **Lateral force.** The model puts SM's mean lateral force {abs(pt):.1f} %")
    add(
        f"  below NM's in point turn, far more than the measured "
        f"{abs(PAPER_LATERAL_CHANGE_POINT_TURN_PCT):.0f} %. In the model a"
    )
    add("  synchronized rover has no slip at all, so SM's force is the residue of its")
    add("  small misalignment (the RMSE above); on sand the hardware also carries forces")
    add("  the model leaves out (bulldozing, grouser shear, sinkage, sensor offsets),")
    add("  which set a floor under both methods and shrink the ratio.")
    add("* **Ackermann.** The paper reports no lateral-force figure for Ackermann, so")
    add(f"  there is nothing to compare: the model's reduction is {ack:+.1f} % there,")
    add(f"  against {pt:+.1f} % in point turn.")
    add("* **Drive effort.** It is dominated by the rolling resistance of the contact")
    add("  model, which both methods pay alike; the slip adds the difference. The")
    add(f"  model's SM/NM ratios ({pt_eff[0]:.1f} % point turn, {ack_eff[0]:.1f} % Ackermann)")
    add("  follow from that baseline, which is an assumed value, not a fitted one; the")
    if ack_eff[0] < pt_eff[0]:
        add("  model finds the larger saving in Ackermann, unlike Table III, where")
        add("  Ackermann showed none.")
    else:
        add("  model finds the larger saving in point turn, as Table III does.")
    add("* **RMSE** agrees in kind: SM keeps the wheels synchronized, NM does not.")
    add(_timing_claim(by))
    return "\n".join(out) + "\n"


def _timing_claim(by) -> str:
    """What the arrival ratios say about the paper's 'SM is slower' (from the data)."""
    slower = [
        s
        for s in ("point_turn", "ackermann")
        if by[(s, "sm")]["arrival_ratio_mean"] is not None
        and by[(s, "nm")]["arrival_ratio_mean"] is not None
        and by[(s, "sm")]["arrival_ratio_mean"] > by[(s, "nm")]["arrival_ratio_mean"]
    ]
    head = "* **Transition time.** "
    if len(slower) == 2:
        return head + "SM arrives later than NM in both sequences, as the paper found."
    return (
        head
        + "On the Table I gaps the timed transitions do not show SM slower than NM"
        + (f" (SM is slower only in {', '.join(slower)})" if slower else "")
        + ": many targets are replaced before either arrives, and the two methods are\n"
        "  timed on different subsets. The transition benchmark below times every\n"
        "  transition from rest."
    )
