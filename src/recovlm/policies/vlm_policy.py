"""The VLM as a black-box motion-level controller (Failure Detector + Failure Correction).

Each step, :class:`VLMPolicy` asks the queries its :class:`~recovlm.prompting.Strategy`
prescribes (see :mod:`recovlm.prompting.builder`), in the paper's order (per axis: the
reasoning query, then its summary in the same conversation), validates the structured
answers, and turns them into ONE decision:

- continuous answers (``original``): the move in metres or degrees (the task clips it to
  the step size); per-axis amounts are summed into one move.
- discrete answers naming a direction per axis (per-axis queries, or the paper's one
  ``relative`` query): with ``axis_combination="all"`` (the paper) every axis that is not
  ``aligned`` moves by one step, together (``Decision.actions``); all aligned is a step with
  no move, and the episode goes on (or, with ``stop_ends_episode``, ends with ``stop``).
  With ``axis_combination="one"``: among the axes that are not aligned, those with a
  ``large`` offset win; ties go round-robin, starting after the axis moved last (so two
  misaligned axes alternate instead of one starving the other); all aligned -> ``stop``.
- a one-action answer (``recovlm_relative``): that action, or ``stop``.
- an answer that is still invalid after the one retry of
  :func:`~recovlm.vlm.parsing.complete_structured` is logged with ``parse_failure: true``.
  In the paper's loop it is no move along that axis (the release parses an unusable answer
  as a zero move) and the step goes on; with ``stop_ends_episode`` it ends the episode.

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
from recovlm.policies.factory import POLICIES
from recovlm.vlm.options import ModelOptions
from recovlm.prompting.answers import ALIGNED
from recovlm.prompting.builder import PromptBuilder, Query, visual_elements_for
from recovlm.prompting.strategy import DEFAULT_STRATEGY, Strategy, get_strategy
from recovlm.prompting.templates import environment
from recovlm.spec import TaskSpec, as_spec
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


def _expected_elements(task: "MotionTask | TaskSpec", wanted: bool | tuple[str, ...]
                       ) -> tuple[str, ...]:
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
        environment(prompt_dir)  # a user's prompt folder is checked now, not mid-episode
        self.params = {**self.spec.model_params(), **dict(params or {})}
        self.visual_elements = visual_elements_for(self.spec, task)
        #: what the task's marker geoms and boxes must look like (whoever builds the task
        #: calls ``task.set_element_style(policy.element_style)``)
        self.element_style = self.spec.element_style
        self.builder: PromptBuilder | None = None
        self._last_axis = -1
        if isinstance(task, MotionTask):
            task.set_visual_elements(self.visual_elements)
            task.set_element_style(self.element_style)

    # ---------------------------------------------------------------- protocol
    def reset(self, task: "MotionTask | TaskSpec", seed: int) -> None:
        """``task``: a simulated task, a :class:`~recovlm.spec.TaskSpec`, or a robot
        episode that carries one; only the spec is read."""
        spec = as_spec(task, self.prompt_dir)
        expected = _expected_elements(spec, visual_elements_for(self.spec, spec))
        if set(spec.shown_elements) != set(expected):
            raise ValueError(
                f"strategy {self.strategy!r} needs the task built with key_visual_elements="
                f"{list(expected)}, but {spec.id} shows {list(spec.shown_elements)}; build it "
                f"with key_visual_elements=policy.visual_elements")
        style = getattr(task, "element_style", None)
        if isinstance(task, MotionTask) and style != self.element_style:
            raise ValueError(
                f"strategy {self.strategy!r} needs the task's markers styled as "
                f"{self.element_style}, but {spec.id} shows {style}; call "
                f"task.set_element_style(policy.element_style) before the episode")
        self.builder = PromptBuilder(spec, self.spec, self.prompt_dir)
        self._last_axis = -1

    def act(self, obs: Observation) -> Decision:
        if self.builder is None:
            raise RuntimeError("VLMPolicy.act() before reset()")
        b, s = self.builder, self.spec
        records: list[dict[str, Any]] = []
        first = b.first_stage(obs)
        if s.decompose_detector_corrector:
            if len(first) > 1:  # per axis: reasoning, then its summary, then the next axis
                structured, answers = [], []
                for det in first:
                    text = self._ask(det, records).text
                    corr = b.correction(obs, text, det, det.axis)
                    structured.append(corr)
                    answers.append(self._ask(corr, records))
            else:
                det = first[0]
                text = self._ask(det, records).text
                structured = b.second_stage(obs, text, [det])
                answers = [self._ask(q, records) for q in structured]
        else:
            structured = first
            answers = [self._ask(q, records) for q in first]
        failed = [q.name for q, r in zip(structured, answers) if r.parsed is None]
        if failed and s.stop_ends_episode:
            return Decision(action="stop", queries=records,
                            info={"stopped": f"no valid answer after a retry: {', '.join(failed)}"})
        if structured[0].axis is None:  # one structured answer for the whole step
            if answers[0].parsed is None:
                return Decision(actions=(), queries=records,
                                info={"no_move": f"no valid answer after a retry: {failed[0]}"})
            return self._from_answer(answers[0].parsed, records)
        return self._combine_axes([q.axis for q in structured], [r.parsed for r in answers],
                                  records, failed)

    # ---------------------------------------------------------------- helpers
    def _ask(self, query: Query, records: list[dict[str, Any]]) -> VLMResponse:
        t0 = time.perf_counter()
        calls = _CallLog(self.client)
        if query.reader is not None:  # the release's way: free text, read by its keywords
            resp = calls.complete(query.messages, **self.params)
            resp.extra.setdefault("attempts", 1)
            _read_as_the_release(resp, query)
        elif query.schema is None:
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
        axes = self.builder.axes if self.builder else []
        if axes and all(hasattr(parsed, ax.key) for ax in axes):  # one direction per axis
            return self._combine_axes(axes, [_AxisAnswer(getattr(parsed, ax.key)) for ax in axes],
                                      records, [], info)
        if hasattr(parsed, "dyaw_deg"):
            return Decision(yaw_deg=float(parsed.dyaw_deg), queries=records, info=info)
        return Decision(move_m=(float(parsed.dx), float(parsed.dy), float(parsed.dz)),
                        queries=records, info=info)

    def _combine_axes(self, axes, parsed, records, failed: list[str],
                      info: dict[str, Any] | None = None) -> Decision:
        """One decision from per-axis answers (``None`` where an answer did not parse)."""
        answers = {ax.name: (p.model_dump(mode="json") if p is not None else None)
                   for ax, p in zip(axes, parsed)}
        info = {**(info or {}), "axis_answers": answers}
        if failed:
            info["no_move_axes"] = failed
        if self.spec.continuous:
            move = [0.0, 0.0, 0.0]
            yaw = 0.0
            for ax, p in zip(axes, parsed):
                if p is None:
                    continue
                for i in range(3):
                    move[i] += float(p.amount) * ax.translation[i]
                yaw += float(p.amount) * ax.yaw
            info["rule"] = "sum of per-axis amounts"
            if any(ax.yaw for ax in axes):
                return Decision(yaw_deg=yaw, queries=records, info=info)
            return Decision(move_m=tuple(move), queries=records, info=info)
        n = len(axes)
        moving = [i for i, p in enumerate(parsed) if p is not None and p.action != ALIGNED]
        if self.spec.axis_combination == "all":
            info["rule"] = ("every axis that is not aligned moves one step, together; "
                            + ("all aligned -> stop" if self.spec.stop_ends_episode
                               else "all aligned -> no move"))
            if not moving and self.spec.stop_ends_episode:
                return Decision(action="stop", queries=records, info=info)
            return Decision(actions=tuple(parsed[i].action for i in moving), queries=records,
                            info=info)
        info["rule"] = "largest offset first, round-robin on ties; all aligned -> stop"
        if not moving:
            if not self.spec.stop_ends_episode:
                return Decision(actions=(), queries=records, info={**info, "chosen_axis": None})
            return Decision(action="stop", queries=records, info={**info, "chosen_axis": None})
        large = [i for i in moving if getattr(parsed[i], "offset", "small") == "large"]
        pool = large or moving
        chosen = min(pool, key=lambda i: (i - self._last_axis - 1) % n)
        self._last_axis = chosen
        return Decision(action=parsed[chosen].action, queries=records,
                        info={**info, "chosen_axis": axes[chosen].name})


def _read_as_the_release(resp: VLMResponse, query: Query) -> None:
    """``resp.parsed`` from its free text by the release's rules; an answer with none of its
    options is a parse failure (no move, as in the release), never retried (it was not)."""
    data = query.reader(resp.text or "")
    if data is None:
        resp.parsed = None
        resp.extra["parse_failure"] = "none of the release's options is in the answer"
        return
    resp.parsed = query.schema.model_validate(data)


class _AxisAnswer:
    """One axis's direction taken from a one-query answer (``{"up_down": "up", ...}``)."""

    def __init__(self, action: str) -> None:
        self.action = action

    def model_dump(self, mode: str = "json") -> dict[str, Any]:
        return {"action": self.action}


@POLICIES.register("vlm")
def build(strategy: Any = None, task: Any = None, model: ModelOptions | None = None,
          client: Any = None, prompt_dir: str | None = None,
          params: dict[str, Any] | None = None) -> VLMPolicy:
    """``model``: the spec and transport (a ready ``client`` replaces them); ``task``: the
    task id, so the policy can say which key visual elements the task must show."""
    spec = get_strategy(strategy or DEFAULT_STRATEGY)  # unknown: ValueError, before any client
    if client is None:
        model = model or ModelOptions()
        if not model.spec:
            raise ValueError("--policy vlm needs a model: pass --vlm BACKEND:MODEL, e.g. "
                             "openai:gpt-4o, anthropic:claude-sonnet-4-5, or openai:MODEL "
                             "--base-url URL for a local OpenAI-compatible server")
        client = model.client(image_detail=spec.image_detail)
    return VLMPolicy(client, spec, task, prompt_dir=prompt_dir, params=params)
