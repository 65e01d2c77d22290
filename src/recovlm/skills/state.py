"""The symbolic Lego world that task-level recovery plans are judged against.

The paper grades recovery plans by hand: "would this plan rebuild the structure in the
reference image if every skill succeeded?". We answer that question mechanically, so the world
is reduced to what a plan can change: where the gripper is, what it holds, which bricks stand
on the baseplate (stud-grid slot, level, colour, tilt), what is left in the pickup area and
what has been discarded. Everything is a pydantic model so a trial's ground truth can be
written to an episode log and read back unchanged.

Coordinates: a :class:`Slot` is ``(x, y, level)`` on the baseplate's stud grid, level 0 lying
on the plate. Metric poses from a simulator are snapped with :func:`snap_to_slot`.
"""

from __future__ import annotations

from collections import Counter
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Location = Literal["pickup", "place", "discard", "home"]

#: Colour words the plan parser recognises; synonyms map onto these.
COLORS: tuple[str, ...] = ("red", "green", "blue", "yellow", "orange", "white", "black",
                           "purple", "pink", "gray", "brown")
COLOR_SYNONYMS = {"grey": "gray", "violet": "purple", "lime": "green"}


def normalize_color(color: str) -> str:
    c = color.strip().lower()
    return COLOR_SYNONYMS.get(c, c)


class Slot(BaseModel):
    """A position on the baseplate: stud-grid column ``x``, row ``y`` and stacking ``level``."""

    model_config = ConfigDict(frozen=True)

    x: int
    y: int
    level: int = 0

    def below(self) -> "Slot":
        return Slot(x=self.x, y=self.y, level=self.level - 1)

    def above(self) -> "Slot":
        return Slot(x=self.x, y=self.y, level=self.level + 1)

    def __str__(self) -> str:  # used in messages a model reads
        return f"({self.x}, {self.y}, level {self.level})"


class Brick(BaseModel):
    """One Lego brick. ``slot`` is set only while it stands in the structure."""

    color: str
    slot: Slot | None = None
    tilted: bool = False  # lying crooked / knocked over: Pick cannot grasp it, Sweep clears it

    @property
    def upright(self) -> bool:
        return not self.tilted

    def describe(self) -> str:
        s = f"{'tilted ' if self.tilted else ''}{self.color} brick"
        return f"{s} at {self.slot}" if self.slot is not None else s


class PlacedBrick(BaseModel):
    """A brick the reference structure requires: colour at a slot, seated upright."""

    model_config = ConfigDict(frozen=True)

    color: str
    slot: Slot

    def describe(self) -> str:
        return f"{self.color} brick at {self.slot}"


class SymbolicState(BaseModel):
    """Everything a recovery plan can change, plus the two task parameters the skills use.

    ``target_color`` is the colour the Pick skill is aimed at when a plan does not name one;
    ``place_slot`` is where the Place skill puts a brick at the place location (the task's
    build position). Both belong to the state because the robot's skills, not the plan, carry
    them: a plan says "Place", not "Place at (2, 0, 1)".
    """

    gripper_location: Location = "home"
    held: list[Brick] = Field(default_factory=list)
    structure: list[Brick] = Field(default_factory=list)  # in placement order, oldest first
    pickup_area: list[Brick] = Field(default_factory=list)
    discarded: list[Brick] = Field(default_factory=list)
    target_color: str = "green"
    place_slot: Slot = Field(default_factory=lambda: Slot(x=0, y=0, level=0))

    # -- queries the skills and the verifier share ----------------------------------------
    def brick_at(self, slot: Slot) -> Brick | None:
        for b in self.structure:
            if b.slot == slot:
                return b
        return None

    def is_free_on_top(self, brick: Brick) -> bool:
        return brick.slot is not None and self.brick_at(brick.slot.above()) is None

    def held_colors(self) -> list[str]:
        return [b.color for b in self.held]

    def key(self) -> str:
        """A canonical string for search (order of the structure list does not matter)."""
        struct = sorted((b.color, b.slot.x, b.slot.y, b.slot.level, b.tilted)
                        for b in self.structure if b.slot is not None)
        pick = sorted((b.color, b.tilted) for b in self.pickup_area)
        held = sorted(b.color for b in self.held)
        return repr((self.gripper_location, held, struct, pick))

    def describe(self) -> str:
        held = ", ".join(b.color for b in self.held) or "nothing"
        struct = "; ".join(b.describe() for b in self.structure) or "empty baseplate"
        pick = dict(Counter(b.color for b in self.pickup_area if b.upright))
        return (f"gripper at the {self.gripper_location} location holding {held}; "
                f"structure: {struct}; pickup area: {pick}")


class ReferenceStructure(BaseModel):
    """What a successful recovery leaves behind: the structure of the reference image, and
    what the gripper must hold at the end (one target brick after a pick, nothing after a
    place). Colours of held bricks are compared as a multiset; location is not compared."""

    structure: list[PlacedBrick] = Field(default_factory=list)
    held: list[str] = Field(default_factory=list)

    def differences(self, state: SymbolicState) -> list[str]:
        """Why ``state`` is not the reference, in words a model can act on; empty if it is."""
        diffs: list[str] = []
        want = {pb.slot: pb.color for pb in self.structure}
        have = {b.slot: b for b in state.structure if b.slot is not None}
        for slot, color in sorted(want.items(), key=lambda kv: (kv[0].level, kv[0].x, kv[0].y)):
            b = have.get(slot)
            if b is None:
                diffs.append(f"missing the {color} brick at {slot}")
            elif b.color != color:
                diffs.append(f"a {b.color} brick stands at {slot} where the {color} brick belongs")
            elif b.tilted:
                diffs.append(f"the {color} brick at {slot} is tilted, not seated")
        for slot, b in have.items():
            if slot not in want:
                diffs.append(f"an extra {b.describe()} that the reference does not have")
        want_held = Counter(normalize_color(c) for c in self.held)
        have_held = Counter(state.held_colors())
        if want_held != have_held:
            w = ", ".join(f"{n} {c}" for c, n in sorted(want_held.items())) or "nothing"
            h = ", ".join(f"{n} {c}" for c, n in sorted(have_held.items())) or "nothing"
            diffs.append(f"the gripper should hold {w} but holds {h}")
        return diffs

    def matches(self, state: SymbolicState) -> bool:
        return not self.differences(state)


def snap_to_slot(position_m: tuple[float, float, float], plate_origin_m: tuple[float, float, float],
                 pitch_m: float = 0.008, level_height_m: float = 0.0096) -> Slot:
    """Map a brick's metric centre to its stud-grid slot (defaults: LEGO 8 mm pitch, 9.6 mm
    brick height; ``plate_origin_m`` is the centre of slot (0, 0, 0)'s bottom face)."""
    dx, dy, dz = (p - o for p, o in zip(position_m, plate_origin_m))
    return Slot(x=round(dx / pitch_m), y=round(dy / pitch_m),
                level=max(0, round(dz / level_height_m - 0.5)))
