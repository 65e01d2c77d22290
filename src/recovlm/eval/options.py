"""What a sweep is asked to do and what it did: :class:`BenchOptions` (how ``recovlm bench``
runs a plan: workers, concurrency, rate limits, resume, transport overrides) and
:class:`BenchResult` (summaries, skips, errors and counts of one invocation).

Kept apart from the sweep so that the executors, the task-level adapter and the CLI can name
these types without importing the orchestration.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from recovlm.vlm.options import ModelOptions


@dataclass
class BenchOptions:
    """How a sweep runs; none of these change a cell's answers (see ``TRANSPORT_OPTIONS``)."""

    workers: int = 1
    max_concurrency: int = 8
    rpm: float | None = None
    tpm: float | None = None
    resume: bool = False
    save_frames: bool | None = None  # None: the config decides
    #: the command line's transport for the model cells (no spec: each cell names its
    #: model): base URL, cache and mode, timeout (VLM and OpenVLA cells), retry budget
    model: ModelOptions = field(default_factory=ModelOptions)
    openvla_url: str | None = None
    openpi_url: str | None = None  # the openpi policy server of openpi cells (ws://)
    executor: str | None = None  # local | ray; None: the config decides, else local
    address: str | None = None  # the Ray cluster (None: start one here; auto; ray://...)

    def as_json(self) -> dict[str, Any]:
        """For ``bench.json``: every option, the model's transport flat beside the others."""
        plain = {k: v for k, v in asdict(self).items() if k != "model"}
        return {**plain, **self.model.model_dump(mode="json", exclude={"spec"})}


@dataclass
class BenchResult:
    """What one invocation of a sweep did (a resumed sweep counts only what it ran)."""

    out: Path
    cells: dict[str, dict[str, Any]] = field(default_factory=dict)  # key -> summary
    skipped: dict[str, str] = field(default_factory=dict)  # key -> reason
    errors: dict[str, str] = field(default_factory=dict)  # key -> message
    outage: str | None = None  # the outage that stopped the sweep, if one did
    ran: int = 0  # motion episodes run by this invocation
    trials: int = 0  # jobs of the other kinds (task-level samples, builds...) run by it
    wall_s: float = 0.0
    #: jobs run by this invocation, by kind (recovlm.eval.kinds)
    by_kind: dict[str, int] = field(default_factory=dict)

    @property
    def ran_total(self) -> int:
        """Motion episodes and task-level trials run by this invocation."""
        return self.ran + self.trials

    def ran_text(self) -> str:
        """``12 episodes and 30 trials`` (and the jobs of other kinds): what ran."""
        text = f"{self.by_kind.get('motion', 0)} episodes and " \
               f"{self.by_kind.get('task-level', 0)} trials"
        others = [f"{n} {'builds' if k == 'build' else k + ' jobs'}"
                  for k, n in sorted(self.by_kind.items()) if k not in ("motion", "task-level")]
        return ", ".join([text, *others])
