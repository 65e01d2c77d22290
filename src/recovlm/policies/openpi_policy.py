"""A VLA served over openpi's protocol (pi0, pi0-FAST, pi0.5) as a policy on every motion task.

Each request sends the observation in the layout of openpi's LIBERO example, the one its
pi0 and pi0.5 checkpoints are served with (``examples/libero/main.py``):

- ``observation/image``: the task's main camera (``task.cameras[0]``), and
  ``observation/wrist_image``: its second camera (the main one again on a one-camera task),
  each resized with padding to 224 x 224, uint8 (by ``openpi_client.image_tools``);
- ``observation/state``: float32 ``[x, y, z, ax, ay, az, g1, g2]``, the gripper's position
  in the robot base frame (metres), its orientation as an axis-angle vector, and the two
  finger openings (zero: the tasks keep the gripper's opening fixed);
- ``prompt``: the task's instruction, the same words OpenVLA gets
  (:func:`~recovlm.policies.openvla_policy.instruction_for`).

The reply's ``actions`` is an action chunk (horizon x dim, LIBERO: end-effector deltas
``[dx, dy, dz, droll, dpitch, dyaw, gripper]``). The first ``replan_steps`` rows are executed,
one per task step, then the policy is asked again (openpi's LIBERO client replans every 5).
Each row becomes the task's move as OpenVLA's does
(:func:`~recovlm.policies.openvla_policy.map_delta_action`: the step size and the task's axes
bound it, so the VLA gets exactly the budget of a discrete policy). It never says stop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from recovlm.policies.base import Decision
from recovlm.policies.factory import POLICIES
from recovlm.policies.openvla_policy import instruction_for, map_delta_action
from recovlm.prompting.builder import visual_elements_for
from recovlm.prompting.strategy import PRESETS
from recovlm.tasks.base import MotionTask, Observation
from recovlm.vlm.options import ModelOptions

IMAGE_SIZE = 224  # pixels, square: what openpi's LIBERO example sends
REPLAN_STEPS = 5


def gripper_state(task: MotionTask) -> np.ndarray:
    """``[x, y, z, ax, ay, az, 0, 0]`` of the task's gripper (see the module docstring)."""
    import mujoco

    world = task.world
    quat, axis_angle = np.zeros(4), np.zeros(3)
    mujoco.mju_mat2Quat(quat, world.ee_mat().reshape(-1))
    mujoco.mju_quat2Vel(axis_angle, quat, 1.0)  # MuJoCo's: the same on every CPU
    return np.concatenate([world.ee_pos(), axis_angle, np.zeros(2)]).astype(np.float32)


class OpenPIPolicy:
    id = "openpi"
    strategy = None

    def __init__(self, client: Any, task: "MotionTask | type[MotionTask] | str | None" = None,
                 *, scale: float = 1.0, replan_steps: int = REPLAN_STEPS) -> None:
        if replan_steps < 1:
            raise ValueError(f"replan_steps must be at least 1, got {replan_steps}")
        self.client = client
        self.scale, self.replan_steps = float(scale), int(replan_steps)
        self.model_name = f"openpi:{getattr(client, 'url', '')}"
        self.visual_elements = visual_elements_for(PRESETS["original"], task)
        if isinstance(task, MotionTask):
            task.set_visual_elements(self.visual_elements)
        self._chunk: list[np.ndarray] = []

    def reset(self, task: MotionTask, seed: int) -> None:
        self.task = task
        self.cameras = (task.cameras[0], task.cameras[1] if len(task.cameras) > 1
                        else task.cameras[0])
        self.instruction = instruction_for(task)
        self._chunk = []

    def observation(self, obs: Observation) -> dict[str, Any]:
        """What the server is sent for this step (see the module docstring)."""
        from openpi_client.image_tools import resize_with_pad  # openpi's own, as its clients

        main, wrist = self.cameras
        return {"observation/image": resize_with_pad(obs.images[main], IMAGE_SIZE, IMAGE_SIZE),
                "observation/wrist_image": resize_with_pad(obs.images[wrist], IMAGE_SIZE,
                                                           IMAGE_SIZE),
                "observation/state": gripper_state(self.task), "prompt": self.instruction}

    def act(self, obs: Observation) -> Decision:
        query: dict[str, Any] | None = None
        if not self._chunk:
            reply = self.client.infer(self.observation(obs))
            actions = reply["actions"]
            self._chunk = list(actions[:self.replan_steps])
            query = {"name": "openpi", "kind": "vla", "instruction": self.instruction,
                     "images": [{"camera": c, "frame": f"step{obs.step:02d}_{c}.jpg"}
                                for c in dict.fromkeys(self.cameras)],
                     "chunk": [[float(v) for v in row] for row in actions],
                     "executed_rows": len(self._chunk),
                     "latency_s": round(float(getattr(self.client, "last_latency_s", 0.0)), 6),
                     "request_bytes": int(getattr(self.client, "last_request_bytes", 0)),
                     "parse_failure": False}
        row = self._chunk.pop(0)
        mapped = map_delta_action(row, obs, self.task, self.scale, np.eye(3))
        if query is not None:
            query.update(mapped)
        return Decision(**mapped, queries=[query] if query else [],
                        info={"raw_action": [float(v) for v in row]})


@POLICIES.register("openpi")
def build(task: Any = None, model: ModelOptions | None = None, openpi_url: str | None = None,
          scale: float = 1.0, replan_steps: int = REPLAN_STEPS, client: Any = None
          ) -> OpenPIPolicy:
    """``model``: only its timeout applies (the server is ``openpi_url``)."""
    if client is None:
        from recovlm.policies.openpi_client import OpenPIClient

        model = model or ModelOptions()
        extra = {"timeout": float(model.timeout)} if model.timeout is not None else {}
        client = OpenPIClient(openpi_url or "ws://127.0.0.1:8000", **extra)
    return OpenPIPolicy(client, task, scale=scale, replan_steps=replan_steps)
