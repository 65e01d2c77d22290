"""The monitored Lego build as a kind of job (:mod:`recovlm.eval.kinds`): one seeded build
program with one injected failure, every Pick and Place watched by a monitor (the reference
recoverer or a VLM), its recoveries executed (:mod:`.build`).

A :class:`BuildJob` runs anywhere a motion episode does. The build holds the process's GL
lock while it runs (its scene is stepped and photographed between the monitor's looks), so
builds of one worker process run one at a time; builds of several processes run together.
Its record, a :class:`BuildRecord`, is the build's result with its ``episode`` index. In a sweep config, ``tasks: [lego-build]``
runs ``episodes`` builds from the cell's seed on; a group's ``options`` may hold ``bricks``,
``rounds`` (recovery rounds per failure) and ``sampling``.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from recovlm.eval.kinds import CellPlan, Metric, Worker, cache_file
from recovlm.eval.outdir import OutputDirError
from pydantic import StrictInt, model_validator

from recovlm.eval.records import Record, is_trial
from recovlm.eval.wiring import cell_endpoint, cell_identity, wrap_policy_client

from .build import DEFAULT_BRICKS, DEFAULT_ROUNDS

if TYPE_CHECKING:
    from .build import BuildResult
    from recovlm.eval.config import BenchConfig, Cell
    from recovlm.eval.options import BenchOptions

#: group ``options`` a sweep's lego-build cells take
BUILD_OPTIONS = frozenset({"bricks", "rounds", "sampling", "image_max_side"})


class BuildRecord(Record):
    """A monitored build as ``episodes.jsonl`` holds it: its index, the monitor's identity,
    the rates (``metrics``) and the :class:`.build.BuildResult` (every check as ``events``)."""

    episode: StrictInt
    events: list[dict[str, Any]] = []

    @model_validator(mode="before")
    @classmethod
    def _checks_were_steps(cls, value: Any) -> Any:
        """Records before builds had a layout of their own kept their checks as ``steps``."""
        if isinstance(value, dict) and "events" not in value and "steps" in value:
            value = {k: v for k, v in value.items() if k != "steps"} | {"events": value["steps"]}
        return value

    @property
    def key(self) -> int:
        return self.episode

    def result(self) -> "BuildResult":
        from .build import BuildResult

        return BuildResult.model_validate(self.model_dump(exclude_none=True))


@dataclass(frozen=True)
class MonitorSpec:
    """How a worker builds a cell's monitor (plain data; see :func:`.monitor.make_monitor`)."""

    policy: str
    strategy: str | None
    model: dict[str, Any]
    sampling: str | None = None

    def build(self, worker: Worker) -> Any:
        from .monitor import make_monitor

        monitor = make_monitor(self.policy, self.strategy, worker.model_options(self.model),
                               self.sampling)
        wrap_policy_client(getattr(monitor, "recoverer", monitor), worker.limiter)
        return monitor


@dataclass(frozen=True)
class BuildJob:
    """One build of one cell."""

    kind: ClassVar[str] = "build"
    cell: str
    index: int
    seed: int
    monitor: Any = field(compare=False)  # a MonitorSpec, or a monitor object
    out: str = ""
    bricks: int = 3
    rounds: int = 2
    variation: str = "clean"

    @property
    def key(self) -> int:
        return self.index

    @property
    def uses_model(self) -> bool:
        if isinstance(self.monitor, MonitorSpec):
            return self.monitor.policy == "vlm"
        return getattr(self.monitor, "model", None) is not None

    @property
    def model_cache(self) -> tuple[str, str | None] | None:
        return cache_file(self.monitor.model) if isinstance(self.monitor, MonitorSpec) else None


class BuildKind:
    """Monitored builds: completed, injected failure detected and recovered, false alarms."""

    name = "build"
    record = BuildRecord
    options = BUILD_OPTIONS
    metrics = (
        Metric("completed", "rate"), Metric("detection", "rate"), Metric("recovered", "rate"),
        Metric("false_alarms", "count", higher_is_better=False),
        Metric("rounds", "count", higher_is_better=False),
        Metric("skills_executed", "count"), Metric("model_calls", "count"),
        Metric("cost_usd", "score", higher_is_better=False, unit="USD"),
    )

    def plan(self, cell: "Cell", out: Path, opts: "BenchOptions", cfg: "BenchConfig"
             ) -> CellPlan:
        from .kind import cell_model_options

        o = dict(cell.options)
        spec = MonitorSpec(cell.policy, cell.strategy,
                           cell_model_options(cell, opts, cfg).model_dump(exclude_none=True),
                           o.get("sampling"))
        monitor = spec.build(Worker())  # checks the options before any job runs
        seeds = list(range(cell.seed, cell.seed + cell.episodes))
        return build_plan(seeds, Path(out) / cell.key, spec, monitor,
                          cell_identity(cell, cell_endpoint(cell, opts, cfg.base_url)),
                          bricks=int(o.get("bricks", DEFAULT_BRICKS)),
                          rounds=int(o.get("rounds", DEFAULT_ROUNDS)),
                          variation=cell.variation, key=cell.key)

    def run(self, job: BuildJob, worker: Worker) -> dict[str, Any]:
        from .build import build_record, make_program, run_build
        from .trials import _world

        monitor = (job.monitor if not isinstance(job.monitor, MonitorSpec)
                   else worker.keep(("monitor", job.cell), lambda: job.monitor.build(worker)))
        program = make_program(job.seed, job.bricks)
        with worker.gl_turn():
            result = run_build(program, monitor, rounds=job.rounds, lw=_world(job.variation),
                               images=Path(job.out) / "images" / f"seed{job.seed}")
        return build_record(job.index, result, monitor)

    def key(self, record: dict[str, Any]) -> Hashable:
        if is_trial(record) or record.get("episode") is None:
            raise ValueError("holds task-level trials, not builds")
        return int(record["episode"])

    def check_resumed(self, plan: CellPlan, done: dict[Hashable, dict[str, Any]]) -> None:
        for job in plan.jobs:
            r = done.get(job.index)
            if r is not None and r.get("seed") != job.seed:
                raise OutputDirError(f"{plan.out / 'episodes.jsonl'}: build {job.index} has "
                                     f"seed {r.get('seed')}, this run expects {job.seed}")

    def summarize(self, plan: CellPlan, records: list[dict[str, Any]]) -> dict[str, Any]:
        from .build import summarize_builds

        return {**plan.meta,
                **summarize_builds([BuildRecord.model_validate(r).result() for r in records])}


BUILD = BuildKind()


def build_plan(seeds: list[int], out: Path, monitor: Any, built: Any,
               identity: dict[str, Any], *, bricks: int, rounds: int,
               variation: str = "clean", key: str | None = None) -> CellPlan:
    """Builds of ``seeds`` as a cell: ``monitor`` is what the jobs carry (a
    :class:`MonitorSpec`, or the monitor object for in-process runs); ``built`` the monitor
    itself, for the summary's meta."""
    from .build import BUILD_VERSION, make_program

    if not seeds:
        raise ValueError("a build run needs at least one seed")
    for s in seeds:  # bad seeds fail before any run
        make_program(s, bricks)
    out = Path(out)
    base = BuildJob(key or out.name, 0, seeds[0], monitor, str(out), bricks, rounds, variation)
    jobs = [replace(base, index=i, seed=s) for i, s in enumerate(seeds)]
    meta = {"task": "lego-build", "policy": built.name, "strategy": built.strategy,
            "model": built.model, "variation": variation, "seeds": seeds, "bricks": bricks,
            "rounds": rounds, "version": BUILD_VERSION,
            **({"endpoint": identity["endpoint"]} if identity.get("endpoint") else {})}
    return CellPlan("build", key or out.name, out, identity, meta, jobs)


def run_builds(seeds: list[int], out: Path, *, n_bricks: int = DEFAULT_BRICKS,
               rounds: int = DEFAULT_ROUNDS, monitor: Any = None,
               variation: str = "clean", resume: bool = False,
               on_build: Callable[[dict[str, Any]], None] | None = None,
               on_start: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """``recovlm run lego-build``: one build per seed, ``DIR/episodes.jsonl`` (one record per
    build, appended as each finishes), the checks' photos in ``DIR/images/seed<k>/``, and
    ``DIR/summary.json``: a one-cell run of build jobs (:mod:`.build_kind`) through the
    harness's one log. With ``resume`` the builds already logged are kept and only the
    other seeds run; the folder must hold the same run (monitor, model, bricks, rounds,
    level, first seed). A model outage stops the run with the build in flight unlogged.
    ``on_build(record)`` is called as each build lands, ``on_start(builds, already)`` once
    the folder is open."""
    from recovlm.eval.cellrun import run_cell
    from recovlm.eval.executors.local import InlineExecutor
    from recovlm.eval.runner import run_identity
    from recovlm.sim.variation import check_level

    from .monitor import ReferenceMonitor

    variation = check_level(variation)
    monitor = monitor or ReferenceMonitor()
    out = Path(out)
    log = out / "episodes.jsonl"
    if log.exists() and log.stat().st_size and not resume:
        raise FileExistsError(f"{log} exists; pass --resume or choose another --out")
    identity = run_identity({"task": "lego-build", "policy": monitor.name,
                             "strategy": monitor.strategy, "model": monitor.model},
                            seeds[0] if seeds else 0,
                            {"bricks": n_bricks, "rounds": rounds,
                             "variation": None if variation == "clean" else variation},
                            kind="build")
    plan = build_plan(seeds, out, monitor, monitor, identity, bricks=n_bricks, rounds=rounds,
                      variation=variation)
    return run_cell(plan, lambda jobs: InlineExecutor(), resume,
                    on_land=(lambda _job, r: on_build(r)) if on_build else None,
                    on_start=on_start)
