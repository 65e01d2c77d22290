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


def draw_boxes(image: np.ndarray, boxes: Sequence[Box], color=BOX_RGB, thickness: int = 2,
               labels: bool = True, pad: int = 3) -> np.ndarray:
    """A copy of ``image`` with each box outlined ``pad`` px outside the object."""
    out = np.ascontiguousarray(image).copy()
    h, w = out.shape[:2]
    for b in boxes:
        x0 = int(max(0, np.floor(b.x0) - pad))
        y0 = int(max(0, np.floor(b.y0) - pad))
        x1 = int(min(w - 1, np.ceil(b.x1) + pad - 1))
        y1 = int(min(h - 1, np.ceil(b.y1) + pad - 1))
        cv2.rectangle(out, (x0, y0), (x1, y1), color, thickness)
        if labels:
            text = b.label if b.source == "oracle" and b.score >= 1.0 else f"{b.label} {b.score:.2f}"
            ty = y0 - 6 if y0 >= 16 else min(h - 4, y1 + 14)
            cv2.putText(out, text, (x0, ty), cv2.FONT_HERSHEY_SIMPLEX, 0.4, color, 1, cv2.LINE_AA)
    return out
