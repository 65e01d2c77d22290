"""What a task-level VLM cell would send, for the dry run (:mod:`recovlm.eval.estimate`): the
recoverer's own prompt texts and the judge's, counted as the rate limiter counts them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from recovlm.eval.config import Cell
from recovlm.eval.estimate import CellEstimate, list_price_cost, text_tokens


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
    texts, images = turn_shapes(strategy, phase, fields)
    context = text_tokens(prompt("paper/system" if strategy == PAPER else "system"))
    inp = 0
    for t, k in zip(texts, images):  # each turn sends everything so far plus its question
        context += text_tokens(t) + k * per_image
        inp += context
        context += output_tokens_per_turn  # its answer joins the history
    inp += context + text_tokens(closed_set_text(fields))  # the branch: all of it + its question
    for t in [replan_text("x" * 120)] * rounds:
        context += text_tokens(t)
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
        j_in = sum(text_tokens(str(m.parts[0])) for m in judge_messages(sample))
        est.judge_queries, est.judge_input_tokens = n, n * j_in
        est.judge_output_tokens = n * 60
    return est


def turn_shapes(strategy: str, phase: str, fields: dict[str, str]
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


def task_level_row(c: Cell, max_side: int, parts: dict[str, Any]) -> CellEstimate:
    from recovlm.eval.ratelimit import image_tokens

    side = dict(c.options).get("image_max_side") or max_side
    s = min(1.0, side / 640)
    e = estimate_task_level(c, image_tokens(int(640 * s), int(480 * s)))
    cost = list_price_cost(c.model, e.input_tokens, e.output_tokens)
    if e.judge is not None:
        jc = list_price_cost(e.judge, e.judge_input_tokens, e.judge_output_tokens)
        cost = None if cost is None or jc is None else cost + jc
    return CellEstimate(c.key, c.model, e.samples, e.turns_per_sample + (1 if e.judge else 0),
                        e.queries + e.judge_queries, e.images,
                        e.input_tokens + e.judge_input_tokens,
                        e.output_tokens + e.judge_output_tokens, cost,
                        judge_queries=e.judge_queries, repeats=e.repeats, **parts)
