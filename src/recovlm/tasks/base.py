"""What every motion-level task is: a seeded scenario, a discrete action set with a shrinking
step, observations from named cameras, and metrics computed from simulator state.

A task owns one :class:`~recovlm.sim.world.World`, built once; ``reset(seed)`` re-randomizes it
in place (poses, marker positions) so no model or renderer is rebuilt per episode. Policies see
only :class:`Observation` (images plus the protocol facts a prompt needs), never the state.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from recovlm import numerics
from recovlm.sim.variation import TABLE_TILES, Distractor, SceneVariation
from recovlm.sim.world import World
from recovlm.spec import ProtocolSpec
from recovlm.tasks.style import ElementStyle


#: The paper's protocol for a task (actions, step limit, step size and its shrink factor):
#: the task spec's own type, so a simulated task and a YAML spec share one checked model
MotionProtocol = ProtocolSpec


@dataclass(frozen=True)
class ActionEffect:
    """How an action moves the gripper (world frame) and where that shows up in the images.

    ``image_dirs`` maps a camera name to the unit (du, dv) pixel direction the tool moves in that
    view (v grows downward), which is what a visual-servo controller or a prompt needs to know.
    """

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0  # +1 turns counter-clockwise seen from above
    image_dirs: dict[str, tuple[float, float]] = field(default_factory=dict)


@dataclass
class Observation:
    """What a policy may see: camera images and the protocol facts of this step."""

    images: dict[str, np.ndarray]
    step: int
    step_size: float
    step_unit: str
    actions: tuple[str, ...]
    task_id: str
    key_visual_elements: tuple[str, ...] = ()


@dataclass
class StepOutcome:
    action: str
    step_size: float
    requested: list[float]
    achieved: list[float]
    contacts: list[str]
    metrics: dict[str, float]
    events: list[str] = field(default_factory=list)


class MotionTask(ABC):
    """Base class of the motion-level tasks (one module per task under ``recovlm.tasks``)."""

    id: ClassVar[str]
    title: ClassVar[str]
    protocol: ClassVar[MotionProtocol]
    cameras: ClassVar[tuple[str, ...]]
    effects: ClassVar[dict[str, ActionEffect]]
    #: names of the key visual elements this task can switch on (paper, optimization 1)
    visual_elements: ClassVar[tuple[str, ...]] = ()
    #: elements that are part of the task itself (target-reach's goal area): they stay on when
    #: key visual elements are switched off, or the scene could not be solved at all
    scene_elements: ClassVar[tuple[str, ...]] = ()
    #: the metric where lower is better is minimised for "best step"; others maximised
    lower_is_better: ClassVar[dict[str, bool]] = {}
    #: what a perfect controller reaches under the protocol (reported beside every result)
    ceiling: ClassVar[dict[str, float]] = {}
    #: box (min xyz, max xyz) the gripper may not leave, like a real arm's safety limits; a move
    #: past it is cut at the boundary and logged, so a wandering policy cannot drive the arm
    #: out of reach or into the table
    workspace: ClassVar[tuple[tuple[float, float, float], tuple[float, float, float]] | None] = None
    #: objects a scene variation (``mild``/``hard``) may place, each sharing one trait (colour
    #: or shape, never both) with a key element; see :mod:`recovlm.sim.variation`
    distractors: ClassVar[tuple[Distractor, ...]] = ()
    #: painted boxes a varied table pattern may use; each is a draw call on every frame
    table_tiles: ClassVar[int] = TABLE_TILES
    #: a task in degrees turns the arm's base (joint 0; the paper's rotation) instead of the
    #: gripper about its own vertical axis
    turns_base: ClassVar[bool] = False
    #: geoms whose size a variation may change: only those whose size no prompt states
    variable_sizes: ClassVar[tuple[str, ...]] = ()
    #: the small flat key visual elements (red squares) whose size, colour and opacity a
    #: strategy's style may change (:meth:`set_element_style`); their words in the prompt
    #: follow (``markers:`` in the task's task.yaml)
    marker_elements: ClassVar[tuple[str, ...]] = ()

    def __init__(self, key_visual_elements: bool | tuple[str, ...] = True,
                 variation: str | None = "clean"):
        self.variation = SceneVariation(variation, self.distractors, self.variable_sizes,
                                        self.table_tiles)
        self.world = self.build_world()
        self.variation.bind(self.world)
        self.element_style = ElementStyle()
        self.set_visual_elements(key_visual_elements)
        self.step_index = 0
        self.done = False
        self.seed: int | None = None

    # ------------------------------------------------------------ subclass API
    @abstractmethod
    def build_world(self) -> World:
        """Compile the scene once: robot, objects, markers, cameras."""

    @abstractmethod
    def randomize(self, rng: np.random.Generator) -> dict[str, Any]:
        """Place things for a new episode; return the scenario (JSON-able) for the log."""

    @abstractmethod
    def metrics(self) -> dict[str, float]:
        """Metrics of the current state, from simulator geometry."""

    def make_world(self, spec) -> World:
        """Compile a task's finished spec into its World, with the variation's textures and
        distractors added first (nothing is added at ``clean``)."""
        self.variation.add_to_spec(spec)
        return World(spec)

    def keepout(self) -> list[tuple[tuple[float, float], float]]:
        """Circles ((x, y), radius) on the table where this episode's distractors may not go
        (the target, the tool's path); called after :meth:`randomize`."""
        return []

    def finish(self) -> list[str]:
        """Called once after the last step (e.g. grasp and lift); returns logged events."""
        return []

    def description(self) -> dict[str, str]:
        """Facts for prompt templates: what the tool, target and goal are called."""
        return {}

    def annotate(self, images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Draw image-space key visual elements (e.g. a detector's boxes) on the camera frames.

        Called by :meth:`observe` on every frame; the default draws nothing. Scene-space elements
        (tape, squares) are geoms and need no hook.
        """
        return images

    # -------------------------------------------------------------- shared loop
    def set_visual_elements(self, enabled: bool | tuple[str, ...]) -> None:
        names = self.visual_elements if enabled is True else (self.scene_elements if enabled is False else enabled)
        unknown = set(names) - set(self.visual_elements)
        if unknown:
            raise ValueError(f"{self.id}: unknown visual elements {sorted(unknown)}; "
                             f"this task has {list(self.visual_elements)}")
        self.enabled_elements = tuple(names)
        self.apply_visual_elements()

    def apply_visual_elements(self) -> None:
        """Show or hide marker geoms named ``<element>*`` by their alpha (no recompile)."""
        m = self.world.model
        if not hasattr(self, "_marker_rgba"):
            self._marker_rgba = {}
            for gid in range(m.ngeom):
                name = m.geom(gid).name
                for element in self.visual_elements:
                    if name.startswith(f"kve_{element}"):
                        self._marker_rgba[gid] = (element, m.geom_rgba[gid].copy())
        for gid, (element, rgba) in self._marker_rgba.items():
            m.geom_rgba[gid] = rgba if element in self.enabled_elements else (*rgba[:3], 0.0)

    def set_element_style(self, style: ElementStyle | None) -> None:
        """Give the marker geoms of :attr:`marker_elements` the style's size (the flat
        geom's two long sides scaled, its thickness kept), colour and opacity, in place (no
        recompile); ``None`` or the default style restores the task's own look. Detector
        boxes read :attr:`element_style` when they are drawn."""
        from recovlm.sim.scene import RED

        style = style or ElementStyle()
        m = self.world.model
        if not hasattr(self, "_marker_look"):  # the task's own look, kept to restore it
            self._marker_look = {gid: (m.geom_size[gid].copy(), rgba.copy())
                                 for gid, (element, rgba) in self._marker_rgba.items()
                                 if element in self.marker_elements}
        colours = {"red": RED, "yellow": (0.95, 0.85, 0.05, 1.0)}
        for gid, (size, rgba) in self._marker_look.items():
            m.geom_size[gid] = [v * style.marker_scale if v > 0.001 else v for v in size]
            rgb = rgba[:3] if style.marker_color == "default" else colours[style.marker_color][:3]
            element = self._marker_rgba[gid][0]
            self._marker_rgba[gid] = (element, np.array([*rgb, rgba[3] * style.marker_opacity]))
        self.element_style = style
        self.apply_visual_elements()

    def reset(self, seed: int) -> Observation:
        self.seed = int(seed)
        self.step_index = 0
        self.done = False
        self.world.reset()
        # the look of the episode first (a camera-defined pose is solved in these cameras);
        # it draws from its own seed stream, so the start poses are the ones clean draws
        varied = self.variation.apply(self.world, self.seed)
        self.scenario = self.randomize(np.random.default_rng(self.seed))
        if self.variation.active:
            varied["distractors"] = self.variation.place_distractors(self.world, self.seed,
                                                                     self.keepout())
            varied["sensor"] = self.variation.sensor_settings(self.cameras, self.seed)
            self.variation.cull_unseen_surfaces(self.world)  # fewer draw calls, same pixels
        self.scenario["variation"] = varied
        return self.observe()

    def observe(self) -> Observation:
        images = {cam: self.world.render(cam) for cam in self.cameras}
        # the camera's own flaws on the raw frame; a detector then draws on what it saw
        images = self.variation.sensor(images, self.seed or 0, self.step_index)
        images = self.annotate(images)
        return Observation(images=images, step=self.step_index,
                           step_size=self.protocol.step_at(self.step_index),
                           step_unit=self.protocol.step_unit, actions=self.protocol.actions,
                           task_id=self.id, key_visual_elements=self.enabled_elements)

    def step(self, action: str) -> StepOutcome:
        """Apply one discrete action (or ``stop``, which ends the episode) with the current
        step size."""
        if self.done:
            raise RuntimeError("episode is over; call reset()")
        if action != "stop" and action not in self.effects:
            raise ValueError(f"{self.id}: unknown action {action!r}; valid: "
                             f"{list(self.protocol.actions) + ['stop']}")
        if action != "stop":
            return self.step_actions((action,))
        outcome = StepOutcome(action, 0.0, [0.0] * 4, [0.0] * 4, [], {})
        self.done = True
        outcome.events.extend(self.finish())
        outcome.metrics = self.metrics()
        return outcome

    def step_actions(self, actions: "tuple[str, ...] | list[str]") -> StepOutcome:
        """Several discrete actions made together as one step, each by the current step size
        (the paper's ``combined_action = hor + ver``). No actions is a step with no move: it
        uses one step of the budget, and the episode goes on to its step limit."""
        if self.done:
            raise RuntimeError("episode is over; call reset()")
        actions = tuple(actions)
        bad = [a for a in actions if a not in self.effects]
        if bad:
            raise ValueError(f"{self.id}: unknown action(s) {bad}; valid: "
                             f"{list(self.protocol.actions)}")
        size = self.protocol.step_at(self.step_index)
        delta, dyaw = np.zeros(3), 0.0
        for a in actions:
            eff = self.effects[a]
            if self.protocol.step_unit == "deg":
                dyaw += np.deg2rad(size) * eff.yaw
            else:
                delta = delta + np.asarray(eff.translation, float) * size
        requested = delta
        delta, limit_events = self._limit_to_workspace(delta)
        if actions:
            yaw0 = self.world.ee_yaw()
            res = self._move(delta, dyaw)
            dyaw_done = numerics.wrap_angle(self.world.ee_yaw() - yaw0)
            achieved, contacts = [*res.achieved.tolist(), dyaw_done], res.contacts
        else:
            achieved, contacts = [0.0] * 4, []
        outcome = StepOutcome("+".join(actions) or "hold", size, [*requested.tolist(), dyaw],
                              achieved, contacts, {}, limit_events)
        return self._end_step(outcome)

    def move_continuous(self, delta_xyz, delta_yaw_deg: float = 0.0) -> StepOutcome:
        """A free-form move (the ``original`` strategy and OpenVLA), still one step of the budget.

        The move is clipped to the current step size per axis so an unoptimized policy gets the
        same budget as a discrete one.
        """
        if self.done:
            raise RuntimeError("episode is over; call reset()")
        size = self.protocol.step_at(self.step_index)
        if self.protocol.step_unit == "deg":
            delta = np.zeros(3)
            dyaw = float(np.clip(delta_yaw_deg, -size, size))
        else:
            delta = np.clip(np.asarray(delta_xyz, float), -size, size) * self.movable_axes()
            dyaw = 0.0
        requested = delta
        delta, limit_events = self._limit_to_workspace(delta)
        res = self._move(delta, np.deg2rad(dyaw))
        outcome = StepOutcome("move", size, [*requested.tolist(), dyaw], [*res.achieved.tolist(), dyaw],
                              res.contacts, {}, limit_events)
        return self._end_step(outcome)

    def _move(self, delta: np.ndarray, dyaw: float):
        """The arm's move for a step: the gripper by ``delta`` and ``dyaw`` (radians), or for a
        task that :attr:`turns_base`, the base by ``dyaw``."""
        if self.turns_base:
            return self.world.turn_base(dyaw)
        return self.world.move_ee(delta, dyaw)

    def after_step(self, outcome: StepOutcome) -> None:
        """Called after every step but the last (which ``finish()`` judges): a task may log
        what the move did to the scene into ``outcome.events``. The default does nothing."""

    def _end_step(self, outcome: StepOutcome) -> StepOutcome:
        """Count a made step against the budget; after the last one, ``finish()``."""
        self.step_index += 1
        if self.step_index >= self.protocol.max_steps:
            self.done = True
            outcome.events.extend(self.finish())
        else:
            self.after_step(outcome)
        outcome.metrics = self.metrics()
        return outcome

    def _limit_to_workspace(self, delta: np.ndarray) -> tuple[np.ndarray, list[str]]:
        if self.workspace is None:
            return delta, []
        here = self.world.ee_pos()
        lo, hi = (np.asarray(b, float) for b in self.workspace)
        target = np.clip(here + delta, np.minimum(lo, here), np.maximum(hi, here))
        if np.allclose(target - here, delta, atol=1e-9):
            return delta, []
        return target - here, ["move cut at the workspace limit"]

    @classmethod
    def headline(cls) -> tuple[str, bool]:
        """The protocol's metric and whether higher is better (as :attr:`lower_is_better`
        declares)."""
        metric = cls.protocol.metric
        return metric, not cls.lower_is_better.get(metric, False)

    #: the body that is the tool (the held cube, the held brick), for :meth:`tool_point`
    tool_body: ClassVar[str | None] = None

    def tool_point(self, camera: str) -> np.ndarray:
        """The world point of the tool as ``camera`` shows it (a candidate move of PIVOT is
        drawn from it, :mod:`recovlm.policies.pivot`); a task that moves a tool says which."""
        if self.tool_body is None:
            raise NotImplementedError(f"{self.id}: no tool point (set tool_body or override "
                                      "tool_point)")
        return self.world.body_pos(self.tool_body)

    def movable_axes(self) -> np.ndarray:
        """World axes this task's actions can move along (others are held fixed)."""
        axes = np.zeros(3)
        for eff in self.effects.values():
            axes = np.maximum(axes, np.abs(eff.translation))
        return axes

    def close(self) -> None:
        self.world.close()
