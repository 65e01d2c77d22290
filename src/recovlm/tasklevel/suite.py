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
from typing import Any, Protocol

from pydantic import BaseModel, Field

from recovlm.eval.stats import summarize_metric
from recovlm.skills.failures import FAILURES, FailureType
from recovlm.skills.grading import CaseSummary, grade_summary

from .judge import Judge, JudgeCase, RuleJudge
from .trials import Trial, failure_name, suite_failures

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


def sample_record(trial: Trial, rec: Recoverer, outcome: TrialOutcome, metrics: dict,
                  info: dict, wall_s: float, repeat: int = 0) -> dict[str, Any]:
    """A sample's record, as the log holds it (:class:`~recovlm.eval.records.TrialRecord`)."""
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


def _is_outage(err: Exception) -> bool:
    """A model outage (or auth, a replay miss): fatal for the suite, the sample unrecorded;
    a parse failure is the model's answer and is recorded."""
    from recovlm.vlm.base import ParseError, VLMError

    return isinstance(err, VLMError) and not isinstance(err, ParseError)


def answer_sample(trial: Trial, rep: int, recoverer: Recoverer, judge: Judge
                  ) -> tuple[TrialOutcome, dict, dict]:
    """Answer and grade one sample: (outcome, metrics, grading info). A recoverer or judge
    error other than an outage is the sample's (recorded with it); an outage raises."""
    try:
        outcome = recoverer.run_trial(trial, repeat=rep) if rep else recoverer.run_trial(trial)
    except Exception as e:  # one broken trial is recorded, the run goes on
        if _is_outage(e):
            raise
        outcome = TrialOutcome(summary=None, error=f"{type(e).__name__}: {e}")
    try:
        metrics, info = grade_outcome(trial, outcome, judge)
    except Exception as e:
        if _is_outage(e):
            raise
        # the judge failed otherwise: A unknown, scored 0, the error recorded
        metrics, info = grade_outcome(trial, outcome, _FailedJudge(judge.name, e))
    return outcome, metrics, info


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
