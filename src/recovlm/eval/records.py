"""The episode log: one JSON object per finished episode in ``episodes.jsonl``.

Writes are append-only, one line per episode, flushed and fsynced before the episode counts as
done, so a crash loses at most the episode in flight and never duplicates one; a torn last line
(a crash mid-write) is ignored on read and rewritten on resume.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np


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


def read_episodes(path: Path) -> list[dict]:
    """Complete episodes in a log; a line that does not parse (a torn final line after a
    crash) is skipped, and the next append repairs the tail."""
    if not path.exists():
        return []
    out = []
    with open(path, "rb") as fh:
        for raw in fh:
            try:
                out.append(json.loads(raw))
            except json.JSONDecodeError:
                continue
    return out


def append_episode(path: Path, record: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    _repair_tail(path)
    line = dumps(record) + "\n"
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(line)
        fh.flush()
        os.fsync(fh.fileno())


def _repair_tail(path: Path) -> None:
    """Cut a partial last line left by a crash, so the next record starts on its own line."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as fh:
        fh.seek(-1, os.SEEK_END)
        if fh.read(1) == b"\n":
            return
        fh.seek(0)
        data = fh.read()
        keep = data.rfind(b"\n") + 1
        fh.truncate(keep)


def write_json_atomic(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(obj, fh, default=_default, indent=2)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
