"""``recovlm optimize`` and ``recovlm optimize-adaptive``: prompt search over the strategy
space, and a prompt per scene among the top ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from recovlm.cli.common import app, check_base_url, console, fail, open_tracker
from recovlm.cli.show import usd_text


def _require_optimize_extra() -> None:
    try:
        import optuna  # noqa: F401
        import gepa  # noqa: F401
    except ImportError as err:
        fail(f"recovlm optimize needs the optimize extra ({err.name} is missing): "
             "pip install 'recovlm[optimize]'")


@app.command("optimize")
def optimize_cmd(
    tasks: str = typer.Argument(..., help="Task id(s), comma-separated; TASK=WEIGHT weighs a task's score (default 1)"),
    vlm: str = typer.Option(..., help="VLM spec BACKEND:MODEL (literal-limited: is the offline fixture)"),
    out: Path = typer.Option(Path("runs/optimize"), help="Output directory: study, cache, history, strategy.yaml, report"),
    train_seeds: str = typer.Option("0-7", help="Scenario seeds the search scores trials on (e.g. 0-7 or 0,2,5)"),
    val_seeds: str = typer.Option("100-103", help="Seeds that choose among the best trials"),
    test_seeds: str = typer.Option("1000-1009", help="Held-out seeds, run only after the search"),
    trials: int = typer.Option(30, help="Optuna trials (typed knobs)"),
    budget_usd: Optional[float] = typer.Option(None, help="Stop the search once this many dollars are spent (cached answers are free)"),
    budget_calls: Optional[int] = typer.Option(None, help="Stop the search once this many model calls are sent"),
    prune_after: int = typer.Option(2, help="Episodes a trial runs before the pruner may stop it"),
    gepa_episodes: int = typer.Option(12, help="Episodes gepa may run to evolve the free-text parts (0: skip)"),
    reflection: Optional[str] = typer.Option(None, help="gepa's reflection model, a VLM spec (default --vlm)"),
    top_k: int = typer.Option(3, help="Best trials re-scored on the val seeds"),
    space: Optional[Path] = typer.Option(None, help="Search space YAML (default: the shipped recovlm/optimize/space.yaml; with --resume: the copy OUT/space.yaml the run recorded, which a given file must match)"),
    variation: str = typer.Option("mild", help="Scene variation level of the second held-out test (clean: only the clean test)"),
    adaptive: int = typer.Option(0, help="After the held-out test, a prompt per scene among the winner and the K best val trials (K <= --top-k; 0: off); see optimize-adaptive"),
    wording: Optional[str] = typer.Option(None, help="Search in these words: paper (the release's prompts; its tasks only) | recovlm (default: the space's start)"),
    base_url: Optional[str] = typer.Option(None, help="OpenAI-compatible server URL for --vlm openai:MODEL"),
    resume: bool = typer.Option(False, help="Continue the search in OUT (finished trials are not run again)"),
    dry_run: bool = typer.Option(False, help="Print the cost preview and stop; send nothing"),
    seed: int = typer.Option(0, help="Seed of the samplers (Optuna, gepa)"),
    log: Optional[str] = typer.Option(None, "--log", help="Also send each trial's train score to tensorboard (OUT/tensorboard) or wandb; pip install 'recovlm\\[log]'"),
) -> None:
    """Search the visual and text prompt against the simulator; test the result on held-out seeds."""
    _require_optimize_extra()
    from recovlm.optimize.evaluate import parse_seeds
    from recovlm.optimize.run import OptimizeOptions, check_options, preview
    from recovlm.sim.variation import check_level
    from recovlm.vlm.factory import parse_spec

    check_base_url(base_url)
    try:
        for spec in (vlm, reflection or vlm):
            parse_spec(spec)
        opts = OptimizeOptions(
            tasks=_task_weights(tasks), vlm=vlm, out=out, train=parse_seeds(train_seeds, "--train-seeds"),
            val=parse_seeds(val_seeds, "--val-seeds"), test=parse_seeds(test_seeds, "--test-seeds"),
            trials=trials, prune_after=prune_after, budget_usd=budget_usd, budget_calls=budget_calls,
            space=space, resume=resume, base_url=base_url, variation=check_level(variation),
            reflection=reflection, gepa_episodes=gepa_episodes, top_k=top_k, seed=seed,
            adaptive=adaptive, wording=wording)
        search_space = check_options(opts)
    except ValueError as err:
        fail(str(err))
    print_optimize_preview(preview(opts, search_space))
    if dry_run:
        console.print("nothing was sent (dry run)")
        return
    run_search_logged(opts, search_space, open_tracker(log, out, f"optimize {tasks}",
                                                       opts.model_dump(mode="json")))


def run_search_logged(opts, search_space, tracker) -> None:
    """``recovlm optimize``'s search under its folder's lock, each finished trial's train
    score also sent to ``tracker`` (``search/score``, ``search/episodes``; step: the trial)."""
    from recovlm.eval.outdir import OutputDirError, lock_output
    from recovlm.optimize.run import run_optimize
    from recovlm.vlm.base import VLMError

    def trial_done(t) -> None:
        if tracker is not None and t.value is not None:
            tracker.tracker.scalars({"search/score": float(t.value),
                                     "search/episodes": float(t.user_attrs.get("episodes", 0))},
                                    t.number)

    try:
        with lock_output(opts.out):  # one writer: two searches in one folder would mix trials
            result = run_optimize(opts, search_space, on_trial=trial_done,
                                  log=lambda m: console.print(m, markup=False))
    except (ValueError, RuntimeError, VLMError, OutputDirError) as err:
        fail(str(err))
    finally:
        if tracker is not None:
            tracker.close()
    console.print(f"strategy: {result['strategy_file']} (use it as --strategy); report: "
                  f"{result['report']}" + ("  [FIXTURE run: not a result]" if opts.fixture else ""))


@app.command("optimize-adaptive")
def optimize_adaptive_cmd(
    out: Path = typer.Argument(..., help="The folder of a finished `recovlm optimize` run"),
    candidates: Optional[int] = typer.Option(None, help="Val trials the rule picks among, besides the winner (default: all the run scored on the val seeds)"),
    space: Optional[Path] = typer.Option(None, help="Only for a folder made before runs recorded OUT/space.yaml: the space that run was given (else it must match the recorded one)"),
    base_url: Optional[str] = typer.Option(None, help="OpenAI-compatible server URL for the run's openai:MODEL"),
    budget_usd: Optional[float] = typer.Option(None, help="Stop learning the rule once the folder's run has spent this many dollars in all (its test is not cut short)"),
    budget_calls: Optional[int] = typer.Option(None, help="Stop learning the rule once the folder's run has sent this many calls in all"),
) -> None:
    """A prompt per scene on a finished optimize run: learnt on its train and val scenes, tested on its test seeds against the single best."""
    try:
        import optuna  # noqa: F401
    except ImportError as err:
        fail(f"recovlm optimize-adaptive needs the optimize extra ({err.name} is missing): "
             "pip install 'recovlm[optimize]'")
    from recovlm.optimize.adaptive import BudgetExhausted, adaptive_choice
    from recovlm.vlm.base import VLMError

    check_base_url(base_url)
    try:
        rep = adaptive_choice(out, candidates, space, base_url=base_url, budget_calls=budget_calls,
                              budget_usd=budget_usd, log=lambda m: console.print(m, markup=False))
    except (ValueError, RuntimeError, VLMError, BudgetExhausted) as err:
        fail(str(err))
    console.print(f"adaptive: {out / 'adaptive.json'}; beats the single best: "
                  f"{rep['beats_single_best']}; report: {rep['report']}"
                  + ("  [FIXTURE run: not a result]" if rep["fixture"] else ""))


def _task_weights(text: str) -> dict[str, float]:
    """``target-reach,rotation=2`` -> ``{"target-reach": 1.0, "rotation": 2.0}``."""
    out: dict[str, float] = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, _, weight = item.partition("=")
        try:
            out[name.strip()] = float(weight) if weight else 1.0
        except ValueError:
            raise ValueError(f"task weight {item!r}: expected TASK=NUMBER") from None
    if not out:
        raise ValueError("no task given")
    return out


def print_optimize_preview(p: dict) -> None:
    """The cost preview, before anything is sent."""
    console.print("[bold]cost preview[/] (upper bound: every step of every episode; the bench "
                  "dry run's estimate)" + (" [FIXTURE prices]" if p["fixture"] else ""))
    for task, e in p["per_task_episode"].items():
        console.print(f"  {task}: per episode {e['calls']} calls, {e['input_tokens']:,} input "
                      f"and {e['output_tokens']:,} output tokens, {usd_text(e['usd'])} USD")
    console.print(f"  at most {p['episodes']} episodes ({p['search_episodes']} in the search, "
                  f"{p['test_episodes']} on the test seeds"
                  + (f", {p['adaptive_episodes']} for --adaptive" if p.get("adaptive_episodes") else "")
                  + f"): {p['calls']:,} calls, "
                  f"{usd_text(p['usd'])} USD; budget: {usd_text(p['budget_usd']) if p['budget_usd'] else 'none'} USD, "
                  f"{p['budget_calls'] or 'no'} call limit")
