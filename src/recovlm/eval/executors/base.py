"""The contract between a sweep and whatever runs its jobs.

A job is one unit of work of a kind (:mod:`recovlm.eval.kinds`): plain, picklable data that
names its kind and its cell. :class:`EpisodeJob` is the motion episode's (a cell key, a task
id, a policy name and its keyword options, the episode's index and seed, the cell folder its
frames go to). An :class:`EpisodeResult` is the record a job produced, or the error it met.
An :class:`Executor` takes jobs of any kind, yields results in the order they finish, and can
be cancelled: no new job starts, the ones in flight finish and are yielded.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable


@dataclass(frozen=True)
class EpisodeJob:
    """One motion episode of one sweep cell."""

    kind: ClassVar[str] = "motion"

    cell: str  # the cell's key (its folder name under the sweep's output)
    task: str
    policy: str
    policy_options: dict[str, Any] = field(hash=False)  # for make_policy(policy, **options)
    index: int  # the episode's index in its cell
    seed: int  # the episode seed (derived from the cell's run seed)
    out: str  # the cell folder: frames go to out/frames/epNNN
    save_frames: bool
    variation: str = "clean"  # the scene variation level (recovlm.sim.variation)
    #: the cell's identity fields, filled into the record (its task, policy, strategy...)
    meta: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)
    #: ``recovlm run``'s task and policy, already built (in-process executors only)
    bound_task: Any = field(default=None, hash=False, compare=False)
    bound_policy: Any = field(default=None, hash=False, compare=False)

    @property
    def key(self) -> int:
        return self.index

    @property
    def model_cache(self) -> tuple[str, str | None] | None:
        """(path, mode) of the response cache the policy opens, if it names a file."""
        from recovlm.eval.kinds import cache_file
        return cache_file(self.policy_options)

    @property
    def uses_model(self) -> bool:
        """True when the policy calls a VLM (its latency is worth threads)."""
        if self.bound_policy is not None:
            return getattr(self.bound_policy, "vlm", None) is not None
        return bool(self.policy_options.get("vlm"))


@dataclass(frozen=True)
class EpisodeResult:
    """What became of a job: its ``record`` (the episode as :func:`run_episode` returns it),
    or an ``error`` (``Type: message``), ``fatal`` when it must stop the sweep (an outage,
    an output folder that cannot be written)."""

    job: Any  # an EpisodeJob, a TrialJob...: a job of any kind
    record: dict[str, Any] | None = None
    error: str | None = None
    fatal: bool = False
    detail: str = ""  # the traceback, for an error
    #: the exception itself, where it did not cross a process (a one-cell run re-raises it)
    exception: BaseException | None = field(default=None, compare=False, repr=False)

    @property
    def ok(self) -> bool:
        return self.error is None


@runtime_checkable
class Executor(Protocol):
    """Runs jobs of any kind. Use as a context manager; ``submit`` every job, then iterate
    ``results`` (each finished job exactly once, in the order they finish); ``cancel`` stops
    new jobs from starting (those in flight still finish and are yielded)."""

    def submit(self, jobs: Iterable[Any]) -> None: ...

    def results(self) -> Iterator[EpisodeResult]: ...

    def cancel(self) -> None: ...

    def __enter__(self) -> "Executor": ...

    def __exit__(self, *exc: Any) -> None: ...
