"""The answers a strategy asks for, as pydantic models built per task.

Discrete answers use ``Literal`` of the task's own action names, so the JSON schema sent to
the model lists exactly the valid actions and validation rejects anything else.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, create_model

from recovlm.prompting.axes import Axis

ALIGNED = "aligned"  # the per-axis "no move needed" answer


class ContinuousMove(BaseModel):
    """A move of the tool in the world frame, in metres (the ``original`` strategy)."""

    model_config = ConfigDict(extra="ignore")
    analysis: Optional[str] = Field(None, description="short reasoning before the move")
    dx: float = Field(description="metres along the world x axis")
    dy: float = Field(description="metres along the world y axis")
    dz: float = Field(description="metres along the world z axis")


class ContinuousRotation(BaseModel):
    """A rotation of the gripper about the vertical axis, in degrees."""

    model_config = ConfigDict(extra="ignore")
    analysis: Optional[str] = Field(None, description="short reasoning before the rotation")
    dyaw_deg: float = Field(description="degrees, positive counter-clockwise seen from above")


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_") or "task"


@lru_cache(maxsize=None)
def action_model(task_id: str, actions: tuple[str, ...]) -> type[BaseModel]:
    """``{analysis?: str, action: Literal[*actions, "stop"]}`` for one task."""
    choice = Literal[tuple(actions) + ("stop",)]  # type: ignore[valid-type]
    return create_model(
        f"Action_{_slug(task_id)}", __config__=ConfigDict(extra="ignore"),
        analysis=(Optional[str], Field(None, description="short reasoning before the action")),
        action=(choice, Field(description="the next action; 'stop' when the goal is reached")),
    )


@lru_cache(maxsize=None)
def axis_action_model(axis: Axis) -> type[BaseModel]:
    """1D answer: one of the axis's actions or ``aligned``, and how far off it is."""
    choice = Literal[tuple(axis.actions) + (ALIGNED,)]  # type: ignore[valid-type]
    return create_model(
        f"Axis_{_slug(axis.key)}", __config__=ConfigDict(extra="ignore"),
        analysis=(Optional[str], Field(None, description="short reasoning about this axis")),
        action=(choice, Field(description=f"{' or '.join(axis.actions)}; '{ALIGNED}' when "
                                          "no move is needed along this axis")),
        offset=(Literal["large", "small"],
                Field("small", description="'large' when more than about one step away")),
    )


@lru_cache(maxsize=None)
def axis_move_model(axis: Axis, unit: str) -> type[BaseModel]:
    """1D continuous answer: a signed amount along the axis (positive = ``actions[0]``)."""
    return create_model(
        f"AxisMove_{_slug(axis.key)}", __config__=ConfigDict(extra="ignore"),
        analysis=(Optional[str], Field(None, description="short reasoning about this axis")),
        amount=(float, Field(description=f"{unit}; positive = {axis.actions[0]}"
                                         + (f", negative = {axis.actions[1]}"
                                            if len(axis.actions) > 1 else ""))),
    )


def move_model(step_unit: str) -> type[BaseModel]:
    return ContinuousRotation if step_unit == "deg" else ContinuousMove
