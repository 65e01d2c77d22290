"""The interface between a policy and the episode loop.

A policy returns a :class:`Decision`: a discrete action of the task (or ``stop``, which ends
the episode), several discrete actions made together in one step (``actions``, the paper's
"combined action" of one answer per axis; an empty tuple is a step with no move), or a free
continuous move for policies that do not use the discrete action set (the ``original`` prompt
strategy and OpenVLA). Whatever it asked a model goes into ``queries`` so the episode log shows
every prompt and answer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from recovlm.tasks.base import MotionTask, Observation


@dataclass
class Decision:
    action: str | None = None  # one of the task's actions, or "stop"
    actions: tuple[str, ...] | None = None  # actions made together in one step; () = no move
    move_m: tuple[float, float, float] | None = None  # continuous translation, world frame
    yaw_deg: float | None = None  # continuous rotation (rotation task)
    queries: list[dict[str, Any]] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if (self.action is None and self.actions is None and self.move_m is None
                and self.yaw_deg is None):
            raise ValueError("a Decision needs an action or a continuous move")


class Policy(Protocol):
    """What the episode loop and its callers use of a policy: ``visual_elements`` is what the
    task must show (``key_visual_elements=`` of the task built for it: True for all of them),
    ``model_name`` the model it asks (None for a policy that asks none)."""

    id: str
    strategy: str | None
    visual_elements: bool | tuple[str, ...]
    model_name: str | None

    def reset(self, task: MotionTask, seed: int) -> None: ...

    def act(self, obs: Observation) -> Decision: ...
