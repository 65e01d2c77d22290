"""The VLM failure detector, analyst and planner for the task-level suites.

One multi-turn conversation per trial, from the prompt files in
``recovlm/prompts/tasklevel/``:

``original``
    one query with the reference image and the observation (did the step fail, what went
    wrong, then the planning text), then the structured summary.
``decomposed``
    the paper's fine-grained criteria, one query each (pick: is a block attached to the
    gripper? the right colour? exactly one? / place: is the block placed? the right colour?
    the right position? is the structure intact?), the images attached to the first; then
    the analysis ("what is the error"), the planning query, and the structured summary.

The planning text (the six skills, their preconditions, what the plan must reach:
``skills.txt``) is the same in both, so the ablation varies only the decomposition.

Nothing in the conversation lists the failure types: "what went wrong" is an open
question, as in the paper's release. The summary is an
:class:`~recovlm.skills.grading.OpenSummary` (detected, reason, plan). The trial's A
(``analysis``) is a judge's verdict (:mod:`recovlm.tasklevel.judge`) on the free-text
answer to the analysis question (``original``: the one question's answer).

The closed-set score (``analysis_closed``) comes from one more question asked on a *branch*:
a copy of the finished conversation plus ``closed_set.txt`` (the eight failure ids, ``none``,
``other``). Its answer is the model's own choice, but nothing after it sees the list: not
the summary, not the replanning, not the judge. Asked inside the conversation it would
confound the paper's A (the list is a hint) and, before the plan, P too; mapped by the
judge it would measure the judge, not the model.

Repeats: ``run_trial(trial, repeat=k)`` samples the same conversation again; every call of
repeat k > 0 carries ``repeat=k``, a key-only parameter that never reaches the provider but
gives the sample its own cache entry, so a repeated run replays sample by sample.

Verified replanning (beyond the paper): when the summary's plan fails
:func:`~recovlm.skills.verifier.verify_plan` on the trial's symbolic state, the model is told
the verifier's reason (the failed precondition or what differs from the reference) and asked
again, up to ``replan_rounds`` times. The verifier runs on the ground-truth state, so this
measures what a planner gains from a verifier fed by a perfect state estimate; the suite
reports P before (``planning``) and after (``planning_verified``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from recovlm.skills.failures import failure_list_text
from recovlm.skills.grading import CaseSummary, ClosedSetAnswer, OpenSummary
from recovlm.skills.library import SKILL_NAMES
from recovlm.skills.state import ReferenceStructure, SymbolicState
from recovlm.skills.verifier import verify_plan
from recovlm.vlm.base import ImagePart, Message, VLMClient, VLMResponse
from recovlm.vlm.options import ModelOptions
from recovlm.vlm.parsing import complete_structured

from .recoverers import DEFAULT_SAMPLING, RECOVERERS
from .suite import TrialOutcome
from .trials import Trial

STRATEGIES = ("original", "decomposed", "decomposed+wording=paper")
#: the release's words (``prompts/tasklevel/paper/``, from its ``query.json`` cases): the
#: optimized conversation only, so ``original`` has no paper wording
PAPER = "decomposed+wording=paper"
#: the one place question the release asks only of its wrong-position cases (fail7)
POSITION_FAILURE = "place_wrong_position"
#: the task-level strategy when none is named (the paper's optimized prompt)
DEFAULT_STRATEGY = "decomposed"
#: the release's sampling (task_level/utils.py make_gpt_call_request sends model, messages and
#: max_tokens 512, nothing else): no temperature, so the provider's default (OpenAI: 1.0).
#: ``None`` removes the backends' own default temperature 0 from the request.
RELEASE_SAMPLING: dict[str, Any] = {"temperature": None, "max_tokens": 512}
#: repeatable answers (the backends' own default: temperature 0)
GREEDY_SAMPLING: dict[str, Any] = {"temperature": 0.0}
SAMPLING = {"release": RELEASE_SAMPLING, "greedy": GREEDY_SAMPLING}


def prompt(name: str) -> str:
    return (resources.files("recovlm") / "prompts" / "tasklevel" / f"{name}.txt").read_text(
        encoding="utf-8").strip()


def prompt_fields(task: str, phase: str, target_color: str) -> dict[str, str]:
    """Template fields of the conversation: no failure list among them. A trial's prompts
    depend on it only through these three values (so a cost estimate needs no trial)."""
    f = {"task": task, "phase": phase, "target_color": target_color,
         "skills": ", ".join(SKILL_NAMES.values())}
    f["skill_text"] = prompt("skills").format(**f)
    return f


def _fields(trial: Trial) -> dict[str, str]:
    return {**prompt_fields(trial.task, trial.phase, trial.target_color),
            "failure_type": trial.failure.value}


def paper_turns(phase: str, fields: dict[str, str]) -> list[tuple[str, str, str | None]]:
    """(kind, text, image) of the release's conversation for a phase (``paper/<phase>.txt``):
    the reference image with the first turn, the observation with each ``observation`` turn
    (its pick cases send it three times), then the analysis and planning turns. The place
    position question is asked, as in the release, of the wrong-position trials only."""
    pieces = prompt(f"paper/{phase}").format(**fields).split("\n--- ")
    turns: list[tuple[str, str, str | None]] = [("reference", pieces[0].strip(), "reference")]
    for piece in pieces[1:]:
        kind, _, text = piece.partition("\n")
        if kind == "position" and fields.get("failure_type") != POSITION_FAILURE:
            continue
        turns.append((kind, text.strip(), "observation" if kind == "observation" else None))
    return turns


def free_text_queries(strategy: str, phase: str, fields: dict[str, str]) -> list[tuple[str, str]]:
    """(kind, text) of the free-text turns before the summary, for ``strategy``."""
    if strategy == PAPER:
        return [(kind, text) for kind, text, _ in paper_turns(phase, fields)]
    if strategy == "original":
        return [("detection", prompt("original").format(**fields))]
    crit = prompt(f"criteria_{phase}").format(**fields).split("\n---\n")
    return ([("criterion", c.strip()) for c in crit]
            + [("analysis", prompt("analysis").format(**fields)),
               ("plan", prompt("plan").format(**fields))])


def summary_text(fields: dict[str, str]) -> str:
    """The structured-summary question that ends the free-text turns."""
    return prompt("summary").format(**fields)


def closed_set_text(fields: dict[str, str]) -> str:
    """The branch question that lists the failure ids (``analysis_closed``)."""
    return prompt("closed_set").format(**fields, failure_list=failure_list_text())


def replan_text(reason: str) -> str:
    """The question of a replanning round, quoting the verifier's reason."""
    return prompt("replan").format(reason=reason)


def sampling_params(sampling: str) -> dict[str, Any]:
    try:
        return dict(SAMPLING[sampling])
    except KeyError:
        raise ValueError(f"--sampling must be one of {', '.join(SAMPLING)}, got {sampling!r}"
                         ) from None


def _turn(i: int, text: str, images: list[str], resp: VLMResponse, kind: str) -> dict[str, Any]:
    return {"index": i, "kind": kind, "text": text, "images": images, "answer": resp.text or "",
            "parsed": resp.parsed.model_dump() if resp.parsed is not None else None,
            "input_tokens": resp.usage.input_tokens, "output_tokens": resp.usage.output_tokens,
            "latency_s": round(resp.latency_s, 3), "cost_usd": resp.cost_usd,
            "cached": resp.cached, "model": resp.model,
            "parse_failure": (resp.extra or {}).get("parse_failure"),
            "cache_key": (resp.extra or {}).get("cache_key")}


class VLMRecoverer:
    name = "vlm"

    def __init__(self, client: VLMClient, strategy: str = DEFAULT_STRATEGY, replan_rounds: int = 2,
                 params: dict[str, Any] | None = None, *, sampling: str | None = None,
                 closed_set: bool = True):
        """``params``: generation parameters of every call (``sampling`` names a preset of
        them, :data:`SAMPLING`, and ``params`` override it); ``closed_set``: ask the branch
        question that gives ``analysis_closed``."""
        if strategy not in STRATEGIES:
            raise ValueError(f"task-level strategy {strategy!r} is not one of {STRATEGIES}")
        self.client = client
        self.strategy = strategy
        self.model = getattr(client, "name", None)
        self.replan_rounds = replan_rounds
        self.sampling = sampling
        self.params = {**(sampling_params(sampling) if sampling else {}), **(params or {})}
        self.closed_set = closed_set
        self.closed_set_source = "branch" if closed_set else "off"  # for the summary's mode

    def queries(self, trial: Trial) -> list[tuple[str, str]]:
        """(kind, text) of the free-text turns before the summary."""
        return free_text_queries(self.strategy, trial.phase, _fields(trial))

    def run_trial(self, trial: Trial, repeat: int = 0) -> TrialOutcome:
        ref, obs = trial.image_paths()
        return self.look(ref, obs, _fields(trial), state=trial.state, goal=trial.reference,
                         repeat=repeat)

    def look(self, reference: Path, observation: Path, fields: dict[str, str], *,
             state: SymbolicState | None = None, goal: ReferenceStructure | None = None,
             repeat: int = 0) -> TrialOutcome:
        """One conversation about a reference and an observation image: a suite trial's, or
        a monitored build's check (:mod:`.build`: expected and observed image of a skill).

        ``fields`` are :func:`prompt_fields`'. Verified replanning needs the ground truth
        (``state`` and ``goal``); without it (a build, where the plan is executed and
        looked at again instead) the first plan stands."""
        params = dict(self.params)
        if repeat:
            params["repeat"] = int(repeat)  # key-only: a cache entry per sample
        paper = self.strategy == PAPER
        messages: list[Message] = [Message.system(prompt("paper/system" if paper else "system"))]
        turns: list[dict[str, Any]] = []
        analysis = ""
        for i, (kind, text, attached) in enumerate(self._turns(fields, reference, observation)):
            images = [str(path) for path, _ in attached]
            messages.append(Message.user(text, *(ImagePart(image=path, label=label)
                                                 for path, label in attached)))
            resp = self.client.complete(messages, **params)
            messages.append(Message.assistant(resp.text or ""))
            turns.append(_turn(i, text, images, resp, kind))
            if kind in ("analysis", "detection", "position"):  # position: the release's fail7
                analysis = "\n".join(x for x in (analysis, resp.text or "") if x)
        text = summary_text(fields)
        summary, resp = self._summary(messages, text, params)
        turns.append(_turn(len(turns), text, [], resp, "summary"))  # logged exactly as sent
        if summary is None:
            return TrialOutcome(summary=None, turns=turns, analysis_text=analysis or None,
                                error="no valid summary: " + resp.extra.get("parse_failure", ""))
        if self.closed_set:
            summary = self._closed_set(fields, messages, summary, turns, params)
        initial_plan = list(summary.plan)
        replans: list[dict[str, Any]] = []
        for r in range(self.replan_rounds if state is not None and goal is not None else 0):
            verdict = verify_plan(state, summary.plan, goal)
            if verdict.viable:
                break
            text = replan_text(verdict.reason)
            new, resp = self._summary(messages, text, params)
            turns.append(_turn(len(turns), text, [], resp, "replan"))
            replans.append({"round": r + 1, "reason": verdict.reason,
                            "plan": new.plan if new else None})
            if new is None:
                break
            summary = summary.model_copy(update={"plan": new.plan})  # D and A stay as first said
        return TrialOutcome(summary=summary, turns=turns, initial_plan=initial_plan,
                            replans=replans, analysis_text=analysis or summary.reason)

    def _turns(self, fields: dict[str, str], reference: Path, observation: Path
               ) -> list[tuple[str, str, list[tuple[Path, str]]]]:
        """(kind, text, images with their labels) of the free-text turns: the release's
        (each image with the turns it sent it with), or recovlm's (both with the first)."""
        ref, obs = (reference, "reference image"), (observation, "observation image")
        if self.strategy == PAPER:
            where = {"reference": [ref], "observation": [obs]}
            return [(kind, text, where.get(image or "", []))
                    for kind, text, image in paper_turns(fields["phase"], fields)]
        return [(kind, text, [ref, obs] if i == 0 else [])
                for i, (kind, text) in enumerate(free_text_queries(self.strategy,
                                                                   fields["phase"], fields))]

    def _closed_set(self, fields: dict[str, str], messages: list[Message],
                    summary: CaseSummary, turns: list[dict[str, Any]], params: dict[str, Any]
                    ) -> CaseSummary:
        """The closed-set question on a copy of the conversation (``messages`` is left as it
        was, so nothing later sees the list)."""
        text = closed_set_text(fields)
        branch = [*messages, Message.user(text)]
        resp = complete_structured(self.client, branch, ClosedSetAnswer, **params)
        turn = _turn(len(turns), text, [], resp, "closed_set")
        turn["branch"] = True  # not part of the conversation that follows
        turns.append(turn)
        if resp.parsed is None:
            return summary
        return summary.model_copy(update={"failure_type": resp.parsed.failure_type})

    def _summary(self, messages: list[Message], text: str, params: dict[str, Any]
                 ) -> tuple[CaseSummary | None, VLMResponse]:
        messages.append(Message.user(text))
        resp = complete_structured(self.client, messages, OpenSummary, **params)
        messages.append(Message.assistant(resp.text or ""))
        if resp.parsed is None:
            return None, resp
        return CaseSummary.model_validate(resp.parsed.model_dump()), resp


@RECOVERERS.register("vlm")
def build(strategy: str | None, model: ModelOptions, replan_rounds: int,
          sampling: str | None, closed_set: bool = True) -> VLMRecoverer:
    if not model.spec:
        raise ValueError("--policy vlm needs --vlm BACKEND:MODEL, e.g. openai:gpt-4o")
    if replan_rounds < 0:
        raise ValueError(f"--replan-rounds must be 0 or more, got {replan_rounds}")
    if strategy is not None and strategy.lower().endswith((".yaml", ".yml")):
        from recovlm.prompting.strategy import load_strategy_file
        load_strategy_file(strategy)  # a malformed file is its own error
        raise ValueError(f"{strategy} is a motion-level strategy file (recovlm optimize "
                         "searches the motion-level prompt); the task-level suites take "
                         f"--strategy {' or '.join(STRATEGIES)}")
    if strategy is not None and strategy.startswith("original") and "wording=paper" in strategy:
        raise ValueError("the paper's release has only its optimized task-level conversation; "
                         "in the paper's words the task-level suites take decomposed")
    if strategy is not None and strategy not in STRATEGIES:
        raise ValueError(f"task-level strategy {strategy!r} is not one of {STRATEGIES}")
    sampling = sampling or DEFAULT_SAMPLING
    sampling_params(sampling)  # a bad name fails before any client is made
    return VLMRecoverer(model.client(), strategy=strategy or DEFAULT_STRATEGY,
                        replan_rounds=replan_rounds, sampling=sampling, closed_set=closed_set)
