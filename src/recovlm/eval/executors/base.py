"""The contract between a sweep and whatever runs its episodes.

An :class:`EpisodeJob` is everything needed to run one episode anywhere: plain, picklable
data (a cell key, a task id, a policy name and its keyword options, the episode's index and
seed, the cell folder its frames go to). An :class:`EpisodeResult` is the record it produced,
or the error it met. An :class:`Executor` takes jobs, yields results in the order they
finish, and can be cancelled: no new job starts, the ones in flight finish and are yielded.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable


@dataclass(frozen=True)
class EpisodeJob:
    """One motion episode of one sweep cell."""

    cell: str  # the cell's key (its folder name under the sweep's output)
    task: str
    policy: str
    policy_options: dict[str, Any] = field(hash=False)  # for make_policy(policy, **options)
    index: int  # the episode's index in its cell
    seed: int  # the episode seed (derived from the cell's run seed)
    out: str  # the cell folder: frames go to out/frames/epNNN
    save_frames: bool
    variation: str = "clean"  # the scene variation level (recovlm.sim.variation)

    @property
    def uses_model(self) -> bool:
        """True when the policy calls a VLM (its latency is worth threads)."""
        return bool(self.policy_options.get("vlm"))


@dataclass(frozen=True)
class EpisodeResult:
    """What became of a job: its ``record`` (the episode as :func:`run_episode` returns it),
    or an ``error`` (``Type: message``), ``fatal`` when it must stop the sweep (an outage,
    an output folder that cannot be written)."""

    job: EpisodeJob
    record: dict[str, Any] | None = None
    error: str | None = None
    fatal: bool = False
    detail: str = ""  # the traceback, for an error

    @property
    def ok(self) -> bool:
        return self.error is None


@runtime_checkable
class Executor(Protocol):
    """Runs episode jobs. Use as a context manager; ``submit`` every job, then iterate
    ``results`` (each finished job exactly once, in the order they finish); ``cancel`` stops
    new jobs from starting (those in flight still finish and are yielded)."""

    def submit(self, jobs: Iterable[EpisodeJob]) -> None: ...

    def results(self) -> Iterator[EpisodeResult]: ...

    def cancel(self) -> None: ...

    def __enter__(self) -> "Executor": ...

    def __exit__(self, *exc: Any) -> None: ...
