"""A base policy that fails on purpose: the reference controller, with a failure injected at
a seeded step of a seeded share of the episodes, for measuring monitors
(:mod:`recovlm.policies.monitored`).

Until its failure step the policy acts as the reference controller does. From then on it
keeps failing, as a VLA that lost track does, until something else takes over:

- ``drift``: the opposite of what the reference would do (moving away from the goal);
- ``oscillate``: the reference's action and its opposite in turn (no net progress);
- ``stall``: no move at all, never a stop;
- ``mixed``: one of the three, drawn per episode.

Which episodes fail, at which step and how is drawn from the episode's seed alone, so the
same seed gives the same failure anywhere; an episode the reference finishes before its
failure step has none. ``fail_rate`` is the share of episodes drawn to fail (the others
measure false alarms).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from recovlm.policies.base import Decision
from recovlm.policies.factory import POLICIES
from recovlm.policies.reference import ReferencePolicy
from recovlm.tasks.base import MotionTask, Observation
from recovlm.vlm.options import ModelOptions

FAILURES = ("drift", "oscillate", "stall")
#: the failure step is drawn from 1..FIRST_FAILURE_STEP (the reference needs a few more)
FIRST_FAILURE_STEP = 4


def opposites(task: MotionTask) -> dict[str, str]:
    """Each action -> the action whose effect is its negative (``up`` -> ``down``)."""
    out = {}
    for a, ea in task.effects.items():
        for b, eb in task.effects.items():
            if a != b and np.allclose(np.asarray(ea.translation, float),
                                      -np.asarray(eb.translation, float)) and ea.yaw == -eb.yaw:
                out[a] = b
    return out


@dataclass
class ScriptedPolicy:
    id: str = "scripted"
    strategy: str | None = None
    failure: str = "mixed"
    fail_rate: float = 2 / 3
    visual_elements: Any = True
    model_name: Any = None
    reference: ReferencePolicy = field(default_factory=ReferencePolicy)

    def __post_init__(self) -> None:
        if self.failure not in (*FAILURES, "mixed"):
            raise ValueError(f"failure must be one of {', '.join((*FAILURES, 'mixed'))}, "
                             f"got {self.failure!r}")
        if not 0.0 <= self.fail_rate <= 1.0:
            raise ValueError(f"fail_rate must be within [0, 1], got {self.fail_rate}")

    def reset(self, task: MotionTask, seed: int) -> None:
        self.task = task
        self.reference.reset(task, seed)
        rng = np.random.default_rng([int(seed) % 2**32, 0x5C41])
        fails = rng.random() < self.fail_rate
        self.mode = (FAILURES[int(rng.integers(len(FAILURES)))] if self.failure == "mixed"
                     else self.failure)
        self.fail_at: int | None = int(rng.integers(1, FIRST_FAILURE_STEP + 1)) if fails else None
        self.opposite = opposites(task)
        self.last_move: str | None = None
        self.turn = 0

    def act(self, obs: Observation) -> Decision:
        ref = self.reference.act(obs)
        if self.fail_at is None or obs.step + 1 < self.fail_at:
            if ref.action not in (None, "stop"):
                self.last_move = ref.action
            return ref
        wanted = ref.action if ref.action not in (None, "stop") else self.last_move
        wanted = wanted or next(iter(self.opposite))
        info = {"injected": self.mode, "injected_at": self.fail_at}
        if self.mode == "stall":
            return Decision(actions=(), info=info)
        self.turn += 1
        if self.mode == "oscillate" and self.turn % 2 == 0:
            return Decision(action=wanted, info=info)
        return Decision(action=self.opposite.get(wanted, wanted), info=info)


@POLICIES.register("scripted")
def build(task: Any = None, model: ModelOptions | None = None, failure: str = "mixed",
          fail_rate: float = 2 / 3) -> ScriptedPolicy:
    """A reference controller that fails at seeded steps (``failure``: drift | oscillate |
    stall | mixed; ``fail_rate``: the share of episodes that fail). Needs no model."""
    return ScriptedPolicy(failure=failure, fail_rate=float(fail_rate))
