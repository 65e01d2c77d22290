"""Run a task-level suite (``lego-pick`` or ``lego-place``) with a recoverer and score D / A / P.

Each trial is one record in ``DIR/episodes.jsonl`` (task, policy, strategy, seed, structure
set, failure type, metrics, the recoverer's turns and answers, image paths, ground truth);
``DIR/summary.json`` holds the rates with Wilson intervals (:func:`summarize_metric`), the
per-failure-type counts like the paper's Table III, and the paper's own GPT-4o numbers beside
them. ``detection``/``analysis``/``planning`` are over the failure trials (as in the paper);
``false_alarm`` is over the success trials (a failure reported where there is none).

Seeds: a suite run with ``seed`` S and ``seeds`` N runs trial seeds S .. S+N-1 for every
(structure set, failure type); the default (0, 5) is the paper's 3 sets x 5 seeds = 15 trials
per type. Each record holds its trial seed, and ``summary.json`` the seed range.

Metrics per trial (:mod:`recovlm.skills.grading` defines them): ``detection``,
``analysis`` (the judge's verdict on the free-text analysis, :mod:`.judge`),
``analysis_closed`` (the failure id the recoverer picked from the list), ``planning`` (the
paper's P: the plan rebuilds the reference), ``planning_minimal`` (P without irrelevant
extra skills) and ``planning_verified`` (P after verified replanning).

Each record also holds ``predicted_failure_type``, the closed-set id the recoverer named,
normalised so that it equals the true type exactly when ``analysis_closed`` is 1 (see
:func:`predicted_failure_type`); ``summary.json`` has the confusion counts.

Repeats: with ``repeats`` N every trial's conversation is sampled N times (record field
``repeat``, 0 .. N-1; a record is identified by trial id and repeat). Rates and counts are
over every sample (n = trials x N); ``per_repeat`` gives each metric's rate per repeat with
its mean, standard deviation and range, the spread the paper's 15 = 3 x 5 samples hide.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Protocol

from pydantic import BaseModel, Field

from recovlm.eval.records import append_episode, is_trial, write_json_atomic
from recovlm.eval.records import record_key as records_key
from recovlm.eval.stats import summarize_metric
from recovlm.skills.failures import FAILURES, FailureType
from recovlm.skills.grading import CaseSummary, grade_summary

from .judge import Judge, JudgeCase, RuleJudge
from .trials import (SUITES, Trial, failure_name, generate_trial, suite_failures, trial_id,
                     trial_keys)

#: the per-trial rates of a suite, in table order
RATE_COLUMNS = ("detection", "analysis", "analysis_closed", "planning", "planning_minimal",
                "planning_verified", "recovered", "recovered_verified", "agreement")

#: the columns that come from executing the plans in physics (:mod:`.execution`)
EXECUTED_COLUMNS = ("recovered", "recovered_verified", "agreement")

def paper_table3() -> dict[str, tuple[int, int, int]]:
    """Paper Table III, GPT-4o with the optimized prompt: D / A / P out of 15 trials each, by
    failure id, read from ``recovlm/eval/paper_results.yaml`` (the one copy of the paper's
    numbers; an entry's first alias is its failure id)."""
    from recovlm.eval.tables import paper_results

    return {t["aliases"][0]: (t["D"], t["A"], t["P"])
            for t in paper_results()["table_III"]["failure_types"]}


class TrialOutcome(BaseModel):
    """What a recoverer returns for one trial."""

    summary: CaseSummary | None  # None: no usable answer (graded as a miss)
    turns: list[dict[str, Any]] = Field(default_factory=list)
    initial_plan: list[str] | None = None  # before verified replanning, when it ran
    replans: list[dict[str, Any]] = Field(default_factory=list)
    analysis_text: str | None = None  # the free-text analysis the judge grades
    extra: dict[str, Any] = Field(default_factory=dict)
    error: str | None = None


class Recoverer(Protocol):
    name: str  # policy id: reference | vlm
    strategy: str | None
    model: str | None

    def run_trial(self, trial: Trial, repeat: int = 0) -> TrialOutcome: ...


def predicted_failure_type(summary: CaseSummary | None) -> str:
    """The failure type a summary names, for confusion matrices.

    ``no_answer``: no usable summary. ``none``: it said there is no failure (detected false,
    type none). A failure id, or ``other``: it said there is a failure and named that type.
    A summary that contradicts itself (detected with type none, or not detected with a
    failure type) is ``other``. So the prediction equals the true type exactly when the
    analysis score is 1, on failure and success trials alike.
    """
    if summary is None:
        return "no_answer"
    ft = str(summary.failure_type)
    if not summary.detected:
        return "none" if ft == "none" else "other"
    return "other" if ft == "none" else ft


def judge_case(trial: Trial, outcome: TrialOutcome) -> JudgeCase:
    text = outcome.analysis_text
    if not text and outcome.summary is not None:
        text = outcome.summary.reason
    return JudgeCase(truth=trial.failure, analysis=text or "", phase=trial.phase,
                     target_color=trial.target_color, task=trial.task)


def grade_outcome(trial: Trial, outcome: TrialOutcome, judge: Judge | None = None
                  ) -> tuple[dict[str, float], dict[str, Any]]:
    """Metrics of one trial, and the grading details for the record.

    ``judge`` grades the free-text analysis (A); it is asked only when the detection was
    right (A is 0 otherwise). Without a judge, A is the closed-set score."""
    sc = trial.scenario()
    if outcome.summary is None:
        m = {k: 0.0 for k in RATE_COLUMNS}
        info: dict[str, Any] = {"plan_reason": "no valid summary"}
    else:
        verdict = None
        said_failure = outcome.summary.detected
        rule: dict[str, Any] | None = None
        if judge is not None and said_failure == (trial.failure is not FailureType.NONE):
            case = judge_case(trial, outcome)
            result = judge.grade(case)
            verdict = bool(result.correct)
            info_judge: dict[str, Any] | None = result.record()
            if not isinstance(judge, RuleJudge):  # the offline judge beside it, for agreement
                r = RuleJudge().grade(case)
                rule = {"correct": r.correct, "predicted": r.predicted}
        elif judge is not None:
            verdict, info_judge = False, {"judge": judge.name, "correct": None,
                                          "explanation": "not asked: the detection was wrong"}
        else:
            info_judge = None
        final = grade_summary(outcome.summary, trial.failure, sc, analysis=verdict)
        first_plan = outcome.initial_plan if outcome.initial_plan is not None else outcome.summary.plan
        first = grade_summary(outcome.summary.model_copy(update={"plan": first_plan}),
                              trial.failure, sc, analysis=verdict)
        m = {"detection": float(final.detection), "analysis": float(final.analysis),
             "analysis_closed": float(final.analysis_closed),
             "planning": float(first.planning), "planning_minimal": float(first.planning_minimal),
             "planning_verified": float(final.planning)}
        info = {"plan_reason": first.plan_reason, "minimal_reason": first.minimal_reason,
                "verified_plan_reason": final.plan_reason}
        if info_judge is not None:
            info["judge"] = info_judge
        if rule is not None:
            info["rule_judge"] = rule
    if trial.failure is FailureType.NONE:
        said_failure = outcome.summary is None or outcome.summary.detected
        m = {"false_alarm": float(said_failure), **m}
    return m, info


def _record(trial: Trial, rec: Recoverer, outcome: TrialOutcome, metrics: dict, info: dict,
            wall_s: float, repeat: int = 0) -> dict[str, Any]:
    ref, obs = trial.image_paths()
    return {
        "task": trial.suite, "policy": rec.name, "strategy": rec.strategy, "model": rec.model,
        "variation": trial.variation, "seed": trial.seed, "structure_set": trial.structure_set,
        "failure_type": trial.failure.value, "trial": trial.id, "repeat": repeat,
        "metrics": metrics, "analysis_text": outcome.analysis_text,
        "predicted_failure_type": predicted_failure_type(outcome.summary),
        "summary": outcome.summary.model_dump() if outcome.summary else None,
        "initial_plan": outcome.initial_plan, "replans": outcome.replans,
        "grading": info, "error": outcome.error, "extra": outcome.extra,
        "turns": outcome.turns,
        "images": {"reference": str(ref), "observation": str(obs)},
        "ground_truth": {"failure_type": trial.failure.value, "state": trial.state.model_dump(),
                         "reference": trial.reference.model_dump()},
        "trial_generation_s": trial.generation_s, "wall_s": round(wall_s, 3),
    }


def _rate_name(k: str) -> str:
    """Every suite column is a rate (Wilson interval): summarize it under a rate name."""
    return {"analysis_closed": "analysis", "planning_minimal": "planning",
            "planning_verified": "planning", "recovered_verified": "recovered"}.get(k, k)


def record_key(r: dict[str, Any]) -> tuple[str, int]:
    """A record's identity: trial id and repeat (older records: repeat 0)."""
    key = records_key(r)
    if not isinstance(key, tuple):
        raise ValueError(f"a motion episode (index {key}) is not a task-level trial")
    return key


def sample_counts(suite: str, seeds: int, seed: int = 0, structure_sets: list[str] | None = None,
                  failures: list[FailureType] | None = None, repeats: int = 1,
                  log: Path | None = None, resume: bool = False) -> tuple[int, int]:
    """(samples a suite run has: trials x repeats, of which already in ``log`` when resuming):
    what a progress display needs before the first trial runs."""
    from recovlm.eval.records import read_episodes

    ids = {(trial_id(suite, s, f, k), r)
           for s, f, k in trial_keys(suite, seeds, structure_sets, failures, seed=seed)
           for r in range(repeats)}
    done = ({record_key(r) for r in read_episodes(log) if is_trial(r)} & ids
            if resume and log is not None and log.exists() else set())
    return len(ids), len(done)


def spread(values: list[float]) -> dict[str, Any]:
    """Mean, sample standard deviation and range of per-repeat rates."""
    n = len(values)
    if not n:
        return {"rates": [], "mean": None, "sd": None, "min": None, "max": None}
    mean = sum(values) / n
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return {"rates": [round(v, 4) for v in values], "mean": round(mean, 4), "sd": round(sd, 4),
            "min": round(min(values), 4), "max": round(max(values), 4)}


def per_repeat(records: list[dict], columns: tuple[str, ...] = RATE_COLUMNS) -> dict[str, Any]:
    """metric -> spread of its rate over the repeats (each repeat: the rate over its records)."""
    reps = sorted({int(r.get("repeat") or 0) for r in records})
    out: dict[str, Any] = {}
    for k in columns:
        rates = []
        for rep in reps:
            vals = [r["metrics"].get(k) for r in records if int(r.get("repeat") or 0) == rep]
            vals = [float(v) for v in vals if v is not None]
            if vals:
                rates.append(sum(vals) / len(vals))
        out[k] = spread(rates)
    return out


def summarize_suite(suite: str, records: list[dict], meta: dict[str, Any]) -> dict[str, Any]:
    failures = [r for r in records if r["failure_type"] != "none"]
    ok = [r for r in records if r["failure_type"] == "none"]

    def column(rs: list[dict], k: str) -> list[float]:
        return [r["metrics"][k] for r in rs if k in r["metrics"]]  # older records lack some

    metrics = {k: summarize_metric(_rate_name(k), column(failures, k)) for k in RATE_COLUMNS}
    metrics["false_alarm"] = summarize_metric("false_alarm", column(ok, "false_alarm"))
    metrics["success_analysis"] = summarize_metric("analysis", column(ok, "analysis"))
    metrics["success_recovered"] = summarize_metric("recovered", column(ok, "recovered"))
    metrics["success_agreement"] = summarize_metric("agreement", column(ok, "agreement"))
    repeats = sorted({int(r.get("repeat") or 0) for r in records})
    rows = []
    for f in suite_failures(suite):
        rs = [r for r in records if r["failure_type"] == f.value]
        row = {"failure_type": f.value, "number": FAILURES[f].number, "name": failure_name(f),
               "n": len(rs)}
        for k in RATE_COLUMNS:  # None: not measured (e.g. run without executing plans)
            vals = column(rs, k)
            row[k] = int(sum(vals)) if vals or k not in EXECUTED_COLUMNS else None
        if len(repeats) > 1:
            row["per_repeat"] = {k: [int(sum(column([r for r in rs if int(r.get("repeat") or 0)
                                                     == rep], k))) for rep in repeats]
                                 for k in RATE_COLUMNS}
        if f is FailureType.NONE:
            row["false_alarm"] = int(sum(r["metrics"]["false_alarm"] for r in rs))
        else:
            d, a, p = paper_table3()[f.value]
            row["paper_gpt4o_optimized"] = {"detection": d, "analysis": a, "planning": p, "n": 15}
        rows.append(row)
    judge_errors = sum(1 for r in records if ((r.get("grading") or {}).get("judge") or {})
                       .get("error"))
    agreement = judge_agreement(records)
    disagreements = [d for r in records
                     for d in ((r.get("grading") or {}).get("execution") or {})
                     .get("disagreements", [])]
    return {**meta, "task": suite, "episodes": len(records), "failure_trials": len(failures),
            "success_trials": len(ok), "repeats_run": len(repeats), "metrics": metrics,
            "per_repeat": per_repeat(failures), "per_failure_type": rows,
            "confusion": confusion_counts(suite, records),
            "errors": sum(1 for r in records if r.get("error")), "judge_errors": judge_errors,
            "disagreements": disagreements,
            **({"judge_agreement": agreement} if agreement is not None else {})}


def judge_agreement(records: list[dict]) -> dict[str, Any] | None:
    """Where a model judged A, how often the offline rule judge, given the same analysis,
    gave the same verdict: ``{"agree": k, "n": n, "rate": k / n}``; ``None`` if it never ran."""
    pairs = [(g["judge"].get("correct"), g["rule_judge"].get("correct"))
             for r in records for g in [r.get("grading") or {}]
             if g.get("rule_judge") and (g.get("judge") or {}).get("correct") is not None]
    if not pairs:
        return None
    agree = sum(1 for a, b in pairs if bool(a) == bool(b))
    return {"agree": agree, "n": len(pairs), "rate": agree / len(pairs)}


def record_prediction(record: dict[str, Any]) -> str:
    """``predicted_failure_type`` of a record; older records: derived from their summary."""
    if record.get("predicted_failure_type") is not None:
        return str(record["predicted_failure_type"])
    s = record.get("summary")
    try:
        summary = CaseSummary.model_validate(s) if s else None
    except ValueError:  # pydantic's ValidationError: a summary that is not one, no answer
        summary = None
    return predicted_failure_type(summary)


def confusion_counts(suite: str, records: list[dict]) -> dict[str, dict[str, int]]:
    """true failure type -> predicted type -> count (types in the paper's order)."""
    out: dict[str, dict[str, int]] = {f.value: {} for f in suite_failures(suite)}
    for r in records:
        row = out.setdefault(r["failure_type"], {})
        p = record_prediction(r)
        row[p] = row.get(p, 0) + 1
    return out


def run_suite(suite: str, recoverer: Recoverer, seeds: int = 5, out: Path | str = "runs/latest",
              resume: bool = False, *, seed: int = 0, structure_sets: list[str] | None = None,
              failures: list[FailureType] | None = None, trials_root: Path | None = None,
              on_trial: Callable[[dict], None] | None = None, judge: Judge | None = None,
              repeats: int = 1, mode: dict[str, Any] | None = None,
              identity: dict[str, Any] | None = None, execute: bool = True,
              workers: int = 1, variation: str = "clean",
              pool: Executor | None = None, concurrency: int = 1) -> dict[str, Any]:
    """Run every (failure type incl. success, structure set, trial seed) trial of ``suite``,
    ``repeats`` times each, and grade it (A by ``judge``; default the offline rule judge).
    Up to ``concurrency`` samples are answered and graded at once, in threads (a model's
    latency is the slow part of a VLM cell; ``bench --max-concurrency``); the records, and
    their order in the log, are the same at any concurrency.

    The trial seeds are ``seed .. seed + seeds - 1``. With ``resume``, samples already in
    ``out/episodes.jsonl`` are kept (the first copy of a trial id and repeat wins) and only
    the rest run. ``mode`` (how the cell ran: sampling, judge...) goes into the summary.
    With ``execute`` (the default) every plan is also executed by the simulated arm from the
    trial's failure state (:func:`.execution.grade_execution`: R, and whether the verifier
    predicted the physical outcome). With ``workers`` > 1 the physics runs in that many worker
    processes: the missing trials are rendered there first, and each plan's execution is
    handed to them while the recoverer goes on with the next trial (records still land in
    trial order). ``pool`` (from :func:`physics_pool`) is a pool of such workers to use
    instead of starting one: a sweep shares one between its suite cells and starts it early,
    so the workers render the trials while the motion episodes run. ``out`` is locked for the run, and a resume must have the same ``identity`` (default:
    suite, recoverer, strategy, model, first seed, judge; see :mod:`recovlm.eval.outdir`);
    the number of repeats is not part of it, so a resume may add repeats.
    A model outage (:class:`~recovlm.vlm.base.VLMError` other than a parse failure), in the
    recoverer or the judge, stops the run with the trial in flight unrecorded; any other error
    is recorded with its trial.
    """
    if suite not in SUITES:
        raise ValueError(f"unknown task-level suite {suite!r}; choose from {sorted(SUITES)}")
    for name, value in (("workers", workers), ("concurrency", concurrency)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive whole number, got {value!r}")
    from recovlm.sim.variation import check_level
    variation = check_level(variation)
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be a positive whole number, got {repeats!r}")
    judge = judge if judge is not None else RuleJudge()
    from recovlm.eval.outdir import lock_output
    from recovlm.eval.runner import run_identity

    out = Path(out)
    log = out / "episodes.jsonl"
    if log.exists() and log.stat().st_size and not resume:
        raise FileExistsError(f"{log} exists; pass resume=True (--resume) or choose another --out")
    identity = identity or run_identity(
        {"task": suite, "policy": recoverer.name, "strategy": recoverer.strategy,
         "model": recoverer.model}, seed,
        {"judge": judge.name, "variation": None if variation == "clean" else variation},
        kind="task-level")
    with lock_output(out):
        return _run_suite(suite, recoverer, seeds, out, resume, seed, structure_sets, failures,
                          trials_root, on_trial, identity, judge, repeats, mode, execute,
                          workers, variation, pool, concurrency)


def _run_suite(suite: str, recoverer: Recoverer, seeds: int, out: Path, resume: bool, seed: int,
               structure_sets: list[str] | None, failures: list[FailureType] | None,
               trials_root: Path | None, on_trial: Callable[[dict], None] | None,
               identity: dict[str, Any], judge: Judge, repeats: int,
               mode: dict[str, Any] | None, execute: bool = True,
               workers: int = 1, variation: str = "clean",
               shared: Executor | None = None, concurrency: int = 1) -> dict[str, Any]:
    from recovlm.eval.runner import open_run

    done = _resumed_samples(out, open_run(out, identity, resume), resume)
    if failures:
        foreign = [FailureType(f).value for f in failures if FailureType(f) not in suite_failures(suite)]
        if foreign:
            raise ValueError(f"failure type(s) {foreign} are not in {suite}; choose from "
                             f"{[f.value for f in suite_failures(suite)]}")
    keys = trial_keys(suite, seeds, structure_sets, failures, seed=seed)
    pool = shared or (physics_pool(workers) if workers > 1 else None)
    run = _SuiteRun(out / "episodes.jsonl", recoverer, judge, on_trial, execute, pool,
                    concurrency)
    try:
        if pool is not None:  # render the missing trials in the workers, all at once
            list(pool.map(render_trial_job, [(suite, s, f, k, trials_root, variation)
                                             for s, f, k in keys]))
        run.trials(suite, keys, repeats, done, trials_root, variation)
    finally:
        if pool is not None and pool is not shared:
            pool.shutdown(cancel_futures=True)
    meta = {"policy": recoverer.name, "strategy": recoverer.strategy, "model": recoverer.model,
            "variation": variation, "judge": judge.name, "repeats": repeats,
            "mode": {"strategy": recoverer.strategy, "judge": judge.name, "repeats": repeats,
                     "sampling": getattr(recoverer, "sampling", None),
                     "closed_set": getattr(recoverer, "closed_set_source", None), **(mode or {})},
            "executed": execute, "seed": seed, "seeds": seeds, "trial_seeds": list(range(seed, seed + seeds)),
            "structure_sets": sorted({s for s, _, _ in keys}),
            "generation_s_per_trial": _mean([r.get("trial_generation_s") for r in run.records]),
            **({"endpoint": identity["endpoint"]} if identity.get("endpoint") else {})}
    summary = summarize_suite(suite, run.records, meta)
    write_json_atomic(out / "summary.json", summary)
    return summary


def _resumed_samples(out: Path, existing: list[dict], resume: bool
                     ) -> dict[tuple[str, int], dict]:
    """The samples a resumed suite already holds, by (trial id, repeat); a log of motion
    episodes is refused."""
    from recovlm.eval.outdir import OutputDirError

    done: dict[tuple[str, int], dict] = {}
    for r in (existing if resume else []):
        if not is_trial(r):
            raise OutputDirError(f"{out / 'episodes.jsonl'} holds motion episodes, not "
                                 "task-level trials; choose another --out")
        done.setdefault(record_key(r), r)
    return done


def _is_outage(err: Exception) -> bool:
    """A model outage (or auth, a replay miss): fatal for the suite, the sample unrecorded;
    a parse failure is the model's answer and is recorded."""
    from recovlm.vlm.base import ParseError, VLMError

    return isinstance(err, VLMError) and not isinstance(err, ParseError)


class _SuiteRun:
    """One suite's samples in trial order. Up to ``concurrency`` samples are answered and
    graded at once in threads (the recoverer and the judge hold no per-trial state); a plan's
    execution goes to the ``pool``'s physics workers as soon as its answer is in, or, without
    a pool, runs here as the sample lands. A sample lands in the log as soon as it and every
    sample before it are complete, so the log's order and records do not depend on the
    concurrency, and an error or an outage keeps what landed before it (a resume runs the
    rest; the samples in flight are not recorded)."""

    def __init__(self, log: Path, recoverer: Recoverer, judge: Judge,
                 on_trial: Callable[[dict], None] | None, execute: bool,
                 pool: Executor | None, concurrency: int = 1) -> None:
        self.log, self.recoverer, self.judge, self.on_trial = log, recoverer, judge, on_trial
        self.execute, self.pool, self.concurrency = execute, pool, concurrency
        self.records: list[dict] = []
        self.pending: deque[tuple[int, Future, Trial, int]] = deque()

    def trials(self, suite: str, keys: list, repeats: int, done: dict[tuple[str, int], dict],
               trials_root: Path | None, variation: str) -> None:
        threads = ThreadPoolExecutor(self.concurrency, thread_name_prefix="recovlm-trial")
        try:
            for s, f, k in keys:
                trial = generate_trial(suite, s, f, k, root=trials_root, variation=variation)
                for rep in range(repeats):
                    if (trial.id, rep) in done:
                        self.records.append(done[trial.id, rep])
                    else:
                        self.records.append({})
                        self.pending.append((len(self.records) - 1,
                                             threads.submit(self.answer, trial, rep), trial, rep))
                        self.flush(block=False)
            self.flush(block=True)
        except BaseException:
            try:  # what finished before the error is kept (a resume then skips it)
                while self.pending and self.pending[0][1].done():
                    self.land_head()
            except BaseException:
                pass
            raise
        finally:
            threads.shutdown(wait=False, cancel_futures=True)

    def answer(self, trial: Trial, rep: int) -> tuple[TrialOutcome, dict, dict, float, Future | None]:
        """Answer and grade one sample (in a thread); hand its plan to the pool's workers."""
        from .execution import grade_execution

        t0 = time.perf_counter()
        try:
            outcome = (self.recoverer.run_trial(trial, repeat=rep) if rep
                       else self.recoverer.run_trial(trial))
        except Exception as e:  # one broken trial is recorded, the run goes on
            if _is_outage(e):
                raise
            outcome = TrialOutcome(summary=None, error=f"{type(e).__name__}: {e}")
        try:
            metrics, info = grade_outcome(trial, outcome, self.judge)
        except Exception as e:
            if _is_outage(e):
                raise
            # the judge failed otherwise: A unknown, scored 0, the error recorded
            metrics, info = grade_outcome(trial, outcome, _FailedJudge(self.judge.name, e))
        executing = (self.pool.submit(grade_execution, trial, outcome)
                     if self.execute and self.pool is not None else None)
        return outcome, metrics, info, t0, executing

    def flush(self, block: bool) -> None:
        """Land the complete samples at the head of the queue (all of them with ``block``)."""
        while self.pending and (block or self._ready(self.pending[0][1])):
            self.land_head()

    @staticmethod
    def _ready(answering: Future) -> bool:
        if not answering.done():
            return False
        if answering.exception() is not None:
            return True  # raises when it lands
        executing = answering.result()[4]
        return executing is None or executing.done()

    def land_head(self) -> None:
        """Wait for the first sample in the queue (its answer, then its plan's execution)
        and write it to the log."""
        from .execution import grade_execution

        i, answering, trial, rep = self.pending.popleft()
        outcome, metrics, info, t0, executing = answering.result()
        if executing is not None:
            exec_metrics, info["execution"] = executing.result()
            metrics.update(exec_metrics)
        elif self.execute:
            exec_metrics, info["execution"] = grade_execution(trial, outcome)
            metrics.update(exec_metrics)
        rec = _record(trial, self.recoverer, outcome, metrics, info, time.perf_counter() - t0,
                      repeat=rep)
        append_episode(self.log, rec)
        self.records[i] = rec
        if self.on_trial:
            self.on_trial(rec)


def physics_pool(workers: int) -> ProcessPoolExecutor:
    """Worker processes for rendering and executing (forked from recovlm's fork server, see
    :mod:`recovlm.eval.executors.forkserver`: never from this process, which may hold a GL
    context that a forked child must not share), with this process's environment."""
    from recovlm.eval.executors.forkserver import adopt_environment, worker_context

    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive whole number, got {workers!r}")
    return ProcessPoolExecutor(workers, mp_context=worker_context(),
                               initializer=adopt_environment, initargs=(dict(os.environ),))


RenderKey = tuple[str, str, FailureType, int, "Path | None", str]


def render_keys(suite: str, seeds: int, seed: int = 0, structure_sets: list[str] | None = None,
                failures: list[FailureType] | None = None, trials_root: Path | None = None,
                variation: str = "clean") -> list[RenderKey]:
    """The trials a suite run needs, as jobs for :func:`render_trial_job`."""
    return [(suite, s, f, k, trials_root, variation)
            for s, f, k in trial_keys(suite, seeds, structure_sets, failures, seed=seed)]


def render_trial_job(key: RenderKey) -> str:
    """Render (or find in the cache) one trial, in a worker; returns its id."""
    suite, s, f, k, root, variation = key
    return generate_trial(suite, s, f, k, root=root, variation=variation).id


class _FailedJudge:
    """Stands in for a judge whose call failed: no verdict, the error recorded."""

    def __init__(self, name: str, err: Exception) -> None:
        self.name, self.err = name, err

    def grade(self, case: JudgeCase):
        from .judge import JudgeResult
        return JudgeResult(None, self.name, error=f"{type(self.err).__name__}: {self.err}")


def _mean(values: list[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return round(sum(vals) / len(vals), 3) if vals else None


def format_table(summary: dict[str, Any]) -> list[list[str]]:
    """Rows for a D / A / P table: failure, n, D, A (judge), A closed set, P, P minimal,
    P replanned, paper D/A/P. With repeats, a count is followed by its per-repeat counts."""
    rows = []
    cols = ("detection", "analysis", "analysis_closed", "planning", "planning_minimal",
            "planning_verified", "recovered")
    for r in summary["per_failure_type"]:
        n = r["n"]
        paper = r.get("paper_gpt4o_optimized")
        ptxt = f"{paper['detection']}/{paper['analysis']}/{paper['planning']}" if paper else ""
        label = r["name"] if r["failure_type"] != "none" else "No failure (success trials)"
        if r["failure_type"] == "none":  # nothing to detect: what counts is a false alarm
            rows.append([label, str(n), f"false alarms {r['false_alarm']}/{n}",
                         *["-"] * (len(cols) - 1), "not measured"])
            continue
        reps = r.get("per_repeat") or {}

        def cell(k: str) -> str:
            if k in EXECUTED_COLUMNS and r.get(k) is None:
                return "-"
            text = f"{r.get(k, 0)}/{n}"
            if reps.get(k):
                text += " (" + " ".join(str(c) for c in reps[k]) + ")"
            return text
        rows.append([label, str(n), *(cell(k) for k in cols), ptxt])
    return rows
