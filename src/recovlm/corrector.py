"""The method as one call, for people who have their own robot loop:
``Corrector(client, strategy, spec).decide(images) -> Decision``.

Give it your camera images; it asks the VLM the strategy's queries (the paper's ``full`` by
default: per axis a reasoning turn and its summary turn), validates the answers and returns a
:class:`~recovlm.policies.base.Decision` (action names, or ``stop``, or a free move for the
``original`` strategy) with every prompt and answer in ``decision.queries``. :meth:`move`
turns it into a relative Cartesian move for your arm with the spec's effects and the step size
of this step (which shrinks by the protocol's factor after every step, as in the paper).

The spec says what the words claim about your images: which key visual elements are in them
(the prompts name them), what each action does in each camera's image, what "aligned" means.
If the words are false of your images, the model is asked the wrong question: see
``docs/real-robot.md``. Runnable example: ``examples/corrector_sim_camera.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from recovlm.policies.base import Decision
from recovlm.robot.base import Move
from recovlm.spec import TaskSpec, load_spec, spec_of
from recovlm.tasks.base import Observation
from recovlm.vlm.base import VLMClient


class Corrector:
    """``client``: a :class:`~recovlm.vlm.base.VLMClient` or a spec such as
    ``"openai:gpt-4o"`` / ``"literal:"``; ``strategy``: ``original`` | ``relative`` |
    ``decomposed`` | ``full`` (or a strategy file); ``spec``: a :class:`TaskSpec`, a YAML
    path, or a task id."""

    def __init__(self, client: "VLMClient | str", strategy: Any = "full",
                 spec: "TaskSpec | str | Path" = "target-reach", *,
                 prompt_dir: str | None = None, params: dict[str, Any] | None = None) -> None:
        from recovlm.policies.vlm_policy import VLMPolicy

        if isinstance(client, str):
            from recovlm.vlm.factory import make_client

            client = make_client(client)
        if not isinstance(spec, TaskSpec):
            text = str(spec)
            if text.endswith((".yaml", ".yml")):
                spec = load_spec(text)
            else:
                from recovlm.tasks.registry import get_task_class

                spec = spec_of(get_task_class(text))
        self.policy = VLMPolicy(client, strategy, spec, prompt_dir=prompt_dir, params=params)
        #: the spec as the prompts see it: the key visual elements this strategy names
        self.spec = spec.with_elements(self.policy.visual_elements)
        self.reset()

    @property
    def key_visual_elements(self) -> tuple[str, ...]:
        """The elements the prompts will name: your images must show these."""
        return self.spec.shown_elements

    def reset(self) -> None:
        """Start a new episode: step 0, the full step size."""
        self.step = 0
        self.policy.reset(self.spec, 0)

    def decide(self, images: dict[str, np.ndarray], step: int | None = None) -> Decision:
        """One decision from one image per camera of the spec (RGB uint8, H x W x 3).
        ``step`` (0-based) sets the step size the prompt states; by default it counts the
        calls since :meth:`reset`."""
        missing = [c for c in self.spec.cameras if c not in images]
        if missing:
            raise ValueError(f"decide() needs an image for cameras {missing} of task "
                             f"{self.spec.id}; got {sorted(images)}")
        for cam in self.spec.cameras:
            img = np.asarray(images[cam])
            if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                raise ValueError(f"image {cam!r}: an RGB uint8 array (H, W, 3), got "
                                 f"{img.dtype} {img.shape}")
        if step is not None:
            if step < 0:
                raise ValueError(f"step must be 0 or more, got {step}")
            self.step = int(step)
        p = self.spec.protocol
        obs = Observation(images={c: np.asarray(images[c]) for c in self.spec.cameras},
                          step=self.step, step_size=p.step_at(self.step),
                          step_unit=p.step_unit, actions=p.actions, task_id=self.spec.id,
                          key_visual_elements=self.spec.shown_elements)
        decision = self.policy.act(obs)
        decision.info.setdefault("step", self.step)
        self.step += 1
        return decision

    def move(self, decision: Decision) -> Move:
        """The relative move (metres, base frame; degrees) a decision stands for at the step
        it was made: what to send your arm (or ``recovlm robot-server``)."""
        step = int(decision.info.get("step", max(self.step - 1, 0)))
        if decision.action == "stop":
            return Move(kind="stop", label="stop")
        if decision.actions is not None or decision.action is not None:
            actions = decision.actions if decision.actions is not None else (decision.action,)
            if not actions:
                return Move(kind="hold", label="hold")
            t, yaw = self.spec.move_for(actions, step)
            return Move(kind="move", translation_m=t, yaw_deg=yaw, label="+".join(actions))
        size = self.spec.protocol.step_at(step)  # a free move, clipped to the step as in runs
        if self.spec.protocol.step_unit == "deg":
            return Move(kind="move", yaw_deg=float(np.clip(decision.yaw_deg or 0.0, -size, size)),
                        label="move")
        t = np.clip(np.asarray(decision.move_m or (0, 0, 0), float), -size, size)
        t = t * self.spec.movable_axes()
        return Move(kind="move", translation_m=tuple(float(v) for v in t), label="move")
