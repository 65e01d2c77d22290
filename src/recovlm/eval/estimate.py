"""The dry run's cost model: what a sweep would send, without sending anything.

Each kind of job estimates its own cells (``estimate`` of :mod:`recovlm.eval.kinds`): motion
cells are counted here from the first step's real queries, built offline by the prompting
builder exactly as ``recovlm prompts`` builds them (a seeded scene, no model call); task-level
cells from the recoverer's own prompt texts and the judge's (:mod:`recovlm.tasklevel.estimate`). Both are upper bounds: every step of an episode, and every replanning round of a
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


def text_tokens(text: str) -> int:
    """As :func:`recovlm.eval.ratelimit.estimate_request_tokens` counts a text part."""
    return len(text) // 4 + 5


def list_price_cost(model_spec: str | None, inp: int, outp: int) -> float | None:
    """USD at the model's list price; None when the price is not known."""
    from recovlm.vlm.factory import parse_spec
    from recovlm.vlm.usage import price_for

    model = parse_spec(model_spec)[1] if model_spec else ""
    price = price_for(model) if model else None
    return None if price is None else (inp * price["input"] + outp * price["output"]) / 1e6


def motion_row(c: Cell, max_side: int, output_tokens_per_query: int,
                parts: dict[str, Any]) -> CellEstimate:
    from recovlm.tasks.registry import get_task_class

    steps = get_task_class(c.task).protocol.max_steps
    if c.policy == "openvla":  # one request with one image per step
        n = steps * c.episodes
        return CellEstimate(c.key, "openvla", c.episodes, steps, n, n, 0, 0, 0.0, **parts)
    if c.policy == "pivot":
        return pivot_row(c, steps, max_side, parts)
    shapes = first_step_queries(c.task, c.strategy, max_side)
    per_step_in = sum(x.input_tokens + (output_tokens_per_query if x.uses_analysis else 0)
                      for x in shapes)
    n_q = len(shapes) * steps * c.episodes
    n_img = sum(x.images for x in shapes) * steps * c.episodes
    inp = per_step_in * steps * c.episodes
    outp = n_q * output_tokens_per_query
    return CellEstimate(c.key, c.model, c.episodes, steps, n_q, n_img, inp, outp,
                        list_price_cost(c.model, inp, outp), **parts)


def pivot_row(c: Cell, steps: int, max_side: int, parts: dict[str, Any]) -> CellEstimate:
    """PIVOT: at most its iterations of calls a step, each with every camera's image twice
    (as it is, with the candidates), tokens as the full strategy's images cost; a short
    JSON answer."""
    from recovlm.policies.pivot import ITERATIONS
    from recovlm.tasks.registry import get_task_class

    shapes = first_step_queries(c.task, "full", max_side)
    per_image = sum(x.input_tokens for x in shapes) / max(1, sum(x.images for x in shapes))
    n_q = ITERATIONS * steps * c.episodes
    n_img = 2 * len(get_task_class(c.task).cameras) * n_q
    inp, outp = int(per_image * n_img), 10 * n_q
    return CellEstimate(c.key, c.model, c.episodes, steps, n_q, n_img, inp, outp,
                        list_price_cost(c.model, inp, outp), **parts)


def estimate_plan(plan: Plan, max_side: int = 768, output_tokens_per_query: int = 150
                  ) -> list[CellEstimate]:
    """One row per model cell of ``plan`` (VLM and OpenVLA cells; the task level has no
    OpenVLA). ``episodes`` of a task-level row is its number of samples and ``steps`` its
    turns per trial."""
    from recovlm.eval.kinds import job_kind

    rows = []
    for c in plan.runnable:
        estimate = getattr(job_kind(c.kind), "estimate", None)
        parts = {"task": c.task, "strategy": c.strategy, "seed": c.seed if c.multi_seed else None}
        row = estimate(c, max_side, output_tokens_per_query, parts) if estimate else None
        if row is not None:
            rows.append(row)
    return rows
