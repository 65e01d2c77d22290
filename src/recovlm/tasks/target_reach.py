"""Target Reach: move the blue cube held by the gripper onto the green goal area.

**Task Description.** The gripper holds a 4 cm blue cube just above the table. A 12 cm green
square on the table is the goal area; a 2.5 cm red square marks its centre (a key visual
element). A camera looks down on the table at about 55 degrees from the robot's right. The policy moves the cube in
the table plane with the paper's actions; their names follow the image, not the robot:

======== ================= ===========================================
action   image             table (world)
======== ================= ===========================================
up       towards the top   +y (to the robot's left)
down     towards bottom    -y (to the robot's right)
forward  towards right     +x (away from the robot base)
backward towards left      -x (towards the robot base)
======== ================= ===========================================

Each step moves 0.04 m, shrinking by 0.98 after every step; 20 steps; ``stop`` ends early.
The gripper stays within x in [0.30, 0.78] m, y in [-0.32, 0.32] m (a safety box: a move past
it is cut at the boundary and the log says so).

**Randomizations.** From the episode seed: the goal centre (x in [0.47, 0.60] m, y in
[-0.10, 0.10] m) and the cube's start, 0.10 to 0.22 m from the goal in a uniformly random
direction, within the arm's reach.

**Success Conditions.** ``coverage``: the share of the cube's footprint inside the goal area
(intersection area / cube footprint area, as in the paper's release), after the last step and at
the best step. ``pixel_distance``: the centre of the cube's footprint to the goal centre,
both on the table plane, projected into the 640x480 top view. Ceiling: the last step is 2.7 cm; a perfect controller ends within about
1.4 cm per axis of the goal centre, and the cube is wholly inside the goal while within 4 cm
per axis, so a perfect controller reaches coverage 1.0 and about 12 px (the view shows about 6 px/cm).
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
from shapely.geometry import Polygon, box

from recovlm import numerics
from recovlm.perception.color import largest_blob
from recovlm.perception.servo import PerceptionError, ServoError, features_for
from recovlm.sim.scene import BLUE, GREEN, RED, CameraSpec, add_box, add_camera, add_free_body, base_scene
from recovlm.sim.variation import Distractor
from recovlm.sim.world import World, down_orientation
from recovlm.tasks.base import ActionEffect, MotionProtocol, MotionTask, Observation
from recovlm.tasks.registry import register_task

CUBE_HALF = 0.02
GOAL_HALF = 0.06
MARKER_HALF = 0.0125
HOVER_GAP = 0.008  # cube bottom above the table
TOP_CAMERA = CameraSpec("top", pos=(0.55, -0.55, 0.80), lookat=(0.55, 0.04, 0.0), up=(0, 0, 1),
                        fovy=45.0)


ORANGE = (0.95, 0.45, 0.08, 1.0)
WHITE = (0.9, 0.9, 0.88, 1.0)
_TABLE = ((0.33, 0.75), (-0.22, 0.30))  # what the top camera sees of the table
#: each shares one trait with a key element, never both: no other red square, blue cube or
#: green square is ever on the table
DISTRACTORS = (
    Distractor("orange_square", "box", (MARKER_HALF, MARKER_HALF, 0.0005), ORANGE,
               "shape of the red square", region=_TABLE, flat=True),
    Distractor("grey_cube", "box", (CUBE_HALF,) * 3, WHITE, "shape of the blue cube",
               region=_TABLE),
    Distractor("red_disc", "cylinder", (0.012, 0.0005), RED, "colour of the red square",
               region=_TABLE, flat=True),
    Distractor("blue_can", "cylinder", (0.014, 0.02), BLUE, "colour of the blue cube",
               region=_TABLE),
    Distractor("green_disc", "cylinder", (0.035, 0.0005), GREEN,
               "colour of the green goal area", region=_TABLE, flat=True),
)


def square(cx: float, cy: float, half: float, yaw: float = 0.0) -> Polygon:
    c, s = np.cos(yaw), np.sin(yaw)
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    return Polygon([(cx + c * x - s * y, cy + s * x + c * y) for x, y in corners])


def coverage(cube_xy, cube_yaw: float, goal_xy, cube_half: float = CUBE_HALF,
             goal_half: float = GOAL_HALF) -> float:
    """Share of the cube's footprint inside the (axis-aligned) goal square."""
    cube = square(cube_xy[0], cube_xy[1], cube_half, cube_yaw)
    goal = box(goal_xy[0] - goal_half, goal_xy[1] - goal_half,
               goal_xy[0] + goal_half, goal_xy[1] + goal_half)
    return float(cube.intersection(goal).area / cube.area)


@register_task
class TargetReach(MotionTask):
    id = "target-reach"
    gym_id = "recovlm/TargetReach-v0"
    title = "Target Reach"
    protocol = MotionProtocol(actions=("up", "down", "forward", "backward"), max_steps=20,
                              step_size=0.04, step_unit="m", metric="coverage")
    cameras = ("top",)
    effects = {
        "up": ActionEffect((0.0, 1.0, 0.0), image_dirs={"top": (0.0, -1.0)}),
        "down": ActionEffect((0.0, -1.0, 0.0), image_dirs={"top": (0.0, 1.0)}),
        "forward": ActionEffect((1.0, 0.0, 0.0), image_dirs={"top": (1.0, 0.0)}),
        "backward": ActionEffect((-1.0, 0.0, 0.0), image_dirs={"top": (-1.0, 0.0)}),
    }
    #: the paper's key visual elements for Target Reach (Sec. III-C): the red square on the goal
    #: centre, and the blue cube itself as the gripper's element (no tape on the fingers)
    visual_elements = ("goal_area", "target_marker")
    scene_elements = ("goal_area",)
    marker_elements = ("target_marker",)
    lower_is_better = {"pixel_distance": True, "coverage": False, "distance_m": True}
    workspace = ((0.30, -0.32, 0.0), (0.78, 0.32, 0.30))
    ceiling = {"coverage": 1.0, "distance_m": 0.0135 * 2**0.5, "pixel_distance": 12.0}
    distractors = DISTRACTORS
    #: its step is the cheapest (one camera, no overlay), so each painted box of a varied
    #: table weighs most here: 8 boxes (6-8 planks, tiles, a 2 x 4 mottle) keep a varied
    #: step within 10% of a clean one (docs/benchmarks.md, "Cost per step")
    table_tiles = 8

    def build_world(self) -> World:
        spec = base_scene()
        goal = spec.worldbody.add_body(name="goal", pos=[0.55, 0.0, 0.0], mocap=True)
        add_box(goal, "kve_goal_area", (GOAL_HALF, GOAL_HALF, 0.0005), (0, 0, 0.0005), GREEN,
                collide=False)
        add_box(goal, "kve_target_marker", (MARKER_HALF, MARKER_HALF, 0.0005), (0, 0, 0.0012),
                RED, collide=False)
        cube = add_free_body(spec, "cube", (0.4, 0.0, CUBE_HALF))
        add_box(cube, "cube", (CUBE_HALF,) * 3, (0, 0, 0), BLUE, mass=0.05,
                friction=[1.5, 0.01, 0.0001])
        eq = spec.add_equality(name="hold", type=mujoco.mjtEq.mjEQ_WELD, name1="gripper/eef",
                               name2="cube", objtype=mujoco.mjtObj.mjOBJ_BODY)
        eq.active = False
        add_camera(spec, TOP_CAMERA)
        return self.make_world(spec)

    def keepout(self) -> list[tuple[tuple[float, float], float]]:
        """The goal area and the cube's straight path to it stay clear."""
        goal, start = np.array(self.scenario["goal_xy"]), np.array(self.scenario["start_xy"])
        path = [tuple(start + t * (goal - start)) for t in (0.0, 0.33, 0.66)]
        return [(tuple(goal), GOAL_HALF * 1.5), *((p, 0.05) for p in path)]

    def randomize(self, rng: np.random.Generator) -> dict[str, Any]:
        goal = np.array([rng.uniform(0.47, 0.60), rng.uniform(-0.10, 0.10)])
        for _ in range(100):
            angle = rng.uniform(-np.pi, np.pi)
            dist = rng.uniform(0.10, 0.22)
            start = goal + dist * np.array([np.cos(angle), np.sin(angle)])
            if 0.36 <= start[0] <= 0.70 and -0.22 <= start[1] <= 0.22:
                break
        w = self.world
        w.model.body_pos[w.model.body("goal").id][:2] = goal
        w.data.mocap_pos[w.model.body("goal").mocapid[0]][:2] = goal
        z = CUBE_HALF + HOVER_GAP
        w.teleport_ee([start[0], start[1], z], down_orientation())
        w.set_free_body_pose("cube", [start[0], start[1], z])
        w.hold()
        w.close_on("cube")
        w.settle()
        return {"goal_xy": goal.round(4).tolist(), "start_xy": start.round(4).tolist(),
                "start_distance_m": round(float(numerics.norm(start - goal)), 4)}

    def goal_xy(self) -> np.ndarray:
        return self.world.data.mocap_pos[self.world.model.body("goal").mocapid[0]][:2].copy()

    def metrics(self) -> dict[str, float]:
        w = self.world
        cube = w.body_pos("cube")
        mat = w.body_mat("cube")
        yaw = math.atan2(mat[1, 0], mat[0, 0])
        goal = self.goal_xy()
        # The cube's footprint centre on the table, so that a cube right above the goal scores 0
        # whatever the camera's parallax.
        px = numerics.norm(w.project("top", [cube[0], cube[1], 0.0])
                            - w.project("top", [goal[0], goal[1], 0.0]))
        return {"coverage": coverage(cube[:2], yaw, goal), "pixel_distance": float(px),
                "distance_m": float(numerics.norm(cube[:2] - goal))}

    def description(self) -> dict[str, str]:
        return {"tool": "the blue cube held by the gripper", "target": "the red square",
                "goal": "the green goal area"}


# ------------------------------------------------- the reference controller's perception

GOAL_SIZE_M = 0.12  # the target-reach goal square (known from the task description)


@features_for("target-reach")
def target_reach_features(obs: Observation, memory: dict[str, Any]) -> dict[str, ServoError]:
    """Cube (blue) to goal centre (red square; green area centre when the square is hidden)."""
    image = obs.images["top"]
    if "goal_px" not in memory:  # the goal does not move: measure it once, before any occlusion
        goal = largest_blob(image, "green", min_area=200)
        if goal is None:
            raise PerceptionError("target-reach: the green goal area is not visible in the top view")
        marker = largest_blob(image, "red", min_area=20)
        inside = marker is not None and goal.bbox[0] <= marker.u <= goal.bbox[2] and goal.bbox[1] <= marker.v <= goal.bbox[3]
        memory["goal_px"] = marker.center if inside else np.array([(goal.bbox[0] + goal.bbox[2]) / 2,
                                                                   (goal.bbox[1] + goal.bbox[3]) / 2])
        memory["px_per_m"] = (goal.bbox[2] - goal.bbox[0]) / GOAL_SIZE_M
    cube = largest_blob(image, "blue", min_area=20)
    if cube is None:
        raise PerceptionError("target-reach: the blue cube is not visible in the top view")
    return {"top": ServoError(memory["goal_px"] - cube.center, memory["px_per_m"])}
