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

from pydantic import BaseModel

from .state import Brick, Location, SymbolicState, normalize_color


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


def _pick(state: SymbolicState, color: str | None) -> None:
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
                state.held.append(state.pickup_area.pop(i))
                return
        raise PreconditionError(
            "block_available", f"Pick: there is no upright {want} brick left in the pickup area")
    if loc == "place":
        for b in reversed(state.structure):
            if state.is_free_on_top(b) and (color is None or b.color == color):
                if b.tilted:
                    if color is None:
                        raise PreconditionError(
                            "block_upright",
                            f"Pick: the {b.describe()} is tilted and cannot be grasped; "
                            "use Sweep away")
                    continue
                state.structure.remove(b)
                state.held.append(b.model_copy(update={"slot": None}))
                return
        what = f"upright {color} brick" if color else "upright brick"
        raise PreconditionError(
            "block_available", f"Pick: there is no free {what} on the structure to lift")
    raise PreconditionError(
        "at_pickup_location",
        f"Pick needs the gripper at the pickup location, but it is at the {loc} location; "
        "Move to pickup location first")


def _place(state: SymbolicState) -> None:
    loc = state.gripper_location
    if not state.held:
        raise PreconditionError(
            "block_held", "Place needs a block in the gripper, but the gripper is empty; "
            "Pick a block first")
    if loc == "discard":
        state.discarded.extend(state.held)
        state.held.clear()
        return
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
    for b in state.held:  # several held bricks land as a stack
        state.structure.append(b.model_copy(update={"slot": slot}))
        slot = slot.above()
    state.held.clear()


def _sweep(state: SymbolicState) -> None:
    loc = state.gripper_location
    if loc == "place":
        tilted = [b for b in state.structure if b.tilted]
        if not tilted:
            raise PreconditionError(
                "tilted_block_present",
                "Sweep away needs a tilted block at the place location, but none is tilted; "
                "an upright wrong block is removed with Pick, Move to discard location, Place")
        doomed: list[Brick] = []
        for t in tilted:  # what rests on a tilted brick goes with it
            doomed += [b for b in state.structure
                       if b.slot and t.slot and (b.slot.x, b.slot.y) == (t.slot.x, t.slot.y)
                       and b.slot.level >= t.slot.level and b not in doomed]
        for b in doomed:
            state.structure.remove(b)
            state.discarded.append(b.model_copy(update={"slot": None}))
        return
    if loc == "pickup":
        tilted = [b for b in state.pickup_area if b.tilted]
        if tilted:
            state.pickup_area = [b for b in state.pickup_area if b.upright]
            state.discarded.extend(tilted)
            return
    raise PreconditionError(
        "tilted_block_present",
        f"Sweep away needs a tilted block at the current ({loc}) location, and there is none")


def apply_skill(state: SymbolicState, call: SkillCall) -> SymbolicState:
    """Run one skill on a copy of ``state``; raise :class:`PreconditionError` if it cannot."""
    s = state.model_copy(deep=True)
    if call.skill is Skill.UNKNOWN:
        raise PreconditionError(
            "known_skill",
            f"{call.text!r} is not one of the skills "
            f"[{', '.join(SKILL_NAMES.values())}]")
    if call.skill in MOVE_TARGETS:
        s.gripper_location = MOVE_TARGETS[call.skill]
    elif call.skill is Skill.PICK:
        _pick(s, call.color)
    elif call.skill is Skill.PLACE:
        _place(s)
    elif call.skill is Skill.SWEEP_AWAY:
        _sweep(s)
    return s


def skill_menu() -> list[SkillCall]:
    """The colour-free skill calls a planner branches over."""
    return [SkillCall(skill=s) for s in SKILL_NAMES]
