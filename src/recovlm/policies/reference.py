"""The reference controller: classical visual servoing on the key visual elements.

It needs no model. It reads only the rendered images: colour segmentation finds the tool (the
held cube, the red tape on the gripper) and the target (a red square, a blue detector box) in
each camera; the pixel error is projected on each action's image direction (which the task
publishes, as a prompt would state it), scaled to "steps" with a pixel-per-metre estimate from
an object of known size, and the action that removes the most error wins. When no action would
remove at least half a step, it stops. It is the baseline that lets the whole benchmark run
offline, and a ceiling check for the tasks: if it cannot solve a scene, the scene is wrong.

Each task contributes a *feature function* (registered with :func:`features_for`) that turns
images into pixel errors; the servo logic is shared.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import cv2
import numpy as np

from recovlm.perception.color import blobs, largest_blob, mask
from recovlm.perception.overlay import BOX_PAD_PX
from recovlm.policies.base import Decision
from recovlm.tasks.base import MotionTask, Observation

if TYPE_CHECKING:
    from recovlm.spec import TaskSpec


@dataclass
class ServoError:
    """In one camera: target minus tool in pixels, and pixels per unit of the step (m or deg)."""

    error_px: np.ndarray
    px_per_unit: float


FeatureFn = Callable[[Observation, dict[str, Any]], dict[str, ServoError]]
_FEATURES: dict[str, FeatureFn] = {}


def features_for(task_id: str) -> Callable[[FeatureFn], FeatureFn]:
    def register(fn: FeatureFn) -> FeatureFn:
        _FEATURES[task_id] = fn
        return fn

    return register


def has_features(name: str) -> bool:
    """Whether a reference perception is registered under ``name`` (a task id)."""
    return name in _FEATURES


class PerceptionError(RuntimeError):
    """A key visual element the reference controller needs is not in the image."""


@dataclass
class ReferencePolicy:
    id: str = "reference"
    strategy: str | None = None
    visual_elements: ClassVar[bool] = True  # it reads the key visual elements: all shown
    model_name: ClassVar[None] = None
    stop_threshold: float = 0.5  # in steps: stop when no action removes half a step of error
    memory: dict[str, Any] = field(default_factory=dict)

    def reset(self, task: "MotionTask | TaskSpec", seed: int) -> None:
        """``task``: a simulated task or a :class:`~recovlm.spec.TaskSpec` (its
        ``perception`` names the feature function: a YAML task over a simulated scene, or a
        real setup that looks like one, reuses that scene's perception)."""
        from recovlm.spec import as_spec

        spec = as_spec(task)
        name = spec.perception or spec.id
        if name not in _FEATURES:
            raise ValueError(f"the reference controller has no features for task {spec.id!r}"
                             + ("" if spec.perception else
                                f"; a task spec may name one as perception: "
                                f"{', '.join(sorted(_FEATURES))}"))
        self.task = spec
        self.features = _FEATURES[name]
        self.memory = {}

    def act(self, obs: Observation) -> Decision:
        errors = self.features(obs, self.memory)
        scores: dict[str, float] = {}
        for action in obs.actions:
            effect = self.task.effects[action]
            score = 0.0
            for cam, direction in effect.image_dirs.items():
                if cam in errors:
                    e = errors[cam]
                    score += float(np.dot(e.error_px, direction)) / (obs.step_size * e.px_per_unit)
            scores[action] = score
        best = max(scores, key=scores.get)
        info = {"scores_in_steps": {k: round(v, 3) for k, v in scores.items()},
                "errors_px": {c: e.error_px.round(1).tolist() for c, e in errors.items()}}
        if scores[best] < self.stop_threshold:
            return Decision(action="stop", info=info)
        return Decision(action=best, info=info)


# --------------------------------------------------------------------------- task features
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


def _line_angle_deg(d: np.ndarray) -> float:
    """Heading (deg) of an image direction (du, dv), y-up, as an undirected line in [0, 180)."""
    return float(np.rad2deg(np.arctan2(-d[1], d[0])) % 180.0)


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


def _detector_box(image: np.ndarray, min_area: int = 60) -> tuple[int, int, int, int] | None:
    """The blue detector box drawn on the image (the largest blue outline), if any."""
    box = largest_blob(image, "blue", min_area=min_area)
    return None if box is None else box.bbox


@features_for("rotation")
def rotation_features(obs: Observation, memory: dict[str, Any]) -> dict[str, ServoError]:
    """Block's long axis (yellow top face, inside the blue box) minus the tape line's angle.

    Returns a 1-D "image angle" error in degrees (counter-clockwise positive) as the first
    component; the rotation task's image_dirs give each action's sign in that coordinate.
    """
    image = obs.images["top"]
    box = _detector_box(image)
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


# Grasp: a fact the task description states (the bottle's width) gives the image scale; the
# rest is the alignment the prompt names, read off the blue outline and the red tape.
BOTTLE_WIDTH_M = 0.04


def _box_or_fail(image: np.ndarray, task: str, cam: str) -> tuple[int, int, int, int]:
    box = _detector_box(image)
    if box is None:
        raise PerceptionError(f"{task}: no blue detector box in the {cam} view")
    return box


def _bottle_px_per_m(box: tuple[int, int, int, int]) -> float:
    """The outline (2 px lines, each covering 3 pixels) runs BOX_PAD_PX outside the bottle."""
    x0, _, x1, _ = box
    return (x1 - x0 - 2 * (BOX_PAD_PX + 1)) / BOTTLE_WIDTH_M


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


for _tid in ("grasp-1d", "grasp-2d", "grasp-3d"):
    features_for(_tid)(grasp_features)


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
