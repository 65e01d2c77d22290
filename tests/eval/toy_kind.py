"""A kind of job that is not recovlm's, for the tests: it shows that a new kind is its own
module plus one line in :data:`recovlm.eval.kinds.KINDS` (the test adds the line), and it
probes the worker that runs it (its process, its environment, what it has imported).

A ``toy-count`` cell draws ``episodes`` seeded numbers; its metric ``value`` is the number.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from recovlm.eval.kinds import CellPlan, Metric, Worker
from recovlm.eval.records import Record
from recovlm.eval.stats import summarize_metric
from recovlm.eval.wiring import cell_identity
from recovlm.seeding import episode_seeds


class ToyRecord(Record):
    """A toy job's record: what every record has (:class:`Record`), and its index."""

    toy: int

    @property
    def key(self) -> int:
        return self.toy


@dataclass(frozen=True)
class ToyJob:
    kind: ClassVar[str] = "toy"
    cell: str
    index: int
    seed: int
    probe: str = "RECOVLM_PROBE"
    model_cache: ClassVar[None] = None

    @property
    def key(self) -> int:
        return self.index

    @property
    def uses_model(self) -> bool:
        return False


class ToyKind:
    name = "toy"
    record = ToyRecord
    options = frozenset({"scale"})
    metrics = (Metric("value", "score"),)

    def plan(self, cell: Any, out: Path, opts: Any, cfg: Any) -> CellPlan:
        jobs = [ToyJob(cell.key, i, s) for i, s in enumerate(episode_seeds(cell.seed, cell.episodes))]
        scale = float(dict(cell.options).get("scale", 1.0))
        return CellPlan("toy", cell.key, Path(out) / cell.key, cell_identity(cell),
                        {**cell.meta, "scale": scale}, jobs, context={"scale": scale})

    def run(self, job: ToyJob, worker: Worker) -> dict[str, Any]:
        calls = worker.keep("calls", lambda: [0])
        calls[0] += 1
        value = float(np.random.default_rng(job.seed).integers(0, 100))
        return {"toy": job.index, "seed": job.seed, "metrics": {"value": value},
                "pid": os.getpid(), "probe": os.environ.get(job.probe),
                "mujoco_loaded": "mujoco" in sys.modules, "worker_calls": calls[0]}

    def key(self, record: dict[str, Any]) -> Hashable:
        if "toy" not in record:
            raise ValueError("holds records of another kind, not toy counts")
        return int(record["toy"])

    def summarize(self, plan: CellPlan, records: list[dict[str, Any]]) -> dict[str, Any]:
        for r in records:
            ToyRecord.model_validate(r)
        values = [r["metrics"]["value"] * plan.context["scale"] for r in records]
        return {**plan.meta, "episodes": len(records),
                "metrics": {"value": summarize_metric("value", values)}}


TOY = ToyKind()
