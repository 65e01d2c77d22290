"""The episode log: one JSON object per finished episode in ``episodes.jsonl``.

Writes are append-only, one line per episode, flushed and fsynced before the episode counts as
done, so a crash loses at most the episode in flight and never duplicates one; a torn last line
(a crash mid-write, with or without a newline after it) is ignored on read and cut off before
the next append. Anything else that is not an episode (a line that does not parse before the
last one, a JSON value that is not an episode record) is :class:`EpisodeLogError`: the log was
edited or damaged, and resuming on top of it would mix results with garbage.

Every record is one of two typed layouts, shared by every writer and reader:
:class:`EpisodeRecord` (a motion episode or a build, identified by its ``episode`` index) and
:class:`TrialRecord` (a task-level sample, identified by its ``trial`` id and ``repeat``); a
kind of job with a layout of its own (:mod:`recovlm.eval.kinds`) tags its records with
``record_kind`` and is read with its kind's record model.
Both carry ``record_schema`` (:data:`RECORD_SCHEMA`); records without it were written before
the field existed and have the same layout as schema 1, and a record of a newer schema is
refused with a clear error instead of being misread. The models name the fields that readers
rely on and keep every other field as it was written (``extra="allow"``), so a record reads
back exactly as it was logged.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from collections.abc import Hashable
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, StrictStr, ValidationError

#: the layout of an episode record; bumped when a field changes meaning, so that ``--resume``
#: never mixes records of two layouts in one run
RECORD_SCHEMA = 1


class EpisodeLogError(ValueError):
    """An ``episodes.jsonl`` that holds something other than episode records."""


def _default(obj: Any):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def dumps(obj: Any) -> str:
    return json.dumps(obj, default=_default, separators=(",", ":"))


class ModelCall(BaseModel):
    """One model call as a record holds it: a motion step's query (its prompt as
    ``messages``) or a task-level turn (its question as ``text``), with the answer, what it
    cost and whether its structured answer parsed."""

    model_config = ConfigDict(extra="allow")

    name: StrictStr | None = None
    kind: StrictStr | None = None
    messages: list[dict[str, Any]] = Field(default_factory=list)
    text: StrictStr | None = None
    images: list[Any] = Field(default_factory=list)
    answer: StrictStr | None = None
    parsed: Any = None
    model: StrictStr | None = None
    input_tokens: int = 0
    output_tokens: int = 0
    cost_usd: float | None = None
    latency_s: float | None = None
    cached: bool = False
    #: True (a motion query) or the parser's complaint (a task-level turn) when the
    #: structured answer did not parse
    parse_failure: bool | StrictStr | None = None

    @property
    def label(self) -> str:
        return self.name or self.kind or "query"

    @property
    def failed_to_parse(self) -> bool:
        return bool(self.parse_failure)


class StepRecord(BaseModel):
    """One step of a motion episode: the action, the move asked for and achieved, the
    metrics after it, the frames saved and the model calls that decided it."""

    model_config = ConfigDict(extra="allow")

    step: StrictInt = 0
    action: StrictStr | None = None
    requested: Any = None
    achieved: Any = None
    contacts: list[StrictStr] = Field(default_factory=list)
    events: list[StrictStr] = Field(default_factory=list)
    metrics: dict[str, Any] = Field(default_factory=dict)
    decision: dict[str, Any] = Field(default_factory=dict)
    queries: list[ModelCall] = Field(default_factory=list)
    #: camera -> the saved frame, relative to the cell
    frames: dict[str, str] = Field(default_factory=dict)

    @property
    def info(self) -> dict[str, Any]:
        """What the policy said of its decision (``analysis``, ``error``)."""
        return self.decision.get("info") or {}


class Record(BaseModel):
    """What every record of a log has: its metrics and the run identity it was made under.
    Readers (the tables, the report, ``compare``, ``export``) ask a record, never its keys:
    its identity (:attr:`key`), its model calls (:meth:`calls`), its failure types."""

    model_config = ConfigDict(extra="allow")

    record_schema: StrictInt = RECORD_SCHEMA
    metrics: dict[str, Any]
    task: StrictStr | None = None
    policy: StrictStr | None = None
    strategy: StrictStr | None = None
    model: StrictStr | None = None
    seed: StrictInt | None = None
    variation: StrictStr | None = None
    n_steps: StrictInt = 0
    wall_s: float | None = None

    @property
    def level(self) -> str:
        """The scene variation level (records from before levels: clean)."""
        return self.variation or "clean"

    @property
    def key(self) -> Hashable:
        """The record's identity in its log (what resume and "first copy wins" compare)."""
        raise NotImplementedError

    @property
    def pair_key(self) -> Hashable:
        """What pairs this record with another run's (the same seed: the same episode)."""
        return self.seed

    def calls(self) -> list[ModelCall]:
        """Every model call the record made, in order."""
        return []

    @property
    def parse_failures(self) -> int:
        return sum(1 for c in self.calls() if c.failed_to_parse)

    @property
    def policy_errors(self) -> int:
        return 0

    @property
    def true_type(self) -> str | None:
        """The failure type the record's scene holds (task level), else None."""
        return None

    @property
    def predicted_type(self) -> str | None:
        """The failure type the recoverer named (task level), else None."""
        return None


class EpisodeRecord(Record):
    """A motion episode as ``episodes.jsonl`` holds it (written by
    :func:`recovlm.eval.runner.episode_record`): metrics at the start and after the last
    step, the best step, events, and ``steps`` with every action, move, contact and query."""

    episode: StrictInt = Field(ge=0)
    steps: list[StepRecord] = Field(default_factory=list)
    start_metrics: dict[str, Any] = Field(default_factory=dict)
    events: list[StrictStr] = Field(default_factory=list)
    policy_error: StrictStr | None = None
    #: camera -> the frame the episode started from (saved frames only), relative to the cell
    start_frames: dict[str, str] = Field(default_factory=dict)

    @property
    def key(self) -> int:
        return self.episode

    def calls(self) -> list[ModelCall]:
        return [q for s in self.steps for q in s.queries]

    @property
    def policy_errors(self) -> int:
        return int(self.policy_error is not None)

    def series(self, metric: str) -> list[float | None]:
        """``metric`` at the start and after each step (None where a step lacks it)."""
        return [self.start_metrics.get(metric), *(s.metrics.get(metric) for s in self.steps)]


class TrialImages(BaseModel):
    """A trial's two views, as paths into the trial cache."""

    model_config = ConfigDict(extra="allow")

    reference: StrictStr = ""
    observation: StrictStr = ""


class GroundTruth(BaseModel):
    """What the simulator knows of a trial: its failure type and the symbolic states."""

    model_config = ConfigDict(extra="allow")

    failure_type: StrictStr
    state: dict[str, Any] = Field(default_factory=dict)
    reference: dict[str, Any] = Field(default_factory=dict)


class JudgeGrade(BaseModel):
    """How the judge graded a trial's analysis (A), with its own call (none for the rule
    judge)."""

    model_config = ConfigDict(extra="allow")

    judge: StrictStr | None = None
    correct: bool | None = None
    explanation: StrictStr | None = None
    error: StrictStr | None = None
    turn: ModelCall | None = None


class Grading(BaseModel):
    """A trial's grades explained: the judge's verdict, why a plan did or did not pass, and
    the plans executed in physics (``execution.executions``)."""

    model_config = ConfigDict(extra="allow")

    judge: JudgeGrade | None = None
    plan_reason: StrictStr | None = None
    minimal_reason: StrictStr | None = None
    verified_plan_reason: StrictStr | None = None
    execution: dict[str, Any] | None = None

    @property
    def executions(self) -> list[dict[str, Any]]:
        return (self.execution or {}).get("executions") or []


class TrialRecord(Record):
    """A task-level sample as ``episodes.jsonl`` holds it (written by
    :func:`recovlm.tasklevel.suite.sample_record`): the trial's ground truth, the recoverer's
    conversation (``turns``), its structured summary, the failure type it named
    (``predicted_failure_type``) and the grades (``metrics``, ``grading``)."""

    trial: StrictStr
    repeat: StrictInt = Field(default=0, ge=0)
    turns: list[ModelCall] = Field(default_factory=list)
    structure_set: StrictStr | None = None
    failure_type: StrictStr | None = None
    predicted_failure_type: StrictStr | None = None
    analysis_text: StrictStr | None = None
    summary: dict[str, Any] | None = None
    initial_plan: list[Any] | None = None
    replans: list[Any] = Field(default_factory=list)
    error: StrictStr | None = None
    extra: dict[str, Any] = Field(default_factory=dict)
    grading: Grading = Field(default_factory=Grading)
    images: TrialImages = Field(default_factory=TrialImages)
    ground_truth: GroundTruth | None = None

    @property
    def key(self) -> tuple[str, int]:
        return self.trial, self.repeat

    @property
    def pair_key(self) -> tuple[str, int]:
        return self.key

    def calls(self) -> list[ModelCall]:
        judge = self.grading.judge.turn if self.grading.judge else None
        return [*self.turns, *([judge] if judge is not None else [])]

    @property
    def true_type(self) -> str | None:
        """The trial's failure type, from its ground truth (else the record's own field)."""
        return self.ground_truth.failure_type if self.ground_truth else self.failure_type

    @property
    def predicted_type(self) -> str | None:
        """The failure type the recoverer named: the record's field (records from before it:
        read from the recoverer's summary by the task level's kind)."""
        if self.predicted_failure_type is not None:
            return self.predicted_failure_type
        from recovlm.eval.kinds import job_kind

        return job_kind("task-level").predicted_type(self.model_dump())


def is_trial(record: dict[str, Any]) -> bool:
    """A task-level sample (a ``trial`` id) rather than a motion episode (an ``episode`` index)."""
    return "trial" in record and "episode" not in record


def record_key(record: dict[str, Any]) -> int | tuple[str, int]:
    """A record's identity in its log: a motion episode's index, or a trial's (id, repeat);
    a record of a kind with its own layout, as its kind says."""
    tag = record.get("record_kind")
    if tag is not None:
        from recovlm.eval.kinds import job_kind
        return job_kind(str(tag)).key(record)
    if is_trial(record):
        return str(record["trial"]), int(record.get("repeat") or 0)
    return int(record["episode"])


def check_record(value: Any) -> Record:
    """``value`` as the typed record it is; ValueError saying what is wrong otherwise."""
    if not isinstance(value, dict):
        raise ValueError(f"a record is a JSON object, not {type(value).__name__}")
    schema = value.get("record_schema", RECORD_SCHEMA)
    if isinstance(schema, int) and schema > RECORD_SCHEMA:
        raise ValueError(f"of record_schema {schema}, written by a newer recovlm (this one "
                         f"reads record_schema {RECORD_SCHEMA} and older); upgrade recovlm to "
                         "read it")
    model: Any = TrialRecord if is_trial(value) else EpisodeRecord
    tag = value.get("record_kind")
    if tag is None and not is_trial(value) and isinstance(value.get("task"), str):
        from recovlm.eval.kinds import kind_of_task  # records from before the tag: the task's
        kind = kind_of_task(value["task"])
        tag = kind if kind not in ("motion", "task-level") else None
    if tag is not None:  # a kind of job whose records have a layout of their own
        from recovlm.eval.kinds import job_kind
        model = job_kind(str(tag)).record
    try:
        return model.model_validate(value)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or "record"
        kind = ("a task-level trial" if model is TrialRecord else "an episode"
                if model is EpisodeRecord else f"a {tag} record")
        raise ValueError(f"not {kind} record ({where}: {first['msg']})") from None


def _lines(path: Path) -> list[bytes]:
    with open(path, "rb") as fh:
        data = fh.read()
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    return lines


def read_episodes(path: Path) -> list[dict]:
    """Complete episodes in a log. The last line is dropped when it does not parse (a torn
    final line after a crash; the next append cuts it off); any other line that is not an
    episode record raises :class:`EpisodeLogError` naming the line."""
    return [value for value, _ in _read(Path(path))]


def read_records(path: Path) -> list[Record]:
    """The same records as :func:`read_episodes`, typed."""
    return [typed for _, typed in _read(Path(path))]


def _read(path: Path) -> list[tuple[dict, Record]]:
    if not path.exists():
        return []
    if not path.is_file():
        raise EpisodeLogError(f"{path} is not a file")
    lines = _lines(path)
    out = []
    for n, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            value = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            if n == len(lines):
                continue  # torn last line
            raise EpisodeLogError(f"{path}: line {n} is not JSON (the log was edited or "
                                  "damaged); fix or remove that line, or choose another --out"
                                  ) from None
        try:
            typed = check_record(value)
        except ValueError as err:
            raise EpisodeLogError(f"{path}: line {n} is JSON but {err}; fix or remove that "
                                  "line, or choose another --out") from None
        out.append((value, typed))
    return out


def append_episode(path: Path, record: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    repair_tail(path)
    record = {**record, "record_schema": record.get("record_schema", RECORD_SCHEMA)}
    line = dumps(record)
    check_record(json.loads(line))  # a writer's mistake fails here, not in a reader
    line += "\n"
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(line)
        fh.flush()
        os.fsync(fh.fileno())


def repair_tail(path: Path) -> None:
    """Cut a torn last line left by a crash (a partial line, or one that does not parse even
    though a newline follows it), so the next record starts on its own line and the garbage
    is not kept."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as fh:
        size = fh.seek(0, os.SEEK_END)
        fh.seek(size - 1)
        newline_end = fh.read(1) == b"\n"
        end = size - 1 if newline_end else size  # the last line is [start, end)
        start, pos, block = 0, end, 1 << 16
        while pos > 0:  # read backwards to the newline before the last line
            step = min(block, pos)
            pos -= step
            fh.seek(pos)
            chunk = fh.read(step)
            i = chunk.rfind(b"\n")
            if i >= 0:
                start = pos + i + 1
                break
        fh.seek(start)
        last = fh.read(end - start)
        if newline_end:
            if not last.strip():
                return
            try:
                json.loads(last)
                return  # a complete line (read_episodes judges whether it is a record)
            except (json.JSONDecodeError, UnicodeDecodeError):
                pass
        fh.truncate(start)
        fh.flush()
        os.fsync(fh.fileno())


def write_json_atomic(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(obj, fh, default=_default, indent=2)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
