"""The :class:`Robot` protocol and the typed messages of the robot wire protocol.

A robot, real or simulated, is what the method needs from hardware and nothing more: an image
per camera, a way to apply one decision (a relative Cartesian move of the tool, a turn about
the vertical axis, or stop), a home pose, and a way to let go of it. The policy never talks to
a robot: the episode loop turns the policy's decision (action names) into a :class:`Move` with
the task spec's effects and step size, and the robot applies it. That split keeps the method
(prompts, answers, step protocol) on the client and the safety (workspace box, largest move,
stop) on the robot's side, where a client bug cannot get past it.

The same pydantic models are the JSON bodies of ``recovlm robot-server`` (see
:mod:`recovlm.robot.server`), so the server and the client cannot drift apart.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

Vec3 = tuple[float, float, float]

#: version of the wire protocol; a client refuses a server that speaks another
PROTOCOL_VERSION = 1


class RobotError(RuntimeError):
    """The robot refused or failed a request (the message says why). Ends the run: the
    episode in flight is not logged, so ``--resume`` runs it again."""


class RobotConnectionError(RobotError):
    """The robot server could not be reached, or the connection dropped, after the client's
    retries (a retried step carries the same id, so it never moves twice)."""


class Pose(BaseModel):
    """Tool position (metres, robot base frame) and yaw about the vertical (degrees)."""

    xyz: Vec3
    yaw_deg: float = 0.0


class Move(BaseModel):
    """One decision in robot terms. ``kind``: ``move`` (relative translation and/or turn),
    ``hold`` (a step of the budget with no motion: every axis "aligned"), or ``stop`` (the
    policy ends the episode). ``final`` marks the last step of the budget, after which the
    robot runs the task's finish (the grasp tasks close the gripper and lift)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["move", "hold", "stop"]
    translation_m: Vec3 = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    final: bool = False
    label: str = ""  # the action names, for the robot's own log

    @field_validator("translation_m")
    @classmethod
    def _finite(cls, v: Vec3) -> Vec3:
        if not all(np.isfinite(v)):
            raise ValueError("translation_m must be finite numbers")
        return v

    @field_validator("yaw_deg")
    @classmethod
    def _finite_yaw(cls, v: float) -> float:
        if not np.isfinite(v):
            raise ValueError("yaw_deg must be a finite number")
        return v


class Applied(BaseModel):
    """What a robot did with a :class:`Move`: the motion it achieved (dx, dy, dz in metres,
    dyaw in radians, as the simulator's episode logs have it), what it touched, what it
    noticed, the task metrics where it can measure them (the simulator can; a real arm
    returns none), and whether the episode is over."""

    achieved: list[float] = Field(default_factory=lambda: [0.0] * 4)
    contacts: list[str] = Field(default_factory=list)
    events: list[str] = Field(default_factory=list)
    metrics: dict[str, float] = Field(default_factory=dict)
    done: bool = False


class RobotInfo(BaseModel):
    """What a robot server says about itself (``GET /info``)."""

    protocol: int = PROTOCOL_VERSION
    name: str
    cameras: list[str]
    simulated: bool
    #: key visual elements the robot can show; a simulator switches them per episode, a real
    #: setup has what the operator stuck on (``--elements``)
    visual_elements: list[str] = Field(default_factory=list)
    switchable_elements: bool = False
    task: str | None = None  # the simulated task, if any
    workspace: tuple[Vec3, Vec3] | None = None
    max_translation_m: float
    max_yaw_deg: float
    image_format: Literal["jpeg", "png"] = "jpeg"


class EpisodeStart(BaseModel):
    """``POST /episodes``: start an episode (the simulator re-randomizes from ``seed``; a
    real robot goes home and the operator sets the scene)."""

    model_config = ConfigDict(extra="forbid")

    seed: int = Field(ge=0)
    visual_elements: list[str] | None = None
    #: what to do after the last step (the task spec's ``finish``); the simulator runs its
    #: task's own ``finish()`` and ignores this
    finish: dict[str, Any] | None = None


class EpisodeInfo(BaseModel):
    episode_id: str
    scenario: dict[str, Any] = Field(default_factory=dict)
    metrics: dict[str, float] = Field(default_factory=dict)
    visual_elements: list[str] = Field(default_factory=list)


class StepRequest(BaseModel):
    """``POST /step``. ``step_id`` is chosen by the client once per step and kept across
    retries: the server answers a repeated id from its record instead of moving again.
    ``index`` is the step's place in the episode (0-based), so a step that was lost cannot
    be skipped over silently."""

    model_config = ConfigDict(extra="forbid")

    episode_id: str
    step_id: str = Field(min_length=8, max_length=64)
    index: int = Field(ge=0)
    move: Move


class StepResult(Applied):
    step_id: str
    index: int
    #: the move the robot was asked for and what it made of it after its limits
    commanded: Vec3
    limited: Vec3
    replayed: bool = False  # answered from the record of an earlier request with this id


@runtime_checkable
class Robot(Protocol):
    """A robot behind the server. Calls come one at a time, except :meth:`halt`, which may
    come from another thread while :meth:`apply` runs and must make it return soon."""

    def info(self) -> RobotInfo: ...

    def start_episode(self, seed: int, visual_elements: list[str] | None,
                      finish: dict[str, Any] | None = None) -> EpisodeInfo: ...

    def observe(self) -> dict[str, np.ndarray]:
        """An RGB uint8 image (H, W, 3) per camera name."""
        ...

    def tool_pose(self) -> Pose: ...

    def apply(self, move: Move) -> Applied: ...

    def halt(self) -> None: ...

    def home(self) -> None: ...

    def close(self) -> None: ...
