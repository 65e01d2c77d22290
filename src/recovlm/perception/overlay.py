"""Draw detector boxes on camera frames: the paper's blue bounding box, as a switchable overlay.

The box is drawn in a saturated blue that :mod:`recovlm.perception.color` classifies as
``"blue"``, with its label above it (separated by a gap, so the outline stays one blob).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from recovlm.perception.detector import Box

BOX_RGB = (20, 40, 255)
BOX_PAD_PX = 3  # the outline is drawn this far outside the object


def outline(box: Box, shape: tuple[int, ...], pad: int = BOX_PAD_PX) -> tuple[int, int, int, int]:
    """Pixel rows and columns (x0, y0, x1, y1) on which the outline of ``box`` is drawn: the
    centre lines of its left, top, right and bottom sides (a line of thickness 2 also covers
    the pixel on either side)."""
    h, w = shape[:2]
    return (int(max(0, np.floor(box.x0) - pad)), int(max(0, np.floor(box.y0) - pad)),
            int(min(w - 1, np.ceil(box.x1) + pad - 1)), int(min(h - 1, np.ceil(box.y1) + pad - 1)))


def draw_boxes(image: np.ndarray, boxes: Sequence[Box], color=BOX_RGB, thickness: int = 2,
               labels: bool = True, pad: int = BOX_PAD_PX) -> np.ndarray:
    """A copy of ``image`` with each box outlined ``pad`` px outside the object."""
    out = np.ascontiguousarray(image).copy()
    h, w = out.shape[:2]
    for b in boxes:
        x0, y0, x1, y1 = outline(b, out.shape, pad)
        cv2.rectangle(out, (x0, y0), (x1, y1), color, thickness)
        if labels:
            text = b.label if b.source == "oracle" and b.score >= 1.0 else f"{b.label} {b.score:.2f}"
            ty = y0 - 6 if y0 >= 16 else min(h - 4, y1 + 14)
            cv2.putText(out, text, (x0, ty), cv2.FONT_HERSHEY_SIMPLEX, 0.4, color, 1, cv2.LINE_AA)
    return out
