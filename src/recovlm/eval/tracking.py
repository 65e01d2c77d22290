"""Experiment trackers: every finished episode's metrics, and each cell's summary, sent to
TensorBoard or Weights & Biases as the run goes (``--log tensorboard|wandb`` on ``run`` and
``bench``).

The run folder stays the record (episodes.jsonl, summary.json); a tracker is a view of it for
people who keep their experiments there. Scalars are named ``CELL/METRIC``, one point per
episode (step: the episode's order of landing in that cell), and ``CELL/summary/METRIC``
(the mean) when a cell is done; the model calls, tokens and cost of each episode go along as
``CELL/calls``, ``CELL/tokens`` and ``CELL/cost_usd``.

- ``tensorboard``: event files under ``OUT/tensorboard/`` (``tensorboard --logdir OUT``),
  written with the ``tensorboard`` package's own event writer (no TensorFlow, no torch).
- ``wandb``: a W&B run in project ``recovlm`` (``WANDB_PROJECT`` overrides) named after the
  folder, its config the run's identity; ``WANDB_MODE=offline`` keeps it on disk under
  ``OUT/wandb/`` for ``wandb sync`` later. The key comes from ``WANDB_API_KEY`` or
  ``wandb login``, never from recovlm, and is not written anywhere by it.

Both are optional extras (``pip install 'recovlm[log]'``); asking for one that is not
installed is one line saying how to install it.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any, Protocol

TRACKERS = ("tensorboard", "wandb")
INSTALL = "pip install 'recovlm[log]'"


class Tracker(Protocol):
    def scalars(self, values: dict[str, float], step: int) -> None: ...

    def close(self) -> None: ...


def _numbers(record: dict[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in (record.get("metrics") or {}).items():
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v)):
            out[k] = float(v)
    return out


class TensorBoardTracker:
    """Scalars into a TensorBoard event file (``OUT/tensorboard/``)."""

    def __init__(self, out: Path) -> None:
        try:
            from tensorboard.compat.proto import event_pb2, summary_pb2
            from tensorboard.summary.writer.event_file_writer import EventFileWriter
        except ImportError:
            raise ValueError(f"--log tensorboard needs the tensorboard package: {INSTALL}") from None
        self._event, self._summary = event_pb2, summary_pb2
        self.logdir = Path(out) / "tensorboard"
        self.writer = EventFileWriter(str(self.logdir))

    def scalars(self, values: dict[str, float], step: int) -> None:
        value = [self._summary.Summary.Value(tag=k, simple_value=v) for k, v in values.items()]
        self.writer.add_event(self._event.Event(wall_time=time.time(), step=step,
                                                summary=self._summary.Summary(value=value)))
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


class WandbTracker:
    """Scalars into a W&B run (``WANDB_MODE=offline``: on disk under ``OUT/wandb/``)."""

    def __init__(self, out: Path, name: str, config: dict[str, Any]) -> None:
        try:
            import wandb
        except ImportError:
            raise ValueError(f"--log wandb needs the wandb package: {INSTALL}") from None
        Path(out).mkdir(parents=True, exist_ok=True)
        try:
            self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "recovlm"), name=name,
                                  dir=str(out), config=config, reinit="finish_previous")
        except Exception as err:  # no key and not offline, a server that refuses...
            raise ValueError(f"--log wandb: W&B would not start a run ({type(err).__name__}: "
                             f"{str(err).splitlines()[0][:160]}); log in (wandb login), or "
                             "set WANDB_MODE=offline to keep the run on disk") from None

    def scalars(self, values: dict[str, float], step: int) -> None:
        self.run.log(values)

    def close(self) -> None:
        self.run.finish()


class CellTracker:
    """What the commands call: an episode of a cell landed, a cell finished."""

    def __init__(self, tracker: Tracker) -> None:
        self.tracker = tracker
        self.counts: dict[str, int] = {}
        self.step = 0

    def episode(self, cell: str, record: dict[str, Any]) -> None:
        from recovlm.eval.progress import Usage

        usage = Usage()
        usage.add(record)
        values = {f"{cell}/{k}": v for k, v in _numbers(record).items()}
        values.update({f"{cell}/calls": float(usage.calls), f"{cell}/tokens": float(usage.tokens),
                       f"{cell}/cost_usd": usage.cost_usd})
        self.counts[cell] = self.counts.get(cell, 0) + 1
        self.tracker.scalars(values, self.step)
        self.step += 1

    def summary(self, cell: str, summary: dict[str, Any]) -> None:
        means = {f"{cell}/summary/{k}": float(m["mean"])
                 for k, m in (summary.get("metrics") or {}).items()
                 if isinstance(m, dict) and isinstance(m.get("mean"), (int, float))
                 and math.isfinite(float(m["mean"]))}
        if means:
            self.tracker.scalars(means, self.step)

    def close(self) -> None:
        self.tracker.close()


def make_tracker(kind: str | None, out: Path, name: str,
                 config: dict[str, Any] | None = None) -> CellTracker | None:
    """The tracker ``kind`` names (None: none), or a ValueError saying what is wrong."""
    if kind is None:
        return None
    if kind == "tensorboard":
        return CellTracker(TensorBoardTracker(out))
    if kind == "wandb":
        return CellTracker(WandbTracker(out, name, config or {}))
    raise ValueError(f"--log must be one of {', '.join(TRACKERS)}, not {kind!r}")
