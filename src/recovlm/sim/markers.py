"""Key visual elements that live in the scene: geoms named ``kve_<element>...`` that a task
shows or hides by alpha (see :meth:`recovlm.tasks.base.MotionTask.apply_visual_elements`)."""

from __future__ import annotations

import mujoco

from recovlm.sim.scene import RED, add_box

__all__ = ["add_gripper_tape"]


def add_gripper_tape(spec: mujoco.MjSpec, element: str = "gripper_tape") -> None:
    """Red tape wrapped on both outer fingers (a key visual element for the gripper).

    The tape is a painted, non-colliding box on each inner finger link, so it moves with the
    finger and never changes the physics.
    """
    for side in ("left", "right"):
        finger = spec.body(f"gripper/{side}_inner_finger")
        add_box(finger, f"kve_{element}_{side}", (0.0115, 0.0036, 0.006),
                (0.0, -0.0215, 0.046), RED, collide=False)
