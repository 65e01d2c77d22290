"""``recovlm bench``: a sweep of run cells from a config, many episodes in flight, crash-safe.

Layout of ``--out DIR``::

    DIR/bench.json                       the plan: config, cells, skipped cells and why
    DIR/<task>__<policy>__<strategy>__<model>/episodes.jsonl, summary.json, frames/
    DIR/table_I.md, table_I.csv, ...     written by recovlm.eval.tables
    DIR/report.html, report.md           written by ``recovlm report DIR``

Execution: the sweep (:class:`Sweep`) owns every file that more than one episode touches. It
turns the motion cells into typed :class:`~recovlm.eval.executors.EpisodeJob` s and hands them to
an executor (:mod:`recovlm.eval.executors`: inline, worker processes with episode threads, or
actors on a Ray cluster; ``--executor`` or the config's ``executor:`` chooses, and the folder
is the same whichever wrote it);
each finished episode comes back as an ``EpisodeResult``, and the sweep appends its record to the
cell's ``episodes.jsonl`` (fsynced per episode) and rewrites ``summary.json`` atomically when
the cell is complete. Frames are written by the worker into the episode's own folder, which no
other episode touches. Task-level cells run through their suite (:mod:`recovlm.eval.suite_cell`).
The parts: :mod:`~recovlm.eval.options` (options and result), :mod:`~recovlm.eval.wiring` (a
cell's identity and policy options), :mod:`~recovlm.eval.executors`,
:mod:`~recovlm.eval.suite_cell`, :mod:`~recovlm.eval.estimate` (the dry run's cost model); the
command line's tables are in :mod:`recovlm.cli`.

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
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from recovlm.eval.config import Cell, Plan
from recovlm.eval.executors import EpisodeJob, EpisodeResult, make_executor
from recovlm.eval.options import BenchOptions, BenchResult
from recovlm.eval.outdir import lock_output
from recovlm.eval.records import append_episode, write_json_atomic
from recovlm.eval.runner import (OutputDirError, episode_record, episode_seeds,
                                 finished_episodes, is_outage, open_run, write_summary)
from recovlm.eval.suite_cell import run_task_level, suite_trial_counts
from recovlm.eval.wiring import cell_endpoint, cell_identity, cell_meta, policy_options

__all__ = ["BenchOptions", "BenchResult", "Sweep", "run_bench"]

#: called after each episode or trial lands in its log: (cell key, record)
OnEpisode = Callable[[str, dict[str, Any]], None]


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
              on_episode: OnEpisode | None = None,
              on_start: Callable[[int, int], None] | None = None,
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
        return Sweep(plan, out, opts, on_episode).run(on_start, on_cells)


class Sweep:
    """One sweep of ``plan`` into ``out`` (whose lock the caller holds): it alone writes the
    cell logs, summaries, ``bench.json`` and ``status.json``; ``result`` is what it did."""

    def __init__(self, plan: Plan, out: Path, opts: BenchOptions,
                 on_episode: OnEpisode | None = None):
        self.plan, self.out, self.opts, self.on_episode = plan, out, opts, on_episode
        self.result = BenchResult(out)
        self.motion = {c.key: c for c in plan.runnable if not c.task_level}
        self.suites = [c for c in plan.runnable if c.task_level]
        self.done: dict[str, dict[int, dict[str, Any]]] = {}  # cell -> index -> record
        self.suite_counts: dict[str, tuple[int, int]] = {}  # cell -> (samples, already done)
        self.meta: dict[str, dict[str, Any]] = {}  # cell -> its meta with its endpoint

    def run(self, on_start: Callable[[int, int], None] | None = None,
            on_cells: Callable[[dict[str, int]], None] | None = None) -> BenchResult:
        t0 = time.perf_counter()
        self.result.skipped.update({c.key: c.skip or "" for c in self.plan.skipped})
        self._write_plan()
        jobs = [job for c in self.motion.values() for job in self._open_cell(c)]
        self.suite_counts = {c.key: suite_trial_counts(c, self.out, self.opts.resume)
                             for c in self.suites}
        if on_cells:
            on_cells(self.left())
        if on_start:
            total = (sum(c.episodes for c in self.motion.values())
                     + sum(n for n, _ in self.suite_counts.values()))
            to_run = len(jobs) + sum(n - d for n, d in self.suite_counts.values())
            on_start(total, total - to_run)
        with self._physics() as pool:
            if jobs:
                self._run_jobs(jobs)
            for key, c in self.motion.items():  # finished earlier (resume) or partly failed
                if key not in self.result.cells and self.done[key]:
                    self.result.cells[key] = write_summary(self.out / key, self.done[key],
                                                           c.episodes, c.seed,
                                                           self.meta.get(key, c.meta))
            for c in self.suites:
                self._run_suite(c, pool)
        self.result.wall_s = time.perf_counter() - t0
        from recovlm.eval.tables import write_tables
        write_tables(self.out)
        self._write_status()
        return self.result

    def left(self) -> dict[str, int]:
        """Episodes or trials left to run, per cell."""
        return {**{k: c.episodes - len(self.done[k]) for k, c in self.motion.items()},
                **{k: n - d for k, (n, d) in self.suite_counts.items()}}

    def _write_plan(self) -> None:
        write_json_atomic(self.out / "bench.json", {
            "config": self.plan.config.model_dump(), "source": self.plan.source,
            "cells": [{**asdict(c), "key": c.key, "options": dict(c.options)}
                      for c in self.plan.cells],
            "options": self.opts.as_json()})

    def _open_cell(self, cell: Cell) -> list[EpisodeJob]:
        """Open the cell's folder (checked against its identity), read what it holds, and
        return the jobs of the episodes it still lacks."""
        cfg = self.plan.config
        save = cfg.save_frames if self.opts.save_frames is None else self.opts.save_frames
        cell_out = self.out / cell.key
        endpoint = cell_endpoint(cell, self.opts, cfg.base_url)
        self.meta[cell.key] = cell_meta(cell, endpoint)
        open_run(cell_out, cell_identity(cell, endpoint), self.opts.resume, bool(save))
        self.done[cell.key] = finished_episodes(cell_out, cell.seed, cell.episodes)
        options = policy_options(cell, self.opts, {"base_url": cfg.base_url, "cache": cfg.cache,
                                                   "cache_mode": cfg.cache_mode})
        return [EpisodeJob(cell.key, cell.task, cell.policy, options, i, s, str(cell_out),
                           bool(save), cell.variation)
                for i, s in enumerate(episode_seeds(cell.seed, cell.episodes))
                if i not in self.done[cell.key]]

    def _run_jobs(self, jobs: list[EpisodeJob]) -> None:
        cfg = self.plan.config
        opts = replace(self.opts, executor=self.opts.executor or cfg.executor,
                       address=self.opts.address or cfg.address)
        with make_executor(opts, jobs) as executor:
            executor.submit(jobs)
            for res in executor.results():
                if res.ok:
                    self.land(res)
                    continue
                self.result.errors[f"{res.job.cell}#{res.job.index}"] = res.error or ""
                if res.fatal and self.result.outage is None:
                    # stop: no new episode starts; those in flight finish and land
                    self.result.outage = res.error
                    executor.cancel()

    def land(self, res: EpisodeResult) -> None:
        """Append a finished episode to its cell's log (once), and write the cell's summary
        when it is complete."""
        key, index = res.job.cell, res.job.index
        c = self.motion[key]
        if index in self.done[key] or res.record is None:
            return  # never twice
        record = episode_record(index, res.record, self.meta.get(key, c.meta))
        append_episode(self.out / key / "episodes.jsonl", record)
        self.done[key][index] = record
        self.result.ran += 1
        if self.on_episode:
            self.on_episode(key, record)
        if len(self.done[key]) >= c.episodes:
            self.result.cells[key] = write_summary(self.out / key, self.done[key], c.episodes,
                                                   c.seed, self.meta.get(key, c.meta))

    def _trial_landed(self, key: str, record: dict[str, Any]) -> None:
        self.result.trials += 1
        if self.on_episode:
            self.on_episode(key, record)

    @contextlib.contextmanager
    def _physics(self):
        """The physics workers of the task-level cells, one pool for all of them: local
        worker processes (``--workers`` above 1), or Ray tasks on the cluster (``--executor
        ray``). Started before the motion episodes and handed every cell's trials to render at
        once, so they render while the motion episodes run (no core idles at a cell's tail),
        and kept for the plans' execution. None otherwise (everything in this process)."""
        executor = self.opts.executor or self.plan.config.executor or "local"
        if not self.suites or (executor == "local" and self.opts.workers <= 1):
            yield None
            return
        from recovlm.eval.suite_cell import suite_render_keys
        from recovlm.tasklevel.suite import physics_pool, render_trial_job

        if executor == "ray":
            from recovlm.eval.executors.ray import RayPhysicsPool

            pool = RayPhysicsPool(self.opts.address or self.plan.config.address)
        else:
            pool = physics_pool(self.opts.workers)
        try:
            for c in self.suites:  # errors surface when the cell runs; nothing waits here
                for key in suite_render_keys(c):
                    pool.submit(render_trial_job, key)
            yield pool
        finally:
            pool.shutdown(cancel_futures=True)

    def _run_suite(self, c: Cell, pool: Any = None) -> None:
        if self.result.outage:
            self.result.errors[c.key] = ("not run: the sweep stopped on an outage "
                                         f"({self.result.outage})")
            return
        try:
            self.result.cells[c.key] = run_task_level(
                c, self.out, self.opts, self.plan.config,
                on_trial=lambda r, k=c.key: self._trial_landed(k, r), pool=pool)
        except OutputDirError:
            raise
        except Exception as err:
            self.result.errors[c.key] = f"{type(err).__name__}: {err}"
            if is_outage(err):
                self.result.outage = self.result.errors[c.key]

    def _write_status(self) -> None:
        r = self.result
        complete = [k for k, c in self.motion.items() if len(self.done[k]) >= c.episodes]
        complete += [c.key for c in self.suites if c.key in r.cells
                     and r.cells[c.key].get("episodes", 0) >= self.suite_counts[c.key][0]]
        write_json_atomic(self.out / "status.json", {
            "episodes_and_trials_run": r.ran_total, "episodes_run": r.ran,
            "trials_run": r.trials, "wall_s": round(r.wall_s, 3), "skipped": r.skipped,
            "errors": r.errors, "complete": sorted(complete)})
