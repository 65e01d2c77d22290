"""``recovlm bench``: a sweep of run cells from a config, many episodes in flight, crash-safe.

Layout of ``--out DIR``::

    DIR/bench.json                       the plan: config, cells, skipped cells and why
    DIR/<task>__<policy>__<strategy>__<model>/episodes.jsonl, summary.json, frames/
    DIR/table_I.md, table_I.csv, ...     written by recovlm.eval.tables
    DIR/report.html, report.md           written by ``recovlm report DIR``

Execution: the parent process owns every file that more than one episode touches. Worker
processes (``workers``) each run ``threads`` episode threads; a thread builds each task once and
keeps it for all its episodes (and one policy per cell), runs
:func:`recovlm.eval.runner.run_episode` and sends the record back; the parent appends it to the
cell's ``episodes.jsonl`` (fsynced per episode) and rewrites ``summary.json`` atomically when
the cell is complete. Frames are written by the worker into the episode's own folder, which no
other episode touches. Threads exist for model latency: with ``max_concurrency`` C and W
workers, a sweep with model policies runs ceil(C / W) threads per worker, so C model calls can
be in flight while simulation stays in W processes; rendering inside one process is serialized.

One sweep at a time: ``DIR`` is locked for the whole sweep (a second ``bench`` or a ``run``
into it is refused), and each cell folder holds a ``run.json`` with the cell's identity, so
``--resume`` with a config whose cell of the same name means something else (other options,
another seed) is refused instead of mixing results. An outage (a model that fails after its
retries) stops the sweep; the episode in flight is not recorded and ``--resume`` redoes it.

Crash safety: an episode counts once its line is in ``episodes.jsonl``. Killed at any moment,
``--resume`` re-reads every cell's log (a torn last line is dropped), skips finished episodes
(first copy of an index wins) and runs the rest with the same seeds, so the results equal an
uninterrupted run's. Workers die with the parent (``PR_SET_PDEATHSIG`` and a parent check).
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from recovlm.eval.config import Cell, Plan
from recovlm.eval.records import append_episode, write_json_atomic
from recovlm.eval.outdir import lock_output
from recovlm.eval.runner import (FATAL_ERRORS, OutputDirError, episode_frames_dir, episode_record,
                                 episode_seeds, finished_episodes, open_run, run_episode,
                                 run_identity, write_summary)

#: group options that change how a cell is run but not its answers: not part of its identity
TRANSPORT_OPTIONS = frozenset({"timeout", "cache", "cache_mode", "base_url", "openvla_url"})


def cell_identity(cell: Cell) -> dict[str, Any]:
    """What a cell folder's results are results of (see :mod:`recovlm.eval.outdir`)."""
    options = {k: v for k, v in cell.options if k not in TRANSPORT_OPTIONS}
    if cell.variation != "clean":  # clean: as before levels existed, so old sweeps resume
        options["variation"] = cell.variation
    return run_identity(cell.meta, cell.seed, options,
                        kind="task-level" if cell.task_level else "motion")


def is_outage(err: BaseException) -> bool:
    """A model or server that failed after its retries (or refused the key, or a replay
    cache without the answer, or a cache that cannot be read): the sweep stops, and the
    episode is not recorded."""
    from recovlm.vlm.base import ParseError
    return isinstance(err, FATAL_ERRORS) and not isinstance(err, ParseError)


@dataclass
class BenchOptions:
    workers: int = 1
    max_concurrency: int = 8
    rpm: float | None = None
    tpm: float | None = None
    resume: bool = False
    save_frames: bool | None = None  # None: the config decides
    base_url: str | None = None
    cache: str | None = None
    cache_mode: str | None = None
    openvla_url: str | None = None
    timeout: float | None = None  # seconds per request (VLM and OpenVLA cells)


@dataclass
class BenchResult:
    out: Path
    cells: dict[str, dict[str, Any]] = field(default_factory=dict)  # key -> summary
    skipped: dict[str, str] = field(default_factory=dict)  # key -> reason
    errors: dict[str, str] = field(default_factory=dict)  # key -> message
    outage: str | None = None  # the outage that stopped the sweep, if one did
    ran: int = 0  # motion episodes run by this invocation
    trials: int = 0  # task-level suite trials run by this invocation
    wall_s: float = 0.0

    @property
    def ran_total(self) -> int:
        """Motion episodes and task-level trials run by this invocation."""
        return self.ran + self.trials


# ------------------------------------------------------------------ policy and task construction
def policy_options(cell: Cell, opts: BenchOptions, cfg_defaults: dict[str, Any]) -> dict[str, Any]:
    """Keyword options for :func:`recovlm.policies.factory.make_policy`."""
    out: dict[str, Any] = {"task": cell.task, **dict(cell.options)}
    if cell.strategy is not None:
        out["strategy"] = cell.strategy
    if cell.model is not None:
        out["vlm"] = cell.model
        for name in ("base_url", "cache", "cache_mode"):
            value = getattr(opts, name) or cfg_defaults.get(name)
            if value is not None:
                out[name] = str(value)
    if cell.policy == "openvla" and opts.openvla_url:
        out["openvla_url"] = opts.openvla_url
    if opts.timeout is not None and (cell.model is not None or cell.policy == "openvla"):
        out["timeout"] = opts.timeout
    return out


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


class _EpisodeThread:
    """One thread's tasks (built once each) and policies (one per cell)."""

    def __init__(self, limiter: Any, render_lock: threading.Lock):
        self.tasks: dict[tuple, Any] = {}
        self.policies: dict[str, Any] = {}
        self.limiter = limiter
        self.lock = render_lock

    def policy(self, job: dict[str, Any]) -> Any:
        key = job["cell"]
        if key not in self.policies:
            from recovlm.policies.factory import make_policy
            pol = make_policy(job["policy"], **job["policy_options"])
            wrap_policy_client(pol, self.limiter)
            self.policies[key] = pol
        return self.policies[key]

    def task(self, task_id: str, elements: Any, variation: str = "clean") -> Any:
        key = (task_id, elements if isinstance(elements, (bool, str)) else tuple(elements),
               variation)
        if key not in self.tasks:
            from recovlm.tasks.registry import make_task
            with self.lock:
                self.tasks[key] = _LockedTask(make_task(task_id, key_visual_elements=elements,
                                                        variation=variation), self.lock)
        return self.tasks[key]

    def run(self, job: dict[str, Any]) -> dict[str, Any]:
        pol = self.policy(job)
        task = self.task(job["task"], getattr(pol, "visual_elements", True),
                         job.get("variation", "clean"))
        out = Path(job["out"])
        frames = episode_frames_dir(out, job["index"]) if job["save_frames"] else None
        return run_episode(task, pol, job["seed"], frames, root=out)

    def close(self) -> None:
        for task in self.tasks.values():
            try:
                task.close()
            except Exception:
                pass


class _LockedTask:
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


def _die_with_parent() -> None:
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except Exception:
            pass


def _worker_main(jobs: Any, results: Any, threads: int, rpm: float | None, tpm: float | None,
                 parent: int, stop: Any = None) -> None:
    """A worker process: ``threads`` episode threads pulling jobs until a ``None`` arrives
    (or ``stop`` is set: the sweep met an outage; episodes in flight finish first)."""
    _die_with_parent()
    import recovlm.sim.gl  # noqa: F401  (choose the OpenGL backend before mujoco loads)
    limiter = None
    if rpm or tpm:
        from recovlm.eval.ratelimit import RateLimiter
        limiter = RateLimiter(rpm, tpm)
    lock = threading.Lock()

    def loop() -> None:
        runner = _EpisodeThread(limiter, lock)
        try:
            while True:
                if stop is not None and stop.is_set():
                    return
                job = jobs.get()
                if job is None or os.getppid() != parent or (stop is not None and stop.is_set()):
                    return
                try:
                    record = runner.run(job)
                    results.put(("ok", job["cell"], job["index"], record))
                except BaseException as err:  # report, keep the worker alive
                    fatal = is_outage(err) or isinstance(err, OutputDirError)
                    results.put(("fatal" if fatal else "error", job["cell"],
                                 job["index"],
                                 f"{type(err).__name__}: {err}\n{traceback.format_exc()}"))
        finally:
            runner.close()

    pool = [threading.Thread(target=loop, daemon=True) for _ in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()


# ------------------------------------------------------------------------------ the sweep
def _jobs_for(cell: Cell, out: Path, opts: BenchOptions, cfg: Any) -> tuple[list[dict], dict]:
    save = cfg.save_frames if opts.save_frames is None else opts.save_frames
    cell_out = out / cell.key
    open_run(cell_out, cell_identity(cell), opts.resume, bool(save))
    done = finished_episodes(cell_out, cell.seed, cell.episodes)
    popts = policy_options(cell, opts, {"base_url": cfg.base_url, "cache": cfg.cache,
                                        "cache_mode": cfg.cache_mode})
    jobs = [{"cell": cell.key, "task": cell.task, "policy": cell.policy, "policy_options": popts,
             "index": i, "seed": s, "out": str(cell_out), "save_frames": save,
             "variation": cell.variation}
            for i, s in enumerate(episode_seeds(cell.seed, cell.episodes)) if i not in done]
    return jobs, done


def _check_out(out: Path, plan: Plan, resume: bool) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputDirError(f"cannot create output directory {out}: {err.strerror or err}") from err
    if resume:
        return
    busy = [c.key for c in plan.runnable if (out / c.key / "episodes.jsonl").exists()
            and (out / c.key / "episodes.jsonl").stat().st_size > 0]
    if busy:
        raise OutputDirError(f"{out} already holds results ({', '.join(busy[:3])}"
                             f"{'...' if len(busy) > 3 else ''}); pass --resume to continue that "
                             "sweep or choose another --out")


def run_bench(plan: Plan, out: Path, opts: BenchOptions | None = None,
              on_episode: Callable[[str, dict[str, Any]], None] | None = None,
              on_start: Callable[[int, int], None] | None = None,
              log: Callable[[str], None] = lambda m: None,
              on_cells: Callable[[dict[str, int]], None] | None = None) -> BenchResult:
    """Run every runnable cell of ``plan`` under ``out``; returns summaries per cell.

    ``on_start(total, already_done)`` is called once with the episode counts (after
    ``on_cells(left)``, the episodes or trials left per cell); ``on_episode`` after each
    episode lands in its log.
    """
    opts = opts or BenchOptions()
    out = Path(out)
    _check_out(out, plan, opts.resume)
    with lock_output(out), contextlib.ExitStack() as cell_locks:
        for c in plan.runnable:  # a `run` into one cell folder is refused too
            if not c.task_level:  # (suites lock their own folder)
                cell_locks.enter_context(lock_output(out / c.key))
        return _run_bench(plan, out, opts, on_episode, on_start, log, on_cells)


def _run_bench(plan: Plan, out: Path, opts: BenchOptions,
               on_episode: Callable[[str, dict[str, Any]], None] | None,
               on_start: Callable[[int, int], None] | None,
               log: Callable[[str], None],
               on_cells: Callable[[dict[str, int]], None] | None = None) -> BenchResult:
    t0 = time.perf_counter()
    cfg = plan.config
    result = BenchResult(out)
    for c in plan.skipped:
        result.skipped[c.key] = c.skip or ""
        log(f"skip {c.key}: {c.skip}")
    motion = [c for c in plan.runnable if not c.task_level]
    suites = [c for c in plan.runnable if c.task_level]

    write_json_atomic(out / "bench.json", {
        "config": cfg.model_dump(), "source": plan.source,
        "cells": [{**asdict(c), "key": c.key, "options": dict(c.options)} for c in plan.cells],
        "options": {k: v for k, v in asdict(opts).items()}})

    jobs: list[dict] = []
    done: dict[str, dict[int, dict]] = {}
    cells = {c.key: c for c in motion}
    for c in motion:
        cj, cd = _jobs_for(c, out, opts, cfg)
        jobs.extend(cj)
        done[c.key] = cd
    total = sum(c.episodes for c in motion)
    already = total - len(jobs)
    suite_counts = {c.key: suite_trial_counts(c, out, opts.resume) for c in suites}
    total += sum(n for n, _ in suite_counts.values())
    already += sum(d for _, d in suite_counts.values())
    if on_cells:
        on_cells({**{c.key: c.episodes - len(done[c.key]) for c in motion},
                  **{k: n - d for k, (n, d) in suite_counts.items()}})
    if on_start:
        on_start(total, already)

    def land(key: str, index: int, record: dict[str, Any]) -> None:
        c = cells[key]
        if index in done[key]:
            return  # never twice
        record = episode_record(index, record, c.meta)
        append_episode(out / key / "episodes.jsonl", record)
        done[key][index] = record
        result.ran += 1
        if on_episode:
            on_episode(key, record)
        if len(done[key]) >= c.episodes:
            result.cells[key] = write_summary(out / key, done[key], c.episodes, c.seed, c.meta)

    if jobs:
        model_cells = any(j["policy_options"].get("vlm") for j in jobs)
        threads = max(1, math.ceil(opts.max_concurrency / max(opts.workers, 1))) if model_cells else 1
        if opts.workers <= 1 and threads == 1:
            _run_inline(jobs, opts, land, result)
        else:
            _run_pool(jobs, opts, threads, land, result)
    for c in motion:  # summaries of cells finished earlier (resume) or partially failed
        if c.key not in result.cells and done[c.key]:
            result.cells[c.key] = write_summary(out / c.key, done[c.key], c.episodes, c.seed, c.meta)
    def trial_landed(key: str, record: dict[str, Any]) -> None:
        result.trials += 1
        if on_episode:
            on_episode(key, record)

    for c in suites:
        if result.outage:
            result.errors[c.key] = f"not run: the sweep stopped on an outage ({result.outage})"
            continue
        try:
            result.cells[c.key] = run_task_level(
                c, out, opts, cfg, on_trial=lambda r, k=c.key: trial_landed(k, r))
        except OutputDirError:
            raise
        except Exception as err:
            result.errors[c.key] = f"{type(err).__name__}: {err}"
            if is_outage(err):
                result.outage = result.errors[c.key]
            log(f"error {c.key}: {err}")
    result.wall_s = time.perf_counter() - t0
    from recovlm.eval.tables import write_tables
    write_tables(out)
    complete = [k for k, c in cells.items() if len(done[k]) >= c.episodes]
    complete += [c.key for c in suites if c.key in result.cells
                 and result.cells[c.key].get("episodes", 0) >= suite_counts[c.key][0]]
    status = {"episodes_and_trials_run": result.ran_total, "episodes_run": result.ran,
              "trials_run": result.trials, "wall_s": round(result.wall_s, 3),
              "skipped": result.skipped, "errors": result.errors, "complete": sorted(complete)}
    write_json_atomic(out / "status.json", status)
    return result


def _run_inline(jobs: list[dict], opts: BenchOptions, land: Callable, result: BenchResult) -> None:
    limiter = None
    if opts.rpm or opts.tpm:
        from recovlm.eval.ratelimit import RateLimiter
        limiter = RateLimiter(opts.rpm, opts.tpm)
    runner = _EpisodeThread(limiter, threading.Lock())
    try:
        for job in jobs:
            try:
                record = runner.run(job)
            except OutputDirError:
                raise
            except Exception as err:
                result.errors[f"{job['cell']}#{job['index']}"] = f"{type(err).__name__}: {err}"
                if is_outage(err):  # stop: every later model call would meet the same outage
                    result.outage = result.errors[f"{job['cell']}#{job['index']}"]
                    return
                continue
            land(job["cell"], job["index"], record)
    finally:
        runner.close()


def _run_pool(jobs: list[dict], opts: BenchOptions, threads: int, land: Callable,
              result: BenchResult) -> None:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    workers = max(1, min(opts.workers, len(jobs)))
    jq, rq = ctx.Queue(), ctx.Queue()
    for job in jobs:
        jq.put(job)
    for _ in range(workers * threads):
        jq.put(None)
    rpm = opts.rpm / workers if opts.rpm else None
    tpm = opts.tpm / workers if opts.tpm else None
    stop = ctx.Event()
    procs = [ctx.Process(target=_worker_main,
                         args=(jq, rq, threads, rpm, tpm, os.getpid(), stop),
                         daemon=True) for _ in range(workers)]
    for p in procs:
        p.start()
    pending = len(jobs)
    try:
        while pending:
            try:
                kind, key, index, payload = rq.get(timeout=1.0)
            except queue.Empty:
                if not any(p.is_alive() for p in procs):
                    if stop.is_set():
                        break  # stopped on an outage: the jobs not started stay unrecorded
                    raise RuntimeError(f"all workers exited with {pending} episodes left "
                                       f"(exit codes {[p.exitcode for p in procs]})") from None
                continue
            pending -= 1
            if kind == "ok":
                land(key, index, payload)
            else:
                result.errors[f"{key}#{index}"] = payload.splitlines()[0]
                if kind == "fatal" and not stop.is_set():
                    # stop the sweep: no new episode starts; those in flight finish and land
                    result.outage = result.errors[f"{key}#{index}"]
                    stop.set()
    finally:
        for p in procs:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()


# --------------------------------------------------------------------------- task level
def _repeats(cell: Cell) -> int:
    from recovlm.tasklevel.cli import DEFAULT_REPEATS

    return int(dict(cell.options).get("repeats", DEFAULT_REPEATS))


def suite_trial_counts(cell: Cell, out: Path, resume: bool) -> tuple[int, int]:
    """(samples of a task-level cell: trials x repeats, of which already in its log when
    resuming)."""
    from recovlm.eval.records import read_episodes
    from recovlm.tasklevel.suite import record_key
    from recovlm.tasklevel.trials import trial_keys

    o = dict(cell.options)
    try:
        keys = trial_keys(cell.task, cell.episodes, o.get("structure_sets"), o.get("failures"),
                          seed=cell.seed)
        reps = _repeats(cell)
    except (ValueError, TypeError):
        return 0, 0  # run_task_level reports the cause
    ids = {(f"{cell.task}/{s}/{f.value}/seed{k}", r) for s, f, k in keys for r in range(reps)}
    log = Path(out) / cell.key / "episodes.jsonl"
    done = ({record_key(r) for r in read_episodes(log)} & ids if resume and log.exists()
            else set())
    return len(ids), len(done)


def run_task_level(cell: Cell, out: Path, opts: BenchOptions, cfg: Any,
                   on_trial: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """A lego-pick / lego-place cell through ``recovlm.tasklevel.suite.run_suite`` (same files).

    ``episodes`` is read as the number of trial seeds per (failure type, structure set) and the
    cell's seed as the first one, as ``recovlm run lego-pick --episodes N --seed S`` does (the
    paper: seeds 0-4 x 3 structure sets). A group's ``options`` may hold ``structure_sets``
    and ``failures`` (lists, to run part of a suite), ``replan_rounds``, ``image_max_side``,
    ``judge`` (``rule`` or ``BACKEND:MODEL``; default the cell's model, the rule judge for the
    reference), ``repeats`` (samples per trial conversation) and ``sampling`` (``release`` |
    ``greedy``). Crash safety comes from the suite: each sample is one fsynced line, and
    ``--resume`` runs only the samples not in the log.
    """
    from recovlm.tasklevel.cli import (DEFAULT_REPLAN_ROUNDS, DEFAULT_REPEATS, make_judge,
                                       make_recoverer)
    from recovlm.tasklevel.suite import run_suite

    o = dict(cell.options)
    cache = opts.cache or cfg.cache
    base_url = opts.base_url or cfg.base_url
    mode = opts.cache_mode or cfg.cache_mode or "use"
    timeout = opts.timeout if cell.model is not None else None
    rec = make_recoverer(cell.policy, cell.strategy, cell.model, base_url,
                         Path(cache) if cache else None, mode,
                         replan_rounds=int(o.get("replan_rounds", DEFAULT_REPLAN_ROUNDS)),
                         image_max_side=o.get("image_max_side"), timeout=timeout,
                         sampling=o.get("sampling"))
    judge = make_judge(cell.policy, o.get("judge"), cell.model, base_url,
                       Path(cache) if cache else None, mode, timeout=timeout)
    cell_out = out / cell.key
    cell_out.mkdir(parents=True, exist_ok=True)
    return run_suite(cell.task, rec, seeds=cell.episodes, seed=cell.seed, out=cell_out,
                     resume=opts.resume, structure_sets=o.get("structure_sets"),
                     failures=o.get("failures"), on_trial=on_trial, judge=judge,
                     repeats=int(o.get("repeats", DEFAULT_REPEATS)),
                     identity=cell_identity(cell), variation=cell.variation)


# ------------------------------------------------------------------------------ dry run
@dataclass
class CellEstimate:
    cell: str
    model: str | None
    episodes: int
    steps: int
    queries: int
    images: int
    input_tokens: int
    output_tokens: int
    cost_usd: float | None
    judge_queries: int = 0  # task level: judge calls among ``queries`` (their cost included)
    repeats: int = 1  # task level: samples per trial (``episodes`` counts them all)
    task: str = ""  # the cell's parts, for a table that fits 80 columns
    strategy: str | None = None
    seed: int | None = None  # set when the sweep runs several seeds (part of the cell key)


def queries_per_step(strategy: str | None, n_actions: int) -> tuple[int, int]:
    """(queries, of which carry the images) per step for a prompt strategy, when the first
    step's queries cannot be built (see :func:`first_step_queries`).

    ``original``/``relative``: one query with the images. ``decomposed``/``full``: a Failure
    Detector query, then one Failure Correction query per axis; every one of them attaches
    the camera image(s).
    """
    axes = max(1, n_actions // 2)
    try:
        from recovlm.prompting.strategy import get_strategy
        s = get_strategy(strategy or "full")
        detector, per_axis = s.decompose_detector_corrector, s.decompose_axes
    except Exception:
        detector = per_axis = strategy in ("decomposed", "full")
    corrections = axes if per_axis else 1
    q = corrections + (1 if detector else 0)
    return q, q


@dataclass
class QueryShape:
    """What one query of a step sends: images attached and input tokens (text + images)."""

    name: str
    images: int
    input_tokens: int
    uses_analysis: bool = False
    continues: str | None = None  # the query whose conversation it continues (no new image)


_FIRST_STEP: dict[tuple, list[QueryShape] | None] = {}


def first_step_queries(task: str, strategy: str | None, max_side: int = 768
                       ) -> list[QueryShape] | None:
    """The first step's real queries for (task, strategy), built by the prompting builder as
    ``recovlm prompts`` does (a seeded scene, no model call): each query's images and
    approximate input tokens (:func:`recovlm.eval.ratelimit.estimate_request_tokens`, so the
    conversation context a query carries counts). None when they cannot be built here."""
    key = (task, strategy, max_side)
    if key not in _FIRST_STEP:
        shapes = None
        try:
            from recovlm.eval.ratelimit import estimate_request_tokens
            from recovlm.eval.runner import episode_seeds
            from recovlm.prompting.builder import PromptBuilder, visual_elements_for
            from recovlm.prompting.strategy import get_strategy
            from recovlm.tasks.registry import make_task
            from recovlm.vlm.base import ImagePart

            spec = get_strategy(strategy or "full")
            env = make_task(task, key_visual_elements=visual_elements_for(spec, task))
            try:
                obs = env.reset(episode_seeds(0, 1)[0])
                shapes = [QueryShape(q.name, sum(1 for m in q.messages for p in m.parts
                                                 if isinstance(p, ImagePart)),
                                     estimate_request_tokens(q.messages, max_side),
                                     bool(q.uses_analysis), q.continues)
                          for q in PromptBuilder(env, spec).plan(obs)]
            finally:
                env.close()
        except Exception:
            shapes = None
        _FIRST_STEP[key] = shapes
    return _FIRST_STEP[key]


@dataclass
class TaskLevelEstimate:
    samples: int  # trials x repeats
    queries: int  # the recoverer's turns (the closed-set branch included)
    images: int
    input_tokens: int
    output_tokens: int
    judge: str | None  # the judge's model spec; None: the offline rule judge
    judge_queries: int = 0
    judge_input_tokens: int = 0
    judge_output_tokens: int = 0
    repeats: int = 1
    turns_per_sample: int = 0


def estimate_task_level(c: Cell, per_image: int, output_tokens_per_turn: int = 200,
                        replan_rounds: int | None = None) -> TaskLevelEstimate:
    """What a task-level VLM cell would send, upper bound (every verified replanning round
    used, and a judge call for every sample).

    Samples: structure sets x failure types (incl. success) x seeds x ``repeats``. Turns per
    sample: ``original`` one question, ``decomposed`` one per criterion plus analysis and
    plan; then the structured summary, the closed-set branch and up to ``replan_rounds``
    replans. The two images go with the first turn and every later turn resends the whole
    conversation (system, earlier questions and answers, the images) as its context. The
    judge (``options.judge``, default the cell's model; none for ``rule``) reads one
    text-only prompt with the analysis per sample.
    """
    from types import SimpleNamespace

    from recovlm.skills.failures import FailureType, failure_list_text
    from recovlm.tasklevel.cli import DEFAULT_REPLAN_ROUNDS, DEFAULT_REPEATS
    from recovlm.tasklevel.judge import JudgeCase, is_rule_spec, judge_messages
    from recovlm.tasklevel.trials import task_text, trial_keys
    from recovlm.tasklevel.vlm_recoverer import VLMRecoverer, _fields, prompt

    o = dict(c.options)
    keys = trial_keys(c.task, c.episodes, o.get("structure_sets"), o.get("failures"), seed=c.seed)
    rounds = int(o.get("replan_rounds", DEFAULT_REPLAN_ROUNDS if replan_rounds is None
                       else replan_rounds))
    repeats = int(o.get("repeats", DEFAULT_REPEATS))
    phase = "pick" if c.task == "lego-pick" else "place"
    # the prompts depend on the trial only through these fields: a stand-in is enough
    trial_like = SimpleNamespace(task=task_text(phase, keys[0][0], "green"), phase=phase,
                                 target_color="green")
    rec = VLMRecoverer.__new__(VLMRecoverer)
    rec.strategy = c.strategy or "decomposed"
    fields = _fields(trial_like)  # type: ignore[arg-type]
    texts = [t for _, t in rec.queries(trial_like)]  # type: ignore[arg-type]
    texts.append(prompt("summary").format(**fields))
    branch = prompt("closed_set").format(**fields, failure_list=failure_list_text())
    tok = lambda t: len(t) // 4 + 5  # noqa: E731  (as estimate_request_tokens counts text)
    context = tok(prompt("system")) + 2 * per_image
    inp = 0
    for t in texts:  # each turn sends everything so far plus its question
        context += tok(t)
        inp += context
        context += output_tokens_per_turn  # its answer joins the history
    inp += context + tok(branch)  # the branch: the whole conversation plus its question
    for t in [prompt("replan").format(reason="x" * 120)] * rounds:
        context += tok(t)
        inp += context
        context += output_tokens_per_turn
    turns = len(texts) + 1 + rounds
    n = len(keys) * repeats
    spec = o.get("judge", c.model)
    judge = None if spec is None or is_rule_spec(spec) else str(spec)
    est = TaskLevelEstimate(n, n * turns, 2 * n, n * inp, n * turns * output_tokens_per_turn,
                            judge, repeats=repeats, turns_per_sample=turns)
    if judge is not None:
        sample = JudgeCase(truth=FailureType.PICK_MULTIPLE_WRONG_COLOR, phase=phase,
                           target_color="green", task=trial_like.task,
                           analysis="x" * (4 * output_tokens_per_turn))
        j_in = sum(tok(str(m.parts[0])) for m in judge_messages(sample))
        est.judge_queries, est.judge_input_tokens = n, n * j_in
        est.judge_output_tokens = n * 60
    return est


def estimate_plan(plan: Plan, max_side: int = 768, output_tokens_per_query: int = 150,
                  text_tokens_per_query: int = 350) -> list[CellEstimate]:
    """What a sweep would send: an upper bound (every episode uses every step; task level:
    every replanning round). Motion cells: the first step's real queries, built offline by
    the prompting builder, times the steps; task-level cells: :func:`estimate_task_level`.
    ``episodes`` of a task-level row is its number of trials and ``steps`` its turns per trial."""
    from recovlm.eval.ratelimit import _image_tokens
    from recovlm.tasks.registry import get_task_class
    from recovlm.vlm.factory import parse_spec
    from recovlm.vlm.usage import price_for

    def cost_of(model_spec: str | None, inp: int, outp: int) -> float | None:
        model = parse_spec(model_spec)[1] if model_spec else ""
        price = price_for(model) if model else None
        return None if price is None else (inp * price["input"] + outp * price["output"]) / 1e6

    rows = []
    for c in plan.runnable:
        if c.policy not in ("vlm", "openvla") or (c.task_level and c.policy != "vlm"):
            continue
        parts = {"task": c.task, "strategy": c.strategy, "seed": c.seed if c.multi_seed else None}
        if c.task_level:
            o = dict(c.options)
            side = o.get("image_max_side") or max_side
            s = min(1.0, side / 640)
            per_image = _image_tokens(int(640 * s), int(480 * s))
            e = estimate_task_level(c, per_image)
            cost = cost_of(c.model, e.input_tokens, e.output_tokens)
            if e.judge is not None:
                jc = cost_of(e.judge, e.judge_input_tokens, e.judge_output_tokens)
                cost = None if cost is None or jc is None else cost + jc
            rows.append(CellEstimate(c.key, c.model, e.samples,
                                     e.turns_per_sample + (1 if e.judge else 0),
                                     e.queries + e.judge_queries, e.images,
                                     e.input_tokens + e.judge_input_tokens,
                                     e.output_tokens + e.judge_output_tokens, cost,
                                     judge_queries=e.judge_queries, repeats=e.repeats, **parts))
            continue
        cls = get_task_class(c.task)
        steps = cls.protocol.max_steps
        world = getattr(cls, "image_size", None) or (480, 640)
        h, w = world
        s = min(1.0, max_side / max(h, w))
        per_image = _image_tokens(int(w * s), int(h * s))
        n_cams = len(cls.cameras)
        if c.policy == "openvla":
            q, qi = 1, 1
            rows.append(CellEstimate(c.key, "openvla", c.episodes, steps, q * steps * c.episodes,
                                     qi * steps * c.episodes, 0, 0, 0.0, **parts))
            continue
        shapes = first_step_queries(c.task, c.strategy, max_side)
        if shapes:
            per_step_img = sum(x.images for x in shapes)
            per_step_in = sum(x.input_tokens + (output_tokens_per_query if x.uses_analysis else 0)
                              for x in shapes)
            q = len(shapes)
        else:  # the builder is not available here: every query attaches every camera image
            q, qi = queries_per_step(c.strategy, len(cls.protocol.actions))
            per_step_img = qi * n_cams
            per_step_in = q * text_tokens_per_query + per_step_img * per_image
        n_q = q * steps * c.episodes
        n_img = per_step_img * steps * c.episodes
        inp = per_step_in * steps * c.episodes
        outp = n_q * output_tokens_per_query
        rows.append(CellEstimate(c.key, c.model, c.episodes, steps, n_q, n_img, inp, outp,
                                 cost_of(c.model, inp, outp), **parts))
    return rows


# ------------------------------------------------------------------------------ CLI glue
class UserError(RuntimeError):
    """Something the user can fix (config, output folder, options): one clear line."""


def _split(text: str | None) -> list[str] | None:
    return [t.strip() for t in text.split(",") if t.strip()] if text else None


def _short_count(n: int) -> str:
    """``950``, ``9950``, ``12.8k``, ``891k``, ``1.67M``: a count in five characters."""
    if n < 10_000:
        return str(n)
    if n < 1_000_000:
        return f"{n / 1000:.3g}k"
    return f"{n / 1e6:.3g}M"


def _compact_table(title: str | None, **kw: Any) -> Any:
    """A rich table without vertical rules or outer padding, so that its names and counts
    fit 80 columns."""
    from rich import box
    from rich.table import Table

    return Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1), collapse_padding=True,
                 pad_edge=False, title_justify="left", **kw)


def _usd(cost: float | None) -> str:
    return "?" if cost is None else f"{cost:.2f}"


def print_estimate(rows: list[CellEstimate], console: Any) -> None:
    """The dry run's cost table, one per model, a row per cell named by its task and
    strategy (never cut) and counts in five characters: readable at 80 columns."""
    console.print("[bold]dry run: the calls, images, tokens and cost of the model cells[/] "
                  "(upper bound: every step, and every replanning round, used)")
    by_model: dict[str, list[CellEstimate]] = {}
    for r in rows:
        by_model.setdefault(str(r.model or "-"), []).append(r)
    for model, group in by_model.items():
        table = _compact_table(f"model {model}")
        table.add_column("task", no_wrap=True)
        table.add_column("strategy", overflow="fold", min_width=8)
        for col in ("eps", "steps", "calls", "judge", "imgs", "in", "out", "USD"):
            table.add_column(col, justify="right", no_wrap=True)
        for r in group:
            task = r.task or r.cell
            if r.seed is not None:
                task += f" s{r.seed}"
            table.add_row(task, r.strategy or "-",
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


def step_structure(shapes: list[QueryShape]) -> list[str]:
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


def print_structure(plan: Plan, console: Any) -> None:
    """Per motion (task, strategy) with a model: the requests of one step, in order, which
    carry images and which continue an earlier turn (the paper's per-axis summary turns)."""
    table = _compact_table("query structure of one step (motion cells with a model)")
    table.add_column("task", no_wrap=True)
    table.add_column("strategy", no_wrap=True)
    table.add_column("n", justify="right")
    table.add_column("requests of one step, in order", overflow="fold")
    seen: set[tuple[str, str | None]] = set()
    for c in plan.runnable:
        if c.policy != "vlm" or c.task_level or (c.task, c.strategy) in seen:
            continue
        seen.add((c.task, c.strategy))
        shapes = first_step_queries(c.task, c.strategy)
        if not shapes:
            continue
        table.add_row(c.task, str(c.strategy), str(len(shapes)), "\n".join(step_structure(shapes)))
    if seen:
        console.print(table)


def cli_bench(config: str, out: Path, *, workers: int = 1, max_concurrency: int = 8,
              rpm: float | None = None, tpm: float | None = None, resume: bool = False,
              dry_run: bool = False, tasks: str | None = None, policies: str | None = None,
              frames: bool | None = None, base_url: str | None = None, cache: Any = None,
              cache_mode: str | None = None, openvla_url: str | None = None,
              timeout: float | None = None, console: Any = None) -> BenchResult | None:
    from rich.console import Console

    from recovlm.eval.config import ConfigError, load_plan

    console = console or Console()
    if workers < 1 or max_concurrency < 1:
        raise UserError("--workers and --max-concurrency must be at least 1")
    if (rpm is not None and rpm <= 0) or (tpm is not None and tpm <= 0):
        raise UserError("--rpm and --tpm must be positive")
    if timeout is not None and not timeout > 0:
        raise UserError("--timeout must be a positive number of seconds")
    from recovlm.vlm.urls import URLError, check_url
    try:
        plan = load_plan(config, _split(tasks), _split(policies))
        for url, name in ((base_url, "--base-url"), (openvla_url, "--openvla-url"),
                          (plan.config.base_url, "base_url in the config")):
            if url is not None:
                check_url(url, name)
    except (ConfigError, URLError) as err:
        raise UserError(str(err)) from None
    for line in plan.merged:
        console.print(f"[yellow]merged[/] {line}")
    for c in plan.skipped:
        console.print(f"[yellow]skip[/] {c.key}: {c.skip}")
    if dry_run:
        rows = estimate_plan(plan)
        print_structure(plan, console)
        print_estimate(rows, console)
        console.print("images: attached per request (motion: counted from the first step's real "
                      "queries; task level: the reference and observation images, resent with "
                      "the history of every later turn, which the input tokens include)")
        console.print(f"{len(plan.runnable)} runnable cells, {len(plan.skipped)} skipped; "
                      "nothing was sent (dry run)")
        return None
    if not plan.runnable:
        raise UserError(f"{plan.source}: no runnable cell (all {len(plan.cells)} skipped)")
    cache_file = cache or plan.config.cache
    if cache_file and any(c.model for c in plan.runnable):  # check it once, here: one line
        from recovlm.vlm.base import VLMError
        from recovlm.vlm.cache import ResponseCache
        try:
            ResponseCache(cache_file, cache_mode or plan.config.cache_mode or "use").close()
        except (VLMError, ValueError) as err:
            raise UserError(str(err)) from None
    opts = BenchOptions(workers=workers, max_concurrency=max_concurrency, rpm=rpm, tpm=tpm,
                        resume=resume, save_frames=frames, base_url=base_url,
                        cache=str(cache) if cache else None, cache_mode=cache_mode,
                        openvla_url=openvla_url, timeout=timeout)
    from recovlm.eval.progress import progress_for

    progress = progress_for(console, "bench")
    left: dict[str, int] = {}
    try:
        with progress:
            result = run_bench(plan, Path(out), opts, on_cells=left.update,
                               on_start=lambda total, already: progress.start(total, already, left),
                               on_episode=lambda k, r: progress.advance(k), log=lambda m: None)
    except OutputDirError as err:
        raise UserError(str(err)) from None
    console.print((Path(out) / "tables.md").read_text(encoding="utf-8"), markup=False)
    for key, msg in result.errors.items():
        from rich.markup import escape
        console.print(f"[red]error[/] {escape(key)}: {escape(msg)}")
    console.print(f"{result.ran} episodes and {result.trials} trials run in {result.wall_s:.1f} s; "
                  f"results in {out}/ "
                  f"(tables.md, table_*.csv, one folder per cell); `recovlm report {out}` for the report")
    return result
