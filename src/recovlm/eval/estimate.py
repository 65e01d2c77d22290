"""The dry run's cost model: what a sweep would send, without sending anything.

Motion cells are counted from the first step's real queries, built offline by the prompting
builder exactly as ``recovlm prompts`` builds them (a seeded scene, no model call); task-level
cells from the recoverer's own prompt texts (:mod:`recovlm.tasklevel.vlm_recoverer`) and the
judge's. Both are upper bounds: every step of an episode, and every replanning round of a
trial, is assumed used. Tokens are estimated as the rate limiter estimates them
(:func:`recovlm.eval.ratelimit.estimate_request_tokens`), so the two agree.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from recovlm.eval.config import Cell, Plan


@dataclass
class CellEstimate:
    cell: str
    model: str | None
    episodes: int
    steps: int
    queries: int
    images: int
    input_tokens: int
    output_tokens: int
    cost_usd: float | None
    judge_queries: int = 0  # task level: judge calls among ``queries`` (their cost included)
    repeats: int = 1  # task level: samples per trial (``episodes`` counts them all)
    task: str = ""  # the cell's parts, for a table that fits 80 columns
    strategy: str | None = None
    seed: int | None = None  # set when the sweep runs several seeds (part of the cell key)


@dataclass(frozen=True)
class QueryShape:
    """What one query of a step sends: images attached and input tokens (text + images)."""

    name: str
    images: int
    input_tokens: int
    uses_analysis: bool = False
    continues: str | None = None  # the query whose conversation it continues (no new image)


@lru_cache(maxsize=None)
def first_step_queries(task: str, strategy: str | None, max_side: int = 768
                       ) -> tuple[QueryShape, ...]:
    """The first step's real queries for (task, strategy): each query's images and
    approximate input tokens (the conversation context a query carries counts)."""
    from recovlm.eval.ratelimit import estimate_request_tokens
    from recovlm.seeding import episode_seeds
    from recovlm.prompting.builder import PromptBuilder, visual_elements_for
    from recovlm.prompting.strategy import DEFAULT_STRATEGY, get_strategy
    from recovlm.tasks.registry import make_task
    from recovlm.vlm.base import ImagePart

    spec = get_strategy(strategy or DEFAULT_STRATEGY)
    env = make_task(task, key_visual_elements=visual_elements_for(spec, task))
    env.set_element_style(spec.element_style)
    try:
        obs = env.reset(episode_seeds(0, 1)[0])
        return tuple(QueryShape(q.name, sum(1 for m in q.messages for p in m.parts
                                            if isinstance(p, ImagePart)),
                                estimate_request_tokens(q.messages, max_side),
                                bool(q.uses_analysis), q.continues)
                     for q in PromptBuilder(env, spec).plan(obs))
    finally:
        env.close()


@dataclass
class TaskLevelEstimate:
    samples: int  # trials x repeats
    queries: int  # the recoverer's turns (the closed-set branch included)
    images: int
    input_tokens: int
    output_tokens: int
    judge: str | None  # the judge's model spec; None: the offline rule judge
    judge_queries: int = 0
    judge_input_tokens: int = 0
    judge_output_tokens: int = 0
    repeats: int = 1
    turns_per_sample: int = 0


def _text_tokens(text: str) -> int:
    """As :func:`recovlm.eval.ratelimit.estimate_request_tokens` counts a text part."""
    return len(text) // 4 + 5


def estimate_task_level(c: Cell, per_image: int, output_tokens_per_turn: int = 200,
                        replan_rounds: int | None = None) -> TaskLevelEstimate:
    """What a task-level VLM cell would send, upper bound (every verified replanning round
    used, and a judge call for every sample).

    Samples: structure sets x failure types (incl. success) x seeds x ``repeats``. Turns per
    sample: the recoverer's free-text turns (``original`` one question, ``decomposed`` one per
    criterion plus analysis and plan), then the structured summary, the closed-set branch and
    up to ``replan_rounds`` replans. The two images go with the first turn and every later
    turn resends the whole conversation (system, earlier questions and answers, the images)
    as its context. The judge (``options.judge``, default the cell's model; none for
    ``rule``) reads one text-only prompt with the analysis per sample.
    """
    from recovlm.skills.failures import FailureType
    from recovlm.tasklevel.recoverers import DEFAULT_REPEATS, DEFAULT_REPLAN_ROUNDS
    from recovlm.tasklevel.judge import JudgeCase, is_rule_spec, judge_messages
    from recovlm.tasklevel.trials import SUITES, task_text, trial_keys
    from recovlm.tasklevel.vlm_recoverer import (DEFAULT_STRATEGY, PAPER, closed_set_text,
                                                 prompt, prompt_fields, replan_text)

    o = dict(c.options)
    keys = trial_keys(c.task, c.episodes, o.get("structure_sets"), o.get("failures"), seed=c.seed)
    rounds = int(o.get("replan_rounds", DEFAULT_REPLAN_ROUNDS if replan_rounds is None
                       else replan_rounds))
    repeats = int(o.get("repeats", DEFAULT_REPEATS))
    phase = SUITES[c.task]
    # a trial's prompts depend on it only through these fields (see prompt_fields)
    task = task_text(phase, keys[0][0], "green")
    fields = prompt_fields(task, phase, "green")
    strategy = c.strategy or DEFAULT_STRATEGY
    texts, images = _turn_shapes(strategy, phase, fields)
    context = _text_tokens(prompt("paper/system" if strategy == PAPER else "system"))
    inp = 0
    for t, k in zip(texts, images):  # each turn sends everything so far plus its question
        context += _text_tokens(t) + k * per_image
        inp += context
        context += output_tokens_per_turn  # its answer joins the history
    inp += context + _text_tokens(closed_set_text(fields))  # the branch: all of it + its question
    for t in [replan_text("x" * 120)] * rounds:
        context += _text_tokens(t)
        inp += context
        context += output_tokens_per_turn
    turns = len(texts) + 1 + rounds
    n = len(keys) * repeats
    spec = o.get("judge", c.model)
    judge = None if spec is None or is_rule_spec(spec) else str(spec)
    est = TaskLevelEstimate(n, n * turns, sum(images) * n, n * inp, n * turns * output_tokens_per_turn,
                            judge, repeats=repeats, turns_per_sample=turns)
    if judge is not None:
        sample = JudgeCase(truth=FailureType.PICK_MULTIPLE_WRONG_COLOR, phase=phase,
                           target_color="green", task=task,
                           analysis="x" * (4 * output_tokens_per_turn))
        j_in = sum(_text_tokens(str(m.parts[0])) for m in judge_messages(sample))
        est.judge_queries, est.judge_input_tokens = n, n * j_in
        est.judge_output_tokens = n * 60
    return est


def _turn_shapes(strategy: str, phase: str, fields: dict[str, str]
                 ) -> tuple[list[str], list[int]]:
    """The texts of a trial's turns up to the summary, and the images each one attaches: the
    release's (each image with the turn that sent it), else both with the first turn."""
    from recovlm.tasklevel.vlm_recoverer import (PAPER, free_text_queries, paper_turns,
                                                 summary_text)

    if strategy == PAPER:
        turns = paper_turns(phase, fields)
        texts, images = [t for _, t, _ in turns], [int(im is not None) for *_, im in turns]
    else:
        texts = [t for _, t in free_text_queries(strategy, phase, fields)]
        images = [2] + [0] * (len(texts) - 1)
    return [*texts, summary_text(fields)], [*images, 0]


def _cost(model_spec: str | None, inp: int, outp: int) -> float | None:
    """USD at the model's list price; None when the price is not known."""
    from recovlm.vlm.factory import parse_spec
    from recovlm.vlm.usage import price_for

    model = parse_spec(model_spec)[1] if model_spec else ""
    price = price_for(model) if model else None
    return None if price is None else (inp * price["input"] + outp * price["output"]) / 1e6


def _task_level_row(c: Cell, max_side: int, parts: dict[str, Any]) -> CellEstimate:
    from recovlm.eval.ratelimit import image_tokens

    side = dict(c.options).get("image_max_side") or max_side
    s = min(1.0, side / 640)
    e = estimate_task_level(c, image_tokens(int(640 * s), int(480 * s)))
    cost = _cost(c.model, e.input_tokens, e.output_tokens)
    if e.judge is not None:
        jc = _cost(e.judge, e.judge_input_tokens, e.judge_output_tokens)
        cost = None if cost is None or jc is None else cost + jc
    return CellEstimate(c.key, c.model, e.samples, e.turns_per_sample + (1 if e.judge else 0),
                        e.queries + e.judge_queries, e.images,
                        e.input_tokens + e.judge_input_tokens,
                        e.output_tokens + e.judge_output_tokens, cost,
                        judge_queries=e.judge_queries, repeats=e.repeats, **parts)


def _motion_row(c: Cell, max_side: int, output_tokens_per_query: int,
                parts: dict[str, Any]) -> CellEstimate:
    from recovlm.tasks.registry import get_task_class

    steps = get_task_class(c.task).protocol.max_steps
    if c.policy == "openvla":  # one request with one image per step
        n = steps * c.episodes
        return CellEstimate(c.key, "openvla", c.episodes, steps, n, n, 0, 0, 0.0, **parts)
    shapes = first_step_queries(c.task, c.strategy, max_side)
    per_step_in = sum(x.input_tokens + (output_tokens_per_query if x.uses_analysis else 0)
                      for x in shapes)
    n_q = len(shapes) * steps * c.episodes
    n_img = sum(x.images for x in shapes) * steps * c.episodes
    inp = per_step_in * steps * c.episodes
    outp = n_q * output_tokens_per_query
    return CellEstimate(c.key, c.model, c.episodes, steps, n_q, n_img, inp, outp,
                        _cost(c.model, inp, outp), **parts)


def estimate_plan(plan: Plan, max_side: int = 768, output_tokens_per_query: int = 150
                  ) -> list[CellEstimate]:
    """One row per model cell of ``plan`` (VLM and OpenVLA cells; the task level has no
    OpenVLA). ``episodes`` of a task-level row is its number of samples and ``steps`` its
    turns per trial."""
    rows = []
    for c in plan.runnable:
        if c.policy not in ("vlm", "openvla") or (c.task_level and c.policy != "vlm"):
            continue
        parts = {"task": c.task, "strategy": c.strategy, "seed": c.seed if c.multi_seed else None}
        rows.append(_task_level_row(c, max_side, parts) if c.task_level
                    else _motion_row(c, max_side, output_tokens_per_query, parts))
    return rows
