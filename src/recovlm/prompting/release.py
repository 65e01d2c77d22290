"""How the paper's code release reads a model's free-text answer (``wording: paper``).

The release never asks for JSON. Its answers are free text with the chosen option in
parentheses, and ``motion_level/gpt_action_control.py`` reads them with three rules, which
:func:`reader_for` gives a query of the same kind:

- ``original`` (``parse_direct_action``): the first ``(number, number)`` is the horizontal and
  vertical amount in metres, leftward and upward positive, each clipped to 0.04 m;
- the one-query ``relative`` (``parse_discrete_action``): the first
  ``(left|right, upward|downward)`` moves both axes one step;
- a per-axis summary (``simple_parse_action``): the first of ``upward``/``above``,
  ``downward``/``below``, ``left``, ``right`` in the text, in that order of precedence;
  ``stop`` or ``similar`` is no move, and so is an answer with none of them.

Image words map to the task's own actions by the direction each action moves the tool in the
task's camera image (``ActionEffect.image_dirs``), so ``left`` is whatever moves the tool
towards the image's left. One difference from the release, said in docs/fidelity.md: a
per-axis answer is read for that axis's words only (the release would move a horizontal
query's "above" vertically).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

import numpy as np

from recovlm.prompting.answers import ALIGNED
from recovlm.prompting.axes import Axis

#: ``parse_direct_action``'s clip (metres)
RELEASE_CLIP_M = 0.04
_AMOUNTS = re.compile(r"\(\s*([+-]?\d+\.?\d*)\s*,\s*([+-]?\d+\.?\d*)\s*\)")
_DIRECTIONS = re.compile(r"\(\s*(left|right)\s*,\s*(upward|downward)\s*\)")
#: ``simple_parse_action``'s order: (words, image word)
_KEYWORDS = ((("upward", "above"), "upward"), (("downward", "below"), "downward"),
             (("left",), "left"), (("right",), "right"))

Reader = Callable[[str], "dict[str, Any] | None"]


def image_words(task: Any) -> dict[str, str]:
    """``{image word: action}``: left, right, upward, downward for the actions that move the
    tool that way in the task's first camera (the release's single camera)."""
    cam = task.cameras[0]
    words: dict[str, str] = {}
    for action in task.protocol.actions:
        du, dv = task.effects[action].image_dirs.get(cam, (0.0, 0.0))
        if abs(du) > abs(dv):
            words.setdefault("right" if du > 0 else "left", action)
        elif abs(dv) > 0:
            words.setdefault("downward" if dv > 0 else "upward", action)
    return words


def axis_side(task: Any, axis: Axis) -> str:
    """``horizontal`` or ``vertical``: how the axis's actions move the tool in the image."""
    words = image_words(task)
    mine = {w for w, a in words.items() if a in axis.actions}
    return "horizontal" if mine & {"left", "right"} else "vertical"


def image_keywords(words: dict[str, str]) -> list[tuple[str, str]]:
    """``simple_parse_action``'s keywords in its order, each with the action it means here."""
    return [(key, words[word]) for keys, word in _KEYWORDS if word in words for key in keys]


def read_axis(text: str, axis: Axis, keywords: list[tuple[str, str]]) -> dict[str, Any] | None:
    """A per-axis summary: ``{"action": ...}`` for the first keyword (in the release's order)
    in the text that names one of this axis's actions, ``aligned`` for stop/similar, ``None``
    for none of the words (both no move, as in the release)."""
    low = text.lower()
    for key, action in keywords:
        if action in axis.actions and key in low:
            return {"action": action}
    if "stop" in low or "similar" in low:
        return {"action": ALIGNED}
    return None


def read_directions(text: str, axes: list[Axis], words: dict[str, str]) -> dict[str, Any] | None:
    """The one-query answer ``(left, upward)``: one direction per axis."""
    hit = _DIRECTIONS.search(text.lower())
    if hit is None:
        return None
    chosen = {words.get(hit.group(1)), words.get(hit.group(2))}
    out = {}
    for ax in axes:
        mine = [a for a in ax.actions if a in chosen]
        out[ax.key] = mine[0] if mine else ALIGNED
    return out


def read_amounts(text: str, task: Any, words: dict[str, str]) -> dict[str, Any] | None:
    """``(horizontal, vertical)`` in metres, leftward and upward positive, each clipped to
    :data:`RELEASE_CLIP_M`; as a move in the world frame (``dx``, ``dy``, ``dz``)."""
    hit = _AMOUNTS.search(text)
    if hit is None:
        return None
    h, v = (float(np.clip(float(x), -RELEASE_CLIP_M, RELEASE_CLIP_M)) for x in hit.groups())
    move = np.zeros(3)
    for word, amount in (("left", h), ("upward", v)):
        if word in words:
            move += amount * np.asarray(task.effects[words[word]].translation, float)
    return {"dx": float(move[0]), "dy": float(move[1]), "dz": float(move[2])}


def reader_for(task: Any, kind: str, axes: list[Axis], axis: Axis | None,
               answer_words: dict[str, str] | None = None) -> Reader:
    """The release's reading of a query's answer: ``kind`` is ``amounts`` (original),
    ``directions`` (the one-query relative) or ``axis`` (a per-axis answer). A task whose
    release words name its actions (the grasps' forward, backward...) gives them as
    ``answer_words`` (task.yaml ``paper_answer_words``: keyword -> action, in the release's
    order); the others' words are the image's directions."""
    words = image_words(task)
    if kind == "amounts":
        return lambda text: read_amounts(text, task, words)
    if kind == "directions":
        return lambda text: read_directions(text, axes, words)
    if axis is None:
        raise ValueError("a per-axis reading needs its axis")
    keywords = list(answer_words.items()) if answer_words else image_keywords(words)
    return lambda text: read_axis(text, axis, keywords)
