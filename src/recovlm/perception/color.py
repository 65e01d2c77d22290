"""Colour segmentation of the key visual elements (red markers and tape, green goal, blue
objects and detector boxes), in HSV with OpenCV.

The reference controller sees only rendered images; this module turns an image into pixel
blobs, which is exactly the information a VLM is asked to reason about.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Hue ranges on OpenCV's 0..180 scale; saturation/value floors reject the table and the arm.
HSV_RANGES: dict[str, list[tuple[tuple[int, int, int], tuple[int, int, int]]]] = {
    "red": [((0, 120, 60), (8, 255, 255)), ((172, 120, 60), (180, 255, 255))],
    "green": [((45, 100, 60), (80, 255, 255))],
    "blue": [((105, 120, 40), (130, 255, 255))],
    "yellow": [((22, 120, 80), (35, 255, 255))],
}


@dataclass(frozen=True)
class Blob:
    """A connected region of one colour: centroid (u, v), pixel area, bounding box."""

    u: float
    v: float
    area: int
    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive)

    @property
    def center(self) -> np.ndarray:
        return np.array([self.u, self.v])


def mask(image: np.ndarray, color: str) -> np.ndarray:
    """Boolean mask of the pixels of a named colour in an RGB uint8 image."""
    if color not in HSV_RANGES:
        raise ValueError(f"unknown colour {color!r}; known: {list(HSV_RANGES)}")
    hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2HSV)
    out = np.zeros(image.shape[:2], dtype=bool)
    for lo, hi in HSV_RANGES[color]:
        out |= cv2.inRange(hsv, np.array(lo), np.array(hi)).astype(bool)
    return out


def blobs(image: np.ndarray, color: str, min_area: int = 15) -> list[Blob]:
    """Connected blobs of a colour, largest first."""
    m = mask(image, color).astype(np.uint8)
    n, _, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
    found = []
    for i in range(1, n):
        x, y, w, h, area = stats[i]
        if area >= min_area:
            found.append(Blob(float(cents[i][0]), float(cents[i][1]), int(area), (int(x), int(y), int(x + w), int(y + h))))
    return sorted(found, key=lambda b: -b.area)


def pieces_of_largest(found: list[Blob], gap: int = 4) -> list[Blob]:
    """The largest blob of ``found`` (largest first, as :func:`blobs` gives them) and those
    within ``gap`` px of its box: one thing that a drawn line cuts into pieces."""
    if not found:
        return []
    a = found[0].bbox
    return [b for b in found if b.bbox[0] <= a[2] + gap and a[0] <= b.bbox[2] + gap
            and b.bbox[1] <= a[3] + gap and a[1] <= b.bbox[3] + gap]


def largest_blob(image: np.ndarray, color: str, min_area: int = 15) -> Blob | None:
    found = blobs(image, color, min_area)
    return found[0] if found else None
