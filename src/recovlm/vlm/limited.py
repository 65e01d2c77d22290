"""The perception-limited literal answerer (spec ``literal-limited:``): a FIXTURE whose best
prompt is known, so that an optimizer (``recovlm optimize``) can be tested offline.

It is the literal answerer (:mod:`recovlm.vlm.literal`: answers from the pixels and the words
only, never from simulator state) with four planted limits, each a rule of the pixels or the
words it was sent:

1. **Small markers are invisible.** A blob of a marker colour (red or yellow) smaller
   than ``min_blob_px`` pixels *in the image as sent* is not seen (a marker too small, an
   image too small for the marker, or one mostly hidden by the arm or the tool), and it
   never falls back to "X marks the centre of Y" (the literal answerer's stand-in rule): it
   cannot tell, and does not move.
2. **Unmarked regions are misjudged.** The centre of a thing named an *area* (target-reach's
   green goal area, the target when the key visual elements are off) is read
   ``area_bias_px`` pixels off, to the lower right: the marker on its centre is what fixes it.
3. **Directions are confused unless the wording is relative.** When no text of the
   conversation asks for the *relative* position (or orientation), a move is answered with
   its opposite for ``flip_percent`` percent of the queries (a hash of the question and the
   image decides which, so a cached answer is the answer it would give again).
4. **One axis per query.** A query that asks about several axes at once gets a reading of
   the first one only; the others are answered ``aligned`` (so decomposing the axes helps).

Its answers report token usage as OpenAI's image-tile rule and the text length would give
(4 characters a token, 85 tokens an image at ``detail=low``, else 85 + 170 per 512-px tile)
and a cost at ``FIXTURE_PRICES`` (USD per million tokens): notional numbers that give a cost
objective a shape, labelled ``fixture`` everywhere. Nothing of this is a result about a model.

As a reflection model (gepa's, for ``recovlm optimize``) it is a rule, not a writer: where
the feedback says a move made the metric worse it adds one sentence that asks for the
relative position (:data:`RELATIVE_RULE`), which is what lifts limit 3.

The planted optimum for target-reach (:func:`planted_optimum`): key visual elements on with
a marker well over ``min_blob_px`` pixels as sent (``marker_scale`` 2.5 or more at the
rendered 640 px, so that enough of it stays in view when the arm passes over it; more at a
smaller ``image_size``), relative wording, axes decomposed. Whether the detector and the
corrector are separate does not matter to it, so the cheaper single query per axis is the
better point of the Pareto front. It has no rule for the other knobs: a crop
(``crop: elements``) keeps every pixel of the named things, so it changes only the tokens;
the grid and the arrows act only through the pixels (a grid line may cut a marker's blob
under ``min_blob_px``; the arrows' legend is yellow, like a yellow marker); temperature,
image detail (tokens only) and the summary wording change nothing. Parameters may be given
in the model part: ``literal-limited:min_blob_px=400,flip_percent=50,area_bias_px=40``.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from typing import Any

import cv2
import numpy as np
from pydantic import BaseModel

from recovlm.perception.color import mask
from recovlm.vlm._backend import finish_response
from recovlm.vlm.base import ImagePart, Message, Usage, VLMResponse
from recovlm.vlm.literal import LiteralClient, _Option, _Reading, _Thing
from recovlm.vlm.factory import BACKENDS, drop_options

__all__ = ["LimitedLiteralClient", "FIXTURE_PRICES", "DEFAULTS"]

#: notional prices of the fixture's answers (USD per million input, output tokens)
FIXTURE_PRICES = (2.5, 10.0)
MARKER_COLOURS = ("red", "yellow")
#: what tells the fixture a text-only request is gepa's reflection prompt
#: (``prompts/optimize/reflection.txt``), and the rule it proposes
REFLECTION_CUE = "You improve the instructions that a vision-language model reads"
RELATIVE_RULE = ("Before you choose a direction, judge the relative position of the tool to "
                 "the target in the image.")
DEFAULTS: dict[str, int] = {"min_blob_px": 400, "flip_percent": 50, "area_bias_px": 40}


def parse_params(model: str) -> dict[str, int]:
    """``min_blob_px=400,flip_percent=50`` -> a dict; unknown names are an error."""
    params = dict(DEFAULTS)
    for item in filter(None, (t.strip() for t in model.split(","))):
        key, _, value = item.partition("=")
        if key not in DEFAULTS:
            raise ValueError(f"literal-limited: unknown parameter {key!r}; parameters: "
                             f"{', '.join(DEFAULTS)}")
        try:
            params[key] = int(value)
        except ValueError:
            raise ValueError(f"literal-limited: {key} must be an integer, not {value!r}") from None
    return params


def hide_small_blobs(image: np.ndarray, min_px: int) -> np.ndarray:
    """The image as the limited perceiver sees it: blobs of the marker colours (red, yellow)
    smaller than ``min_px`` pixels are painted over with the median colour around them."""
    out = np.ascontiguousarray(image[:, :, :3]).copy()
    for colour in MARKER_COLOURS:
        m = mask(out, colour).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        h, w = m.shape
        for i in range(1, n):
            x, y, bw, bh, area = (int(v) for v in stats[i])
            if area >= min_px:
                continue
            x0, y0, x1, y1 = max(0, x - 4), max(0, y - 4), min(w, x + bw + 4), min(h, y + bh + 4)
            blob = labels[y0:y1, x0:x1] == i
            ring = cv2.dilate(blob.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool) & ~blob
            patch = out[y0:y1, x0:x1]
            if ring.any():
                patch[blob] = np.median(patch[ring], axis=0).astype(out.dtype)
    return out


_SEEN: dict[tuple[str, int], np.ndarray] = {}


def _seen(image: np.ndarray, min_px: int) -> np.ndarray:
    """:func:`hide_small_blobs`, remembered for the last few images (a step sends the same
    frame to several queries)."""
    key = (hashlib.sha1(np.ascontiguousarray(image).tobytes()).hexdigest(), min_px)
    if key not in _SEEN:
        if len(_SEEN) >= 16:
            _SEEN.pop(next(iter(_SEEN)))
        _SEEN[key] = hide_small_blobs(image, min_px)
    return _SEEN[key]


class _LimitedReading(_Reading):
    """A reading with limits 1 and 2: filtered pixels, no stand-ins, biased areas."""

    def __init__(self, messages: list[Message], params: dict[str, int]) -> None:
        super().__init__(messages)
        self.params = params
        self.images = {cam: _seen(img, params["min_blob_px"]) for cam, img in self.images.items()}
        self.stand_ins = {}
        texts = [p for m in messages if m.role in ("user", "system") for p in m.parts
                 if isinstance(p, str)]
        self.relative = any("relative position" in t or "relative orientation" in t
                            for t in texts)

    def find(self, image: np.ndarray, name: str) -> _Thing:
        thing = super().find(image, name)
        if "area" in name.split():
            b = float(self.params["area_bias_px"])
            thing = _Thing(thing.box, thing.center + np.array([b, b]), thing.pieces)
        return thing


class LimitedLiteralClient(LiteralClient):
    """``literal-limited:`` -- the literal answerer with planted limits (module docstring)."""

    def __init__(self, model: str = "", image_detail: str | None = None) -> None:
        super().__init__(model)
        self.params = parse_params(model)
        self.image_detail = image_detail
        self.model = "literal-limited" + (f":{model}" if model else "")
        self.name = f"literal-limited:{model}"

    def complete(self, messages: list[Message], schema: type[BaseModel] | None = None,
                 **params: Any) -> VLMResponse:
        t0 = time.perf_counter()
        if REFLECTION_CUE in _texts(messages) and not _has_image(messages):
            return self._reflect(messages, t0)
        reading = _LimitedReading(messages, self.params)
        self._flip = self._flips(reading, messages)
        if schema is None:
            text = self._free_text(reading)
        else:
            text = json.dumps(self._structured(reading, schema))
        usage = fixture_usage(messages, text, self.image_detail)
        cost = (usage.input_tokens * FIXTURE_PRICES[0]
                + usage.output_tokens * FIXTURE_PRICES[1]) / 1e6
        resp = VLMResponse(text=text, usage=usage, model=self.model, cost_usd=cost,
                           latency_s=time.perf_counter() - t0)
        resp.extra["fixture"] = True
        return finish_response(resp, schema)

    def _reflect(self, messages: list[Message], t0: float) -> VLMResponse:
        """The fixture's reflection rule (it stands in for a reflection model in offline
        tests of gepa): where the feedback says a move made the metric worse, it adds the
        sentence that asks for the relative position, once; otherwise it keeps the text."""
        text = _texts(messages)
        current = text.split("Current instructions:\n```\n", 1)[-1].split("\n```", 1)[0].strip()
        worse = text.count("the move made it worse")
        new = current
        if worse and RELATIVE_RULE not in current:
            new = (current + " " + RELATIVE_RULE).strip()
        answer = f"```\n{new}\n```"
        usage = Usage(len(text) // 4, len(answer) // 4)
        cost = (usage.input_tokens * FIXTURE_PRICES[0] + usage.output_tokens * FIXTURE_PRICES[1]) / 1e6
        resp = VLMResponse(text=answer, usage=usage, model=self.model, cost_usd=cost,
                           latency_s=time.perf_counter() - t0)
        resp.extra["fixture"] = True
        return resp

    def _flips(self, reading: _LimitedReading, messages: list[Message]) -> bool:
        """Limit 3: whether this query's moves are answered backwards."""
        if reading.relative:
            return False
        h = hashlib.sha256(reading.question.encode())
        for img in reading.images.values():
            h.update(np.ascontiguousarray(img[::8, ::8]).tobytes())
        return int(h.hexdigest()[:8], 16) % 100 < self.params["flip_percent"]

    def _decide(self, reading: _Reading, options: list[_Option]) -> tuple[str, str]:
        choice, why = super()._decide(reading, options)
        if not self._flip or choice in ("aligned", "stop"):
            return choice, why
        moves = [o for o in options if o.name not in ("aligned", "stop") and o.name != choice]
        if moves:
            return moves[0].name, why + " (read backwards)"
        return choice, why

    def _structured(self, reading: _Reading, schema: type[BaseModel]) -> dict[str, Any]:
        """Limit 4: of several axes in one query, only the first is read."""
        out = super()._structured(reading, schema)
        keys = [k for k in schema.model_fields if k not in ("analysis", "action", "offset")]
        for key in keys[1:]:
            out[key] = "aligned"
        return out


def _texts(messages: list[Message]) -> str:
    return "\n".join(p for m in messages for p in m.parts if isinstance(p, str))


def _has_image(messages: list[Message]) -> bool:
    return any(isinstance(p, ImagePart) for m in messages for p in m.parts)


def fixture_usage(messages: list[Message], answer: str, detail: str | None) -> Usage:
    """Tokens as OpenAI would count them, roughly: text at 4 characters a token, images by
    the 512-px tile rule (``low``: 85 each)."""
    chars = sum(len(p) for m in messages for p in m.parts if isinstance(p, str))
    tokens = chars // 4
    for m in messages:
        for p in m.parts:
            if isinstance(p, ImagePart):
                tokens += image_tokens(np.shape(p.image)[:2], detail)
    return Usage(tokens, max(1, len(answer) // 4))


def image_tokens(shape: tuple[int, ...], detail: str | None) -> int:
    if detail == "low":
        return 85
    h, w = (float(v) for v in shape[:2])
    f = min(1.0, 2048 / max(h, w))
    h, w = h * f, w * f
    f = min(1.0, 768 / min(h, w))
    return 85 + 170 * math.ceil(w * f / 512) * math.ceil(h * f / 512)


def planted_optimum(strategy: Any, render_side: int = 640) -> bool:
    """Whether a strategy has the settings the fixture's limits reward on target-reach (its
    defaults): the marker shown at 2.5 times its size or more at the rendered 640 px (1.5
    puts it over ``min_blob_px`` as sent, 2.5 keeps enough of it in view when the arm passes
    over it; a smaller image needs it bigger), relative wording (the template's, or the
    instructions' :data:`RELATIVE_RULE`), and the axes decomposed. The marker must also be
    opaque enough to stay red (0.8 or more: at 0.4 it blends into the green area under it and
    is not seen at all)."""
    side = strategy.image_size or render_side
    marker_ok = (strategy.visual_elements and strategy.marker_opacity >= 0.8
                 and strategy.marker_scale * side / render_side >= 2.5)
    relative = (strategy.position_wording == "relative" or "relative position" in
                strategy.instructions)
    return bool(marker_ok and relative and strategy.decompose_axes)


@BACKENDS.register("literal-limited", model_optional=True)
def build(model: str, base_url: str | None, options: dict[str, Any]) -> LimitedLiteralClient:
    """``literal-limited:[PARAMS]``: a fixture; of the model options only the image detail
    (its token count) applies."""
    return LimitedLiteralClient(model, **drop_options(options, "image", "timeout", "retry"))
