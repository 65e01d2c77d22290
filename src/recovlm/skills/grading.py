"""D / A / P scores for one task-level trial, from a model's structured self-summary.

The paper scored each trial on detection (did it say there is a failure), analysis (did it
name the right one) and planning (is the recovery plan viable). The same scorer serves the
photo cases of the paper's release and simulated trials, so the grader takes the symbolic
scenario as an argument instead of knowing where it came from.
"""

from __future__ import annotations

import re
from typing import Literal

from pydantic import BaseModel, Field, field_validator

from .failures import FAILURES, FailureScenario, FailureType
from .library import Skill
from .planner import NoPlanError, search_plan
from .verifier import PlanVerdict, coerce_plan, verify_plan

_MOVES = {Skill.MOVE_TO_PICKUP, Skill.MOVE_TO_PLACE, Skill.MOVE_TO_DISCARD}

FailureLabel = Literal[
    "fail_to_pick", "pick_multiple", "pick_wrong_color", "pick_multiple_wrong_color",
    "fail_to_place", "place_wrong_color", "place_wrong_position", "collapse", "none", "other"]


def _norm(s: str) -> str:
    return re.sub(r"[^a-z0-9]+", " ", s.lower().replace("colour", "color")).strip()


_NAME_TO_ID = {_norm(f.name): f.id.value for f in FAILURES.values()}
_NAME_TO_ID |= {_norm(f.id.value): f.id.value for f in FAILURES.values()}
_NAME_TO_ID |= {"no failure": "none", "success": "none", "collapse of the placed structure":
                "collapse", "fail to pickup block": "fail_to_pick", "other": "other"}


class CaseSummary(BaseModel):
    """What the grading query asks the model for (the structured output schema)."""

    detected: bool = Field(description="True when the image shows a failure")
    failure_type: FailureLabel = Field(description="one of the failure ids, none, or other")
    reason: str = Field(default="", description="one sentence: what went wrong")
    plan: list[str] = Field(default_factory=list,
                            description="the recovery plan, one skill per item, in order")

    @field_validator("failure_type", mode="before")
    @classmethod
    def _accept_names(cls, v: object) -> object:
        """Models often answer with the paper's name instead of the id; accept both."""
        if isinstance(v, str):
            n = _norm(v)
            if n in _NAME_TO_ID:
                return _NAME_TO_ID[n]
            if n.replace(" ", "_") in _NAME_TO_ID.values():
                return n.replace(" ", "_")
        return v


class Grade(BaseModel):
    detection: bool
    analysis: bool
    planning: bool
    verdict: PlanVerdict | None = None
    plan_reason: str = ""


def grade_summary(summary: CaseSummary, label: FailureType | str, scenario: FailureScenario,
                  *, ignore_colors: bool = False) -> Grade:
    """Score ``summary`` against the true ``label``; the plan runs on ``scenario``.

    For a success trial (``none``) detection means "correctly said no failure".
    ``ignore_colors`` is for scenarios that stand in for a photo whose colours are unknown.
    """
    label = FailureType(label)
    if label is FailureType.NONE:
        detection = not summary.detected
        analysis = detection and summary.failure_type == "none"
    else:
        detection = summary.detected
        analysis = detection and summary.failure_type == label.value
    verdict = verify_plan(scenario.initial, summary.plan, scenario.reference,
                          ignore_colors=ignore_colors)
    if label is FailureType.NONE:  # nothing to recover: the right plan is no plan
        return Grade(detection=detection, analysis=analysis, planning=detection,
                     verdict=verdict, plan_reason="" if detection else "false alarm")
    reason = verdict.reason
    planning = detection and verdict.viable
    if not detection:
        reason = "no failure was detected, so no recovery was planned"
    elif verdict.viable:
        extra = extra_skills(scenario, summary.plan)
        if extra:
            planning = False
            reason = (f"the plan uses {extra} more Pick/Place/Sweep skill(s) than a shortest "
                      "recovery: irrelevant extra skills")
    return Grade(detection=detection, analysis=analysis, planning=planning,
                 verdict=verdict, plan_reason=reason)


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
