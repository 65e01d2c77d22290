"""Grade a recovery plan the way the paper's authors did by hand, but mechanically.

A plan is viable when, with every skill succeeding, it runs without breaking a precondition
and leaves the world as the reference shows it (see :mod:`recovlm.skills.library` for the
semantics). When it is not, the verdict says where and why in sentences that can be fed back
to a model, because "step 1: Place needs a block in the gripper" is more useful to a planner
(and to a person reading a log) than "False".

Models write plans as free text, so :func:`parse_plan` accepts numbered lists, bullets,
markdown, "Move to the pick-up area and pick up the green block" and the like, and keeps every
step it cannot map to one of the six skills as an UNKNOWN step (which makes the plan
non-viable: the robot has no such skill).
"""

from __future__ import annotations

import re
from typing import Iterable

from pydantic import BaseModel, Field

from .library import PreconditionError, Skill, SkillCall, apply_skill
from .state import COLOR_SYNONYMS, COLORS, ReferenceStructure, SymbolicState, normalize_color


class StepResult(BaseModel):
    index: int  # 0-based position in the plan
    call: SkillCall
    ok: bool
    message: str = ""


class Violation(BaseModel):
    """The first step that could not run."""

    index: int
    skill: Skill
    precondition: str  # stable id: gripper_empty, block_held, at_place_location, known_skill...
    message: str


class PlanVerdict(BaseModel):
    viable: bool
    steps: list[StepResult] = Field(default_factory=list)
    violation: Violation | None = None
    differences: list[str] = Field(default_factory=list)  # final state vs reference
    final_state: SymbolicState
    unknown_steps: list[str] = Field(default_factory=list)

    @property
    def reason(self) -> str:
        if self.viable:
            return "the plan rebuilds the reference"
        if self.violation is not None:
            v = self.violation
            return f"step {v.index + 1} ({v.skill.value}): {v.message}"
        return "after the plan: " + "; ".join(self.differences)


def verify_plan(initial: SymbolicState, plan: Iterable[SkillCall | str] | str,
                reference: ReferenceStructure, *, ignore_colors: bool = False) -> PlanVerdict:
    """Execute ``plan`` on ``initial`` and compare the outcome with ``reference``.

    ``plan`` may be skill calls, plan lines, or one free-text block. Execution stops at the
    first violated precondition. ``ignore_colors`` drops the colours a plan names, for
    grading against a stand-in state whose colours are not those the model saw.
    """
    calls = coerce_plan(plan)
    if ignore_colors:
        calls = [c.model_copy(update={"color": None}) for c in calls]
    state = initial
    steps: list[StepResult] = []
    unknown = [c.text for c in calls if c.skill is Skill.UNKNOWN]
    for i, call in enumerate(calls):
        try:
            state = apply_skill(state, call)
        except PreconditionError as e:
            steps.append(StepResult(index=i, call=call, ok=False, message=e.message))
            return PlanVerdict(
                viable=False, steps=steps, final_state=state, unknown_steps=unknown,
                violation=Violation(index=i, skill=call.skill, precondition=e.precondition,
                                    message=e.message))
        steps.append(StepResult(index=i, call=call, ok=True))
    diffs = reference.differences(state)
    return PlanVerdict(viable=not diffs, steps=steps, differences=diffs, final_state=state,
                       unknown_steps=unknown)


def coerce_plan(plan: Iterable[SkillCall | str] | str) -> list[SkillCall]:
    if isinstance(plan, str):
        return parse_plan(plan)
    out: list[SkillCall] = []
    for item in plan:
        out.extend([item] if isinstance(item, SkillCall) else parse_plan(item))
    return out


# ---------------------------------------------------------------------------------------------
# Plan text parsing

_COLOR_WORDS = set(COLORS) | set(COLOR_SYNONYMS)
_VERB_STEMS = {
    "move": "move", "go": "move", "navigate": "move", "return": "move", "travel": "move",
    "head": "move", "proceed": "move", "transport": "move", "bring": "move", "carry": "move",
    "pick": "pick", "grasp": "pick", "grab": "pick", "lift": "pick", "retrieve": "pick",
    "take": "pick", "re-pick": "pick", "repick": "pick",
    "place": "place", "release": "place", "drop": "place", "put": "place", "deposit": "place",
    "open": "place", "re-place": "place", "sweep": "sweep",
}


def _verb(tok: str) -> str | None:
    """The action a word names, tolerating -s/-ing/-ed forms (picking, placed, sweeps)."""
    if tok in _VERB_STEMS:
        return _VERB_STEMS[tok]
    for suffix, repl in (("ping", ""), ("ing", ""), ("ing", "e"), ("ped", ""), ("ed", ""),
                         ("ed", "e"), ("d", ""), ("es", ""), ("s", "")):
        if tok.endswith(suffix) and tok[: -len(suffix)] + repl in _VERB_STEMS:
            return _VERB_STEMS[tok[: -len(suffix)] + repl]
    return None


_OBJECT_WORDS = {"the", "a", "an", "it", "them", "one", "block", "blocks", "brick", "bricks",
                 "lego", "another", "new", "correct", "right", "held", "this", "that"}
_DESTINATIONS = [
    (re.compile(r"\bpick[\s-]*up\b|\bpickup\b|\bpick\b|\bsupply\b"), Skill.MOVE_TO_PICKUP),
    (re.compile(r"\bdiscard\w*|\btrash\b|\bbin\b|\bwaste\b|\bdisposal\b"), Skill.MOVE_TO_DISCARD),
    (re.compile(r"\bplace\b|\bplacement\b|\bassembly\b|\bbuild\w*|\bstructure\b|\bbaseplate\b"
                r"|\btarget\b"), Skill.MOVE_TO_PLACE),
]
_LOC_NOUNS = r"(?:location|area|position|zone|station|spot|site|point|region|pile)"
_LOC_PHRASE = re.compile(
    r"\b(pick[\s-]*up|pickup|pick|place|placement|discard|disposal|home|assembly|build|target)"
    r"\s+" + _LOC_NOUNS + r"\b")
_LOC_TOKEN = {"pick up": "pickup", "pick-up": "pickup", "pickup": "pickup", "pick": "pickup",
              "place": "placeloc", "placement": "placeloc", "assembly": "placeloc",
              "build": "placeloc", "target": "placeloc", "discard": "discardloc",
              "disposal": "discardloc", "home": "homeloc"}
_LIST_ITEM = re.compile(r"^\s*(?:[-*•]\s+|(?:\*\*)?(?:step\s*)?\d+\s*[.):])", re.I)
_NUMBERING = re.compile(r"^\s*(?:[-*•>]+\s*)?(?:(?:step\s*)?\(?\d+[.):]?\)?\s*[:.)-]?\s*)?", re.I)


def _loc_sub(m: re.Match) -> str:
    word = re.sub(r"[\s-]+", " ", m.group(1).lower())
    word = "pickup" if word.startswith("pick") else word
    return f" {_LOC_TOKEN.get(word, word)}_loc "


def _clean(line: str) -> str:
    line = re.sub(r"[*_`#]+", " ", line)  # markdown emphasis
    line = _NUMBERING.sub("", line, count=1)
    return line.strip().strip(".").strip()


def parse_plan(text: str | list[str]) -> list[SkillCall]:
    """Turn a model's plan (free text or a list of lines) into skill calls, one per action."""
    if isinstance(text, list):
        lines = text
    else:
        lines = re.split(r"\r?\n", text)
        listed = [ln for ln in lines if _LIST_ITEM.match(ln)]
        if listed:  # a numbered/bulleted list: its items are the plan, the prose around is not
            lines = listed
    calls: list[SkillCall] = []
    for raw in lines:
        line = _clean(str(raw))
        if not line:
            continue
        calls.extend(_parse_line(line))
    return calls


def _parse_line(line: str) -> list[SkillCall]:
    low = _LOC_PHRASE.sub(_loc_sub, line.lower())
    tokens = re.findall(r"[a-z]+(?:-[a-z]+)*(?:_loc)?", low)
    segments: list[list[str]] = []  # each starts at an action verb
    prev = ""
    for j, tok in enumerate(tokens):
        verb = _verb(tok)
        nxt = tokens[j + 1] if j + 1 < len(tokens) else ""
        infinitive = prev == "to" and (nxt in _OBJECT_WORDS or nxt in _COLOR_WORDS or (
            nxt == "up" and j + 2 < len(tokens) and tokens[j + 2] in _OBJECT_WORDS))
        if verb in ("pick", "place") and prev in {"to", "the", "at", "from", "a", "its",
                                                  "correct", "in", "into", "of"} \
                and not infinitive:
            verb = None  # "to the pick up ...", "in its place": a destination, not an action
        if verb is not None and infinitive and segments and segments[-1][0] == "move" \
                and _move(" ".join(segments[-1][1:]), line) is None:
            segments[-1].append({"pick": "pickup", "place": "place"}.get(verb, ""))
            # "go back to pick up the block": the move goes where that skill happens
        if verb is not None:
            segments.append([verb])
        elif segments:
            segments[-1].append(tok)
        prev = tok
    out: list[SkillCall] = []
    for seg in segments:
        verb, rest = seg[0], " ".join(seg[1:])
        if verb == "pick" and re.search(r"\bto\b.*_loc\b", rest) and seg[1:2] != ["up"]:
            verb = "move"  # "take it to the discard location"
        color = next((normalize_color(t) for t in seg[1:] if t in _COLOR_WORDS), None)
        if verb == "move":
            call = _move(rest, line) or SkillCall(skill=Skill.UNKNOWN, text=line)
        elif verb == "pick":
            call = SkillCall(skill=Skill.PICK, color=color, text=line)
        elif verb == "place":
            call = SkillCall(skill=Skill.PLACE, text=line)
        else:
            call = SkillCall(skill=Skill.SWEEP_AWAY, text=line)
        if out and out[-1].skill == call.skill and call.skill is not Skill.UNKNOWN:
            continue  # "open the gripper to release the block" is one Place
        out.append(call)
    return out or [SkillCall(skill=Skill.UNKNOWN, text=line)]


def _move(rest: str, line: str) -> SkillCall | None:
    """The destination of a move segment, or None when it is not one of the three."""
    if re.search(r"\bhomeloc_loc\b|\bhome\b", rest):
        return None
    if m := re.search(r"\b(pickup|placeloc|discardloc)_loc\b", rest):
        return SkillCall(skill={"pickup": Skill.MOVE_TO_PICKUP, "placeloc": Skill.MOVE_TO_PLACE,
                                "discardloc": Skill.MOVE_TO_DISCARD}[m.group(1)], text=line)
    for pattern, skill in _DESTINATIONS:
        if pattern.search(rest):
            return SkillCall(skill=skill, text=line)
    return None
