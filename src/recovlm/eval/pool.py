"""The episode pool: motion episodes run inline or in worker processes, their records sent back.

A sweep (:mod:`recovlm.eval.sweep`) turns its cells into :class:`EpisodeJob` s and hands them
to :func:`run_jobs`; every finished job comes back as an :class:`EpisodeOutcome` to the
sweep's ``land`` callback, in the parent process, which alone writes the files that more than
one episode touches. Workers write only frames, into the episode's own folder.

Why threads inside processes: simulation and rendering hold one OpenGL context per process,
so they stay serialized there (:class:`LockedTask`), while model calls spend their time
waiting on the network. With ``max_concurrency`` C and W workers a sweep with model cells runs
ceil(C / W) threads per worker, so C calls can be in flight with W simulators.

An outage (a model that fails after its retries, see :func:`is_outage`) stops the pool: no
new episode starts, those in flight finish and land, the failed one is not recorded. Workers
die with the parent (``PR_SET_PDEATHSIG`` and a parent check).
"""

from __future__ import annotations

import math
import os
import queue
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from recovlm.eval.outdir import OutputDirError
from recovlm.eval.runner import FATAL_ERRORS, episode_frames_dir, run_episode


@dataclass(frozen=True)
class EpisodeJob:
    """One motion episode of one sweep cell: everything a worker needs, and picklable."""

    cell: str  # the cell's key (its folder under the sweep's output)
    task: str
    policy: str
    policy_options: tuple[tuple[str, Any], ...]  # keyword options of make_policy
    index: int  # the episode's index in its cell
    seed: int
    out: str  # the cell's folder
    save_frames: bool

    @property
    def uses_model(self) -> bool:
        return dict(self.policy_options).get("vlm") is not None

    @property
    def name(self) -> str:
        return f"{self.cell}#{self.index}"


@dataclass(frozen=True)
class EpisodeOutcome:
    """What came of a job: its record (``ok``), or an error message (``error``; ``fatal``
    for an outage or an unusable output folder, which stop the pool)."""

    job: EpisodeJob
    status: Literal["ok", "error", "fatal"]
    record: dict[str, Any] | None = None
    message: str = ""


@dataclass(frozen=True)
class PoolSettings:
    workers: int = 1
    threads: int = 1  # episode threads per worker
    rpm: float | None = None  # request and token limits, all workers together
    tpm: float | None = None

    @classmethod
    def for_jobs(cls, jobs: list[EpisodeJob], workers: int, max_concurrency: int,
                 rpm: float | None, tpm: float | None) -> PoolSettings:
        """Threads only where there are model calls to wait on (see the module docstring)."""
        model_jobs = any(j.uses_model for j in jobs)
        threads = max(1, math.ceil(max_concurrency / max(workers, 1))) if model_jobs else 1
        return cls(workers=workers, threads=threads, rpm=rpm, tpm=tpm)


@dataclass
class PoolReport:
    errors: dict[str, str] = field(default_factory=dict)  # job name -> first line of the error
    outage: str | None = None  # the error that stopped the pool, if one did


def is_outage(err: BaseException) -> bool:
    """A model or server that failed after its retries (or refused the key, or a replay
    cache without the answer, or a cache that cannot be read): the sweep stops, and the
    episode is not recorded."""
    from recovlm.vlm.base import ParseError
    return isinstance(err, FATAL_ERRORS) and not isinstance(err, ParseError)


def wrap_policy_client(policy: Any, limiter: Any) -> bool:
    """Put the policy's VLM client behind ``limiter``; True when there was one to wrap."""
    if limiter is None:
        return False
    from recovlm.eval.ratelimit import RateLimitedClient
    from recovlm.vlm.base import VLMClient

    for attr in ("client", "vlm", "_client"):
        client = getattr(policy, attr, None)
        if isinstance(client, VLMClient) and not isinstance(client, RateLimitedClient):
            setattr(policy, attr, RateLimitedClient(client, limiter=limiter))
            return True
    return False


def _limiter(rpm: float | None, tpm: float | None) -> Any:
    if not (rpm or tpm):
        return None
    from recovlm.eval.ratelimit import RateLimiter
    return RateLimiter(rpm, tpm)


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


class EpisodeRunner:
    """One thread's tasks (built once each, for all its episodes) and policies (one per
    cell): building a MuJoCo scene costs more than an episode."""

    def __init__(self, limiter: Any, render_lock: threading.Lock):
        self.tasks: dict[tuple, LockedTask] = {}
        self.policies: dict[str, Any] = {}
        self.limiter = limiter
        self.lock = render_lock

    def policy(self, job: EpisodeJob) -> Any:
        if job.cell not in self.policies:
            from recovlm.policies.factory import make_policy
            pol = make_policy(job.policy, **dict(job.policy_options))
            wrap_policy_client(pol, self.limiter)
            self.policies[job.cell] = pol
        return self.policies[job.cell]

    def task(self, task_id: str, elements: Any) -> LockedTask:
        key = (task_id, elements if isinstance(elements, (bool, str)) else tuple(elements))
        if key not in self.tasks:
            from recovlm.tasks.registry import make_task
            with self.lock:
                self.tasks[key] = LockedTask(make_task(task_id, key_visual_elements=elements),
                                             self.lock)
        return self.tasks[key]

    def run(self, job: EpisodeJob) -> dict[str, Any]:
        pol = self.policy(job)
        task = self.task(job.task, pol.visual_elements)
        out = Path(job.out)
        frames = episode_frames_dir(out, job.index) if job.save_frames else None
        return run_episode(task, pol, job.seed, frames, root=out)

    def outcome(self, job: EpisodeJob) -> EpisodeOutcome:
        """Run ``job``; any error becomes an outcome (the thread keeps serving jobs)."""
        try:
            return EpisodeOutcome(job, "ok", record=self.run(job))
        except BaseException as err:
            fatal = is_outage(err) or isinstance(err, OutputDirError)
            return EpisodeOutcome(job, "fatal" if fatal else "error",
                                  message=f"{type(err).__name__}: {err}\n{traceback.format_exc()}")

    def close(self) -> None:
        for task in self.tasks.values():
            try:
                task.close()
            except Exception:  # closing is best effort: the process is about to end
                pass


def run_jobs(jobs: list[EpisodeJob], settings: PoolSettings,
             land: Callable[[EpisodeJob, dict[str, Any]], None]) -> PoolReport:
    """Run ``jobs``, calling ``land(job, record)`` in this process for each finished one;
    inline when there is one worker and one thread (no process to spawn), else a pool."""
    report = PoolReport()
    if jobs:
        if settings.workers <= 1 and settings.threads == 1:
            _run_inline(jobs, settings, land, report)
        else:
            _run_pool(jobs, settings, land, report)
    return report


def _record_failure(report: PoolReport, outcome: EpisodeOutcome) -> bool:
    """Note a failed outcome; True when it is the outage that stops the pool."""
    report.errors[outcome.job.name] = outcome.message.splitlines()[0] if outcome.message else ""
    if outcome.status == "fatal" and report.outage is None:
        report.outage = report.errors[outcome.job.name]
        return True
    return False


def _run_inline(jobs: list[EpisodeJob], settings: PoolSettings,
                land: Callable[[EpisodeJob, dict[str, Any]], None], report: PoolReport) -> None:
    runner = EpisodeRunner(_limiter(settings.rpm, settings.tpm), threading.Lock())
    try:
        for job in jobs:
            try:
                record = runner.run(job)
            except OutputDirError:
                raise
            except Exception as err:
                failed = EpisodeOutcome(job, "fatal" if is_outage(err) else "error",
                                        message=f"{type(err).__name__}: {err}")
                if _record_failure(report, failed):
                    return  # every later model call would meet the same outage
                continue
            land(job, record)
    finally:
        runner.close()


def _die_with_parent() -> None:
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except Exception:  # not available: the parent check in the job loop still applies
            pass


def _worker_main(jobs: Any, results: Any, threads: int, rpm: float | None, tpm: float | None,
                 parent: int, stop: Any) -> None:
    """A worker process: ``threads`` episode threads pulling jobs until a ``None`` arrives
    (or ``stop`` is set: the sweep met an outage; episodes in flight finish first)."""
    _die_with_parent()
    import recovlm.sim.gl  # noqa: F401  (choose the OpenGL backend before mujoco loads)
    limiter = _limiter(rpm, tpm)
    lock = threading.Lock()

    def loop() -> None:
        runner = EpisodeRunner(limiter, lock)
        try:
            while not stop.is_set():
                job = jobs.get()
                if job is None or os.getppid() != parent or stop.is_set():
                    return
                results.put(runner.outcome(job))
        finally:
            runner.close()

    pool = [threading.Thread(target=loop, daemon=True) for _ in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()


def _run_pool(jobs: list[EpisodeJob], settings: PoolSettings,
              land: Callable[[EpisodeJob, dict[str, Any]], None], report: PoolReport) -> None:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    workers = max(1, min(settings.workers, len(jobs)))
    jq, rq = ctx.Queue(), ctx.Queue()
    for job in jobs:
        jq.put(job)
    for _ in range(workers * settings.threads):
        jq.put(None)
    rpm = settings.rpm / workers if settings.rpm else None
    tpm = settings.tpm / workers if settings.tpm else None
    stop = ctx.Event()
    procs = [ctx.Process(target=_worker_main,
                         args=(jq, rq, settings.threads, rpm, tpm, os.getpid(), stop),
                         daemon=True) for _ in range(workers)]
    for p in procs:
        p.start()
    pending = len(jobs)
    try:
        while pending:
            try:
                outcome: EpisodeOutcome = rq.get(timeout=1.0)
            except queue.Empty:
                if not any(p.is_alive() for p in procs):
                    if stop.is_set():
                        break  # stopped on an outage: the jobs not started stay unrecorded
                    raise RuntimeError(f"all workers exited with {pending} episodes left "
                                       f"(exit codes {[p.exitcode for p in procs]})") from None
                continue
            pending -= 1
            if outcome.status == "ok":
                land(outcome.job, outcome.record or {})
            elif _record_failure(report, outcome):
                stop.set()  # no new episode starts; those in flight finish and land
    finally:
        for p in procs:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
