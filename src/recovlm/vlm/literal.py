"""The literal answerer (spec ``literal:``): a model stand-in with perfect eyes that trusts the
prompt, and so measures the *ceiling of the words*.

It answers every query only from the pixels it was sent and the words of the conversation,
never from simulator state:

1. From the words: which thing is the tool and which the target ("the relative position of
   X to Y"), what each option does in which image ("moves X towards the top of the image",
   "turns the gripper counter-clockwise ... in the image"), what ``aligned`` means (which
   points of X and Y are compared, along image rows or columns, to within how much), and the
   true sizes the prompt states ("The water bottle is 4 cm wide.") for a pixel scale.
2. From the pixels: each named thing found by the colour word in its name (the red tape, the
   blue box, the yellow brick...), by HSV colour segmentation; a thing whose name has no
   colour (the scene without key visual elements: "the gripper", "the water bottle") by what
   the words say it looks like ("What you see: The water bottle is pale cyan, with a white
   cap; seen from above it is a white circle on the brown board."): its shade (``SHADES``),
   the parts of other shades joined to it ("with ..."), an alternative clause for a view
   where the first shade is not in sight, and a few cues of place and shape ("on the brown
   ...", "a ... circle", "the lowest ...").
3. It then answers literally: the option that removes the offset it measured, ``aligned`` when
   the offset is within the stated tolerance, in the requested JSON (or, for a free-text
   Failure Detector query, a sentence saying what it measured and which way to move).

Where the words do not let it find a thing (no colour is named, or nothing of that colour is
in the image) it says so in free text and answers a structured query with ``aligned``/
``stop``: a prompt that names a thing a perceiver cannot find earns no credit. If a perfect
perceiver who trusts a prompt fails, the prompt is not true of the images.

It speaks the :class:`~recovlm.vlm.base.VLMClient` protocol, so it runs through the same
policy, cache, logs and report as a real model; its answers cost nothing and are labelled
``literal`` everywhere.
"""

from __future__ import annotations

import math
import json
import re
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from pydantic import BaseModel

from recovlm import numerics
from recovlm.perception.color import HSV_RANGES, Blob, blobs, mask, pieces_of_largest
from recovlm.vlm._backend import finish_response
from recovlm.vlm.base import ImagePart, Message, Usage, VLMResponse
from recovlm.vlm.images import load_image
from recovlm.vlm.factory import BACKENDS, drop_options

__all__ = ["LiteralClient", "LiteralReadError"]

COLOURS = tuple(HSV_RANGES)  # red, green, blue, yellow
_DIRS = {"top": (0.0, -1.0), "bottom": (0.0, 1.0), "left": (-1.0, 0.0), "right": (1.0, 0.0),
         "upper left": (-0.7071, -0.7071), "upper right": (0.7071, -0.7071),
         "lower left": (-0.7071, 0.7071), "lower right": (0.7071, 0.7071)}
_OPTION = re.compile(r'^\s*-\s*"(?P<name>[\w/-]+)":\s*(?P<text>.+)$', re.M)
_MOVES = re.compile(r'towards the (?P<dir>upper left|upper right|lower left|lower right|top|'
                    r'bottom|left|right)(?: of the image| in (?P<where>.+?))?(?:;|$)')
_ALIGNED = re.compile(
    r'(?P<tp>the centre|the left edge|the right edge|the top edge|the bottom edge|'
    r'the midpoint between the two pieces) of (?P<tool>.+?) is (?:at )?(?P<rel>the same height as|'
    r'the same left-right position as|about (?P<gap>[\d.]+) cm (?P<side>left of|right of|above|'
    r'below)) (?P<gp>the centre|the left edge|the right edge|'
    r'the top edge|the bottom edge) of (?P<target>.+?)(?: in (?P<where>the "\w+" image|'
    r'the image))?, to within half a step \((?P<tol>[\d.]+) (?P<unit>cm|mm|degrees)\)')
_PARALLEL = re.compile(r'the line through (?P<tool>.+?) is parallel to the long side of '
                       r'(?P<target>.+?) in the image, to within half a step '
                       r'\((?P<tol>[\d.]+) degrees\)')
_SIZE = re.compile(r'The (?P<what>[\w -]+?) is (?P<n>[\d.]+) cm (?:wide|long)')
_MARKS_CENTRE = re.compile(r'(?:a |the )?(?:small )?(?P<thing>[\w -]+?) marks the centre of '
                           r'(?P<other>the [\w -]+?)[;.,]')
_BOX_AROUND = re.compile(r'(?:draws |is )?(?:a |the )(?P<box>[\w ]*?box) around (?P<thing>the [\w -]+?)'
                         r'(?:[;.,\n]|$)')
_CAMERA_LABEL = re.compile(r'Image \d+: the "(?P<cam>\w+)" camera, (?P<label>[^.]+)\.')
_RELATION = re.compile(r'relative (?:position|orientation) of (?P<tool>.+?) to (?P<target>.+?)'
                       r'(?: along this direction)?(?:,| and |\?)')


class LiteralReadError(ValueError):
    """The words or the pixels do not let a literal reader answer (logged as its answer)."""


#: Shades the words may use for things that carry no key visual element ("The structure is
#: light bluish grey."), as HSV bounds on OpenCV's scale: (hue or None for any, saturation,
#: value). The primaries (red, green, blue, yellow) are the reference perception's own.
SHADES: dict[str, tuple[tuple[int, int] | None, tuple[int, int], tuple[int, int]]] = {
    "light bluish grey": ((95, 130), (6, 60), (60, 235)),
    "pale cyan": ((90, 104), (21, 45), (110, 255)),
    "grey": (None, (0, 12), (90, 190)),
    "white": (None, (0, 12), (215, 255)),
    "black": (None, (0, 60), (8, 70)),  # a black thing on a black (V = 0) background too
    "brown": ((5, 20), (90, 255), (40, 255)),
}
#: shades too common in a scene (a cover's rim, a lit table) to take every blob of them
_COMMON_SHADES = ("grey", "white")
_OPEN = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))
_SHADE_WORDS = r"light bluish grey|pale cyan|grey|white|black|brown|red|green|blue|yellow"
#: "The structure is light bluish grey." / "The fingertips of the gripper are small grey pads"
_LOOKS = re.compile(r"The (?P<what>[\w' -]+?) (?:is|are) (?:a |an |the |two |small |made of )*"
                    rf"(?P<shade>{_SHADE_WORDS})\b")


def _colour(name: str, looks: dict[str, str] | None = None) -> str | None:
    """The colour a name carries ("the red tape") or the words say its thing has."""
    low = name.lower()
    named = [(m.start(), -len(shade), shade) for shade in (*SHADES, *COLOURS)
             for m in re.finditer(rf"\b{shade}\b", low)]
    if named:  # the first colour word of the name ("the yellow block in the blue box")
        return min(named)[2]
    what = _looks_for(name, looks)
    return _LOOKS.match(looks[what]).group("shade") if what else None


def _looks_for(name: str, looks: dict[str, str] | None) -> str | None:
    """The thing of a "The X is/are ..." sentence that ``name`` refers to (longest first)."""
    low = name.lower()
    return next((w for w in sorted(looks or {}, key=len, reverse=True) if w in low), None)


#: per image of a conversation (read-only, see _Reading): its masks and blobs, computed once
#: however many things and questions look for the same colour in it
_MEMOS: dict[int, tuple[weakref.ref, dict]] = {}


def _remember(image: np.ndarray) -> np.ndarray:
    """Make ``image`` read-only and memoize what is read off it while it lives."""
    image.setflags(write=False)
    key = id(image)
    _MEMOS[key] = (weakref.ref(image, lambda _, k=key: _MEMOS.pop(k, None)), {})
    return image


def _memoized(image: np.ndarray, key: tuple, compute: Callable[[], Any]) -> Any:
    """``compute()`` of something read off ``image``, once while a remembered image lives
    (an array result is made read-only: every caller shares it); computed afresh for an
    image that was not remembered."""
    entry = _MEMOS.get(id(image))
    if entry is None or entry[0]() is not image:
        return compute()
    memo = entry[1]
    if key not in memo:
        value = compute()
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
        memo[key] = value
    return memo[key]


def _mask(image: np.ndarray, colour: str) -> np.ndarray:
    return _memoized(image, ("mask", colour), lambda: _compute_mask(image, colour))


def _hsv16(image: np.ndarray) -> np.ndarray:
    return _memoized(image, ("hsv16",), lambda: cv2.cvtColor(
        np.ascontiguousarray(image), cv2.COLOR_RGB2HSV).astype(np.int16))


def _compute_mask(image: np.ndarray, colour: str) -> np.ndarray:
    if colour in HSV_RANGES:
        return mask(image, colour)
    hue, sat, val = SHADES[colour]
    hsv = _hsv16(image)
    m = ((hsv[..., 1] >= sat[0]) & (hsv[..., 1] <= sat[1])
         & (hsv[..., 2] >= val[0]) & (hsv[..., 2] <= val[1]))
    if hue is not None:
        m &= (hsv[..., 0] >= hue[0]) & (hsv[..., 0] <= hue[1])
    return m


def _blobs(image: np.ndarray, colour: str, min_area: int = 3) -> list[Blob]:
    """Connected blobs of a colour, largest first. A shade (grey, white...) is common in a
    scene, so only blobs that could be one object are kept: after thin strokes are opened
    away (a shaded rim, the stripes of a cover), the solid ones (at least half of their
    bounding box) that the image frame does not cut. A blob that is not solid may be two
    things touching through a short neck (a fingertip pad whose corner meets the cover above
    it): its pieces apart from the neck are weighed on their own."""
    return list(_memoized(image, ("blobs", colour, min_area),
                          lambda: _compute_blobs(image, colour, min_area)))


def _compute_blobs(image: np.ndarray, colour: str, min_area: int) -> list[Blob]:
    if colour in HSV_RANGES:
        return blobs(image, colour, min_area=min_area)
    m = cv2.morphologyEx(_mask(image, colour).astype(np.uint8), cv2.MORPH_OPEN, _OPEN)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
    found = []
    for i in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[i])
        box = (x, y, x + bw, y + bh)
        if _could_be_one_thing(box, area, m.shape, colour, min_area):
            found.append(Blob(float(cents[i][0]), float(cents[i][1]), area, box))
        elif colour in _COMMON_SHADES and area >= max(min_area, 30):
            found += _apart_from_necks(labels[y:y + bh, x:x + bw] == i, (x, y), m.shape,
                                       colour, min_area)
    return sorted(found, key=lambda b: -b.area)


def _could_be_one_thing(box: tuple[int, int, int, int], area: int, shape: tuple[int, ...],
                        colour: str, min_area: int) -> bool:
    """Big enough, solid enough for a common shade, and not cut by the image frame."""
    x0, y0, x1, y1 = box
    if area < max(min_area, 30) or (colour in _COMMON_SHADES
                                    and area < 0.5 * (x1 - x0) * (y1 - y0)):
        return False
    return not (x0 == 0 or y0 == 0 or x1 >= shape[1] or y1 >= shape[0])


def _apart_from_necks(part: np.ndarray, origin: tuple[int, int], shape: tuple[int, ...],
                      colour: str, min_area: int) -> list[Blob]:
    """The blobs of an opened blob (``part``: its box, at ``origin`` in the image) that only
    a short neck joins: each piece of the eroded blob grown back within the blob (an opening
    alone joins them again across the neck), kept if it could be one thing."""
    r = _OPEN.shape[0]
    m = cv2.copyMakeBorder(part.astype(np.uint8), r, r, r, r, cv2.BORDER_CONSTANT, value=0)
    n, labels = cv2.connectedComponents(cv2.erode(m, _OPEN), connectivity=8)
    found = []
    for i in range(1, n if n > 2 else 1):
        ys, xs = np.nonzero(cv2.dilate((labels == i).astype(np.uint8), _OPEN) & m)
        xs, ys = xs + origin[0] - r, ys + origin[1] - r
        box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
        if _could_be_one_thing(box, len(xs), shape, colour, min_area):
            found.append(Blob(float(xs.mean()), float(ys.mean()), len(xs), box))
    return found


@dataclass
class _Thing:
    box: tuple[float, float, float, float]  # x0, y0, x1, y1
    center: np.ndarray
    pieces: list[np.ndarray]


def _union(parts) -> tuple[float, float, float, float]:
    """The bounding box of several blobs (a thing seen in pieces)."""
    return (min(p.bbox[0] for p in parts), min(p.bbox[1] for p in parts),
            max(p.bbox[2] for p in parts), max(p.bbox[3] for p in parts))


def _find(image: np.ndarray, name: str, looks: dict[str, str] | None = None) -> _Thing:
    # the name's own colour ("the red tape"), else each clause of what the words say the
    # thing looks like ("pale cyan, with a white cap; seen from above it is a white circle on
    # the brown board"): the first clause whose shade is in view decides, with its cues
    own = _colour(name)
    what = _looks_for(name, looks)
    clauses = [(own, "")] if own else [
        (c, clause) for clause in (looks[what].split(";") if what else [])
        for c in re.findall(_SHADE_WORDS, clause)[:1]]
    if not clauses:
        raise LiteralReadError(f"the words name no colour for {name!r}, so it cannot be found")
    for colour, sentence in clauses:
        found = _blobs(image, colour, min_area=3)
        if found:
            break
    else:
        raise LiteralReadError(f"nothing {clauses[0][0]} ({name}) is visible in the image")
    on = re.search(rf" on the (?P<shade>{_SHADE_WORDS})\b", sentence)
    if on:  # "... a white circle on the brown board": what that shade surrounds
        found = [b for b in found if _surrounded_by(image, b, on.group("shade"))] or found
    if " circle" in sentence:  # "... it is a white circle"
        found = sorted(found, key=lambda x: -_roundness(image, colour, x))
    if "box" in name.split():  # an outline: its own extent
        b = max(found, key=lambda x: (x.bbox[2] - x.bbox[0]) * (x.bbox[3] - x.bbox[1]))
        x0, y0, x1, y1 = b.bbox
        return _Thing((x0, y0, x1, y1), np.array([(x0 + x1) / 2, (y0 + y1) / 2]), [b.center])
    if "tape" in name or "pieces" in name:  # small marks, possibly two
        if "the lowest" in sentence:  # "... the lowest grey parts of ..."
            found = sorted(found, key=lambda x: -x.bbox[3])
        parts = [b for b in found if b.area >= 0.25 * found[0].area][:2]
        x0, y0, x1, y1 = _union(parts)
        if len(parts) == 1 or "midpoint" in name or "pieces" in name:
            centre = np.mean([b.center for b in parts], axis=0)
        else:  # "the red tape" seen as one thing: the largest piece
            centre = found[0].center
            x0, y0, x1, y1 = found[0].bbox
        return _Thing((x0, y0, x1, y1), centre, [b.center for b in parts])
    b = found[0]
    if " with " in sentence:
        return _with_parts(image, b, colour, sentence)
    if "area" in name.split():  # a region the tool may cover (and split): all of its pieces
        parts = [p for p in found if p.area >= 0.05 * found[0].area]
        x0, y0, x1, y1 = _union(parts)
        return _Thing((x0, y0, x1, y1), np.array([(x0 + x1) / 2, (y0 + y1) / 2]), [b.center])
    ys, xs = np.nonzero(_mask(image, colour))
    keep = (xs >= b.bbox[0]) & (xs < b.bbox[2]) & (ys >= b.bbox[1]) & (ys < b.bbox[3])
    centre = np.array([xs[keep].mean(), ys[keep].mean()]) if keep.any() else b.center
    return _Thing(tuple(float(v) for v in b.bbox), centre, [b.center])


def _surrounded_by(image: np.ndarray, blob: Blob, shade: str) -> bool:
    """Most of a thin ring just outside the blob's box is ``shade``."""
    x0, y0, x1, y1 = blob.bbox
    h, w = image.shape[:2]
    pad = max(3, (x1 - x0) // 6)
    X0, Y0, X1, Y1 = max(0, x0 - pad), max(0, y0 - pad), min(w, x1 + pad), min(h, y1 + pad)
    ring = np.ones((Y1 - Y0, X1 - X0), bool)
    ring[y0 - Y0:y1 - Y0, x0 - X0:x1 - X0] = False
    return bool(_mask(image[Y0:Y1, X0:X1], shade)[ring].mean() >= 0.5)


def _roundness(image: np.ndarray, colour: str, blob: Blob) -> float:
    """4 pi area / perimeter^2 of a blob's outline: 1 for a disc, less for anything else."""
    x0, y0, x1, y1 = blob.bbox
    m = cv2.morphologyEx(_mask(image, colour).astype(np.uint8), cv2.MORPH_OPEN, _OPEN)
    contours, _ = cv2.findContours(np.ascontiguousarray(m[y0:y1, x0:x1]), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    if not contours:
        return 0.0
    c = max(contours, key=cv2.contourArea)
    perimeter = cv2.arcLength(c, True)
    return float(4 * np.pi * cv2.contourArea(c) / perimeter ** 2) if perimeter else 0.0


def _with_parts(image: np.ndarray, anchor: Blob, colour: str, sentence: str) -> _Thing:
    """A thing the words describe as one shade *with* parts of others ("The water bottle is
    pale cyan, with a white cap"; "The gripper is black, with grey and white fingers"): its
    blob of the first shade and everything of its shades joined to that blob. Its centre is
    the centre of that extent, unless the image frame cuts it (an arm that comes into view
    from outside), when only the first shade's blob is whole enough to say where it is."""
    shades = list(dict.fromkeys(re.findall(_SHADE_WORDS, sentence.split(" with ", 1)[1])))
    own = _mask(image, colour)
    joined = own.copy()
    for shade in shades:
        joined |= _mask(image, shade)
    _, labels = cv2.connectedComponents(joined.astype(np.uint8), connectivity=8)
    ax0, ay0, ax1, ay1 = anchor.bbox
    inside = labels[ay0:ay1, ax0:ax1][own[ay0:ay1, ax0:ax1]]
    region = np.isin(labels, np.unique(inside[inside > 0]))
    ys, xs = np.nonzero(region)
    box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
    h, w = region.shape
    if box[0] == 0 or box[1] == 0 or box[2] >= w or box[3] >= h:
        ys, xs = np.nonzero(own[ay0:ay1, ax0:ax1])
        centre = np.array([xs.mean() + ax0, ys.mean() + ay0])
    else:
        centre = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
    return _Thing(box, centre, [anchor.center])


def _point(thing: _Thing, which: str) -> np.ndarray:
    x0, y0, x1, y1 = thing.box
    return {"the centre": thing.center, "the midpoint between the two pieces": thing.center,
            "the left edge": np.array([x0, thing.center[1]]),
            "the right edge": np.array([x1, thing.center[1]]),
            "the top edge": np.array([thing.center[0], y0]),
            "the bottom edge": np.array([thing.center[0], y1])}[which]


def _long_side_angle(image: np.ndarray, name: str, within: _Thing | None) -> float:
    colour = _colour(name)
    if colour is None:
        raise LiteralReadError(f"the words name no colour for {name!r}")
    m = mask(image, colour)
    if colour == "yellow":  # the lit top face, not the shaded sides
        hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2HSV)
        m &= hsv[..., 2] > 200
    if within is not None:
        x0, y0, x1, y1 = (int(v) for v in within.box)
        keep = np.zeros_like(m)
        keep[y0:y1, x0:x1] = True
        m &= keep
    pts = np.argwhere(m)[:, ::-1].astype(np.float32)
    if len(pts) < 30:
        raise LiteralReadError(f"{name} is not visible")
    (_, _), (w, h), ang = cv2.minAreaRect(pts)
    d = np.array([np.cos(np.deg2rad(ang)), np.sin(np.deg2rad(ang))])
    if h > w:
        d = np.array([-d[1], d[0]])
    return math.degrees(math.atan2(-d[1], d[0])) % 180.0


def _fold(deg: float) -> float:
    return float((deg + 90.0) % 180.0 - 90.0)


class _Reading:
    """Everything the words of one conversation say, and its images by camera."""

    def __init__(self, messages: list[Message]) -> None:
        self.system = " ".join(p for m in messages if m.role == "system" for p in m.parts
                               if isinstance(p, str))
        users = [m for m in messages if m.role == "user"]
        if not users:
            raise LiteralReadError("no user message")
        self.question = " ".join(p for p in users[-1].parts if isinstance(p, str))
        self.first_question = " ".join(p for p in users[0].parts if isinstance(p, str))
        self.images: dict[str, np.ndarray] = {}
        self.labels: dict[str, str] = {}
        for m in users:
            pending = None
            for p in m.parts:
                if isinstance(p, str):
                    hit = _CAMERA_LABEL.search(p)
                    if hit:
                        pending = hit.group("cam")
                        self.labels[hit.group("label").strip()] = pending
                elif isinstance(p, ImagePart):
                    cam = pending or f"image{len(self.images) + 1}"
                    if cam not in self.images:
                        self.images[cam] = _remember(
                            np.array(load_image(p.image).convert("RGB")))
                    pending = None
        if not self.images:
            raise LiteralReadError("the conversation holds no image")
        rel = _RELATION.search(self.first_question) or _RELATION.search(self.question)
        self.tool = rel.group("tool").strip() if rel else None
        self.target = rel.group("target").strip() if rel else None
        self.sizes = {m.group("what").strip().lower(): float(m.group("n"))
                      for m in _SIZE.finditer(self.system)}
        #: "The structure is light bluish grey.": how to find a thing the names give no
        #: colour (the scene without key visual elements)
        self.looks = {m.group("what").strip().lower(): self.system[m.start():].split(".")[0]
                      for m in _LOOKS.finditer(self.system)}
        #: "a small red square marks the centre of the goal area": where to look for a marker
        #: that is hidden (covered by the tool)
        self.stand_ins = {m.group("thing").strip().lower(): m.group("other").strip()
                          for m in _MARKS_CENTRE.finditer(self.system)}
        #: "an object detector draws a blue box around the water bottle": the box shows the
        #: thing's extent, so the thing is measured by its box
        self.boxes = {m.group("thing").strip().lower().removeprefix("the "): "the " + m.group("box")
                      for m in _BOX_AROUND.finditer(self.system)}

    def find(self, image: np.ndarray, name: str) -> "_Thing":
        """A named thing; if it is not visible and the words say it marks the centre of
        another thing, the centre of that one."""
        try:
            found = _find(image, name, self.looks)
            if not self._partly_hidden(image, name, found):
                return found
            error: LiteralReadError = LiteralReadError(f"{name} is partly hidden")
        except LiteralReadError as err:
            error = err
        for thing, other in self.stand_ins.items():
            if thing in name.lower() or name.lower().removeprefix("the ") in thing:
                found = _find(image, other, self.looks)
                x0, y0, x1, y1 = found.box
                return _Thing(found.box, np.array([(x0 + x1) / 2, (y0 + y1) / 2]), [])
        raise error

    def _partly_hidden(self, image: np.ndarray, name: str, found: "_Thing") -> bool:
        """Narrower than its stated size says (measured against another stated size): a
        sliver of a covered marker, whose centre would mislead."""
        key = name.lower().removeprefix("the ").strip()
        if key not in self.sizes or not self.stand_ins:
            return False
        for what, cm in self.sizes.items():
            if what == key:
                continue
            try:
                other = _find(image, "the " + what, self.looks)
            except LiteralReadError:
                continue
            width = other.box[2] - other.box[0]
            if width > 2:
                expected = self.sizes[key] * width / cm
                return (found.box[2] - found.box[0]) < 0.75 * expected
        return False

    def image_for(self, where: str | None) -> tuple[str, np.ndarray]:
        if where:
            cam = re.search(r'"(\w+)"', where)
            if cam and cam.group(1) in self.images:
                return cam.group(1), self.images[cam.group(1)]
            for label, c in self.labels.items():
                if label in where and c in self.images:
                    return c, self.images[c]
        if len(self.images) == 1 or not where:
            cam = next(iter(self.images))
            return cam, self.images[cam]
        raise LiteralReadError(f"no image matches {where!r}")

    def px_per_cm(self, image: np.ndarray, along: int) -> float:
        """Pixels per cm from a stated size of a thing that is visible."""
        for what, cm in self.sizes.items():
            try:
                thing = _find(image, self.boxes.get(what, "the " + what), self.looks)
            except LiteralReadError:
                continue
            x0, y0, x1, y1 = thing.box
            if x1 - x0 > 2:
                return (x1 - x0) / cm
        raise LiteralReadError("no stated size of a visible thing gives the image scale")


@dataclass
class _Option:
    name: str
    text: str
    direction: np.ndarray | None = None  # image direction of the tool
    where: str | None = None
    turn: float = 0.0  # +1 counter-clockwise in the image


def _options(block: str) -> list[_Option]:
    out = []
    for m in _OPTION.finditer(block):
        opt = _Option(m.group("name"), m.group("text").strip())
        if "counter-clockwise in" in opt.text:
            opt.turn = 1.0
        elif "clockwise in" in opt.text:
            opt.turn = -1.0
        mv = _MOVES.search(opt.text)
        if mv and not opt.turn:
            opt.direction = np.array(_DIRS[mv.group("dir")])
            opt.where = mv.group("where")
        out.append(opt)
    return out


@dataclass
class _Aligned:
    """What an ``aligned`` clause compares in an image, measured: along image axis ``k``
    (0: columns, 1: rows), the target's point and the tool's (at ``target_k``, ``tool_k``),
    the gap the words leave between them ("about 1 cm left of": the tool stops that far
    short, in pixels, signed) and the image's pixels per cm."""

    k: int
    target_k: float
    tool_k: float
    tool: "_Thing"
    gap_px: float
    scale: float

    @classmethod
    def measure(cls, reading: "_Reading", hit: re.Match, image: np.ndarray) -> "_Aligned":
        midpoint = hit.group("tp") == "the midpoint between the two pieces"
        tool = reading.find(image, ("pieces of " if midpoint else "") + hit.group("tool"))
        target = reading.find(image, hit.group("target"))
        rows = hit.group("rel") == "the same height as" or hit.group("side") in ("above", "below")
        k = 1 if rows else 0
        scale = reading.px_per_cm(image, k)
        gap = 0.0
        if hit.group("gap"):
            sign = 1.0 if hit.group("side") in ("left of", "above") else -1.0
            gap = sign * float(hit.group("gap")) * scale
        return cls(k, float(_point(target, hit.group("gp"))[k]),
                   float(_point(tool, hit.group("tp"))[k]), tool, gap, scale)


class LiteralClient:
    """``literal:`` -- answers from the pixels and the words only (see the module docstring)."""

    def __init__(self, model: str = "") -> None:
        self.model = model or "literal"
        self.name = f"literal:{model}" if model else "literal:"

    # -------------------------------------------------------------- protocol
    def complete(self, messages: list[Message], schema: type[BaseModel] | None = None,
                 **params: Any) -> VLMResponse:
        t0 = time.perf_counter()
        reading = _Reading(messages)
        if schema is None:
            text = self._free_text(reading)
        else:
            text = json.dumps(self._structured(reading, schema))
        resp = VLMResponse(text=text, usage=Usage(0, 0), model=self.model, cost_usd=0.0,
                           latency_s=time.perf_counter() - t0)
        return finish_response(resp, schema)

    # -------------------------------------------------------------- answers
    def _decide(self, reading: _Reading, options: list[_Option]) -> tuple[str, str]:
        """(option name, sentence): the literal choice among one axis's options."""
        aligned = next((o for o in options if o.name == "aligned"), None)
        moves = [o for o in options if o.name not in ("aligned", "stop")]
        spec = aligned.text if aligned else ""
        par = _PARALLEL.search(spec)
        if par or any(o.turn for o in moves):
            return self._decide_turn(reading, moves, par)
        hit = _ALIGNED.search(spec)
        if hit is None:
            raise LiteralReadError("the words do not say what 'aligned' means")
        cam, image = reading.image_for(hit.group("where") or (moves[0].where if moves else None))
        m = _Aligned.measure(reading, hit, image)
        rows = m.k == 1
        axis = np.array([0.0, 1.0]) if rows else np.array([1.0, 0.0])
        along, scale = (m.target_k - m.tool_k) - m.gap_px, m.scale
        tol_cm = float(hit.group("tol")) / (10.0 if hit.group("unit") == "mm" else 1.0)
        if abs(along) <= tol_cm * scale:
            return "aligned", (f"{hit.group('tp')} of {hit.group('tool')} is {abs(along):.0f} px "
                               f"({abs(along) / scale:.1f} cm) from {hit.group('gp')} of "
                               f"{hit.group('target')} in the {cam} image: aligned")
        best = max(moves, key=lambda o: numerics.dot(o.direction if o.direction is not None
                                              else np.zeros(2), axis * along))
        return best.name, (f"{hit.group('tool')} is {abs(along):.0f} px ({abs(along) / scale:.1f} "
                           f"cm) {'above' if rows and along > 0 else 'below' if rows else 'left of' if along > 0 else 'right of'} "
                           f"{hit.group('gp')} of {hit.group('target')} in the {cam} image; "
                           f"\"{best.name}\" reduces it")

    def _decide_turn(self, reading: _Reading, moves: list[_Option], par) -> tuple[str, str]:
        if par is None:
            raise LiteralReadError("the words do not say what 'aligned' means for the turn")
        _, image = reading.image_for(None)
        pieces = _find(image, "pieces of " + par.group("tool"), reading.looks)
        if len(pieces.pieces) < 2:
            raise LiteralReadError(f"{par.group('tool')}: two pieces are not visible")
        d = pieces.pieces[0] - pieces.pieces[1]
        tool_angle = math.degrees(math.atan2(-d[1], d[0])) % 180.0
        box = None
        box_name = next((n for n in (reading.target or "",) if "box" in n), None)
        if box_name:
            try:
                box = _find(image, box_name.split(" in ")[-1], reading.looks)
            except LiteralReadError:
                box = None
        target_angle = _long_side_angle(image, par.group("target"), box)
        err = _fold(target_angle - tool_angle)  # + : the tool line must turn counter-clockwise
        if abs(err) <= float(par.group("tol")):
            return "aligned", f"the two lines differ by {abs(err):.1f} degrees: aligned"
        best = max(moves, key=lambda o: o.turn * err)
        return best.name, (f"the line through {par.group('tool')} is {abs(err):.1f} degrees "
                           f"{'clockwise' if err > 0 else 'counter-clockwise'} of the long side; "
                           f"\"{best.name}\" turns it back")

    def _axis_blocks(self, text: str) -> list[tuple[str | None, list[_Option]]]:
        """Per-axis option lists: numbered blocks ("1. up/down ...") or one flat list."""
        blocks = re.split(r"^\s*\d+\.\s+([\w/-]+)[^\n]*:\s*$", text, flags=re.M)
        if len(blocks) > 1:
            return [(blocks[i], _options(blocks[i + 1])) for i in range(1, len(blocks) - 1, 2)]
        return [(None, _options(text))]

    def _free_text(self, reading: _Reading) -> str:
        release = _release_answer(reading)
        if release is not None:
            return release
        sentences = []
        for axis, options in self._axis_blocks(reading.question):
            if not options:
                continue
            try:
                choice, why = self._decide(reading, options)
                sentences.append(f"{axis + ': ' if axis else ''}{why}; answer \"{choice}\".")
            except LiteralReadError as err:
                sentences.append(f"{axis + ': ' if axis else ''}I cannot tell: {err}.")
        return " ".join(sentences) or "I cannot tell from the words which options there are."

    def _structured(self, reading: _Reading, schema: type[BaseModel]) -> dict[str, Any]:
        fields = schema.model_fields
        question = reading.question
        # the options may be in this turn or, for a summary turn, in the first one
        blocks = self._axis_blocks(question)
        if not any(opts for _, opts in blocks):
            blocks = self._axis_blocks(reading.first_question)
        out: dict[str, Any] = {}
        if "choice" in fields:  # PIVOT: numbered candidates drawn on the images
            return {"choice": self._pivot(reading)}
        if {"dx", "dy", "dz"} <= set(fields) or "dyaw_deg" in fields or "amount" in fields:
            raise LiteralReadError("the literal answerer reads discrete options only")
        if "action" in fields:
            options = [o for _, opts in blocks for o in opts]
            if any(o.name == "stop" for o in options):  # one action out of all axes
                out["action"] = self._one_action(reading, blocks)
            else:
                try:
                    out["action"], _ = self._decide(reading, options)
                except LiteralReadError:
                    out["action"] = "aligned"
                if "offset" in fields:
                    out["offset"] = self._offset(reading, options, out["action"])
        else:
            by_key = {(axis or "").replace("/", "_"): opts for axis, opts in blocks}
            for key in fields:
                if key == "analysis":
                    continue
                try:
                    out[key], _ = self._decide(reading, by_key.get(key, []))
                except LiteralReadError:
                    out[key] = "aligned"
        if "analysis" in fields:
            out["analysis"] = self._free_text(reading)[:300]
        return out

    def _pivot(self, reading: _Reading) -> int:
        """The candidate whose circle leaves the tool nearest its goal, over every direction
        the question lists: each goal read as an ``aligned`` definition is (the words say) a
        point of the target in a camera's image; the tool's point there is its centre moved to
        the circle (its edge as far from the centre as it is now). Circles and their numbers
        are read in that camera's ``_candidates`` image."""
        cost: dict[int, float] = {}
        seen: list[set[int]] = []  # the numbers read for each goal (all of them count)
        goals = re.findall(r"^\s*\d+\.\s*[\w/-]+: (.+)$", reading.question, flags=re.M)
        for text in goals:
            hit = _ALIGNED.search(text)
            if hit is None:
                continue
            views = [c for c in reading.images if not c.endswith("_candidates")]
            try:
                cam, clean = reading.image_for(hit.group("where"))
            except LiteralReadError:  # "in the image": the one camera's, as it is
                if len(views) != 1:
                    raise
                cam, clean = views[0], reading.images[views[0]]
            drawn = reading.images.get(f"{cam}_candidates")
            if drawn is None:
                raise LiteralReadError(f"no image of the {cam} camera with the candidates")
            m = _Aligned.measure(reading, hit, clean)
            edge = m.tool_k - float(m.tool.center[m.k])  # the compared point off the centre
            circles = _numbered_circles(drawn)
            seen.append(set(circles))
            for n, centre in circles.items():  # the tool's centre moved to the circle
                along = (m.target_k - (float(centre[m.k]) + edge)) - m.gap_px
                cost[n] = cost.get(n, 0.0) + abs(along) / m.scale
        everywhere = set.intersection(*seen) if seen else set()
        if not everywhere:
            raise LiteralReadError("no numbered candidate read in every image a goal is in")
        return min(everywhere, key=lambda n: (cost[n], n))

    def _one_action(self, reading: _Reading, blocks) -> str:
        """A one-action query (``recovlm_relative``): its words define no tolerance for
        ``stop`` ("has reached the target"), so a literal reader cannot tell when to move and
        stops. That is a finding about those words, reported as is."""
        return "stop"

    def _offset(self, reading: _Reading, options: list[_Option], choice: str) -> str:
        """The ``offset`` field of the one-axis-per-step answers: any misaligned axis is
        called "large", so the round-robin of that rule decides between them."""
        return "small" if choice == "aligned" else "large"


# ------------------------------------------------ the release's words (wording: paper)
#: "... move the blue cube it is holding horizontally (left or right) and vertically (upward or
#: downward) to reach the target location marked by the green box?"
_RELEASE_ASK = re.compile(r"move (?P<tool>the [\w ]+?) it is holding (?P<dirs>[^?]*?)\s*"
                          r"to reach (?P<goal>[^?]+)\?")
#: its rotation: "... in which direction the red marker should move horizontally (left or
#: right) to get closer to the blue detected object?"; its grasps: "... should move
#: horizontally (right for forward or left for backward) to reach the blue bounding box?"
_RELEASE_ASK_MARKER = re.compile(r"in which direction (?P<tool>the [\w ]+?) should move "
                                 r"(?P<dirs>[^?]*?)\s*to (?:get closer to|reach) (?P<goal>[^?]+)\?")
_RELEASE_OPTION = re.compile(r"^\s*-\s*\((?P<word>left|right|upward|downward|forward|backward)\)\s*$",
                             re.M)
#: "(right for forward or left for backward)": the answer word the question gives each side
_RELEASE_SIDE_WORD = re.compile(r"\b(?P<side>left|right|upward|downward) for (?P<word>\w+)")
_COLOUR_THING = re.compile(r"\b(?P<c>red|green|blue|yellow) (?P<n>\w+)")


def _numbered_circles(image: np.ndarray) -> dict[int, np.ndarray]:
    """number -> centre of each magenta circle with a white number in ``image`` (PIVOT's
    candidates): the magenta shapes filled (the number inside is part of its circle), less
    what an opening removes (the thin lines joining them); the number is the digit whose
    rendering matches the white inside."""
    rgb = image[..., :3].astype(int)
    pink = (rgb[..., 0] > 200) & (rgb[..., 2] > 200)  # magenta, white and the blend between
    magenta = (pink & (rgb[..., 1] < 80)).astype(np.uint8)
    white = (pink & (rgb[..., 1] >= 128)).astype(np.uint8)  # the number's strokes
    filled = magenta.copy()
    contours, _ = cv2.findContours(magenta, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    disc = cv2.morphologyEx(filled, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    n_labels, labels, stats, centres = cv2.connectedComponentsWithStats(disc)
    out: dict[int, np.ndarray] = {}
    for i in range(1, n_labels):
        x, y, w, h, area = stats[i]
        if area < 50 or abs(w - h) > 4:  # not one whole circle (two touching, a fragment)
            continue
        cx, cy = centres[i]
        strokes = white[y:y + h, x:x + w] & (labels[y:y + h, x:x + w] == i)
        digit = _read_digit(strokes, (round(cx) - x, round(cy) - y))
        if digit is not None:
            out.setdefault(digit, np.array([cx, cy]))
    return out


def _read_digit(white: np.ndarray, centre: tuple[int, int]) -> int | None:
    """The digit 1-9 whose rendering (PIL's default font, centred on ``centre``) best
    matches ``white``; None when nothing is written there."""
    if white.sum() < 3:
        return None
    h, w = white.shape
    best, score = None, 0.0
    for d in range(1, 10):
        t = _digit_template(d, h, w, centre)
        for dy in (-1, 0, 1):  # the number may sit a pixel off its circle's centroid
            for dx in (-1, 0, 1):
                s = np.roll(np.roll(t, dy, axis=0), dx, axis=1)
                iou = float((s & white).sum()) / (float((s | white).sum()) or 1.0)
                if iou > score:
                    best, score = d, iou
    return best if score > 0.45 else None


_TEMPLATES: dict[tuple[int, int, int, tuple[int, int]], np.ndarray] = {}
DIGIT_PX = 10  # the size PIVOT's numbers are written in (PIL's default font): the reader's font


def _digit_template(d: int, h: int, w: int, centre: tuple[int, int]) -> np.ndarray:
    key = (d, h, w, centre)
    if key not in _TEMPLATES:
        from PIL import Image, ImageDraw, ImageFont

        im = Image.new("L", (w, h), 0)
        ImageDraw.Draw(im).text(centre, str(d), fill=255, anchor="mm",
                                font=ImageFont.load_default(size=DIGIT_PX))
        _TEMPLATES[key] = (np.asarray(im) >= 128).astype(np.uint8)
    return _TEMPLATES[key]


def _release_answer(reading: _Reading) -> str | None:
    """The answer to a question in the release's words, as the release asks for it: the
    direction(s) in parentheses. Its words offer two directions per axis and no "aligned", so a
    literal reader always names one (and so oscillates about the goal). ``None``: not the
    release's words. Its original query asks for metres but states no scale of the image: a
    literal reader cannot give them, and says so (no parentheses: no move)."""
    ask = (_RELEASE_ASK.search(reading.first_question)
           or _RELEASE_ASK_MARKER.search(reading.first_question))
    if ask is None:
        return None
    if "amount in meters" in reading.first_question:
        return ("I cannot tell the amounts: the words give no scale of the image in metres, "
                "so no amount can be read from it.")
    goal = _COLOUR_THING.search(ask.group("goal"))
    if goal is None:
        return "I cannot tell: the words name no colour for the target."
    image = next(iter(reading.images.values()))
    noun = "box" if goal.group("n") == "bounding" else goal.group("n")  # "blue bounding box"
    try:
        tool = _whole(image, ask.group("tool"))
        target = _find(image, f"the {goal.group('c')} {noun}")
    except LiteralReadError as err:
        return f"I cannot tell: {err}."
    dx, dy = target.center - tool
    said_as = {m["side"]: m["word"] for m in _RELEASE_SIDE_WORD.finditer(ask.group("dirs"))}
    words = {side: said_as.get(w, w) for side, w in
             (("horizontal", "right" if dx > 0 else "left"),
              ("vertical", "downward" if dy > 0 else "upward"))}
    offered = set(_RELEASE_OPTION.findall(reading.question))
    if reading.question == reading.first_question:  # the reasoning (or only) query
        sides = [side for side, said in (("horizontal", "horizontally"), ("vertical", "vertically"))
                 if said in ask.group("dirs")]
    else:  # the summary turn: the sides its options offer
        pairs = {"horizontal": {"left", "right"}, "vertical": {"upward", "downward"}}
        sides = [side for side, pair in pairs.items()
                 if (pair | {said_as[w] for w in pair if w in said_as}) & offered]
    if not sides:
        return "I cannot tell which direction is asked for."
    said = " and ".join(f"{abs(dx if s == 'horizontal' else dy):.0f} px "
                        f"{('left of' if dx > 0 else 'right of') if s == 'horizontal' else ('above' if dy > 0 else 'below')}"
                        for s in sides)
    answer = ", ".join(words[s] for s in sides)
    if reading.question != reading.first_question:  # "summarize ... into one of the options"
        return f"({answer})"
    return (f"{ask.group('tool').capitalize()} is {said} the centre of the {goal.group('c')} {noun} in the image, so "
            f"it should move ({answer}).")


def _whole(image: np.ndarray, name: str) -> np.ndarray:
    """The centre of a thing found by the colour of its name, with the pieces a drawn line
    cuts it into (within 4 px of its largest piece) joined."""
    colour = _colour(name)
    if colour is None:
        raise LiteralReadError(f"the words name no colour for {name!r}, so it cannot be found")
    found = _blobs(image, colour, min_area=3)
    if not found:
        raise LiteralReadError(f"nothing {colour} ({name}) is visible in the image")
    x0, y0, x1, y1 = _union(pieces_of_largest(found))
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2])


@BACKENDS.register("literal", model_optional=True)
def build(model: str, base_url: str | None, options: dict[str, Any]) -> LiteralClient:
    """``literal:``: reads the images it is sent at their size; no transport applies."""
    return LiteralClient(model, **drop_options(options, "image", "timeout", "retry",
                                               "image_detail"))
