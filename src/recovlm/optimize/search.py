"""The typed knobs, searched with Optuna: TPE over the space's categorical and numeric knobs,
its SQLite storage in the output folder (so ``--resume`` continues the same study and never
runs a finished trial again), and a median pruner that stops a trial whose running score is
below the median of earlier trials at the same episode, after a few episodes.

A trial's value is its mean score on the *train* seeds; its cost per episode, calls and the
run's cumulative calls and dollars when it finished are user attributes, from which the report
draws the search curve and the Pareto front (score up, cost down). Pruning needs one
objective, so the second objective is read from the attributes rather than given to Optuna.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from recovlm.optimize.evaluate import BudgetExhausted, BudgetMeter, EpisodeResult, Evaluator
from recovlm.optimize.space import SearchSpace

_log = logging.getLogger(__name__)

STUDY_NAME = "recovlm-optimize"


def weighted_score(results: list[EpisodeResult], weights: dict[str, float]) -> float:
    """Mean score per task, then their weighted mean (tasks without an episode count 0)."""
    total = sum(weights.values()) or 1.0
    out = 0.0
    for task, w in weights.items():
        scores = [r.score for r in results if r.task == task]
        out += w * (sum(scores) / len(scores) if scores else 0.0)
    return out / total


def check_new_folder(out: Path) -> None:
    """A run without ``--resume`` may not start in a folder that holds a search."""
    db = Path(out) / "study.db"
    if db.exists():
        raise ValueError(f"{db} holds a search; pass --resume to continue it or choose "
                         "another --out")


def open_study(out: Path, resume: bool, seed: int, prune_after: int):
    """The study in ``out/study.db``: new, or (``resume``) the one there."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    db = Path(out) / "study.db"
    if not resume:
        check_new_folder(out)
    # multivariate: the knobs act together (a marker helps only when it is shown and big)
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=6, multivariate=True)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=4, n_warmup_steps=max(0, prune_after - 1))
    try:
        storage = optuna.storages.RDBStorage(f"sqlite:///{db}")
        return optuna.create_study(study_name=STUDY_NAME, storage=storage, sampler=sampler,
                                   pruner=pruner, direction="maximize", load_if_exists=resume)
    except Exception as err:  # noqa: BLE001 - SQLAlchemy's and Optuna's many errors
        raise ValueError(f"{db} cannot be read as this run's Optuna study ({type(err).__name__}"
                         f": {str(err).splitlines()[0][:100]}); choose another --out") from None


def run_search(space: SearchSpace, train: Evaluator, meter: BudgetMeter, out: Path, *,
               trials: int, resume: bool, seed: int = 0, prune_after: int = 2,
               log: Any = None, on_trial: Any = None):
    """Run (or continue) the Optuna search until ``trials`` trials are finished or the
    budget is spent; returns the study. ``on_trial(trial)`` after each finished trial."""
    log = log or _log.info

    study = open_study(out, resume, seed, prune_after)
    done = [t for t in study.trials if t.state.is_finished()]
    if not study.trials:
        study.enqueue_trial(space.start_params(), user_attrs={"start": True})
    left = trials - len(done)
    if left <= 0:
        log(f"search: {len(done)} trials already finished; nothing to run")
        return study

    def stop_on_budget(study: Any, _trial: Any) -> None:
        if meter.exhausted():
            study.stop()

    callbacks = [stop_on_budget] + ([lambda _study, t: on_trial(t)] if on_trial else [])
    study.optimize(lambda t: objective(t, space, train, meter, prune_after, log),
                   n_trials=left, catch=(BudgetExhausted,), callbacks=callbacks)
    return study


def objective(trial: Any, space: SearchSpace, train: Evaluator, meter: BudgetMeter,
              prune_after: int, log: Any) -> float:
    """One trial: its strategy on the train seeds, reporting the running score after each
    episode so the pruner can stop a hopeless one early."""
    import optuna

    strategy = space.suggest(trial)
    t0, calls0, usd0 = time.perf_counter(), meter.calls, meter.usd
    results: list[EpisodeResult] = []

    def report(i: int, res: EpisodeResult) -> None:
        results.append(res)
        trial.report(weighted_score(results, train.tasks), step=i)
        if i + 1 >= prune_after and trial.should_prune():
            raise optuna.TrialPruned(f"pruned after {i + 1} episodes")

    try:
        train.run(strategy, on_episode=report)
    finally:
        n = max(1, len(results))
        trial.set_user_attr("episodes", len(results))
        trial.set_user_attr("cost_per_episode", sum(r.cost_usd for r in results) / n)
        trial.set_user_attr("calls_per_episode", sum(r.calls for r in results) / n)
        trial.set_user_attr("run_calls", meter.calls)
        trial.set_user_attr("run_usd", meter.usd)
        trial.set_user_attr("trial_calls", meter.calls - calls0)
        trial.set_user_attr("trial_usd", meter.usd - usd0)
        trial.set_user_attr("wall_s", time.perf_counter() - t0)
        trial.set_user_attr("parts", strategy.parts())
    score = weighted_score(results, train.tasks)
    log(f"trial {trial.number}: score {score:.3f}, {trial.user_attrs['cost_per_episode']:.4f} "
        f"USD/episode, {meter.calls} calls so far")
    return score


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (score, cost) no other point beats on both (score up, cost
    down), sorted by cost."""
    front = [i for i, (s, c) in enumerate(points)
             if not any((s2 >= s and c2 <= c) and (s2 > s or c2 < c) for s2, c2 in points)]
    return sorted(front, key=lambda i: points[i][1])


def trial_rows(study: Any) -> list[dict[str, Any]]:
    """Every trial as a plain row (for history.jsonl and the report)."""
    rows = []
    for t in study.trials:
        rows.append({"number": t.number, "state": t.state.name, "value": t.value,
                     "params": t.params, "intermediate": dict(t.intermediate_values),
                     **{k: v for k, v in t.user_attrs.items()}})
    return rows
