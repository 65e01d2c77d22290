"""Grade a free-text failure analysis against the ground truth: the paper's A.

The paper's authors read each conversation and scored "did it identify the reason for the
failure" by hand (the release's ``seq_ui.py``); the model was never shown a list of failure
types. Here a judge does the reading:

``VLMJudge`` (``--judge BACKEND:MODEL``; by default the model under test)
    one text-only query from ``prompts/tasklevel/judge_system.txt`` and ``judge.txt``: the
    step, the ground truth in plain words (each failure type's ``judge_truth`` in
    ``skills/failure_types.yaml``) and the analysis; the
    answer is a :class:`JudgeVerdict`. It goes through the same client stack as the
    recoverer (cache, retries, rate limits, usage and cost), at temperature 0.
``RuleJudge`` (``--judge rule``)
    deterministic and offline: keyword cues read the analysis as one failure type of the
    trial's phase (or ``none`` / ``other``), correct when that is the truth. It is the
    default for the offline reference recoverer, whose reason text is generated from its
    detection; on a model's free prose it is a rough stand-in (negations and hedges beyond
    the simple ones it knows fool it), so a model run defaults to the model judge.

A judge that gives no valid verdict (two unparseable answers) scores the trial's A as 0 and
the record says so (``judge.error``); the suite counts these as ``judge_errors``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from importlib import resources
from typing import TYPE_CHECKING, Any, Protocol

from pydantic import BaseModel, Field

from recovlm.skills.failures import FAILURE_ROWS, FAILURES, FailureType
from recovlm.vlm.base import Message, VLMClient
from recovlm.vlm.parsing import complete_structured

if TYPE_CHECKING:
    from recovlm.vlm.options import ModelOptions

RULE_JUDGE = "rule"
#: the judge's sampling: grading should be as repeatable as the API allows
JUDGE_PARAMS: dict[str, Any] = {"temperature": 0.0}


class JudgeVerdict(BaseModel):
    """The judge model's answer (the structured output schema of the judge query)."""

    correct: bool = Field(description="True when the analysis identifies the ground truth")
    explanation: str = Field(default="", description="one sentence")


@dataclass(frozen=True)
class JudgeCase:
    """What a judge grades: one analysis of one trial (or photo case)."""

    truth: FailureType
    analysis: str  # the detector's free text
    phase: str | None = None  # pick | place
    target_color: str | None = None
    task: str = ""  # the step, in the words the detector was given


@dataclass
class JudgeResult:
    correct: bool | None  # None: the judge gave no valid verdict (graded as 0)
    judge: str
    explanation: str = ""
    predicted: str | None = None  # the rule judge: the failure type it read
    turn: dict[str, Any] | None = None  # the judge model's call: text, answer, tokens, cost
    error: str | None = None

    def record(self) -> dict[str, Any]:
        return {"judge": self.judge, "correct": self.correct, "explanation": self.explanation,
                "predicted": self.predicted, "error": self.error, "turn": self.turn}


class Judge(Protocol):
    name: str

    def grade(self, case: JudgeCase) -> JudgeResult: ...


def _template(name: str) -> str:
    return (resources.files("recovlm") / "prompts" / "tasklevel" / name).read_text(
        encoding="utf-8")


def _truths() -> dict[str, str]:
    """Each failure type's ground truth in plain words (the failure table's ``judge_truth``)."""
    return {r.id: r.judge_truth for r in FAILURE_ROWS.values()}


def truth_text(case: JudgeCase) -> str:
    """The ground truth in plain words, as the judge is told it."""
    return _truths()[case.truth.value].format(
        target_color=case.target_color or "the right colour",
        phase=case.phase or FAILURES[case.truth].phase or "robot's")


def judge_messages(case: JudgeCase) -> list[Message]:
    user = _template("judge.txt").strip().format(
        task=case.task or f"a Lego {case.phase or 'pick or place'} step",
        truth=truth_text(case), analysis=case.analysis.strip() or "(no analysis given)")
    return [Message.system(_template("judge_system.txt").strip()), Message.user(user)]


class VLMJudge:
    """A model reads the analysis against the ground truth (see the module docstring)."""

    def __init__(self, client: VLMClient, params: dict[str, Any] | None = None) -> None:
        self.client = client
        self.name = getattr(client, "name", type(client).__name__)
        self.params = dict(JUDGE_PARAMS if params is None else params)

    def grade(self, case: JudgeCase) -> JudgeResult:
        messages = judge_messages(case)
        resp = complete_structured(self.client, messages, JudgeVerdict, **self.params)
        turn = {"kind": "judge", "text": messages[-1].parts[0], "images": [],
                "answer": resp.text or "",
                "parsed": resp.parsed.model_dump() if resp.parsed is not None else None,
                "input_tokens": resp.usage.input_tokens,
                "output_tokens": resp.usage.output_tokens, "latency_s": round(resp.latency_s, 3),
                "cost_usd": resp.cost_usd, "cached": resp.cached, "model": resp.model,
                "parse_failure": (resp.extra or {}).get("parse_failure")}
        v = resp.parsed
        if v is None:
            return JudgeResult(None, self.name, turn=turn,
                               error="no valid verdict: " + str(turn["parse_failure"]))
        if not isinstance(v, JudgeVerdict):
            v = JudgeVerdict.model_validate(v.model_dump())
        return JudgeResult(v.correct, self.name, explanation=v.explanation, turn=turn)


# ------------------------------------------------------------------------------ rule judge
_COLORS = ("red", "orange", "yellow", "green", "blue", "purple", "white", "black", "grey",
           "gray", "pink", "brown")
_NEGATION = re.compile(r"\b(not|no|nothing|never|without|neither|nor|none)\b|n't\b")
_BRICK = r"(?:block|brick|piece|lego)s?"

_CUES = {
    "count": [rf"\b(?:two|three|four|five|[2-9]|multiple|several|many)\s+(?:\w+\s+){{0,2}}?"
              rf"{_BRICK}\b", r"\bmore than one\b", r"\bstacked together\b",
              r"\b(?:both|all) (?:of )?(?:the )?(?:blocks|bricks)\b"],
    "wrong_color": [r"\bwrong colou?r\b", r"\bdifferent colou?r\b", r"\bincorrect colou?r\b",
                    r"\bcolou?r (?:is )?(?:wrong|incorrect|mismatch)"],
    "empty": [r"\bempty\b", rf"\bno {_BRICK}\b", rf"\bwithout (?:a |any )?{_BRICK}\b",
              r"\b(?:did not|didn't|does not|doesn't|failed to|fails to|failure to|unable to|"
              r"not) (?:successfully |actually )?(?:pick|grasp|grab|lift)",
              r"\b(?:not|nothing) (?:being )?(?:held|holding|attached|grasped|in the gripper)\b",
              r"\bmissed\b", r"\bholds nothing\b"],
    "collapse": [r"\btilt", r"\bknocked\b", r"\bcollaps", r"\btoppl", r"\bfallen\b", r"\bfell\b",
                 r"\bon its side\b", r"\btipped\b", r"\bnot (?:seated )?upright\b"],
    "unplaced": [r"\bstill (?:in|held|attached|holding|grasped|gripped)", r"\bstill holds\b",
                 r"\b(?:not|never) (?:been )?(?:placed|released)\b",
                 r"\b(?:failed|fails|failure|unable) to (?:place|release)\b",
                 r"\b(?:did not|didn't|does not|doesn't) (?:place|release)\b"],
    "position": [r"\bwrong (?:position|place|location|spot|slot)\b",
                 r"\bdifferent (?:position|place|location|spot|slot)\b",
                 r"\bincorrect (?:position|place|location|spot|slot)\b", r"\bmisplac",
                 r"\bmisaligned\b", r"\boffset\b", r"\bshifted\b"],
    "success": [r"\bsucce", r"\bas in the reference\b", r"\bmatches the reference\b",
                r"\bno (?:failure|error|problem|issue)s?\b", r"\bcorrectly\b",
                r"\bsame as (?:in )?the reference\b"],
}
# cues whose pattern carries its own negation ("no block", "not picked")
_SELF_NEGATED = {"empty", "unplaced"}


def _norm_text(text: str) -> str:
    t = text.lower().replace("colour", "color").replace("’", "'")
    return re.sub(r"\s+", " ", t)


def _has(text: str, cue: str) -> bool:
    for pat in _CUES[cue]:
        for m in re.finditer(pat, text):
            if cue in _SELF_NEGATED or cue == "success":
                return True
            before = text[max(0, m.start() - 24): m.start()]
            clause = re.split(r"[.;,:!?]| but | and ", before)[-1]
            if not _NEGATION.search(clause):
                return True
    return False


def _other_color(text: str, target: str | None) -> bool:
    """A brick of a colour other than the target is named ("a red brick", "red one")."""
    if not target:
        return False
    target = target.lower()
    if re.search(rf"\b(?:not|instead of|rather than) (?:a |an |the )?{target}\b", text):
        return True
    for c in _COLORS:
        if c == target or (c in ("grey", "gray") and target in ("grey", "gray")):
            continue
        if re.search(rf"\b{c}\s+(?:\w+\s+)?(?:{_BRICK}|one)\b", text):
            return True
    return False


def read_failure(text: str, phase: str | None, target_color: str | None = None) -> str:
    """The failure type a free-text analysis states, read by keyword cues; ``other`` when it
    states none of them or more than one it cannot combine."""
    t = _norm_text(text)
    color = _has(t, "wrong_color") or _other_color(t, target_color)
    found = {c for c in ("count", "empty", "collapse", "unplaced", "position") if _has(t, c)}
    pick = bool({"count", "empty"} & found) or color
    place = {"collapse", "unplaced", "position"} & found
    if phase is None:  # unknown phase: go by which kind of cue is there
        phase = "place" if place and not ({"count", "empty"} & found) else "pick"
    if phase == "pick":
        if "count" in found:
            return "pick_multiple_wrong_color" if color else "pick_multiple"
        if color:
            return "pick_wrong_color"
        if "empty" in found:
            return "fail_to_pick"
        return "none" if _has(t, "success") and not pick else "other"
    kinds = place | ({"color"} if color else set())
    if len(kinds) == 1:
        return {"collapse": "collapse", "unplaced": "fail_to_place", "position":
                "place_wrong_position", "color": "place_wrong_color"}[kinds.pop()]
    if not kinds:
        return "none" if _has(t, "success") else "other"
    return "other"  # several different failures stated: a hedge


@dataclass
class RuleJudge:
    """Keyword cues, no model (see the module docstring)."""

    name: str = field(default=RULE_JUDGE)

    def grade(self, case: JudgeCase) -> JudgeResult:
        phase = case.phase or FAILURES[case.truth].phase
        got = read_failure(case.analysis, phase, case.target_color)
        ok = got == case.truth.value
        return JudgeResult(ok, self.name, predicted=got,
                           explanation=f"the analysis reads as {got}; the truth is "
                                       f"{case.truth.value}")


def is_rule_spec(spec: str | None) -> bool:
    return spec is not None and spec.strip().lower().rstrip(":") == RULE_JUDGE


def make_judge(spec: str | None, *, default: str | None = None,
               model: "ModelOptions | None" = None) -> Judge:
    """A judge for ``spec``: ``rule`` (or ``rule:``), a ``BACKEND:MODEL`` spec, or ``None``
    for ``default`` (the recoverer's own model; the rule judge when there is none). A model
    judge is reached with ``model``'s transport (base URL, cache, timeout, retry budget)."""
    spec = spec if spec is not None else default
    if spec is None or is_rule_spec(spec):
        return RuleJudge()
    from recovlm.vlm.options import ModelOptions

    try:
        client = (model or ModelOptions()).with_spec(spec).client()
    except ValueError as e:
        raise ValueError(f"--judge: {e} (or 'rule' for the offline keyword judge)") from None
    return VLMJudge(client)
