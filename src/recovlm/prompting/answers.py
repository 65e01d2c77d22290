"""The answers a strategy asks for, as pydantic models built per task.

Discrete answers use ``Literal`` of the task's own action names, so the JSON schema sent to
the model lists exactly the valid actions and validation rejects anything else.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Literal, Optional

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


def _analysis_field(with_analysis: bool, about: str) -> dict[str, Any]:
    if not with_analysis:
        return {}
    return {"analysis": (Optional[str], Field(None, description=f"short reasoning {about}"))}


@lru_cache(maxsize=None)
def action_model(task_id: str, actions: tuple[str, ...], with_analysis: bool = True
                 ) -> type[BaseModel]:
    """``{analysis?: str, action: Literal[*actions, "stop"]}`` for one task."""
    choice = Literal[tuple(actions) + ("stop",)]  # type: ignore[valid-type]
    return create_model(
        f"Action_{_slug(task_id)}", __config__=ConfigDict(extra="ignore"),
        **_analysis_field(with_analysis, "before the action"),
        action=(choice, Field(description="the next action; 'stop' when the goal is reached")),
    )


@lru_cache(maxsize=None)
def axis_action_model(axis: Axis, with_analysis: bool = True, with_offset: bool = True
                      ) -> type[BaseModel]:
    """1D answer: one of the axis's actions or ``aligned`` (no move along this axis); with
    ``with_offset``, also how far off it is (for the one-axis-per-step combination)."""
    choice = Literal[tuple(axis.actions) + (ALIGNED,)]  # type: ignore[valid-type]
    fields_: dict[str, Any] = dict(_analysis_field(with_analysis, "about this axis"))
    fields_["action"] = (choice, Field(description=f"{' or '.join(axis.actions)}; "
                                                   f"'{ALIGNED}' when no move is needed along "
                                                   "this axis"))
    if with_offset:
        fields_["offset"] = (Literal["large", "small"],
                             Field("small", description="'large' when more than about one "
                                                        "step away"))
    suffix = "" if with_analysis and with_offset else (
        ("_" + ("analysis" if with_analysis else "") + ("offset" if with_offset else ""))
        if with_analysis or with_offset else "_plain")
    return create_model(f"Axis_{_slug(axis.key)}{suffix}",
                        __config__=ConfigDict(extra="ignore"), **fields_)


@lru_cache(maxsize=None)
def directions_model(task_id: str, axes: tuple[Axis, ...], with_analysis: bool = False
                     ) -> type[BaseModel]:
    """One answer naming a direction (or ``aligned``) for every axis at once: the paper's
    ``relative`` query, "(horizontal movement, vertical movement)"."""
    fields_: dict[str, Any] = dict(_analysis_field(with_analysis, "before the moves"))
    for ax in axes:
        choice = Literal[tuple(ax.actions) + (ALIGNED,)]  # type: ignore[valid-type]
        fields_[ax.key] = (choice, Field(description=f"{' or '.join(ax.actions)}; "
                                                     f"'{ALIGNED}' for no move along {ax.name}"))
    return create_model(f"Directions_{_slug(task_id)}", __config__=ConfigDict(extra="ignore"),
                        **fields_)


@lru_cache(maxsize=None)
def axis_move_model(axis: Axis, unit: str, with_analysis: bool = True) -> type[BaseModel]:
    """1D continuous answer: a signed amount along the axis (positive = ``actions[0]``)."""
    return create_model(
        f"AxisMove_{_slug(axis.key)}", __config__=ConfigDict(extra="ignore"),
        **_analysis_field(with_analysis, "about this axis"),
        amount=(float, Field(description=f"{unit}; positive = {axis.actions[0]}"
                                         + (f", negative = {axis.actions[1]}"
                                            if len(axis.actions) > 1 else ""))),
    )


class PlainMove(BaseModel):
    """A move of the tool in the world frame, in metres, with no reasoning field (the
    paper's ``original`` answer is the amounts alone)."""

    model_config = ConfigDict(extra="ignore")
    dx: float = Field(description="metres along the world x axis")
    dy: float = Field(description="metres along the world y axis")
    dz: float = Field(description="metres along the world z axis")


class PlainRotation(BaseModel):
    """A rotation of the gripper about the vertical axis, in degrees, no reasoning field."""

    model_config = ConfigDict(extra="ignore")
    dyaw_deg: float = Field(description="degrees, positive counter-clockwise seen from above")


def move_model(step_unit: str, with_analysis: bool = True) -> type[BaseModel]:
    if step_unit == "deg":
        return ContinuousRotation if with_analysis else PlainRotation
    return ContinuousMove if with_analysis else PlainMove
