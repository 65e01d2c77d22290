"""Kinds of jobs: what the harness runs, one protocol for every kind.

A sweep, ``recovlm run`` and the Python API run cells; a cell is jobs of one **kind** (a
motion episode, a task-level trial sample, a monitored Lego build, and whatever comes next).
The harness knows nothing else of a kind than this protocol, so the executors (inline, worker
processes with threads, Ray), the rate limiter, the response cache and the crash-safe log
(:mod:`recovlm.eval.cellrun`: lock, identity, resume, append, summarise) serve every kind
alike. A kind declares:

- ``record``: the typed record its jobs write, one line each in ``episodes.jsonl``;
- ``options``: the names of the group options a sweep config may give its cells;
- ``metrics``: each metric with its kind (:class:`Metric`: a rate, a distance, an angle...),
  what the statistics and the tables need to know of it;
- ``plan(cell, ...)``: a sweep cell as a :class:`CellPlan` (its folder, identity and jobs);
- ``run(job, worker)``: one job, anywhere: in this process, a worker thread, a Ray actor;
  ``worker`` (:class:`Worker`) keeps what is slow to build and holds the per-process GL lock;
- ``key(record)``: a record's identity in its log (a resume skips the jobs it holds);
- ``summarize(plan, records)``: ``summary.json`` from the cell's records, in job order.

**Adding a kind** is its own module with an object that speaks :class:`JobKind`, plus one
line in :data:`KINDS`. The table holds strings and each module is imported when first used,
so the harness imports no kind (and no task level) before it needs one.
"""

from __future__ import annotations

import contextlib
import importlib
import threading
from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

from recovlm.registry import UnknownNameError, unknown_message

if TYPE_CHECKING:
    from recovlm.eval.config import BenchConfig, Cell
    from recovlm.eval.options import BenchOptions

#: the kinds of jobs, by name: ``module:attribute`` of the object that speaks :class:`JobKind`,
#: and the tasks whose cells are of that kind (``None``: every registered motion task)
KINDS: dict[str, tuple[str, tuple[str, ...] | None]] = {
    "motion": ("recovlm.eval.motion_kind:MOTION", None),
    "task-level": ("recovlm.tasklevel.kind:TASK_LEVEL", ("lego-pick", "lego-place")),
    "build": ("recovlm.tasklevel.build_kind:BUILD", ("lego-build",)),
}

MetricType = Literal["rate", "distance", "angle", "count", "seconds", "score"]


@dataclass(frozen=True)
class Metric:
    """One metric of a kind: its name in the records, what it is (a ``rate`` is a mean of
    0/1 outcomes, with Wilson intervals; a ``distance`` or an ``angle`` a mean of
    measurements, with t intervals), whether more is better, and its unit."""

    name: str
    type: MetricType
    higher_is_better: bool = True
    unit: str = ""


@runtime_checkable
class Job(Protocol):
    """One job: plain, picklable data naming its kind and its cell (the folder it lands in),
    with ``key`` its record's identity in the cell and ``uses_model`` whether it calls a
    model (its latency is worth threads)."""

    kind: str
    cell: str

    @property
    def key(self) -> Hashable: ...

    @property
    def uses_model(self) -> bool: ...


@dataclass
class CellPlan:
    """A cell as the log sees it: its folder, its identity (what a resume must match), the
    meta its summary carries, and every job it has, in order (those already in its log are
    skipped)."""

    kind: str
    key: str
    out: Path
    identity: dict[str, Any]
    meta: dict[str, Any]
    jobs: list[Any]
    save_frames: bool = False
    #: what the kind's summary needs beyond the records (a suite's trial seeds...)
    context: dict[str, Any] = field(default_factory=dict)


class JobKind(Protocol):
    """What a kind of job declares (see the module's docstring)."""

    name: str
    record: type
    metrics: tuple[Metric, ...]
    options: frozenset[str]

    def plan(self, cell: "Cell", out: Path, opts: "BenchOptions", cfg: "BenchConfig"
             ) -> CellPlan: ...

    def run(self, job: Any, worker: "Worker") -> dict[str, Any]: ...

    def key(self, record: dict[str, Any]) -> Hashable: ...

    def summarize(self, plan: CellPlan, records: list[dict[str, Any]]) -> dict[str, Any]: ...


class UnknownKindError(UnknownNameError, ValueError):
    """A job kind that is not in :data:`KINDS`."""


_loaded: dict[str, Any] = {}
_load_lock = threading.Lock()


def job_kind(name: str) -> JobKind:
    """The kind named ``name`` (imported on first use)."""
    if name not in KINDS:
        raise UnknownKindError(unknown_message("job kind", name, sorted(KINDS)))
    target = KINDS[name][0]
    with _load_lock:
        if _loaded.get(name, (None,))[0] != target:
            module, _, attr = target.partition(":")
            _loaded[name] = (target, getattr(importlib.import_module(module), attr))
        return _loaded[name][1]


def adopt_kinds(table: dict[str, tuple[str, tuple[str, ...] | None]]) -> None:
    """Take the parent's table of kinds (a worker process forked before a kind was added
    there, by a plugin or a test, runs that kind's jobs too)."""
    KINDS.update(table)


def kind_of_task(task: str) -> str:
    """The kind a task's cells are: the kind that names the task in :data:`KINDS`, else
    (every registered motion task) ``motion``."""
    for name, (_, tasks) in KINDS.items():
        if tasks is not None and task in tasks:
            return name
    return "motion"


def kind_tasks() -> list[str]:
    """The tasks the kinds other than ``motion`` name (a sweep config may use them)."""
    return [t for _, tasks in KINDS.values() if tasks for t in tasks]


class Worker:
    """What one thread of an executor keeps between its jobs: objects slow to build (a
    task's MuJoCo scene, a cell's policy) under :meth:`keep`, the process's GL lock (one
    OpenGL/MuJoCo user at a time; model calls of other threads go on meanwhile), the rate
    limiter its model clients wait on, and :meth:`model_cache` (a cluster swaps a cache
    path for the cache every node shares)."""

    def __init__(self, limiter: Any = None, gl_lock: threading.Lock | None = None) -> None:
        self.limiter = limiter
        self.gl_lock = gl_lock or threading.Lock()
        self.kept: dict[Hashable, Any] = {}
        self.closers: list[Callable[[], None]] = []

    def keep(self, key: Hashable, make: Callable[[], Any],
             close: Callable[[Any], None] | None = None) -> Any:
        """The object kept under ``key``, made (once) by ``make``; ``close`` runs on it when
        the worker closes."""
        if key not in self.kept:
            value = self.kept[key] = make()
            if close is not None:
                self.closers.append(lambda: close(value))
        return self.kept[key]

    @contextlib.contextmanager
    def gl_turn(self) -> Iterator[None]:
        """This thread's turn at the process's simulator and renderers: the GL lock held,
        and on leaving no OpenGL context left current here, so the next thread may render
        a scene this one rendered (jobs whose scenes the process shares, such as the Lego
        trials, take their turns with this)."""
        with self.gl_lock:
            try:
                yield
            finally:
                from recovlm.sim.gl import release_current
                release_current()

    def model_cache(self, cache: Any, mode: str | None) -> Any:
        """The response cache a model client of this worker uses for ``cache`` (a path as
        the job names it): the path itself here."""
        return cache

    def model_options(self, fields: dict[str, Any]) -> Any:
        """A job's model options (the fields of a
        :class:`~recovlm.vlm.options.ModelOptions`, its ``cache`` a path), with this worker's
        cache for that path."""
        from recovlm.vlm.options import ModelOptions

        if fields.get("cache"):
            fields = {**fields, "cache": self.model_cache(fields["cache"],
                                                          fields.get("cache_mode"))}
        return ModelOptions.build(**fields)

    def run(self, job: Any) -> dict[str, Any]:
        """The job's record."""
        return job_kind(job.kind).run(job, self)

    def close(self) -> None:
        for close in self.closers:
            try:
                close()
            except Exception:  # closing a renderer that failed to open: nothing to keep
                pass
        self.closers = []


def cache_file(fields: dict[str, Any]) -> tuple[str, str | None] | None:
    """(path, mode) of the response cache file that model options (as a job carries them)
    name; None when they name none (an executor starts one shared cache per file)."""
    path = fields.get("cache")
    return (path, fields.get("cache_mode")) if isinstance(path, str) and path else None


def uses_model(jobs: Sequence[Any]) -> bool:
    return any(job.uses_model for job in jobs)
