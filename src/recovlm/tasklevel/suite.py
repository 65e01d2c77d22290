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

Each record also holds ``predicted_failure_type``, what the recoverer named, normalised so
that it equals the true type exactly when the trial's analysis score is 1 (see
:func:`predicted_failure_type`); ``summary.json`` has the confusion counts.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Protocol

from pydantic import BaseModel, Field

from recovlm.eval.records import append_episode, write_json_atomic
from recovlm.eval.stats import summarize_metric
from recovlm.skills.failures import FAILURES, FailureType
from recovlm.skills.grading import CaseSummary, grade_summary

from .trials import SUITES, Trial, failure_name, generate_trial, suite_failures, trial_keys

#: Paper Table III, GPT-4o with the optimized prompt: D / A / P out of 15 trials each.
PAPER_TABLE3: dict[str, tuple[int, int, int]] = {
    "fail_to_pick": (15, 15, 8), "pick_multiple": (13, 13, 7), "pick_wrong_color": (15, 15, 13),
    "pick_multiple_wrong_color": (15, 10, 10), "fail_to_place": (15, 15, 12),
    "place_wrong_color": (15, 15, 13), "place_wrong_position": (13, 12, 10),
    "collapse": (15, 15, 15),
}


class TrialOutcome(BaseModel):
    """What a recoverer returns for one trial."""

    summary: CaseSummary | None  # None: no usable answer (graded as a miss)
    turns: list[dict[str, Any]] = Field(default_factory=list)
    initial_plan: list[str] | None = None  # before verified replanning, when it ran
    replans: list[dict[str, Any]] = Field(default_factory=list)
    extra: dict[str, Any] = Field(default_factory=dict)
    error: str | None = None


class Recoverer(Protocol):
    name: str  # policy id: reference | vlm
    strategy: str | None
    model: str | None

    def run_trial(self, trial: Trial) -> TrialOutcome: ...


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


def grade_outcome(trial: Trial, outcome: TrialOutcome) -> tuple[dict[str, float], dict[str, Any]]:
    """Metrics of one trial, and the grading details for the record."""
    sc = trial.scenario()
    if outcome.summary is None:
        m = {"detection": 0.0, "analysis": 0.0, "planning": 0.0, "planning_verified": 0.0}
        info: dict[str, Any] = {"plan_reason": "no valid summary"}
    else:
        final = grade_summary(outcome.summary, trial.failure, sc)
        first_plan = outcome.initial_plan if outcome.initial_plan is not None else outcome.summary.plan
        first = grade_summary(outcome.summary.model_copy(update={"plan": first_plan}),
                              trial.failure, sc)
        m = {"detection": float(final.detection), "analysis": float(final.analysis),
             "planning": float(first.planning), "planning_verified": float(final.planning)}
        info = {"plan_reason": first.plan_reason, "verified_plan_reason": final.plan_reason}
    if trial.failure is FailureType.NONE:
        said_failure = outcome.summary is None or outcome.summary.detected
        m = {"false_alarm": float(said_failure), **m}
    return m, info


def _record(trial: Trial, rec: Recoverer, outcome: TrialOutcome, metrics: dict, info: dict,
            wall_s: float) -> dict[str, Any]:
    ref, obs = trial.image_paths()
    return {
        "task": trial.suite, "policy": rec.name, "strategy": rec.strategy, "model": rec.model,
        "seed": trial.seed, "structure_set": trial.structure_set,
        "failure_type": trial.failure.value, "trial": trial.id, "metrics": metrics,
        "predicted_failure_type": predicted_failure_type(outcome.summary),
        "summary": outcome.summary.model_dump() if outcome.summary else None,
        "initial_plan": outcome.initial_plan, "replans": outcome.replans,
        "grading": info, "error": outcome.error, "extra": outcome.extra,
        "turns": outcome.turns, "steps": outcome.turns,
        "images": {"reference": str(ref), "observation": str(obs)},
        "ground_truth": {"failure_type": trial.failure.value, "state": trial.state.model_dump(),
                         "reference": trial.reference.model_dump()},
        "trial_generation_s": trial.generation_s, "wall_s": round(wall_s, 3),
    }


def summarize_suite(suite: str, records: list[dict], meta: dict[str, Any]) -> dict[str, Any]:
    failures = [r for r in records if r["failure_type"] != "none"]
    ok = [r for r in records if r["failure_type"] == "none"]
    # planning_verified is a rate too (Wilson interval): summarize it under the rate name.
    metrics = {k: summarize_metric(k if k != "planning_verified" else "planning",
                                   [r["metrics"][k] for r in failures])
               for k in ("detection", "analysis", "planning", "planning_verified")}
    metrics["false_alarm"] = summarize_metric("false_alarm", [r["metrics"]["false_alarm"] for r in ok])
    metrics["success_analysis"] = summarize_metric("analysis", [r["metrics"]["analysis"] for r in ok])
    rows = []
    for f in suite_failures(suite):
        rs = [r for r in records if r["failure_type"] == f.value]
        row = {"failure_type": f.value, "number": FAILURES[f].number, "name": failure_name(f),
               "n": len(rs)}
        for k in ("detection", "analysis", "planning", "planning_verified"):
            row[k] = int(sum(r["metrics"][k] for r in rs))
        if f is FailureType.NONE:
            row["false_alarm"] = int(sum(r["metrics"]["false_alarm"] for r in rs))
        else:
            d, a, p = PAPER_TABLE3[f.value]
            row["paper_gpt4o_optimized"] = {"detection": d, "analysis": a, "planning": p, "n": 15}
        rows.append(row)
    return {**meta, "task": suite, "episodes": len(records), "failure_trials": len(failures),
            "success_trials": len(ok), "metrics": metrics, "per_failure_type": rows,
            "confusion": confusion_counts(suite, records),
            "errors": sum(1 for r in records if r.get("error"))}


def record_prediction(record: dict[str, Any]) -> str:
    """``predicted_failure_type`` of a record; older records: derived from their summary."""
    if record.get("predicted_failure_type") is not None:
        return str(record["predicted_failure_type"])
    s = record.get("summary")
    return predicted_failure_type(CaseSummary.model_validate(s) if s else None)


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
              on_trial: Callable[[dict], None] | None = None,
              identity: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run every (failure type incl. success, structure set, trial seed) trial of ``suite``.

    The trial seeds are ``seed .. seed + seeds - 1``. With ``resume``, trials already in
    ``out/episodes.jsonl`` are kept (the first copy of a trial id wins) and only the rest run.
    ``out`` is locked for the run, and a resume must have the same ``identity`` (default:
    suite, recoverer, strategy, model, first seed; see :mod:`recovlm.eval.outdir`).
    A model outage (:class:`~recovlm.vlm.base.VLMError` other than a parse failure) stops the
    run with the trial in flight unrecorded; any other error is recorded with its trial.
    """
    if suite not in SUITES:
        raise ValueError(f"unknown task-level suite {suite!r}; choose from {sorted(SUITES)}")
    from recovlm.eval.outdir import lock_output
    from recovlm.eval.runner import run_identity

    out = Path(out)
    log = out / "episodes.jsonl"
    if log.exists() and log.stat().st_size and not resume:
        raise FileExistsError(f"{log} exists; pass resume=True (--resume) or choose another --out")
    identity = identity or run_identity(
        {"task": suite, "policy": recoverer.name, "strategy": recoverer.strategy,
         "model": recoverer.model}, seed, kind="task-level")
    with lock_output(out):
        return _run_suite(suite, recoverer, seeds, out, resume, seed, structure_sets, failures,
                          trials_root, on_trial, identity)


def _run_suite(suite: str, recoverer: Recoverer, seeds: int, out: Path, resume: bool, seed: int,
               structure_sets: list[str] | None, failures: list[FailureType] | None,
               trials_root: Path | None, on_trial: Callable[[dict], None] | None,
               identity: dict[str, Any]) -> dict[str, Any]:
    from recovlm.eval.runner import open_run

    log = out / "episodes.jsonl"
    existing = open_run(out, identity, resume)
    done: dict[str, dict] = {}
    for r in (existing if resume else []):
        if "trial" not in r:
            from recovlm.eval.outdir import OutputDirError
            raise OutputDirError(f"{log} holds motion episodes, not task-level trials; "
                                 "choose another --out")
        done.setdefault(r["trial"], r)
    records = []
    if failures:
        foreign = [FailureType(f).value for f in failures if FailureType(f) not in suite_failures(suite)]
        if foreign:
            raise ValueError(f"failure type(s) {foreign} are not in {suite}; choose from "
                             f"{[f.value for f in suite_failures(suite)]}")
    keys = trial_keys(suite, seeds, structure_sets, failures, seed=seed)
    for s, f, k in keys:
        trial = generate_trial(suite, s, f, k, root=trials_root)
        if trial.id in done:
            records.append(done[trial.id])
            continue
        t0 = time.perf_counter()
        try:
            outcome = recoverer.run_trial(trial)
        except Exception as e:  # one broken trial is recorded, the run goes on
            from recovlm.vlm.base import ParseError, VLMError
            if isinstance(e, VLMError) and not isinstance(e, ParseError):
                raise  # an outage (or auth, replay miss): fatal for the run, trial unrecorded
            outcome = TrialOutcome(summary=None, error=f"{type(e).__name__}: {e}")
        metrics, info = grade_outcome(trial, outcome)
        rec = _record(trial, recoverer, outcome, metrics, info, time.perf_counter() - t0)
        append_episode(log, rec)
        records.append(rec)
        if on_trial:
            on_trial(rec)
    meta = {"policy": recoverer.name, "strategy": recoverer.strategy, "model": recoverer.model,
            "seed": seed, "seeds": seeds, "trial_seeds": list(range(seed, seed + seeds)),
            "structure_sets": sorted({s for s, _, _ in keys}),
            "generation_s_per_trial": _mean([r.get("trial_generation_s") for r in records])}
    summary = summarize_suite(suite, records, meta)
    write_json_atomic(out / "summary.json", summary)
    return summary


def _mean(values: list[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return round(sum(vals) / len(vals), 3) if vals else None


def format_table(summary: dict[str, Any]) -> list[list[str]]:
    """Rows for a D / A / P table: failure, n, D, A, P, P verified, paper D/A/P."""
    rows = []
    for r in summary["per_failure_type"]:
        n = r["n"]
        paper = r.get("paper_gpt4o_optimized")
        ptxt = f"{paper['detection']}/{paper['analysis']}/{paper['planning']}" if paper else ""
        label = r["name"] if r["failure_type"] != "none" else "No failure (success trials)"
        if r["failure_type"] == "none":  # nothing to detect: what counts is a false alarm
            rows.append([label, str(n), f"false alarms {r['false_alarm']}/{n}", "-", "-", "-",
                         "not measured"])
            continue
        rows.append([label, str(n), f"{r['detection']}/{n}", f"{r['analysis']}/{n}",
                     f"{r['planning']}/{n}", f"{r['planning_verified']}/{n}", ptxt])
    return rows
