"""Running a candidate strategy on seeded episodes, with a budget and a ledger of seeds.

An :class:`Evaluator` belongs to one *phase* (``train``, ``val`` or ``test``) and may only run
that phase's seeds: the search is handed evaluators for train and val and never one for
test, so the held-out seeds cannot be reached from it; every episode it runs is appended to
``seeds.jsonl`` (phase, task, seed, strategy), which the tests read to prove it.

Every model call goes through the run's response cache (a repeated request is answered from
it, free) and a :class:`BudgetMeter` that counts the calls actually sent and their dollars and
refuses the next call once a budget is spent (:class:`BudgetExhausted`, a ``VLMError``, so the
episode loop stops instead of recording it as a policy error).
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pydantic import BaseModel

from recovlm.prompting.strategy import Strategy
from recovlm.vlm.base import Message, ParseError, VLMError, VLMResponse

PHASES = ("train", "val", "test")


class BudgetExhausted(VLMError):
    """The optimizer's budget (calls or dollars) is spent."""


def parse_seeds(text: str, option: str) -> list[int]:
    """``"0-7"``, ``"0,3,5"``, ``"100-104,200"`` -> a sorted list of distinct seeds."""
    seeds: set[int] = set()
    for item in filter(None, (t.strip() for t in str(text).split(","))):
        lo, sep, hi = item.partition("-")
        try:
            a, b = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ValueError(f"{option}: {item!r} is not a seed or a range like 0-9") from None
        if b < a:
            raise ValueError(f"{option}: range {item!r} runs backwards")
        seeds.update(range(a, b + 1))
    if not seeds:
        raise ValueError(f"{option}: no seeds given")
    return sorted(seeds)


def check_disjoint(sets: dict[str, list[int]]) -> None:
    """Train, val and test seeds must not share a seed (else held-out is not held out)."""
    names = list(sets)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            common = sorted(set(sets[a]) & set(sets[b]))
            if common:
                shown = ", ".join(map(str, common[:5])) + (" ..." if len(common) > 5 else "")
                raise ValueError(f"{a} and {b} seeds overlap ({shown}); they must be disjoint")


@dataclass
class BudgetMeter:
    """Calls sent and dollars spent (cached answers are free), against the budgets."""

    max_calls: int | None = None
    max_usd: float | None = None
    calls: int = 0
    usd: float = 0.0
    cached: int = 0
    unpriced: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    #: where the spending is kept after every call (so a kill loses no count), if anywhere
    path: Path | None = None

    def exhausted(self) -> bool:
        return ((self.max_calls is not None and self.calls >= self.max_calls)
                or (self.max_usd is not None and self.usd >= self.max_usd))

    def record(self, resp: VLMResponse) -> None:
        with self.lock:
            if resp.cached:
                self.cached += 1
                return
            # the HTTP requests it took (a structured answer may be asked again), where the
            # backend says; one otherwise
            self.calls += int(resp.extra.get("http_attempts") or 1)
            if resp.cost_usd is None:
                self.unpriced += 1
            else:
                self.usd += float(resp.cost_usd)
            self._save_locked()

    def save(self) -> None:
        with self.lock:
            self._save_locked()

    def _save_locked(self) -> None:
        if self.path is None:
            return
        # atomic (a kill leaves the old count or the new one, never half a file); no fsync:
        # it is after every call, and what it guards against is a killed process
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(self.state()), encoding="utf-8")
        os.replace(tmp, self.path)

    def state(self) -> dict[str, Any]:
        return {"calls": self.calls, "usd": round(self.usd, 6), "cached": self.cached,
                "unpriced_calls": self.unpriced}


class MeteredClient:
    """A client behind the meter: refuses a call once the budget is spent, counts the rest."""

    def __init__(self, inner: Any, meter: BudgetMeter) -> None:
        self.inner, self.meter = inner, meter
        self.name = getattr(inner, "name", type(inner).__name__)

    def complete(self, messages: list[Message], schema: type[BaseModel] | None = None,
                 **params: Any) -> VLMResponse:
        if self.meter.exhausted():
            raise BudgetExhausted(f"the optimizer's budget is spent ({self.meter.state()})")
        try:
            resp = self.inner.complete(messages, schema, **params)
        except ParseError as err:  # an answer that did not parse was still a call, and paid
            if err.response is not None:
                self.meter.record(err.response)
            raise
        self.meter.record(resp)
        return resp


def episode_score(task: Any, record: dict[str, Any]) -> float:
    """The task metric as a score in [0, 1], higher better: the metric itself where higher
    is better (coverage, success), else how much of the start error was removed."""
    metric = task.protocol.metric
    final = float(record["metrics"].get(metric, 0.0))
    if not task.lower_is_better.get(metric, False):
        return max(0.0, min(1.0, final))
    start = float(record["start_metrics"].get(metric, 0.0)) or 1e-9
    return max(0.0, 1.0 - final / start)


@dataclass
class EpisodeResult:
    task: str
    seed: int
    score: float
    cost_usd: float
    calls: int
    metrics: dict[str, float]
    steps: list[dict[str, Any]] = field(repr=False, default_factory=list)
    start_metrics: dict[str, float] = field(default_factory=dict)


class Evaluator:
    """Runs strategies on one phase's seeds of the given tasks (module docstring)."""

    def __init__(self, phase: str, tasks: dict[str, float], seeds: list[int], vlm: str,
                 out: Path, meter: BudgetMeter, *, base_url: str | None = None,
                 cache: Any = None, variation: str = "clean") -> None:
        if phase not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, not {phase!r}")
        self.phase, self.tasks, self.seeds = phase, dict(tasks), list(seeds)
        self.vlm, self.base_url, self.cache, self.meter = vlm, base_url, cache, meter
        self.variation = variation
        self.ledger = Path(out) / "seeds.jsonl"
        self._envs: dict[str, Any] = {}
        self._clients: dict[str, Any] = {}

    def run(self, strategy: Strategy, seeds: list[int] | None = None,
            on_episode: Callable[[int, EpisodeResult], None] | None = None,
            tasks: list[str] | None = None) -> list[EpisodeResult]:
        """Episodes of ``strategy`` on ``seeds`` (default: all of this phase's) for every
        task, in seed order; ``on_episode(i, result)`` after each (Optuna's pruning hook)."""
        seeds = self.seeds if seeds is None else list(seeds)
        stray = sorted(set(seeds) - set(self.seeds))
        if stray:
            raise ValueError(f"the {self.phase} evaluator may only run its own seeds; "
                             f"asked for {stray}")
        out: list[EpisodeResult] = []
        for seed in seeds:
            for task_id in tasks or list(self.tasks):
                res = self.episode(strategy, task_id, seed)
                out.append(res)
                if on_episode:
                    on_episode(len(out) - 1, res)
        return out

    def episode(self, strategy: Strategy, task_id: str, seed: int) -> EpisodeResult:
        from recovlm.eval.runner import run_episode
        from recovlm.policies.vlm_policy import VLMPolicy

        env = self._env(task_id)
        policy = VLMPolicy(self.client_for(strategy), strategy, env)
        self._log(task_id, seed, strategy)
        record = run_episode(env, policy, seed)
        queries = [q for s in record["steps"] for q in s["queries"]]
        return EpisodeResult(task_id, seed, episode_score(env, record),
                             sum(float(q.get("cost_usd") or 0.0) for q in queries),
                             len(queries), record["metrics"], record["steps"],
                             record["start_metrics"])

    def _env(self, task_id: str) -> Any:
        if task_id not in self._envs:
            from recovlm.tasks.registry import make_task
            self._envs[task_id] = make_task(task_id, variation=self.variation)
        return self._envs[task_id]

    def client_for(self, strategy: Strategy) -> Any:
        """One client per image-detail setting (a client option), behind cache and meter."""
        key = strategy.image_detail
        if key not in self._clients:
            from recovlm.vlm.factory import make_client
            # a backend it does not apply to drops it (its constructor, recovlm.vlm.factory)
            options: dict[str, Any] = {} if key == "default" else {"image_detail": key}
            inner = make_client(self.vlm, base_url=self.base_url, cache=self.cache, **options)
            self._clients[key] = MeteredClient(inner, self.meter)
        return self._clients[key]

    def _log(self, task_id: str, seed: int, strategy: Strategy) -> None:
        with self.ledger.open("a", encoding="utf-8") as f:
            f.write(json.dumps({"phase": self.phase, "task": task_id, "seed": seed,
                                "strategy": strategy.name, "variation": self.variation}) + "\n")

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
