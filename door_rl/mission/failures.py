"""A mission's failure named by its first cause: one order and one rule for the sequence on the
stand-in robot (`sequence.standin_trials`, the demo) and the sequence batched in MJX (`batched`).

Each runner measures what it can (`MissionFacts`); `failure_kind` turns the facts into the
name. The two runners differ only in what they observe: the batched one reads the env's latch,
grasp and speed flags; the stand-in reads its ground truth (the door angle off the latch, the
panel contact), and its success test has no speed bound, so it never reports `overspeed`.

Layer: mission (the top: may import every layer but the command line).
"""

from __future__ import annotations

import dataclasses

# The phases' refusals in the order the sequence meets them (approach, align, look, locate), then
# the opening's causes in the order `failure_kind` checks them: a summary lists failures so.
PHASE_REFUSALS = ("handle_not_seen", "not_reached", "no_door_in_view", "not_aligned", "look_pose_unreachable",
                  "handle_not_found", "implausible_detection")
OPENING_FAILURES = ("collision", "position_error", "grasp_slip", "latch_not_released", "overspeed", "time_out")
FAILURES = PHASE_REFUSALS + OPENING_FAILURES
OPENING_OUTCOMES = ("opened", "open_failed")  # the sequence reached the opening

# A door that has turned this far has left its latch (the latch's play is a few milliradians):
# the stand-in's test for a released latch, which it cannot read from the lever.
LATCH_CLEARED_RAD = 0.05


@dataclasses.dataclass(frozen=True)
class MissionFacts:
    """What one mission's runner measured.

    outcome: the sequence's outcome (a phase's refusal, or "opened" / "open_failed").
    contact: a robot geom touched the door panel at some step of the sequence.
    success: the runner's success test over the whole sequence.
    estimate_error_m: the handle estimate's error (None without an estimate).
    latch_released: the latch was released at some step.
    grasp_let_go: the handle was grasped and let go before the latch released (None: not observed).
    overspeed: the door reached its target with a speed above the success rule's bound.
    """

    outcome: str
    contact: bool
    success: bool
    estimate_error_m: float | None = None
    latch_released: bool = False
    grasp_let_go: bool | None = None
    overspeed: bool = False


def failure_kind(facts: MissionFacts, position_tolerance_m: float = 0.02) -> str | None:
    """None for a success, else the first cause in FAILURES' order that applies: a phase's refusal;
    a robot-panel contact; an estimate off by more than `position_tolerance_m`; the latch never
    released, with the handle grasped and let go (grasp_slip) or otherwise (latch_not_released);
    the door at its target too fast (overspeed); else a time-out (the door short of its target
    when the steps ran out)."""
    if facts.outcome not in OPENING_OUTCOMES:
        return facts.outcome
    if facts.contact:
        return "collision"
    if facts.success:
        return None
    if facts.estimate_error_m is not None and facts.estimate_error_m > position_tolerance_m:
        return "position_error"
    if not facts.latch_released:
        return "grasp_slip" if facts.grasp_let_go else "latch_not_released"
    if facts.overspeed:
        return "overspeed"
    return "time_out"
