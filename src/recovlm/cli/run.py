"""``recovlm run`` (one task, one policy: motion episodes on the simulator or a robot, a
task-level suite, monitored builds) and ``recovlm robot-server``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Optional

import typer

if TYPE_CHECKING:
    from recovlm.eval.runner import MotionRun

from recovlm.cli.common import (RETRY_BUDGET_HELP, WORDING_HELP, app, check_base_url, check_counts,
                                check_variation, console, fail, model_options, open_tracker,
                                worded)
from recovlm.cli.show import print_summary


@app.command("run")
def run_cmd(
    task: str = typer.Argument(..., help="Task id (see `recovlm tasks`)"),
    policy: str = typer.Option("reference", help="reference | vlm | openvla | openpi | scripted (the reference with seeded failures, for --monitor)"),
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
    openpi_url: Optional[str] = typer.Option(None, help="openpi policy server for --policy openpi (scripts/serve_policy.py: pi0, pi0.5), ws://HOST:PORT"),
    monitor: Optional[str] = typer.Option(None, help="Motion tasks: watch --policy with a monitor, vlm (the --vlm corrector's advice) | oscillation (no model) | none; on a failure the corrector (--vlm, --strategy; else the reference) takes over"),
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
                   unnorm_key=unnorm_key, openpi_url=openpi_url, variation=variation, robot=robot,
                   confirm=confirm_episodes, log=log, monitor=monitor)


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
               unnorm_key: Optional[str], openpi_url: Optional[str] = None,
               variation: str = "clean", monitor: Optional[str] = None,
               robot: Optional[str] = None, confirm: bool = False,
               log: Optional[str] = None) -> None:
    """``recovlm run`` for a motion task: build the policy and the episode source (the
    simulated task, or the robot at ``robot``), run the episodes with progress (and the
    ``log`` tracker), print the summary."""
    if episodes <= 0:
        fail(f"--episodes must be a positive number, got {episodes}")
    check_base_url(openvla_url, "--openvla-url")
    options = {"strategy": strategy, "openvla_url": openvla_url, "unnorm_key": unnorm_key,
               "openpi_url": openpi_url}
    if robot is None:
        run = open_sim_run(task, policy, model, {**options, "monitor": monitor}, seed, variation)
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
                                         "monitor": options.get("monitor"),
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
