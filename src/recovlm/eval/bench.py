"""``recovlm bench``: a sweep of run cells from a config, many episodes in flight, crash-safe.

Layout of ``--out DIR``::

    DIR/bench.json                       the plan: config, cells, skipped cells and why
    DIR/<task>__<policy>__<strategy>__<model>/episodes.jsonl, summary.json, frames/
    DIR/table_I.md, table_I.csv, ...     written by recovlm.eval.tables
    DIR/report.html, report.md           written by ``recovlm report DIR``

Execution: the sweep (:class:`Sweep`) owns every file that more than one job touches. Every
cell is jobs of one kind (:mod:`recovlm.eval.kinds`: motion episodes, task-level trial
samples); the kind turns the cell into a plan of typed jobs, and all the cells' jobs go to one
executor (:mod:`recovlm.eval.executors`: inline, worker processes with threads for model
calls, or actors on a Ray cluster; ``--executor`` or the config's ``executor:`` chooses, and
the folder is the same whichever wrote it), behind one rate limiter and one response cache.
Each finished job comes back as an ``EpisodeResult``, and the sweep appends its record to the
cell's ``episodes.jsonl`` (fsynced per record) and rewrites ``summary.json`` atomically when
the cell is complete, through the one log of :mod:`recovlm.eval.cellrun`. Frames are written
by the worker into the episode's own folder, which no other episode touches. The parts:
:mod:`~recovlm.eval.options` (options and result), :mod:`~recovlm.eval.wiring` (a cell's
identity and policy options), :mod:`~recovlm.eval.kinds`, :mod:`~recovlm.eval.cellrun`,
:mod:`~recovlm.eval.executors`, :mod:`~recovlm.eval.estimate` (the dry run's cost model); the
command line's tables are in :mod:`recovlm.cli.show`.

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

from recovlm.eval.cellrun import CellLog, drive
from recovlm.eval.config import Cell, Plan
from recovlm.eval.executors import make_executor
from recovlm.eval.kinds import job_kind
from recovlm.eval.options import BenchOptions, BenchResult
from recovlm.eval.outdir import lock_output
from recovlm.eval.records import write_json_atomic
from recovlm.eval.runner import OutputDirError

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
              on_cells: Callable[[dict[str, int]], None] | None = None,
              on_running: Callable[[int], None] | None = None) -> BenchResult:
    """Run every runnable cell of ``plan`` under ``out``; returns summaries per cell.

    ``on_start(total, already_done)`` is called once with the job counts (after
    ``on_cells(left)``, the episodes or trials left per cell); ``on_episode`` after each
    record lands in its log; ``on_running(slots)`` once the executor has its jobs, with how
    many it runs at once.
    """
    opts = opts or BenchOptions()
    out = Path(out)
    _check_out(out, plan, opts.resume)
    with lock_output(out), contextlib.ExitStack() as cell_locks:
        for c in plan.runnable:  # a `run` into one cell folder is refused too
            cell_locks.enter_context(lock_output(out / c.key))
        sweep = Sweep(plan, out, opts, on_episode)
        sweep.on_running = on_running
        return sweep.run(on_start, on_cells)


class Sweep:
    """One sweep of ``plan`` into ``out`` (whose locks the caller holds): it alone writes the
    cell logs, summaries, ``bench.json`` and ``status.json``; ``result`` is what it did."""

    def __init__(self, plan: Plan, out: Path, opts: BenchOptions,
                 on_episode: OnEpisode | None = None):
        self.plan, self.out, self.opts, self.on_episode = plan, out, opts, on_episode
        self.result = BenchResult(out)
        self.logs: dict[str, CellLog] = {}  # cell -> its log, for the cells that can run
        self.on_running: Callable[[int], None] | None = None

    def run(self, on_start: Callable[[int, int], None] | None = None,
            on_cells: Callable[[dict[str, int]], None] | None = None) -> BenchResult:
        t0 = time.perf_counter()
        self.result.skipped.update({c.key: c.skip or "" for c in self.plan.skipped})
        self._write_plan()
        for c in self.plan.runnable:
            self._open_cell(c)
        if on_cells:
            on_cells(self.left())
        if on_start:
            total = sum(len(log.plan.jobs) for log in self.logs.values())
            on_start(total, total - sum(len(log.pending) for log in self.logs.values()))
        cfg = self.plan.config
        opts = replace(self.opts, executor=self.opts.executor or cfg.executor,
                       address=self.opts.address or cfg.address)
        outcome = drive(self.logs, lambda jobs: make_executor(opts, jobs), self._landed,
                        on_running=self.on_running)
        self.result.cells.update(outcome.summaries)
        self.result.errors.update(outcome.errors)
        self.result.outage = outcome.outage
        if outcome.outage:
            for key, log in self.logs.items():
                if not log.done and log.pending:
                    self.result.errors.setdefault(
                        key, f"not run: the sweep stopped on an outage ({outcome.outage})")
        self.result.wall_s = time.perf_counter() - t0
        from recovlm.eval.tables import write_tables
        write_tables(self.out)
        self._write_status()
        return self.result

    def left(self) -> dict[str, int]:
        """Jobs (episodes, trial samples) left to run, per cell."""
        return {key: len(log.pending) for key, log in self.logs.items()}

    def _write_plan(self) -> None:
        write_json_atomic(self.out / "bench.json", {
            "config": self.plan.config.model_dump(), "source": self.plan.source,
            "cells": [{**asdict(c), "key": c.key, "options": dict(c.options)}
                      for c in self.plan.cells],
            "options": self.opts.as_json()})

    def _open_cell(self, cell: Cell) -> None:
        """The cell's plan from its kind, and its folder opened (checked against its
        identity); a cell whose options name nothing runnable is an error of its own."""
        try:
            plan = job_kind(cell.kind).plan(cell, self.out, self.opts, self.plan.config)
        except (ValueError, TypeError) as err:
            self.result.errors[cell.key] = f"{type(err).__name__}: {err}"
            return
        self.logs[cell.key] = CellLog(plan, self.opts.resume)

    def _landed(self, job: Any, record: dict[str, Any]) -> None:
        self.result.by_kind[job.kind] = self.result.by_kind.get(job.kind, 0) + 1
        if job.kind == "motion":
            self.result.ran += 1
        else:
            self.result.trials += 1
        if self.on_episode:
            self.on_episode(job.cell, record)

    def _write_status(self) -> None:
        r = self.result
        complete = [key for key, log in self.logs.items() if log.complete]
        write_json_atomic(self.out / "status.json", {
            "episodes_and_trials_run": r.ran_total, "episodes_run": r.ran,
            "trials_run": r.trials, "run_by_kind": r.by_kind, "wall_s": round(r.wall_s, 3), "skipped": r.skipped,
            "errors": r.errors, "complete": sorted(complete)})
