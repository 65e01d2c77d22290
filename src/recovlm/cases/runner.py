"""Run the paper's photo cases through any VLM and score them D / A / P.

The release graded these 24 conversations by hand. Here each case runs as the one
multi-turn conversation its ``query.json`` describes, every answer is saved as it arrives
(a crash or a rate limit late in a run loses nothing), and one extra structured question asks
the model to summarize its own answers (detected, reason, plan: no list of failure types),
which is then graded: D against the folder's label; A by a judge
(:mod:`recovlm.tasklevel.judge`; by default the model itself) reading the conversation's
free-text analysis (the answers after the last image turn and before the recovery question:
the release's "what's the error?" turns) against the label; P by executing the plan on the
symbolic scenario of that failure type (:mod:`recovlm.skills`), with ``planning_minimal``
beside it. The closed-set score (``analysis_closed``) is one more question on a branch of the
finished conversation, as in :mod:`recovlm.tasklevel.vlm_recoverer`.

Repeats: ``repeats`` N samples each case's conversation N times (the release's
``run_case_experiment_sequential`` default is 5, and the paper's 15 per type are its 3 cases
x 5); repeat 0 is saved as ``OUT/<case>/answers.json``, repeat k as ``answers_r<k>.json``.

A broken case (a folder that cannot be read, an image that is not one or has too many pixels,
too many turns, an answer that is not valid) is recorded with its error and the run goes on. A
model outage (a server that fails after its retries, a rejected key, a cache that cannot be
read) would fail every later case alike: it stops the run, the case in flight is recorded with
the outage as its error and is not scored, and ``resume=True`` (``--resume``) runs again every
sample that has no finished answers.
"""

from __future__ import annotations

import json
import time
from importlib import resources
from pathlib import Path
from typing import Any, Callable

from pydantic import BaseModel, Field

import re

from recovlm.skills.failures import (DEFAULT_STRUCTURE_SET, FAILURE_IDS, FAILURES,
                                     FailureType, build_scenario, failure_list_text)
from recovlm.skills.grading import CaseSummary, ClosedSetAnswer, OpenSummary, grade_summary
from recovlm.skills.library import SKILL_NAMES
from recovlm.vlm.base import (AuthenticationError, ImagePart, Message, ParseError, VLMClient,
                              VLMError, VLMResponse)
from recovlm.vlm.parsing import complete_structured

from .format import (MAX_TURNS, Case, CaseFormatError, discover_cases, label_from_name,
                     load_case)

ANSWERS_FILE = "answers.json"
_PLAN_TURN = re.compile(r"\b(actions?|skills?)\b", re.I)
_COLOR = re.compile(r"\b(green|red|blue|yellow|orange|purple|white|black)\b"
                    r"(?:\s+lego)?\s+(?:block|brick)", re.I)


class TurnRecord(BaseModel):
    index: int
    text: str
    images: list[str]
    answer: str = ""
    input_tokens: int = 0
    output_tokens: int = 0
    latency_s: float = 0.0
    cost_usd: float | None = None
    cached: bool = False
    model: str = ""


class GradeRecord(BaseModel):
    detection: bool
    analysis: bool  # the judge's verdict on the free-text analysis
    planning: bool  # the plan rebuilds the reference (the paper's P)
    analysis_closed: bool = False  # the id picked from the list (branch question)
    planning_minimal: bool = False  # P and no irrelevant extra Pick/Place/Sweep
    plan_reason: str = ""
    minimal_reason: str = ""
    structure_set: str = DEFAULT_STRUCTURE_SET
    judge: dict[str, Any] | None = None  # the judge's verdict, explanation and call


class CaseRecord(BaseModel):
    """Everything about one case run; this is what ``answers.json`` holds."""

    case: str
    path: str
    client: str = ""
    repeat: int = 0
    label: str | None = None
    phase: str | None = None
    system_msg: str = ""
    turns: list[TurnRecord] = Field(default_factory=list)
    record_points: Any = None
    recorded: dict[str, str] = Field(default_factory=dict)  # record point -> answer text
    summary: CaseSummary | None = None
    summary_text: str = ""
    summary_turn: TurnRecord | None = None  # the grading question, its usage and latency
    closed_set_turn: TurnRecord | None = None  # the branch question (failure id from a list)
    analysis_text: str = ""  # what the judge read
    grade: GradeRecord | None = None
    error: str | None = None  # the case could not be run (or finished): not scored
    grading_error: str | None = None  # the summary could not be parsed: scored as a miss
    warnings: list[str] = Field(default_factory=list)
    wall_s: float = 0.0


class TypeRow(BaseModel):
    failure_type: str
    name: str
    n: int = 0  # scored samples (cases x repeats)
    detection: int = 0
    analysis: int = 0
    planning: int = 0
    analysis_closed: int = 0
    planning_minimal: int = 0
    errors: int = 0  # samples not scored because they could not run


class CasesReport(BaseModel):
    client: str
    out: str
    records: list[CaseRecord]
    rows: list[TypeRow]
    total: TypeRow

    judge: str = ""
    repeats: int = 1

    @property
    def closed_set_asked(self) -> bool:
        """Whether any sample was asked the closed-set question (``--closed-set``)."""
        return any(r.closed_set_turn is not None for r in self.records)

    def to_markdown(self) -> str:
        lines = [f"Task-level cases, {self.client}: D / A / P out of n scored samples "
                 f"(cases x {self.repeats} repeat(s)); A judged by {self.judge or '-'}", "",
                 "| failure | n | D | A | P | A closed set | P minimal | errors |",
                 "|---|---|---|---|---|---|---|---|"]
        for r in [*self.rows, self.total]:
            closed = f"{r.analysis_closed}/{r.n}" if self.closed_set_asked else "- (not asked)"
            lines.append(f"| {r.name} | {r.n} | {r.detection}/{r.n} | {r.analysis}/{r.n} | "
                         f"{r.planning}/{r.n} | {closed} | "
                         f"{r.planning_minimal}/{r.n} | {r.errors} |")
        errs = [rec for rec in self.records if rec.error]
        if errs:
            lines += ["", "Cases that could not run:"]
            lines += [f"- {rec.case}: {rec.error}" for rec in errs]
        return "\n".join(lines) + "\n"

    def summary_json(self) -> dict[str, Any]:
        """The task-level metrics (detection, analysis, planning): rates with their counts."""
        t = self.total

        def rate(k: int) -> dict[str, Any]:
            return {"mean": k / t.n if t.n else None, "count": k, "n": t.n}

        from recovlm.tasklevel.suite import spread

        cols = ("detection", "analysis", "planning", "analysis_closed", "planning_minimal")
        if not self.closed_set_asked:  # not asked: no rate, rather than a rate of 0
            cols = tuple(c for c in cols if c != "analysis_closed")
        per_repeat = {}
        for k in cols:
            rates = []
            for rep in sorted({r.repeat for r in self.records}):
                graded = [r.grade for r in self.records if r.repeat == rep and r.grade
                          and r.error is None and r.label is not None]
                if graded:
                    rates.append(sum(getattr(g, k) for g in graded) / len(graded))
            per_repeat[k] = spread(rates)
        return {
            "task": "lego-cases", "client": self.client, "judge": self.judge,
            "repeats": self.repeats, "episodes": len(self.records),
            "metrics": {k: rate(getattr(t, k)) for k in cols},
            "per_repeat": per_repeat,
            "errors": t.errors,
            "per_failure_type": [r.model_dump() for r in self.rows],
        }


def _grading_prompt(phase: str | None) -> str:
    template = (resources.files("recovlm") / "prompts" / "cases" / "grading.txt").read_text(
        encoding="utf-8")
    return template.format(phase=phase or "pick or place",
                           skill_list=", ".join(SKILL_NAMES.values()))


def _closed_set_prompt() -> str:
    template = (resources.files("recovlm") / "prompts" / "tasklevel" / "closed_set.txt"
                ).read_text(encoding="utf-8").strip()
    return template.format(failure_list=failure_list_text())


def analysis_turns(case: Case) -> list[int]:
    """The turns whose answers are the case's free-text analysis: before the first turn that
    asks for actions / skills (the recovery question) and after the last turn with images
    before it: the release's "what's the error?" turns. Without a recovery question, every
    turn after the last one with images."""
    plan = next((i for i, t in enumerate(case.turns) if _PLAN_TURN.search(t.text)),
                len(case.turns))
    last_image = max((i for i, t in enumerate(case.turns[:plan]) if t.images), default=-1)
    return list(range(last_image + 1, plan))


def target_color(case: Case) -> str | None:
    """The colour the case's step works with, from its first query ("pick one green lego
    block"); None when no query names one."""
    for t in case.turns:
        m = _COLOR.search(t.text)
        if m:
            return m.group(1).lower()
    return None


def as_text(name: str) -> str:
    """A file name as text: bytes that are not UTF-8 (kept by Python as surrogate escapes)
    become U+FFFD, so the name can be written to JSON and shown."""
    return name.encode("utf-8", "surrogateescape").decode("utf-8", "replace")


def _save(record: CaseRecord, case_out: Path, name: str = ANSWERS_FILE) -> None:
    case_out.mkdir(parents=True, exist_ok=True)
    tmp = case_out / (name + ".tmp")
    tmp.write_text(record.model_dump_json(indent=2), encoding="utf-8")
    tmp.replace(case_out / name)


def load_answers(path: Path) -> CaseRecord:
    """Read a saved ``answers.json`` (or the case output folder holding it)."""
    path = Path(path)
    if path.is_dir():
        path = path / ANSWERS_FILE
    return CaseRecord.model_validate_json(path.read_text(encoding="utf-8"))


def _turn_record(i: int, text: str, images: list[str], resp: VLMResponse) -> TurnRecord:
    return TurnRecord(index=i, text=text, images=images, answer=resp.text or "",
                      input_tokens=resp.usage.input_tokens, output_tokens=resp.usage.output_tokens,
                      latency_s=resp.latency_s, cost_usd=resp.cost_usd, cached=resp.cached,
                      model=resp.model)


def _record_points(rp: Any, turns: list[TurnRecord]) -> dict[str, str]:
    """Answers at the release's record points, when they name query indices."""
    out: dict[str, str] = {}
    if isinstance(rp, dict):
        for k, v in rp.items():
            if isinstance(v, int) and not isinstance(v, bool) and 0 <= v < len(turns):
                out[str(k)] = turns[v].answer
    return out


def answers_file(repeat: int) -> str:
    return ANSWERS_FILE if not repeat else f"answers_r{repeat}.json"


def run_case(case_dir: Path, client: VLMClient, out: Path, *, grade: bool = True,
             structure_set: str = DEFAULT_STRUCTURE_SET, ignore_colors: bool = True,
             missing_images: str = "error", params: dict[str, Any] | None = None,
             out_name: str | None = None, judge: Any = None, repeat: int = 0,
             max_turns: int = MAX_TURNS, closed_set: bool = False) -> CaseRecord:
    """Run one case folder (sample ``repeat`` of it); returns its record (with ``error`` set
    when it failed), or raises the :class:`VLMError` of a model outage after saving the record
    with that error. ``judge`` grades A (default: ``client`` itself as the judge)."""
    case_dir = Path(case_dir)
    params = dict(params or {})
    if repeat:
        params["repeat"] = int(repeat)  # key-only: a cache entry per sample
    t0 = time.perf_counter()
    phase, label = label_from_name(case_dir.name)
    shown = as_text(case_dir.name)
    record = CaseRecord(case=shown, path=as_text(str(case_dir)),
                        client=getattr(client, "name", ""),
                        label=label.value if label else None, phase=phase, repeat=repeat)
    case_out = Path(out) / as_text(out_name or case_dir.name)
    name = answers_file(repeat)
    if shown != case_dir.name:  # the folder's name is not UTF-8: nothing can report it
        record.error = (f"the case folder's name is not UTF-8 text ({shown!r}): rename it")
        _save(record, case_out, name)
        return record
    try:
        case: Case = load_case(case_dir, missing_images=missing_images, max_turns=max_turns)
    except CaseFormatError as e:
        record.error = str(e)
        _save(record, case_out, name)
        return record
    except Exception as e:  # anything else about the folder: this case fails, the run goes on
        record.error = f"the case folder cannot be read: {type(e).__name__}: {e}"
        _save(record, case_out, name)
        return record
    record.system_msg, record.record_points = case.system_msg, case.record_points
    record.warnings = list(case.warnings)

    try:
        messages = _converse(case, client, params, record, lambda: _save(record, case_out, name))
        record.recorded = _record_points(case.record_points, record.turns)
        if grade and case.label is not None:
            _grade(record, case, messages, client, params, structure_set, ignore_colors,
                   judge, closed_set)
    except AuthenticationError:
        record.error = "authentication failed"
        _save(record, case_out, name)
        raise
    except VLMError as e:
        if isinstance(e, ParseError):  # an answer that is not valid: this case's problem
            record.error = f"{type(e).__name__}: {e}"
        else:  # an outage: not this case's fault, and it would fail every case; stop
            record.error = f"model outage (not scored): {e}"
            record.wall_s = time.perf_counter() - t0
            _save(record, case_out, name)
            raise
    except Exception as e:  # a model or transport failure ends this case, not the run
        record.error = f"{type(e).__name__}: {e}"
    record.wall_s = time.perf_counter() - t0
    _save(record, case_out, name)
    return record


def _converse(case: Case, client: VLMClient, params: dict[str, Any], record: CaseRecord,
              save: Callable[[], None]) -> list[Message]:
    """The case's conversation, one turn at a time as the release sent it (each turn resends
    the history); every answer is recorded and saved as it arrives, so an outage keeps the
    turns already paid for. Returns the whole conversation, for grading."""
    messages: list[Message] = [Message.system(case.system_msg)] if case.system_msg else []
    for i, turn in enumerate(case.turns):
        parts = [turn.text, *(ImagePart(image=case.image_path(n).resolve(), label=n)
                              for n in turn.images)]
        messages.append(Message.user(*parts))
        resp = client.complete(messages, **params)
        messages.append(Message.assistant(resp.text or ""))
        record.turns.append(_turn_record(i, turn.text, turn.images, resp))
        save()
    return messages


def _grade(record: CaseRecord, case: Case, messages: list[Message], client: VLMClient,
           params: dict[str, Any], structure_set: str, ignore_colors: bool,
           judge: Any = None, closed_set: bool = False) -> None:
    from recovlm.tasklevel.judge import JudgeCase, VLMJudge

    prompt = _grading_prompt(case.phase)
    resp = complete_structured(client, messages + [Message.user(prompt)], OpenSummary, **params)
    record.summary_text = resp.text or ""
    record.summary_turn = _turn_record(len(record.turns), prompt, [], resp)
    if resp.parsed is None:
        record.grading_error = resp.extra.get("parse_failure", "no structured summary")
        record.grade = GradeRecord(detection=False, analysis=False, planning=False,
                                   plan_reason="no valid summary", structure_set=structure_set)
        return
    summary = CaseSummary.model_validate(resp.parsed.model_dump())
    if closed_set:  # opt-in (--closed-set): it resends every photo of the conversation
        # the closed-set question, on a branch: the summary's answer joins the copy only
        closed = _closed_set_prompt()
        branch = [*messages, Message.user(prompt), Message.assistant(resp.text or ""),
                  Message.user(closed)]
        cresp = complete_structured(client, branch, ClosedSetAnswer, **params)
        record.closed_set_turn = _turn_record(len(record.turns) + 1, closed, [], cresp)
        if cresp.parsed is not None:
            summary = summary.model_copy(update={"failure_type": cresp.parsed.failure_type})
    record.summary = summary
    answers = [record.turns[i].answer for i in analysis_turns(case) if i < len(record.turns)]
    record.analysis_text = "\n\n".join(a for a in answers if a.strip()) or summary.reason
    verdict, judged = None, None
    if summary.detected == (case.label is not FailureType.NONE):  # A needs a right detection
        judge = judge if judge is not None else VLMJudge(client)
        jc = JudgeCase(truth=case.label, analysis=record.analysis_text, phase=case.phase,
                       target_color=target_color(case), task=case.turns[0].text if case.turns
                       else "")
        try:
            res = judge.grade(jc)
        except Exception as e:  # the judge failed: A unknown, scored 0 (an outage stops)
            if isinstance(e, VLMError) and not isinstance(e, ParseError):
                raise
            from recovlm.tasklevel.judge import JudgeResult
            res = JudgeResult(None, getattr(judge, "name", "judge"),
                              error=f"{type(e).__name__}: {e}")
        verdict, judged = bool(res.correct), res.record()
    scenario = build_scenario(case.label, structure_set, phase=case.phase)
    g = grade_summary(summary, case.label, scenario, ignore_colors=ignore_colors,
                      analysis=verdict if judged is not None else False)
    record.grade = GradeRecord(detection=g.detection, analysis=g.analysis, planning=g.planning,
                               analysis_closed=g.analysis_closed,
                               planning_minimal=g.planning_minimal, plan_reason=g.plan_reason,
                               minimal_reason=g.minimal_reason, structure_set=structure_set,
                               judge=judged)


def summarize(records: list[CaseRecord], client: str = "", out: str = "", *, judge: str = "",
              repeats: int = 1) -> CasesReport:
    """Counts per failure type, in the paper's order (success cases last, if any)."""
    order = [*FAILURE_IDS, FailureType.NONE.value]
    rows = {fid: TypeRow(failure_type=fid, name=FAILURES[FailureType(fid)].name)
            for fid in order}
    total = TypeRow(failure_type="total", name="Total")
    for rec in records:
        if rec.label is None:
            continue
        row = rows[rec.label]
        if rec.error is not None:
            row.errors += 1
            total.errors += 1
            continue
        if rec.grade is None:  # run with grading off
            continue
        for r in (row, total):
            r.n += 1
            r.detection += rec.grade.detection
            r.analysis += rec.grade.analysis
            r.planning += rec.grade.planning
            r.analysis_closed += rec.grade.analysis_closed
            r.planning_minimal += rec.grade.planning_minimal
    used = [r for fid, r in rows.items() if fid != "none" or r.n or r.errors]
    return CasesReport(client=client, out=out, records=records, rows=used, total=total,
                       judge=judge, repeats=repeats)


def run_cases(dirs: list[Path] | Path, client: VLMClient, out: Path, *, grade: bool = True,
              structure_set: str = DEFAULT_STRUCTURE_SET, ignore_colors: bool = True,
              missing_images: str = "error", params: dict[str, Any] | None = None,
              judge: Any = None, repeats: int = 1, max_turns: int = MAX_TURNS,
              resume: bool = False, closed_set: bool = False) -> CasesReport:
    """Run every case among ``dirs`` (case folders, or parents of case folders) with
    ``client``; write ``OUT/<case>/answers.json``, ``OUT/cases.jsonl``, ``OUT/summary.json``
    and ``OUT/summary.md``.

    ``structure_set`` is the symbolic stand-in the plans are executed on, and
    ``ignore_colors`` drops the colours plans name, because a photo's colours are not the
    stand-in's. ``missing_images``: ``"error"`` or ``"skip"`` (see :func:`load_case`).
    ``max_turns``: cases with more turns are refused. ``resume``: keep the cases of ``out``
    whose answers are finished (no error) and run the others. ``closed_set``: also ask the
    closed-set question (the failure id from the list, on a branch; it resends every photo,
    so it is opt-in). ``out`` is locked for the run.
    """
    from recovlm.eval.outdir import check_recorded_identity, lock_output

    if isinstance(dirs, (str, Path)):
        dirs = [Path(dirs)]
    if max_turns < 1:
        raise ValueError(f"--max-turns must be at least 1, got {max_turns}")
    out = Path(out)
    case_dirs = discover_cases(list(dirs))
    identity = {"kind": "cases", "client": getattr(client, "name", ""),
                "base_url": getattr(client, "base_url", None),
                "judge": getattr(judge, "name", "") if grade and judge is not None else None,
                "grade": grade, "structure_set": structure_set, "ignore_colors": ignore_colors,
                "missing_images": missing_images, "params": dict(params or {}),
                "max_turns": max_turns, **({"closed_set": True} if closed_set else {})}
    with lock_output(out):
        check_recorded_identity(out, identity, resume and any(out.glob("*/answers*.json")),
                                "answers")
        records: list[CaseRecord] = []
        names: set[str] = set()
        try:
            for case_dir in case_dirs:
                name, k = case_dir.name, 2
                while name in names:  # the same case name under two parents
                    name, k = f"{case_dir.name}-{k}", k + 1
                names.add(name)
                for rep in range(repeats):
                    done = _finished(out / name, case_dir, grade, rep) if resume else None
                    records.append(done or run_case(
                        case_dir, client, out, grade=grade, structure_set=structure_set,
                        ignore_colors=ignore_colors, missing_images=missing_images,
                        params=params, out_name=name, judge=judge, repeat=rep,
                        max_turns=max_turns, closed_set=closed_set))
        finally:  # an outage stops the run: what finished is summarized all the same
            report = _write_report(records, client, out, judge if grade else None, repeats)
    return report


def _finished(case_out: Path, case_dir: Path, grade: bool, repeat: int = 0) -> CaseRecord | None:
    """The saved record of a sample that finished (no error, graded when asked), for resume."""
    try:
        rec = load_answers(case_out / answers_file(repeat))
    except Exception:  # missing or unreadable: run it again
        return None
    if rec.error is not None or rec.path != str(case_dir):
        return None
    if grade and rec.label is not None and rec.grade is None:
        return None
    return rec


def _write_report(records: list[CaseRecord], client: VLMClient, out: Path, judge: Any = None,
                  repeats: int = 1) -> CasesReport:
    report = summarize(records, client=getattr(client, "name", ""), out=str(out),
                       judge=getattr(judge, "name", "") if judge is not None else "",
                       repeats=repeats)
    with (out / "cases.jsonl").open("w", encoding="utf-8") as f:
        for rec in records:
            f.write(rec.model_dump_json() + "\n")
    (out / "summary.json").write_text(json.dumps(report.summary_json(), indent=2),
                                      encoding="utf-8")
    (out / "summary.md").write_text(report.to_markdown(), encoding="utf-8")
    return report
