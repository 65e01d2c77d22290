"""Object Grasp (1D, 2D, 3D): bring the gripper to the grasp pose of a water bottle on a shelf.

**Task Description.** A shelf (a fixed, collidable body: three 2 cm boards whose tops are at
0.12, 0.34 and 0.56 m, held by a back panel, open at the front and sides) stands on the table in
front of the robot; the bottom board is raised so that the table is far outside the grasp
tolerance. A water bottle (a cylinder 4 cm across and 12 cm tall with a round cap, 0.155 kg)
stands on one board, its front flush with the board's front edge (its axis 2 cm behind it).
The gripper points horizontally at the shelf (approach axis +x, fingers closing along y), open
(8.6 cm between the pads). The key visual elements are the release's red marker, drawn on
the frame over the fingertips (a filled 31x11 px bar in the side view, centred where the finger
facing the camera carries its tape; a 21x21 px square midway between the fingertips in the top
view: ``DRAWN_MARKER_HALF_PX``), and a blue detector box around the bottle (oracle detector by
default; the outline is drawn 3 px outside the bottle). The ``-tape`` variants put red tape on
the fingertips instead (recovlm's first grasp tasks, bit for bit). The policy moves the gripper
to the **pre-grasp pose**, which is defined in the images, as the prompt states it:

* side view (camera ``side``, from the robot's right; image right is forward, +x): the red bar
  *reaches the blue box*: its right end is in the column just before the box's near (left)
  side; and its centre is level with (on the same image row as) the box's centre;
* top view (camera ``top``, looking down; image right is -y): the red square is on the same
  image column as the box's centre.

With tape, the same with the tape facing the side camera (its front end, its centre as the
camera sees it past the finger) and the midpoint between the two tapes from above.

Each episode solves for this pose in the cameras' projection (and, for the tape, renderings:
:meth:`GraspTask.aligned_pose`), against the oracle's box with nothing in front of the bottle;
measured in the frames by colour, the bar ends in the column before the box and its centre row
is within 1 px of the box's, the square within 1 px of the box's centre column (the tape: its
end meets the box's side to the pixel, its centre within 1 px of the box's centre row and the
tapes' midpoint within 0.3 px of the box's centre column). In the world this puts the
fingertips 3.0 to 3.2 cm in front of the bottle with the drawn marker (the bar reaches 15 px
past the tape's centre; 1.0 to 1.2 cm with the tape), the pinch point within 1 mm of the
bottle's axis sideways and within 0.9 cm of its middle in height (the box's centre is seen
from below the top board and from above the bottom one). After the last step (or
``stop``) the grasp runs in physics: the gripper advances from wherever it is along its
approach axis by the pre-grasp pose's distance to the grasp point (5.5 to 5.7 cm with the
drawn marker, 3.8 to 3.9 cm with the tape; logged as ``advance_m``), closes on the
bottle until both pads touch (a friction grip, no weld), and lifts 0.1 m.

Actions (world frame): ``up`` +z, ``down`` -z, ``forward`` +x (towards the shelf),
``backward`` -x, ``left`` +y, ``right`` -y. 0.04 m per step, shrinking by 0.98; 15 steps. The
pinch point stays within x in [0.40, 0.76] m, y in [-0.25, 0.25] m, z in [0.09, 0.72] m (a
safety box: a move past it is cut at the boundary and the log says so). Its floor keeps the
hand off the table and is 10 cm below the bottom board's pre-grasp pose, its ceiling 10 to 11
cm above the top board's and its front 13.3 cm beyond the pre-grasp depth (11.5 cm with
the tape), so a policy pressing
one action against a wall ends outside the grasp tolerance.

* ``grasp-1d``: up, down; the gripper starts at the right depth and side, at the wrong height;
  the bottle is on the top, middle or bottom board. Camera ``side`` (from the robot's right).
* ``grasp-2d``: up, down, forward, backward; the gripper is also too far back (the bottle is
  aligned sideways). Camera ``side``.
* ``grasp-3d``: all six directions; the bottle is on the top board, the gripper is off on
  all three axes. Cameras ``side`` (decides up/down and forward/backward) and ``top`` (looking
  down; decides left/right).

**Randomizations.** From the episode seed: the board (1D, 2D), the bottle's sideways position
(3D, -6 to 6 cm), and the gripper's start offset from the pre-grasp pose: 1D height 0.06 to
0.30 m; 2D height 0.04 to 0.20 m and 3 to 14 cm too far back; 3D height 0.03 to 0.12 m, 3 to
12 cm back and 3 to 10 cm sideways (1D and 2D redraw a height offset that would start the hand
more than 2 cm outside the range from the bottom bottle's middle to the top one's).

**Success Conditions.** ``success`` (1/0): after the lift the bottle has risen at least 5 cm,
both fingers still touch its body (not only the cap), it was never knocked over, it was not
pushed more than 2 cm (horizontally) from its place before the fingers closed (a gripper
driven through the bottle's place shoves it along the board: that is a collision, not a
grasp; the log says when), and it does not hang more than 45 degrees tilted in the hand.
``knocked_over`` (1/0): the bottle tilted more than 30 degrees at any time (not counting
a bottle held in the hand; the episode log says at which step). ``bottle_displacement_m``: how far the bottle was
pushed before the close (the largest horizontal distance from its start). ``in_hand_tilt_deg``:
the bottle's tilt from upright; after the episode, how it hangs in the hand after the lift (a
diagnostic of the grasp). ``grasp_pose_distance_m``: distance of the pinch point to the
pre-grasp pose, per step (for the best step along the trajectory).

Ceiling: the last step is 3.0 cm; a perfect controller ends within half a final step per axis
it moves of the pre-grasp pose: 1.5 cm in 1D, 2.1 cm in 2D, 2.6 cm in 3D (the
``grasp_pose_distance_m`` ceiling; the reference controller may end farther, since it stops as
soon as no action removes half of the current, larger step). Measured one axis at a time from
the pre-grasp pose on all three boards, the grasp succeeds from -2.5 to +5 cm along the approach
(past +3.5 cm the palm pushes the bottle back, 2 cm at +5 cm; from -3 cm the pads close in
front of the bottle's axis and can tip it over), within +-2 cm sideways (2.3 cm of clearance
between each open pad and the bottle; from 3 cm the pad knocks it over) and from -4 to +4 cm
in height (bottom board -5.5 to +4, middle -5 to +4.5, top -4 to +5), so within half a final
step (1.5 cm) on every axis and the ceiling is success 1.0. With the reference controller the
bottle hangs 0.5 to 11 degrees tilted in the hand (run 0, 10 episodes: 1D at most 3.2, 2D at
most 3.7, 3D at most 10.6).

Notes on the gripper model: its finger linkage is closed with stiff joint equalities in this
scene and the shipped soft coupling tendons are removed. The tendons overpowered the
equalities (whose force scales with the light finger links), so the pads splayed about 15
degrees, touched the bottle only with their tips, 2 cm in front of its axis, and a lifted
bottle pivoted about that edge until its cap rested on the palm (21 to 54 degrees). Now the
pads stay parallel, the grasp point is placed so that the pads close on the bottle's axis
(the linkage sweeps them 1.75 cm forward as they close) level with its middle, 8 mm above its
centre of mass, and the
bottle's contacts have torsional friction (condim 4), so a pinched bottle does not swivel
between the pads. The passive inner-knuckle links, which sit inside the finger gap in the
model's open pose, do not collide with the bottle.
"""

from __future__ import annotations

import hashlib
import math
from abc import abstractmethod
from typing import Any, ClassVar

import mujoco
import numpy as np

from recovlm import numerics
from recovlm.perception.color import blobs, largest_blob
from recovlm.perception.detector import Box, OracleSegmentationDetector
from recovlm.perception.overlay import BOX_PAD_PX
from recovlm.perception.overlay import outline
from recovlm.perception.servo import PerceptionError, ServoError, detector_box, features_for
from recovlm.sim.markers import add_gripper_tape
from recovlm.sim.robot import VISUAL_GROUP as ROBOT_VISUAL_GROUP
from recovlm.sim.scene import BLUE, RED, CameraSpec, add_box, add_camera, base_scene
from recovlm.sim.variation import Distractor
from recovlm.sim.world import World
from recovlm.tasks.base import ActionEffect, MotionProtocol, Observation, StepOutcome
from recovlm.tasks.registry import register_task
from recovlm.tasks.rotation import DetectorBoxTask

BOTTLE_RADIUS = 0.02
BOTTLE_HEIGHT = 0.12
BOTTLE_MASS = 0.15
BOTTLE_TORSION = 0.01  # torsional friction (m) of the bottle's contacts (condim 4)
BOARD_TOPS = (0.12, 0.34, 0.56)
LEVELS = ("bottom", "middle", "top")
BOARD_THICK = 0.02
SHELF_FRONT_X = 0.68
SHELF_BACK_X = 0.83
SHELF_HALF_WIDTH = 0.20
BOTTLE_X = SHELF_FRONT_X + BOTTLE_RADIUS  # the bottle's front is flush with the board's edge
# The 2F-85's parallel linkage sweeps the pads forward as they close: closed on the bottle,
# the pad centres sit this far beyond the eef frame along the approach axis. The grasp point
# (where the eef frame stops) is that far short of the bottle axis, so the pads' centres close
# on the axis, level with the bottle's centre of mass.
PAD_SWEEP = 0.0175
GRASP_Y_SHIFT = 0.0  # the pads close symmetrically about this sideways offset of the pinch point
#: the key visual elements the pre-grasp pose aligns: the tape on each finger, and (in the side
#: view, from the robot's right) the tape on the right finger, the one facing the camera
TAPES = ("kve_gripper_tape_left", "kve_gripper_tape_right")
SIDE_TAPE = "kve_gripper_tape_right"
#: the release's drawn markers, half width and half height in pixels (cv2.rectangle from
#: centre - half to centre + half, filled): gpt_action_grasp_combine*.py
DRAWN_MARKER_HALF_PX = {"side": (15, 5), "top": (10, 10)}
DRAWN_MARKER_RGB = (255, 0, 0)
#: the gripper's key visual element for each kind of marker
GRIPPER_ELEMENT = {"drawn": "gripper_marker", "tape": "gripper_tape"}
LIFT = 0.10
IK_SEED_X = 0.62
APPROACH_MOVES = 5
LIFT_MOVES = 5
MIN_RISE = 0.05
TILT_LIMIT_DEG = 30.0       # knocked over: the bottle tilted past this (not while held)
HAND_TILT_LIMIT_DEG = 45.0  # a lifted bottle hanging tilted past this is not a good grasp
PUSH_LIMIT_M = 0.02         # the bottle pushed further than this (horizontally) before the close
LINKAGE_TIMECONST = 0.005  # s: stiff enough that the pads stay parallel under the grip force
#: the pinch point stays in this box (world frame): its walls are farther from every
#: pre-grasp pose than the grasp tolerance, so neither the table nor a wall can stop a blind
#: "down" (or "up", "forward") policy at the grasp pose; the floor keeps the hand off the table
WORKSPACE = ((0.40, -0.25, 0.09), (0.76, 0.25, 0.72))
# approach axis +x, closing axis +y, so the fingers close across the bottle from the sides
#: solved pre-grasp poses, shared by every grasp task of this process (see GraspTask.randomize)
_PREGRASP_CACHE: dict[tuple, np.ndarray] = {}
_PREGRASP_CACHE_SIZE = 4096
HORIZONTAL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
SIDE_CAMERA = CameraSpec("side", pos=(0.59, -1.0, 0.40), lookat=(0.66, 0.0, 0.40), fovy=45.0)
TOP_CAMERA = CameraSpec("top", pos=(0.64, 0.0, 1.25), lookat=(0.64, 0.0, 0.0), up=(1.0, 0.0, 0.0),
                        fovy=45.0)
DETECT_LABEL = "water bottle"
SHELF_RGBA = (0.55, 0.36, 0.2, 1.0)
BOTTLE_RGBA = (0.82, 0.9, 0.92, 1.0)
CAP_RGBA = (0.95, 0.95, 0.95, 1.0)

# Beside and behind the target bottle (y > 0, 4.5 cm or more further back), on any board: it
# never overlaps the bottle or its box in either view, and nothing can stand
# between a camera and the bottle, the tape or the boards' front edges. Visual only, so no
# distractor can block the hand (they are drawn, not collided with).
_BOARDS = ((SHELF_FRONT_X + 0.085, SHELF_BACK_X - 0.025), (0.11, 0.18))
DISTRACTORS = (
    Distractor("orange_can", "cylinder", (BOTTLE_RADIUS, 0.045), (0.95, 0.45, 0.08, 1.0),
               "shape of the water bottle", region=_BOARDS, z=BOARD_TOPS),
    Distractor("second_bottle", "cylinder", (BOTTLE_RADIUS, BOTTLE_HEIGHT / 2), BOTTLE_RGBA,
               "shape and colour of the water bottle (only the target has the blue box)",
               levels=("hard",), region=_BOARDS, z=BOARD_TOPS),
    Distractor("red_block", "box", (0.012, 0.012, 0.012), RED, "colour of the red tape",
               region=_BOARDS, z=BOARD_TOPS),
    Distractor("blue_can", "cylinder", (0.015, 0.03), BLUE, "colour of the blue box",
               region=_BOARDS, z=BOARD_TOPS),
)

EFFECTS = {
    "up": ActionEffect((0.0, 0.0, 1.0), image_dirs={"side": (0.0, -1.0)}),
    "down": ActionEffect((0.0, 0.0, -1.0), image_dirs={"side": (0.0, 1.0)}),
    "forward": ActionEffect((1.0, 0.0, 0.0), image_dirs={"side": (1.0, 0.0)}),
    "backward": ActionEffect((-1.0, 0.0, 0.0), image_dirs={"side": (-1.0, 0.0)}),
    # the top view's image right is -y
    "left": ActionEffect((0.0, 1.0, 0.0), image_dirs={"top": (-1.0, 0.0)}),
    "right": ActionEffect((0.0, -1.0, 0.0), image_dirs={"top": (1.0, 0.0)}),
}


def bottle_tilt_deg(mat: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, float(mat[2, 2])))))


class GraspTask(DetectorBoxTask):
    """Shared scene, grasp execution and metrics of the three grasp variants."""

    protocol: ClassVar[MotionProtocol]
    #: the gripper's key visual element: ``drawn``, the release's red rectangles drawn on the
    #: frame over the fingertips (the paper protocol: :data:`DRAWN_MARKER_HALF_PX`), or
    #: ``tape``, red tape painted on the fingers (the ``-tape`` variants, recovlm's)
    marker_kind: ClassVar[str] = "drawn"
    visual_elements = ("detector_box", "gripper_marker")
    detect_objects = {DETECT_LABEL: ("bottle",)}
    SQUEEZE = 0.10  # rad past first contact: the grip force of a force-limited gripper
    lower_is_better = {"success": False, "knocked_over": True, "grasp_pose_distance_m": True,
                       "bottle_displacement_m": True, "in_hand_tilt_deg": True}
    workspace = WORKSPACE
    #: what a real driver does after the last step (recovlm.spec.FinishSpec); finish() here
    finish_spec: ClassVar[dict] = {"close_gripper": True, "lift_m": LIFT}
    distractors = DISTRACTORS

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.visual_elements = ("detector_box", GRIPPER_ELEMENT[cls.marker_kind])
        if "protocol" in cls.__dict__:  # the ceiling follows from each variant's step schedule
            cls.ceiling = {"success": 1.0, "knocked_over": 0.0,
                           "grasp_pose_distance_m": pose_distance_ceiling(cls.protocol, cls.effects)}

    def build_world(self) -> World:
        spec = base_scene()
        shelf = spec.worldbody.add_body(name="shelf", pos=[0.0, 0.0, 0.0])
        depth = SHELF_BACK_X - SHELF_FRONT_X
        cx = (SHELF_BACK_X + SHELF_FRONT_X) / 2
        for name, top in zip(LEVELS, BOARD_TOPS):
            add_box(shelf, f"shelf_board_{name}", (depth / 2, SHELF_HALF_WIDTH, BOARD_THICK / 2),
                    (cx, 0.0, top - BOARD_THICK / 2), SHELF_RGBA, friction=[0.8, 0.005, 0.0001])
        top_h = BOARD_TOPS[-1] + 0.2
        add_box(shelf, "shelf_back", (0.01, SHELF_HALF_WIDTH, top_h / 2),
                (SHELF_BACK_X + 0.01, 0.0, top_h / 2), SHELF_RGBA)
        bottle = spec.worldbody.add_body(name="bottle", pos=[BOTTLE_X, 0.0, BOARD_TOPS[0] + BOTTLE_HEIGHT / 2])
        bottle.add_freejoint(name="bottle_free")
        # condim 4: the pads' contact patches resist twisting about the closing axis (a point
        # contact alone would let the bottle pivot between the pads)
        g = bottle.add_geom(name="bottle", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                            size=[BOTTLE_RADIUS, BOTTLE_HEIGHT / 2 - 0.01, 0], pos=[0, 0, -0.01],
                            rgba=list(BOTTLE_RGBA), mass=BOTTLE_MASS,
                            friction=[1.2, BOTTLE_TORSION, 0.0002], condim=4)
        g.group = 2
        cap = bottle.add_geom(name="bottle_cap", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                              size=[0.012, 0.01, 0], pos=[0, 0, BOTTLE_HEIGHT / 2 - 0.01],
                              rgba=list(CAP_RGBA), mass=0.005)
        cap.group = 2
        # The model's passive inner-knuckle links sit inside the finger gap when the hand is
        # open (on the real 2F-85 they run parallel to the outer links, outside the object's
        # path), so they do not collide with the bottle; fingers, pads and palm do.
        for side in ("left", "right"):
            spec.add_exclude(bodyname1="bottle", bodyname2=f"gripper/{side}_inner_knuckle")
        _stiffen_finger_linkage(spec)
        add_gripper_tape(spec)
        add_camera(spec, SIDE_CAMERA)
        add_camera(spec, TOP_CAMERA)
        world = self.make_world(spec)
        if self.marker_kind == "drawn":  # the tape only anchors the drawn marker: unseen
            for name in TAPES:
                world.model.geom_rgba[world.model.geom(name).id, 3] = 0.0
        self._measure_tapes(world)
        return world

    def _measure_tapes(self, world: World) -> None:
        """Where the tapes sit relative to the pinch point with the hand open and horizontal
        (measured once: the tape is painted on the finger, so this is fixed): each tape's
        centre, and the front end of the side camera's tape (the vertical edge of its outer
        face farthest forward, the rightmost point of the red tape in the side view)."""
        world.teleport_ee([IK_SEED_X, 0.0, BOARD_TOPS[1] + BOTTLE_HEIGHT / 2], HORIZONTAL)
        world.settle()
        ee = world.ee_pos()
        self._tape_offset = {name: world.data.geom(name).xpos - ee for name in TAPES}
        g = world.data.geom(SIDE_TAPE)
        mat, half = g.xmat.reshape(3, 3), world.model.geom(SIDE_TAPE).size
        edge = g.xpos.copy()
        for k in range(3):
            along, out = mat[0, k], -mat[1, k]  # forward (+x); towards the side camera (-y)
            for c in (along, out):
                if abs(c) > 0.9:
                    edge += np.sign(c) * half[k] * mat[:, k]
        self._tape_front_offset = edge - ee
        world.reset()

    # --------------------------------------------------------------- alignment
    def bottle_boxes(self) -> dict[str, Box]:
        """The oracle detector's box around the bottle in each camera, with the robot hidden
        (the box the overlay draws when nothing stands in front of the bottle)."""
        if not hasattr(self, "_oracle"):
            self._oracle = OracleSegmentationDetector(self.world, self.detect_objects)
        with self.world.hidden_geom_groups(ROBOT_VISUAL_GROUP):
            return {cam: self._oracle.detect(None, [DETECT_LABEL], camera=cam)[0]
                    for cam in (SIDE_CAMERA.name, TOP_CAMERA.name)}

    def tape_centres_px(self) -> dict[str, dict[str, np.ndarray]]:
        """Per camera and tape: the centroid (u right, v down, in pixel indices) of the pixels
        where the camera sees the tape now (the finger hides part of it), from a segmentation
        rendering, so without the detector's outline; the tape counts even when the key visual
        elements are switched off."""
        w = self.world
        ids = {name: w.model.geom(name).id for name in TAPES}
        alpha = w.model.geom_rgba[list(ids.values()), 3].copy()
        out: dict[str, dict[str, np.ndarray]] = {}
        try:
            w.model.geom_rgba[list(ids.values()), 3] = 1.0
            for cam in (SIDE_CAMERA.name, TOP_CAMERA.name):
                seen = w.render_geom_ids(cam)
                out[cam] = {}
                for name, g in ids.items():
                    rows, cols = np.nonzero(seen == g)
                    if len(rows):
                        out[cam][name] = np.array([cols.mean(), rows.mean()])
        finally:
            w.model.geom_rgba[list(ids.values()), 3] = alpha
        return out

    def _alignment_targets(self, boxes: dict[str, Box]) -> np.ndarray:
        """Pixel indices of the blue outline: in the side view the first column of its left
        side and its centre row; in the top view its centre column."""
        shape = (self.world.height, self.world.width)
        sx0, sy0, _, sy1 = outline(boxes[SIDE_CAMERA.name], shape)
        tx0, _, tx1, _ = outline(boxes[TOP_CAMERA.name], shape)
        return np.array([sx0 - 1, (sy0 + sy1) / 2, (tx0 + tx1) / 2])

    def alignment_error_px(self, boxes: dict[str, Box] | None = None) -> np.ndarray:
        """Pixels by which the key visual elements miss the alignment the prompt states, with
        the hand where it is: side view, the column just past the front (right) end of the
        tape facing the camera minus the first column of the blue outline's left side (0: the
        tape touches the box; positive: it reaches into the outline), and that tape's centre
        row minus the outline's centre row; top view, the column midway between the two tapes
        minus the outline's centre column. The tape's front end is its projection (it is the
        rightmost point of the hand), the centres are measured in segmentation renderings."""
        boxes = self.bottle_boxes() if boxes is None else boxes
        return self._features(self.world.ee_pos()) - self._alignment_targets(boxes)

    def _features(self, pinch) -> np.ndarray:
        """The three alignment features where the hand is now (see :meth:`alignment_error_px`):
        of the drawn markers, or of the tape as the cameras see it."""
        if self.marker_kind == "drawn":
            return self._drawn_features(self._marker_points())
        return self._tape_features(pinch)

    # ----------------------------------------------------- the drawn markers
    def _marker_points(self, pinch=None) -> dict[str, np.ndarray]:
        """Where each drawn marker is centred, in the world: in the side view on the tape
        facing the camera, in the top view midway between the two tapes (the release draws
        its marker on the one pink tape its camera sees); with ``pinch``, where they would be
        with the hand horizontal at that pinch point."""
        if pinch is None:
            at = {t: self.world.data.geom(t).xpos.copy() for t in TAPES}
        else:
            at = {t: np.asarray(pinch, float) + self._tape_offset[t] for t in TAPES}
        return {SIDE_CAMERA.name: at[SIDE_TAPE], TOP_CAMERA.name: np.mean(list(at.values()), axis=0)}

    def _drawn_features(self, points: dict[str, np.ndarray]) -> np.ndarray:
        """Side view: the column just past the drawn bar's right end (its centre's pixel plus
        the half width, plus one: as for the tape, 0 error is the bar ending in the column
        before the outline's first) and its centre row; top view: the square's centre column.
        ``project()`` puts pixel i at [i, i + 1); a marker is centred on the pixel its point
        falls in."""
        w = self.world
        side = w.project(SIDE_CAMERA.name, points[SIDE_CAMERA.name]) - 0.5
        top = w.project(TOP_CAMERA.name, points[TOP_CAMERA.name]) - 0.5
        return np.array([side[0] + DRAWN_MARKER_HALF_PX[SIDE_CAMERA.name][0] + 1, side[1], top[0]])

    def tool_point(self, camera: str) -> np.ndarray:
        """The point each view's red marker is drawn on (the tool, as the prompts name it)."""
        return self._marker_points()[camera]

    def marker_px(self, cam: str) -> tuple[int, int]:
        """The pixel (column, row) the drawn marker of ``cam`` is centred on now."""
        u, v = self.world.project(cam, self._marker_points()[cam])
        return int(math.floor(u)), int(math.floor(v))

    def annotate(self, images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The detector's box, then (as the release does, over everything) a filled red
        rectangle on the gripper in each view: 30x10 px in the side view, 20x20 px in the top."""
        import cv2

        images = super().annotate(images)
        if "gripper_marker" not in self.enabled_elements:
            return images
        out = dict(images)
        for cam, (hw, hh) in DRAWN_MARKER_HALF_PX.items():
            if cam in images:
                u, v = self.marker_px(cam)
                frame = np.ascontiguousarray(images[cam]).copy()
                cv2.rectangle(frame, (u - hw, v - hh), (u + hw, v + hh), DRAWN_MARKER_RGB, -1)
                out[cam] = frame
        return out

    def _tape_features(self, pinch) -> np.ndarray:
        w = self.world
        tapes = self.tape_centres_px()
        front = w.project(SIDE_CAMERA.name, np.asarray(pinch, float) + self._tape_front_offset)[0]
        return np.array([front, tapes[SIDE_CAMERA.name][SIDE_TAPE][1],
                         np.mean([tapes[TOP_CAMERA.name][t][0] for t in TAPES])])

    def aligned_pose(self, guess) -> np.ndarray:
        """The pre-grasp pose: the pinch point where the key visual elements are aligned (see
        :meth:`alignment_error_px`) to a tenth of a pixel, by Newton's method with the hand
        placed at each iterate; the Jacobian is the projection's. The arm is put back where it
        was, so the episode's start does not depend on the solve."""
        w = self.world
        saved = (w.data.qpos.copy(), w.data.qvel.copy(), w.data.ctrl.copy(), w.target_mat.copy())
        try:
            return self._solve_alignment(guess)
        finally:
            w.data.qpos[:], w.data.qvel[:], w.data.ctrl[:] = saved[:3]
            w.target_mat = saved[3]
            mujoco.mj_forward(w.model, w.data)

    def _solve_alignment(self, guess) -> np.ndarray:
        w = self.world
        boxes = self.bottle_boxes()
        target = self._alignment_targets(boxes)

        def projected(q) -> np.ndarray:  # pixel indices of the projected features (approximate)
            if self.marker_kind == "drawn":
                return self._drawn_features(self._marker_points(q))
            front = w.project(SIDE_CAMERA.name, q + self._tape_front_offset)[0]
            row = w.project(SIDE_CAMERA.name, q + self._tape_offset[SIDE_TAPE])[1] - 0.5
            top = np.mean([w.project(TOP_CAMERA.name, q + self._tape_offset[t])[0] for t in TAPES]) - 0.5
            return np.array([front, row, top])  # project(): pixel i spans [i, i + 1)

        p = np.asarray(guess, float).copy()
        jac = np.empty((3, 3))
        for k in range(3):
            dp = np.zeros(3)
            dp[k] = 1e-4
            jac[:, k] = (projected(p + dp) - projected(p - dp)) / 2e-4
        p -= numerics.solve(jac, projected(p) - target)
        w.teleport_ee([IK_SEED_X, p[1], p[2]], HORIZONTAL)  # a seed pose the IK reaches from home
        for _ in range(6):
            w.teleport_ee(p, HORIZONTAL)
            r = self._features(p) - target
            if np.max(np.abs(r)) < 0.1:
                break
            p -= numerics.solve(jac, r)
        return p

    def _solve_inputs(self) -> str:
        """A digest of everything :meth:`aligned_pose` reads besides the board and the bottle's
        place: the variant, the frame size, the model's geometry, looks and cameras (a variation
        or an element style changes them) and the state the solve starts from, so two tasks
        share a solved pose only where they would solve it alike."""
        w, m = self.world, self.world.model
        h = hashlib.blake2b(digest_size=16)
        h.update(f"{type(self).__module__}.{type(self).__qualname__}|{w.width}x{w.height}".encode())
        for a in (m.geom_type, m.geom_group, m.geom_size, m.geom_pos, m.geom_quat, m.geom_rgba,
                  m.geom_bodyid, m.body_pos, m.body_quat, m.cam_pos, m.cam_quat, m.cam_fovy,
                  m.cam_resolution, m.cam_sensorsize, m.cam_intrinsic, w.data.qpos, w.data.qvel,
                  w.data.ctrl, w.target_mat, self._tape_front_offset,
                  *(self._tape_offset[t] for t in TAPES)):
            arr = np.ascontiguousarray(a)
            h.update(str((arr.dtype, arr.shape)).encode())
            h.update(arr.tobytes())
        return h.hexdigest()

    # ------------------------------------------------------------- scenario
    @abstractmethod
    def sample_start(self, rng: np.random.Generator) -> tuple[int, float, np.ndarray]:
        """(board index, bottle y, start offset from the pre-grasp pose): each variant (1D, 2D,
        3D) draws only along the axes it can move."""

    def randomize(self, rng: np.random.Generator) -> dict[str, Any]:
        level, bottle_y, offset = self.sample_start(rng)
        w = self.world
        base = BOARD_TOPS[level]
        self._bottle_start = np.array([BOTTLE_X, bottle_y, base + BOTTLE_HEIGHT / 2])
        w.set_free_body_pose("bottle", self._bottle_start)
        # the grasp point: where the pads close on the bottle's axis, level with its middle
        self._grasp_point = np.array([BOTTLE_X - PAD_SWEEP, bottle_y + GRASP_Y_SHIFT,
                                      base + BOTTLE_HEIGHT / 2])
        # the same scene has the same pre-grasp pose: solve each board and bottle place once
        # per process (for every task built alike: see _solve_inputs)
        key = (level, float(bottle_y), self._solve_inputs())
        if key not in _PREGRASP_CACHE:
            if len(_PREGRASP_CACHE) >= _PREGRASP_CACHE_SIZE:
                _PREGRASP_CACHE.pop(next(iter(_PREGRASP_CACHE)), None)
            _PREGRASP_CACHE[key] = self.aligned_pose(self._grasp_point - [0.03, 0.0, 0.0])
        self._pregrasp = _PREGRASP_CACHE[key].copy()
        # after the episode the hand advances this far along its approach axis
        self._advance = float(self._grasp_point[0] - self._pregrasp[0])
        start = self._pregrasp + offset
        # IK from a seed pose it reaches from home, then to the start (continuation)
        w.teleport_ee([IK_SEED_X, start[1], start[2]], HORIZONTAL)
        for _ in range(4):
            err = w.teleport_ee(start, HORIZONTAL)
            if err < 1e-4:
                break
        w.settle()
        self._bottle_xy0 = w.body_pos("bottle")[:2]
        self._success = 0.0
        self._knocked_at: int | None = None
        self._pushed_at: int | None = None
        self._max_push = 0.0
        self._closed = False
        self._hand_tilt = 0.0
        self._dist_at_finish: float | None = None
        return {"level": LEVELS[level], "bottle_xyz": self._bottle_start.round(4).tolist(),
                "pregrasp_xyz": self._pregrasp.round(4).tolist(),
                "grasp_point_xyz": self._grasp_point.round(4).tolist(),
                "advance_m": round(self._advance, 4),
                "start_offset_m": offset.round(4).tolist(), "start_ik_error_m": round(float(err), 5),
                **self.detector_info()}

    # --------------------------------------------------------------- rollout
    def bottle_knocked(self) -> bool:
        return bottle_tilt_deg(self.world.body_mat("bottle")) > TILT_LIMIT_DEG

    def bottle_displacement(self) -> float:
        """Horizontal distance of the bottle from where it stood at the episode start (m)."""
        return float(numerics.norm(self.world.body_pos("bottle")[:2] - self._bottle_xy0))

    def fingers_on_bottle(self) -> bool:
        """Both fingers touch the bottle's body (a grip on the cap alone does not count)."""
        m, d = self.world.model, self.world.data
        body = m.geom("bottle").id
        sides = set()
        for c in d.contact[: d.ncon]:
            if body not in (c.geom1, c.geom2):
                continue
            name = m.body(m.geom_bodyid[c.geom2 if c.geom1 == body else c.geom1]).name
            sides.update(side for side in ("left", "right") if name.startswith(f"gripper/{side}"))
        return sides == {"left", "right"}

    def after_step(self, outcome: StepOutcome) -> None:
        self._note_bottle(outcome.events, f"step {self.step_index}")

    def _note_bottle(self, events: list[str], when: str) -> None:
        """Log (once each) a bottle knocked over or pushed from its place; track the push."""
        if self._knocked_at is None and self.bottle_knocked():
            self._knocked_at = self.step_index
            events.append(f"bottle knocked over ({when})")
        if self._closed:
            return
        push = self.bottle_displacement()
        self._max_push = max(self._max_push, push)
        if self._pushed_at is None and push > PUSH_LIMIT_M:
            self._pushed_at = self.step_index
            events.append(f"bottle pushed {push * 100:.1f} cm from its place ({when})")

    def finish(self) -> list[str]:
        """Approach, close on the bottle (friction grip), lift; decide success in physics."""
        w = self.world
        events: list[str] = []
        offset = w.ee_pos() - self._pregrasp
        self._dist_at_finish = float(numerics.norm(offset))
        events.append("grasp from " + ", ".join(f"d{a}={v * 100:+.1f} cm" for a, v in zip("xyz", offset))
                      + " of the pre-grasp pose")
        self._note_bottle(events, "before the grasp")
        touched: set[str] = set()
        for _ in range(APPROACH_MOVES):  # a slow approach, as a real arm nears an object
            touched.update(w.move_ee([self._advance / APPROACH_MOVES, 0.0, 0.0]).contacts)
        if touched:
            events.append(f"approach touched {', '.join(sorted(touched))}")
        self._note_bottle(events, "during the approach")
        self._closed = True  # from here on the hand moves the bottle on purpose
        touching = w.close_on("bottle", squeeze=self.SQUEEZE)
        if not touching:
            events.append("grasp: the fingers did not close on the bottle")
        z0 = self._bottle_start[2]
        for _ in range(LIFT_MOVES):  # short moves keep the hand's path straight
            w.move_ee([0.0, 0.0, LIFT / LIFT_MOVES])
        for _ in range(150):  # hold the lifted pose a moment: a slipping bottle falls now
            mujoco.mj_step(w.model, w.data)
        rise = float(w.body_pos("bottle")[2] - z0)
        held = self.fingers_on_bottle()
        self._hand_tilt = bottle_tilt_deg(w.body_mat("bottle"))
        if not held:  # a bottle tilted in the hand is not knocked over; one left lying is
            self._note_bottle(events, "during the grasp")
        pushed = self._pushed_at is not None
        hangs = held and self._hand_tilt > HAND_TILT_LIMIT_DEG
        self._success = float(rise >= MIN_RISE and held and self._knocked_at is None
                              and not pushed and not hangs)
        why = []
        if pushed:
            why.append(f"the bottle was pushed {self._max_push * 100:.1f} cm before the fingers closed")
        if hangs:
            why.append(f"it hangs {self._hand_tilt:.0f} degrees tilted in the hand")
        events.append(f"grasp {'succeeded' if self._success else 'failed'}: bottle rose "
                      f"{rise * 100:.1f} cm, {'held' if held else 'not held'} by both fingers, "
                      f"tilted {self._hand_tilt:.0f} degrees" + "".join(f"; {w_}" for w_ in why))
        return events

    def metrics(self) -> dict[str, float]:
        """``in_hand_tilt_deg`` is the bottle's tilt: after the lift, how it hangs in the hand."""
        w = self.world
        return {"success": self._success, "knocked_over": float(self._knocked_at is not None),
                "grasp_pose_distance_m": float(numerics.norm(w.ee_pos() - self._pregrasp))
                if not self.done else self._final_distance(),
                "bottle_displacement_m": self._max_push if self._closed
                else max(self._max_push, self.bottle_displacement()),
                "in_hand_tilt_deg": self._hand_tilt if self._closed else bottle_tilt_deg(w.body_mat("bottle"))}

    def _final_distance(self) -> float:
        if not hasattr(self, "_dist_at_finish") or self._dist_at_finish is None:
            return float(numerics.norm(self.world.ee_pos() - self._pregrasp))
        return self._dist_at_finish

    def description(self) -> dict[str, str]:
        tool = "the red marker" if self.marker_kind == "drawn" else "the red tape"
        return {"tool": f"{tool} on the gripper", "target": "the blue box",
                "goal": "the water bottle in the blue box", "detector": self.detector.name}


def pose_distance_ceiling(protocol: MotionProtocol, effects: dict[str, ActionEffect]) -> float:
    """What a perfect controller stays within: half the final step on each axis it can move."""
    axes = int(np.count_nonzero(np.max([np.abs(e.translation) for e in effects.values()], axis=0)))
    return round(0.5 * protocol.last_step * axes**0.5, 4)


def _stiffen_finger_linkage(spec: mujoco.MjSpec) -> None:
    """Close each finger's four-bar linkage with joint equalities (pads stay parallel).

    The shipped model couples the passive finger joints only through soft tendons, so the pads
    swivel on contact and a squeezed object squirts out; the real 2F-85's linkage is rigid.
    """
    prefix = "gripper/"
    for tendon in list(spec.tendons):
        if tendon.name.startswith(prefix) and tendon.name.endswith("_12_cpl"):
            spec.delete(tendon)
    for driver, side in (("finger_joint", "left"), ("right_outer_knuckle_joint", "right")):
        for passive, coef in ((f"{side}_inner_knuckle_joint", 1.0), (f"{side}_inner_finger_joint", -1.0)):
            eq = spec.add_equality(name=f"linkage_{passive}", type=mujoco.mjtEq.mjEQ_JOINT,
                                   name1=prefix + passive, name2=prefix + driver,
                                   objtype=mujoco.mjtObj.mjOBJ_JOINT)
            eq.data = np.array([0.0, coef, 0.0, 0.0, 0.0] + [0.0] * 7)
            eq.solref = np.array([LINKAGE_TIMECONST, 1.0])


def _signed(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi) * rng.choice([-1.0, 1.0]))


def _sample_board_and_height_offset(rng: np.random.Generator, lo: float,
                                    hi: float) -> tuple[int, float]:
    """A random board and a signed start height offset of ``lo`` to ``hi`` metres from its
    grasp pose, redrawn (up to 100 times) until the start height lies within 2 cm of the
    range from the bottom board's grasp height to the top board's (1D and 2D share this)."""
    level = int(rng.integers(0, 3))
    grasp_z = BOARD_TOPS[level] + BOTTLE_HEIGHT / 2
    lo_z, hi_z = BOARD_TOPS[0] + BOTTLE_HEIGHT / 2, BOARD_TOPS[-1] + BOTTLE_HEIGHT / 2
    for _ in range(100):
        dz = _signed(rng, lo, hi)
        if lo_z - 0.02 <= grasp_z + dz <= hi_z + 0.02:
            break
    return level, dz


@register_task
class GraspOneD(GraspTask):
    id = "grasp-1d"
    title = "Object Grasp 1D"
    gym_id = "recovlm/Grasp1D-v0"
    protocol = MotionProtocol(actions=("up", "down"), max_steps=15, step_size=0.04,
                              step_unit="m", metric="success")
    cameras = ("side",)
    effects = {a: EFFECTS[a] for a in protocol.actions}

    def sample_start(self, rng):
        level, dz = _sample_board_and_height_offset(rng, 0.06, 0.30)
        return level, 0.0, np.array([0.0, 0.0, dz])


@register_task
class GraspTwoD(GraspTask):
    id = "grasp-2d"
    title = "Object Grasp 2D"
    gym_id = "recovlm/Grasp2D-v0"
    protocol = MotionProtocol(actions=("up", "down", "forward", "backward"), max_steps=15,
                              step_size=0.04, step_unit="m", metric="success")
    cameras = ("side",)
    effects = {a: EFFECTS[a] for a in protocol.actions}

    def sample_start(self, rng):
        level, dz = _sample_board_and_height_offset(rng, 0.04, 0.20)
        return level, 0.0, np.array([-rng.uniform(0.03, 0.14), 0.0, dz])


@register_task
class GraspThreeD(GraspTask):
    id = "grasp-3d"
    title = "Object Grasp 3D"
    gym_id = "recovlm/Grasp3D-v0"
    protocol = MotionProtocol(actions=("up", "down", "left", "right", "forward", "backward"),
                              max_steps=15, step_size=0.04, step_unit="m", metric="success")
    cameras = ("side", "top")
    effects = {a: EFFECTS[a] for a in protocol.actions}

    def sample_start(self, rng):
        bottle_y = float(rng.uniform(-0.06, 0.06))
        offset = np.array([-rng.uniform(0.03, 0.12), _signed(rng, 0.03, 0.10), _signed(rng, 0.03, 0.12)])
        return 2, bottle_y, offset


# recovlm's physical tape in place of the release's drawn markers: the grasp tasks as they
# were before the paper protocol drew them (same frames, same episodes)
@register_task
class GraspOneDTape(GraspOneD):
    id = "grasp-1d-tape"
    title = "Object Grasp 1D (taped gripper)"
    gym_id = "recovlm/Grasp1DTape-v0"
    marker_kind = "tape"


@register_task
class GraspTwoDTape(GraspTwoD):
    id = "grasp-2d-tape"
    title = "Object Grasp 2D (taped gripper)"
    gym_id = "recovlm/Grasp2DTape-v0"
    marker_kind = "tape"


@register_task
class GraspThreeDTape(GraspThreeD):
    id = "grasp-3d-tape"
    title = "Object Grasp 3D (taped gripper)"
    gym_id = "recovlm/Grasp3DTape-v0"
    marker_kind = "tape"


# ------------------------------------------------- the reference controller's perception

# Grasp: a fact the task description states (the bottle's width) gives the image scale; the
# rest is the alignment the prompt names, read off the blue outline and the red tape.
BOTTLE_WIDTH_M = 0.04


def _box_or_fail(image: np.ndarray, task: str, cam: str) -> tuple[int, int, int, int]:
    box = detector_box(image)
    if box is None:
        raise PerceptionError(f"{task}: no blue detector box in the {cam} view")
    return box


def _bottle_px_per_m(box: tuple[int, int, int, int]) -> float:
    """The outline (2 px lines, each covering 3 pixels) runs BOX_PAD_PX outside the bottle."""
    x0, _, x1, _ = box
    return (x1 - x0 - 2 * (BOX_PAD_PX + 1)) / BOTTLE_WIDTH_M


@features_for("grasp-1d", "grasp-2d", "grasp-3d", "grasp-1d-tape", "grasp-2d-tape", "grasp-3d-tape")
def grasp_features(obs: Observation, memory: dict[str, Any]) -> dict[str, ServoError]:
    """The red tape to the blue box, as the prompt states the alignment: in the side view the
    tape's front (right) end touches the box's left side and the tape's centre is level with
    the box's centre; in the top view the midpoint between the two tapes is at the box's centre
    column."""
    out = {}
    side = obs.images["side"]
    x0, y0, x1, y1 = _box_or_fail(side, obs.task_id, "side")
    tape = largest_blob(side, "red", min_area=3)
    if tape is None:
        raise PerceptionError(f"{obs.task_id}: the red tape is not visible in the side view")
    # the blob's bbox ends one column past the tape; the outline's first column is x0
    error = np.array([x0 - tape.bbox[2], (y0 + y1 - 1) / 2 - tape.v])
    out["side"] = ServoError(error, _bottle_px_per_m((x0, y0, x1, y1)))
    if "top" in obs.images:
        top = obs.images["top"]
        x0, y0, x1, y1 = _box_or_fail(top, obs.task_id, "top")
        tapes = blobs(top, "red", min_area=3)[:2]
        if not tapes:
            raise PerceptionError(f"{obs.task_id}: the red tape is not visible in the top view")
        mid = np.mean([t.center for t in tapes], axis=0)
        out["top"] = ServoError(np.array([(x0 + x1 - 1) / 2 - mid[0], 0.0]),
                                _bottle_px_per_m((x0, y0, x1, y1)))
    return out
