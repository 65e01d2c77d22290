"""What ``recovlm run lego-pick|lego-place`` and ``recovlm tasks`` call (kept out of cli.py).

For the task-level suites ``--episodes`` N is the number of trial seeds per (structure set,
failure type) and ``--seed`` S the first one: trial seeds S .. S+N-1 (default 0 .. 4, the
paper's 5 seeds x 3 structure sets = 15 trials per type); every suite also runs its success
trials.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, NoReturn

from rich.console import Console
from rich.table import Table

from recovlm.skills.failures import SUITE_TITLES
from recovlm.vlm.options import ModelOptions

from .recoverers import (DEFAULT_REPEATS, DEFAULT_REPLAN_ROUNDS, DEFAULT_SAMPLING,  # noqa: F401
                         PAPER_SEEDS, RECOVERERS, UnknownRecovererError, make_judge,
                         make_recoverer)
from .trials import SUITES


def suite_rows() -> list[list[str]]:
    """Rows for the ``recovlm tasks`` table (task, actions, steps, step, metric)."""
    skills = "6 skills (plan)"
    return [*([t, skills, "plan", "task level", "detection, analysis, planning, recovered"]
              for t in SUITES),
            ["lego-build", "6 skills, monitored", "3-brick program", "one injected failure",
             "completed, detected, recovered, false alarms"]]


def _check_counts(policy: str, seeds: int, seed: int, repeats: int, sampling: str | None,
                  fail: Callable[[str], NoReturn]) -> None:
    if seeds < 1:
        fail(f"--episodes (seeds per structure set and failure type) must be positive, got {seeds}")
    if seed < 0:
        fail(f"--seed must be 0 or more for the task-level suites, got {seed}")
    if repeats < 1:
        fail(f"--repeats (samples of each trial's conversation) must be positive, got {repeats}")
    if sampling is not None and policy != "vlm":
        fail(f"--sampling applies to --policy vlm only (the {policy} recoverer samples nothing)")


def run_tasklevel(task: str, *, policy: str, strategy: str | None, model: ModelOptions,
                  episodes: int | None, out: Path, resume: bool, console: Console,
                  fail: Callable[[str], NoReturn], seed: int = 0,
                  replan_rounds: int = DEFAULT_REPLAN_ROUNDS,
                  judge: str | None = None, repeats: int | None = None,
                  sampling: str | None = None, variation: str = "clean") -> dict:
    """``recovlm run lego-pick|lego-place``: check the options, build the recoverer and the
    judge, run the suite with progress, print its D / A / P table. ``fail`` (which raises)
    reports a problem the user can fix as one line."""
    from recovlm.eval.outdir import OutputDirError
    from recovlm.eval.runner import run_identity
    from recovlm.vlm.base import VLMError

    seeds = PAPER_SEEDS if episodes is None else episodes
    repeats = DEFAULT_REPEATS if repeats is None else repeats
    _check_counts(policy, seeds, seed, repeats, sampling, fail)
    try:
        rec = make_recoverer(policy, strategy, model, replan_rounds=replan_rounds,
                             sampling=sampling)
        grader = make_judge(policy, judge, model)
    except (ValueError, VLMError) as err:
        fail(str(err))
    console.print(f"{task}: {SUITE_TITLES[task]}; trial seeds {seed}..{seed + seeds - 1} "
                  f"x 3 structure sets per type"
                  + (f", each sampled {repeats} times" if repeats > 1 else "")
                  + f"; A graded by the {grader.name} judge; variation {variation}")
    identity = run_identity({"task": task, "policy": rec.name, "strategy": rec.strategy,
                             "model": rec.model, **model.endpoint_meta()}, seed,
                            {"replan_rounds": replan_rounds if policy == "vlm" else None,
                             "image_max_side": model.image_max_side, "judge": grader.name,
                             "sampling": sampling,
                             "variation": None if variation == "clean" else variation},
                            kind="task-level")  # repeats may grow
    try:
        summary = _run_with_progress(task, policy, rec, grader, seeds, seed, repeats, out,
                                     resume, identity, console, variation)
    except (FileExistsError, OutputDirError) as err:
        fail(str(err))
    except VLMError as err:  # auth, replay miss: finished trials are kept
        fail(f"{err}\nfinished trials are kept in {out}/episodes.jsonl; fix the cause and "
             "rerun with --resume")
    print_tasklevel(summary, console)
    console.print(f"results in {out}/ (episodes.jsonl, summary.json)")
    return summary


def _run_with_progress(task: str, policy: str, rec: Any, grader: Any, seeds: int, seed: int,
                       repeats: int, out: Path, resume: bool, identity: dict[str, Any],
                       console: Console, variation: str = "clean") -> dict:
    """The suite, with a progress bar on a terminal and plain lines otherwise."""
    from recovlm.eval.progress import progress_for

    from .kind import run_suite

    progress = progress_for(console, f"{task} [{policy}] trials")
    with progress:
        return run_suite(task, rec, seeds=seeds, seed=seed, out=out, resume=resume,
                         on_trial=lambda r: progress.advance(record=r), judge=grader,
                         repeats=repeats, identity=identity, variation=variation,
                         on_start=progress.start)


def print_tasklevel(summary: dict, console: Console) -> None:
    from .suite import format_table

    mode = summary.get("mode") or {}
    t = Table(title=f"{summary['task']} | policy={summary['policy']} "
                    f"variation={summary.get('variation', 'clean')} "
                    f"strategy={summary.get('strategy')} model={summary.get('model')} | "
                    f"judge={summary.get('judge')} sampling={mode.get('sampling')} "
                    f"repeats={summary.get('repeats', 1)} | {summary['episodes']} samples")
    for col in ("failure", "n", "D", "A", "A closed", "P", "P minimal", "P replanned",
                "R", "paper D/A/P"):
        t.add_column(col, min_width=30 if col == "failure" else None)
    for row in format_table(summary):
        t.add_row(*row)
    console.print(t)
    console.print("A: the judge's verdict on the free-text analysis; A closed: the id picked from "
                  "the list of failure types (asked after everything else, on a branch); P: the "
                  "plan rebuilds the reference (the paper's); P minimal: and no irrelevant extra "
                  "Pick/Place/Sweep; P replanned: after verified replanning (up to K rounds); R: the "
                  "plan executed by the simulated arm rebuilds the reference; "
                  "paper: GPT-4o with the optimized prompt, of 15 per type."
                  + (" With repeats, (per-repeat counts)." if summary.get("repeats", 1) > 1
                     else ""))
    m = summary["metrics"]
    console.print(" ".join(f"{k}={v['mean']:.3f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]"
                           for k, v in m.items() if v["n"]))
    if summary.get("repeats", 1) > 1:
        pr = summary.get("per_repeat") or {}
        console.print("over repeats: " + " ".join(
            f"{k}={v['mean']:.3f}±{v['sd']:.3f} [{v['min']:.2f}-{v['max']:.2f}]"
            for k, v in pr.items() if v.get("mean") is not None))


def run_lego_build(*, policy: str, strategy: str | None, model: ModelOptions,
                   episodes: int | None, seed: int, out: Path, resume: bool, rounds: int,
                   sampling: str | None, variation: str, console: Console,
                   fail: Callable[[str], NoReturn]) -> dict:
    """``recovlm run lego-build``: ``episodes`` builds (default 20) from seed ``seed`` on,
    watched by ``policy``'s monitor, up to ``rounds`` recovery rounds per failure."""
    from recovlm.eval.outdir import OutputDirError
    from recovlm.eval.progress import progress_for
    from recovlm.vlm.base import VLMError

    from .build import print_builds
    from .build_kind import run_builds

    n = 20 if episodes is None else episodes
    if n <= 0:
        fail(f"--episodes (builds) must be a positive number, got {n}")
    if rounds < 0:
        fail(f"--replan-rounds (recovery rounds of a build) must be 0 or more, got {rounds}")
    try:
        from .monitor import make_monitor

        monitor = make_monitor(policy, strategy, model, sampling)
    except (ValueError, VLMError) as err:
        fail(str(err))
    console.print(f"lego-build: {n} builds from seed {seed}, monitor {monitor.name}"
                  + (f" ({monitor.model}, {monitor.strategy})" if monitor.model else "")
                  + f", up to {rounds} recovery rounds; variation {variation}")
    progress = progress_for(console, f"lego-build [{policy}] builds")
    try:
        with progress:
            summary = run_builds(list(range(seed, seed + n)), out, rounds=rounds,
                                 monitor=monitor, variation=variation, resume=resume,
                                 on_build=lambda r: progress.advance(), on_start=progress.start)
    except (ValueError, FileExistsError, OutputDirError) as err:
        fail(str(err))
    except VLMError as err:  # auth, outage, replay miss: finished builds are kept
        fail(f"{err}\nfinished builds are kept in {out}/episodes.jsonl; fix the cause and "
             "rerun with --resume")
    print_builds(summary, console)
    console.print(f"results in {out}/ (episodes.jsonl, summary.json, images/)")
    return summary
