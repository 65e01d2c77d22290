"""Lego Assembly: align the held Lego brick with its place on the structure before pressing down.

**Task Description.** A green baseplate lies on the table with a small structure on it: two
grey 2x4 bricks stacked along x. The gripper (pointing down, fingers closing along y) holds a
yellow 2x4 brick (32 x 16 x 9.6 mm, with studs) 3 mm above the structure's studs. The correct
alignment position is exactly on top of the structure (same footprint, studs over studs), at
that hover height. Two cameras, each with a red square (a key visual element) marking the
target:

* ``top``: from above the structure's +x end, 40 degrees down, rolled so that world +y is image
  up; it sits in the vertical plane y = target y, so the target and every point level with it
  sideways lie on the image's middle row. Its red square lies on the baseplate in that plane.
  It decides the vertical image moves.
* ``side``: from the left of the structure (+y), nearly level, in the plane x = target x; the
  red square is on the bottom brick's left face. It decides the horizontal image moves.

======== ========================= =====================
action   image                     world
======== ========================= =====================
up       top view: towards the top +y (robot's left)
down     top view: towards bottom  -y
left     side view: towards left   +x (away from robot)
right    side view: towards right  -x (towards robot)
======== ========================= =====================

0.002 m per step, shrinking by 0.98 after every step; 20 steps; ``stop`` ends early. The brick
is held by a weld (like the target-reach cube), with the fingers closed on it.

**Randomizations.** From the episode seed: the brick's start misalignment, 3 to 20 mm in a
uniformly random direction in the table plane.

**Success Conditions.** ``final_distance_m``: 3D distance from the held brick's centre to the
correct alignment position (the hover point above the target; the moves are horizontal, so
this is the horizontal misalignment up to sub-millimetre drift). The 20 steps add up to 33 mm,
enough for the largest start (20 mm on a diagonal needs 28 mm). Ceiling: the last step is 1.36
mm; a perfect controller ends within half a step per axis, at most 0.68 mm x sqrt(2) = 1.0 mm.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from recovlm import numerics
from recovlm.perception.color import largest_blob, mask
from recovlm.perception.servo import PerceptionError, ServoError, features_for
from recovlm.sim.scene import BLUE, GREEN, RED, CameraSpec, add_box, add_camera, add_free_body, base_scene
from recovlm.sim.variation import Distractor
from recovlm.sim.world import World, down_orientation
from recovlm.tasks.base import ActionEffect, MotionProtocol, MotionTask, Observation
from recovlm.tasks.registry import register_task

PITCH = 0.008          # stud pitch
BRICK_H = 0.0096       # brick height without studs
STUD_R, STUD_H = 0.0024, 0.0017
PLATE_H = 0.0032
HOVER_GAP = 0.003      # held brick's bottom above the structure's stud tops
PINCH_ABOVE_CENTER = 0.020  # the fingers hold the brick's upper part; their tips stay clear
STRUCTURE_XY = (0.50, 0.0)
YELLOW = (0.95, 0.8, 0.1, 1.0)
GREY = (0.62, 0.63, 0.66, 1.0)
MARKER_HALF = 0.003
# On the baseplate's far half from the side camera (y < 0) and behind the structure from the
# top camera, so no distractor can hide a red square or the held brick in either view.
_PLATE = ((0.45, 0.55), (-0.055, -0.028))
DISTRACTORS = (
    Distractor("orange_square", "box", (MARKER_HALF, MARKER_HALF, 0.0003), (0.95, 0.45, 0.08, 1.0),
               "shape of the red squares", region=_PLATE, z=(0.0032,), flat=True),
    Distractor("blue_brick", "box", (0.008, 0.004, 0.0048), BLUE, "shape of a Lego brick",
               region=_PLATE, z=(0.0032,)),
    Distractor("red_stud", "cylinder", (0.0028, 0.0006), RED, "colour of the red squares",
               region=_PLATE, z=(0.0032,), flat=True),
    Distractor("yellow_round", "cylinder", (0.004, 0.003), YELLOW,
               "colour of the held yellow brick", region=_PLATE, z=(0.0032,)),
)


def _brick(body: mujoco.MjsBody, name: str, nx: int, ny: int, rgba, z0: float = 0.0,
           collide: bool = True, mass: float | None = None) -> None:
    """A Lego brick of nx x ny studs whose bottom is at z0 in the body frame."""
    hx, hy = nx * PITCH / 2, ny * PITCH / 2
    kwargs = {} if mass is None else {"mass": mass}
    add_box(body, name, (hx, hy, BRICK_H / 2), (0, 0, z0 + BRICK_H / 2), rgba, collide=collide, **kwargs)
    for i in range(nx):
        for j in range(ny):
            stud = body.add_geom(name=f"{name}_stud{i}{j}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                 size=[STUD_R, STUD_H / 2, 0],
                                 pos=[-hx + PITCH * (i + 0.5), -hy + PITCH * (j + 0.5), z0 + BRICK_H + STUD_H / 2],
                                 rgba=list(rgba))
            stud.group = 2
            if not collide:
                stud.contype = stud.conaffinity = 0
            if mass is not None:
                stud.mass = 0.0005


STRUCTURE_TOP = PLATE_H + 2 * BRICK_H       # top face of the structure (below the studs)
HOVER_CENTER_Z = STRUCTURE_TOP + STUD_H + HOVER_GAP + BRICK_H / 2
_TX, _TY = STRUCTURE_XY
_TOP_ELEV = np.deg2rad(40.0)
TOP_CAMERA = CameraSpec("top", pos=(_TX + 0.20 * np.cos(_TOP_ELEV), _TY, HOVER_CENTER_Z + 0.20 * np.sin(_TOP_ELEV)),
                        lookat=(_TX, _TY, HOVER_CENTER_Z - 0.01), up=(0.0, 1.0, 0.0), fovy=40.0)
SIDE_CAMERA = CameraSpec("side", pos=(_TX, _TY + 0.20, HOVER_CENTER_Z + 0.02),
                         lookat=(_TX, _TY, HOVER_CENTER_Z - 0.008), up=(0.0, 0.0, 1.0), fovy=40.0)


@register_task
class LegoAssembly(MotionTask):
    id = "lego-assembly"
    tool_body = "brick"
    title = "Lego Assembly"
    gym_id = "recovlm/LegoAssembly-v0"
    protocol = MotionProtocol(actions=("up", "down", "left", "right"), max_steps=20,
                              step_size=0.002, step_unit="m", metric="final_distance_m")
    cameras = ("top", "side")
    effects = {
        "up": ActionEffect((0.0, 1.0, 0.0), image_dirs={"top": (0.0, -1.0)}),
        "down": ActionEffect((0.0, -1.0, 0.0), image_dirs={"top": (0.0, 1.0)}),
        "left": ActionEffect((1.0, 0.0, 0.0), image_dirs={"side": (-1.0, 0.0)}),
        "right": ActionEffect((-1.0, 0.0, 0.0), image_dirs={"side": (1.0, 0.0)}),
    }
    visual_elements = ("target_marker",)
    marker_elements = ("target_marker",)
    lower_is_better = {"final_distance_m": True}
    ceiling = {"final_distance_m": round(0.5 * 0.002 * 0.98**19 * 2**0.5, 5)}
    distractors = DISTRACTORS

    def build_world(self) -> World:
        spec = base_scene()
        tx, ty = STRUCTURE_XY
        plate = spec.worldbody.add_body(name="baseplate", pos=[tx, ty, 0.0])
        add_box(plate, "baseplate", (0.06, 0.06, PLATE_H / 2), (0, 0, PLATE_H / 2), GREEN)
        structure = spec.worldbody.add_body(name="structure", pos=[tx, ty, PLATE_H])
        _brick(structure, "structure_bottom", 4, 2, GREY, 0.0)
        _brick(structure, "structure_top", 4, 2, GREY, BRICK_H)
        # red squares: on the baseplate in the top camera's plane, on the bottom brick's left face
        add_box(plate, "kve_target_marker_top", (MARKER_HALF, MARKER_HALF, 0.0003),
                (0.035, 0.0, PLATE_H + 0.0003), RED, collide=False)
        add_box(structure, "kve_target_marker_side", (MARKER_HALF, 0.0003, MARKER_HALF),
                (0.0, PITCH + 0.0003, BRICK_H / 2), RED, collide=False)
        brick = add_free_body(spec, "brick", (tx, ty, HOVER_CENTER_Z))
        _brick(brick, "brick", 4, 2, YELLOW, -BRICK_H / 2, mass=0.003)
        eq = spec.add_equality(name="hold", type=mujoco.mjtEq.mjEQ_WELD, name1="gripper/eef",
                               name2="brick", objtype=mujoco.mjtObj.mjOBJ_BODY)
        eq.active = False
        add_camera(spec, TOP_CAMERA)
        add_camera(spec, SIDE_CAMERA)
        return self.make_world(spec)

    def keepout(self) -> list[tuple[tuple[float, float], float]]:
        return [(STRUCTURE_XY, 0.03)]

    def target(self) -> np.ndarray:
        return np.array([*STRUCTURE_XY, HOVER_CENTER_Z])

    def randomize(self, rng: np.random.Generator) -> dict[str, Any]:
        angle = rng.uniform(-np.pi, np.pi)
        dist = rng.uniform(0.003, 0.020)
        offset = dist * np.array([np.cos(angle), np.sin(angle)])
        start = self.target() + np.array([offset[0], offset[1], 0.0])
        w = self.world
        # fingers close along y: across the brick's 16 mm width, on its long faces
        w.teleport_ee(start + [0, 0, PINCH_ABOVE_CENTER], down_orientation(np.pi / 2))
        w.set_free_body_pose("brick", start)
        w.hold()
        w.close_on("brick")
        w.settle()
        # the closing fingers press the brick a little down in the (soft) weld: lift it back
        # so it hovers exactly at the alignment height
        w.move_ee([0.0, 0.0, HOVER_CENTER_Z - w.body_pos("brick")[2]])
        return {"target_xyz": self.target().round(4).tolist(), "start_offset_m": offset.round(5).tolist(),
                "start_distance_m": round(float(dist), 5)}

    def metrics(self) -> dict[str, float]:
        return {"final_distance_m": float(numerics.norm(self.world.body_pos("brick") - self.target()))}

    def description(self) -> dict[str, str]:
        return {"tool": "the yellow Lego brick held by the gripper", "target": "the red squares",
                "goal": "the position on top of the grey structure"}


# ------------------------------------------------- the reference controller's perception

LEGO_BRICK_M = (0.032, 0.016)  # the held 2x4 brick's length and width (task description)


@features_for("lego-assembly")
def lego_features(obs: Observation, memory: dict[str, Any]) -> dict[str, ServoError]:
    """Held yellow brick to the red square, per view: rows in the top view, columns in the side."""
    out = {}
    for cam, axis, size_m in (("top", 1, LEGO_BRICK_M[1]), ("side", 0, LEGO_BRICK_M[0])):
        image = obs.images[cam]
        if f"target_{cam}" not in memory:  # the squares do not move: measure them once
            marker = largest_blob(image, "red", min_area=6)
            if marker is None:
                raise PerceptionError(f"lego-assembly: no red target square in the {cam} view")
            memory[f"target_{cam}"] = marker.center
        ys, xs = np.nonzero(mask(image, "yellow"))
        if len(xs) < 30:
            raise PerceptionError(f"lego-assembly: the yellow brick is not visible in the {cam} view")
        tool = np.array([xs.mean(), ys.mean()])
        coords = xs if axis == 0 else ys
        px_per_m = (coords.max() - coords.min() + 1) / size_m
        err = np.zeros(2)
        err[axis] = memory[f"target_{cam}"][axis] - tool[axis]
        out[cam] = ServoError(err, px_per_m)
    return out
