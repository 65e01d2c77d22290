"""The episode log: one JSON object per finished episode in ``episodes.jsonl``.

Writes are append-only, one line per episode, flushed and fsynced before the episode counts as
done, so a crash loses at most the episode in flight and never duplicates one; a torn last line
(a crash mid-write, with or without a newline after it) is ignored on read and cut off before
the next append. Anything else that is not an episode (a line that does not parse before the
last one, a JSON value that is not an episode record) is :class:`EpisodeLogError`: the log was
edited or damaged, and resuming on top of it would mix results with garbage.

Every record carries ``record_schema`` (:data:`RECORD_SCHEMA`); records without it were written
before the field existed and have the same layout as schema 1.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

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


def _is_record(value: Any) -> bool:
    """A motion episode (``episode`` index) or a task-level trial (``trial`` id), with metrics."""
    if not isinstance(value, dict) or not isinstance(value.get("metrics"), dict):
        return False
    index = value.get("episode")
    if index is not None:
        return isinstance(index, int) and not isinstance(index, bool) and index >= 0
    return isinstance(value.get("trial"), str)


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
    path = Path(path)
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
        if not _is_record(value):
            raise EpisodeLogError(f"{path}: line {n} is JSON but not an episode record (no "
                                  "'episode' index or 'trial' id with 'metrics'); fix or remove "
                                  "that line, or choose another --out")
        out.append(value)
    return out


def append_episode(path: Path, record: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    repair_tail(path)
    record = {**record, "record_schema": record.get("record_schema", RECORD_SCHEMA)}
    line = dumps(record) + "\n"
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
