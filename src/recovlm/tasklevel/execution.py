"""The six task-level skills carried out by the simulated Kinova in the Lego scene.

A recovery plan is graded twice: the verifier (:func:`recovlm.skills.verify_plan`) predicts
on the symbolic state whether it rebuilds the reference, and this module *does* it: the arm
moves with the same Cartesian controller as the motion tasks (:meth:`World.move_ee`, IK and
joint servos settling in physics), the Robotiq fingers close on a brick until both pads
touch it, held bricks ride in the hand, released bricks fall and settle, and a swept brick is
pushed off the baseplate by the closed fist. The outcome is measured on the physics, not
assumed.

One source of skill semantics. Before every skill the executor reads the scene back into a
:class:`~recovlm.skills.state.SymbolicState` (:meth:`SkillExecutor.observe`) and asks
:func:`~recovlm.skills.library.resolve_skill` what the skill needs and does (which brick Pick
takes, where Place puts the held stack, which bricks Sweep clears), exactly as the verifier
does; a broken precondition is refused with the library's own message. After the motion it
reads the scene again and compares it with :func:`~recovlm.skills.library.apply_effect`'s
prediction: any difference is reported as a failed skill (a physics or skill bug, or the
world doing something the symbolic model does not know).

What the scene cannot tell by looking at poses, the executor remembers: where the gripper was
sent last (its location), and the order bricks were placed on the structure (the library's
Pick at the place location lifts the most recently placed free brick).

``recovered`` (R) is judged on the physics alone (:func:`physical_differences`): every brick
of the reference within half a stud of its slot's centre, of the right colour and upright,
nothing else on the baseplate, and the gripper holding what the reference holds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from pydantic import BaseModel, Field

from recovlm import numerics
from recovlm.sim.robot import GRIPPER_PREFIX
from recovlm.skills.library import (PreconditionError, Skill, SkillCall, SkillEffect,
                                    apply_effect, resolve_skill)
from recovlm.skills.state import Brick, Location, ReferenceStructure, Slot, SymbolicState
from recovlm.skills.verifier import coerce_plan, verify_plan

from . import scenes
from .scenes import LegoWorld

EXECUTOR_VERSION = "3"

TRAVEL_Z = 0.13  # pinch-point height for moves between locations: above any stack + held pair
DISCARD_Z = 0.09  # release height over the discard tray
PREGRASP_CTRL = 0.22  # finger servo target before a grasp: pads about 55 mm apart, so the
#                      fingers fit between a brick and its neighbours on the mat (the
#                      fully open hand spans 87 mm and would land on them)
RELEASE_CTRL = 0.1  # finger servo target to let go: wider than the pre-grasp opening, so no
#                    pad stays on a brick held off-centre (the pads then span about 75 mm)
GRASP_ABOVE_BOTTOM = 0.026  # pinch height above a brick's bottom face: the 34 mm pads (centred 5 mm below the pinch when open) then
#                             clear whatever the brick stands on
PLACE_GAP = 0.0004  # the held brick's bottom this far above its support when released: a
#                    1.5 mm drop slid a brick by a millimetre on landing
FINGER_DAMPING = 0.01  # N m s / rad on the 2F-85's six linkage joints while the executor runs:
#                      shipped undamped, the passive joints chatter at every servo target
#                      (finger speeds of 100+ rad/s), which shakes the arm so it never
#                      settles and knocks neighbouring bricks over
TILT_DEG = 20.0  # a brick tilted more than this is "tilted" (not seated)
UPRIGHT_DEG = 10.0  # R: a seated brick is upright within this
HALF_STUD = scenes.STUD_PITCH / 2  # R: position tolerance


def location_pose(location: Location, place_slot: Slot) -> tuple[np.ndarray, float]:
    """Where the gripper waits at a location (pinch point) and its yaw there."""
    if location == "pickup":
        return (np.array([scenes.PICKUP_CENTER[0] - 0.03, scenes.PICKUP_CENTER[1],
                          scenes.PICK_HOVER_Z]), scenes.PICK_YAW)
    if location == "place":
        c = scenes.slot_center(place_slot)
        return np.array([c[0], c[1], c[2] + scenes.BRICK_H / 2 + scenes.PLACE_CLEARANCE]), 0.0
    if location == "discard":
        return np.array([*scenes.DISCARD_CENTER, DISCARD_Z]), 0.0
    raise ValueError(f"no pose for location {location!r}")


def _wrap(a: float) -> float:
    return float((a + math.pi) % (2 * math.pi) - math.pi)


def _quat_yaw(xmat: np.ndarray) -> float:
    return float(math.atan2(xmat[1, 0], xmat[0, 0]))


class SkillReport(BaseModel):
    """What one skill did: refused (a precondition), failed (physics disagreed with the
    skill's effect), or done, with the motion's numbers."""

    index: int
    call: str
    skill: Skill
    ok: bool
    precondition: str | None = None  # the library's id when a precondition failed
    message: str = ""
    effect: dict | None = None  # the SkillEffect carried out
    mismatch: list[str] = Field(default_factory=list)  # expected vs observed after the motion
    moves: int = 0
    physics_steps: int = 0
    contacts: list[str] = Field(default_factory=list)  # scene geoms the arm touched
    wall_s: float = 0.0


class ExecutionResult(BaseModel):
    """A plan executed from a failure state: per-skill reports, the measured outcome, R,
    and the verifier's prediction for the same plan."""

    plan: list[str]
    skills: list[SkillReport] = Field(default_factory=list)
    completed: bool = False  # every skill ran and did what it should
    recovered: bool = False  # R: the physical outcome matches the reference
    differences: list[str] = Field(default_factory=list)  # physics vs reference
    predicted: bool = False  # the verifier's verdict (viable) on the symbolic state
    predicted_reason: str = ""
    agree: bool = False
    final_state: SymbolicState | None = None  # the scene read back at the end
    final_bricks: list[dict] = Field(default_factory=list)
    wall_s: float = 0.0
    physics_steps: int = 0
    executor_version: str = EXECUTOR_VERSION


@dataclass
class Observed:
    """The scene read back as a symbolic state, with the pool brick behind each entry."""

    state: SymbolicState
    held: list[int] = field(default_factory=list)  # pool indices, parallel to state.held
    structure: list[int] = field(default_factory=list)
    pickup: list[int] = field(default_factory=list)


class SkillError(RuntimeError):
    """A motion could not be carried out (the fingers found no brick, nothing came along)."""


class SkillExecutor:
    """Runs skill calls on a laid-out :class:`LegoWorld` with the arm.

    ``location`` is where the gripper starts (the trial's phase location); ``target_color``
    and ``place_slot`` are the task parameters the skills carry (as in the symbolic state).
    ``on_frame``, when given, is called after every arm motion (for GIFs of an execution).
    """

    def __init__(self, lw: LegoWorld, *, location: Location, target_color: str,
                 place_slot: Slot, on_frame: Callable[[], None] | None = None) -> None:
        self.lw = lw
        self.w = lw.world
        self.location: Location = location
        self.target_color = target_color
        self.place_slot = place_slot
        self.on_frame = on_frame
        self.order = [idx for idx, _ in lw.active]  # placement order of structure bricks
        self._steps = 0
        self._moves = 0
        self._contacts: set[str] = set()
        m = self.w.model
        self._hand_geoms = [g for g in range(m.ngeom) if m.geom(g).name.startswith(
            GRIPPER_PREFIX) and (m.geom_contype[g] or m.geom_conaffinity[g])]
        self._finger_geoms = [g for g in range(m.ngeom) if m.geom(g).name.startswith(
            GRIPPER_PREFIX) and ("fingerpad" in m.geom(g).name or "fingertip" in m.geom(g).name)]

    # ------------------------------------------------------------------ reading the scene
    def _pose(self, idx: int) -> tuple[np.ndarray, np.ndarray]:
        bid = self.lw.brick_ids[idx]
        return self.w.data.xpos[bid].copy(), self.w.data.xmat[bid].reshape(3, 3).copy()

    def held_indices(self) -> list[int]:
        """Pool indices of the held bricks, the grasped one first (as in the layouts)."""
        m, d, lw = self.w.model, self.w.data, self.lw
        by_body = {lw.brick_ids[i]: i for i, _ in lw.active}
        out = []
        if d.eq_active[lw.eq_hold]:
            out.append(by_body[int(m.eq_obj2id[lw.eq_hold])])
            if d.eq_active[lw.eq_stack]:
                out.append(by_body[int(m.eq_obj2id[lw.eq_stack])])
        return out

    def observe(self) -> Observed:
        """The scene as the symbolic model sees it: held bricks, bricks on the plate snapped to
        slots (tilted above :data:`TILT_DEG`) in placement order, upright bricks on the mat;
        every other brick counts as discarded."""
        meas = self.lw.measure()
        held = self.held_indices()
        colors = dict(self.lw.active)
        obs = Observed(state=SymbolicState(gripper_location=self.location,
                                           target_color=self.target_color,
                                           place_slot=self.place_slot))
        for idx in held:
            obs.state.held.append(Brick(color=colors[idx]))
            obs.held.append(idx)
        rank = {idx: k for k, idx in enumerate(self.order)}
        on_plate = []
        for (idx, color), b in zip(self.lw.active, meas["bricks"]):
            if idx in held:
                continue
            tilted = b["tilt_deg"] > TILT_DEG
            if b["on_plate"]:
                on_plate.append((rank.get(idx, len(rank)), idx,
                                 Brick(color=color, slot=Slot(**b["slot"]), tilted=tilted)))
            elif b["in_pickup"]:
                obs.state.pickup_area.append(Brick(color=color, tilted=tilted))
                obs.pickup.append(idx)
            else:
                obs.state.discarded.append(Brick(color=color, tilted=tilted))
        for _, idx, brick in sorted(on_plate, key=lambda t: t[0]):
            obs.state.structure.append(brick)
            obs.structure.append(idx)
        return obs

    # ------------------------------------------------------------------ arm motions
    @property
    def yaw(self) -> float:
        return _quat_yaw(self.w.target_mat)

    def _move(self, target, yaw: float | None = None) -> None:
        """A Cartesian move of the pinch point to ``target`` (world frame), with the same
        controller the motion tasks use."""
        delta = np.asarray(target, float) - self.w.ee_pos()
        dyaw = 0.0 if yaw is None else _wrap(yaw - self.yaw)
        r = self.w.move_ee(delta, dyaw)
        self._steps += r.physics_steps
        self._moves += 1
        self._contacts.update(c for c in r.contacts if not c.startswith("brick"))
        if self.on_frame is not None:
            self.on_frame()

    def _travel(self, target, yaw: float) -> None:
        """Up to the travel height, across, and down: never drag a brick through a stack."""
        ee = self.w.ee_pos()
        if ee[2] < TRAVEL_Z - 1e-3:
            self._move([ee[0], ee[1], TRAVEL_Z])
        self._move([target[0], target[1], max(TRAVEL_Z, target[2])], yaw)
        if abs(target[2] - TRAVEL_Z) > 1e-3:
            self._move(target)

    def _gripper(self, ctrl: float, steps: int = 300) -> None:
        self.w.data.ctrl[self.w.grip_act] = ctrl
        for _ in range(steps):
            mujoco.mj_step(self.w.model, self.w.data)
        self._steps += steps

    def _clear_yaw(self, idx: int, exclude: Iterable[int] = ()) -> float:
        """A gripper yaw square to brick ``idx`` whose closing axis has the most room on both
        sides among the other bricks at the pads' height (neighbours on a stack or the mat)."""
        pos, mat = self._pose(idx)
        return self._roomy_yaw(pos, _quat_yaw(mat), {idx, *exclude})

    def _roomy_yaw(self, pos: np.ndarray, base: float, skip: set[int]) -> float:
        """Of the yaws ``base + k * 90 deg``, the one whose finger closing axis has the most
        room at ``pos`` (preferring the least wrist turn among equally roomy ones)."""
        best, best_room = base, -1.0
        for k in range(4):
            yaw = _wrap(base + k * math.pi / 2)
            axis = np.array([math.cos(yaw), math.sin(yaw)])  # fingers close along gripper x
            side = np.array([-axis[1], axis[0]])
            room = 1.0
            for j, _ in self.lw.active:
                if j in skip:
                    continue
                p, _ = self._pose(j)
                if abs(p[2] - pos[2]) > scenes.BRICK_H * 0.9:
                    continue
                rel = p[:2] - pos[:2]
                if abs(numerics.dot(rel, side)) < 2 * scenes.BRICK_HALF + 0.012:
                    room = min(room, abs(numerics.dot(rel, axis)))
            score = room - 1e-3 * abs(_wrap(yaw - self.yaw))
            if score > best_room:
                best, best_room = yaw, score
        return float(best)

    # ------------------------------------------------------------------ the skills
    def _do_move(self, effect: SkillEffect) -> None:
        pos, yaw = location_pose(effect.move_to, self.place_slot)
        self._travel(pos, yaw)
        self.location = effect.move_to

    def _do_pick(self, idx: int) -> None:
        pos, _ = self._pose(idx)
        yaw = self._clear_yaw(idx)
        bottom = pos[2] - scenes.BRICK_H / 2
        self._gripper(PREGRASP_CTRL)
        self._travel([pos[0], pos[1], bottom + GRASP_ABOVE_BOTTOM + 0.03], yaw)
        pos, _ = self._pose(idx)  # re-aim at the brick where it is now
        self._move([pos[0], pos[1], bottom + GRASP_ABOVE_BOTTOM])
        body = f"brick{idx}"
        touching = self.w.close_on(body)
        self._steps += 700
        if not touching:
            self._gripper(PREGRASP_CTRL)
            self._move([pos[0], pos[1], TRAVEL_Z])
            raise SkillError(f"the fingers did not close on the {dict(self.lw.active)[idx]} "
                             "brick")
        self._secure(idx)
        self._move([pos[0], pos[1], TRAVEL_Z])
        self._wait_pose()

    def _wait_pose(self) -> None:
        """Back to where the gripper waits at its location (the pose the trials' images are
        taken in), a held brick's centre where the trials hold it (our Pick grasps a brick
        16 mm below the pinch point; the trials' layouts hold it at the pinch point)."""
        pos, yaw = location_pose(self.location, self.place_slot)
        held = self.held_indices()
        if held:
            pos = pos + (self.w.ee_pos() - self._pose(held[0])[0]) * [0, 0, 1]
        self._travel(pos, yaw)

    def _secure(self, idx: int) -> None:
        """The fingers touch the brick on both sides: hold it (the weld ``World.hold`` uses)."""
        self.lw._weld(self.lw.eq_hold, self.w.eef_id, self.lw.brick_ids[idx])
        self.w.held_body = self.lw.brick_ids[idx]

    def _finger_bottom(self, geoms: list[int] | None = None) -> float:
        """The lowest point (world z) of the finger pads and tips, or of ``geoms``, from each
        geom's bounding box in its own frame."""
        m, d = self.w.model, self.w.data
        low = np.inf
        for g in self._finger_geoms if geoms is None else geoms:
            r = d.geom_xmat[g].reshape(3, 3)
            c, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            low = min(low, d.geom_xpos[g][2] + numerics.dot(r[2], c) - numerics.dot(np.abs(r[2]), half))
        return float(low)

    def _release(self, aim: Callable[[], None] | None = None) -> None:
        """Open the fingers, then let go. The pads leave the brick before the hold is
        released, so their drag (the 2F-85 linkage opens its two pads unevenly) cannot tip a
        brick seated 1.5 mm above its support; with the pads off, ``aim`` puts the brick
        where it belongs once more (the squeeze had pushed it by up to a millimetre)."""
        self._gripper(RELEASE_CTRL, 300)
        if aim is not None:
            aim()
        d = self.w.data
        d.eq_active[self.lw.eq_hold] = 0
        d.eq_active[self.lw.eq_stack] = 0
        self.w.held_body = None
        for _ in range(200):
            mujoco.mj_step(self.w.model, self.w.data)
        self._steps += 200

    def _do_place(self, effect: SkillEffect, held: list[int]) -> None:
        if effect.put == "discard":
            pos, yaw = location_pose("discard", self.place_slot)
            self._move(pos, yaw)
            self._release()
            for _ in range(400):  # let them fall into the tray
                mujoco.mj_step(self.w.model, self.w.data)
            self._steps += 400
            return
        low = held[-1]  # the lowest held brick lands in the slot
        goal = scenes.slot_center(effect.put_slot)
        # square the held brick to the plate: turn the wrist by the brick's yaw off the grid
        # and the fingers' closing axis to the side with room at the slot (a brick set beside
        # a neighbour must not have a pad between the two); measured again after each turn
        for attempt in range(3):
            _, mat = self._pose(low)
            off = _wrap(_quat_yaw(mat))
            off = _wrap(off - round(off / (math.pi / 2)) * (math.pi / 2))
            if attempt and abs(off) < 2e-3:
                break
            yaw = (self._roomy_yaw(goal, self.yaw - off, set(held)) if attempt == 0
                   else self.yaw - off)
            self._move(self.w.ee_pos(), yaw)
        # The pads may reach below the held brick (the failure scenes hold a brick at the
        # pinch point, our Pick grasps it high): then it is let go from where the pads just
        # clear the support, and falls the rest of the way.
        p, _ = self._pose(low)
        protrude = max(0.0, (p[2] - scenes.BRICK_H / 2) - self._finger_bottom())
        def aim(height: float) -> None:
            p, _ = self._pose(low)
            self._move(self.w.ee_pos() + (goal + [0, 0, height] - p))

        for height in (0.02 + protrude, 0.006 + protrude, PLACE_GAP + protrude):
            aim(height)  # approach, then the last millimetres, re-aimed each time
        self._release(lambda: aim(PLACE_GAP + protrude))
        ee = self.w.ee_pos()
        self._move([ee[0], ee[1], ee[2] + 0.04])
        self._wait_pose()
        self.order = [i for i in self.order if i not in held] + list(reversed(held))

    def _do_sweep(self, idxs: list[int], obs: Observed) -> None:
        """Clear the fallen brick(s): the fingers take each one as it lies (across its
        thinnest horizontal side, the pads clear of what it rests on) and drop it in the
        discard tray, where the symbolic Sweep sends it. A push of the fist off the stack
        was tried first; the falling brick tipped its support in every stacked trial."""
        for i in sorted(idxs, key=lambda j: -self._pose(j)[0][2]):  # topmost first
            pos, mat = self._pose(i)
            # the horizontal brick axis closest to the brick's own (now lying) z axis is its
            # thin side: close across it
            zax = mat[:, 2]
            yaw = math.atan2(zax[1], zax[0]) if np.hypot(zax[0], zax[1]) > 0.3 else \
                _quat_yaw(mat)
            yaw = min((_wrap(yaw + k * math.pi) for k in (0, 1)),
                      key=lambda a: abs(_wrap(a - self.yaw)))
            low = pos[2] - max(numerics.dot(np.abs(mat[2]), [scenes.BRICK_HALF, scenes.BRICK_HALF,
                                                        scenes.BRICK_H / 2]), 0.0)
            self._gripper(PREGRASP_CTRL)
            self._travel([pos[0], pos[1], low + GRASP_ABOVE_BOTTOM + 0.03], yaw)
            pos, _ = self._pose(i)
            self._move([pos[0], pos[1], low + GRASP_ABOVE_BOTTOM])
            if not self.w.close_on(f"brick{i}"):
                self._gripper(PREGRASP_CTRL)
                self._move([pos[0], pos[1], TRAVEL_Z])
                raise SkillError(f"Sweep away: the fingers did not close on the fallen "
                                 f"{dict(self.lw.active)[i]} brick")
            self._steps += 700
            self.lw._weld(self.lw.eq_hold, self.w.eef_id, self.lw.brick_ids[i])
            self.w.held_body = self.lw.brick_ids[i]
            self._move([pos[0], pos[1], TRAVEL_Z])
            dpos, dyaw = location_pose("discard", self.place_slot)
            self._travel(dpos, dyaw)
            self._release()
            self._rest(400)
        pos, yaw = location_pose("place", self.place_slot)  # back where the skill began
        self._travel(pos, yaw)

    def _rest(self, steps: int) -> None:
        """Let what was pushed or dropped come to rest."""
        for _ in range(steps):
            mujoco.mj_step(self.w.model, self.w.data)
        self._steps += steps

    def run(self, call: SkillCall, index: int = 0) -> SkillReport:
        """Run one skill: refuse it on a broken precondition, else move, then check that the
        scene now is what the library says the skill makes of it."""
        t0 = time.perf_counter()
        self._steps, self._moves, self._contacts = 0, 0, set()
        obs = self.observe()
        report = SkillReport(index=index, call=str(call), skill=call.skill, ok=False)
        try:
            effect = resolve_skill(obs.state, call)
        except PreconditionError as e:
            report.precondition, report.message = e.precondition, e.message
            report.wall_s = round(time.perf_counter() - t0, 3)
            return report
        expected = apply_effect(obs.state, effect)
        report.effect = effect.model_dump(mode="json", exclude_defaults=True)
        try:
            if effect.move_to is not None:
                self._do_move(effect)
            elif effect.take_from is not None:
                pool = obs.pickup if effect.take_from == "pickup" else obs.structure
                self._do_pick(pool[effect.take_index])
            elif effect.put is not None:
                self._do_place(effect, obs.held)
            else:
                if effect.sweep_from != "structure":
                    raise SkillError("Sweep away is carried out at the place location only")
                self._do_sweep([obs.structure[i] for i in effect.sweep_indices], obs)
        except SkillError as e:
            report.message = str(e)
        after = self.observe().state
        report.mismatch = state_differences(expected, after)
        report.ok = not report.message and not report.mismatch
        if report.ok:
            report.message = "done"
        elif not report.message:
            report.message = "the scene is not what the skill should have made: " + "; ".join(
                report.mismatch)
        report.moves, report.physics_steps = self._moves, self._steps
        report.contacts = sorted(self._contacts)
        report.wall_s = round(time.perf_counter() - t0, 3)
        return report


def state_differences(expected: SymbolicState, observed: SymbolicState) -> list[str]:
    """How the observed scene differs from a skill's symbolic effect (structure, held bricks,
    the mat's stock); empty when they agree."""
    out = []

    def struct(s: SymbolicState) -> set:
        return {(b.color, b.slot.x, b.slot.y, b.slot.level, b.tilted)
                for b in s.structure if b.slot is not None}
    e, o = struct(expected), struct(observed)
    for c, x, y, lv, t in sorted(e - o):
        out.append(f"expected a {'tilted ' if t else ''}{c} brick at ({x}, {y}, level {lv})")
    for c, x, y, lv, t in sorted(o - e):
        out.append(f"found an unexpected {'tilted ' if t else ''}{c} brick at "
                   f"({x}, {y}, level {lv})")
    if sorted(expected.held_colors()) != sorted(observed.held_colors()):
        out.append(f"expected the gripper to hold {expected.held_colors() or 'nothing'}, it "
                   f"holds {observed.held_colors() or 'nothing'}")
    ep = sorted(b.color for b in expected.pickup_area)
    op = sorted(b.color for b in observed.pickup_area)
    if ep != op:
        out.append(f"expected {ep} on the pickup mat, found {op}")
    return out


def physical_differences(lw: LegoWorld, reference: ReferenceStructure,
                         held: list[str]) -> list[str]:
    """R on the physics: each reference brick within half a stud of its slot's centre, of the
    right colour and upright; nothing else on the baseplate; the gripper holding ``held``'s
    reference colours. Empty when the structure is recovered."""
    meas = lw.measure()
    plate = [b for b in meas["bricks"] if b["on_plate"]]
    used: set[int] = set()
    out = []
    for pb in reference.structure:
        goal = scenes.slot_center(pb.slot)
        hit = None
        for k, b in enumerate(plate):
            if k in used or b["color"] != pb.color:
                continue
            if numerics.norm(np.array(b["pos"]) - goal) <= HALF_STUD:
                hit = k
                break
        if hit is None:
            near = [b for b in plate if b["slot"] == pb.slot.model_dump()]
            what = (f"a {near[0]['color']} brick off by "
                    f"{1000 * numerics.norm(np.array(near[0]['pos']) - goal):.1f} mm"
                    if near else "nothing")
            out.append(f"the {pb.describe()} is missing ({what} there)")
            continue
        used.add(hit)
        if plate[hit]["tilt_deg"] > UPRIGHT_DEG:
            out.append(f"the {pb.describe()} is tilted {plate[hit]['tilt_deg']:.0f} deg")
    for k, b in enumerate(plate):
        if k not in used:
            out.append(f"an extra {b['color']} brick on the baseplate at {b['pos']}")
    if sorted(reference.held) != sorted(held):
        out.append(f"the gripper should hold {sorted(reference.held) or 'nothing'} but holds "
                   f"{sorted(held) or 'nothing'}")
    return out


def _world() -> LegoWorld:
    """One compiled scene per process (compiling costs about a second)."""
    from . import trials
    return trials._world()


def execute_plan(trial, plan: Iterable[SkillCall | str] | str, *,
                 frames: list[np.ndarray] | None = None, frame_every: int = 1,
                 frame_width: int | None = None) -> ExecutionResult:
    """Lay out ``trial``'s failure state in physics, execute ``plan`` skill by skill (stopping
    at the first skill that is refused or fails), and grade the outcome.

    ``trial`` is a :class:`~recovlm.tasklevel.trials.Trial`. With ``frames`` a list, a
    rendered frame of the trial's camera is appended after every ``frame_every``-th motion
    (``frame_width`` pixels wide: rendered at that size, not the camera's)."""
    from .trials import jitter_rng, trial_scene

    t0 = time.perf_counter()
    ts = trial_scene(trial.suite, trial.structure_set, trial.failure, trial.seed)
    lw = _world()
    lw.apply_jitter(jitter_rng(trial.structure_set, trial.seed))
    lw.setup(ts.observation_layout())
    with damped_fingers(lw):
        size = (None if frame_width is None else
                (round(frame_width * lw.world.height / lw.world.width), frame_width))
        return _execute(trial, lw, coerce_plan(plan), frames, frame_every, t0, size)


@contextmanager
def damped_fingers(lw: LegoWorld) -> Iterator[None]:
    """Damp the gripper's linkage joints for the duration (see :data:`FINGER_DAMPING`); the
    failure state is laid out before, with the scene exactly as the trial rendered it."""
    m = lw.world.model
    dofs = [m.jnt_dofadr[j] for j in range(m.njnt)
            if m.joint(j).name.startswith(GRIPPER_PREFIX)]
    saved = m.dof_damping[dofs].copy()
    m.dof_damping[dofs] = FINGER_DAMPING
    try:
        yield
    finally:
        m.dof_damping[dofs] = saved


def _execute(trial, lw: LegoWorld, calls: list[SkillCall], frames: list[np.ndarray] | None,
             frame_every: int, t0: float, size: tuple[int, int] | None = None
             ) -> ExecutionResult:
    counter = {"n": 0}

    def grab() -> None:
        counter["n"] += 1
        if frames is not None and counter["n"] % frame_every == 0:
            frames.append(lw.render(trial.phase, size))

    ex = SkillExecutor(lw, location=trial.state.gripper_location,
                       target_color=trial.target_color, place_slot=trial.state.place_slot,
                       on_frame=grab if frames is not None else None)
    if frames is not None:
        frames.append(lw.render(trial.phase, size))
    result = ExecutionResult(plan=[str(c) for c in calls])
    completed = True
    for i, call in enumerate(calls):
        rep = ex.run(call, i)
        result.skills.append(rep)
        result.physics_steps += rep.physics_steps
        if not rep.ok:
            completed = False
            break
    if frames is not None:
        frames.append(lw.render(trial.phase, size))
    held = [dict(lw.active)[i] for i in ex.held_indices()]
    result.completed = completed
    result.differences = physical_differences(lw, trial.reference, held)
    result.recovered = not result.differences
    verdict = verify_plan(trial.state, calls, trial.reference)
    result.predicted = verdict.viable
    result.predicted_reason = verdict.reason
    result.agree = result.predicted == result.recovered
    final = ex.observe()
    result.final_state = final.state
    result.final_bricks = lw.measure()["bricks"]
    result.wall_s = round(time.perf_counter() - t0, 3)
    return result


# ----------------------------------------------------------------------------- grading
def execution_cache_file(trial, plan: Iterable[SkillCall | str] | str, suffix: str = ".json"):
    """Where what comes of executing ``plan`` on ``trial`` is kept (``.json``: the result; a
    report keeps its GIF of the execution beside it): the trial's own cache folder, keyed by
    the plan's skill calls and the executor version (physics is deterministic, so the same
    plan on the same trial always ends the same way). None for a trial with no folder."""
    import hashlib
    import json

    if not getattr(trial, "folder", ""):
        return None
    key = json.dumps([EXECUTOR_VERSION, [str(c) for c in coerce_plan(plan)]])
    return Path(trial.folder) / "executions" / (hashlib.sha1(key.encode()).hexdigest()[:16]
                                                 + suffix)


#: the executed plan's GIF the run keeps beside the execution (the report's size: it copies it)
GIF_WIDTH, GIF_FRAME_S = 200, 0.4
#: a frame of the GIF every this many motions of the arm (a plan in some 5 frames: each is a
#: render of the Lego scene, about 35 ms here, so the run pays about 0.15 s a trial)
GIF_FRAME_EVERY = 4


def gif_cache_file(trial, plan, width: int = GIF_WIDTH, frame_s: float = GIF_FRAME_S):
    """Where the GIF of ``plan`` executed on ``trial`` is kept (None: no trial folder)."""
    return execution_cache_file(trial, plan, f".w{width}-{int(1000 * frame_s)}ms.gif")


def execute_cached(trial, plan: Iterable[SkillCall | str] | str, *, gif: bool = False
                   ) -> ExecutionResult:
    """:func:`execute_plan`, read back from the trial's cache when this plan ran before.
    ``gif``: also keep the execution's GIF there (what the report shows of it), made from the
    frames of this very execution, so the report never runs the plan again."""
    calls = coerce_plan(plan)
    path = execution_cache_file(trial, calls)
    if path is not None and path.exists():
        return ExecutionResult.model_validate_json(path.read_text(encoding="utf-8"))
    frames: list[np.ndarray] | None = [] if gif and path is not None else None
    result = execute_plan(trial, calls, frames=frames, frame_every=GIF_FRAME_EVERY,
                          frame_width=GIF_WIDTH)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if frames:
            _write_gif(frames, gif_cache_file(trial, calls))
        tmp = path.with_suffix(f".{id(result)}.tmp")
        tmp.write_text(result.model_dump_json(), encoding="utf-8")
        tmp.replace(path)
    return result


def _write_gif(frames: list[np.ndarray], path: Path, width: int = GIF_WIDTH,
               frame_s: float = GIF_FRAME_S) -> None:
    """``frames`` at ``width`` (rendered at it, or downscaled) as the GIF at ``path``
    (:func:`recovlm.sim.render.write_gif`); a cache that cannot be written costs a report
    the execution, no more."""
    from PIL import Image

    from recovlm.sim.render import write_gif

    small = [f if f.shape[1] == width else np.asarray(Image.fromarray(f).resize(
        (width, round(f.shape[0] * width / f.shape[1])), Image.BILINEAR)) for f in frames]
    try:
        write_gif(path, small, frame_s)
    except OSError:
        pass


def outcome_plans(outcome) -> list[tuple[str, list[str]]]:
    """Every plan a recoverer produced for a trial, labelled: the first answer, then each
    replanning round's (``TrialOutcome`` of :mod:`.suite`). No usable answer is the empty
    plan: the robot does nothing and the failure stays."""
    summary = outcome.summary
    first = outcome.initial_plan if outcome.initial_plan is not None else (
        summary.plan if summary is not None else [])
    plans = [("initial", list(first))]
    for r in outcome.replans:
        if r.get("plan") is not None:
            plans.append((f"replan {r['round']}", list(r["plan"])))
    return plans


def grade_execution(trial, outcome) -> tuple[dict[str, float], dict]:
    """Execute every plan of ``outcome`` from ``trial``'s failure state and grade it.

    Metrics: ``recovered`` (R: the first plan, executed, rebuilds the reference; beside the
    paper's P, which grades the same plan on the symbolic state), ``recovered_verified`` (R of
    the last plan, after replanning) and ``agreement`` (the verifier's prediction equals the
    physical outcome for every executed plan). The record's details keep each execution's
    skill reports, and every disagreement with its reason."""
    runs = []
    disagreements = []
    for label, plan in outcome_plans(outcome):
        res = execute_cached(trial, plan, gif=label == "initial")  # the report shows the first
        failed = next((s for s in res.skills if not s.ok), None)
        entry = {"label": label, "plan": res.plan, "recovered": res.recovered,
                 "predicted": res.predicted, "agree": res.agree, "completed": res.completed,
                 "differences": res.differences, "predicted_reason": res.predicted_reason,
                 "failed_skill": failed.model_dump(mode="json") if failed else None,
                 "skills": [{"call": s.call, "ok": s.ok, "message": s.message,
                             "wall_s": s.wall_s} for s in res.skills],
                 "wall_s": res.wall_s}
        runs.append(entry)
        if not res.agree:
            disagreements.append({"trial": trial.id, **{k: entry[k] for k in (
                "label", "plan", "predicted", "recovered", "predicted_reason", "differences",
                "failed_skill")}})
    metrics = {"recovered": float(runs[0]["recovered"]),
               "recovered_verified": float(runs[-1]["recovered"]),
               "agreement": float(all(r["agree"] for r in runs))}
    return metrics, {"executions": runs, "disagreements": disagreements}


def execution_gif(meta: Path, plan: list[str], path: Path, width: int, frame_s: float) -> None:
    """``path``: the animated GIF of ``plan`` executed on the trial of ``meta`` (its
    ``trial.json``), ``width`` pixels wide, ``frame_s`` seconds a frame: the one the run made
    as it executed the plan (:func:`execute_cached`), copied. Only an execution cached before
    runs made GIFs (or another size) is run again in physics, once: its GIF is kept too."""
    import shutil

    from .trials import _read_trial

    trial = _read_trial(Path(meta))
    cached = gif_cache_file(trial, plan, width, frame_s)
    if cached is not None and cached.is_file():
        shutil.copyfile(cached, path)
        return
    frames: list[np.ndarray] = []
    execute_plan(trial, plan, frames=frames, frame_every=GIF_FRAME_EVERY, frame_width=width)
    _write_gif(frames, path, width, frame_s)
    if cached is not None and path.is_file():
        try:
            cached.parent.mkdir(parents=True, exist_ok=True)
            tmp = cached.with_suffix(f".{id(frames)}.tmp")
            shutil.copyfile(path, tmp)
            tmp.replace(cached)  # whole or not at all
        except OSError:
            pass
