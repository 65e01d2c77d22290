"""Reading a run folder back as a Python user: :func:`load_run`.

A folder written by ``recovlm run``, a cell of ``recovlm bench`` or :func:`recovlm.run_episodes`
holds ``run.json`` (what the results are results of, and what made them), ``episodes.jsonl``
(one record per episode or task-level sample) and ``summary.json`` (the rates and means with
their intervals). :func:`load_run` reads all three, the records checked and typed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from recovlm.eval.records import EpisodeRecord, TrialRecord, read_records


@dataclass
class RunResult:
    """A run folder, read: its identity and provenance (``run.json``), its summary and its
    records, each an :class:`EpisodeRecord` (motion) or :class:`TrialRecord` (task level)."""

    path: Path
    run: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    records: list[EpisodeRecord | TrialRecord] = field(default_factory=list)

    def metric(self, name: str) -> list[float]:
        """Every record's value of metric ``name`` (records without it are left out)."""
        return [float(r.metrics[name]) for r in self.records
                if isinstance(r.metrics.get(name), (int, float))]

    @property
    def mean(self) -> dict[str, float | None]:
        """Each summarised metric's mean, as ``summary.json`` has it."""
        return {k: (v.get("mean") if isinstance(v, dict) else None)
                for k, v in (self.summary.get("metrics") or {}).items()}


def load_run(path: str | Path) -> RunResult:
    """The run in folder ``path``. A folder with no ``episodes.jsonl`` is a
    :class:`FileNotFoundError`; a record that is not one, an
    :class:`~recovlm.eval.records.EpisodeLogError` (a ``ValueError``) naming its line."""
    root = Path(path)
    log = root / "episodes.jsonl"
    if not log.is_file():
        raise FileNotFoundError(f"{root} holds no run: there is no {log.name} in it")
    records = read_records(log)

    def _json(name: str) -> dict[str, Any]:
        f = root / name
        return json.loads(f.read_text(encoding="utf-8")) if f.is_file() else {}

    return RunResult(root, _json("run.json"), _json("summary.json"), records)
