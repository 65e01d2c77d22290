"""Rotation, as the paper does it: turn the arm's base until the gripper is in line with the object.

**Task Description.** The paper's release (``gpt_action_grasp_rotate.py``) turns joint 0, the
base, and asks whether the detected object is left or right of one red marker drawn on the
gripper. Here: the gripper points straight down 8 cm above a water bottle (a cylinder 4 cm
across, 12 cm tall, pale cyan with a white cap) standing on the table 0.52 m out from the
base. A camera (``front``) looks back at the robot from across the table. Key visual
elements: the detector's blue box around the bottle (the oracle detector by default) and a
red marker drawn on the gripper, a filled 10 x 30 px bar as the release draws it
(``cv2.rectangle(..., (cx-5, cy-15), (cx+5, cy+15), (0, 0, 255), -1)``), on the image of the
fingers. Actions: ``rotate-left`` turns the base counter-clockwise seen from above, which
swings the gripper to the robot's left, towards the right of the front view; ``rotate-right``
the other way. 5 degrees per step, shrinking by 0.98 after every step; 10 steps.

**Randomizations.** From the episode seed: the bottle's bearing from the base (-8 to 8
degrees) and the gripper's start, turned 15 to 35 degrees to a random side of the bearing at
which it is in line with the bottle.

**Success Conditions.** ``final_angle_error_deg``: how far the base is turned from the bearing
at which the marker is in line with the bottle's box in the front view (the marker's centre
and the box's centre at the same column), in degrees, from simulator geometry. Ceiling: a
perfect controller ends within half the last step, 2.1 degrees.

The wrist task recovlm had under this name (the gripper turned about its own axis to lie
parallel to a block) is ``rotation-wrist`` (:mod:`recovlm.tasks.rotation`).
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from recovlm import numerics
from recovlm.perception.color import blobs
from recovlm.perception.detector import OracleSegmentationDetector
from recovlm.perception.servo import PerceptionError, ServoError, detector_box, features_for
from recovlm.sim.robot import VISUAL_GROUP as ROBOT_VISUAL_GROUP
from recovlm.sim.scene import BLUE, RED, CameraSpec, add_camera, base_scene
from recovlm.sim.variation import Distractor
from recovlm.sim.world import World, down_orientation, rot_z
from recovlm.tasks.base import ActionEffect, Observation
from recovlm.tasks.registry import register_task
from recovlm.tasks.rotation import ROTATION_CEILING, ROTATION_PROTOCOL, DetectorBoxTask

BOTTLE_RADIUS = 0.02
BOTTLE_HEIGHT = 0.12
BOTTLE_RGBA = (0.82, 0.9, 0.92, 1.0)
CAP_RGBA = (0.97, 0.97, 0.97, 1.0)
REACH = 0.52  # the bottle's distance from the base axis, and the gripper's
GAP_ABOVE = 0.08  # the pinch point above the bottle's cap
BEARING_DEG = 8.0  # the bottle's bearing is drawn from -BEARING_DEG to +BEARING_DEG
START_OFFSET_DEG = (15.0, 35.0)
MARKER_ABOVE = 0.03  # the marker is drawn on the fingers, this far above the pinch point
MARKER_HALF_PX = (5, 15)  # the release's bar: 10 px wide, 30 px tall
MARKER_RGB = (255, 0, 0)
FRONT_CAMERA = CameraSpec("front", pos=(1.15, 0.0, 0.55), lookat=(0.5, 0.0, 0.15), up=(0, 0, 1),
                          fovy=45.0)
DETECT_LABEL = "water bottle"
_TABLE = ((0.40, 0.75), (-0.30, 0.30))
DISTRACTORS = (
    Distractor("grey_can", "cylinder", (0.015, 0.03), (0.6, 0.6, 0.62, 1.0),
               "neither (clutter)", region=_TABLE),
    Distractor("red_can", "cylinder", (0.008, 0.012), RED, "colour of the red marker",
               region=_TABLE),
    Distractor("blue_bar", "box", (0.025, 0.004, 0.002), BLUE, "colour of the blue box",
               region=_TABLE),
)


@register_task
class Rotation(DetectorBoxTask):
    id = "rotation"
    title = "Rotation"
    gym_id = "recovlm/Rotation-v0"
    protocol = ROTATION_PROTOCOL
    cameras = ("front",)
    turns_base = True
    # a turn of the base moves the gripper sideways in the front view: image_dirs is that move
    effects = {
        "rotate-left": ActionEffect(yaw=1.0, image_dirs={"front": (1.0, 0.0)}),
        "rotate-right": ActionEffect(yaw=-1.0, image_dirs={"front": (-1.0, 0.0)}),
    }
    visual_elements = ("detector_box", "gripper_marker")
    detect_objects = {DETECT_LABEL: ("bottle",)}
    lower_is_better = {"final_angle_error_deg": True}
    ceiling = ROTATION_CEILING
    distractors = DISTRACTORS

    def build_world(self) -> World:
        spec = base_scene()
        bottle = spec.worldbody.add_body(name="bottle", pos=[REACH, 0.0, BOTTLE_HEIGHT / 2],
                                         mocap=True)
        body = bottle.add_geom(name="bottle", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                               size=[BOTTLE_RADIUS, BOTTLE_HEIGHT / 2 - 0.008, 0],
                               pos=[0, 0, -0.008], rgba=list(BOTTLE_RGBA))
        body.contype = body.conaffinity = 0
        cap = bottle.add_geom(name="bottle_cap", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                              size=[BOTTLE_RADIUS * 0.55, 0.008, 0],
                              pos=[0, 0, BOTTLE_HEIGHT / 2 - 0.008], rgba=list(CAP_RGBA))
        cap.contype = cap.conaffinity = 0
        add_camera(spec, FRONT_CAMERA)
        return self.make_world(spec)

    def keepout(self) -> list[tuple[tuple[float, float], float]]:
        return [(tuple(self.scenario["bottle_xy"]), 0.09)]

    def randomize(self, rng: np.random.Generator) -> dict[str, Any]:
        bearing = math.radians(rng.uniform(-BEARING_DEG, BEARING_DEG))
        offset = math.radians(rng.uniform(*START_OFFSET_DEG) * rng.choice([-1.0, 1.0]))
        w = self.world
        axis = w.base_axis()
        bottle = axis[:2] + REACH * np.array([math.cos(bearing), math.sin(bearing)])
        w.data.mocap_pos[w.model.body_mocapid[w.model.body("bottle").id]] = [
            bottle[0], bottle[1], BOTTLE_HEIGHT / 2]
        self._bottle_xy = bottle
        pinch = np.array([bottle[0], bottle[1], BOTTLE_HEIGHT + GAP_ABOVE])
        start = numerics.matmul(rot_z(offset), pinch - axis) + axis
        w.teleport_ee(start, down_orientation(bearing + offset))
        w.settle()
        self._aligned = self._aligned_bearing()
        return {"bottle_xy": bottle.round(4).tolist(),
                "bearing_deg": round(math.degrees(bearing), 2),
                "start_offset_deg": round(math.degrees(offset), 2), **self.detector_info()}

    # ------------------------------------------------------------------ geometry
    def tool_point(self, camera: str) -> np.ndarray:
        """The red marker's point (the tool, as the prompts name it)."""
        return self.marker_point()

    def marker_point(self) -> np.ndarray:
        """Where the marker is drawn: on the fingers, :data:`MARKER_ABOVE` over the pinch."""
        return self.world.ee_pos() + np.array([0.0, 0.0, MARKER_ABOVE])

    def _bearing(self, point: np.ndarray) -> float:
        axis = self.world.base_axis()
        return math.atan2(point[1] - axis[1], point[0] - axis[0])

    def _box_column(self) -> float:
        """The centre column of the oracle detector's box around the bottle in the front
        view, with the robot hidden (the box the overlay draws when nothing is in front)."""
        oracle = OracleSegmentationDetector(self.world, self.detect_objects)
        with self.world.hidden_geom_groups(ROBOT_VISUAL_GROUP):
            (box,) = oracle.detect(None, [DETECT_LABEL], camera="front")
        return float(box.center[0])

    def _aligned_bearing(self) -> float:
        """The marker's bearing (radians) at which it is drawn on the bottle box's centre
        column, found by bisection along the marker's arc about the base."""
        axis, here = self.world.base_axis(), self.marker_point()
        target = self._box_column()

        def column(bearing: float) -> float:
            p = numerics.matmul(rot_z(bearing - self._bearing(here)), here - axis) + axis
            return float(self.world.project("front", p)[0])

        bottle = self._bearing(np.array([*self._bottle_xy, 0.0]))
        lo, hi = bottle - 0.6, bottle + 0.6
        # the column grows as the bearing does (rotate-left moves the marker right)
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if column(mid) < target else (lo, mid)
        return (lo + hi) / 2

    def metrics(self) -> dict[str, float]:
        err = math.degrees(numerics.wrap_angle(self._bearing(self.marker_point()) - self._aligned))
        return {"final_angle_error_deg": abs(err)}

    # ------------------------------------------------------------------ drawing
    def annotate(self, images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        import cv2

        images = super().annotate(images)  # the detector's box
        if "gripper_marker" not in self.enabled_elements:
            return images
        out = np.ascontiguousarray(images["front"]).copy()
        u, v = (int(round(x)) for x in self.world.project("front", self.marker_point()))
        hw, hh = MARKER_HALF_PX
        cv2.rectangle(out, (u - hw, v - hh), (u + hw, v + hh), MARKER_RGB, -1)
        return {**images, "front": out}

    def description(self) -> dict[str, str]:
        return {"tool": "the red marker on the gripper", "target": "the blue box",
                "goal": "the water bottle in the blue box", "detector": self.detector.name}


# ------------------------------------------------- the reference controller's perception

@features_for("rotation")
def base_rotation_features(obs: Observation, memory: dict[str, Any]) -> dict[str, ServoError]:
    """The blue box's centre column minus the red marker's, in the front view; pixels per
    degree of the base from the box's width (the bottle is 4 cm wide, at the gripper's reach)."""
    image = obs.images["front"]
    box = detector_box(image)
    if box is not None:
        memory["box"] = box
    if "box" not in memory:
        raise PerceptionError("rotation: the blue box is not visible in the front view")
    x0, _, x1, _ = memory["box"]
    marker = blobs(image, "red", min_area=40)
    if not marker:
        raise PerceptionError("rotation: the red marker is not visible in the front view")
    px_per_m = (x1 - x0) / (2 * BOTTLE_RADIUS)
    px_per_deg = px_per_m * REACH * math.pi / 180.0
    return {"front": ServoError(np.array([(x0 + x1) / 2 - marker[0].u, 0.0]), px_per_deg)}
