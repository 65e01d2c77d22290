"""D / A / P scores for one task-level trial, from a model's structured self-summary.

The paper scored each trial on detection (did it say there is a failure), analysis (did it
name the right one) and planning (is the recovery plan viable). The same scorer serves the
photo cases of the paper's release and simulated trials, so the grader takes the symbolic
scenario as an argument instead of knowing where it came from.

Columns (all gated on detection, as the paper's A and P are: nothing is analysed or planned
for a failure that was not seen):

``analysis``
    the paper's A: the model's free-text analysis names the true failure. The model is
    never shown the list of failure types; a judge (:mod:`recovlm.tasklevel.judge`) reads
    the free text against the ground truth and its verdict is passed in here.
``analysis_closed``
    the closed-set score: the failure id the model picks from the eight (asked on a branch
    of the conversation after it has answered everything else) equals the true one.
``planning``
    the paper's P: executed on the symbolic state with every skill succeeding, the plan
    meets every precondition and rebuilds the reference.
``planning_minimal``
    stricter: ``planning`` and no more Pick / Place / Sweep steps than a shortest recovery
    (the paper's "irrelevant extra skills" read as a rule; extra moves are tolerated).
"""

from __future__ import annotations

import re
from typing import Literal, Optional

from pydantic import BaseModel, Field, field_validator

from .failures import FAILURE_IDS, FAILURE_ROWS, FAILURES, FailureScenario, FailureType
from .library import Skill
from .planner import NoPlanError, search_plan
from .verifier import PlanVerdict, coerce_plan, verify_plan

_MOVES = {Skill.MOVE_TO_PICKUP, Skill.MOVE_TO_PLACE, Skill.MOVE_TO_DISCARD}

#: what a detector may answer: a failure id of the table (``none`` included), or ``other``
FailureLabel = Literal[(*FAILURE_IDS, FailureType.NONE.value, "other")]  # type: ignore[valid-type]


def _norm(s: str) -> str:
    return re.sub(r"[^a-z0-9]+", " ", s.lower().replace("colour", "color")).strip()


_NAME_TO_ID = {_norm(f.name): f.id.value for f in FAILURES.values()}
_NAME_TO_ID |= {_norm(f.id.value): f.id.value for f in FAILURES.values()}
_NAME_TO_ID |= {_norm(name): r.id for r in FAILURE_ROWS.values() for name in r.answer_names}
_NAME_TO_ID |= {"other": "other"}


def _label_from_name(v: object) -> object:
    """Models often answer with the paper's name instead of the id; accept both."""
    if isinstance(v, str):
        n = _norm(v)
        if n in _NAME_TO_ID:
            return _NAME_TO_ID[n]
        if n.replace(" ", "_") in _NAME_TO_ID.values():
            return n.replace(" ", "_")
    return v


class OpenSummary(BaseModel):
    """The structured summary the conversation ends with: no list of failure types in it
    (its JSON schema is sent to the model, so it must not enumerate them)."""

    detected: bool = Field(description="True when the image shows a failure")
    reason: str = Field(default="", description="one sentence: what went wrong")
    plan: list[str] = Field(default_factory=list,
                            description="the recovery plan, one skill per item, in order")


class CaseSummary(OpenSummary):
    """A graded trial's answer: the open summary plus the closed-set failure type, when one
    was asked for (``None``: not asked, or no valid answer; ``analysis_closed`` is then 0)."""

    failure_type: Optional[FailureLabel] = Field(
        default=None, description="one of the failure ids, none, or other")

    _accept_names = field_validator("failure_type", mode="before")(
        lambda v: _label_from_name(v))


class ClosedSetAnswer(BaseModel):
    """The closed-set question's answer: one failure id of the list it shows."""

    failure_type: FailureLabel = Field(description="one of the failure ids, none, or other")

    _accept_names = field_validator("failure_type", mode="before")(
        lambda v: _label_from_name(v))


class Grade(BaseModel):
    detection: bool
    analysis: bool  # the judge's verdict on the free text (the closed set without a judge)
    planning: bool  # the paper's P: viable, rebuilds the reference
    analysis_closed: bool = False
    planning_minimal: bool = False  # P and no irrelevant extra skills
    verdict: PlanVerdict | None = None
    plan_reason: str = ""  # the verifier's verdict on the plan, or why it was not graded
    minimal_reason: str = ""  # the same, or why planning_minimal failed


def grade_summary(summary: OpenSummary, label: FailureType | str, scenario: FailureScenario,
                  *, ignore_colors: bool = False, analysis: bool | None = None) -> Grade:
    """Score ``summary`` against the true ``label``; the plan runs on ``scenario``.

    ``analysis`` is the judge's verdict on the free-text analysis (True: it names the true
    failure); ``None`` (no judge) scores A by the closed-set type. For a success trial
    (``none``) detection means "correctly said no failure". ``ignore_colors`` is for
    scenarios that stand in for a photo whose colours are unknown.
    """
    label = FailureType(label)
    ftype = getattr(summary, "failure_type", None)
    if label is FailureType.NONE:
        detection = not summary.detected
        closed = detection and ftype == "none"
    else:
        detection = summary.detected
        closed = detection and ftype == label.value
    judged = closed if analysis is None else detection and bool(analysis)
    verdict = verify_plan(scenario.initial, summary.plan, scenario.reference,
                          ignore_colors=ignore_colors)
    if label is FailureType.NONE:  # nothing to recover: the right plan is no plan
        why = "" if detection else "false alarm"
        return Grade(detection=detection, analysis=judged, analysis_closed=closed,
                     planning=detection, planning_minimal=detection, verdict=verdict,
                     plan_reason=why, minimal_reason=why)
    reason = verdict.reason
    planning = detection and verdict.viable
    if not detection:
        reason = "no failure was detected, so no recovery was planned"
    minimal, minimal_reason = planning, reason
    if planning:
        extra = extra_skills(scenario, summary.plan)
        if extra:
            minimal = False
            minimal_reason = (f"the plan uses {extra} more Pick/Place/Sweep skill(s) than a "
                              "shortest recovery: irrelevant extra skills")
    return Grade(detection=detection, analysis=judged, analysis_closed=closed,
                 planning=planning, planning_minimal=minimal, verdict=verdict,
                 plan_reason=reason, minimal_reason=minimal_reason)


def extra_skills(scenario: FailureScenario, plan) -> int:
    """How many more Pick / Place / Sweep steps the plan has than a shortest recovery.

    The paper counts irrelevant extra skills as a planning failure. Moves are exempt: moving
    to where the gripper already is costs nothing and a human grader would accept it; an extra
    Pick, Place or Sweep changes the world for no reason.
    """
    try:
        best = search_plan(scenario.initial, scenario.reference)
    except NoPlanError:
        return 0
    def acts(calls) -> int:
        return sum(1 for c in calls if c.skill not in _MOVES)
    return max(0, acts(coerce_plan(plan)) - acts(best))
