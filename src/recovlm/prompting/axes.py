"""What a task's actions mean, read from the task itself (generic over every MotionTask).

Actions with opposite effects form an *axis* (``up``/``down``), which is what a 1D query of
the decomposed strategies asks about. An axis is decided by the cameras in which its
actions move the tool clearly (``ActionEffect.image_dirs``): in lego-assembly the top view
decides one axis and the side view the other. The same image directions give each action its
meaning in words ("moves the blue cube towards the top of the image").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recovlm.tasks.base import ActionEffect, MotionTask

#: a camera "shows" an axis when the action moves the tool at least this much (unit dirs)
MIN_IMAGE_DIR = 0.5
_WORLD = ("x", "y", "z")


@dataclass(frozen=True)
class Axis:
    name: str  # "up/down"
    actions: tuple[str, ...]  # (positive, negative) or a single unpaired action
    cameras: tuple[str, ...]  # cameras that decide this axis
    translation: tuple[float, float, float]  # world direction of actions[0] (unit)
    yaw: float = 0.0  # yaw sign of actions[0] (rotation)

    @property
    def key(self) -> str:
        return self.name.replace("/", "_")


def _opposite(a: ActionEffect, b: ActionEffect) -> bool:
    ta, tb = np.asarray(a.translation, float), np.asarray(b.translation, float)
    return bool(np.allclose(ta, -tb) and np.isclose(a.yaw, -b.yaw)
                and (np.any(ta != 0) or a.yaw != 0))


def axis_cameras(task: MotionTask, action: str) -> tuple[str, ...]:
    dirs = task.effects[action].image_dirs
    shown = tuple(c for c in task.cameras
                  if c in dirs and float(np.hypot(*dirs[c])) >= MIN_IMAGE_DIR)
    return shown or tuple(task.cameras)


def task_axes(task: MotionTask) -> list[Axis]:
    """The task's actions grouped into opposite pairs, in the order of the protocol."""
    actions = list(task.protocol.actions)
    used: set[str] = set()
    axes: list[Axis] = []
    for a in actions:
        if a in used:
            continue
        partner = next((b for b in actions if b != a and b not in used
                        and _opposite(task.effects[a], task.effects[b])), None)
        group = (a, partner) if partner else (a,)
        used.update(group)
        cams = tuple(dict.fromkeys(c for g in group for c in axis_cameras(task, g)))
        cams = tuple(c for c in task.cameras if c in cams)
        eff = task.effects[a]
        axes.append(Axis("/".join(group), group, cams, tuple(float(v) for v in eff.translation),
                         float(eff.yaw)))
    return axes


def direction_words(du: float, dv: float) -> str:
    """(du, dv) image direction (v down) -> "towards the top" / "towards the lower right"."""
    horiz = "right" if du > 0 else "left"
    vert = "bottom" if dv > 0 else "top"
    if abs(du) >= 0.38 and abs(dv) >= 0.38:
        return f"towards the {'lower' if dv > 0 else 'upper'} {horiz}"
    if abs(du) >= abs(dv):
        return f"towards the {horiz}"
    return f"towards the {vert}"


def action_meaning(task: MotionTask, action: str, camera_labels: dict[str, str],
                   tool: str) -> str:
    """One sentence: what ``action`` does, in the images (and for rotations, in words)."""
    eff = task.effects[action]
    pieces = []
    for cam in axis_cameras(task, action):
        if cam in eff.image_dirs and float(np.hypot(*eff.image_dirs[cam])) >= MIN_IMAGE_DIR:
            if eff.yaw:  # for a rotation the first component is the sign of the image turn
                where = "counter-clockwise" if eff.image_dirs[cam][0] > 0 else "clockwise"
                pieces.append(f"{where} in {camera_labels[cam]}" if len(task.cameras) > 1
                              else f"{where} in the image")
                continue
            where = direction_words(*eff.image_dirs[cam])
            pieces.append(f"{where} in {camera_labels[cam]}" if len(task.cameras) > 1
                          else f"{where} of the image")
    if eff.yaw:
        turn = "counter-clockwise" if eff.yaw > 0 else "clockwise"
        text = f"turns the gripper {turn} as seen from above"
        return text + (f" ({'; '.join(pieces)})" if pieces else "")
    if not pieces:
        return f"moves {tool} along {_world_words(eff.translation)}"
    return f"moves {tool} " + "; ".join(pieces)


def aligned_meaning(task: MotionTask, axis: Axis, spec: "str | dict[str, str] | None",
                    camera_labels: dict[str, str], tool: str, target: str, half: str,
                    half_arc: str = "") -> str:
    """What "aligned" means along ``axis``, in words that hold in that axis's images.

    ``spec`` comes from the task's ``alignment:`` facts: a sentence (``{tool}``,
    ``{target}``, ``{half}`` and, for a turn of the base, ``{half_arc}`` (half a step as the
    arc the gripper swings along) are filled in), or which points are compared
    (``{"tool": "the centre", "target": "the left edge"}``; both default to the centre), and,
    where the goal leaves a gap between them, how far and on which side
    (``{"gap_cm": 1, "side": "left of"}``: the tool stops about 1 cm left of the target).
    A translation axis compares image rows or columns, whichever its actions move the tool
    along in the axis's camera.
    """
    if isinstance(spec, str):
        return " ".join(spec.format(tool=tool, target=target, half=half,
                                    half_arc=half_arc).split())
    spec = spec or {}
    tool_point = spec.get("tool", "the centre")
    target_point = spec.get("target", "the centre")
    if axis.yaw:
        return f"{tool} is aligned with {target}, to within half a step ({half})"
    cam = axis.cameras[0]
    du, dv = task.effects[axis.actions[0]].image_dirs.get(cam, (0.0, 1.0))
    where = f' in the "{cam}" image' if len(task.cameras) > 1 else " in the image"
    relation = "at the same height as" if abs(dv) > abs(du) else "at the same left-right position as"
    if spec.get("gap_cm"):
        relation = f"about {float(spec['gap_cm']):g} cm {spec['side']}"
    return (f"{tool_point} of {tool} is {relation} {target_point} of {target}{where}, "
            f"to within half a step ({half})")


def _world_words(t) -> str:
    i = int(np.argmax(np.abs(t)))
    return f"the world {'+' if t[i] > 0 else '-'}{_WORLD[i]} axis"


def world_axis_meanings(task: MotionTask, camera_labels: dict[str, str],
                        tool: str) -> list[dict[str, str]]:
    """For a continuous move: what +dx, +dy, +dz mean, via the action that moves that way."""
    movable = task.movable_axes()
    out = []
    for i, field in enumerate(("dx", "dy", "dz")):
        if movable[i] == 0:
            out.append({"field": field, "movable": False, "meaning": "cannot move in this task; use 0"})
            continue
        match = next((a for a in task.protocol.actions
                      if np.asarray(task.effects[a].translation)[i] > 0.5), None)
        if match is None:
            meaning = f"positive moves {tool} along the world +{_WORLD[i]} axis"
        else:
            meaning = (f"positive {action_meaning(task, match, camera_labels, tool)} "
                       f"(the '{match}' direction); negative the opposite")
        out.append({"field": field, "movable": True, "meaning": meaning})
    return out
