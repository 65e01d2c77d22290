"""A task as the method sees it, without a simulator: :class:`TaskSpec`.

The prompt builder, the VLM policy and the reference controller need to know what a task's
actions do in each camera's image, which cameras decide which axis, the step protocol, the
key visual elements and the prompt facts (names of things, what "aligned" means, true sizes).
None of that needs MuJoCo. Every simulated task yields one (:func:`spec_of`); a person with a
real arm writes one YAML file (:func:`load_spec`) and runs the same method against
``recovlm robot-server``.

A spec duck-types the parts of :class:`~recovlm.tasks.base.MotionTask` those consumers read
(``id``, ``title``, ``cameras``, ``protocol``, ``effects``, ``enabled_elements``,
``description()``, ``movable_axes()``), so one prompt builder serves both.

A YAML spec (see ``docs/real-robot.md``)::

    id: my-push
    title: Push the cube to the goal
    cameras: [top]
    protocol: {actions: [up, down, forward, backward], max_steps: 20, step_size: 0.04,
               step_unit: m, metric: coverage}
    effects:
      up: {translation: [0, 1, 0], image_dirs: {top: [0, -1]}}
      ...
    visual_elements: [goal_area, target_marker]
    scene_elements: [goal_area]
    facts: {names: {tool: the blue cube, target: the green goal area}, ...}
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from recovlm import plainyaml

if TYPE_CHECKING:
    from recovlm.tasks.base import MotionTask

Vec3 = tuple[float, float, float]


class SpecError(ValueError):
    """A task spec that cannot work: one line saying which field and why."""


class ProtocolSpec(BaseModel):
    """The step protocol: actions, step limit, step size and its shrink factor (the paper's
    0.98 by default)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    actions: tuple[str, ...]
    max_steps: int = Field(gt=0)
    step_size: float = Field(gt=0)
    step_unit: Literal["m", "deg"]
    shrink: float = Field(0.98, gt=0, le=1)
    metric: str = ""

    def step_at(self, index: int) -> float:
        """Step size for the ``index``-th step (0-based): it shrinks after every step."""
        return self.step_size * self.shrink**index

    @property
    def last_step(self) -> float:
        return self.step_at(self.max_steps - 1)


class EffectSpec(BaseModel):
    """What an action does: a unit move of the tool in the robot's base frame (or a yaw sign),
    and the unit pixel direction (du, dv; v grows downward) it moves the tool in each camera.
    The image directions are what the prompt's words ("towards the top of the image") and the
    reference controller are made from, so they must be true of the user's cameras."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    translation: Vec3 = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    image_dirs: dict[str, tuple[float, float]] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _moves(self) -> "EffectSpec":
        if not any(self.translation) and not self.yaw:
            raise ValueError("an action must move (translation) or turn (yaw)")
        return self


class PromptFacts(BaseModel):
    """The words a prompt may say about the task (the same keys as ``task.yaml`` under
    ``recovlm/prompts/motion/``). Unknown keys are kept, so templates a user adds can read
    their own facts."""

    model_config = ConfigDict(extra="allow")

    context: str | None = None
    names: dict[str, str] = Field(default_factory=dict)
    names_with_elements: dict[str, str] = Field(default_factory=dict)
    elements: dict[str, str] = Field(default_factory=dict)
    cameras: dict[str, str] = Field(default_factory=dict)
    sizes: list[str] = Field(default_factory=list)
    sizes_with_elements: list[str] = Field(default_factory=list)
    #: what the unmarked things look like, said only when the key visual elements are hidden
    looks: list[str] = Field(default_factory=list)
    alignment: dict[str, Any] = Field(default_factory=dict)
    alignment_with_elements: dict[str, Any] = Field(default_factory=dict)
    wording: dict[str, str] = Field(default_factory=dict)
    judge: str | None = None


class FinishSpec(BaseModel):
    """What the robot does once after the last step (the grasp tasks close the gripper and
    lift); the simulator runs its own ``finish()``, a real driver these."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    close_gripper: bool = False
    lift_m: float = Field(0.0, ge=0, le=0.3)


class TaskSpec(BaseModel):
    """Everything the method needs to know about a task; see the module docstring."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    id: str = Field(min_length=1)
    title: str = ""
    cameras: tuple[str, ...] = Field(min_length=1)
    protocol: ProtocolSpec
    effects: dict[str, EffectSpec]
    visual_elements: tuple[str, ...] = ()
    scene_elements: tuple[str, ...] = ()
    #: the elements shown now (for a simulated task: what it was built with)
    enabled_elements: tuple[str, ...] | None = None
    facts: PromptFacts = Field(default_factory=PromptFacts)
    #: names of things when no task.yaml names them (MotionTask.description())
    names: dict[str, str] = Field(default_factory=dict)
    #: a registered reference perception (``recovlm.policies.reference``) that reads this
    #: task's images: the reference policy, and metrics from images on a real robot
    perception: str | None = None
    #: metric name -> True where lower is better (for the best step)
    lower_is_better: dict[str, bool] = Field(default_factory=dict)
    ceiling: dict[str, float] = Field(default_factory=dict)
    #: (min xyz, max xyz) the tool may not leave; the robot server enforces its own box too
    workspace: tuple[Vec3, Vec3] | None = None
    finish: FinishSpec = Field(default_factory=FinishSpec)

    @field_validator("id")
    @classmethod
    def _id_chars(cls, v: str) -> str:
        if "/" in v or v.strip() != v:
            raise ValueError(f"a task id has no slashes or surrounding spaces, got {v!r}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> "TaskSpec":
        missing = [a for a in self.protocol.actions if a not in self.effects]
        if missing:
            raise ValueError(f"protocol.actions {missing} have no entry under effects")
        if "stop" in self.protocol.actions:
            raise ValueError("'stop' is always allowed; do not list it as an action")
        for name, eff in self.effects.items():
            bad = set(eff.image_dirs) - set(self.cameras)
            if bad:
                raise ValueError(f"effects.{name}.image_dirs names cameras {sorted(bad)} that "
                                 f"are not in cameras {list(self.cameras)}")
        turns = [a for a in self.protocol.actions if self.effects[a].yaw]
        if self.protocol.step_unit == "deg" and len(turns) != len(self.protocol.actions):
            raise ValueError("step_unit 'deg' needs every action to turn (yaw)")
        if self.protocol.step_unit == "m" and turns:
            raise ValueError(f"step_unit 'm' moves; actions {turns} turn (use a 'deg' task)")
        unknown = set(self.scene_elements) - set(self.visual_elements)
        if unknown:
            raise ValueError(f"scene_elements {sorted(unknown)} are not in visual_elements")
        if self.enabled_elements is not None:
            unknown = set(self.enabled_elements) - set(self.visual_elements)
            if unknown:
                raise ValueError(f"enabled_elements {sorted(unknown)} are not in "
                                 "visual_elements")
        if self.workspace is not None and any(lo >= hi for lo, hi in zip(*self.workspace)):
            raise ValueError("workspace is (min xyz, max xyz) with every min below its max")
        return self

    # ---------------------------------------------------------- the MotionTask face
    @property
    def shown_elements(self) -> tuple[str, ...]:
        """The key visual elements in the images (all of them when the spec does not say)."""
        return self.visual_elements if self.enabled_elements is None else self.enabled_elements

    def description(self) -> dict[str, str]:
        return dict(self.names)

    def movable_axes(self) -> np.ndarray:
        """Base-frame axes this task's actions can move along (others are held fixed)."""
        axes = np.zeros(3)
        for eff in self.effects.values():
            axes = np.maximum(axes, np.abs(eff.translation))
        return axes

    def with_elements(self, enabled: "bool | tuple[str, ...] | list[str]") -> "TaskSpec":
        """The same spec with ``enabled`` key visual elements shown (True: all; False: only
        the scene's own)."""
        names = (self.visual_elements if enabled is True
                 else self.scene_elements if enabled is False else tuple(enabled))
        return self.model_copy(update={"enabled_elements": tuple(names)})

    def prompt_facts(self) -> dict[str, Any]:
        """The facts as the template context reads them (a plain mapping)."""
        return self.facts.model_dump(exclude_none=True)

    def move_for(self, actions: "tuple[str, ...] | list[str]", step_index: int
                 ) -> tuple[Vec3, float]:
        """The relative Cartesian move (metres, base frame) and yaw (degrees) that ``actions``
        made together at step ``step_index`` stand for: each action by the current step size
        (the paper's ``combined_action = hor + ver``)."""
        bad = [a for a in actions if a not in self.effects]
        if bad:
            raise ValueError(f"{self.id}: unknown action(s) {bad}; valid: "
                             f"{list(self.protocol.actions)}")
        size = self.protocol.step_at(step_index)
        delta, yaw = np.zeros(3), 0.0
        for a in actions:
            eff = self.effects[a]
            if self.protocol.step_unit == "deg":
                yaw += size * eff.yaw
            else:
                delta = delta + np.asarray(eff.translation, float) * size
        return (float(delta[0]), float(delta[1]), float(delta[2])), float(yaw)


# ------------------------------------------------------------------ building specs
def spec_of(task: "MotionTask | type[MotionTask]", prompt_dir: str | None = None) -> TaskSpec:
    """The spec of a simulated task (class or instance): its protocol and effects from the
    code, its prompt facts from ``motion/<id>/task.yaml``. An instance's spec says which
    elements it shows now."""
    from recovlm.prompting.templates import task_facts

    enabled = getattr(task, "enabled_elements", None) if not isinstance(task, type) else None
    try:
        desc = task.description() if not isinstance(task, type) else {}
    except Exception:  # a class-level call may need an instance; names are optional
        desc = {}
    from recovlm.perception.servo import has_features

    return TaskSpec(
        id=task.id, title=task.title, cameras=tuple(task.cameras),
        protocol=task.protocol,  # a simulated task's protocol is a ProtocolSpec already
        effects={a: EffectSpec(translation=tuple(float(v) for v in e.translation),
                               yaw=float(e.yaw),
                               image_dirs={c: tuple(float(v) for v in d)
                                           for c, d in e.image_dirs.items()})
                 for a, e in task.effects.items()},
        visual_elements=tuple(task.visual_elements), scene_elements=tuple(task.scene_elements),
        enabled_elements=None if enabled is None else tuple(enabled),
        facts=PromptFacts(**task_facts(task.id, prompt_dir)),
        names={k: str(v) for k, v in (desc or {}).items()},
        perception=task.id if has_features(task.id) else None,
        lower_is_better=dict(task.lower_is_better), ceiling=dict(task.ceiling),
        workspace=(None if task.workspace is None else
                   (tuple(map(float, task.workspace[0])), tuple(map(float, task.workspace[1])))),
        finish=FinishSpec(**getattr(task, "finish_spec", {})),
    )


def as_spec(task: "MotionTask | TaskSpec | Any", prompt_dir: str | None = None) -> TaskSpec:
    """A :class:`TaskSpec` for whatever names a task: a spec, a simulated task, or anything
    that carries one (``.spec``, as the robot client's episode does)."""
    if isinstance(task, TaskSpec):
        return task
    carried = getattr(task, "task_spec", None)
    if isinstance(carried, TaskSpec):
        return carried
    return spec_of(task, prompt_dir)


def load_spec(source: "str | Path | dict[str, Any]") -> TaskSpec:
    """A spec from a YAML file (or a mapping); errors name the file and the field."""
    where = "spec"
    if isinstance(source, dict):
        data = source
    else:
        path = Path(source)
        where = str(path)
        try:
            data = plainyaml.load(path.read_text())
        except OSError as err:
            raise SpecError(f"cannot read task spec {path}: {err.strerror or err}") from None
        except yaml.YAMLError as err:  # YAMLAliasError included
            raise SpecError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise SpecError(f"{where}: a task spec is a mapping (id, cameras, protocol, effects...)")
    try:
        return TaskSpec.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(p) for p in first["loc"]) or "(top level)"
        raise SpecError(f"{where}: {loc}: {first['msg']}"
                        + (f" (and {err.error_count() - 1} more)" if err.error_count() > 1
                           else "")) from None


def dump_spec(spec: TaskSpec) -> str:
    """YAML text of a spec, loadable by :func:`load_spec` (``recovlm spec TASK`` prints it)."""
    data = spec.model_dump(mode="json", exclude_defaults=False)
    data.pop("enabled_elements", None)

    class _Dumper(yaml.SafeDumper):
        pass

    def _list(dumper, items):  # [0.0, 1.0, 0.0] on one line; lists of sentences one a line
        flow = all(isinstance(v, (int, float, list)) or (isinstance(v, str) and len(v) < 20)
                   for v in items)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", items, flow_style=flow)

    _Dumper.add_representer(list, _list)
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=96)


def is_spec_path(name: str) -> bool:
    """Whether a task argument names a YAML spec file rather than a task id."""
    return name.endswith((".yaml", ".yml")) or "/" in name
