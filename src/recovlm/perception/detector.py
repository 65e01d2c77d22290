"""Object detectors that draw the paper's blue bounding box (a key visual element).

The paper ran Detic on the camera image. Here the default is an **oracle**: exact boxes from
MuJoCo's segmentation rendering of the named bodies, so every run is reproducible and offline.
Every box says where it came from (``Box.source``), and tasks log the detector's ``name``, so an
oracle result is never mistaken for a real detector's. :class:`OwlVitDetector` is the adapter
point for a real open-vocabulary detector (OWL-ViT through ``transformers``), loaded from a
local folder only; pick it with :func:`make_detector` (``"owlvit:PATH"``) or the environment
variable ``RECOVLM_DETECTOR``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from recovlm.sim.world import World

__all__ = ["Box", "Detector", "DetectorUnavailableError", "OracleSegmentationDetector",
           "OwlVitDetector", "make_detector"]


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in pixels (x0, y0 inclusive; x1, y1 exclusive) with its label."""

    label: str
    x0: float
    y0: float
    x1: float
    y1: float
    score: float = 1.0
    source: str = "oracle"

    @property
    def center(self) -> np.ndarray:
        return np.array([(self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2])

    @property
    def size(self) -> np.ndarray:
        return np.array([self.x1 - self.x0, self.y1 - self.y0])

    def to_dict(self) -> dict:
        return {k: (round(v, 2) if isinstance(v, float) else v) for k, v in asdict(self).items()}


@runtime_checkable
class Detector(Protocol):
    """``detect(image, names) -> boxes``: find the named objects in an RGB image."""

    name: str

    def detect(self, image: np.ndarray, names: Sequence[str], camera: str | None = None) -> list[Box]: ...


class DetectorUnavailableError(RuntimeError):
    """A detector's model or weights are not available on this machine."""


class OracleSegmentationDetector:
    """Exact boxes of named simulator bodies, from MuJoCo's segmentation rendering.

    ``objects`` maps a detector label (``"water bottle"``) to the body names that make up the
    object. The image argument is not used (the segmentation is rendered from ``camera`` in the
    current state); an object that is fully hidden gets no box, as a real detector would miss it.
    """

    name = "oracle"

    def __init__(self, world: "World", objects: dict[str, Sequence[str]], min_pixels: int = 4):
        self.world = world
        self.min_pixels = min_pixels
        model = world.model
        #: per label, a table over geom id + 1 (0: no geom): is it part of the object?
        self._member: dict[str, np.ndarray] = {}
        for label, bodies in objects.items():
            body_ids = [model.body(b).id for b in bodies]
            member = np.zeros(model.ngeom + 1, dtype=bool)
            member[1:] = np.isin(model.geom_bodyid, body_ids)
            self._member[label] = member

    def detect(self, image: np.ndarray | None, names: Sequence[str], camera: str | None = None) -> list[Box]:
        if camera is None:
            raise ValueError("the oracle detector renders segmentation: pass the camera name")
        unknown = [n for n in names if n not in self._member]
        if unknown:
            raise ValueError(f"oracle detector: unknown objects {unknown}; known {list(self._member)}")
        slots = self.world.render_geom_ids(camera) + 1  # 0: no geom
        boxes = []
        for label in names:
            hit = np.take(self._member[label], slots)
            if np.count_nonzero(hit) < self.min_pixels:
                continue
            rows, cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
            boxes.append(Box(label, float(cols[0]), float(rows[0]), float(cols[-1] + 1),
                             float(rows[-1] + 1), 1.0, self.name))
        return boxes


class OwlVitDetector:
    """OWL-ViT (``transformers``) from a local model folder; it never downloads weights.

    ``path`` must hold a saved ``OwlViTForObjectDetection`` and its processor
    (``save_pretrained``). Construction fails with :class:`DetectorUnavailableError` when the
    folder, its files or ``transformers`` are missing.
    """

    name = "owlvit"

    def __init__(self, path: str | os.PathLike, threshold: float = 0.1, device: str = "cpu"):
        self.path = Path(path).expanduser()
        if not (self.path / "config.json").is_file():
            raise DetectorUnavailableError(
                f"OWL-ViT weights not found in {self.path} (no config.json). Save a model there "
                "with OwlViTForObjectDetection.from_pretrained(...).save_pretrained(PATH) and its "
                "processor likewise; recovlm never downloads detector weights.")
        try:
            import torch  # noqa: F401
            from transformers import OwlViTForObjectDetection, OwlViTProcessor
        except ImportError as err:  # pragma: no cover - depends on the install
            raise DetectorUnavailableError(f"OWL-ViT needs torch and transformers: {err}") from err
        try:
            self.processor = OwlViTProcessor.from_pretrained(self.path, local_files_only=True)
            self.model = OwlViTForObjectDetection.from_pretrained(self.path, local_files_only=True).to(device)
        except (OSError, ValueError) as err:
            raise DetectorUnavailableError(f"cannot load OWL-ViT from {self.path}: {err}") from err
        self.model.eval()
        self.threshold = threshold
        self.device = device

    def detect(self, image: np.ndarray, names: Sequence[str], camera: str | None = None) -> list[Box]:  # pragma: no cover - needs weights
        import torch

        inputs = self.processor(text=[list(names)], images=image, return_tensors="pt").to(self.device)
        with torch.no_grad():
            outputs = self.model(**inputs)
        sizes = torch.tensor([image.shape[:2]])
        result = self.processor.post_process_object_detection(outputs, threshold=self.threshold,
                                                              target_sizes=sizes)[0]
        best: dict[str, Box] = {}
        for score, label, xyxy in zip(result["scores"], result["labels"], result["boxes"]):
            name = names[int(label)]
            x0, y0, x1, y1 = (float(v) for v in xyxy)
            if name not in best or float(score) > best[name].score:
                best[name] = Box(name, x0, y0, x1, y1, float(score), self.name)
        return [best[n] for n in names if n in best]


def make_detector(spec: str | None, world: "World", objects: dict[str, Sequence[str]]) -> Detector:
    """``"oracle"`` (default) or ``"owlvit:PATH"``; ``None`` reads ``RECOVLM_DETECTOR``."""
    spec = spec if spec is not None else os.environ.get("RECOVLM_DETECTOR", "oracle")
    kind, _, arg = spec.partition(":")
    if kind == "oracle":
        return OracleSegmentationDetector(world, objects)
    if kind == "owlvit":
        if not arg:
            raise DetectorUnavailableError("owlvit needs a local model folder: owlvit:PATH")
        return OwlVitDetector(arg)
    raise ValueError(f"unknown detector {spec!r}; use 'oracle' or 'owlvit:PATH'")
