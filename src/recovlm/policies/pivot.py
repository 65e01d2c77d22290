"""PIVOT (iterative visual prompting, Nasiriany et al. 2024) as a policy on the motion tasks,
with any backend (``--policy pivot --vlm BACKEND:MODEL``).

Each step, ``iterations`` times: ``candidates`` moves of the tool, the first the Gaussian's
mean (no move, then the last pick), the others drawn from it (mean 0, a step size wide, on the
task's movable axes, clipped to the step), are each drawn
on every camera's image as a magenta line from the tool to a magenta circle holding its
number, where the tool's centre would be after it. The model is shown each view as it is and
with the candidates, the task's own words for where the tool has to be along each direction
(the ``aligned`` definitions of the paper's optimized prompts, true of the images), and picks
a number; the Gaussian is refit around the pick (half as wide each time). The last pick is
the step's move, executed like any continuous move (bounded by the step size, so PIVOT gets
the paper's budget). It never says stop: an episode runs its step limit.

The drawing is true of the images: a circle is the projection, by the camera's own model, of
the tool's point moved by the candidate (:meth:`~recovlm.tasks.base.MotionTask.tool_point`).
Circles closer than two radii are not drawn (a number must be readable). The literal
answerer reads the circles and their numbers from the pixels.

A task that turns the robot's base (``rotation``, the paper's) turns the tool about the
base's axis: its candidates are turns (degrees, within the step), each circle where the tool
would be after it. A task that turns the gripper in place (``rotation-wrist``) changes where
the tool points, not where it is, which a circle cannot show; it is refused with one line.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from pydantic import BaseModel, Field

from recovlm import numerics
from recovlm.policies.base import Decision
from recovlm.policies.factory import POLICIES
from recovlm.prompting.builder import PromptBuilder, visual_elements_for
from recovlm.prompting.strategy import PRESETS
from recovlm.sim.world import rot_z
from recovlm.tasks.base import MotionTask, Observation
from recovlm.vlm.base import ImagePart, Message
from recovlm.vlm.options import ModelOptions

CANDIDATES, ITERATIONS = 6, 3
RADIUS = 6  # pixels: a candidate's circle
FONT_PX = 10  # the number's size (PIL's default font)
COLOUR = (255, 0, 255)  # magenta: in no scene, and no colour the prompts name
#: the paper's optimized prompts give PIVOT its words and key visual elements
WORDS = "full"


class PivotChoice(BaseModel):
    choice: int = Field(ge=1, description="the number of the chosen candidate")


def draw_candidates(image: np.ndarray, start: tuple[float, float],
                    tips: dict[int, tuple[float, float]]) -> np.ndarray:
    """``image`` with a line from ``start`` to each tip and a numbered circle there."""
    from PIL import Image, ImageDraw, ImageFont

    im = Image.fromarray(np.ascontiguousarray(image[..., :3]).astype(np.uint8))
    draw = ImageDraw.Draw(im)
    font = ImageFont.load_default(size=FONT_PX)
    for n, (u, v) in tips.items():
        draw.line([start, (u, v)], fill=COLOUR, width=1)
    for n, (u, v) in tips.items():
        u, v = round(u), round(v)
        draw.ellipse([u - RADIUS, v - RADIUS, u + RADIUS, v + RADIUS], fill=COLOUR)
        draw.text((round(u), round(v)), str(n), fill=(255, 255, 255), anchor="mm", font=font)
    return np.asarray(im)


class PivotPolicy:
    id = "pivot"
    strategy = None

    def __init__(self, client: Any, task: "MotionTask | str | None" = None, *,
                 candidates: int = CANDIDATES, iterations: int = ITERATIONS) -> None:
        if not 2 <= candidates <= 9:
            raise ValueError(f"candidates must be 2 to 9 (one digit each), got {candidates}")
        if iterations < 1:
            raise ValueError(f"iterations must be at least 1, got {iterations}")
        self.client, self.candidates, self.iterations = client, candidates, iterations
        self.model_name = getattr(client, "name", None)
        self.visual_elements = visual_elements_for(PRESETS[WORDS], task)
        if isinstance(task, MotionTask):
            task.set_visual_elements(self.visual_elements)

    def reset(self, task: MotionTask, seed: int) -> None:
        if task.protocol.step_unit == "deg" and not task.turns_base:
            raise ValueError(f"--policy pivot draws where the tool would be; {task.id} turns "
                             "the gripper in place")
        from recovlm.prompting.templates import environment

        self.task, self.seed = task, int(seed)
        self.builder = PromptBuilder(task, PRESETS[WORDS])
        self.template = environment().get_template("motion/generic/pivot.j2")

    def _words(self, obs: Observation) -> tuple[Message, list[tuple[str, str]]]:
        """The system message and each direction's goal, from the optimized prompts."""
        queries = self.builder.first_stage(obs)
        system = next(m for m in queries[0].messages if m.role == "system")
        goals = []
        for q in queries:
            text = next(p for m in q.messages if m.role == "user" for p in m.parts
                        if isinstance(p, str))
            line = next(ln for ln in text.splitlines() if ln.lstrip().startswith('- "aligned":'))
            goal = line.split(":", 1)[1].split("; no move")[0].strip()
            goals.append((q.axis.name if q.axis else "all", goal))
        return system, goals

    def _sample(self, obs: Observation, mean: np.ndarray, sd: float, it: int) -> dict[int, np.ndarray]:
        """Candidates ``[dx, dy, dz, dyaw_deg]``: a move on the task's axes, or a turn."""
        rng = np.random.default_rng([self.seed % 2**32, obs.step, it])
        axes = (np.array([0.0, 0.0, 0.0, 1.0]) if obs.step_unit == "deg"
                else np.append(self.task.movable_axes(), 0.0))
        size = obs.step_size
        out: dict[int, np.ndarray] = {1: mean.copy()}  # no move, then the last pick, stays
        drawn = [self._tips(mean)]  # where each kept candidate's circle is, in every view
        for _ in range(self.candidates * 8):
            move = np.clip(mean + rng.normal(0.0, sd, 4), -size, size) * axes
            tips = self._tips(move)
            if all(np.hypot(*(tips[cam] - other[cam])) >= 2 * RADIUS + 4  # (or they touch)
                   for other in drawn for cam in tips):
                out[len(out) + 1] = move
                drawn.append(tips)
            if len(out) == self.candidates:
                break
        return out

    def _tips(self, move: np.ndarray) -> dict[str, np.ndarray]:
        return {cam: self._tip(cam, move) for cam in self.task.cameras}

    def _tip(self, cam: str, move: np.ndarray) -> np.ndarray:
        """Where ``cam`` would see the tool's point after ``move`` (a turn: about the base)."""
        p = self.task.tool_point(cam)
        if move[3]:
            axis = self.task.world.base_axis()
            p = numerics.matmul(rot_z(np.deg2rad(move[3])), p - axis) + axis
        return self.task.world.project(cam, p + move[:3])

    def _messages(self, obs: Observation, system: Message, goals, moves, it: int) -> list[Message]:
        parts: list[Any] = []
        for i, cam in enumerate(self.task.cameras):
            start = tuple(self._tip(cam, np.zeros(4)))
            tips = {n: tuple(self._tip(cam, m)) for n, m in moves.items()}
            parts += [f'Image {2 * i + 1}: the "{cam}" camera, {self.builder.camera_labels[cam]}.',
                      ImagePart(obs.images[cam], cam),
                      f'Image {2 * i + 2}: the "{cam}_candidates" camera, the same view with '
                      "the candidates drawn.",
                      ImagePart(draw_candidates(obs.images[cam], start, tips),
                                f"{cam}_candidates")]
        question = self.template.render(iteration=it + 1, iterations=self.iterations,
                                        n=len(moves), tool=self.builder.tool, goals=goals)
        return [system, Message("user", [*parts, question.strip()])]

    def act(self, obs: Observation) -> Decision:
        from recovlm.vlm.parsing import complete_structured

        system, goals = self._words(obs)
        mean, sd, records = np.zeros(4), obs.step_size, []
        for it in range(self.iterations):
            moves = self._sample(obs, mean, sd, it)
            if len(moves) < 2:  # nothing left to choose between (or draw apart)
                break
            messages = self._messages(obs, system, goals, moves, it)
            t0 = time.perf_counter()
            resp = complete_structured(self.client, messages, PivotChoice)
            pick = resp.parsed.choice if resp.parsed is not None else None
            records.append(_record(it, messages, resp, moves, pick, time.perf_counter() - t0))
            if pick in moves:
                mean, sd = moves[pick], sd / 2
        info = {"pivot": {"pick": [float(v) for v in mean]}}
        if obs.step_unit == "deg":
            return Decision(yaw_deg=float(mean[3]), queries=records, info=info)
        return Decision(move_m=tuple(float(v) for v in mean[:3]), queries=records, info=info)


def _record(it: int, messages: list[Message], resp: Any, moves: dict[int, np.ndarray],
            pick: int | None, wall: float) -> dict[str, Any]:
    """A call as the episode log holds it: the prompt (images by name), the answer, the
    candidates and the pick."""
    return {"name": f"pivot:{it + 1}", "kind": "pivot",
            "messages": [{"role": m.role, "parts": [p if isinstance(p, str) else
                                                    {"image": p.label} for p in m.parts]}
                         for m in messages],
            "answer": resp.text, "parsed": resp.parsed.model_dump() if resp.parsed else None,
            "candidates": {str(n): [float(v) for v in m] for n, m in moves.items()},
            "choice": pick, "model": resp.model, "input_tokens": resp.usage.input_tokens,
            "output_tokens": resp.usage.output_tokens, "cost_usd": resp.cost_usd,
            "latency_s": round(resp.latency_s, 6), "wall_s": round(wall, 6),
            "cached": resp.cached, "parse_failure": resp.parsed is None or pick not in moves}


@POLICIES.register("pivot")
def build(task: Any = None, model: ModelOptions | None = None, candidates: int = CANDIDATES,
          iterations: int = ITERATIONS, client: Any = None) -> PivotPolicy:
    """``model``: the VLM that picks (``--vlm``); ``candidates`` and ``iterations`` per step."""
    if isinstance(task, str):
        from recovlm.tasks.registry import TASKS

        cls = TASKS.get(task) if task in TASKS.names() else None
        if cls is not None and cls.protocol.step_unit == "deg" and not cls.turns_base:
            raise ValueError(f"--policy pivot draws where the tool would be; {task} turns "
                             "the gripper in place")  # (said before any episode)
    if client is None:
        model = model or ModelOptions()
        if not model.spec:
            raise ValueError("--policy pivot needs a model: pass --vlm BACKEND:MODEL "
                             "(literal: runs offline)")
        client = model.client()
    return PivotPolicy(client, task, candidates=int(candidates), iterations=int(iterations))
