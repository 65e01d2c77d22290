"""Sweep configurations for ``recovlm bench``: a YAML file validated with pydantic.

A config lists *groups*; each group is a cross product ``tasks x policies x strategies x
models x seeds`` with a number of episodes. One *cell* (one output folder) is a task, a policy,
a strategy and a model; a group with several seeds gives one folder per seed.

    name: smoke
    episodes: 2           # default for every group
    seed: 0
    groups:
      - name: reference
        tasks: [target-reach]
        policies: [reference]

Ids are checked against what is registered (task registry, the failure table's suites,
policy factory, strategy presets, VLM backends): an unknown one is a clear error naming the
field (``groups[1].tasks[0]``). A model policy cell without a model is *skipped* with a
reason.

Configs are read defensively: at most :data:`MAX_CONFIG_BYTES`, UTF-8 text, no YAML anchors or
aliases (a "billion laughs" config expands to gigabytes), group ``options`` limited to the
keys the cells use (:data:`MOTION_OPTIONS`, :data:`TASK_LEVEL_OPTIONS`), non-negative seeds,
and each cell named once: two groups that name the same cell are merged when they agree (seed,
episodes, options) and refused when they differ, since one of them would otherwise be dropped.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from collections.abc import Iterator
from typing import Annotated, Any, Literal

import yaml

from recovlm import plainyaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from recovlm.sim.variation import VariationLevel
from recovlm.skills.failures import SUITES

TASK_LEVEL_SUITES = tuple(SUITES)  # the failure table's suites (skills/failure_types.yaml)
#: policies that take a strategy and a model spec
MODEL_POLICIES = ("vlm", "pivot")
#: the policies a prompt strategy applies to (PIVOT has its own prompt)
STRATEGY_POLICIES = ("vlm",)


class ConfigError(ValueError):
    """A config that cannot be used; the message names the file and the field."""


#: the largest config file read (the shipped paper.yaml is ~3 KB)
MAX_CONFIG_BYTES = 1_000_000
#: the most cells one config may expand to
MAX_CELLS = 10_000
#: the most episodes (or task-level samples) one config may ask for in all: a sweep's jobs
#: are built before any runs, and 10,000 seeds x 100,000 episodes would be 10^9 of them
MAX_JOBS = 1_000_000
#: group ``options`` for motion cells (passed to recovlm.policies.factory.make_policy)
MOTION_OPTIONS = frozenset({"image_max_side", "prompt_dir", "params", "scale", "unnorm_key",
                            "openvla_url", "openpi_url", "replan_steps", "timeout", "cache",
                            "cache_mode", "base_url", "monitor", "failure", "fail_rate"})
#: group ``options`` for the task-level suites (recovlm.tasklevel.kind)
TASK_LEVEL_OPTIONS = frozenset({"structure_sets", "failures", "replan_rounds", "image_max_side",
                                "judge", "repeats", "sampling"})


class Group(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str | None = None
    tasks: list[str] = Field(min_length=1)
    policies: list[str] = Field(default_factory=lambda: ["reference"], min_length=1)
    strategies: list[str | None] = Field(default_factory=lambda: [None], min_length=1)
    #: whose words ask the model (``recovlm`` | ``paper``, or both: one cell each); default
    #: each strategy's own (recovlm's, unless a spec says ``+wording=paper``)
    wording: list[Literal["recovlm", "paper"]] | None = None
    models: list[str | None] = Field(default_factory=lambda: [None], min_length=1)
    seeds: list[Annotated[int, Field(ge=0)]] | None = None
    episodes: int | None = Field(default=None, gt=0, le=100_000)
    #: which paper table the group reproduces ("I", "II", "III"), for the report
    table: str | None = None
    #: extra options for make_policy (e.g. cache settings, OpenVLA url)
    options: dict[str, Any] = Field(default_factory=dict)
    #: scene variation level(s) (clean | mild | hard, or a list: one cell per level);
    #: default the config's ``variation``
    variation: list[VariationLevel] | None = None

    @field_validator("variation", "wording", mode="before")
    @classmethod
    def _levels(cls, v: Any) -> Any:
        return [v] if isinstance(v, str) else v

    def worded_strategies(self) -> list[str | None]:
        """Each strategy in each of the group's wordings (``full`` -> ``full+wording=paper``)."""
        from recovlm.prompting.strategy import with_wording

        if not self.wording:
            return list(self.strategies)
        return [with_wording(s or "full", w) for s in self.strategies for w in self.wording]


class BenchConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = "bench"
    description: str = ""
    episodes: int = Field(default=10, gt=0, le=100_000)
    seed: int = Field(default=0, ge=0)
    save_frames: bool = True
    base_url: str | None = None
    cache: str | None = None
    cache_mode: str | None = None
    #: the scene variation level of groups that name none (clean: the paper's scenes)
    variation: VariationLevel = "clean"
    #: where the episodes run (``--executor`` and ``--address`` override): local | ray
    executor: Literal["local", "ray"] | None = None
    address: str | None = None  # the Ray cluster: auto, ray://host:10001 (None: a local Ray)
    groups: list[Group] = Field(min_length=1)

    @field_validator("cache_mode")
    @classmethod
    def _mode(cls, v: str | None) -> str | None:
        if v is not None and v not in ("use", "refresh", "replay"):
            raise ValueError("must be one of use, refresh, replay")
        return v


@dataclass(frozen=True)
class Cell:
    """One output folder: a task, a policy, a strategy, a model (and the run seed)."""

    task: str
    policy: str
    strategy: str | None
    model: str | None
    seed: int
    episodes: int
    group: str
    table: str | None = None
    options: tuple[tuple[str, Any], ...] = ()
    multi_seed: bool = False
    skip: str | None = None  # why this cell cannot run (a model policy with no model)
    variation: str = "clean"  # scene variation level (recovlm.sim.variation)

    @property
    def key(self) -> str:
        strategy = self.strategy or "-"
        if strategy.lower().endswith((".yaml", ".yml")):  # a strategy file: its path, slugged
            strategy = _slug(strategy)
        monitor = dict(self.options).get("monitor")  # a watched policy: its own cell
        policy = f"{self.policy}+monitor={monitor}" if monitor else self.policy
        parts = [self.task, policy, strategy, _slug(self.model) if self.model else "-"]
        if self.multi_seed:
            parts.append(f"seed{self.seed}")
        if self.variation != "clean":  # clean cells keep the folder names they always had
            parts.append(self.variation)
        return "__".join(parts)

    @property
    def kind(self) -> str:
        """The kind of its jobs (:data:`recovlm.eval.kinds.KINDS`)."""
        from recovlm.eval.kinds import kind_of_task
        return kind_of_task(self.task)

    @property
    def meta(self) -> dict[str, Any]:
        monitor = dict(self.options).get("monitor")  # a watched policy's (else no entry)
        return {"task": self.task, "policy": self.policy, "strategy": self.strategy,
                "model": self.model, "group": self.group, "table": self.table, "cell": self.key,
                "variation": self.variation, **({"monitor": monitor} if monitor else {})}


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-")


@dataclass
class Plan:
    config: BenchConfig
    cells: list[Cell] = field(default_factory=list)
    source: str = ""
    merged: list[str] = field(default_factory=list)  # cells two groups named, merged into one

    @property
    def runnable(self) -> list[Cell]:
        return [c for c in self.cells if c.skip is None]

    @property
    def skipped(self) -> list[Cell]:
        return [c for c in self.cells if c.skip is not None]


def config_dirs() -> list[Path]:
    """Where config names are looked up: ./configs, the repository's configs/, package data.

    The installed copies live in ``recovlm/report/`` (already package data); a test keeps them
    byte-identical to ``configs/``.
    """
    dirs = [Path.cwd() / "configs", Path(__file__).resolve().parents[3] / "configs"]
    for package, sub in (("recovlm", "configs"), ("recovlm", "report")):
        try:  # installed copies (package data); report/ ships smoke.yaml and paper.yaml
            dirs.append(Path(str(resources.files(package).joinpath(sub))))
        except Exception:
            pass
    seen: list[Path] = []
    for d in dirs:
        if d not in seen:
            seen.append(d)
    return seen


def resolve_config(name: str | Path) -> Path:
    """A path, or a shipped config's name (``smoke``, ``paper``, ``paper.yaml``)."""
    p = Path(name)
    if p.is_file():
        return p
    stem = p.name if p.suffix in (".yaml", ".yml") else f"{p.name}.yaml"
    for d in config_dirs():
        if (d / stem).is_file():
            return d / stem
    raise ConfigError(f"config {str(name)!r} not found (not a file; no {stem} in "
                      f"{', '.join(str(d) for d in config_dirs())})")


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "config"


def load_config(path: str | Path) -> BenchConfig:
    path = resolve_config(path)
    try:
        size = path.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: {size:,} bytes is too large for a sweep config (at most "
                              f"{MAX_CONFIG_BYTES:,})")
        data = path.read_bytes()
    except OSError as err:
        raise ConfigError(f"{path}: cannot be read: {err.strerror or err}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (not UTF-8); a sweep config is YAML") from None
    if "\x00" in text:
        raise ConfigError(f"{path}: not a text file (it holds NUL bytes); a sweep config is YAML")
    try:
        raw = plainyaml.load(text)
    except plainyaml.YAMLAliasError as err:
        raise ConfigError(f"{path}: {err} (in a sweep config)") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {' '.join(str(err).split())}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping with 'groups', got {type(raw).__name__}")
    try:
        return BenchConfig.model_validate(raw)
    except ValidationError as err:
        lines = [f"{_loc(e['loc'])}: {e['msg']}" for e in err.errors()]
        raise ConfigError(f"{path}: invalid config: " + "; ".join(lines)) from None


def expand(cfg: BenchConfig, source: str = "", only_tasks: list[str] | None = None,
           only_policies: list[str] | None = None) -> Plan:
    """The cells of a config, validated against the registered ids; unknown ids raise."""
    plan = Plan(cfg, source=source)
    seen: dict[str, tuple[int, str]] = {}
    for gi, g in enumerate(cfg.groups):
        where = f"groups[{gi}]"
        _check_group(g, where, source)
        for cell in _group_cells(cfg, g, gi, only_tasks, only_policies):
            if cell.key in seen:
                _merge(plan, seen, cell, where, source)
                continue
            seen[cell.key] = (len(plan.cells), where)
            plan.cells.append(cell)
            if len(plan.cells) > MAX_CELLS:
                raise ConfigError(f"{source}: more than {MAX_CELLS:,} cells; split the sweep "
                                  "into several configs")
    jobs = sum(c.episodes for c in plan.cells)
    if jobs > MAX_JOBS:
        raise ConfigError(f"{source}: {jobs:,} episodes in all, more than the {MAX_JOBS:,} one "
                          "sweep may run; split the sweep into several configs")
    return plan


def _check_group(g: Group, where: str, source: str) -> None:
    """Every id of a group is registered and its options are ones its cells take."""
    from recovlm.policies.factory import POLICIES
    from recovlm.prompting.strategy import strategy_ids
    from recovlm.tasks.registry import task_ids
    from recovlm.vlm.factory import parse_spec

    from recovlm.eval.kinds import job_kind, kind_of_task, kind_tasks

    tasks, policies, strategies = set(task_ids()) | set(kind_tasks()), set(POLICIES), \
        set(strategy_ids())
    for ti, t in enumerate(g.tasks):
        if t not in tasks:
            raise ConfigError(f"{source}: {where}.tasks[{ti}]: unknown task {t!r}; known: "
                              f"{', '.join(sorted(tasks))}")
    for pi, p in enumerate(g.policies):
        if p not in policies:
            raise ConfigError(f"{source}: {where}.policies[{pi}]: unknown policy {p!r}; "
                              f"known: {', '.join(sorted(policies))}")
    for si, st in enumerate(g.worded_strategies()):
        if st is not None and st not in strategies and not _composable(st):
            raise ConfigError(f"{source}: {where}.strategies[{si}]: unknown strategy {st!r}; "
                              f"known: {', '.join(sorted(strategies))}")
    for mi, m in enumerate(g.models):
        if m is not None:
            try:
                parse_spec(m)
            except ValueError as err:
                raise ConfigError(f"{source}: {where}.models[{mi}]: {err}") from None
    # the options of the group's kinds (a group mixing kinds takes either's)
    allowed = frozenset().union(*(job_kind(k).options
                                  for k in sorted({kind_of_task(t) for t in g.tasks})))
    unknown = sorted(set(g.options) - allowed)
    if unknown:
        raise ConfigError(f"{source}: {where}.options: unknown option(s) {unknown}; a group "
                          f"of these tasks takes {', '.join(sorted(allowed))}")


def _group_cells(cfg: BenchConfig, g: Group, gi: int, only_tasks: list[str] | None,
                 only_policies: list[str] | None) -> Iterator[Cell]:
    """A group's cross product, in order, less what ``only_tasks``/``only_policies`` leave out."""
    seeds = g.seeds or [cfg.seed]
    episodes = g.episodes or cfg.episodes
    for t in g.tasks:
        for p in g.policies:
            # a watched policy's cells take the group's models and strategies: its corrector's
            watched = g.options.get("monitor") is not None and any(m is not None for m in g.models)
            takes_model = p in MODEL_POLICIES or watched
            worded = p in STRATEGY_POLICIES or watched
            for s in (g.worded_strategies() if worded else [None]):
                for m in (g.models if takes_model else [None]):
                    for seed, level in ((sd, lv) for sd in seeds
                                        for lv in (g.variation or [cfg.variation])):
                        if only_tasks and t not in only_tasks:
                            continue
                        if only_policies and p not in only_policies and m not in only_policies:
                            continue
                        skip = (f"policy {p} needs a model (set models in groups[{gi}])"
                                if takes_model and m is None else _unworded(t, s))
                        yield Cell(t, p, s, m, seed, episodes, g.name or f"group{gi}", g.table,
                                   tuple(sorted(g.options.items())), len(seeds) > 1, skip,
                                   level)


def _unworded(task: str, strategy: str | None) -> str | None:
    """Why a cell asked in the paper's words cannot run: the release has none for its task."""
    from recovlm.eval.runner import strategy_wording
    from recovlm.prompting.templates import paper_worded_tasks

    if strategy_wording(strategy) != "paper":  # a spec's "+wording=paper" or a file's part
        return None
    worded = paper_worded_tasks()
    if task in worded:
        return None
    if task in TASK_LEVEL_SUITES:
        return None if strategy.startswith("decomposed") else (
            f"the paper's release has only its optimized task-level conversation: {task} "
            "takes decomposed in the paper's words, not original")
    return (f"the paper's release has no words for {task} (wording paper exists for "
            f"{', '.join(worded)} and the task-level suites)")


#: what two groups naming one cell must agree on to be merged into that one cell
_MERGE_FIELDS = ("seed", "episodes", "options", "skip")


def _merge(plan: Plan, seen: dict[str, tuple[int, str]], cell: Cell, where: str,
           source: str) -> None:
    """A cell named by a second group: merged into the first (one folder, both groups and
    tables recorded, and said in ``plan.merged``) when they agree on what it runs; else the
    config is refused, since one of them would be dropped."""
    index, first = seen[cell.key]
    old = plan.cells[index]
    if first == where:
        raise ConfigError(f"{source}: {where} names the cell {cell.key} twice; remove the "
                          "duplicate")
    diffs = [f"{f} {getattr(old, f)!r} in {first}, {getattr(cell, f)!r} in {where}"
             for f in _MERGE_FIELDS if getattr(old, f) != getattr(cell, f)]
    if diffs:
        raise ConfigError(f"{source}: {first} and {where} both name the cell {cell.key} but "
                          f"differ ({'; '.join(diffs)}); one folder holds one run: make them "
                          "agree or remove the cell from one group")
    tables = [t for t in dict.fromkeys((old.table or "").split("+") + [cell.table or ""]) if t]
    plan.cells[index] = replace(old, group=f"{old.group}+{cell.group}",
                                table="+".join(tables) or None)
    plan.merged.append(f"{cell.key}: {first} and {where} (same seed, episodes and options)")


def _composable(spec: str) -> bool:
    try:
        from recovlm.prompting.strategy import get_strategy
        get_strategy(spec)
        return True
    except Exception:
        return False


#: ``recovlm bench``'s overrides of a config: what each sets, and the flag that set it
OVERRIDE_FLAGS = {"episodes": "--episodes", "seed": "--seed", "seeds": "--seeds",
                  "strategies": "--strategies", "models": "--models", "variation": "--variation"}


def apply_overrides(cfg: BenchConfig, overrides: dict[str, Any], source: str = "") -> BenchConfig:
    """The command line's overrides on every group they apply to, checked as the config's own
    fields are (a bad value is one line naming its flag): ``episodes`` (task-level groups: trial
    seeds per structure set and failure type), ``seed`` (every group's run seed; a group's own
    ``seeds`` list is dropped) or ``seeds`` (a list of run seeds for every group), and, for the
    groups with a model policy (``vlm``), ``strategies`` and ``models``; ``variation`` (a list
    of levels) for every group. ``None`` or an empty list leaves a field as the config has it."""
    o = {k: v for k, v in overrides.items() if v is not None and v != []}
    unknown = set(o) - set(OVERRIDE_FLAGS)
    if unknown:
        raise ConfigError(f"unknown override(s) {sorted(unknown)}; these exist: "
                          f"{', '.join(OVERRIDE_FLAGS)}")
    if "seed" in o and "seeds" in o:
        raise ConfigError("--seed and --seeds both given: --seed S runs one run seed, --seeds "
                          "A,B,C several; give one")
    data = cfg.model_dump()
    for key in ("episodes", "seed"):
        if key in o:
            data[key] = o[key]
    for g in data["groups"]:
        model_group = "vlm" in g["policies"]
        for key in ("episodes", "seeds", "variation"):
            if key in o:
                g[key] = o[key]
        if "seed" in o:
            g["seeds"] = None
        for key in ("strategies", "models"):
            if key in o and model_group:
                g[key] = o[key]
    try:
        return BenchConfig.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        field = next((x for x in reversed(first["loc"]) if isinstance(x, str)), "")
        flag = OVERRIDE_FLAGS.get(field, field)
        raise ConfigError(f"{flag}: {first['msg']} (got {first.get('input')!r}"
                          f"{'; config ' + source if source else ''})") from None


def load_plan(path: str | Path, only_tasks: list[str] | None = None,
              only_policies: list[str] | None = None, wording: str | None = None,
              judge: str | None = None, overrides: dict[str, Any] | None = None) -> Plan:
    """The config's cells; ``wording`` (``paper`` | ``recovlm``) asks every model group in
    those words only, whatever the config says; ``judge`` (``BACKEND:MODEL`` or ``rule``)
    grades A in every task-level model group that names no judge of its own, so no model
    grades itself; ``overrides``: :func:`apply_overrides`."""
    resolved = resolve_config(path)
    cfg = load_config(resolved)
    if overrides:
        cfg = apply_overrides(cfg, overrides, str(resolved))
    if judge is not None:
        cfg = cfg.model_copy(update={"groups": [
            g.model_copy(update={"options": {"judge": judge, **g.options}})
            if "vlm" in g.policies and all(t in TASK_LEVEL_SUITES for t in g.tasks) else g
            for g in cfg.groups]})
    if wording is not None:
        if wording not in ("paper", "recovlm"):
            raise ConfigError(f"--wording must be paper or recovlm, not {wording!r}")
        cfg = cfg.model_copy(update={"groups": [
            g.model_copy(update={"wording": [wording]}) for g in cfg.groups]})
    return expand(cfg, str(resolved), only_tasks, only_policies)
