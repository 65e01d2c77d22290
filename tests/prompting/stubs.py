"""Task stand-ins with the protocol facts of other motion tasks (no simulator), so the prompt
builder is tested generically: two cameras that decide different axes, and a rotation."""

from __future__ import annotations

import numpy as np

from recovlm.tasks.base import ActionEffect, MotionProtocol, MotionTask, Observation


class _Stub(MotionTask):
    def build_world(self):  # pragma: no cover - never built
        raise NotImplementedError

    def randomize(self, rng):  # pragma: no cover
        return {}

    def metrics(self):  # pragma: no cover
        return {}

    @classmethod
    def make(cls, elements=True):
        task = cls.__new__(cls)
        task.enabled_elements = tuple(cls.visual_elements) if elements else ()
        task.step_index = 0
        return task

    def obs(self) -> Observation:
        images = {c: np.full((48, 64, 3), 40 * (i + 1), np.uint8) for i, c in enumerate(self.cameras)}
        return Observation(images=images, step=0, step_size=self.protocol.step_size,
                           step_unit=self.protocol.step_unit, actions=self.protocol.actions,
                           task_id=self.id, key_visual_elements=self.enabled_elements)


class TwoViewStub(_Stub):
    """Like lego-assembly: the top view decides up/down, the side view left/right."""

    id = "stub-two-view"
    title = "Two-view stub"
    protocol = MotionProtocol(actions=("up", "down", "left", "right"), max_steps=20, step_size=0.002,
                              step_unit="m")
    cameras = ("top", "side")
    effects = {
        "up": ActionEffect((1.0, 0, 0), image_dirs={"top": (0.0, -1.0), "side": (0.1, 0.0)}),
        "down": ActionEffect((-1.0, 0, 0), image_dirs={"top": (0.0, 1.0), "side": (-0.1, 0.0)}),
        "left": ActionEffect((0, 1.0, 0), image_dirs={"side": (-1.0, 0.0)}),
        "right": ActionEffect((0, -1.0, 0), image_dirs={"side": (1.0, 0.0)}),
    }
    visual_elements = ("target_squares",)

    def description(self):
        return {"tool": "the red tape on the gripper", "target": "the red squares"}


class RotationStub(_Stub):
    id = "stub-rotation"
    title = "Rotation stub"
    protocol = MotionProtocol(actions=("rotate-left", "rotate-right"), max_steps=10, step_size=5.0,
                              step_unit="deg")
    cameras = ("front",)
    effects = {"rotate-left": ActionEffect(yaw=1.0), "rotate-right": ActionEffect(yaw=-1.0)}
    visual_elements = ("detector_box",)
