"""The VLM as a black-box motion-level controller (Failure Detector + Failure Correction).

Each step, :class:`VLMPolicy` asks the queries its :class:`~recovlm.prompting.Strategy`
prescribes (see :mod:`recovlm.prompting.builder`), validates the structured answers, and turns
them into ONE decision:

- ``single`` query: the answer is the action (discrete) or the move (continuous, in metres or
  degrees; the task clips it to the step size).
- per-axis queries (``decompose_axes``): each axis answers one of its two actions or
  ``aligned``, with an ``offset`` of ``large`` or ``small``. **Combination rule:** among the
  axes that are not aligned, those with a ``large`` offset win; ties go round-robin, starting
  after the axis moved last (so two misaligned axes alternate instead of one starving the
  other). All axes aligned -> ``stop``. Continuous per-axis answers are summed into one move.
- an answer that is still invalid after the one retry of
  :func:`~recovlm.vlm.parsing.complete_structured` ends the episode with ``stop``; the
  query is logged with ``parse_failure: true``.

Every query is logged into ``Decision.queries``: texts, image references, answer, parsed
value, tokens, latency, request bytes, cost, attempts (asking again after an answer that did
not parse) and parse errors, and what the transport did: ``http_attempts`` (requests sent,
so a 429-then-200 shows 2; 0 for a cached answer; ``None`` for a client that does not say,
e.g. a local model), ``retry_wait_s`` (seconds slept between them) and ``http_errors`` (what
each failed request said).
"""

from __future__ import annotations

import time
from typing import Any

from recovlm.policies.base import Decision
from recovlm.prompting.answers import ALIGNED
from recovlm.prompting.builder import PromptBuilder, Query, visual_elements_for
from recovlm.prompting.strategy import Strategy, get_strategy
from recovlm.tasks.base import MotionTask, Observation
from recovlm.vlm.base import Message, ParseError, VLMClient, VLMResponse
from recovlm.vlm.parsing import complete_structured


class _CallLog:
    """The client, noting the response of every call one query makes (the structured
    retry may make two), so their HTTP retry counts can be added up in the query's log."""

    def __init__(self, client: VLMClient) -> None:
        self.client = client
        self.name = getattr(client, "name", type(client).__name__)
        self.responses: list[VLMResponse] = []

    def complete(self, messages: list[Message], schema: Any = None,
                 **params: Any) -> VLMResponse:
        try:
            resp = self.client.complete(messages, schema, **params)
        except ParseError as e:
            if e.response is not None:
                self.responses.append(e.response)
            raise
        self.responses.append(resp)
        return resp

    def transport(self) -> dict[str, Any]:
        live = [r for r in self.responses if not r.cached]
        reported = [r for r in live if "http_attempts" in r.extra]
        attempts = (sum(int(r.extra["http_attempts"]) for r in reported)
                    if reported or not live else None)
        return {"http_attempts": attempts,
                "retry_wait_s": round(sum(float(r.extra.get("retry_wait_s") or 0.0)
                                          for r in live), 3),
                "http_errors": [e for r in live for e in r.extra.get("http_errors") or ()]}


def _expected_elements(task: MotionTask, wanted: bool | tuple[str, ...]) -> tuple[str, ...]:
    if wanted is True:
        return tuple(task.visual_elements)
    return () if wanted is False else tuple(wanted)


class VLMPolicy:
    """``VLMPolicy(client, strategy, task)``: the Policy protocol over any :class:`VLMClient`.

    ``task`` may be a task id, class or instance; an instance gets its key visual elements
    switched to what the strategy needs. ``visual_elements`` tells whoever builds the task
    (the CLI) what to pass as ``key_visual_elements=``.
    """

    id = "vlm"

    def __init__(self, client: VLMClient, strategy: "str | Strategy | dict[str, Any]" = "full",
                 task: "MotionTask | type[MotionTask] | str | None" = None, *,
                 prompt_dir: str | None = None, params: dict[str, Any] | None = None) -> None:
        self.client = client
        self.spec = get_strategy(strategy)
        self.strategy = self.spec.name
        self.model_name = getattr(client, "name", type(client).__name__)
        self.prompt_dir = prompt_dir
        self.params = dict(params or {})
        self.visual_elements = visual_elements_for(self.spec, task)
        self.builder: PromptBuilder | None = None
        self._last_axis = -1
        if isinstance(task, MotionTask):
            task.set_visual_elements(self.visual_elements)

    # ---------------------------------------------------------------- protocol
    def reset(self, task: MotionTask, seed: int) -> None:
        expected = _expected_elements(task, visual_elements_for(self.spec, task))
        if set(task.enabled_elements) != set(expected):
            raise ValueError(
                f"strategy {self.strategy!r} needs the task built with key_visual_elements="
                f"{list(expected)}, but {task.id} shows {list(task.enabled_elements)}; build it "
                f"with key_visual_elements=policy.visual_elements")
        self.builder = PromptBuilder(task, self.spec, self.prompt_dir)
        self._last_axis = -1

    def act(self, obs: Observation) -> Decision:
        if self.builder is None:
            raise RuntimeError("VLMPolicy.act() before reset()")
        b, s = self.builder, self.spec
        records: list[dict[str, Any]] = []
        first = b.first_stage(obs)
        answers = [self._ask(q, records) for q in first]
        if s.decompose_detector_corrector:
            analysis = answers[0].text
            second = b.second_stage(obs, analysis)
            answers = [self._ask(q, records) for q in second]
            structured = second
        else:
            structured = first
        failed = [q.name for q, r in zip(structured, answers) if r.parsed is None]
        if failed:
            return Decision(action="stop", queries=records,
                            info={"stopped": f"no valid answer after a retry: {', '.join(failed)}"})
        parsed = [r.parsed for r in answers]
        if structured[0].axis is None:  # one structured answer: the action or the move
            return self._from_answer(parsed[0], records)
        return self._combine_axes([q.axis for q in structured], parsed, records)

    # ---------------------------------------------------------------- helpers
    def _ask(self, query: Query, records: list[dict[str, Any]]) -> VLMResponse:
        t0 = time.perf_counter()
        calls = _CallLog(self.client)
        if query.schema is None:
            resp = calls.complete(query.messages, **self.params)
            resp.extra.setdefault("attempts", 1)
        else:
            resp = complete_structured(calls, query.messages, query.schema, **self.params)
        wall = time.perf_counter() - t0
        rec = query.describe()
        rec.update({
            "answer": resp.text,
            "parsed": resp.parsed.model_dump(mode="json") if resp.parsed is not None else None,
            "model": resp.model or self.model_name,
            "input_tokens": resp.usage.input_tokens, "output_tokens": resp.usage.output_tokens,
            "latency_s": round(resp.latency_s, 6), "wall_s": round(wall, 6),
            "request_bytes": resp.request_bytes, "cost_usd": resp.cost_usd,
            "cached": resp.cached, "attempts": resp.extra.get("attempts", 1),
            "parse_failure": query.schema is not None and resp.parsed is None,
            "parse_error": resp.extra.get("parse_failure"),
            "first_parse_error": resp.extra.get("first_parse_error"),
            **calls.transport(),
        })
        records.append(rec)
        return resp

    def _from_answer(self, parsed: Any, records: list[dict[str, Any]]) -> Decision:
        info = {"analysis": getattr(parsed, "analysis", None)}
        if hasattr(parsed, "action"):
            return Decision(action=parsed.action, queries=records, info=info)
        if hasattr(parsed, "dyaw_deg"):
            return Decision(yaw_deg=float(parsed.dyaw_deg), queries=records, info=info)
        return Decision(move_m=(float(parsed.dx), float(parsed.dy), float(parsed.dz)),
                        queries=records, info=info)

    def _combine_axes(self, axes, parsed, records) -> Decision:
        answers = {ax.name: p.model_dump(mode="json") for ax, p in zip(axes, parsed)}
        if self.spec.continuous:
            move = [0.0, 0.0, 0.0]
            yaw = 0.0
            for ax, p in zip(axes, parsed):
                for i in range(3):
                    move[i] += float(p.amount) * ax.translation[i]
                yaw += float(p.amount) * ax.yaw
            info = {"axis_answers": answers, "rule": "sum of per-axis amounts"}
            if any(ax.yaw for ax in axes):
                return Decision(yaw_deg=yaw, queries=records, info=info)
            return Decision(move_m=tuple(move), queries=records, info=info)
        n = len(axes)
        moving = [i for i, p in enumerate(parsed) if p.action != ALIGNED]
        info: dict[str, Any] = {"axis_answers": answers,
                                "rule": "largest offset first, round-robin on ties; all aligned -> stop"}
        if not moving:
            return Decision(action="stop", queries=records, info={**info, "chosen_axis": None})
        large = [i for i in moving if parsed[i].offset == "large"]
        pool = large or moving
        chosen = min(pool, key=lambda i: (i - self._last_axis - 1) % n)
        self._last_axis = chosen
        return Decision(action=parsed[chosen].action, queries=records,
                        info={**info, "chosen_axis": axes[chosen].name})
