"""The ``recovlm`` command line: list tasks, run episodes and task-level suites, run the
paper's release-format cases, dry-run prompts, run sweeps, write reports, fetch the robot
assets.

Each command is a thin layer over the library: parse options, build the task and the policy,
call the runner, print a table. Errors a user can fix are printed as one clear line with a
non-zero exit code, never as a traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, NoReturn, Optional

import typer
from rich.console import Console
from rich.table import Table

if TYPE_CHECKING:
    from recovlm.eval.runner import MotionRun

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Robot failure detection and recovery with vision-language models.")
console = Console()
err_console = Console(stderr=True, soft_wrap=True)  # errors stay greppable, one line


#: the most episodes (or trial seeds) one command accepts: a typo like --episodes 10000000
#: is refused at once instead of planning a run that never ends
MAX_EPISODES = 100_000


def fail(message: str, code: int = 2) -> NoReturn:
    from rich.markup import escape  # a message with [values] must print them, not eat them

    err_console.print(f"[bold red]error:[/] {escape(str(message))}")
    raise typer.Exit(code)


def check_counts(episodes: Optional[int], seed: int) -> None:
    """``--episodes`` and ``--seed`` of run: one clear line for values that cannot work."""
    if seed < 0:
        fail(f"--seed must be 0 or more, got {seed}")
    if episodes is not None and episodes > MAX_EPISODES:
        fail(f"--episodes must be at most {MAX_EPISODES}, got {episodes}")


def check_base_url(url: Optional[str], option: str = "--base-url") -> None:
    from recovlm.vlm.urls import URLError, check_url

    if url is not None:
        try:
            check_url(url, option)
        except URLError as err:
            fail(str(err))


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


WORDING_HELP = ("Whose words ask the model: recovlm (default: sizes, the step, what each "
                "action does, an 'aligned' option; JSON answers) | paper (the paper's code "
                "release's prompts and answer parsing, two directions per axis)")


def worded(strategy: Optional[str], wording: Optional[str], default: str = "full",
           policy: str = "vlm") -> Optional[str]:
    """``strategy`` asked in ``wording`` (``full`` -> ``full+wording=paper``); one line for a
    bad value, or for a policy that is not asked in words."""
    from recovlm.prompting.strategy import with_wording

    if wording is None:
        return strategy
    if policy != "vlm":
        fail(f"--wording is how a model is asked: it needs --policy vlm, not {policy}")
    try:
        return with_wording(strategy or default, wording)
    except ValueError as err:
        fail(str(err))


RETRY_BUDGET_HELP = ("Seconds one model/OpenVLA request may spend retrying transient errors "
                     "(429, 5xx, timeouts) before the run stops as an outage (default 300)")


@app.command("run")
def run_cmd(
    task: str = typer.Argument(..., help="Task id (see `recovlm tasks`)"),
    policy: str = typer.Option("reference", help="reference | vlm | openvla"),
    strategy: Optional[str] = typer.Option(None, help="Prompt strategy: original | relative | decomposed | full"),
    wording: Optional[str] = typer.Option(None, help=WORDING_HELP),
    vlm: Optional[str] = typer.Option(None, help="VLM spec BACKEND:MODEL, e.g. openai:gpt-4o"),
    episodes: Optional[int] = typer.Option(None, help="Number of episodes (default 10); lego-pick/lego-place: trial seeds per structure set and failure type (default 5, the paper's)"),
    seed: int = typer.Option(0, help="Run seed; episode seeds derive from it"),
    out: Path = typer.Option(Path("runs/latest"), help="Output directory"),
    resume: bool = typer.Option(False, help="Continue a run in OUT, skipping finished episodes"),
    accept_provenance: bool = typer.Option(False, help="With --resume: add to a folder whose episodes another setup made (other MuJoCo, renderer, recovlm...; see run.json's provenance)"),
    frames: bool = typer.Option(True, help="Save every step's camera images as JPEG files"),
    base_url: Optional[str] = typer.Option(None, help="OpenAI-compatible server URL for --vlm openai:MODEL (vLLM, Ollama...)"),
    cache: Optional[Path] = typer.Option(None, help="VLM response cache file (SQLite)"),
    cache_mode: str = typer.Option("use", help="Cache mode: use | refresh | replay (replay never calls the model)"),
    openvla_url: Optional[str] = typer.Option(None, help="OpenVLA server URL for --policy openvla (deploy.py)"),
    unnorm_key: Optional[str] = typer.Option(None, help="OpenVLA action un-normalization key (default bridge_orig)"),
    image_max_side: Optional[int] = typer.Option(None, help="Longest image side sent to the model, pixels (0 keeps the size; default 768)"),
    timeout: Optional[float] = typer.Option(None, help="Seconds per model/OpenVLA request (default 120 for API models, 60 for OpenVLA); retries stop within the --retry-budget"),
    retry_budget: Optional[float] = typer.Option(None, help=RETRY_BUDGET_HELP),
    replan_rounds: int = typer.Option(2, help="lego-pick/lego-place with --policy vlm: verified replanning rounds (0 disables); lego-build: recovery rounds per failure"),
    judge: Optional[str] = typer.Option(None, help="lego-pick/lego-place: who grades the free-text analysis (A): BACKEND:MODEL, or 'rule' (offline keyword judge); default the --vlm model, 'rule' for the reference"),
    repeats: Optional[int] = typer.Option(None, help="lego-pick/lego-place: samples of each trial's conversation (default 1); rates are over all samples, with the spread over repeats"),
    sampling: Optional[str] = typer.Option(None, help="lego-pick/lego-place with --policy vlm: release (default, as the paper's code: no temperature sent, so the provider's default, 1 for OpenAI; max_tokens 512) | greedy (temperature 0)"),
    robot: Optional[str] = typer.Option(None, help="Run on the robot served at this URL (`recovlm robot-server`); TASK may then be a task spec YAML file"),
    confirm_episodes: bool = typer.Option(False, help="With --robot: wait for Enter before each episode (the operator sets the scene)"),
    variation: str = typer.Option("clean", help="Scene variation level: clean (the paper's scenes, default) | mild | hard (light, camera, textures, distractors, sensor; seeded from each episode's seed)"),
    log: Optional[str] = typer.Option(None, "--log", help="Motion tasks: also send every episode's metrics to tensorboard (OUT/tensorboard) or wandb (WANDB_MODE=offline keeps it on disk); pip install 'recovlm\\[log]'"),
) -> None:
    """Run episodes of a task with a policy; write episodes.jsonl, summary.json and frames."""
    from recovlm.eval.outdir import accept_provenance_changes
    from recovlm.tasklevel.trials import SUITES

    accept_provenance_changes(accept_provenance)
    variation = check_variation(variation)
    model = model_options(spec=vlm, base_url=base_url, cache=cache, cache_mode=cache_mode,
                          timeout=timeout, image_max_side=image_max_side, retry_budget=retry_budget)
    check_base_url(openvla_url, "--openvla-url")
    on_robot = check_robot_run(task, robot, variation)
    check_suite_flags(task, judge=judge, repeats=repeats, sampling=sampling, seed=seed,
                      episodes=episodes, log=log)
    strategy = worded(strategy, wording, "decomposed" if task in SUITES else "full", policy)
    if task == "lego-build" and not on_robot:  # monitored builds: recovlm.tasklevel.build
        from recovlm.tasklevel.cli import run_lego_build

        run_lego_build(policy=policy, strategy=strategy, model=model, episodes=episodes,
                       seed=seed, out=out, resume=resume, rounds=replan_rounds,
                       sampling=sampling, variation=variation, console=console, fail=fail)
    elif task in SUITES and not on_robot:  # task-level suites: recovlm.tasklevel
        from recovlm.tasklevel.cli import run_tasklevel

        run_tasklevel(task, policy=policy, strategy=strategy, model=model, episodes=episodes,
                      out=out, resume=resume, console=console, fail=fail, seed=seed,
                      replan_rounds=replan_rounds, judge=judge, repeats=repeats,
                      sampling=sampling, variation=variation)
    else:
        run_motion(task, policy, strategy, model, episodes=10 if episodes is None else episodes,
                   seed=seed, out=out, resume=resume, frames=frames, openvla_url=openvla_url,
                   unnorm_key=unnorm_key, variation=variation, robot=robot,
                   confirm=confirm_episodes, log=log)


def check_suite_flags(task: str, *, seed: int = 0, episodes: Optional[int] = None,
                      log: Optional[str] = None, **flags) -> None:
    """``--judge``, ``--repeats`` and ``--sampling`` belong to the task-level suites
    (``--sampling`` to lego-build's VLM monitor too): given to another task, one line; ``--log``
    to the motion tasks (``bench --log`` takes every kind). The counts (``--episodes``,
    ``--seed``) are checked too."""
    check_counts(episodes, seed)
    from recovlm.tasklevel.trials import SUITES

    if log is not None and (task in SUITES or task == "lego-build"):
        fail(f"--log on run applies to the motion tasks; for {task} use a sweep: "
             f"recovlm bench CONFIG --log {log}")
    if task in SUITES:
        return
    for name, value in flags.items():
        if value is not None and not (task == "lego-build" and name == "sampling"):
            fail(f"--{name} applies to the task-level suites (lego-pick, lego-place), not {task}")


def check_variation(level: str) -> str:
    from recovlm.sim.variation import check_level

    try:
        return check_level(level)
    except ValueError as err:
        fail(f"--variation: {err}")


def model_options(**fields):
    """The model flags as one checked :class:`~recovlm.vlm.options.ModelOptions`: a bad value
    is one line here, before any task, client or robot is built."""
    from recovlm.vlm.options import ModelOptions

    try:
        return ModelOptions.build(**fields)
    except ValueError as err:
        fail(str(err))


def check_robot_run(task: str, robot: Optional[str], variation: str) -> bool:
    """Whether ``recovlm run`` is on a robot (``--robot``, or a task spec file), checked: a
    spec file needs ``--robot``; the scene is the robot's."""
    from recovlm.spec import is_spec_path

    if robot is None and not is_spec_path(task):
        return False
    if robot is None:
        fail(f"{task} is a task spec file: it runs on a robot; pass --robot URL (try the "
             "simulator: recovlm robot-server --sim target-reach)")
    if variation != "clean":
        fail("--variation varies the simulated scene; with --robot the scene is the robot "
             "server's (a real camera varies by itself)")
    check_base_url(robot, "--robot")
    return True


def run_motion(task: str, policy: str, strategy: Optional[str], model, *, episodes: int,
               seed: int, out: Path, resume: bool, frames: bool, openvla_url: Optional[str],
               unnorm_key: Optional[str], variation: str = "clean",
               robot: Optional[str] = None, confirm: bool = False,
               log: Optional[str] = None) -> None:
    """``recovlm run`` for a motion task: build the policy and the episode source (the
    simulated task, or the robot at ``robot``), run the episodes with progress (and the
    ``log`` tracker), print the summary."""
    if episodes <= 0:
        fail(f"--episodes must be a positive number, got {episodes}")
    options = {"strategy": strategy, "openvla_url": openvla_url, "unnorm_key": unnorm_key}
    if robot is None:
        run = open_sim_run(task, policy, model, options, seed, variation)
    else:
        from recovlm.robot.cli import open_robot_run

        run = open_robot_run(task, robot, policy, model, options, seed, confirm, fail)
    tracker = open_tracker(log, out, f"{task} {policy}", run.identity)
    run_motion_episodes(run, episodes, seed, out, resume, frames, tracker)


def open_sim_run(task: str, policy: str, model, options: dict, seed: int,
                 variation: str) -> MotionRun:
    """The policy and the simulated task of ``recovlm run TASK``; a bad option is one line."""
    from recovlm.eval.runner import MotionRun, run_identity
    from recovlm.policies.factory import UnknownPolicyError, make_policy
    from recovlm.tasks.registry import UnknownTaskError, make_task
    from recovlm.vlm.base import VLMError

    try:
        pol = make_policy(policy, model=model, task=task, **options)
        env = make_task(task, key_visual_elements=pol.visual_elements, variation=variation)
        env.set_element_style(getattr(pol, "element_style", None))
    except (UnknownTaskError, UnknownPolicyError, ValueError, VLMError) as err:
        fail(str(err))
    meta = {"task": task, "policy": policy,
            "strategy": getattr(pol, "strategy", options["strategy"]), "model": model.spec,
            "variation": variation, **model.endpoint_meta()}
    unnorm_key = options["unnorm_key"] if policy == "openvla" else None
    identity = run_identity(meta, seed, {"image_max_side": model.image_max_side,
                                         "unnorm_key": unnorm_key,
                                         # clean: no entry, so runs made before levels resume
                                         "variation": None if variation == "clean" else variation},
                            strategy=getattr(pol, "spec", None))
    return MotionRun(env, pol, meta, identity, f"{task} [{policy}] episodes")


def run_motion_episodes(run: MotionRun, episodes: int, seed: int, out: Path, resume: bool,
                        frames: bool, tracker=None) -> None:
    """The episodes of ``run`` with progress (plain lines off a terminal), then the summary;
    an outage keeps the finished episodes and says how to resume."""
    from recovlm.eval.progress import progress_for
    from recovlm.eval.motion_kind import run_episodes
    from recovlm.eval.runner import OutputDirError
    from recovlm.robot.base import RobotError
    from recovlm.vlm.base import VLMError

    progress = progress_for(console, run.label)

    def landed(record: dict) -> None:
        progress.advance(record=record)
        if tracker is not None:
            tracker.episode(run.meta.get("task") or "run", record)

    if run.operator_prompt:  # asked with the live bar paused, so it shows and waits
        run.env.before_episode = lambda s: progress.ask(run.operator_prompt.format(seed=s))
    try:
        with progress:
            summary = run_episodes(run.env, run.policy, episodes, seed, out, run.meta,
                                   resume=resume, save_frames=frames,
                                   on_episode=lambda r: landed(r),
                                   identity=run.identity, on_start=progress.start)
        if tracker is not None:
            tracker.summary(run.meta.get("task") or "run", summary)
    except OutputDirError as err:
        fail(str(err))
    except (VLMError, RobotError) as err:  # fatal for the run (auth, replay miss, robot gone)
        fail(f"{err}\nfinished episodes are kept in {out}/episodes.jsonl; fix the cause and "
             "rerun with --resume", code=run.outage_code)
    finally:
        run.env.close()
        if tracker is not None:
            tracker.close()
    print_summary(summary)
    console.print(f"results in {out}/ (episodes.jsonl, summary.json, frames/)")


@app.command("robot-server")
def robot_server_cmd(
    sim: Optional[str] = typer.Option(None, help="Serve the simulator of this task (e.g. target-reach)"),
    kinova: Optional[Path] = typer.Option(None, help="Serve a Kinova Gen3: a YAML config (address, cameras, home pose; see docs/real-robot.md)"),
    host: str = typer.Option("127.0.0.1", help="Address to listen on"),
    port: int = typer.Option(8765, help="Port (0 picks a free one)"),
    workspace: Optional[str] = typer.Option(None, help="Box the tool may not leave: xmin,ymin,zmin,xmax,ymax,zmax (metres, base frame); the simulator's own by default, required for a real arm"),
    max_translation_m: float = typer.Option(0.10, help="Refuse any single move longer than this (metres)"),
    max_yaw_deg: float = typer.Option(30.0, help="Refuse any single turn larger than this (degrees)"),
    image_format: Optional[str] = typer.Option(None, help="jpeg | png (default: png for the simulator, lossless; jpeg for cameras)"),
    elements: Optional[str] = typer.Option(None, help="Real robot: the key visual elements in the scene, comma-separated (e.g. gripper_tape,target_marker)"),
) -> None:
    """Serve a robot over HTTP for `recovlm run TASK --robot URL` (POST /stop halts it)."""
    from recovlm.robot.cli import serve

    serve(sim, kinova, host, port, workspace, max_translation_m, max_yaw_deg, image_format,
          elements, echo=lambda line: print(line, flush=True),
          fail=fail)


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


@app.command("bench")
def bench_cmd(
    config: str = typer.Argument(..., help="Sweep config: a YAML path or a shipped name (smoke, paper)"),
    out: Path = typer.Option(Path("runs/bench"), help="Output directory (one folder per run cell)"),
    workers: int = typer.Option(1, help="Simulation worker processes (with --executor ray: simulator actors, default one per CPU of the cluster)"),
    max_concurrency: int = typer.Option(8, help="Model calls in flight at once (VLM cells)"),
    rpm: Optional[float] = typer.Option(None, help="Request limit per minute, all workers together"),
    tpm: Optional[float] = typer.Option(None, help="Token limit per minute, all workers together"),
    resume: bool = typer.Option(False, help="Continue a sweep in OUT, skipping finished episodes"),
    accept_provenance: bool = typer.Option(False, help="With --resume: add to a folder whose episodes another setup made (other MuJoCo, renderer, recovlm...; see run.json's provenance)"),
    dry_run: bool = typer.Option(False, help="Print queries, images, tokens and cost; send nothing"),
    tasks: Optional[str] = typer.Option(None, help="Only these tasks (comma-separated)"),
    policies: Optional[str] = typer.Option(
        None, help="Only these policies (comma-separated); a model spec (e.g. literal:) also "
                   "selects the cells of that model"),
    frames: Optional[bool] = typer.Option(None, help="Save frames (default: the config's save_frames)"),
    wording: Optional[str] = typer.Option(None, help="Ask every model cell in these words only: paper | recovlm (default: each group's wording)"),
    judge: Optional[str] = typer.Option(None, help="Task-level model cells: who grades A (BACKEND:MODEL or 'rule') where a group names no judge; without it each model grades itself (marked self-judged)"),
    base_url: Optional[str] = typer.Option(None, help="OpenAI-compatible server URL for the model cells"),
    cache: Optional[Path] = typer.Option(None, help="VLM response cache file (SQLite)"),
    cache_mode: Optional[str] = typer.Option(None, help="use | refresh | replay"),
    openvla_url: Optional[str] = typer.Option(None, help="OpenVLA server URL for openvla cells"),
    timeout: Optional[float] = typer.Option(None, help="Seconds per model/OpenVLA request (model and openvla cells)"),
    retry_budget: Optional[float] = typer.Option(None, help=RETRY_BUDGET_HELP),
    executor: Optional[str] = typer.Option(None, help="Where episodes run: local (worker processes here) | ray (a Ray cluster; pip install 'recovlm\\[ray]'); default: the config's executor, else local"),
    address: Optional[str] = typer.Option(None, help="With --executor ray: the cluster (auto, ray://host:10001); default: the config's address, else a Ray started here"),
    episodes: Optional[int] = typer.Option(None, help="Episodes per cell in every group (task-level cells: trial seeds per structure set and failure type)"),
    seed: Optional[int] = typer.Option(None, help="The run seed of every group (a group's own seeds list is dropped)"),
    seeds: Optional[str] = typer.Option(None, help="Several run seeds for every group, comma-separated (one cell per seed)"),
    strategies: Optional[str] = typer.Option(None, help="The prompt strategies of every model group, comma-separated (e.g. decomposed,full+wording=paper)"),
    models: Optional[str] = typer.Option(None, help="The models of every model group, comma-separated BACKEND:MODEL specs"),
    variation: Optional[str] = typer.Option(None, help="The scene variation levels of every group, comma-separated: clean | mild | hard"),
    log: Optional[str] = typer.Option(None, "--log", help="Also send every episode's metrics to tensorboard (OUT/tensorboard) or wandb (WANDB_MODE=offline keeps it on disk); pip install 'recovlm\\[log]'"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print only where the results are"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Print the full tables (they are always written to OUT/tables.md)"),
) -> None:
    """Run a sweep (tasks x policies x strategies x models x seeds) from a config; write tables."""
    from recovlm.eval.outdir import accept_provenance_changes

    accept_provenance_changes(accept_provenance)
    check_bench_counts(workers, max_concurrency, rpm, tpm, quiet, verbose)
    overrides = dict(episodes=episodes, seed=seed, seeds=_ints(seeds, "--seeds"),
                     **{k: _split(v) for k, v in (("strategies", strategies), ("models", models),
                                                  ("variation", variation))})
    plan = load_bench_plan(config, tasks, policies, base_url, openvla_url, wording, judge, overrides)
    # the command line's transport, the config's cache filling in where it says none
    transport = model_options(base_url=base_url, cache=cache or plan.config.cache,
                              cache_mode=cache_mode or plan.config.cache_mode, timeout=timeout,
                              retry_budget=retry_budget)
    executor = check_executor(executor or plan.config.executor, address or plan.config.address)
    if not announce_plan(plan, dry_run):
        return
    check_cache(transport.cache, transport.cache_mode, plan)
    from recovlm.eval.options import BenchOptions

    opts = BenchOptions(workers=workers, max_concurrency=max_concurrency, rpm=rpm, tpm=tpm,
                        resume=resume, save_frames=frames, model=transport,
                        openvla_url=openvla_url, executor=executor, address=address)
    tracker = open_tracker(log, out, plan.config.name, {"config": str(plan.source), **opts.as_json()})
    print_sweep_result(run_sweep(plan, out, opts, tracker), out, "quiet" if quiet else
                       "verbose" if verbose else "summary")


def check_bench_counts(workers: int, max_concurrency: int, rpm: Optional[float],
                       tpm: Optional[float], quiet: bool, verbose: bool) -> None:
    if workers < 1 or max_concurrency < 1:
        fail("--workers and --max-concurrency must be at least 1")
    if (rpm is not None and rpm <= 0) or (tpm is not None and tpm <= 0):
        fail("--rpm and --tpm must be positive")
    if quiet and verbose:
        fail("--quiet and --verbose: give one")


def announce_plan(plan, dry_run: bool) -> bool:
    """Say what the plan merged and skipped; with ``dry_run`` print what it would send. True
    when the sweep is to run (a plan with nothing runnable is one line)."""
    for line in plan.merged:
        console.print(f"[yellow]merged[/] {line}")
    for c in plan.skipped:
        console.print(f"[yellow]skip[/] {c.key}: {c.skip}")
    if dry_run:
        print_dry_run(plan)
        return False
    if not plan.runnable:
        fail(f"{plan.source}: no runnable cell (all {len(plan.cells)} skipped)")
    return True


def cell_headline(key: str, summary: dict) -> str:
    """One line for a cell: its task's headline metric (the task-level suites: D, A, P) with
    its 95% interval and n."""
    from recovlm.eval.compare import task_metrics

    metrics = summary.get("metrics") or {}
    # a task this checkout lacks, a lego-build: its first metric
    names = task_metrics(summary.get("task", "")) or list(metrics)[:1]
    parts = []
    for name in names:
        m = metrics.get(name) or {}
        if m.get("mean") is None:
            continue
        lo, hi = (m.get("ci95") or [None, None])[:2]
        ci = f" [{lo:.3g}, {hi:.3g}]" if lo is not None and hi is not None else ""
        parts.append(f"{name} {m['mean']:.3g}{ci}")
    n = summary.get("episodes")
    return f"{key}: {', '.join(parts) or 'no metric'}" + (f" (n={n})" if n is not None else "")


def print_sweep_result(result, out: Path, detail: str = "summary") -> None:
    """What a sweep did: ``verbose`` prints its tables, ``summary`` (the default) one line per
    cell run, ``quiet`` neither; then its failed episodes or cells, and where everything is. A
    sweep with failures exits 1 (resume runs only what failed)."""
    from rich.markup import escape

    if detail == "verbose":
        console.print((Path(out) / "tables.md").read_text(encoding="utf-8"), markup=False)
    elif detail == "summary":
        for key, summary in sorted(result.cells.items()):
            console.print(cell_headline(key, summary), markup=False)
    for key, msg in result.errors.items():
        console.print(f"[red]error[/] {escape(key)}: {escape(msg)}")
    console.print(f"{result.ran_text()} run in {result.wall_s:.1f} s; "
                  f"results in {out}/ (tables.md, table_*.csv, one folder per cell); "
                  f"`recovlm report {out}` for the report")
    if result.errors:
        fail(f"{len(result.errors)} episodes or cells failed (listed above) and were not recorded; "
             "fix the cause and rerun with --resume", code=1)


def _split(text: Optional[str]) -> Optional[list[str]]:
    return [t.strip() for t in text.split(",") if t.strip()] if text else None


def _ints(text: Optional[str], flag: str) -> Optional[list[int]]:
    """A comma-separated list of whole numbers, or one line saying what is wrong."""
    items = _split(text)
    if items is None:
        return None
    try:
        return [int(t) for t in items]
    except ValueError:
        fail(f"{flag} takes whole numbers separated by commas (e.g. 0,1,2), not {text!r}")


def load_bench_plan(config: str, tasks: Optional[str], policies: Optional[str],
                    base_url: Optional[str], openvla_url: Optional[str],
                    wording: Optional[str] = None, judge: Optional[str] = None,
                    overrides: Optional[dict] = None):
    """The sweep's plan (with the command line's ``overrides`` of its groups), its URLs
    checked; a bad config, override or URL is one line."""
    from recovlm.eval.config import ConfigError, load_plan
    from recovlm.vlm.urls import URLError, check_url

    try:
        plan = load_plan(config, _split(tasks), _split(policies), wording, judge, overrides)
        for url, name in ((base_url, "--base-url"), (openvla_url, "--openvla-url"),
                          (plan.config.base_url, "base_url in the config")):
            if url is not None:
                check_url(url, name)
    except (ConfigError, URLError) as err:
        fail(str(err))
    return plan


def check_executor(name: Optional[str], address: Optional[str]) -> str:
    """The executor's name, checked: ``ray`` needs Ray installed (one line saying how)."""
    from recovlm.eval.executors import EXECUTORS

    name = name or "local"
    if name not in EXECUTORS:
        fail(f"--executor must be one of {', '.join(EXECUTORS)}; got {name!r}")
    if address and name != "ray":
        fail("--address names a Ray cluster: it needs --executor ray")
    if name == "ray":
        from recovlm.eval.executors.ray import RayUnavailableError, import_ray

        try:
            import_ray()
        except RayUnavailableError as err:
            fail(str(err))
    return name


def check_cache(cache_file, cache_mode: Optional[str], plan) -> None:
    """Open the response cache once, here, when a model cell will use it: a cache that
    cannot be read is one line before anything runs."""
    if not cache_file or not any(c.model for c in plan.runnable):
        return
    from recovlm.vlm.base import VLMError
    from recovlm.vlm.cache import ResponseCache

    try:
        ResponseCache(cache_file, cache_mode or "use").close()
    except (VLMError, ValueError) as err:
        fail(str(err))


def open_tracker(kind: Optional[str], out: Path, name: str, config: dict):
    """The ``--log`` tracker (None without one); a missing package or a refused run is one
    line."""
    from recovlm.eval.tracking import make_tracker

    try:
        return make_tracker(kind, Path(out), name, config)
    except ValueError as err:
        fail(str(err))


def run_sweep(plan, out: Path, opts, tracker=None):
    """Run the sweep with progress (a bar on a terminal, plain lines otherwise), each landed
    episode and finished cell also sent to ``tracker``."""
    from recovlm.eval.bench import run_bench
    from recovlm.eval.outdir import OutputDirError
    from recovlm.eval.progress import progress_for

    progress = progress_for(console, "bench")
    left: dict[str, int] = {}

    def landed(key: str, record: dict) -> None:
        progress.advance(key, record)
        if tracker is not None:
            tracker.episode(key, record)

    try:
        with progress:
            result = run_bench(plan, Path(out), opts, on_cells=left.update,
                               on_start=lambda total, already: progress.start(total, already, left),
                               on_episode=landed)
        if tracker is not None:
            for key, summary in result.cells.items():
                tracker.summary(key, summary)
        return result
    except OutputDirError as err:
        fail(str(err))
    except RuntimeError as err:  # an executor that cannot run (no cluster, no free CPU)
        from recovlm.eval.executors.ray import RayUnavailableError

        if not isinstance(err, RayUnavailableError):
            raise
        fail(str(err))
    finally:
        if tracker is not None:
            tracker.close()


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
                      f"and {e['output_tokens']:,} output tokens, {_usd(e['usd'])} USD")
    console.print(f"  at most {p['episodes']} episodes ({p['search_episodes']} in the search, "
                  f"{p['test_episodes']} on the test seeds"
                  + (f", {p['adaptive_episodes']} for --adaptive" if p.get("adaptive_episodes") else "")
                  + f"): {p['calls']:,} calls, "
                  f"{_usd(p['usd'])} USD; budget: {_usd(p['budget_usd']) if p['budget_usd'] else 'none'} USD, "
                  f"{p['budget_calls'] or 'no'} call limit")


@app.command("compare")
def compare_cmd(
    runs: list[Path] = typer.Argument(..., help="Run folders: sweeps (recovlm bench --out) or single runs (recovlm run --out); the first one's first row is the baseline of the paired differences"),
    out: Path = typer.Option(Path("runs/compare"), help="Where leaderboard.md, .html and .csv go"),
) -> None:
    """A leaderboard of the models and strategies in RUNS: each task's metric with its CI,
    costs per episode and per success, paired differences on shared seeds, the paper's rows."""
    from recovlm.eval.compare import build, markdown, write
    from recovlm.eval.records import EpisodeLogError

    missing = [str(r) for r in runs if not r.is_dir()]
    if missing:
        fail(f"not a folder: {', '.join(missing)}")
    try:
        board = build(runs)
        files = write(board, out)
    except (ValueError, EpisodeLogError) as err:
        fail(str(err))
    except OSError as err:
        fail(f"cannot write to {out}: {err.strerror or err}")
    console.print(markdown(board), markup=False, soft_wrap=True)
    console.print(f"leaderboard in {', '.join(str(f) for f in files)}")


@app.command("export")
def export_cmd(
    run: Path = typer.Argument(..., help="A run folder or a sweep's folder holding task-level trials (lego-pick, lego-place)"),
    format: str = typer.Option("qa", "--format", help="qa: failure question-answer pairs in JSONL (detection, analysis, planning; answers from ground truth) | hf: a datasets.DatasetDict (motion steps, task-level trials; load_from_disk), pip install 'recovlm\\[export]'"),
    out: Path = typer.Option(Path("runs/export"), help="Where the dataset goes, with its dataset card (README.md)"),
) -> None:
    """Export a run's failures as a training dataset with its dataset card."""
    from recovlm.eval.records import EpisodeLogError
    from recovlm.export import FORMATS, export_hf, export_qa

    if format not in FORMATS:
        fail(f"--format must be one of {', '.join(FORMATS)}, not {format!r}")
    if not run.is_dir():
        fail(f"not a folder: {run}")
    try:
        counts = (export_qa if format == "qa" else export_hf)(run, out)
    except (ValueError, FileNotFoundError, EpisodeLogError) as err:
        fail(str(err))
    except OSError as err:
        fail(f"cannot write to {out}: {err.strerror or err}")
    what = (f"{counts['pairs']} question-answer pairs (qa.jsonl, images/)" if format == "qa"
            else f"{counts['motion_rows']} motion steps and {counts['trials']} trials "
                 "(datasets.load_from_disk)")
    console.print(f"{what} from {run} in {out}/, with its dataset card (README.md)")


@app.command("generate")
def generate_cmd(
    out: Path = typer.Option(Path("runs/generate"), help="Where the runs (DIR/runs) and the dataset (DIR/dataset) go"),
    seeds: int = typer.Option(5, help="Trial seeds per failure type and structure set, and motion episodes per task, at each level"),
    variation: str = typer.Option("clean,mild,hard", help="Scene variation levels, comma-separated"),
    motion: bool = typer.Option(True, help="Also motion episodes of every motion task (perturbed starts, the reference controller's recovery)"),
    format: str = typer.Option("hf", "--format", help="The dataset: hf (datasets.DatasetDict) | qa (question-answer pairs)"),
    workers: int = typer.Option(1, help="Simulation worker processes (with --executor ray: actors)"),
    executor: Optional[str] = typer.Option(None, help="local | ray"),
    address: Optional[str] = typer.Option(None, help="With --executor ray: the cluster"),
    resume: bool = typer.Option(False, help="Continue a generation in OUT"),
    seed: int = typer.Option(0, help="The first trial seed and the run seed of the motion episodes"),
) -> None:
    """Mass-produce labelled failures: every failure type at every variation level over N
    seeds (and motion episodes), run by the reference policies, exported as a dataset."""
    from recovlm.eval.options import BenchOptions
    from recovlm.export import FORMATS, export_hf, export_qa
    from recovlm.generate import write_config

    if format not in FORMATS:
        fail(f"--format must be one of {', '.join(FORMATS)}, not {format!r}")
    if workers < 1:
        fail("--workers must be at least 1")
    try:
        config = write_config(out, seeds, _split(variation) or ["clean"], motion, seed)
    except ValueError as err:
        fail(str(err))
    plan = load_bench_plan(str(config), None, None, None, None)
    executor = check_executor(executor, address)
    opts = BenchOptions(workers=workers, resume=resume, executor=executor, address=address)
    print_sweep_result(run_sweep(plan, out / "runs", opts), out / "runs", "quiet")
    try:
        counts = (export_qa if format == "qa" else export_hf)(out / "runs", out / "dataset")
    except (ValueError, FileNotFoundError) as err:
        fail(str(err))
    console.print(f"dataset in {out / 'dataset'}/ ({counts['trials']} trials"
                  + (f", {counts['motion_rows']} motion steps" if format == "hf" else
                     f", {counts['pairs']} question-answer pairs") + "; README.md is its card)")


@app.command("report")
def report_cmd(
    out: Path = typer.Argument(..., help="A sweep folder written by `recovlm bench` (or a `run` folder)"),
    gif_episodes: Optional[int] = typer.Option(None, help="Animated GIFs per run cell (default: every episode)"),
    single_file: bool = typer.Option(False, "--single-file", help="Also write OUT/report_single.html, one self-contained file with its images embedded (downscaled), that can be sent alone"),
) -> None:
    """Write OUT/report.html and OUT/report.md: tables, plots, GIFs and an episode browser."""
    from recovlm.eval.records import EpisodeLogError
    from recovlm.eval.report import ReportError, write_report

    try:
        html, md = write_report(out, gif_episodes=gif_episodes, single_file=single_file)
    except (ReportError, EpisodeLogError) as err:
        fail(str(err))
    console.print(f"report: {html} and {md}")


def print_summary(summary: dict) -> None:
    table = Table(title=f"{summary['task']} | policy={summary['policy']} strategy={summary.get('strategy')} "
                        f"| variation={summary.get('variation', 'clean')} | {summary['episodes']} episodes")
    for col in ("metric", "mean", "95% CI", "best step mean", "ceiling"):
        table.add_column(col)
    for name, m in summary["metrics"].items():
        best = summary.get("best_step_metrics", {}).get(name, {})
        ceiling = summary.get("ceiling", {}).get(name)
        table.add_row(name, f"{m['mean']:.4g}", f"[{m['ci95'][0]:.4g}, {m['ci95'][1]:.4g}]",
                      f"{best.get('mean', float('nan')):.4g}", "" if ceiling is None else f"{ceiling:.4g}")
    console.print(table)
    warnings = []
    if summary.get("parse_failures"):
        warnings.append(f"{summary['parse_failures']} model answers stayed invalid after a retry "
                        "(each was taken as no move along its axis, as the paper's code "
                        "does; a strategy with stop_ends_episode ends its episode instead)")
    if summary.get("policy_errors"):
        warnings.append(f"{summary['policy_errors']} episodes ended early on a policy error "
                        "(see 'events' in episodes.jsonl)")
    for line in warnings:
        console.print(f"[bold yellow]warning:[/] {line}")


# ------------------------------------------------------------- bench: the dry run's tables
def print_dry_run(plan) -> None:
    """What the sweep would send (structure of a step, calls, tokens, cost); sends nothing."""
    from recovlm.eval.estimate import estimate_plan

    rows = estimate_plan(plan)
    print_structure(plan, console)
    print_estimate(rows, console)
    console.print("images: attached per request (motion: counted from the first step's real "
                  "queries; task level: the reference and observation images, resent with "
                  "the history of every later turn, which the input tokens include)")
    console.print(f"{len(plan.runnable)} runnable cells, {len(plan.skipped)} skipped; "
                  "nothing was sent (dry run)")


def _short_count(n: int) -> str:
    """``950``, ``9950``, ``12.8k``, ``891k``, ``1.67M``: a count in five characters."""
    if n < 10_000:
        return str(n)
    if n < 1_000_000:
        return f"{n / 1000:.3g}k"
    return f"{n / 1e6:.3g}M"


def _compact_table(title: Optional[str], **kw) -> Table:
    """A rich table without vertical rules or outer padding, so that its names and counts
    fit 80 columns."""
    from rich import box

    return Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1), collapse_padding=True,
                 pad_edge=False, title_justify="left", **kw)


def _usd(cost: Optional[float]) -> str:
    return "?" if cost is None else f"{cost:.2f}"


def print_estimate(rows: list, console: Console) -> None:
    """The dry run's cost table, one per model, a row per cell named by its task and
    strategy (never cut) and counts in five characters: readable at 80 columns."""
    from recovlm.eval.runner import strategy_wording
    from recovlm.prompting.strategy import unworded

    console.print("[bold]dry run: the calls, images, tokens and cost of the model cells[/] "
                  "(upper bound: every step, and every replanning round, used)")
    by_model: dict[str, list] = {}
    for r in rows:  # one table per model and wording, so a row's strategy fits 80 columns
        paper = strategy_wording(r.strategy, None) == "paper"
        by_model.setdefault(f"model {r.model or '-'}" + (", the paper's words" if paper else ""),
                            []).append(r)
    for title, group in by_model.items():
        table = _compact_table(title)
        table.add_column("task", no_wrap=True)
        table.add_column("strategy", overflow="fold", min_width=8)
        for col in ("eps", "steps", "calls", "judge", "imgs", "in", "out", "USD"):
            table.add_column(col, justify="right", no_wrap=True)
        for r in group:
            task = r.task or r.cell
            if r.seed is not None:
                task += f" s{r.seed}"
            table.add_row(task, unworded(r.strategy or "-"),
                          str(r.episodes) + (f"x{r.repeats}" if r.repeats > 1 else ""),
                          str(r.steps), _short_count(r.queries),
                          _short_count(r.judge_queries) if r.judge_queries else "-",
                          _short_count(r.images), _short_count(r.input_tokens),
                          _short_count(r.output_tokens), _usd(r.cost_usd))
        console.print(table)
    unknown = any(r.cost_usd is None and r.model != "openvla" for r in rows)
    cost = sum(r.cost_usd or 0.0 for r in rows)
    console.print(
        f"total: {sum(r.queries for r in rows):,} calls ({sum(r.judge_queries for r in rows):,} "
        f"of them judge calls), {sum(r.images for r in rows):,} images, "
        f"{sum(r.input_tokens for r in rows):,} input and {sum(r.output_tokens for r in rows):,} "
        f"output tokens, {cost:.2f} USD" + (" + unknown (USD ?: no price for the model)"
                                            if unknown else ""))
    console.print("eps: episodes, or task-level trials x repeats (x3: each trial sampled 3 "
                  "times); steps: steps per episode, or turns per trial (its closed-set branch "
                  "and judge call included); calls: requests to the model, judge calls "
                  "included; in, out: input and output tokens; k, M: thousands, millions.")


def step_structure(shapes) -> list[str]:
    """One line per request of a step, numbered: ``1 detector:up/down, 1 image`` and
    ``2 correction:up/down, continues 1`` (the same conversation, no new image)."""
    number = {x.name: i for i, x in enumerate(shapes, 1)}
    lines = []
    for i, x in enumerate(shapes, 1):
        if x.continues:
            how = f"continues {number.get(x.continues, x.continues)}"
        else:
            how = f"{x.images} image{'s' if x.images != 1 else ''}"
            if x.uses_analysis:
                how += ", quotes the detector"
        lines.append(f"{i} {x.name}, {how}")
    return lines


def print_structure(plan, console: Console) -> None:
    """Per motion (task, strategy) with a model: the requests of one step, in order, which
    carry images and which continue an earlier turn (the paper's per-axis summary turns)."""
    from recovlm.eval.estimate import first_step_queries
    from recovlm.prompting.strategy import strategy_label

    table = _compact_table("query structure of one step (motion cells with a model)")
    table.add_column("task", no_wrap=True)
    table.add_column("strategy", no_wrap=True)
    table.add_column("n", justify="right")
    table.add_column("requests of one step, in order", overflow="fold")
    seen: set[tuple[str, Optional[str]]] = set()
    for c in plan.runnable:
        if c.policy != "vlm" or c.task_level or (c.task, c.strategy) in seen:
            continue
        seen.add((c.task, c.strategy))
        shapes = first_step_queries(c.task, c.strategy)
        if not shapes:
            continue
        table.add_row(c.task, strategy_label(c.strategy), str(len(shapes)),
                      "\n".join(step_structure(shapes)))
    if seen:
        console.print(table)


def _show_library_log() -> None:
    """The library logs with :mod:`logging` (``recovlm.*``) and prints nothing; the command
    shows its INFO lines on stderr, one plain line each (a user of the library configures
    logging as they like)."""
    import logging
    import sys

    log = logging.getLogger("recovlm")
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False


def main() -> None:
    """Console entry point: problems with the machine's set-up are one clear line, not a
    traceback, wherever in a command they surface."""
    from recovlm.assets import AssetsMissingError
    from recovlm.sim.gl import RenderingUnavailableError

    _show_library_log()
    try:
        app()
    except (AssetsMissingError, RenderingUnavailableError) as err:
        err_console.print(f"[bold red]error:[/] {err}")
        raise SystemExit(2) from None


if __name__ == "__main__":  # pragma: no cover
    main()
