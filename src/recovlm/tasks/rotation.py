"""Rotation (wrist): turn the gripper about its vertical axis until it lines up with the target
object. recovlm's own rotation task (``rotation-wrist``); the paper's, which turns the arm's
base, is ``rotation`` (:mod:`recovlm.tasks.base_rotation`).

**Task Description.** The gripper points straight down, its fingertips about 5 cm above a yellow
block (8 x 3.5 x 3 cm) lying on the table. The gripper is aligned when its closing axis (the
line through its two fingers, marked by red tape on each fingertip, a key visual element) is
parallel to the block's long side, so the open fingers (8.5 cm) can close on the block's ends.
An object detector draws a blue box around the block (a key visual element; the oracle
detector by default, see :mod:`recovlm.perception.detector`). One camera (``top``) looks down
at the block from the robot's right at about 50 degrees elevation. Actions: ``rotate-left``
turns the gripper counter-clockwise seen from above (+yaw), ``rotate-right`` clockwise; 5
degrees per step, shrinking by 0.98 after every step; 10 steps; ``stop`` ends early.

**Randomizations.** From the episode seed: the block's centre (x in [0.47, 0.53] m, y in
[-0.03, 0.03] m) and yaw (-25 to 25 degrees), and the gripper's start yaw, offset from the
aligned yaw (relative to the block) by 15 to 35 degrees to a random side.

**Success Conditions.** ``final_angle_error_deg``: the absolute angle between the gripper's
closing axis and the block's long axis, from simulator state, folded to [0, 90] degrees (both
the block and the two-finger gripper look the same after a half turn). The ten steps add up
to 45.7 degrees, enough for the largest start offset. Ceiling: a perfect controller ends
within half a step of the alignment, at most 2.1 degrees after all ten steps (2.5 degrees if
it stops at the first), so the ceiling is 2.1 degrees (about 1 degree on average).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from recovlm.perception.color import blobs, mask
from recovlm.perception.detector import Detector, make_detector
from recovlm.perception.overlay import draw_boxes
from recovlm.perception.servo import PerceptionError, ServoError, detector_box, features_for
from recovlm.sim.markers import add_gripper_tape
from recovlm.sim.scene import BLUE, RED, CameraSpec, add_box, add_camera, base_scene
from recovlm.sim.variation import Distractor
from recovlm.sim.world import World, down_orientation
from recovlm.tasks.base import ActionEffect, MotionProtocol, MotionTask, Observation
from recovlm.tasks.registry import register_task

BLOCK_HALF = (0.04, 0.0175, 0.015)
YELLOW = (0.95, 0.8, 0.1, 1.0)
FINGERTIP_GAP = 0.05  # fingertips above the block's top face
BLOCK_YAW_DEG = 25.0  # the block's yaw is drawn from -BLOCK_YAW_DEG to +BLOCK_YAW_DEG
START_OFFSET_DEG = (15.0, 35.0)  # the gripper's start yaw relative to the block, either side
FINGERTIP_BELOW_PINCH = 0.022  # the pads reach this far beyond the gripper's pinch point
TOP_CAMERA = CameraSpec("top", pos=(0.50, -0.30, 0.42), lookat=(0.50, 0.0, 0.06), fovy=40.0)
DETECT_LABEL = "yellow block"
_TABLE = ((0.38, 0.64), (-0.06, 0.14))  # what the top camera sees of the table
#: each shares one trait with the block or a key element, never both
DISTRACTORS = (
    Distractor("orange_block", "box", BLOCK_HALF, (0.95, 0.45, 0.08, 1.0),
               "shape of the yellow block", region=_TABLE),
    Distractor("grey_can", "cylinder", (0.012, 0.02), (0.6, 0.6, 0.62, 1.0),
               "neither (clutter)", region=_TABLE),
    Distractor("red_can", "cylinder", (0.008, 0.012), RED, "colour of the red tape",
               region=_TABLE),
    Distractor("yellow_disc", "cylinder", (0.016, 0.003), YELLOW, "colour of the yellow block",
               region=_TABLE),
    Distractor("blue_bar", "box", (0.025, 0.004, 0.002), BLUE, "colour of the blue box",
               region=_TABLE),
)


#: the paper's rotation protocol (both rotation tasks): 5 degrees shrinking by 0.98, 10 steps
ROTATION_PROTOCOL = MotionProtocol(actions=("rotate-left", "rotate-right"), max_steps=10,
                                   step_size=5.0, step_unit="deg",
                                   metric="final_angle_error_deg")
#: a perfect controller ends within half the last step
ROTATION_CEILING = {"final_angle_error_deg": round(0.5 * 5.0 * 0.98**9, 2)}


def angle_between_axes_deg(a: float, b: float) -> float:
    """Smallest angle (degrees, 0..90) between two undirected lines at headings a, b (rad)."""
    d = np.rad2deg(a - b) % 180.0
    return float(min(d, 180.0 - d))


class DetectorBoxTask(MotionTask):
    """A motion task whose target gets a detector's blue box, drawn as an image overlay.

    Subclasses set ``detect_objects`` (label -> body names) and list ``"detector_box"`` in
    ``visual_elements``. The boxes of the last observation are kept in ``last_boxes``.
    """

    detect_objects: dict[str, tuple[str, ...]] = {}

    def __init__(self, key_visual_elements: bool | tuple[str, ...] = True,
                 detector: Detector | str | None = None, variation: str | None = "clean"):
        self.last_boxes: dict[str, list[dict]] = {}
        super().__init__(key_visual_elements, variation=variation)
        self.detector = (detector if detector is not None and not isinstance(detector, str)
                         else make_detector(detector, self.world, self.detect_objects))

    def annotate(self, images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.last_boxes = {}
        if "detector_box" not in self.enabled_elements or not hasattr(self, "detector"):
            return images
        out = {}
        for cam, image in images.items():
            boxes = self.detector.detect(image, list(self.detect_objects), camera=cam)
            self.last_boxes[cam] = [b.to_dict() for b in boxes]
            out[cam] = draw_boxes(image, boxes, thickness=self.element_style.box_thickness,
                                  labels=self.element_style.box_labels)
        return out

    def detector_info(self) -> dict[str, Any]:
        return {"detector": self.detector.name, "detector_is_oracle": self.detector.name == "oracle"}


@register_task
class RotationWrist(DetectorBoxTask):
    id = "rotation-wrist"
    title = "Rotation (wrist)"
    gym_id = "recovlm/RotationWrist-v0"
    protocol = ROTATION_PROTOCOL
    cameras = ("top",)
    # For a rotation, image_dirs give the sign of the change of the tool's image angle
    # (counter-clockwise positive, as seen in the image), first component only.
    effects = {
        "rotate-left": ActionEffect(yaw=1.0, image_dirs={"top": (1.0, 0.0)}),
        "rotate-right": ActionEffect(yaw=-1.0, image_dirs={"top": (-1.0, 0.0)}),
    }
    visual_elements = ("detector_box", "gripper_tape")
    detect_objects = {DETECT_LABEL: ("block",)}
    lower_is_better = {"final_angle_error_deg": True}
    ceiling = ROTATION_CEILING
    distractors = DISTRACTORS
    variable_sizes = ("block",)  # no prompt states the block's size

    def build_world(self) -> World:
        spec = base_scene()
        block = spec.worldbody.add_body(name="block", pos=[0.5, 0.0, BLOCK_HALF[2]], mocap=True)
        add_box(block, "block", BLOCK_HALF, (0, 0, 0), YELLOW)
        add_gripper_tape(spec)
        add_camera(spec, TOP_CAMERA)
        return self.make_world(spec)

    def keepout(self) -> list[tuple[tuple[float, float], float]]:
        return [(tuple(self.scenario["block_xy"]), 0.075)]

    def randomize(self, rng: np.random.Generator) -> dict[str, Any]:
        center = np.array([rng.uniform(0.47, 0.53), rng.uniform(-0.03, 0.03)])
        block_yaw = np.deg2rad(rng.uniform(-BLOCK_YAW_DEG, BLOCK_YAW_DEG))
        offset_deg = rng.uniform(*START_OFFSET_DEG) * rng.choice([-1.0, 1.0])
        w = self.world
        bid = w.model.body("block").id
        mocap = w.model.body_mocapid[bid]
        half_z = BLOCK_HALF[2] * self.variation.scale_of("block", w)  # on the table at any size
        w.data.mocap_pos[mocap] = [center[0], center[1], half_z]
        w.data.mocap_quat[mocap] = [np.cos(block_yaw / 2), 0.0, 0.0, np.sin(block_yaw / 2)]
        z = 2 * half_z + FINGERTIP_GAP + FINGERTIP_BELOW_PINCH
        w.teleport_ee([center[0], center[1], z], down_orientation(block_yaw + np.deg2rad(offset_deg)))
        w.settle()
        return {"block_xy": center.round(4).tolist(), "block_yaw_deg": round(float(np.rad2deg(block_yaw)), 2),
                "start_offset_deg": round(float(offset_deg), 2), **self.detector_info()}

    def block_yaw(self) -> float:
        mat = self.world.body_mat("block")
        return math.atan2(mat[1, 0], mat[0, 0])

    def metrics(self) -> dict[str, float]:
        return {"final_angle_error_deg": angle_between_axes_deg(self.world.ee_yaw(), self.block_yaw())}

    def description(self) -> dict[str, str]:
        return {"tool": "the red tape on the gripper fingers", "target": "the blue box",
                "goal": "the yellow block in the blue box",
                "alignment": "the line through the two red tapes is parallel to the block's long side",
                "detector": self.detector.name}


# ------------------------------------------------- the reference controller's perception

def _line_angle_deg(d: np.ndarray) -> float:
    """Heading (deg) of an image direction (du, dv), y-up, as an undirected line in [0, 180)."""
    return math.degrees(math.atan2(-d[1], d[0])) % 180.0


def _fold(angle_deg: float) -> float:
    """An undirected line angle difference folded to [-90, 90)."""
    return float((angle_deg + 90.0) % 180.0 - 90.0)


def _inside(box: tuple[int, int, int, int] | None, shape) -> np.ndarray:
    keep = np.zeros(shape[:2], dtype=bool)
    if box is None:
        keep[:] = True
    else:
        x0, y0, x1, y1 = box
        keep[y0:y1, x0:x1] = True
    return keep


@features_for("rotation-wrist")
def rotation_features(obs: Observation, memory: dict[str, Any]) -> dict[str, ServoError]:
    """Block's long axis (yellow top face, inside the blue box) minus the tape line's angle.

    Returns a 1-D "image angle" error in degrees (counter-clockwise positive) as the first
    component; the rotation task's image_dirs give each action's sign in that coordinate.
    """
    image = obs.images["top"]
    box = detector_box(image)
    if box is not None:
        memory["box"] = box
    hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2HSV)
    top_face = mask(image, "yellow") & (hsv[..., 2] > 200) & _inside(memory.get("box"), image.shape)
    pts = np.argwhere(top_face)[:, ::-1].astype(np.float32)
    if len(pts) < 30:
        raise PerceptionError("rotation: the yellow block is not visible")
    (_, _), (w, h), ang = cv2.minAreaRect(pts)
    # OpenCV's rect angle is of the side of length w, in image (v-down) coordinates
    long_dir = np.array([np.cos(np.deg2rad(ang)), np.sin(np.deg2rad(ang))])
    if h > w:
        long_dir = np.array([-long_dir[1], long_dir[0]])
    tapes = blobs(image, "red", min_area=4)[:2]
    if len(tapes) < 2:
        raise PerceptionError("rotation: both red tapes on the gripper must be visible")
    tape_dir = tapes[0].center - tapes[1].center
    err = _fold(_line_angle_deg(long_dir) - _line_angle_deg(tape_dir))
    return {"top": ServoError(np.array([err, 0.0]), 1.0)}
