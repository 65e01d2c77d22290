"""The eight task-level failures of the paper as symbolic states a plan can be graded on.

Each failure is the world right after a pick or a place went wrong; the reference is the
world the skill should have produced (pick: exactly one target-colour brick in the gripper,
structure untouched; place: the target brick seated at the build position, gripper empty).
The paper used three structure sets; we fix three of increasing height so every failure is
graded where a misplaced or tilted brick can rest on other bricks.

Numbering follows the paper: pick failures 1-4, place failures 5-8.

The failure types are data: ``failure_types.yaml`` beside this module is the one table of
ids, numbers, phases, the paper's names, the names models answer with, the judge's ground
truth and the paper's Table III counts, and of the suites (``lego-pick``, ``lego-place``)
with the phase each holds. :class:`FailureType`, :data:`FAILURES`, :data:`SUITES`, the
closed-set list in the prompts (:func:`failure_list_text`), the grader's labels
(:mod:`recovlm.skills.grading`), the judge's truths (:mod:`recovlm.tasklevel.judge`) and
Table III's paper column (:mod:`recovlm.eval.tables`) are all read from it.

Adding a failure type
---------------------
1. Add its row to ``failure_types.yaml`` (id, number, phase, name, judge_truth, and
   ``paper`` when the paper reports it). Every suite of its phase then runs it, the prompts
   list it, the grader and the judge accept it, and Table III gets its row.
2. Build its world: a branch in :func:`build_scenario` (the symbolic state, for grading
   plans) and its scene in :mod:`recovlm.tasklevel.scenes` (the rendered trial; the physics
   build of :mod:`recovlm.tasklevel.build` too if builds should meet it). A type without a
   scene builder fails loudly when its trials are made.
"""

from __future__ import annotations

from enum import Enum
from importlib import resources
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field

from .state import Brick, PlacedBrick, ReferenceStructure, Slot, SymbolicState

Phase = Literal["pick", "place"]


class PaperCounts(BaseModel):
    """A row of the paper's Table III: its label, other names for it, D / A / P of 15."""

    model_config = ConfigDict(extra="forbid")

    label: str
    aliases: list[str] = Field(default_factory=list)
    D: int
    A: int
    P: int


class FailureRow(BaseModel):
    """One row of ``failure_types.yaml`` (see its header for the fields)."""

    model_config = ConfigDict(extra="forbid")

    id: str
    number: int
    phase: Phase | None
    name: str
    answer_names: list[str] = Field(default_factory=list)
    judge_truth: str
    paper: PaperCounts | None = None


class SuiteRow(BaseModel):
    model_config = ConfigDict(extra="forbid")

    phase: Phase
    title: str


class FailureTable(BaseModel):
    model_config = ConfigDict(extra="forbid")

    suites: dict[str, SuiteRow]
    failure_types: list[FailureRow]


def _load_table() -> FailureTable:
    text = (resources.files("recovlm.skills") / "failure_types.yaml").read_text(encoding="utf-8")
    return FailureTable.model_validate(yaml.safe_load(text))


#: the table, read once when the package loads (it defines the enum below)
FAILURE_TABLE = _load_table()
FAILURE_ROWS: dict[str, FailureRow] = {r.id: r for r in FAILURE_TABLE.failure_types}

#: the failure ids as an enum (``FailureType.FAIL_TO_PICK == "fail_to_pick"``), in the
#: table's order; ``NONE`` is the success case
FailureType = Enum("FailureType", [(r.id.upper(), r.id) for r in FAILURE_TABLE.failure_types],
                   type=str, module=__name__)
FailureType.__doc__ = "A task-level failure id (``failure_types.yaml``); NONE: success."


class FailureInfo(BaseModel):
    id: FailureType
    number: int  # the paper's numbering, 1..8 (0: success)
    phase: Phase | None
    name: str  # as the paper writes it


FAILURES: dict[FailureType, FailureInfo] = {
    FailureType(r.id): FailureInfo(id=FailureType(r.id), number=r.number, phase=r.phase,
                                   name=r.name)
    for r in FAILURE_TABLE.failure_types}

#: The eight failure ids in the paper's order (no success).
FAILURE_IDS: tuple[str, ...] = tuple(f.value for f in FailureType if f is not FailureType.NONE)
PICK_FAILURES = tuple(f for f in FailureType if FAILURES[f].phase == "pick")
PLACE_FAILURES = tuple(f for f in FailureType if FAILURES[f].phase == "place")
#: the task-level suites and the phase each holds: ``{"lego-pick": "pick", ...}``
SUITES: dict[str, str] = {name: s.phase for name, s in FAILURE_TABLE.suites.items()}
SUITE_TITLES: dict[str, str] = {name: s.title for name, s in FAILURE_TABLE.suites.items()}


def phase_suite(phase: str) -> str:
    """The suite that holds the failures of ``phase``."""
    return next(name for name, p in SUITES.items() if p == phase)


def paper_table_three_rows() -> list[dict[str, Any]]:
    """Table III's rows as ``paper_results.yaml`` lists them: the paper's number as ``id``,
    the suite, its label as ``name``, the failure id first among the ``aliases``, D, A, P."""
    return [{"id": r.number, "suite": phase_suite(r.phase), "name": r.paper.label,
             "aliases": [r.id, *r.paper.aliases], "D": r.paper.D, "A": r.paper.A,
             "P": r.paper.P}
            for r in FAILURE_TABLE.failure_types if r.paper is not None and r.phase]


def failure_list_text() -> str:
    """The eight failure types as prompt lines (``  - id: name``), in the paper's order: all
    of them, whatever the phase, so the list gives the model no hint."""
    return "\n".join(f"  - {f.id.value}: {f.name}" for f in FAILURES.values()
                     if f.id is not FailureType.NONE)


def failure_by_number(number: int, phase: Phase | None = None) -> FailureType:
    """The paper's failure ``number``. Place failures are 5-8; a place folder numbered 1-4
    (``place_fail1``) counts within the place phase, so place 1 is failure 5."""
    if phase == "place" and 1 <= number <= 4:
        number += 4
    for f in FAILURES.values():
        if f.number == number and f.number > 0 and (phase is None or f.phase == phase):
            return f.id
    raise ValueError(f"no {phase or ''} failure number {number} (pick: 1-4, place: 5-8)".replace(
        "  ", " "))


class StructureSet(BaseModel):
    """A Lego model under construction: what already stands, the brick the trial adds, and
    where a misplaced copy of it lands (for the wrong-position failure)."""

    id: str
    description: str
    existing: list[PlacedBrick]
    target: PlacedBrick
    wrong_slot: Slot
    wrong_color: str
    pickup_colors: dict[str, int]  # pickup area stock before the trial's pick

    def reference_structure(self) -> list[PlacedBrick]:
        return [*self.existing, self.target]


def _pb(color: str, x: int, y: int, level: int) -> PlacedBrick:
    return PlacedBrick(color=color, slot=Slot(x=x, y=y, level=level))


STRUCTURE_SETS: dict[str, StructureSet] = {s.id: s for s in [
    StructureSet(id="single", description="one green brick on the empty baseplate",
                 existing=[], target=_pb("green", 0, 0, 0), wrong_slot=Slot(x=2, y=0, level=0),
                 wrong_color="red", pickup_colors={"green": 3, "red": 2, "blue": 2}),
    StructureSet(id="stack", description="a green brick on top of a yellow brick",
                 existing=[_pb("yellow", 0, 0, 0)], target=_pb("green", 0, 0, 1),
                 wrong_slot=Slot(x=1, y=0, level=0), wrong_color="blue",
                 pickup_colors={"green": 3, "blue": 2, "red": 2}),
    StructureSet(id="staircase",
                 description="a two-step staircase: a blue brick beside a red brick, the green "
                             "brick on the red one",
                 existing=[_pb("blue", 0, 0, 0), _pb("red", 1, 0, 0)],
                 target=_pb("green", 1, 0, 1), wrong_slot=Slot(x=0, y=0, level=1),
                 wrong_color="yellow", pickup_colors={"green": 3, "yellow": 2, "red": 1}),
]}
DEFAULT_STRUCTURE_SET = "single"


class FailureScenario(BaseModel):
    """A graded situation: the world after the failure and the world a recovery must reach."""

    failure: FailureType
    phase: Phase
    structure_set: str
    initial: SymbolicState
    reference: ReferenceStructure
    description: str = ""


def _pickup(stock: dict[str, int], minus: dict[str, int] | None = None) -> list[Brick]:
    minus = minus or {}
    return [Brick(color=c) for c, n in stock.items() for _ in range(n - minus.get(c, 0))]


def build_scenario(failure: FailureType | str, structure_set: str = DEFAULT_STRUCTURE_SET,
                   phase: Phase | None = None) -> FailureScenario:
    """The symbolic world right after ``failure`` on ``structure_set``.

    ``phase`` matters only for ``none`` (a successful pick or a successful place; default
    place); every failure type belongs to one phase.
    """
    failure = FailureType(failure)
    info = FAILURES[failure]
    if info.phase is not None and phase is not None and phase != info.phase:
        raise ValueError(f"{failure.value} is a {info.phase} failure, not a {phase} one")
    phase = info.phase or phase or "place"
    try:
        ss = STRUCTURE_SETS[structure_set]
    except KeyError:
        raise ValueError(f"unknown structure set {structure_set!r}; "
                         f"choose from {sorted(STRUCTURE_SETS)}") from None
    tc, wc = ss.target.color, ss.wrong_color
    existing = [Brick(color=pb.color, slot=pb.slot) for pb in ss.existing]
    common = dict(target_color=tc, place_slot=ss.target.slot)

    if phase == "pick":
        held = {
            FailureType.NONE: [tc],
            FailureType.FAIL_TO_PICK: [],
            FailureType.PICK_MULTIPLE: [tc, tc],
            FailureType.PICK_WRONG_COLOR: [wc],
            FailureType.PICK_MULTIPLE_WRONG_COLOR: [tc, wc],
        }[failure]
        taken: dict[str, int] = {}
        for c in held:
            taken[c] = taken.get(c, 0) + 1
        initial = SymbolicState(gripper_location="pickup", held=[Brick(color=c) for c in held],
                                structure=existing, pickup_area=_pickup(ss.pickup_colors, taken),
                                **common)
        reference = ReferenceStructure(structure=list(ss.existing), held=[tc])
    else:
        target = Brick(color=tc, slot=ss.target.slot)
        held_b: list[Brick] = []
        extra: list[Brick] = []
        stock_taken = {tc: 1}
        if failure is FailureType.NONE:
            extra = [target]
        elif failure is FailureType.FAIL_TO_PLACE:
            held_b = [Brick(color=tc)]
        elif failure is FailureType.PLACE_WRONG_COLOR:
            extra = [Brick(color=wc, slot=ss.target.slot)]
            stock_taken = {wc: 1}
        elif failure is FailureType.PLACE_WRONG_POSITION:
            extra = [Brick(color=tc, slot=ss.wrong_slot)]
        elif failure is FailureType.COLLAPSE:
            extra = [target.model_copy(update={"tilted": True})]
        initial = SymbolicState(gripper_location="place", held=held_b,
                                structure=existing + extra,
                                pickup_area=_pickup(ss.pickup_colors, stock_taken), **common)
        reference = ReferenceStructure(structure=ss.reference_structure(), held=[])
    return FailureScenario(failure=failure, phase=phase, structure_set=ss.id, initial=initial,
                           reference=reference,
                           description=f"{info.name} while building {ss.description}")


def all_scenarios() -> list[FailureScenario]:
    """Every failure type on every structure set (8 x 3), in the paper's order."""
    return [build_scenario(f, s) for f in FAILURE_IDS for s in STRUCTURE_SETS]
