"""``recovlm optimize``: search the visual and text prompt against the simulator, then prove
the result on held-out seeds.

1. **Check and preview.** Tasks known, seeds disjoint, the space valid; the cost preview
   (the bench dry run's estimate of the start strategy's calls, tokens and dollars per
   episode, times the episodes the run may use) is returned before anything is sent.
2. **Search** the typed knobs with Optuna on the train seeds (:mod:`recovlm.optimize.search`).
3. **Select** the top trials by their score on the val seeds.
4. **Evolve** the free-text parts of the best with gepa (:mod:`recovlm.optimize.textevo`).
5. **Write** ``strategy.yaml`` (every command reads it as ``--strategy``), ``history.jsonl``
   (every trial) and ``gepa.json`` beside it.
6. **Test**: the winner, the cheapest strategy of the Pareto front, the start strategy and
   the paper's ``full`` on the test seeds (never touched before this step), clean and under
   scene variation, with 95% CIs (``test_results.json``); then the report.
7. **Adapt** (``adaptive`` > 0): a prompt per scene among the winner and the best val trials
   (:mod:`recovlm.optimize.adaptive`), its rule learnt before step 6, tested after it.

The run keeps a copy of its search space (``space.yaml``), which ``--resume`` and
``recovlm optimize-adaptive`` read, so the space is given once, and its identity
(``run.json``: tasks and weights, model, endpoint, the three seed lists, variation, sampler
seed, reflection model), which ``--resume`` must match: another task, model or seed list
would be ranked with the old trials and make ``strategy.yaml``'s provenance false. The folder
is locked for the run (one writer), and ``budget.json`` is written after every call, so a
budget counts every call ever sent, across kills. A spent budget ends the search, not the
run: the trials that finished are ranked (on the val seeds where the budget still allows,
else on their train scores), and the winner is written and tested.

A run with a fixture model (``literal-limited:``) is labelled a fixture in every file.
"""

from __future__ import annotations

import logging
import json
from pathlib import Path
from typing import Any, Callable

from pydantic import BaseModel, ConfigDict

from recovlm.optimize.evaluate import BudgetMeter, Evaluator, check_disjoint
from recovlm.optimize.space import SearchSpace, record_space, run_space, trial_strategy
from recovlm.prompting.strategy import Strategy, get_strategy, save_strategy_file

_log = logging.getLogger(__name__)


class OptimizeOptions(BaseModel):
    """Everything one ``recovlm optimize`` run is given."""

    model_config = ConfigDict(frozen=True)

    tasks: dict[str, float]  # task id -> weight
    vlm: str
    out: Path
    train: list[int]
    val: list[int]
    test: list[int]
    trials: int = 30
    prune_after: int = 2
    budget_usd: float | None = None
    budget_calls: int | None = None
    space: Path | None = None
    resume: bool = False
    base_url: str | None = None
    variation: str = "mild"
    reflection: str | None = None
    gepa_episodes: int = 12
    top_k: int = 3
    seed: int = 0
    adaptive: int = 0  # >0: the instance-adaptive choice among the winner and this many val trials
    wording: str | None = None  # paper | recovlm: every trial asked in those words

    @property
    def fixture(self) -> bool:
        return self.vlm.startswith("literal")


def check_options(o: OptimizeOptions) -> SearchSpace:
    """Everything that can be wrong before a call: tasks, seeds, counts, the space."""
    from recovlm.tasks.registry import get_task_class

    from recovlm.tasks.registry import UnknownTaskError

    for task in o.tasks:
        try:
            get_task_class(task)
        except UnknownTaskError as err:  # with "did you mean"
            raise ValueError(str(err)) from None
    check_disjoint({"train": o.train, "val": o.val, "test": o.test})
    for name, value in (("--trials", o.trials), ("--prune-after", o.prune_after),
                        ("--top-k", o.top_k)):
        if value < 1:
            raise ValueError(f"{name} must be at least 1, got {value}")
    if not 0 <= o.adaptive <= o.top_k:
        raise ValueError(f"--adaptive must be between 0 (off) and --top-k ({o.top_k}): it "
                         "picks among the winner and the trials scored on the val seeds; "
                         f"got {o.adaptive}")
    if o.gepa_episodes < 0:
        raise ValueError(f"--gepa-episodes must be 0 or more, got {o.gepa_episodes}")
    for name, value in (("--budget-usd", o.budget_usd), ("--budget-calls", o.budget_calls)):
        if value is not None and value <= 0:
            raise ValueError(f"{name} must be positive, got {value}")
    check_wording(o)
    # a resumed run reads the space it recorded; a --space given again must be the same
    space = run_space(o.out, o.space, reuse=o.resume, wording=o.wording)
    if not o.resume:  # before the space is recorded over the one of that search
        from recovlm.optimize.search import check_new_folder
        check_new_folder(o.out)
    return space


def preview(o: OptimizeOptions, space: SearchSpace) -> dict[str, Any]:
    """The cost preview: per episode of the start strategy (from the bench dry run's
    estimate), and for all the episodes the run may use (an upper bound: every step)."""
    from recovlm.eval.estimate import first_step_queries, list_price_cost
    from recovlm.tasks.registry import get_task_class

    start = space.start_strategy()
    per_task = {}
    for task in o.tasks:
        shapes = first_step_queries(task, start)
        steps = get_task_class(task).protocol.max_steps
        inp = sum(s.input_tokens for s in shapes) * steps
        outp = 150 * len(shapes) * steps
        cost = _fixture_cost(inp, outp) if o.vlm.startswith("literal-limited") else list_price_cost(o.vlm, inp, outp)
        per_task[task] = {"calls": len(shapes) * steps, "input_tokens": inp,
                          "output_tokens": outp, "usd": cost}
    search = o.trials * len(o.train) + o.top_k * len(o.val) + o.gepa_episodes
    final = 4 * len(o.test) * (2 if o.variation != "clean" else 1)
    # the adaptive step: the winner and k trials on the train, val and test seeds
    adaptive = (o.adaptive + 1) * (len(o.train) + len(o.val) + len(o.test)) if o.adaptive else 0
    episodes = (search + final + adaptive) * len(o.tasks)
    per_ep = {k: sum(v[k] or 0 for v in per_task.values()) / len(per_task)
              for k in ("calls", "input_tokens", "output_tokens", "usd")}
    unknown = any(v["usd"] is None for v in per_task.values())
    return {"per_task_episode": per_task, "episodes": episodes,
            "calls": int(per_ep["calls"] * episodes),
            "usd": None if unknown else per_ep["usd"] * episodes,
            "search_episodes": search * len(o.tasks), "test_episodes": final * len(o.tasks),
            "adaptive_episodes": adaptive * len(o.tasks),
            "budget_usd": o.budget_usd, "budget_calls": o.budget_calls, "fixture": o.fixture}


def _fixture_cost(inp: int, outp: int) -> float:
    from recovlm.vlm.limited import FIXTURE_PRICES
    return (inp * FIXTURE_PRICES[0] + outp * FIXTURE_PRICES[1]) / 1e6


def check_wording(o: OptimizeOptions) -> None:
    """``--wording paper`` only for tasks the paper's release has words for (one line)."""
    if o.wording is None:
        return
    if o.wording not in ("paper", "recovlm"):
        raise ValueError(f"--wording must be paper or recovlm, not {o.wording!r}")
    from recovlm.prompting.templates import paper_worded_tasks

    missing = [t for t in o.tasks if o.wording == "paper" and t not in paper_worded_tasks()]
    if missing:
        raise ValueError(f"the paper's release has no words for {', '.join(missing)}; "
                         f"--wording paper exists for {', '.join(paper_worded_tasks())}")


def run_identity(o: OptimizeOptions) -> dict[str, Any]:
    """What this folder's trials are trials of: a resume must be the same search."""
    identity = {"tasks": dict(o.tasks), "vlm": o.vlm, "base_url": o.base_url,
                "train": list(o.train), "val": list(o.val), "test": list(o.test),
                "variation": o.variation, "seed": o.seed, "reflection": o.reflection}
    if o.wording is not None:  # a search in the paper's words is another search
        identity["wording"] = o.wording
    return identity


def check_identity(o: OptimizeOptions) -> None:
    """Refuse a ``--resume`` whose task, model, endpoint or seeds differ from the run's (one
    line naming each); a new run writes ``run.json``."""
    from recovlm.eval.outdir import check_recorded_identity

    o.out.mkdir(parents=True, exist_ok=True)
    check_recorded_identity(o.out, run_identity(o), o.resume and (o.out / "study.db").exists(),
                            "a search", other="another search")


def load_meter(o: OptimizeOptions) -> BudgetMeter:
    """The budget meter, with what an earlier run of this folder spent (``--resume``); it
    writes ``budget.json`` after every call it counts."""
    path = o.out / "budget.json"
    meter = BudgetMeter(o.budget_calls, o.budget_usd, path=path)
    if o.resume and path.exists():
        try:
            spent = json.loads(path.read_text(encoding="utf-8"))
            meter.calls, meter.usd = int(spent["calls"]), float(spent["usd"])
            meter.cached = int(spent.get("cached", 0))
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{path} cannot be read ({err}); it says what this search has "
                             "spent, so the budget cannot be kept: choose another --out") from None
    return meter


def save_meter(o: OptimizeOptions, meter: BudgetMeter) -> None:
    meter.save()


def run_optimize(o: OptimizeOptions, space: SearchSpace, log: Callable[[str], None] | None = None,
                 on_trial: Callable[[Any], None] | None = None) -> dict[str, Any]:
    """Steps 2 to 6 of the module docstring; returns what ``result.json`` holds.
    ``on_trial(trial)`` is called with each finished Optuna trial of the search."""
    log = log or _log.info
    from recovlm.optimize.search import run_search
    from recovlm.vlm.cache import ResponseCache

    o.out.mkdir(parents=True, exist_ok=True)
    check_identity(o)
    record_space(o.out, o.space, overwrite=not o.resume, wording=o.wording)
    cache = ResponseCache(o.out / "cache.sqlite", "use")
    meter = load_meter(o)
    ev = {p: Evaluator(p, o.tasks, seeds, o.vlm, o.out, meter, base_url=o.base_url, cache=cache)
          for p, seeds in (("train", o.train), ("val", o.val))}
    try:
        ev["train"].client_for(space.start_strategy())  # a missing key fails before the search
        study = run_search(space, ev["train"], meter, o.out, trials=o.trials, resume=o.resume,
                           seed=o.seed, prune_after=o.prune_after, log=log, on_trial=on_trial)
        save_meter(o, meter)
        chosen = select(study, space, ev["val"], o.top_k, log)
        text = evolve(o, space, chosen, ev, cache, meter, log)
        save_meter(o, meter)
    finally:
        for e in ev.values():
            e.close()
    winner = text["strategy"] if text and text["val"] > chosen["val"] else chosen["strategy"]
    result = write_results(o, space, study, chosen, text, winner, meter)
    adaptive = None
    if o.adaptive and not chosen["candidates"]:
        log("adaptive: skipped: no trial was scored on the val seeds (the budget was spent)")
        result["adaptive"] = {"skipped": "no val-scored trial"}
    elif o.adaptive:  # the rule is learnt on train and val before any test seed is run
        from recovlm.optimize.adaptive import AdaptiveChoice, BudgetExhausted
        adaptive = AdaptiveChoice.for_run(o.out, space, result, o.adaptive, o.test, cache,
                                          meter, base_url=o.base_url, log=log)
        try:
            adaptive.fit()
        except BudgetExhausted as err:
            log(f"adaptive: skipped: {err}")
            result["adaptive"], adaptive = {"skipped": str(err)}, None
        save_meter(o, meter)
    result["test"] = final_test(o, space, study, winner, cache, meter, log)
    if adaptive is not None:
        result["adaptive"] = adaptive.test()
        save_meter(o, meter)
    (o.out / "result.json").write_text(json.dumps(result, indent=1, default=str),
                                       encoding="utf-8")
    from recovlm.optimize.report import write_report
    result["report"] = str(write_report(o.out, result, log))
    return result


def select(study: Any, space: SearchSpace, val: Evaluator, top_k: int, log) -> dict[str, Any]:
    """The top ``top_k`` finished trials by train score, scored on the val seeds; the best
    val score wins (ties: the cheaper per episode)."""
    from recovlm.optimize.search import weighted_score
    import optuna

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        raise RuntimeError("no trial finished (the budget may be too small for one trial)")
    from recovlm.optimize.evaluate import BudgetExhausted

    top = sorted(done, key=lambda t: (-t.value, t.user_attrs.get("cost_per_episode", 0)))[:top_k]
    rows = []
    for t in top:
        s = trial_strategy(space, t)
        row = {"trial": t.number, "train": t.value, "val": None, "strategy": s,
               "cost_per_episode": t.user_attrs.get("cost_per_episode", 0.0)}
        try:
            row["val"] = weighted_score(val.run(s), val.tasks)
            log(f"val: trial {t.number}: train {t.value:.3f}, val {row['val']:.3f}")
        except BudgetExhausted as err:  # the search spent it: rank by the train score
            log(f"val: trial {t.number}: not scored on the val seeds ({err}); ranked by its "
                f"train score {t.value:.3f}")
        rows.append(row)
    scored = [r for r in rows if r["val"] is not None]
    if scored:
        best = max(scored, key=lambda r: (r["val"], -r["cost_per_episode"]))
    else:
        best = max(rows, key=lambda r: (r["train"], -r["cost_per_episode"]))
        best = {**best, "val": best["train"], "val_from": "train (budget spent)"}
    return {**best, "candidates": [{k: v for k, v in r.items() if k != "strategy"}
                                   for r in scored]}


def evolve(o: OptimizeOptions, space: SearchSpace, chosen: dict[str, Any], ev: dict,
           cache: Any, meter: BudgetMeter, log) -> dict[str, Any] | None:
    """gepa on the space's free-text parts, from the chosen strategy (none: skipped)."""
    if not space.text.evolve or o.gepa_episodes == 0:
        return None
    from recovlm.optimize.evaluate import BudgetExhausted
    from recovlm.optimize.textevo import EpisodeAdapter, evolve_text

    base = chosen["strategy"]
    try:
        res = evolve_text(base, space.text.evolve, ev["train"], ev["val"],
                          o.reflection or o.vlm, o.out, max_episodes=o.gepa_episodes,
                          seed=o.seed, base_url=o.base_url, cache=cache, meter=meter)
    except BudgetExhausted as err:
        log(f"gepa: stopped: {err}")
        return None
    strategy = EpisodeAdapter(base, {}).strategy(res["best"])
    log(f"gepa: best val {res['best_val']:.3f} (the typed best had {chosen['val']:.3f}); "
        f"{len(res['candidates'])} candidates, {res['metric_calls']} episodes")
    (o.out / "gepa.json").write_text(json.dumps(res, indent=1), encoding="utf-8")
    return {"strategy": strategy, "val": res["best_val"], **res}


def write_results(o: OptimizeOptions, space: SearchSpace, study: Any, chosen: dict[str, Any],
                  text: dict[str, Any] | None, winner: Strategy, meter: BudgetMeter
                  ) -> dict[str, Any]:
    """``strategy.yaml`` and ``history.jsonl``; the run's summary so far."""
    from dataclasses import replace
    from recovlm.optimize.search import trial_rows

    name = "optimized-" + "-".join(o.tasks) + ("-fixture" if o.fixture else "")
    winner = replace(winner, name=name)
    provenance = {"made_by": "recovlm optimize", "fixture": o.fixture, "vlm": o.vlm,
                  "tasks": o.tasks, "train_seeds": o.train, "val_seeds": o.val,
                  "from_trial": chosen["trial"], "val_score": chosen["val"],
                  "text_evolved": bool(text and text["val"] > chosen["val"])}
    path = save_strategy_file(winner, o.out / "strategy.yaml", provenance=provenance)
    rows = trial_rows(study)
    with (o.out / "history.jsonl").open("w", encoding="utf-8") as f:
        for r in rows:
            f.write(json.dumps(r, default=str) + "\n")
    return {"fixture": o.fixture, "strategy_file": str(path), "winner": winner.to_dict(),
            "chosen": {k: v for k, v in chosen.items() if k != "strategy"},
            "gepa": None if text is None else {k: v for k, v in text.items() if k != "strategy"},
            "budget": meter.state(), "trials": rows, "tasks": o.tasks,
            "planted": planted_check(o, space, study, winner)}


def planted_check(o: OptimizeOptions, space: SearchSpace, study: Any, winner: Strategy) -> dict[str, Any] | None:
    """For the fixture: whether the winner has the planted optimum's settings, and the first
    finished trial that had them."""
    if not o.vlm.startswith("literal-limited"):
        return None
    from recovlm.vlm.limited import planted_optimum
    import optuna

    first = next((t.number for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE
                  and planted_optimum(trial_strategy(space, t))), None)
    return {"winner_has_it": planted_optimum(winner), "first_trial_with_it": first}


def final_test(o: OptimizeOptions, space: SearchSpace, study: Any, winner: Strategy,
               cache: Any, meter: BudgetMeter, log) -> dict[str, Any]:
    """Step 6: the candidates on the test seeds, clean and varied, with 95% CIs."""
    from recovlm.optimize.evaluate import Evaluator
    from recovlm.optimize.report import summarize_test

    cands = {"optimized": winner, "full": get_strategy("full")}
    start = space.start_strategy()
    if start.parts() != cands["full"].parts():
        cands["start"] = start
    cheap = cheapest_on_front(study, space)
    if cheap is not None and cheap.parts() != winner.parts():
        cands["cheapest-on-front"] = cheap
    levels = ["clean"] + ([o.variation] if o.variation != "clean" else [])
    test_meter = BudgetMeter()  # the held-out check is not cut short by the search budget
    out: dict[str, Any] = {}
    for level in levels:
        ev = Evaluator("test", o.tasks, o.test, o.vlm, o.out, test_meter, base_url=o.base_url,
                       cache=cache, variation=level)
        try:
            out[level] = {name: summarize_test(ev.run(s), o.tasks) for name, s in cands.items()}
        finally:
            ev.close()
        for name, row in out[level].items():
            log(f"test ({level}): {name}: score {row['score']['mean']:.3f} "
                f"[{row['score']['ci95'][0]:.3f}, {row['score']['ci95'][1]:.3f}]")
    meter.calls += test_meter.calls
    meter.usd += test_meter.usd
    save_meter(o, meter)
    return {"seeds": o.test, "levels": out,
            "strategies": {k: v.to_dict() for k, v in cands.items()}}


def cheapest_on_front(study: Any, space: SearchSpace) -> Strategy | None:
    """The cheapest strategy on the Pareto front that scores at least 90% of the best."""
    from recovlm.optimize.search import pareto_front
    import optuna

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        return None
    pts = [(t.value, t.user_attrs.get("cost_per_episode", 0.0)) for t in done]
    best = max(p[0] for p in pts)
    for i in pareto_front(pts):
        if pts[i][0] >= 0.9 * best:
            return trial_strategy(space, done[i])
    return None
