"""The VLM failure detector, analyst and planner for the task-level suites.

One multi-turn conversation per trial, from the prompt files in
``recovlm/prompts/tasklevel/``:

``original``
    one query with the reference image and the observation (did the step fail, what went
    wrong, a recovery plan with the six skills), then the structured summary.
``decomposed``
    the paper's fine-grained criteria, one query each (pick: is a block attached to the
    gripper? the right colour? exactly one? / place: is the block placed? the right colour?
    the right position? is the structure intact?), the images attached to the first; then
    the analysis ("what is the error"), the plan query listing the six skills, and the
    structured summary.

The summary is a :class:`~recovlm.skills.grading.CaseSummary` (detected, failure_type,
reason, plan), graded per trial against the trial's ground truth.

Verified replanning (beyond the paper): when the summary's plan fails
:func:`~recovlm.skills.verifier.verify_plan` on the trial's symbolic state, the model is told
the verifier's reason (the failed precondition or what differs from the reference) and asked
again, up to ``replan_rounds`` times. The verifier runs on the ground-truth state, so this
measures what a planner gains from a verifier fed by a perfect state estimate; the suite
reports P before (``planning``) and after (``planning_verified``).
"""

from __future__ import annotations

from importlib import resources
from typing import Any

from recovlm.skills.failures import failure_list_text
from recovlm.skills.grading import CaseSummary
from recovlm.skills.library import SKILL_NAMES
from recovlm.skills.verifier import verify_plan
from recovlm.vlm.base import ImagePart, Message, VLMClient, VLMResponse
from recovlm.vlm.parsing import complete_structured

from .suite import TrialOutcome
from .trials import Trial

STRATEGIES = ("original", "decomposed")


def prompt(name: str) -> str:
    return (resources.files("recovlm") / "prompts" / "tasklevel" / f"{name}.txt").read_text(
        encoding="utf-8").strip()


def _fields(trial: Trial) -> dict[str, str]:
    return {"task": trial.task, "phase": trial.phase, "target_color": trial.target_color,
            "skills": ", ".join(SKILL_NAMES.values()), "failure_list": failure_list_text()}


def _turn(i: int, text: str, images: list[str], resp: VLMResponse, kind: str) -> dict[str, Any]:
    return {"index": i, "kind": kind, "text": text, "images": images, "answer": resp.text or "",
            "parsed": resp.parsed.model_dump() if resp.parsed is not None else None,
            "input_tokens": resp.usage.input_tokens, "output_tokens": resp.usage.output_tokens,
            "latency_s": round(resp.latency_s, 3), "cost_usd": resp.cost_usd,
            "cached": resp.cached, "model": resp.model,
            "parse_failure": (resp.extra or {}).get("parse_failure")}


class VLMRecoverer:
    name = "vlm"

    def __init__(self, client: VLMClient, strategy: str = "decomposed", replan_rounds: int = 2,
                 params: dict[str, Any] | None = None):
        if strategy not in STRATEGIES:
            raise ValueError(f"task-level strategy {strategy!r} is not one of {STRATEGIES}")
        self.client = client
        self.strategy = strategy
        self.model = getattr(client, "name", None)
        self.replan_rounds = replan_rounds
        self.params = params or {}

    def queries(self, trial: Trial) -> list[tuple[str, str]]:
        """(kind, text) of the free-text turns before the summary."""
        f = _fields(trial)
        if self.strategy == "original":
            return [("detection", prompt("original").format(**f))]
        crit = prompt(f"criteria_{trial.phase}").format(**f).split("\n---\n")
        return ([("criterion", c.strip()) for c in crit]
                + [("analysis", prompt("analysis").format(**f)),
                   ("plan", prompt("plan").format(**f))])

    def run_trial(self, trial: Trial) -> TrialOutcome:
        ref, obs = trial.image_paths()
        messages: list[Message] = [Message.system(prompt("system"))]
        turns: list[dict[str, Any]] = []
        for i, (kind, text) in enumerate(self.queries(trial)):
            parts: list = [text]
            images: list[str] = []
            if i == 0:
                parts += [ImagePart(image=ref, label="reference image"),
                          ImagePart(image=obs, label="observation image")]
                images = [str(ref), str(obs)]
            messages.append(Message.user(*parts))
            resp = self.client.complete(messages, **self.params)
            messages.append(Message.assistant(resp.text or ""))
            turns.append(_turn(i, text, images, resp, kind))
        text = prompt("summary").format(**_fields(trial))
        summary, resp = self._summary(messages, text)
        turns.append(_turn(len(turns), text, [], resp, "summary"))  # logged exactly as sent
        if summary is None:
            return TrialOutcome(summary=None, turns=turns,
                                error="no valid summary: " + resp.extra.get("parse_failure", ""))
        initial_plan = list(summary.plan)
        replans: list[dict[str, Any]] = []
        for r in range(self.replan_rounds):
            verdict = verify_plan(trial.state, summary.plan, trial.reference)
            if verdict.viable:
                break
            text = prompt("replan").format(reason=verdict.reason)
            new, resp = self._summary(messages, text)
            turns.append(_turn(len(turns), text, [], resp, "replan"))
            replans.append({"round": r + 1, "reason": verdict.reason,
                            "plan": new.plan if new else None})
            if new is None:
                break
            summary = summary.model_copy(update={"plan": new.plan})  # D and A stay as first said
        return TrialOutcome(summary=summary, turns=turns, initial_plan=initial_plan,
                            replans=replans)

    def _summary(self, messages: list[Message], text: str) -> tuple[CaseSummary | None, VLMResponse]:
        messages.append(Message.user(text))
        resp = complete_structured(self.client, messages, CaseSummary, **self.params)
        messages.append(Message.assistant(resp.text or ""))
        parsed = resp.parsed
        if parsed is not None and not isinstance(parsed, CaseSummary):
            parsed = CaseSummary.model_validate(parsed.model_dump())
        return parsed, resp
