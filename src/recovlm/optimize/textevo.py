"""Free-text parts of a strategy (its ``instructions``), evolved with gepa.

:class:`EpisodeAdapter` is a real ``gepa.GEPAAdapter``: a candidate is ``{part: text}`` on top
of the best typed strategy; ``evaluate`` runs it on a minibatch of episodes (train seeds for
gepa's reflective minibatches, val seeds for its Pareto tracking: each ``(phase, task, seed)``
instance goes to that phase's evaluator, so test seeds are out of its reach), and
``make_reflective_dataset`` turns each step into a record: the question, the model's answers,
and as feedback how the task metric changed with that step. The reflection model is any VLM
spec, asked with the template ``prompts/optimize/reflection.txt``.
"""

from __future__ import annotations

from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

from recovlm.optimize.evaluate import Evaluator
from recovlm.prompting.strategy import Strategy
from recovlm.vlm.base import Message

#: steps per episode that go into the reflective dataset (the ones that changed the metric most)
STEPS_PER_EPISODE = 4


def reflection_template() -> str:
    return (resources.files("recovlm") / "prompts" / "optimize" / "reflection.txt").read_text(
        encoding="utf-8")


class EpisodeAdapter:
    """The gepa adapter over recovlm episodes (module docstring)."""

    #: gepa's own reflective proposer writes the new texts (with the reflection model)
    propose_new_texts = None

    def __init__(self, base: Strategy, evaluators: dict[str, Evaluator]) -> None:
        self.base = base
        self.evaluators = evaluators
        self.evaluated: list[tuple[str, float]] = []  # (instructions, minibatch mean)

    def strategy(self, candidate: dict[str, str]) -> Strategy:
        return replace(self.base, name=f"{self.base.name}+text", **candidate)

    def evaluate(self, batch: list[tuple[str, str, int]], candidate: dict[str, str],
                 capture_traces: bool = False):
        from gepa import EvaluationBatch

        strategy = self.strategy(candidate)
        outputs, scores, traces = [], [], []
        for phase, task, seed in batch:
            res = self.evaluators[phase].episode(strategy, task, seed)
            outputs.append({"task": task, "seed": seed, "metrics": res.metrics})
            scores.append(res.score)
            traces.append({"task": task, "seed": seed, "steps": res.steps,
                           "start": res.start_metrics, "score": res.score})
        if scores:
            self.evaluated.append((candidate.get("instructions", ""), sum(scores) / len(scores)))
        return EvaluationBatch(outputs=outputs, scores=scores,
                               trajectories=traces if capture_traces else None)

    def make_reflective_dataset(self, candidate: dict[str, str], eval_batch: Any,
                                components_to_update: list[str]) -> dict[str, list[dict]]:
        records = []
        for trace in eval_batch.trajectories or []:
            records.extend(step_records(trace))
        return {name: records for name in components_to_update}


def step_records(trace: dict[str, Any]) -> list[dict[str, Any]]:
    """Each step of one episode as a reflective record: what was asked and answered, and
    the change of the task metric that step made (worst and best steps first)."""
    steps = trace["steps"]
    prev = trace["start"]
    rows = []
    for s in steps:
        metric = next(iter(s["metrics"])) if s["metrics"] else None
        key = "coverage" if "coverage" in s["metrics"] else metric
        before, after = float(prev.get(key, 0.0)), float(s["metrics"].get(key, 0.0))
        prev = s["metrics"]
        answers = [f'{q["name"]}: {q["answer"]}' for q in s["queries"]]
        question = s["queries"][-1]["messages"][-1]["parts"][-1] if s["queries"] else ""
        verdict = ("the move made it worse" if after < before else
                   "the move made it better" if after > before else "no change")
        rows.append((abs(after - before), {
            "Inputs": {"task": trace["task"], "step": s["step"], "last question": str(question)[:600]},
            "Generated Outputs": "\n".join(answers)[:1500],
            "Feedback": (f"{key} went from {before:.3f} to {after:.3f} ({after - before:+.3f}): "
                         f"{verdict}; action taken: {s['action']}; episode score "
                         f"{trace['score']:.3f}")}))
    rows.sort(key=lambda r: -r[0])
    return [r for _, r in rows[:STEPS_PER_EPISODE]]


def reflection_lm(spec: str, base_url: str | None = None, cache: Any = None,
                  meter: Any = None):
    """gepa's ``reflection_lm``: a prompt -> text callable over any VLM spec (behind the
    run's cache and budget meter, like every other call)."""
    from recovlm.optimize.evaluate import MeteredClient
    from recovlm.vlm.factory import make_client

    client = make_client(spec, base_url=base_url, cache=cache)
    if meter is not None:
        client = MeteredClient(client, meter)

    def ask(prompt: Any) -> str:
        text = prompt if isinstance(prompt, str) else "\n".join(
            str(m.get("content")) for m in prompt)
        return client.complete([Message.user(text)]).text

    return ask


def evolve_text(base: Strategy, parts: list[str], train: Evaluator, val: Evaluator,
                reflection: str, out: Path, *, max_episodes: int, minibatch: int = 2,
                seed: int = 0, base_url: str | None = None, cache: Any = None,
                meter: Any = None) -> dict[str, Any]:
    """Run gepa on ``parts`` of ``base``; returns the best candidate, its val score, and
    every candidate with its val score (its state in ``out/gepa`` lets ``--resume`` go on)."""
    import gepa

    trainset = [("train", t, s) for s in train.seeds for t in train.tasks]
    valset = [("val", t, s) for s in val.seeds for t in val.tasks]
    adapter = EpisodeAdapter(base, {"train": train, "val": val})
    result = gepa.optimize(
        seed_candidate={p: getattr(base, p) for p in parts}, trainset=trainset, valset=valset,
        adapter=adapter, reflection_lm=reflection_lm(reflection, base_url, cache, meter),
        reflection_prompt_template=reflection_template(), max_metric_calls=max_episodes,
        reflection_minibatch_size=minibatch, run_dir=str(out / "gepa"), seed=seed,
        raise_on_exception=True, display_progress_bar=False, skip_perfect_score=True)
    return {"best": dict(result.best_candidate), "best_val": result.val_aggregate_scores[result.best_idx],
            "candidates": [{"candidate": dict(c), "val": v} for c, v in
                           zip(result.candidates, result.val_aggregate_scores)],
            "metric_calls": result.total_metric_calls}
