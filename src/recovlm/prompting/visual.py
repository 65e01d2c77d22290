"""Overlays drawn on top of the rendered scene, after the task's own markers.

The key visual elements themselves (red tape, red squares, detector boxes) are scene geometry
switched by the task (``key_visual_elements=``); this module only adds 2D annotations that a
strategy asks for: the camera's name on the image when a query sends several images, and
optionally labelled arrows for the action directions, a coordinate grid, a smaller image, and
a crop around the named things (:func:`crop_box`). Drawing never changes the input array.
"""

from __future__ import annotations

import cv2
import numpy as np

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def label_view(image: np.ndarray, text: str) -> np.ndarray:
    """``text`` in white on a dark banner at the top-left corner."""
    out = np.ascontiguousarray(image[:, :, :3]).copy()
    scale = max(0.45, out.shape[1] / 1100)
    thick = max(1, round(scale * 2))
    (w, h), base = cv2.getTextSize(text, _FONT, scale, thick)
    pad = max(4, round(6 * scale))
    cv2.rectangle(out, (0, 0), (w + 2 * pad, h + base + 2 * pad), (20, 20, 20), -1)
    cv2.putText(out, text, (pad, h + pad), _FONT, scale, (255, 255, 255), thick, cv2.LINE_AA)
    return out


def draw_action_arrows(image: np.ndarray, dirs: dict[str, tuple[float, float]]) -> np.ndarray:
    """A small legend in the top-right corner: one labelled arrow per action direction."""
    out = np.ascontiguousarray(image[:, :, :3]).copy()
    size = max(50, min(out.shape[:2]) // 5)
    cx, cy = out.shape[1] - size - 10, size + 10
    cv2.circle(out, (cx, cy), 3, (255, 255, 0), -1)
    scale = max(0.4, size / 180)
    for name, (du, dv) in dirs.items():
        norm = float(np.hypot(du, dv))
        if norm < 1e-6:
            continue
        tip = (int(cx + du / norm * size * 0.7), int(cy + dv / norm * size * 0.7))
        cv2.arrowedLine(out, (cx, cy), tip, (255, 255, 0), 2, cv2.LINE_AA, tipLength=0.25)
        (w, h), _ = cv2.getTextSize(name, _FONT, scale, 1)
        tx = int(cx + du / norm * size * 0.95 - w / 2)
        ty = int(cy + dv / norm * size * 0.95 + h / 2)
        cv2.putText(out, name, (tx, ty), _FONT, scale, (255, 255, 0), 1, cv2.LINE_AA)
    return out


def draw_grid(image: np.ndarray, cells: int) -> np.ndarray:
    """A coordinate grid of ``cells`` x ``cells`` thin white lines, numbered along the top
    and left edges, so a model can name where things are."""
    out = np.ascontiguousarray(image[:, :, :3]).copy()
    h, w = out.shape[:2]
    scale = max(0.35, w / 1600)
    for i in range(1, cells):
        x, y = round(i * w / cells), round(i * h / cells)
        cv2.line(out, (x, 0), (x, h - 1), (235, 235, 235), 1, cv2.LINE_AA)
        cv2.line(out, (0, y), (w - 1, y), (235, 235, 235), 1, cv2.LINE_AA)
        cv2.putText(out, str(i), (x + 2, 12), _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(out, str(i), (2, y - 2), _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def resize_longest(image: np.ndarray, max_side: int) -> np.ndarray:
    """The image with its longest side ``max_side`` pixels (area-averaged, as a camera of
    lower resolution would see it); unchanged when it is already that small."""
    h, w = image.shape[:2]
    if max(h, w) <= max_side:
        return image
    f = max_side / max(h, w)
    return cv2.resize(np.ascontiguousarray(image), (max(1, round(w * f)), max(1, round(h * f))),
                      interpolation=cv2.INTER_AREA)


#: blobs smaller than this (pixels of the rendered frame) are noise to :func:`crop_box`
CROP_MIN_BLOB_PX = 12
#: the smallest crop, as a share of the frame's width and height
CROP_MIN_SHARE = 0.25


def crop_box(image: np.ndarray, colours: "list[str] | tuple[str, ...]", margin: float = 0.1
             ) -> tuple[int, int, int, int] | None:
    """The box ``(x0, y0, x1, y1)`` (pixels, ``x1``/``y1`` exclusive) a crop around the
    things named by ``colours`` keeps, from the image's own pixels only (no simulator state,
    so it works on a real camera's frames as on renders).

    The policy, fixed:

    1. every blob of each colour (the reference perception's HSV ranges,
       :mod:`recovlm.perception.color`) of at least :data:`CROP_MIN_BLOB_PX` pixels is
       included, so a thing's every visible part is in the crop (and a distractor of the
       same colour too: the crop may be larger, it never cuts a named thing);
    2. the union of those boxes is grown by ``margin`` times the frame's shorter side on
       every side;
    3. it is grown about its centre to the frame's aspect ratio, and to at least
       :data:`CROP_MIN_SHARE` of the frame's width and height;
    4. it is shifted to lie inside the frame (never past it), and where it is larger than
       the frame, it is the frame.

    ``None`` (send the frame as it is) when a colour has no blob: a crop that could cut a
    named thing out is not made. The crop is a crop, not a zoom: the pixels are kept as
    rendered (an element covers as many pixels as in the frame), with no rotation or flip,
    so "towards the top of the image", "left of", "the same height as" mean what they mean
    in the full frame."""
    from recovlm.perception.color import blobs

    h, w = image.shape[:2]
    if not colours:
        return None
    boxes = []
    for colour in dict.fromkeys(colours):
        found = blobs(image[:, :, :3], colour, CROP_MIN_BLOB_PX)
        if not found:
            return None
        boxes += [b.bbox for b in found]
    x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
    x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
    pad = margin * min(h, w)
    bw, bh = (x1 - x0) + 2 * pad, (y1 - y0) + 2 * pad
    bw, bh = max(bw, bh * w / h, CROP_MIN_SHARE * w), max(bh, bw * h / w, CROP_MIN_SHARE * h)
    if bw >= w or bh >= h:
        return (0, 0, w, h)
    cw, ch = int(round(bw)), int(round(bh))
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    left = int(round(min(max(cx - cw / 2, 0), w - cw)))
    top = int(round(min(max(cy - ch / 2, 0), h - ch)))
    return (left, top, left + cw, top + ch)


def crop(image: np.ndarray, box: tuple[int, int, int, int] | None) -> np.ndarray:
    """The pixels inside ``box`` (a copy), or the image when ``box`` is ``None``."""
    if box is None:
        return image
    x0, y0, x1, y1 = box
    return np.ascontiguousarray(image[y0:y1, x0:x1])


def annotate(image: np.ndarray, *, label: str | None = None,
             arrows: dict[str, tuple[float, float]] | None = None, grid: int = 0,
             max_side: int = 0, crop_to: tuple[int, int, int, int] | None = None
             ) -> np.ndarray:
    """The image a query sends: the render, cut to ``crop_to`` when that is set, plus the
    overlays asked for (or the render as is), at ``max_side`` pixels when that is set (the
    overlays are drawn after the crop and the resize, so they stay legible and a grid
    covers what is sent)."""
    out = crop(image, crop_to)
    if max_side:
        out = resize_longest(out, max_side)
    if grid:
        out = draw_grid(out, grid)
    if arrows:
        out = draw_action_arrows(out, arrows)
    if label:
        out = label_view(out, label)
    return out
