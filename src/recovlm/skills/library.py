"""The six task-level skills of the paper, with the preconditions and effects we grade by.

The paper lists the skills [Pick, Place, Sweep away block, Move to pickup location, Move to
place location, Move to discard location] and two preconditions (Pick: empty gripper at the
pickup location; Place: a held block at the place location), and leaves the rest open. This
module fixes ONE reading, chosen so that every failure type has a correct recovery and the
wrong plans the paper reports (Place with an empty gripper, irrelevant extra skills, missing
moves) fail:

Pick [colour]
    Needs an empty gripper, and an upright brick to take at the current location.
    * At the pickup location it takes one upright brick of the named colour, or of the task's
      target colour when the plan names none (the pick skill is aimed at the task's brick).
    * At the place location it lifts a misplaced brick off the structure: the most recently
      placed brick with nothing on top (of the named colour, if one is named); if that brick
      is tilted, Pick fails (a tilted brick cannot be grasped: Sweep away). This is how
      "wrong colour place" and "wrong position" are undone.
    * Anywhere else there is nothing to pick.
Place
    Needs at least one held brick, and the gripper at the place or the discard location.
    * At the place location the held brick goes to the task's build position
      (``SymbolicState.place_slot``), which must be free and supported; several held bricks
      land stacked there. (The paper's Place precondition.)
    * At the discard location releasing discards everything held.
Sweep away
    Needs a tilted brick at the current location (it was made for the collapse failure and
    clears only tilted bricks, and any brick resting on one); they go to the discard pile.
    It cannot remove an upright misplaced brick: that takes Pick, Move to discard, Place.
Move to pickup / place / discard location
    Always possible; moving where the gripper already is changes nothing.

There is no "move home" skill: ``home`` is only where a trial may start.
"""

from __future__ import annotations

from enum import Enum

from typing import Literal

from pydantic import BaseModel, Field

from .state import Location, Slot, SymbolicState, normalize_color


class Skill(str, Enum):
    PICK = "pick"
    PLACE = "place"
    SWEEP_AWAY = "sweep_away"
    MOVE_TO_PICKUP = "move_to_pickup"
    MOVE_TO_PLACE = "move_to_place"
    MOVE_TO_DISCARD = "move_to_discard"
    UNKNOWN = "unknown"  # a plan step that names none of the six skills


#: The names the paper uses (and the prompts list), in the paper's order.
SKILL_NAMES: dict[Skill, str] = {
    Skill.PICK: "Pick",
    Skill.PLACE: "Place",
    Skill.SWEEP_AWAY: "Sweep away",
    Skill.MOVE_TO_PICKUP: "Move to pickup location",
    Skill.MOVE_TO_PLACE: "Move to place location",
    Skill.MOVE_TO_DISCARD: "Move to discard location",
}

MOVE_TARGETS: dict[Skill, Location] = {
    Skill.MOVE_TO_PICKUP: "pickup",
    Skill.MOVE_TO_PLACE: "place",
    Skill.MOVE_TO_DISCARD: "discard",
}


class SkillCall(BaseModel):
    """One step of a plan. ``color`` narrows Pick; ``text`` keeps the model's own wording."""

    skill: Skill
    color: str | None = None
    text: str = ""

    def __str__(self) -> str:
        if self.skill is Skill.UNKNOWN:
            return f"<unknown: {self.text!r}>"
        name = SKILL_NAMES[self.skill]
        return f"{name} {self.color}" if self.color else name


class PreconditionError(Exception):
    """A skill cannot run in this state. ``precondition`` is a stable id for tallies."""

    def __init__(self, precondition: str, message: str):
        super().__init__(message)
        self.precondition = precondition
        self.message = message


class SkillEffect(BaseModel):
    """What one skill call does to the world, decided from the world before it runs.

    This is the single source of skill semantics: :func:`resolve_skill` checks the
    preconditions and chooses the bricks (which one Pick takes, where Place puts the held
    stack, which bricks Sweep clears); :func:`apply_effect` applies that choice to a
    symbolic state (the verifier and the planner), and the physical executor
    (:mod:`recovlm.tasklevel.execution`) carries out the same choice with the arm. Indices
    refer to the lists of the state the effect was resolved on.
    """

    skill: Skill
    move_to: Location | None = None
    take_from: Literal["pickup", "structure"] | None = None  # Pick
    take_index: int | None = None  # index into state.pickup_area / state.structure
    put: Literal["structure", "discard"] | None = None  # Place: onto the build position, or away
    put_slot: Slot | None = None  # the slot the lowest held brick lands in
    sweep_from: Literal["pickup", "structure"] | None = None  # Sweep away
    sweep_indices: list[int] = Field(default_factory=list)


def _resolve_pick(state: SymbolicState, color: str | None) -> SkillEffect:
    if state.held:
        raise PreconditionError(
            "gripper_empty",
            f"Pick needs an empty gripper, but it holds {', '.join(state.held_colors())}; "
            "release them first (Move to discard location, then Place)")
    color = normalize_color(color) if color else None
    loc = state.gripper_location
    if loc == "pickup":
        want = color or state.target_color
        for i, b in enumerate(state.pickup_area):
            if b.upright and b.color == want:
                return SkillEffect(skill=Skill.PICK, take_from="pickup", take_index=i)
        raise PreconditionError(
            "block_available", f"Pick: there is no upright {want} brick left in the pickup area")
    if loc == "place":
        for i in reversed(range(len(state.structure))):
            b = state.structure[i]
            if state.is_free_on_top(b) and (color is None or b.color == color):
                if b.tilted:
                    if color is None:
                        raise PreconditionError(
                            "block_upright",
                            f"Pick: the {b.describe()} is tilted and cannot be grasped; "
                            "use Sweep away")
                    continue
                return SkillEffect(skill=Skill.PICK, take_from="structure", take_index=i)
        what = f"upright {color} brick" if color else "upright brick"
        raise PreconditionError(
            "block_available", f"Pick: there is no free {what} on the structure to lift")
    raise PreconditionError(
        "at_pickup_location",
        f"Pick needs the gripper at the pickup location, but it is at the {loc} location; "
        "Move to pickup location first")


def _resolve_place(state: SymbolicState) -> SkillEffect:
    loc = state.gripper_location
    if not state.held:
        raise PreconditionError(
            "block_held", "Place needs a block in the gripper, but the gripper is empty; "
            "Pick a block first")
    if loc == "discard":
        return SkillEffect(skill=Skill.PLACE, put="discard")
    if loc != "place":
        raise PreconditionError(
            "at_place_location",
            f"Place needs the gripper at the place location, but it is at the {loc} location; "
            "Move to place location first")
    slot = state.place_slot
    occupant = state.brick_at(slot)
    if occupant is not None:
        raise PreconditionError(
            "place_position_free",
            f"Place: the build position {slot} is occupied by a {occupant.describe()}; "
            "remove it first")
    if slot.level > 0:
        support = state.brick_at(slot.below())
        if support is None or support.tilted:
            raise PreconditionError(
                "place_supported",
                f"Place: nothing seated under the build position {slot} to hold the brick")
    return SkillEffect(skill=Skill.PLACE, put="structure", put_slot=slot)


def _resolve_sweep(state: SymbolicState) -> SkillEffect:
    loc = state.gripper_location
    if loc == "place":
        tilted = [b for b in state.structure if b.tilted]
        if not tilted:
            raise PreconditionError(
                "tilted_block_present",
                "Sweep away needs a tilted block at the place location, but none is tilted; "
                "an upright wrong block is removed with Pick, Move to discard location, Place")
        doomed: list[int] = []
        for t in tilted:  # what rests on a tilted brick goes with it
            doomed += [i for i, b in enumerate(state.structure)
                       if b.slot and t.slot and (b.slot.x, b.slot.y) == (t.slot.x, t.slot.y)
                       and b.slot.level >= t.slot.level and i not in doomed]
        return SkillEffect(skill=Skill.SWEEP_AWAY, sweep_from="structure",
                           sweep_indices=sorted(doomed))
    if loc == "pickup":
        tilted_i = [i for i, b in enumerate(state.pickup_area) if b.tilted]
        if tilted_i:
            return SkillEffect(skill=Skill.SWEEP_AWAY, sweep_from="pickup",
                               sweep_indices=tilted_i)
    raise PreconditionError(
        "tilted_block_present",
        f"Sweep away needs a tilted block at the current ({loc}) location, and there is none")


def resolve_skill(state: SymbolicState, call: SkillCall) -> SkillEffect:
    """Check ``call``'s preconditions on ``state`` and decide what it does; raise
    :class:`PreconditionError` if it cannot run. ``state`` is not changed."""
    if call.skill is Skill.UNKNOWN:
        raise PreconditionError(
            "known_skill",
            f"{call.text!r} is not one of the skills "
            f"[{', '.join(SKILL_NAMES.values())}]")
    if call.skill in MOVE_TARGETS:
        return SkillEffect(skill=call.skill, move_to=MOVE_TARGETS[call.skill])
    if call.skill is Skill.PICK:
        return _resolve_pick(state, call.color)
    if call.skill is Skill.PLACE:
        return _resolve_place(state)
    return _resolve_sweep(state)


def apply_effect(state: SymbolicState, effect: SkillEffect) -> SymbolicState:
    """The state after ``effect`` (resolved on ``state``), as a new state."""
    s = state.model_copy(deep=True)
    if effect.move_to is not None:
        s.gripper_location = effect.move_to
    elif effect.take_from == "pickup":
        s.held.append(s.pickup_area.pop(effect.take_index))
    elif effect.take_from == "structure":
        b = s.structure.pop(effect.take_index)
        s.held.append(b.model_copy(update={"slot": None}))
    elif effect.put == "discard":
        s.discarded.extend(s.held)
        s.held.clear()
    elif effect.put == "structure":
        slot = effect.put_slot
        for b in s.held:  # several held bricks land as a stack
            s.structure.append(b.model_copy(update={"slot": slot}))
            slot = slot.above()
        s.held.clear()
    elif effect.sweep_from is not None:
        source = s.structure if effect.sweep_from == "structure" else s.pickup_area
        doomed = set(effect.sweep_indices)
        gone = [b for i, b in enumerate(source) if i in doomed]
        source[:] = [b for i, b in enumerate(source) if i not in doomed]
        s.discarded.extend(b.model_copy(update={"slot": None}) for b in gone)
    return s


def apply_skill(state: SymbolicState, call: SkillCall) -> SymbolicState:
    """Run one skill on a copy of ``state``; raise :class:`PreconditionError` if it cannot."""
    return apply_effect(state, resolve_skill(state, call))


def skill_menu() -> list[SkillCall]:
    """The colour-free skill calls a planner branches over."""
    return [SkillCall(skill=s) for s in SKILL_NAMES]
