"""OpenVLA as the paper's VLA baseline, on every motion task.

Each step sends the task's main camera image (``task.cameras[0]``) and a natural-language
instruction ("move the blue cube to the green goal area"; a task can set
``openvla_instruction`` in its ``prompts/motion/<task>/task.yaml``) to an OpenVLA server
(:class:`~recovlm.policies.openvla_client.OpenVLAClient`), and maps the answer
``[dx, dy, dz, droll, dpitch, dyaw, gripper]`` into the task:

- **frame**: OpenVLA's deltas are in the robot base frame of its training data (x forward,
  y left, z up; BridgeData V2 / Open X-Embodiment convention). Our world frame has the same
  axes (the arm's base at the origin facing +x), so the translation is used as is:
  ``move = scale * R @ [dx, dy, dz]`` with ``R = I`` (pass ``rotation=`` for another rig).
- **scale**: ``scale`` (default 1.0: metres stay metres; no tuning in the baseline's favour).
- **clipping**: each axis is clipped to the current step size and axes the task cannot move
  are zeroed (both by :meth:`MotionTask.move_continuous`, so OpenVLA gets exactly the budget of
  a discrete policy); rotation tasks use ``dyaw`` (radians -> degrees, clipped likewise).
- ``droll``, ``dpitch`` and ``gripper`` are logged, not applied (the tasks keep the gripper
  pointing down and its opening fixed).

OpenVLA never says stop: episodes run all their steps. It sees the original scene (only the
task's ``scene_elements``), not the key visual elements of the prompt optimizations.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from recovlm import numerics
from recovlm.policies.base import Decision
from recovlm.policies.factory import POLICIES
from recovlm.vlm.options import ModelOptions
from recovlm.prompting.builder import PromptBuilder, visual_elements_for
from recovlm.prompting.strategy import PRESETS
from recovlm.tasks.base import MotionTask, Observation


def instruction_for(task: MotionTask) -> str:
    from recovlm.spec import as_spec

    facts = as_spec(task).prompt_facts()  # a simulated task's task.yaml, or a spec's facts
    if facts.get("openvla_instruction"):
        return str(facts["openvla_instruction"])
    b = PromptBuilder(task, PRESETS["original"])
    if task.protocol.step_unit == "deg":
        return f"rotate the gripper to align it with {b.target}"
    return f"move {b.tool} to {b.target}"


def map_delta_action(action: np.ndarray, obs: Observation, task: MotionTask, scale: float,
                     rotation: np.ndarray) -> dict[str, Any]:
    """An end-effector delta ``[dx, dy, dz, droll, dpitch, dyaw, ...]`` (metres, radians; the
    robot base frame) -> this task's move: ``scale * rotation @ [dx, dy, dz]`` clipped to the
    step size on the axes the task moves, or for a rotation task ``dyaw`` in degrees, clipped
    likewise (the VLA policies, OpenVLA's and openpi's, share it)."""
    a = np.asarray(action, float)
    size = obs.step_size
    if obs.step_unit == "deg":
        yaw = float(np.clip(np.rad2deg(a[5] if a.size > 5 else 0.0) * scale, -size, size))
        return {"yaw_deg": yaw}
    move = scale * numerics.matmul(rotation, a[:3])
    move = np.clip(move, -size, size) * task.movable_axes()
    return {"move_m": tuple(float(v) for v in move)}


class OpenVLAPolicy:
    id = "openvla"
    strategy = None

    def __init__(self, client: Any, task: "MotionTask | type[MotionTask] | str | None" = None, *,
                 scale: float = 1.0, rotation: Any = None) -> None:
        self.client = client
        self.scale = float(scale)
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, float)
        if self.rotation.shape != (3, 3):
            raise ValueError("rotation must be a 3x3 matrix")
        self.model_name = f"openvla:{getattr(client, 'url', '')}"
        self.visual_elements = visual_elements_for(PRESETS["original"], task)
        if isinstance(task, MotionTask):
            task.set_visual_elements(self.visual_elements)

    def reset(self, task: MotionTask, seed: int) -> None:
        self.task = task
        self.camera = task.cameras[0]
        self.instruction = instruction_for(task)

    def map_action(self, action: np.ndarray, obs: Observation) -> dict[str, Any]:
        """The 7-vector -> this task's move (before the task's clipping), documented above."""
        return map_delta_action(action, obs, self.task, self.scale, self.rotation)

    def act(self, obs: Observation) -> Decision:
        image = obs.images[self.camera]
        raw = self.client.act(image, self.instruction)
        mapped = self.map_action(raw, obs)
        query = {"name": "openvla", "kind": "vla", "instruction": self.instruction,
                 "images": [{"camera": self.camera, "frame": f"step{obs.step:02d}_{self.camera}.jpg"}],
                 "unnorm_key": getattr(self.client, "unnorm_key", None),
                 "raw_action": [float(v) for v in raw], **mapped, "scale": self.scale,
                 "latency_s": round(float(getattr(self.client, "last_latency_s", 0.0)), 6),
                 "request_bytes": int(getattr(self.client, "last_request_bytes", 0)),
                 "parse_failure": False}
        return Decision(**mapped, queries=[query], info={"gripper": float(raw[6])})


@POLICIES.register("openvla")
def build(task: Any = None, model: ModelOptions | None = None,
          openvla_url: str | None = None, unnorm_key: str | None = None,
          scale: float = 1.0, client: Any = None) -> OpenVLAPolicy:
    """``model``: only its timeout and retry budget apply (the server is ``openvla_url``)."""
    if client is None:
        from recovlm.policies.openvla_client import DEFAULT_UNNORM_KEY, OpenVLAClient

        model = model or ModelOptions()
        extra: dict[str, Any] = {}
        if model.timeout is not None:
            extra["timeout"] = float(model.timeout)
        if model.retry_budget is not None:
            extra["retry"] = model.retry_policy()
        client = OpenVLAClient(openvla_url or "http://127.0.0.1:8000",
                               unnorm_key=unnorm_key or DEFAULT_UNNORM_KEY, **extra)
    return OpenVLAPolicy(client, task, scale=scale)
