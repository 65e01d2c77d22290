"""Target Reach: move the blue cube held by the gripper into the goal, as the paper does it.

Two tasks share this module:

- ``target-reach`` (the paper's geometry, the default): the goal is a green box *drawn on the
  frame*, as the paper's release draws its 52 x 52 px box on the centre of its camera frame:
  around where the held cube is seen when it is at the goal (2 px clear of it, a 3 px line),
  with a filled red square of half its width on its centre (the key visual element), both
  drawn over everything, the cube too. Coverage and pixel distance are measured in the frame as
  the release measures them: the share of the cube, as the top view sees it, inside the box,
  and the distance of its centre to the box's centre in pixels of a frame where the box is
  52 px wide. A 3 cm offset leaves 32-39% of the cube in the box. Ceiling: a perfect
  controller ends within half the last step (1.37 cm) per axis, whose worst case is 58% and
  19 px.
- ``target-reach-wide`` (recovlm's first goal): a physical 12 cm green square on the table
  (3x the cube) with a 2.5 cm red square on its centre; coverage is the cube's footprint
  inside the square, pixel distance the footprint centre to the goal centre in the top view
  (about 6 px/cm). The cube is wholly inside while within 4 cm per axis, so a perfect
  controller reaches coverage 1.0 and about 12 px.

**Task Description.** The gripper holds a 4 cm blue cube just above the table. A camera looks
down on the table at about 55 degrees from the robot's right. The policy moves the cube in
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
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import mujoco
import numpy as np
from shapely.geometry import Polygon, box

from recovlm import numerics
from recovlm.perception.color import blobs, largest_blob, pieces_of_largest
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


def _add_held_cube(spec) -> None:
    """The 4 cm blue cube, the weld that holds it in the gripper, and the top camera."""
    cube = add_free_body(spec, "cube", (0.4, 0.0, CUBE_HALF))
    add_box(cube, "cube", (CUBE_HALF,) * 3, (0, 0, 0), BLUE, mass=0.05,
            friction=[1.5, 0.01, 0.0001])
    eq = spec.add_equality(name="hold", type=mujoco.mjtEq.mjEQ_WELD, name1="gripper/eef",
                           name2="cube", objtype=mujoco.mjtObj.mjOBJ_BODY)
    eq.active = False
    add_camera(spec, TOP_CAMERA)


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
class TargetReachWide(MotionTask):
    """recovlm's first Target Reach: a physical 12 cm green square (3x the cube) with a 2.5 cm
    red square on the table, coverage and pixel distance on the table plane in the 640x480
    top view (about 6 px/cm). Easier than the paper's: any offset up to 4 cm per axis
    covers fully. Kept by name (``target-reach-wide``) beside the paper's geometry."""

    id = "target-reach-wide"
    tool_body = "cube"
    gym_id = "recovlm/TargetReachWide-v0"
    title = "Target Reach (wide goal)"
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
        _add_held_cube(spec)
        return self.make_world(spec)

    #: how far from the goal's centre a distractor must stay (m)
    goal_clearance_m = GOAL_HALF * 1.5

    def keepout(self) -> list[tuple[tuple[float, float], float]]:
        """The goal area and the cube's straight path to it stay clear."""
        goal, start = np.array(self.scenario["goal_xy"]), np.array(self.scenario["start_xy"])
        path = [tuple(start + t * (goal - start)) for t in (0.0, 0.33, 0.66)]
        return [(tuple(goal), self.goal_clearance_m), *((p, 0.05) for p in path)]

    def randomize(self, rng: np.random.Generator) -> dict[str, Any]:
        goal, start = self._sample(rng)
        self._place_goal(goal)
        self._hold_at(start)
        return {"goal_xy": goal.round(4).tolist(), "start_xy": start.round(4).tolist(),
                "start_distance_m": round(float(numerics.norm(start - goal)), 4)}

    @staticmethod
    def _sample(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The goal centre and the cube's start, 0.10 to 0.22 m from it, within reach."""
        goal = np.array([rng.uniform(0.47, 0.60), rng.uniform(-0.10, 0.10)])
        for _ in range(100):
            angle = rng.uniform(-np.pi, np.pi)
            dist = rng.uniform(0.10, 0.22)
            start = goal + dist * np.array([np.cos(angle), np.sin(angle)])
            if 0.36 <= start[0] <= 0.70 and -0.22 <= start[1] <= 0.22:
                break
        return goal, start

    def _place_goal(self, goal: np.ndarray) -> None:
        w = self.world
        w.model.body_pos[w.model.body("goal").id][:2] = goal
        w.data.mocap_pos[w.model.body("goal").mocapid[0]][:2] = goal

    def _hold_at(self, xy: np.ndarray) -> None:
        """The gripper holding the cube just above the table at ``xy``, settled."""
        w = self.world
        z = CUBE_HALF + HOVER_GAP
        w.teleport_ee([xy[0], xy[1], z], down_orientation())
        w.set_free_body_pose("cube", [xy[0], xy[1], z])
        w.hold()
        w.close_on("cube")
        w.settle()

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



# ------------------------------------------------------------- the paper's geometry
#: the release's goal box: ``corner_offset = (640//2 - 294, 480//2 - 214)``, a 52 x 52 px box
#: drawn on the centre of its 640 x 480 camera frame, with a filled red square of half its
#: width inside; the paper's 65.78% coverage at 19 px and 31.42% at 34 px put the cube at about
#: that size in those frames
RELEASE_BOX_PX = 52
GOAL_BOX_PAD_PX = 2  # the box is drawn this far outside the cube at the goal (it never cuts it)
BOX_THICKNESS_PX = 3  # cv2.rectangle(..., (0, 255, 0), 3), as the release draws it
BOX_RGB = (0, 255, 0)
#: the red square's colour, and the colours a strategy's ``marker_color`` may give it
MARKER_COLOURS = {"default": (255, 0, 0), "red": (255, 0, 0), "yellow": (242, 217, 13)}
#: the wide goal's distractors, with the green disc as small as the red one: the box is the
#: largest green thing on the table, as the words "the green box" need
PAPER_DISTRACTORS = tuple(replace(d, size=(0.012, 0.0005)) if d.name == "green_disc" else d
                          for d in DISTRACTORS)


@register_task
class TargetReach(TargetReachWide):
    """Target Reach with the paper's geometry (see the module docstring): the goal box drawn
    on the frame around where the cube is seen at the goal, a red square of half its width
    inside it, and coverage and pixel distance measured in the frame as the release does."""

    id = "target-reach"
    gym_id = "recovlm/TargetReach-v0"
    title = "Target Reach"
    distractors = PAPER_DISTRACTORS
    goal_clearance_m = 0.06
    lower_is_better = {**TargetReachWide.lower_is_better, "pixel_distance_view": True}
    #: a perfect controller ends within half the last step (1.37 cm) per axis: the worst case
    #: of that (measured with :meth:`metrics` at the goal offset by it, docs/fidelity.md)
    ceiling = {"coverage": 0.58, "distance_m": 0.0194, "pixel_distance": 19.0}

    def build_world(self) -> World:
        spec = base_scene()
        spec.worldbody.add_body(name="goal", pos=[0.55, 0.0, 0.0], mocap=True)
        _add_held_cube(spec)
        return self.make_world(spec)

    def randomize(self, rng: np.random.Generator) -> dict[str, Any]:
        goal, start = self._sample(rng)
        self._place_goal(goal)
        self._hold_at(goal)  # where the held cube is seen when it is at the goal
        self._goal_box = self._box_around(self._cube_pixels())
        self._hold_at(start)
        return {"goal_xy": goal.round(4).tolist(), "start_xy": start.round(4).tolist(),
                "start_distance_m": round(float(numerics.norm(start - goal)), 4)}

    def _cube_pixels(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the top view sees the cube (rows, columns), from MuJoCo's segmentation: the
        parts the gripper hides are not seen, as in the release's colour detection."""
        ids = self.world.render_geom_ids("top")
        return np.nonzero(ids == self.world.model.geom("cube").id)

    @staticmethod
    def _box_around(pixels) -> tuple[int, int, int, int]:
        """The box drawn around the pixels: (x0, y0, x1, y1), the centre lines of its sides,
        each :data:`GOAL_BOX_PAD_PX` plus half the line outside them."""
        ys, xs = pixels
        if not len(xs):
            raise RuntimeError("target-reach: the top view does not see the cube at the goal")
        pad = GOAL_BOX_PAD_PX + BOX_THICKNESS_PX // 2
        return (int(xs.min()) - pad, int(ys.min()) - pad, int(xs.max()) + 1 + pad,
                int(ys.max()) + 1 + pad)

    def goal_box_px(self) -> tuple[int, int, int, int]:
        """The drawn goal box (x0, y0, x1, y1): around the cube as the top view sees it at
        the goal, held as it is held."""
        return self._goal_box

    def marker_box_px(self) -> tuple[int, int, int, int]:
        """The filled red square: half the box's width, on its centre (the release draws
        ``topleft + w/4`` to ``topleft + 3w/4`` of its square box)."""
        x0, y0, x1, y1 = self.goal_box_px()
        half = max(1, int(round((x1 - x0) * self.element_style.marker_scale / 4)))
        cx, cy = (x0 + x1) // 2, (y0 + y1) // 2
        return cx - half, cy - half, cx + half, cy + half

    def annotate(self, images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The key visual elements drawn over the frame, as the release draws them (over the
        cube too): the red square first, then the green box's 3 px outline."""
        import cv2

        shown = set(self.enabled_elements)
        if not ({"goal_area", "target_marker"} & shown):
            return images
        out = np.ascontiguousarray(images["top"]).copy()
        if "target_marker" in shown:
            x0, y0, x1, y1 = self.marker_box_px()
            opacity = self.element_style.marker_opacity
            colour = MARKER_COLOURS[self.element_style.marker_color]
            patch = out[y0:y1 + 1, x0:x1 + 1].astype(float)
            out[y0:y1 + 1, x0:x1 + 1] = np.round(
                (1 - opacity) * patch + opacity * np.array(colour, float)).astype(np.uint8)
        if "goal_area" in shown:
            x0, y0, x1, y1 = self.goal_box_px()
            cv2.rectangle(out, (x0, y0), (x1, y1), BOX_RGB, BOX_THICKNESS_PX)
        return {**images, "top": out}

    def metrics(self) -> dict[str, float]:
        """As the release measures them in its frames: the share of the cube as the top view
        sees it that lies inside the goal box, and the distance of its centre (of its extent)
        to the box's centre, in pixels of a frame where the box is :data:`RELEASE_BOX_PX`
        wide; ``pixel_distance_view`` is the same in this view's own pixels."""
        distance_m = float(numerics.norm(self.world.body_pos("cube")[:2] - self.goal_xy()))
        ys, xs = self._cube_pixels()
        x0, y0, x1, y1 = self.goal_box_px()
        if not len(xs):  # the cube out of view: none of it is in the box
            return {"coverage": 0.0, "pixel_distance": float("nan"),
                    "pixel_distance_view": float("nan"), "distance_m": distance_m}
        inside = (xs > x0) & (xs < x1) & (ys > y0) & (ys < y1)
        centre = np.array([(xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2])
        view_px = float(numerics.norm(centre - np.array([(x0 + x1) / 2, (y0 + y1) / 2])))
        return {"coverage": float(inside.mean()),
                "pixel_distance": view_px * RELEASE_BOX_PX / (x1 - x0),
                "pixel_distance_view": view_px, "distance_m": distance_m}

    def description(self) -> dict[str, str]:
        return {"tool": "the blue cube", "target": "the red square", "goal": "the green box"}


# ------------------------------------------------- the reference controller's perception

#: the goal's width on the table, known from the task description (the paper's box is drawn
#: around the 4 cm cube at the goal)
GOAL_SIZE_M = {"target-reach": 2 * CUBE_HALF, "target-reach-wide": 2 * GOAL_HALF}


@features_for("target-reach", "target-reach-wide")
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
        memory["goal_w"] = goal.bbox[2] - goal.bbox[0]
    pieces = blobs(image, "blue", min_area=5)  # a drawn box's line may cut the cube in pieces
    if not pieces:
        raise PerceptionError("target-reach: the blue cube is not visible in the top view")
    if "px_per_m" not in memory:  # the goal's known width, else (a task of its own) the cube's
        size = GOAL_SIZE_M.get(obs.task_id)
        width = (memory["goal_w"] if size else pieces[0].bbox[2] - pieces[0].bbox[0])
        memory["px_per_m"] = width / (size or 2 * CUBE_HALF)
    near = pieces_of_largest(pieces)
    area = sum(b.area for b in near)  # the pieces' joint centroid (one piece: its own)
    centre = np.array([sum(b.area * b.u for b in near), sum(b.area * b.v for b in near)]) / area
    return {"top": ServoError(memory["goal_px"] - centre, memory["px_per_m"])}

