"""The reference controller: classical visual servoing on the key visual elements.

It needs no model. It reads only the rendered images: colour segmentation finds the tool (the
held cube, the red tape on the gripper) and the target (a red square, a blue detector box) in
each camera; the pixel error is projected on each action's image direction (which the task
publishes, as a prompt would state it), scaled to "steps" with a pixel-per-metre estimate from
an object of known size, and the action that removes the most error wins. When no action would
remove at least half a step, it stops. It is the baseline that lets the whole benchmark run
offline, and a ceiling check for the tasks: if it cannot solve a scene, the scene is wrong.

Each task contributes a *feature function* that turns images into pixel errors; it sits with
its task in ``recovlm.tasks`` and registers itself in
:data:`recovlm.perception.servo.FEATURES`. The servo logic here is shared.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar


from recovlm import numerics
from recovlm.perception.servo import FEATURES, PerceptionError, ServoError, has_features
from recovlm.policies.base import Decision
from recovlm.policies.factory import POLICIES
from recovlm.vlm.options import ModelOptions
from recovlm.tasks.base import MotionTask, Observation

__all__ = ["ReferencePolicy", "PerceptionError", "ServoError", "has_features"]

if TYPE_CHECKING:
    from recovlm.spec import TaskSpec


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
        if name not in FEATURES:
            raise ValueError(f"the reference controller has no features for task {spec.id!r}"
                             + ("" if spec.perception else
                                f"; a task spec may name one as perception: "
                                f"{', '.join(sorted(FEATURES))}"))
        self.task = spec
        self.features = FEATURES.get(name)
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
                    score += numerics.dot(e.error_px, direction) / (obs.step_size * e.px_per_unit)
            scores[action] = score
        best = max(scores, key=scores.get)
        info = {"scores_in_steps": {k: round(v, 3) for k, v in scores.items()},
                "errors_px": {c: e.error_px.round(1).tolist() for c, e in errors.items()}}
        if scores[best] < self.stop_threshold:
            return Decision(action="stop", info=info)
        return Decision(action=best, info=info)


# --------------------------------------------------------------------------- task features


@POLICIES.register("reference")
def build(strategy: Any = None, task: Any = None, model: ModelOptions | None = None
          ) -> ReferencePolicy:
    """The scripted controller: it reads the task's state, so it needs no model (``task``
    and ``model`` are accepted, as every policy is given them, and not read)."""
    if strategy:
        raise ValueError("--strategy chooses how a VLM is prompted; the reference controller "
                         "uses no prompts (use --policy vlm)")
    return ReferencePolicy()
