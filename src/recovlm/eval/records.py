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


class EpisodeRecord(BaseModel):
    """A motion episode as ``episodes.jsonl`` holds it (written by
    :func:`recovlm.eval.runner.episode_record`): metrics after the last step, the best step,
    events, and ``steps`` with every action, move, contact and model query."""

    model_config = ConfigDict(extra="allow")

    record_schema: StrictInt = RECORD_SCHEMA
    episode: StrictInt = Field(ge=0)
    seed: StrictInt | None = None
    metrics: dict[str, Any]
    steps: list[dict[str, Any]] = Field(default_factory=list)
    task: StrictStr | None = None
    policy: StrictStr | None = None
    strategy: StrictStr | None = None
    model: StrictStr | None = None
    variation: StrictStr | None = None
    #: camera -> the frame the episode started from (saved frames only), relative to the cell
    start_frames: dict[str, str] = Field(default_factory=dict)

    @property
    def level(self) -> str:
        """The scene variation level (records from before levels: clean)."""
        return self.variation or "clean"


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


class TrialRecord(BaseModel):
    """A task-level sample as ``episodes.jsonl`` holds it (written by
    :mod:`recovlm.tasklevel.suite`): the trial's ground truth, the recoverer's conversation
    (``turns``), its structured summary, the failure type it named
    (``predicted_failure_type``) and the grades (``metrics``, ``grading``)."""

    model_config = ConfigDict(extra="allow")

    record_schema: StrictInt = RECORD_SCHEMA
    trial: StrictStr
    repeat: StrictInt = Field(default=0, ge=0)
    metrics: dict[str, Any]
    turns: list[dict[str, Any]] = Field(default_factory=list)
    task: StrictStr | None = None
    seed: StrictInt | None = None
    structure_set: StrictStr | None = None
    failure_type: StrictStr | None = None
    predicted_failure_type: StrictStr | None = None
    variation: StrictStr | None = None
    images: TrialImages = Field(default_factory=TrialImages)
    ground_truth: GroundTruth | None = None

    @property
    def level(self) -> str:
        """The scene variation level (records from before levels: clean)."""
        return self.variation or "clean"

    @property
    def true_type(self) -> str | None:
        """The trial's failure type, from its ground truth (else the record's own field)."""
        return self.ground_truth.failure_type if self.ground_truth else self.failure_type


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


def check_record(value: Any) -> EpisodeRecord | TrialRecord:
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


def read_records(path: Path) -> list[EpisodeRecord | TrialRecord]:
    """The same records as :func:`read_episodes`, typed."""
    return [typed for _, typed in _read(Path(path))]


def _read(path: Path) -> list[tuple[dict, EpisodeRecord | TrialRecord]]:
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
