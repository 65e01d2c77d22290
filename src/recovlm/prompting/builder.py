"""Build the queries of one motion-level step from an observation and a strategy.

A step is a short list of :class:`Query` objects, each one request to the VLM:

============================== ====================================================
strategy parts                 queries of a step
============================== ====================================================
no decomposition               one ``single`` query, all cameras (``original``: a
                               continuous move; ``relative``: one direction per axis,
                               or with ``axis_combination=one`` one action)
axes only                      one ``axis`` query per axis, with that axis's cameras
detector/corrector only        ``detector`` (free text, all cameras), then one
                               ``correction`` (structured)
both, ``detector_scope``       per axis: ``detector:AXIS`` (free text, that axis's
``per_axis`` (``decomposed``,  cameras), then ``correction:AXIS``, its summary turn
``full``: the paper's)         in the same conversation: 2 requests per axis
both, ``shared``               ``detector`` (all axes), then ``correction:AXIS``
(``recovlm_full``)             per axis, quoting its analysis
============================== ====================================================

A correction continues the detector's conversation (``summary_in_conversation``: the
detector's messages, its answer as the assistant turn, then the summary question, with no
image sent again) or is a new request that quotes the analysis and sends the images again.

Texts come from the template files (:mod:`recovlm.prompting.templates`); the facts they need
(action meanings in the images, axis cameras, names of things) are read from the task's
:class:`~recovlm.spec.TaskSpec`, so any simulated task, or a real setup described in one YAML
file, works without code here.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel

from recovlm.prompting.answers import (ALIGNED, action_model, axis_action_model, axis_move_model,
                                       directions_model, move_model)
from recovlm.prompting.axes import (Axis, action_meaning, aligned_meaning, task_axes,
                                    world_axis_meanings)
from recovlm.prompting.strategy import Strategy
from recovlm.prompting.templates import ANALYSIS_PLACEHOLDER, render, template_name
from recovlm.spec import TaskSpec, as_spec
from recovlm.tasks.base import MotionTask, Observation
from recovlm.vlm.base import ImagePart, Message


@dataclass
class Query:
    """One request: its messages and schema, plus what the log needs to show it."""

    name: str  # "single", "detector", "correction", "axis:up/down", "correction:up/down"
    kind: str  # "single" | "detector" | "correction" | "axis"
    templates: list[str]
    messages: list[Message]
    schema: type[BaseModel] | None
    axis: Axis | None = None
    images: list[dict[str, Any]] = field(default_factory=list)  # camera, label, annotated
    uses_analysis: bool = False  # depends on an earlier answer of the same step
    continues: str | None = None  # the query whose conversation this one continues
    #: ``wording: paper``: the answer is free text, read by the release's rules into
    #: ``schema`` (:mod:`recovlm.prompting.release`); ``None``: JSON validated against it
    reader: "Callable[[str], dict[str, Any] | None] | None" = None

    def texts(self) -> list[dict[str, str]]:
        """Every text part with its role, in order (images are listed in ``images``)."""
        out = []
        for m in self.messages:
            for p in m.parts:
                if isinstance(p, str):
                    out.append({"role": m.role, "text": p})
        return out

    def describe(self) -> dict[str, Any]:
        """JSON-able view of the request (no pixels): for logs and the dry run."""
        msgs = []
        for m in self.messages:
            parts: list[Any] = []
            for p in m.parts:
                parts.append(p if isinstance(p, str)
                             else {"image": p.label, "shape": list(np.shape(p.image))})
            msgs.append({"role": m.role, "parts": parts})
        return {"name": self.name, "kind": self.kind, "axis": self.axis.name if self.axis else None,
                "templates": self.templates, "messages": msgs, "images": self.images,
                "schema": self.schema.__name__ if self.schema else None,
                "uses_analysis": self.uses_analysis, "continues": self.continues,
                **({"read_as": "the release's keywords"} if self.reader else {})}

    def image_count(self) -> int:
        return sum(1 for m in self.messages for p in m.parts if isinstance(p, ImagePart))


def visual_elements_for(strategy: Strategy, task: "MotionTask | type[MotionTask] | str | None"
                        ) -> bool | tuple[str, ...]:
    """What ``key_visual_elements=`` a task needs for ``strategy``.

    ``True`` (all elements) when the strategy shows key visual elements. Otherwise the
    elements that belong to the task's *original* scene (``MotionTask.scene_elements``, e.g.
    the green goal area of target-reach), or ``False`` (none).
    """
    if strategy.visual_elements:
        return True
    if task is None:
        return False
    if isinstance(task, str):
        from recovlm.tasks.registry import get_task_class

        task = get_task_class(task)
    return tuple(task.scene_elements) or False


#: words the templates use for what the robot does; a task.yaml ``wording:`` overrides them
MOVE_WORDING = {"relation": "position", "verb": "move", "reach": "reach", "reached": "has reached"}
ROTATION_WORDING = {"relation": "orientation", "verb": "rotate", "reach": "align with",
                    "reached": "is aligned with"}


def step_text(size: float, unit: str) -> str:
    """A step size in words: "4.0 cm", "2.0 mm", "5.0 degrees"."""
    if unit == "deg":
        return f"{size:.1f} degrees"
    if size < 0.01:
        return f"{size * 1000:.1f} mm"
    return f"{size * 100:.1f} cm"


class PromptBuilder:
    """Turns observations into :class:`Query` lists for one task and one strategy.

    ``task`` is a :class:`~recovlm.spec.TaskSpec`, or a simulated task (its spec is taken);
    nothing here needs the simulator."""

    def __init__(self, task: "MotionTask | TaskSpec", strategy: Strategy,
                 prompt_dir: str | None = None):
        task = as_spec(task, prompt_dir)
        self.task = task
        self.strategy = strategy
        self.prompt_dir = prompt_dir
        self._crops: dict[str, tuple[np.ndarray, Any]] = {}
        self.facts = task.prompt_facts()
        self.axes = task_axes(task)
        self.words_of = strategy.wording
        from recovlm.prompting.release import axis_side
        self._sides = {ax.name: axis_side(task, ax) for ax in self.axes}
        shown = strategy.visual_elements and bool(task.shown_elements)
        names = dict(self.facts.get("names_with_elements" if shown else "names") or {})
        # MotionTask.description() names the things by their key visual elements, so it can
        # only stand in for a missing task.yaml when the elements are in the images
        desc = (task.description() or {}) if shown else {}
        self.tool = names.get("tool") or desc.get("tool") or "the robot gripper"
        self.target = names.get("target") or desc.get("target") or desc.get("goal") or "the target"
        rotation = bool(task.protocol.actions) and all(
            task.effects[a].yaw and not any(task.effects[a].translation)
            for a in task.protocol.actions)
        self.verbs = {**(ROTATION_WORDING if rotation else MOVE_WORDING),
                        **(self.facts.get("wording") or {})}
        labels = self.facts.get("cameras") or {}
        self.camera_labels = {c: labels.get(c, f"the {c} camera view") for c in task.cameras}
        element_text = self.facts.get("elements") or {}
        self.elements = ([element_text.get(e, e.replace("_", " ")) for e in task.shown_elements]
                         if strategy.visual_elements else [])
        self.alignment = dict(self.facts.get("alignment_with_elements" if shown else "alignment")
                              or {})
        self.sizes = list((self.facts.get("sizes_with_elements" if shown else None)
                           or self.facts.get("sizes") or []))
        # what the unmarked things look like: the key visual elements stand in for these
        # words when they are shown (optimization 1), so they are said only without them
        self.looks = [] if shown else list(self.facts.get("looks") or [])
        if self.words_of == "paper":  # the release's words exist for this rung, or say so now
            self._check_paper_words(shown)
        if shown:
            self._restyle_marker_words()

    def _check_paper_words(self, shown: bool) -> None:
        from recovlm.prompting.templates import PaperWordingError

        template_name(self.task.id, "system", self.prompt_dir, "paper")
        if self.facts.get("paper_needs_elements") and not shown:
            raise PaperWordingError(
                f"the release's words for {self.task.id} name its key visual elements "
                f"({', '.join(self.task.visual_elements)}), which strategy "
                f"{self.strategy.name!r} does not show; in the paper's words {self.task.id} "
                "takes full (or +visual_elements)")

    def _restyle_marker_words(self) -> None:
        """Say what the style shows: a marker drawn in another colour is called by that
        colour, and one drawn bigger or smaller is stated at its new size (the task.yaml's
        ``markers:`` entry gives the words, e.g. ``phrase: red square``, ``colour: red``)."""
        s = self.strategy
        marker = self.facts.get("markers") or {}
        phrase, colour = marker.get("phrase"), marker.get("colour")
        if not phrase or (s.marker_color in ("default", colour) and s.marker_scale == 1.0):
            return
        new = phrase if s.marker_color in ("default", colour) else phrase.replace(
            colour, s.marker_color, 1)

        def fix(text: str) -> str:
            text = text.replace(phrase, new)
            return re.sub(rf"(The {re.escape(new)} is )([\d.]+)( cm)",
                          lambda m: f"{m[1]}{float(m[2]) * s.marker_scale:.3g}{m[3]}", text)

        self.tool, self.target = fix(self.tool), fix(self.target)
        self.elements = [fix(e) for e in self.elements]
        self.sizes = [fix(x) for x in self.sizes]
        self.alignment = {k: fix(v) if isinstance(v, str) else v
                          for k, v in self.alignment.items()}
        self.facts = {**self.facts, "judge": fix(self.facts.get("judge") or "")}

    def _wording_context(self) -> dict[str, Any]:
        """The text knobs' variables: how the relation is asked, the summary's wording and
        the free-text instructions."""
        s = self.strategy
        relation = self.verbs["relation"]
        if s.position_wording == "relative":
            question = f"What is the relative {relation} of {self.tool} to {self.target}"
            phrase = f"the relative {relation} of {self.tool} to {self.target}"
        else:
            question = f"Where are {self.tool} and {self.target} in the image"
            phrase = f"where {self.tool} and {self.target} are in the image"
        return {"relation_question": question, "relation_phrase": phrase,
                "summary_wording": s.summary_wording, "instructions": s.instructions.strip()}

    # ------------------------------------------------------------------ context
    def context(self, obs: Observation) -> dict[str, Any]:
        task, s = self.task, self.strategy
        said = self.facts.get("meanings") or {}  # a task's own words for what an action does
        actions = [{"name": a, "meaning": (" ".join(said[a].format(tool=self.tool).split())
                                           if a in said else
                                           action_meaning(task, a, self.camera_labels, self.tool))}
                   for a in task.protocol.actions]
        meaning = {a["name"]: a["meaning"] for a in actions}
        half = step_text(obs.step_size / 2, obs.step_unit)
        axes = [{"name": ax.name, "key": ax.key, "cameras": list(ax.cameras),
                 "cameras_text": self._cameras_text(ax.cameras),
                 "actions": [{"name": a, "meaning": meaning[a]} for a in ax.actions],
                 "aligned": aligned_meaning(task, ax, self.alignment.get(ax.name),
                                            self.camera_labels, self.tool, self.target, half,
                                            self._half_arc(obs)),
                 "choices": [*ax.actions, ALIGNED], "paper": self._sides[ax.name]}
                for ax in self.axes]
        return {
            "task_id": task.id, "task_title": task.title,
            "context": self.facts.get("context") or (f"{self.verbs['verb']} {self.tool} to "
                                                     f"{self.verbs['reach']} {self.target}."),
            "tool": self.tool, "target": self.target, "elements": self.elements,
            "sizes": self.sizes, "looks": self.looks,
            "rotation": self.verbs["verb"] == "rotate", **self.verbs,
            "judge": (self.facts.get("judge") or "").strip() if self.elements else "",
            "cameras": [{"name": c, "label": self.camera_labels[c]} for c in task.cameras],
            "actions": actions, "choices": [*task.protocol.actions, "stop"], "axes": axes,
            "world_axes": world_axis_meanings(task, self.camera_labels, self.tool),
            "step_text": step_text(obs.step_size, obs.step_unit), "half_step_text": half,
            "unit": obs.step_unit, "step": obs.step, "max_steps": task.protocol.max_steps,
            "continuous": s.continuous, "decompose_axes": s.decompose_axes,
            "analysis_field": s.analysis_field, "offset_field": self._offset_field,
            "directions": self._directions, "stop_ends_episode": s.stop_ends_episode,
            "analysis": None, "axis": None, "in_conversation": False,
            **self._wording_context(),
        }

    def _half_arc(self, obs: Observation) -> str:
        """Half this step of a base turn as the arc the gripper swings along ("2.2 cm"), for
        a task whose facts give ``arc_radius_m``; else ``""``."""
        radius = self.facts.get("arc_radius_m")
        if not radius or obs.step_unit != "deg":
            return ""
        return step_text(float(radius) * np.deg2rad(obs.step_size / 2), "m")

    @property
    def _offset_field(self) -> bool:
        return self.strategy.axis_combination == "one"

    @property
    def _directions(self) -> bool:
        """A one-query answer names a direction per axis (the paper's relative query)."""
        return not self.strategy.continuous and self.strategy.axis_combination == "all"

    def _cameras_text(self, cams) -> str:
        if len(self.task.cameras) <= 1:
            return ""
        return " and ".join(f'the "{c}" image' for c in cams)

    # ------------------------------------------------------------------ pieces
    def _images(self, obs: Observation, cams) -> tuple[list[Any], list[dict[str, Any]]]:
        from recovlm.prompting.visual import annotate

        parts: list[Any] = []
        refs: list[dict[str, Any]] = []
        many = len(cams) > 1
        for i, cam in enumerate(cams):
            label = f"{cam} camera" if (many and self.strategy.view_labels) else None
            arrows = None
            if self.strategy.action_arrows:
                arrows = {a: self.task.effects[a].image_dirs[cam] for a in self.task.protocol.actions
                          if cam in self.task.effects[a].image_dirs}
            box = self._crop_box(cam, obs.images[cam])
            image = annotate(obs.images[cam], label=label, arrows=arrows,
                             grid=self.strategy.grid, max_side=self.strategy.image_size,
                             crop_to=box)
            if many:
                parts.append(f'Image {i + 1}: the "{cam}" camera, {self.camera_labels[cam]}.')
            parts.append(ImagePart(image, label=cam))
            ref = {"camera": cam, "label": self.camera_labels[cam],
                   "frame": f"step{obs.step:02d}_{cam}.jpg",
                   "annotated": bool(label or arrows or self.strategy.grid or box)}
            if self.strategy.crop != "none":
                ref["crop"] = list(box) if box else None  # None: the frame was sent whole
            refs.append(ref)
        return parts, refs

    def crop_colours(self) -> list[str]:
        """The colours ``crop=elements`` crops around: every colour word (red, green, blue,
        yellow) of the tool's and the target's names and of the shown elements' sentences;
        none (no crop) unless the tool and the target are both named by a colour, since a
        crop must not cut out a thing the words name but no colour finds."""
        from recovlm.perception.color import HSV_RANGES

        def words(text: str) -> list[str]:
            return [c for c in HSV_RANGES if re.search(rf"\b{c}\b", text.lower())]

        if not (words(self.tool) and words(self.target)):
            return []
        return list(dict.fromkeys(c for t in (self.tool, self.target, *self.elements)
                                  for c in words(t)))

    def _crop_box(self, cam: str, image: np.ndarray) -> tuple[int, int, int, int] | None:
        """The crop of this camera's frame (:func:`recovlm.prompting.visual.crop_box`), found
        once per frame (every query of a step sends the same frames)."""
        if self.strategy.crop == "none":
            return None
        from recovlm.prompting.visual import crop_box

        cached = self._crops.get(cam)
        if cached is not None and cached[0] is image:
            return cached[1]
        box = crop_box(image, self.crop_colours(), self.strategy.crop_margin)
        self._crops[cam] = (image, box)
        return box

    def _render(self, obs: Observation, part: str, axis: Axis | None = None,
                analysis: str | None = None, in_conversation: bool = False
                ) -> tuple[str, str, dict[str, Any]]:
        ctx = self.context(obs)
        ctx["analysis"] = analysis
        ctx["in_conversation"] = in_conversation
        if axis is not None:
            ctx["axis"] = next(a for a in ctx["axes"] if a["name"] == axis.name)
        system = render(self.task.id, "system", ctx, self.prompt_dir, self.words_of)
        text = render(self.task.id, part, ctx, self.prompt_dir, self.words_of)
        return system, text, ctx

    def _template(self, part: str) -> str:
        return template_name(self.task.id, part, self.prompt_dir, self.words_of)

    def _reader(self, schema: type[BaseModel] | None, axis: Axis | None):
        """The release's reading of the answer (``wording: paper``), or ``None`` (JSON)."""
        if self.words_of != "paper" or schema is None:
            return None
        from recovlm.prompting.release import reader_for

        kind = ("amounts" if self.strategy.continuous and axis is None else
                "directions" if axis is None else "axis")
        if self.strategy.continuous and axis is not None:
            raise ValueError("the paper's release has no per-axis amounts to read; with "
                             "wording paper, original is one query")
        return reader_for(self.task, kind, self.axes, axis,
                          self.facts.get("paper_answer_words"))

    def _query(self, obs: Observation, name: str, kind: str, part: str, cams,
               schema: type[BaseModel] | None, axis: Axis | None = None,
               analysis: str | None = None) -> Query:
        system, text, _ = self._render(obs, part, axis, analysis)
        image_parts, refs = self._images(obs, cams)
        msgs = [Message.system(system), Message.user(*image_parts, text)]
        return Query(name, kind, [self._template("system"), self._template(part)],
                     msgs, schema, axis, refs, uses_analysis=analysis is not None,
                     reader=self._reader(schema, axis))

    def _follow_up(self, obs: Observation, detector: Query, answer: str, name: str,
                   schema: type[BaseModel], axis: Axis | None) -> Query:
        """The summary turn: the detector's conversation, its answer, then the question."""
        _, text, _ = self._render(obs, "correction", axis, analysis=answer, in_conversation=True)
        msgs = [*detector.messages, Message.assistant(answer), Message.user(text)]
        return Query(name, "correction", [*detector.templates, self._template("correction")],
                     msgs, schema, axis, list(detector.images), uses_analysis=True,
                     continues=detector.name, reader=self._reader(schema, axis))

    def _final_schema(self) -> type[BaseModel]:
        s = self.strategy
        if s.continuous:
            return move_model(self.task.protocol.step_unit, s.analysis_field)
        if self._directions:
            return directions_model(self.task.id, tuple(self.axes), s.analysis_field)
        return action_model(self.task.id, tuple(self.task.protocol.actions), s.analysis_field)

    def _axis_schema(self, axis: Axis) -> type[BaseModel]:
        s = self.strategy
        if s.continuous:
            return axis_move_model(axis, self.task.protocol.step_unit, s.analysis_field)
        return axis_action_model(axis, s.analysis_field, self._offset_field)

    # ------------------------------------------------------------------ queries
    def single(self, obs: Observation) -> Query:
        part = "original" if self.strategy.continuous else "relative"
        return self._query(obs, "single", "single", part, self.task.cameras, self._final_schema())

    def detector(self, obs: Observation, axis: Axis | None = None) -> Query:
        if axis is None:
            return self._query(obs, "detector", "detector", "detector", self.task.cameras, None)
        return self._query(obs, f"detector:{axis.name}", "detector", "detector", axis.cameras,
                           None, axis)

    def correction(self, obs: Observation, analysis: str, detector: Query | None = None,
                   axis: Axis | None = None) -> Query:
        """The Failure Correction query for ``axis`` (or all axes) from ``analysis``."""
        schema = self._final_schema() if axis is None else self._axis_schema(axis)
        name = "correction" if axis is None else f"correction:{axis.name}"
        if self.strategy.summary_in_conversation and detector is not None:
            return self._follow_up(obs, detector, analysis, name, schema, axis)
        if axis is None:
            return self._query(obs, name, "correction", "correction", self.task.cameras,
                               schema, analysis=analysis)
        return self._query(obs, name, "correction", "axis", axis.cameras, schema, axis, analysis)

    def axis_query(self, obs: Observation, axis: Axis, analysis: str | None = None) -> Query:
        if analysis is not None:
            return self.correction(obs, analysis, axis=axis)
        return self._query(obs, f"axis:{axis.name}", "axis", "axis", axis.cameras,
                           self._axis_schema(axis), axis)

    def first_stage(self, obs: Observation) -> list[Query]:
        """Queries that need no earlier answer."""
        s = self.strategy
        if s.decompose_detector_corrector:
            if s.decompose_axes and s.detector_scope == "per_axis":
                return [self.detector(obs, ax) for ax in self.axes]
            return [self.detector(obs)]
        if s.decompose_axes:
            return [self.axis_query(obs, ax) for ax in self.axes]
        return [self.single(obs)]

    def second_stage(self, obs: Observation, analyses: "str | list[str]",
                     detectors: list[Query] | None = None) -> list[Query]:
        """Failure Correction queries built from the detectors' answers (if any): one per
        detector query, or one per axis from a shared detector."""
        s = self.strategy
        if not s.decompose_detector_corrector:
            return []
        texts = [analyses] if isinstance(analyses, str) else list(analyses)
        dets = list(detectors) if detectors is not None else [None] * len(texts)
        if s.decompose_axes and s.detector_scope == "per_axis":
            if len(texts) != len(self.axes):
                raise ValueError(f"per-axis corrections need {len(self.axes)} analyses, "
                                 f"got {len(texts)}")
            return [self.correction(obs, t, d, ax) for t, d, ax in zip(texts, dets, self.axes)]
        if s.decompose_axes:
            return [self.correction(obs, texts[0], dets[0], ax) for ax in self.axes]
        return [self.correction(obs, texts[0], dets[0])]

    def plan(self, obs: Observation, analysis: str = ANALYSIS_PLACEHOLDER) -> list[Query]:
        """All queries of a step in the order they are sent; the answers later queries
        depend on are ``analysis`` (a placeholder by default, for dry runs)."""
        first = self.first_stage(obs)
        if not self.strategy.decompose_detector_corrector:
            return first
        second = self.second_stage(obs, [analysis] * len(first), first)
        if len(first) == len(second) > 1:  # per axis: reasoning, summary, next axis...
            return [q for pair in zip(first, second) for q in pair]
        return first + second
