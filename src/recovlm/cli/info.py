"""Commands that look without running: ``tasks``, ``fetch-assets``, ``spec``, ``grade``,
``cases`` (the paper's case folders), ``prompts`` (a dry run of the queries).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from recovlm.cli.common import (RETRY_BUDGET_HELP, WORDING_HELP, app, console, fail, model_options,
                                worded)
from recovlm.cli.show import print_summary


@app.command("tasks")
def tasks_cmd() -> None:
    """List the tasks with their protocol (actions, steps, step size, metric)."""
    from recovlm.tasks.registry import get_task_class, task_ids

    table = Table(title="recovlm tasks")
    for col in ("task", "actions", "steps", "step", "metric"):
        table.add_column(col, no_wrap=col == "task", overflow="fold")
    for tid in task_ids():
        cls = get_task_class(tid)
        p = cls.protocol
        table.add_row(tid, ", ".join(p.actions), str(p.max_steps),
                      f"{p.step_size:g} {p.step_unit} x{p.shrink:g}/step", p.metric)
    from recovlm.tasklevel.cli import suite_rows  # the task-level suites lego-pick, lego-place

    for row in suite_rows():
        table.add_row(*row)
    console.print(table)


@app.command("fetch-assets")
def fetch_assets_cmd(wheel: Optional[Path] = typer.Option(None, help="A local robosuite wheel"),
                     force: bool = typer.Option(False, help="Extract again even if present")) -> None:
    """Extract the Kinova Gen3 and Robotiq 2F-85 models from the robosuite wheel into the cache."""
    from recovlm.assets import AssetsMissingError, fetch_assets

    try:
        path = fetch_assets(wheel, force=force)
    except AssetsMissingError as err:
        fail(str(err))
    console.print(f"robot assets ready in {path}")


@app.command("spec")
def spec_cmd(
    task: str = typer.Argument(..., help="A task id, or a task spec YAML file to check"),
) -> None:
    """Print a task's spec as YAML (actions and their image directions, cameras, protocol,
    prompt facts): the starting point of a real setup's own task file."""
    from recovlm.robot.cli import resolve_spec
    from recovlm.spec import SpecError, dump_spec
    from recovlm.tasks.registry import UnknownTaskError

    try:
        spec = resolve_spec(task)
    except (SpecError, UnknownTaskError) as err:
        fail(str(err))
    print(dump_spec(spec), end="")


@app.command("grade")
def grade_cmd(
    run: Path = typer.Argument(..., help="A run folder (recovlm run ... --robot URL) whose episodes lack their metric"),
    metric: Optional[str] = typer.Option(None, help="Metric to ask for (default: the task's, e.g. success)"),
    regrade: bool = typer.Option(False, help="Ask again for episodes that already have it"),
) -> None:
    """Enter each episode's metric by hand (one question per episode), e.g. grasp success on a real arm."""
    from recovlm.eval.records import EpisodeLogError
    from recovlm.robot.metrics import GradeError, grade_run

    try:
        summary = grade_run(run, ask=lambda q: typer.prompt(q), say=console.print,
                            metric=metric, regrade=regrade)
    except (GradeError, EpisodeLogError) as err:
        fail(str(err))
    print_summary(summary)


def check_case_options(wording: str, repeats: int, max_turns: int) -> None:
    if wording != "paper":
        fail(f"--wording {wording}: a photo case is its own conversation, the words of its "
             "query.json (the release's, --wording paper); recovlm's task-level words ask the "
             "simulated trials: recovlm run lego-pick --policy vlm --wording recovlm")
    if repeats < 1:
        fail(f"--repeats (samples of each case's conversation) must be positive, got {repeats}")
    if max_turns < 1:
        fail(f"--max-turns must be at least 1, got {max_turns}")


@app.command("cases")
def cases_cmd(
    dirs: list[Path] = typer.Argument(..., help="Case folders (or folders of case folders) in the paper's release format"),
    vlm: str = typer.Option(..., help="VLM spec BACKEND:MODEL, e.g. openai:gpt-4o"),
    base_url: Optional[str] = typer.Option(None, "--base-url", help="OpenAI-compatible server URL"),
    out: Path = typer.Option(Path("runs/cases"), help="Output directory"),
    cache: Optional[Path] = typer.Option(None, help="Response cache (SQLite file)"),
    cache_mode: str = typer.Option("use", "--cache-mode", help="use | refresh | replay"),
    image_max_side: Optional[int] = typer.Option(None, help="Longest image side sent to the model, pixels (0 keeps the size; default 768)"),
    timeout: Optional[float] = typer.Option(None, help="Seconds per model request (default 120 for API models); retries stop within the --retry-budget"),
    retry_budget: Optional[float] = typer.Option(None, help=RETRY_BUDGET_HELP),
    structure_set: str = typer.Option("single", help="Stand-in structure for grading plans"),
    keep_colors: bool = typer.Option(False, help="Grade plans with the colours they name"),
    skip_missing_images: bool = typer.Option(False, help="Send a turn without an image that is missing"),
    grade: bool = typer.Option(True, help="Ask the model to summarize, then grade D/A/P"),
    judge: Optional[str] = typer.Option(None, help="Who grades the free-text analysis (A): BACKEND:MODEL or 'rule' (offline keywords); default the --vlm model"),
    repeats: int = typer.Option(5, help="Samples of each case's conversation (the release's default: 5; its 3 cases x 5 are the paper's 15 per type)"),
    sampling: str = typer.Option("release", help="release (as the paper's code: no temperature sent, so the provider's default, 1 for OpenAI; max_tokens 512) | greedy (temperature 0)"),
    max_turns: int = typer.Option(50, help="Most turns a case may have (each turn resends the whole conversation); longer cases are refused"),
    resume: bool = typer.Option(False, help="Keep the cases in OUT whose answers are finished; run the others"),
    closed_set: bool = typer.Option(False, "--closed-set", help="Also ask for the failure id from the list (A closed set), on a branch of each conversation; not the paper's, and it resends every photo"),
    wording: str = typer.Option("paper", help="paper: each case's own conversation (its query.json, the release's words); the only wording a photo case has"),
) -> None:
    """Run task-level cases in the paper's folder format (query.json + images) with a VLM."""
    from recovlm.cases.runner import run_cases
    from recovlm.eval.outdir import OutputDirError
    from recovlm.tasklevel.judge import VLMJudge, make_judge
    from recovlm.tasklevel.vlm_recoverer import sampling_params
    from recovlm.vlm.base import AuthenticationError, VLMError

    check_case_options(wording, repeats, max_turns)
    model = model_options(spec=vlm, base_url=base_url, cache=cache, cache_mode=cache_mode,
                          timeout=timeout, image_max_side=image_max_side,
                          retry_budget=retry_budget)
    try:
        params = sampling_params(sampling)
        model = model.model_copy(update={"cache": model.store()})  # one store, two clients
        client = model.client()
        grader = VLMJudge(client) if judge is None else make_judge(judge, model=model)
    except (ValueError, VLMError) as err:
        fail(str(err))
    try:
        report = run_cases(list(dirs), client, out, grade=grade, structure_set=structure_set,
                           ignore_colors=not keep_colors,
                           missing_images="skip" if skip_missing_images else "error",
                           params=params, judge=grader, repeats=repeats,
                           max_turns=max_turns, resume=resume, closed_set=closed_set)
    except AuthenticationError as err:
        fail(str(err))
    except VLMError as err:  # an outage: finished cases are kept
        fail(f"{err}\nfinished cases are kept in {out}/; fix the cause and rerun with --resume",
             code=1)
    except (ValueError, FileNotFoundError, OutputDirError) as err:
        fail(str(err))
    console.print(report.to_markdown())
    console.print(f"answers in {out}/ (per case answers.json, cases.jsonl, summary.json)")
    if report.records and all(rec.error for rec in report.records):
        raise typer.Exit(1)


@app.command("prompts")
def prompts_cmd(
    task: str = typer.Argument(..., help="Task id (see `recovlm tasks`)"),
    strategy: str = typer.Option("full", help="Prompt strategy: original | relative | decomposed | full, or e.g. relative+axes"),
    wording: Optional[str] = typer.Option(None, help=WORDING_HELP),
    seed: int = typer.Option(0, help="Run seed, as for `recovlm run` (its first episode's scene)"),
    out: Path = typer.Option(Path("runs/prompts"), help="Output directory"),
    variation: str = typer.Option("clean", help="Scene variation level: clean | mild | hard"),
) -> None:
    """Dry run: write what the first step would send (texts, schemas, images); no model is called."""
    from recovlm.prompting.dryrun import write_dry_run
    from recovlm.tasks.registry import UnknownTaskError

    strategy = worded(strategy, wording)
    try:
        files = write_dry_run(task, strategy, seed, out, variation=variation)
    except (UnknownTaskError, ValueError) as err:
        fail(str(err))
    except OSError as err:
        fail(f"cannot write to {out}: {err.strerror or err}")
    queries = sum(1 for f in files if f.suffix == ".txt")
    console.print(f"{queries} queries of the first step written to {out}/ (index.json, .txt, .json, .png)")
