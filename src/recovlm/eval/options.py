"""What a sweep is asked to do and what it did: :class:`BenchOptions` (how ``recovlm bench``
runs a plan: workers, concurrency, rate limits, resume, transport overrides) and
:class:`BenchResult` (summaries, skips, errors and counts of one invocation).

Kept apart from the sweep so that the executors, the task-level adapter and the CLI can name
these types without importing the orchestration.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class BenchOptions:
    """How a sweep runs; none of these change a cell's answers (see ``TRANSPORT_OPTIONS``)."""

    workers: int = 1
    max_concurrency: int = 8
    rpm: float | None = None
    tpm: float | None = None
    resume: bool = False
    save_frames: bool | None = None  # None: the config decides
    base_url: str | None = None
    cache: str | None = None
    cache_mode: str | None = None
    openvla_url: str | None = None
    timeout: float | None = None  # seconds per request (VLM and OpenVLA cells)
    executor: str | None = None  # local | ray; None: the config decides, else local
    address: str | None = None  # the Ray cluster (None: start one here; auto; ray://...)


@dataclass
class BenchResult:
    """What one invocation of a sweep did (a resumed sweep counts only what it ran)."""

    out: Path
    cells: dict[str, dict[str, Any]] = field(default_factory=dict)  # key -> summary
    skipped: dict[str, str] = field(default_factory=dict)  # key -> reason
    errors: dict[str, str] = field(default_factory=dict)  # key -> message
    outage: str | None = None  # the outage that stopped the sweep, if one did
    ran: int = 0  # motion episodes run by this invocation
    trials: int = 0  # task-level suite trials run by this invocation
    wall_s: float = 0.0

    @property
    def ran_total(self) -> int:
        """Motion episodes and task-level trials run by this invocation."""
        return self.ran + self.trials
