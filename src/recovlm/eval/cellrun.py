"""The one way records are written: lock, identity, resume, append, summarise, for every kind
of job (:mod:`recovlm.eval.kinds`).

A :class:`CellLog` is one cell's folder: opened against the cell's identity (a resume must
mean the same run, see :mod:`recovlm.eval.outdir`), its log read (a torn last line cut, the
first copy of a key kept), the jobs it still lacks listed; each finished job's record is
appended once and fsynced (:func:`~recovlm.eval.records.append_episode`), and
``summary.json`` is written atomically from the records in job order. :func:`drive` runs the
pending jobs of any number of cells through one executor and lands what comes back;
:func:`run_cell` is a one-cell run (``recovlm run``, :func:`recovlm.tasklevel.suite.run_suite`)
and :class:`recovlm.eval.bench.Sweep` a many-cell one, so the integrity rules of
``docs/reliability.md`` are kept in this one place.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from recovlm.eval.executors.base import EpisodeResult, Executor
from recovlm.eval.kinds import CellPlan, job_kind
from recovlm.eval.outdir import OutputDirError, lock_output
from recovlm.eval.records import EpisodeRecord, TrialRecord, append_episode, write_json_atomic
from recovlm.eval.runner import open_run

#: called after each record lands in its log: (the job, its record)
OnLand = Callable[[Any, dict[str, Any]], None]


class CellLog:
    """One cell's ``episodes.jsonl`` and ``summary.json`` (the caller holds the folder's
    lock): what it holds, what it lacks, and the one place that appends to it."""

    def __init__(self, plan: CellPlan, resume: bool) -> None:
        self.plan, self.kind = plan, job_kind(plan.kind)
        self.log = Path(plan.out) / "episodes.jsonl"
        self.done: dict[Hashable, dict[str, Any]] = {}
        for record in open_run(plan.out, plan.identity, resume, plan.save_frames):
            try:
                key = self.kind.key(record)
            except ValueError as err:
                raise OutputDirError(f"{self.log} {err}; choose another --out") from None
            self.done.setdefault(key, record)  # the first copy wins
        check = getattr(self.kind, "check_resumed", None)
        if check is not None:
            check(plan, self.done)
        self.pending = [job for job in plan.jobs if job.key not in self.done]
        self.left = {job.key for job in self.pending}  # keys this plan still lacks
        self.summary: dict[str, Any] | None = None

    def land(self, record: dict[str, Any]) -> bool:
        """Append a finished job's record, unless its key is in the log already (never
        twice); True when it was appended."""
        key = self.kind.key(record)
        if key in self.done:
            return False
        if self.kind.record not in (EpisodeRecord, TrialRecord):
            record = {**record, "record_kind": self.kind.name}  # read with its own model
        append_episode(self.log, record)
        self.done[key] = record
        self.left.discard(key)
        return True

    @property
    def complete(self) -> bool:
        return not self.left

    def records(self) -> list[dict[str, Any]]:
        """The cell's records in job order (records of keys this plan does not have, such
        as episodes past a smaller ``--episodes``, are left out)."""
        return [self.done[job.key] for job in self.plan.jobs if job.key in self.done]

    def summarize(self) -> dict[str, Any]:
        self.summary = self.kind.summarize(self.plan, self.records())
        write_json_atomic(Path(self.plan.out) / "summary.json", self.summary)
        return self.summary


@dataclass
class Outcome:
    """What :func:`drive` did: summaries of the cells with records, errors by job, the
    outage that stopped it, and records landed by kind."""

    summaries: dict[str, dict[str, Any]] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    outage: str | None = None
    landed: collections.Counter[str] = field(default_factory=collections.Counter)


def job_label(job: Any) -> str:
    key = job.key
    return f"{job.cell}#{'/r'.join(map(str, key)) if isinstance(key, tuple) else key}"


def drive(logs: dict[str, CellLog], executor_for: Callable[[list[Any]], Executor],
          on_land: OnLand | None = None, strict: bool = False,
          on_running: Callable[[int], None] | None = None) -> Outcome:
    """Run the pending jobs of ``logs`` (by cell key) in one executor (``executor_for(jobs)``)
    and land each record as it comes; a cell's summary is written when it completes, and at
    the end for every cell that has records.

    An error is the job's (kept in ``errors``; the others go on) unless it is ``fatal`` (an
    outage: nothing new starts, what is in flight lands, then it stops). With ``strict``
    (a one-cell run) the first error stops the run and is raised once what finished
    meanwhile has landed. ``on_running(slots)``: how many jobs the executor runs at once."""
    outcome = Outcome()
    jobs = [job for log in logs.values() for job in log.pending]
    failed: EpisodeResult | None = None
    if jobs:
        with executor_for(jobs) as executor:
            executor.submit(jobs)
            if on_running and getattr(executor, "capacity", None):  # (Ray's: not known yet)
                on_running(executor.capacity)
            for res in executor.results():
                if res.ok:
                    _land(logs[res.job.cell], res, outcome, on_land)
                    continue
                if strict:
                    failed = failed or res
                    executor.cancel()
                    continue
                outcome.errors[job_label(res.job)] = res.error or ""
                if res.fatal and outcome.outage is None:
                    outcome.outage = res.error
                    executor.cancel()
    if failed is not None:
        raise failed.exception or RuntimeError(failed.error)
    for key, log in logs.items():
        if log.done and log.summary is None:
            outcome.summaries[key] = log.summarize()
    return outcome


def _land(log: CellLog, res: EpisodeResult, outcome: Outcome, on_land: OnLand | None) -> None:
    if res.record is None or not log.land(res.record):
        return
    outcome.landed[res.job.kind] += 1
    if on_land:  # the record as the log holds it (tagged with its kind, when it has one)
        on_land(res.job, log.done[log.kind.key(res.record)])
    if log.complete:
        outcome.summaries[log.plan.key] = log.summarize()


def run_cell(plan: CellPlan, executor_for: Callable[[list[Any]], Executor], resume: bool = False,
             on_land: OnLand | None = None,
             on_start: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """One cell, locked for the run: its pending jobs through ``executor_for(jobs)``, its
    summary returned. ``on_start(jobs, already)`` is called once the folder is open; the
    first error stops the run and is raised (the records landed before it are kept, and
    ``resume`` runs the rest)."""
    with lock_output(plan.out):
        log = CellLog(plan, resume)
        if on_start:
            on_start(len(plan.jobs), len(plan.jobs) - len(log.pending))
        drive({plan.key: log}, executor_for, on_land, strict=True)
        return log.summary if log.summary is not None else log.summarize()
