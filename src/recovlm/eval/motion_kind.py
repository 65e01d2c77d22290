"""The motion episode as a kind of job (:mod:`recovlm.eval.kinds`): a seeded episode of a
motion task (alignment, rotation, target reach, the grasps) run by a policy.

Its job is an :class:`~recovlm.eval.executors.base.EpisodeJob`; its record an
:class:`~recovlm.eval.records.EpisodeRecord` (identified by the episode's index). A worker
builds each task once (its MuJoCo scene and renderers are slow to build) and one policy per
cell, behind the worker's rate limiter; every simulator call of a task holds the process's GL
lock (:class:`LockedTask`), so episode threads of one process wait on model calls together.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from recovlm.eval.executors.base import EpisodeJob
from recovlm.eval.config import MOTION_OPTIONS
from recovlm.eval.kinds import CellPlan, Metric, Worker
from recovlm.eval.outdir import OutputDirError
from recovlm.eval.records import EpisodeRecord, is_trial
from recovlm.eval.runner import (episode_frames_dir, episode_record, run_episode, run_identity,
                                 summarize)
from recovlm.eval.wiring import (cell_endpoint, cell_identity, cell_meta, policy_options,
                                 wrap_policy_client)
from recovlm.seeding import episode_seeds

if TYPE_CHECKING:
    from recovlm.eval.config import BenchConfig, Cell
    from recovlm.eval.options import BenchOptions


class LockedTask:
    """A task whose simulator calls hold a per-process lock (one OpenGL/MuJoCo user at a time),
    so several episode threads of one worker can wait on model calls concurrently."""

    _LOCKED = {"reset", "observe", "step", "move_continuous", "metrics", "finish", "close"}

    def __init__(self, task: Any, lock: threading.Lock):
        object.__setattr__(self, "_task", task)
        object.__setattr__(self, "_lock", lock)

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._task, name)
        if name in self._LOCKED and callable(value):
            lock = self._lock

            def locked(*a: Any, **k: Any) -> Any:
                with lock:
                    return value(*a, **k)
            return locked
        return value

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._task, name, value)


def _close(task: Any) -> None:
    task.close()


class MotionKind:
    """Motion episodes: ``episodes`` seeded episodes per cell, indexed 0..N-1."""

    name = "motion"
    record = EpisodeRecord
    options = MOTION_OPTIONS  # the group options its cells take
    metrics = (
        Metric("success", "rate"),
        Metric("coverage", "score"),
        Metric("alignment", "score"),
        Metric("final_distance_m", "distance", higher_is_better=False, unit="m"),
        Metric("distance_m", "distance", higher_is_better=False, unit="m"),
        Metric("pixel_distance", "distance", higher_is_better=False, unit="px"),
        Metric("grasp_pose_distance_m", "distance", higher_is_better=False, unit="m"),
        Metric("bottle_displacement_m", "distance", higher_is_better=False, unit="m"),
        Metric("final_angle_error_deg", "angle", higher_is_better=False, unit="deg"),
        Metric("in_hand_tilt_deg", "angle", higher_is_better=False, unit="deg"),
        Metric("knocked_over", "rate", higher_is_better=False),
    )

    def plan(self, cell: "Cell", out: Path, opts: "BenchOptions", cfg: "BenchConfig"
             ) -> CellPlan:
        """A sweep cell's episodes, with the policy options the cell's group gives."""
        save = cfg.save_frames if opts.save_frames is None else opts.save_frames
        endpoint = cell_endpoint(cell, opts, cfg.base_url)
        meta = cell_meta(cell, endpoint)
        cell_out = Path(out) / cell.key
        options = policy_options(cell, opts, {"base_url": cfg.base_url, "cache": cfg.cache,
                                              "cache_mode": cfg.cache_mode})
        jobs = [EpisodeJob(cell.key, cell.task, cell.policy, options, i, s, str(cell_out),
                           bool(save), cell.variation, meta=meta)
                for i, s in enumerate(episode_seeds(cell.seed, cell.episodes))]
        return CellPlan("motion", cell.key, cell_out, cell_identity(cell, endpoint), meta,
                        jobs, bool(save), {"seed": cell.seed})

    def run(self, job: EpisodeJob, worker: Worker) -> dict[str, Any]:
        """The episode's record as the log holds it."""
        policy = self._policy(job, worker)
        task = self._task(job, worker, policy)
        out = Path(job.out)
        frames = episode_frames_dir(out, job.index) if job.save_frames else None
        return episode_record(job.index, run_episode(task, policy, job.seed, frames, root=out),
                              job.meta)

    @staticmethod
    def _policy(job: EpisodeJob, worker: Worker) -> Any:
        def make() -> Any:
            from recovlm.policies.factory import make_policy

            options = job.policy_options
            if options.get("cache"):
                options = {**options, "cache": worker.model_cache(options["cache"],
                                                                  options.get("cache_mode"))}
            policy = make_policy(job.policy, **options)
            wrap_policy_client(policy, worker.limiter)
            return policy
        if job.bound_policy is not None:
            return job.bound_policy
        return worker.keep(("policy", job.cell), make)

    @staticmethod
    def _task(job: EpisodeJob, worker: Worker, policy: Any) -> Any:
        if job.bound_task is not None:  # recovlm run's: in this process, one at a time
            return job.bound_task
        elements = policy.visual_elements
        style = getattr(policy, "element_style", None)
        key = ("task", job.task,
               elements if isinstance(elements, (bool, str)) else tuple(elements),
               job.variation, style)

        def make() -> LockedTask:
            from recovlm.tasks.registry import make_task
            with worker.gl_lock:
                env = make_task(job.task, key_visual_elements=elements, variation=job.variation)
                env.set_element_style(style)
            return LockedTask(env, worker.gl_lock)
        return worker.keep(key, make, close=_close)

    def estimate(self, cell: "Cell", max_side: int, output_tokens_per_query: int,
                 parts: dict[str, Any]) -> Any:
        """The dry run's row of a model cell (VLM, PIVOT, OpenVLA); None for the others."""
        if cell.policy not in ("vlm", "pivot", "openvla"):
            return None
        from recovlm.eval.estimate import motion_row
        return motion_row(cell, max_side, output_tokens_per_query, parts)

    def key(self, record: dict[str, Any]) -> Hashable:
        if is_trial(record) or record.get("episode") is None:
            raise ValueError("holds task-level trials, not motion episodes")
        return int(record["episode"])

    def check_resumed(self, plan: CellPlan, done: dict[Hashable, dict[str, Any]]) -> None:
        """A resumed episode must have the seed this run gives its index."""
        log = plan.out / "episodes.jsonl"
        for job in plan.jobs:
            ep = done.get(job.index)
            if ep is not None and ep.get("seed") != job.seed:
                raise OutputDirError(f"{log}: episode {job.index} has seed {ep.get('seed')}, "
                                     f"this run expects {job.seed}; it was made with another "
                                     "--seed")

    def summarize(self, plan: CellPlan, records: list[dict[str, Any]]) -> dict[str, Any]:
        return summarize(records, {**plan.meta, "seed": plan.context.get("seed")})


MOTION = MotionKind()


def run_episodes(task: Any, policy: Any, episodes: int, seed: int, out: Path,
                 meta: dict[str, Any], resume: bool = False, save_frames: bool = True,
                 on_episode: Callable[[dict[str, Any]], None] | None = None,
                 identity: dict[str, Any] | None = None,
                 on_start: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run (or resume) ``episodes`` episodes of a task and a policy already built, in this
    process, one after another (``recovlm run``: a one-cell run through the harness's one
    log, :func:`recovlm.eval.cellrun.run_cell`); returns the summary written to
    ``summary.json``. ``on_start(episodes, already)`` is called once the folder is open,
    with the number of episodes a resume finds finished; ``on_episode(record)`` after each
    one lands. The first error stops the run and is raised (finished episodes are kept).

    The output folder is locked for the run, and a resume must have the same ``identity``
    (default: task, policy, strategy, model and seed from ``meta``) as the run that wrote it."""
    from recovlm.eval.cellrun import run_cell
    from recovlm.eval.executors.local import InlineExecutor

    if episodes <= 0:
        raise ValueError(f"episodes must be a positive number, got {episodes}")
    plan = motion_plan(task, policy, episodes, seed, out, meta,
                       identity or run_identity(meta, seed), save_frames)
    return run_cell(plan, lambda jobs: InlineExecutor(), resume,
                    on_land=(lambda _job, r: on_episode(r)) if on_episode else None,
                    on_start=on_start)


def motion_plan(task: Any, policy: Any, episodes: int, seed: int, out: Path,
                meta: dict[str, Any], identity: dict[str, Any], save_frames: bool) -> CellPlan:
    """``recovlm run``'s one cell: a task and a policy already built, run in this process."""
    out = Path(out)
    base = EpisodeJob(out.name, meta.get("task") or "", meta.get("policy") or "", {}, 0, 0,
                      str(out), save_frames, meta=meta, bound_task=task, bound_policy=policy)
    jobs = [replace(base, index=i, seed=s) for i, s in enumerate(episode_seeds(seed, episodes))]
    return CellPlan("motion", out.name, out, identity, meta, jobs, save_frames, {"seed": seed})
