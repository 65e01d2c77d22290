"""The task-level trial sample as a kind of job (:mod:`recovlm.eval.kinds`): one sample of
one trial of ``lego-pick`` or ``lego-place`` (a failure type, a structure set, a trial seed,
a repeat), answered by a recoverer, graded (D, A by the judge, P) and, by default, its plan
executed in physics (R).

A :class:`TrialJob` runs anywhere a motion episode does: inline, in a worker process's
threads, on a Ray actor. It renders its trial (or reads it from the trial cache; the render
and the plan's execution hold the process's GL lock), and asks the recoverer built from its
:class:`RecovererSpec` (one per worker thread and cell, behind the worker's rate limiter and
response cache), or the recoverer object a Python caller handed
:func:`recovlm.tasklevel.suite.run_suite`. Its record is a
:class:`~recovlm.eval.records.TrialRecord`, identified by trial id and repeat.

A sweep cell's ``episodes`` is read as the number of trial seeds per (failure type,
structure set) and its seed as the first one, as ``recovlm run lego-pick --episodes N --seed
S`` does (the paper: seeds 0-4 x 3 structure sets). A group's ``options`` may hold
``structure_sets`` and ``failures`` (lists, to run part of a suite), ``replan_rounds``,
``image_max_side``, ``judge`` (``rule`` or ``BACKEND:MODEL``; default the cell's model, the
rule judge for the reference), ``repeats`` (samples per trial conversation) and ``sampling``
(``release`` | ``greedy``).

:func:`run_suite` is a suite run from Python (and ``recovlm run lego-pick``): a one-cell
run of these jobs through the harness's one log.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from recovlm.eval.config import TASK_LEVEL_OPTIONS
from recovlm.eval.kinds import CellPlan, Metric, Worker, cache_file
from recovlm.eval.records import TrialRecord, is_trial
from recovlm.eval.wiring import cell_endpoint, cell_identity, wrap_policy_client
from recovlm.skills.failures import FailureType
from recovlm.vlm.options import ModelOptions

if TYPE_CHECKING:
    from recovlm.eval.config import BenchConfig, Cell
    from recovlm.eval.options import BenchOptions


@dataclass(frozen=True)
class RecovererSpec:
    """How a worker builds a cell's recoverer and its judge (plain data: it crosses to
    worker processes and Ray actors); see :func:`recovlm.tasklevel.recoverers.make_recoverer`."""

    policy: str
    strategy: str | None
    model: dict[str, Any]  # ModelOptions fields; ``cache`` a path
    replan_rounds: int
    sampling: str | None = None
    judge: str | None = None

    def build(self, worker: Worker) -> tuple[Any, Any]:
        """(recoverer, judge), their model clients behind the worker's rate limiter."""
        from .recoverers import make_judge, make_recoverer

        model = worker.model_options(self.model)
        rec = make_recoverer(self.policy, self.strategy, model, replan_rounds=self.replan_rounds,
                             sampling=self.sampling)
        judge = make_judge(self.policy, self.judge, model)
        for user in (rec, judge):
            wrap_policy_client(user, worker.limiter)
        return rec, judge


@dataclass(frozen=True)
class TrialJob:
    """One sample of one trial of a suite cell."""

    kind: ClassVar[str] = "task-level"
    cell: str
    suite: str
    structure_set: str
    failure: str
    trial_seed: int
    repeat: int
    recoverer: Any = field(compare=False)  # a RecovererSpec, or a recoverer object
    judge: Any = field(default=None, compare=False)  # with a recoverer object: its judge
    execute: bool = True
    variation: str = "clean"
    trials_root: str | None = None

    @property
    def key(self) -> tuple[str, int]:
        from .trials import trial_id

        return trial_id(self.suite, self.structure_set, FailureType(self.failure),
                         self.trial_seed), self.repeat

    @property
    def uses_model(self) -> bool:
        if isinstance(self.recoverer, RecovererSpec):
            from .judge import is_rule_spec

            judge = self.recoverer.judge
            return self.recoverer.policy == "vlm" or not (judge is None or is_rule_spec(judge))
        return getattr(self.recoverer, "model", None) is not None

    @property
    def model_cache(self) -> tuple[str, str | None] | None:
        return cache_file(self.recoverer.model) if isinstance(self.recoverer, RecovererSpec) \
            else None


class TaskLevelKind:
    """Task-level trial samples, graded D / A / P and executed (R)."""

    name = "task-level"
    record = TrialRecord
    options = TASK_LEVEL_OPTIONS  # the group options its cells take
    metrics = (
        Metric("detection", "rate"), Metric("analysis", "rate"),
        Metric("analysis_closed", "rate"), Metric("planning", "rate"),
        Metric("planning_minimal", "rate"), Metric("planning_verified", "rate"),
        Metric("recovered", "rate"), Metric("recovered_verified", "rate"),
        Metric("agreement", "rate"), Metric("false_alarm", "rate", higher_is_better=False),
    )

    def plan(self, cell: "Cell", out: Path, opts: "BenchOptions", cfg: "BenchConfig"
             ) -> CellPlan:
        """A sweep cell's samples (ValueError, said in one line, for options that do not
        name a part of the suite)."""
        from .recoverers import DEFAULT_REPLAN_ROUNDS

        o = dict(cell.options)
        model = cell_model_options(cell, opts, cfg)
        spec = RecovererSpec(cell.policy, cell.strategy, model.model_dump(exclude_none=True),
                             int(o.get("replan_rounds", DEFAULT_REPLAN_ROUNDS)),
                             o.get("sampling"), o.get("judge"))
        rec, judge = spec.build(Worker())  # checks the options here, before any job runs
        identity = cell_identity(cell, cell_endpoint(cell, opts, cfg.base_url))
        return suite_plan(cell.task, spec, cell.episodes, Path(out) / cell.key, rec, judge,
                          identity=identity, seed=cell.seed, repeats=cell_repeats(cell),
                          structure_sets=o.get("structure_sets"), failures=o.get("failures"),
                          variation=cell.variation, key=cell.key)

    def run(self, job: TrialJob, worker: Worker) -> dict[str, Any]:
        """Render (or read) the trial, answer it, grade it, execute its plan: its record."""
        from .execution import grade_execution
        from .suite import answer_sample, sample_record
        from .trials import generate_trial

        rec, judge = self._recoverer(job, worker)
        with worker.gl_turn():
            trial = generate_trial(job.suite, job.structure_set, job.failure, job.trial_seed,
                                   root=Path(job.trials_root) if job.trials_root else None,
                                   variation=job.variation)
        t0 = time.perf_counter()
        outcome, metrics, info = answer_sample(trial, job.repeat, rec, judge)
        if job.execute:
            with worker.gl_turn():
                exec_metrics, info["execution"] = grade_execution(trial, outcome)
            metrics.update(exec_metrics)
        return sample_record(trial, rec, outcome, metrics, info, time.perf_counter() - t0,
                             repeat=job.repeat)

    @staticmethod
    def _recoverer(job: TrialJob, worker: Worker) -> tuple[Any, Any]:
        if not isinstance(job.recoverer, RecovererSpec):
            return job.recoverer, job.judge
        return worker.keep(("recoverer", job.cell), lambda: job.recoverer.build(worker))

    def estimate(self, cell: "Cell", max_side: int, output_tokens_per_query: int,
                 parts: dict[str, Any]) -> Any:
        """The dry run's row of a VLM cell (None for the reference, which calls no model)."""
        if cell.policy != "vlm":
            return None
        from .estimate import task_level_row
        return task_level_row(cell, max_side, parts)

    def predicted_type(self, record: dict[str, Any]) -> str:
        """The failure type a record's recoverer named (what the report's confusion and its
        browser show)."""
        from .suite import record_prediction
        return record_prediction(record)

    def execution_gif(self, meta: Path, plan: list[str], path: Path, width: int,
                      frame_s: float) -> None:
        """The report's GIF of a trial's plan executed (:func:`.execution.execution_gif`)."""
        from .execution import execution_gif
        execution_gif(meta, plan, path, width, frame_s)

    def key(self, record: dict[str, Any]) -> Hashable:
        if not is_trial(record):
            raise ValueError("holds motion episodes, not task-level trials")
        return str(record["trial"]), int(record.get("repeat") or 0)

    def summarize(self, plan: CellPlan, records: list[dict[str, Any]]) -> dict[str, Any]:
        from .suite import summarize_suite

        times = [float(r["trial_generation_s"]) for r in records
                 if r.get("trial_generation_s") is not None]
        meta = {**plan.meta, "generation_s_per_trial":
                round(sum(times) / len(times), 3) if times else None}
        return summarize_suite(plan.context["suite"], records, meta)


TASK_LEVEL = TaskLevelKind()


def cell_repeats(cell: "Cell") -> int:
    from .recoverers import DEFAULT_REPEATS

    return int(dict(cell.options).get("repeats", DEFAULT_REPEATS))


def cell_model_options(cell: "Cell", opts: "BenchOptions", cfg: "BenchConfig") -> ModelOptions:
    """The cell's model with the sweep's transport: ``base_url``, ``cache`` and ``cache_mode``
    from the command line, else the config; ``timeout`` and ``retry_budget`` from the command
    line, for model cells; ``image_max_side`` from the group's options."""
    transport = opts.model
    uses_model = cell.model is not None
    return ModelOptions.build(
        spec=cell.model, base_url=transport.base_url or cfg.base_url,
        cache=transport.cache or cfg.cache,
        cache_mode=transport.cache_mode or cfg.cache_mode or "use",
        timeout=transport.timeout if uses_model else None,
        retry_budget=transport.retry_budget if uses_model else None,
        image_max_side=dict(cell.options).get("image_max_side"))


def suite_plan(suite: str, recoverer: Any, seeds: int, out: Path, rec: Any, judge: Any, *,
               identity: dict[str, Any], seed: int = 0, repeats: int = 1,
               structure_sets: list[str] | None = None, failures: list[Any] | None = None,
               variation: str = "clean", trials_root: Path | None = None,
               execute: bool = True, mode: dict[str, Any] | None = None,
               key: str | None = None) -> CellPlan:
    """A suite run as a cell: every (structure set, failure type, trial seed) sample,
    ``repeats`` times each, in table order. ``recoverer`` is what the jobs carry (a
    :class:`RecovererSpec`, or the recoverer object itself for in-process runs, with
    ``judge``); ``rec`` and ``judge`` are the built recoverer and judge, for the summary's
    meta."""
    from .trials import SUITES, cache_dir, suite_failures, trial_keys

    if suite not in SUITES:
        raise ValueError(f"unknown task-level suite {suite!r}; choose from {sorted(SUITES)}")
    if failures:
        foreign = [FailureType(f).value for f in failures
                   if FailureType(f) not in suite_failures(suite)]
        if foreign:
            raise ValueError(f"failure type(s) {foreign} are not in {suite}; choose from "
                             f"{[f.value for f in suite_failures(suite)]}")
    keys = trial_keys(suite, seeds, structure_sets, failures, seed=seed)
    root = str(trials_root or cache_dir())
    carried_judge = None if isinstance(recoverer, RecovererSpec) else judge
    jobs = [TrialJob(key or out.name, suite, s, f.value, k, rep, recoverer, carried_judge,
                     execute, variation, root)
            for s, f, k in keys for rep in range(repeats)]
    meta = {"policy": rec.name, "strategy": rec.strategy, "model": rec.model,
            "variation": variation, "judge": judge.name, "repeats": repeats,
            "mode": {"strategy": rec.strategy, "judge": judge.name, "repeats": repeats,
                     "sampling": getattr(rec, "sampling", None),
                     "closed_set": getattr(rec, "closed_set_source", None), **(mode or {})},
            "executed": execute, "seed": seed, "seeds": seeds,
            "trial_seeds": list(range(seed, seed + seeds)),
            "structure_sets": sorted({s for s, _, _ in keys}),
            **({"endpoint": identity["endpoint"]} if identity.get("endpoint") else {})}
    return CellPlan("task-level", key or out.name, Path(out), identity, meta, jobs,
                    context={"suite": suite})


def run_suite(suite: str, recoverer: Any, seeds: int = 5, out: Path | str = "runs/latest",
              resume: bool = False, *, seed: int = 0, structure_sets: list[str] | None = None,
              failures: list[Any] | None = None, trials_root: Path | None = None,
              on_trial: Callable[[dict], None] | None = None, judge: Any = None,
              repeats: int = 1, mode: dict[str, Any] | None = None,
              identity: dict[str, Any] | None = None, execute: bool = True,
              workers: int = 1, variation: str = "clean", concurrency: int = 1,
              on_start: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run and grade every (failure type incl. success, structure set, trial seed) trial of
    ``suite``, ``repeats`` times each (A by ``judge``, default the offline rule judge): a
    one-cell run of task-level jobs through the one log (:func:`~recovlm.eval.cellrun.run_cell`).
    Up to ``concurrency`` samples run at once in threads; with ``workers`` > 1 in worker
    processes (``recoverer`` and ``judge`` must then pickle). The records do not depend on
    either (the log holds them as they finished, the summary in trial order). Trial seeds:
    ``seed .. seed + seeds - 1``. ``resume`` keeps the samples in ``out/episodes.jsonl`` and
    runs the rest; a resume must have the same ``identity`` (default: suite, recoverer,
    strategy, model, first seed, judge; repeats may grow). ``mode`` goes into the summary;
    with ``execute`` each plan is also executed in physics (R, :mod:`.execution`). A model
    outage (a :class:`~recovlm.vlm.base.VLMError` other than a parse failure) stops the run
    with the samples in flight unrecorded; any other error is recorded with its trial.
    ``on_start(samples, already)`` is called once the folder is open.
    """
    from recovlm.eval.cellrun import run_cell
    from recovlm.eval.executors.local import InlineExecutor, ProcessExecutor
    from recovlm.eval.runner import run_identity
    from recovlm.sim.variation import check_level

    from .judge import RuleJudge
    from .trials import SUITES

    if suite not in SUITES:
        raise ValueError(f"unknown task-level suite {suite!r}; choose from {sorted(SUITES)}")
    for name, value in (("workers", workers), ("concurrency", concurrency), ("repeats", repeats)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive whole number, got {value!r}")
    variation = check_level(variation)
    judge = judge if judge is not None else RuleJudge()
    out = Path(out)
    log = out / "episodes.jsonl"
    if log.exists() and log.stat().st_size and not resume:
        raise FileExistsError(f"{log} exists; pass resume=True (--resume) or choose another --out")
    identity = identity or run_identity(
        {"task": suite, "policy": recoverer.name, "strategy": recoverer.strategy,
         "model": recoverer.model}, seed,
        {"judge": judge.name, "variation": None if variation == "clean" else variation},
        kind="task-level")
    plan = suite_plan(suite, recoverer, seeds, out, recoverer, judge, identity=identity,
                      seed=seed, repeats=repeats, structure_sets=structure_sets,
                      failures=failures, variation=variation, trials_root=trials_root,
                      execute=execute, mode=mode)

    def executor_for(jobs: list) -> Any:
        if workers > 1:
            return ProcessExecutor(workers, max(1, math.ceil(concurrency / workers)))
        return InlineExecutor(threads=concurrency)
    return run_cell(plan, executor_for, resume,
                    on_land=(lambda _job, r: on_trial(r)) if on_trial else None,
                    on_start=on_start)
