"""The classical task-level recoverer: colour blobs in two images, rules, and a skill search.

No model and no simulator state: it reads only the reference and observation images, the
known brick palette and the task (which colour the robot works with, pick or place), like a
hand-written vision pipeline on a real cell. Steps:

1. HSV masks of each palette colour (the grey plate, tan table, white mat and black gripper
   are rejected by a saturation floor).
2. Pick view: the held brick of the reference image (the highest target-colour blob) fixes
   the gripper region and the pixel area of one held brick; in the observation each colour's
   area in that region, divided by the unit, counts the held bricks. No brick: fail to pick;
   one target brick: success; one other colour: wrong colour; two or more: multiple (with a
   wrong colour when any is not the target colour).
3. Place view: everything coloured in the reference image is the structure; in the
   observation, blobs ending clearly above the structure's top are held. Per colour the
   structure's area and centroid are compared with the reference: the target colour gone
   from the structure and in the hand -> fail to place; gone, with another colour where it
   stood -> wrong colour; the target blob moved sideways with its shape kept ->
   wrong position; its shape changed (a brick knocked on its side shows a side face, not a
   top with studs, so its outline changes aspect) -> collapse.
4. A symbolic state estimate of what was seen (held colours, which brick occupies the build
   position, an extra brick elsewhere, a tilted brick), and the shortest recovery from
   :func:`recovlm.skills.planner.search_plan` towards the estimated reference.

The estimate uses abstract slots (the build position is ``(0, 0, 0)``, other bricks stand
elsewhere) because the plan only depends on those relations, and it assumes the pickup area
still holds spare target bricks when the place view cannot see it.

Honesty note: the thresholds (held-area unit fraction 0.3, shift 0.45 brick widths, aligned
IoU 0.8/0.85, value drop 3, bright-fraction drop 0.05) were set by looking at the generated
trials themselves (all 150 of seeds 0-4, generator v1), so its perfect score there is a fit.
Unchanged, it also scored every trial of the held-out seeds 5-14 and 15-24 (300 per suite);
docs/benchmarks.md (task-level section) has the numbers and the margins: the collapse cues are the
closest (some trials rest on one cue, e.g. a value drop of 4.3 against the threshold 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image

from recovlm.skills.grading import CaseSummary
from recovlm.skills.planner import NoPlanError, search_plan
from recovlm.skills.state import Brick, PlacedBrick, ReferenceStructure, Slot, SymbolicState
from recovlm.vlm.options import ModelOptions

from .recoverers import RECOVERERS

HSV: dict[str, list[tuple[tuple[int, int, int], tuple[int, int, int]]]] = {
    "red": [((0, 130, 50), (6, 255, 255)), ((172, 130, 50), (180, 255, 255))],
    "orange": [((8, 150, 80), (19, 255, 255))],
    "yellow": [((21, 120, 80), (35, 255, 255))],
    "green": [((45, 100, 40), (85, 255, 255))],
    "blue": [((100, 120, 40), (128, 255, 255))],
    "purple": [((132, 90, 40), (165, 255, 255))],
}
COLORS = tuple(HSV)


def load_rgb(path: Path | str) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"))


def color_masks(image: np.ndarray) -> dict[str, np.ndarray]:
    hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2HSV)
    out = {}
    for c, ranges in HSV.items():
        m = np.zeros(image.shape[:2], np.uint8)
        for lo, hi in ranges:
            m |= cv2.inRange(hsv, np.array(lo), np.array(hi))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        out[c] = m > 0
    return out


@dataclass
class Region:
    """One colour's pixels inside a region: area, centroid, bounding box."""

    area: int = 0
    u: float = float("nan")
    v: float = float("nan")
    bbox: tuple[int, int, int, int] = (0, 0, 0, 0)  # u0, v0, u1, v1

    @classmethod
    def of(cls, mask: np.ndarray) -> "Region":
        vs, us = np.nonzero(mask)
        if len(us) == 0:
            return cls()
        return cls(int(len(us)), float(us.mean()), float(vs.mean()),
                   (int(us.min()), int(vs.min()), int(us.max()) + 1, int(vs.max()) + 1))

    @property
    def width(self) -> int:
        return self.bbox[2] - self.bbox[0]

    @property
    def height(self) -> int:
        return self.bbox[3] - self.bbox[1]

    def as_dict(self) -> dict[str, Any]:
        return {"area": self.area, "u": round(self.u, 1), "v": round(self.v, 1),
                "bbox": list(self.bbox)}


def _largest_component(mask: np.ndarray) -> np.ndarray:
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return lab == k


def _aligned_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks after moving their centroids together."""
    def crop(m: np.ndarray, r: int = 90) -> np.ndarray:
        vs, us = np.nonzero(m)
        if len(vs) == 0:
            return np.zeros((2 * r, 2 * r), bool)
        cv, cu = int(round(vs.mean())), int(round(us.mean()))
        return np.pad(m, r)[cv:cv + 2 * r, cu:cu + 2 * r]
    ca, cb = crop(a), crop(b)
    union = (ca | cb).sum()
    return float((ca & cb).sum() / union) if union else 0.0


@dataclass
class Detection:
    detected: bool
    failure_type: str
    reason: str
    plan: list[str] = field(default_factory=list)
    held: list[str] = field(default_factory=list)
    state_estimate: SymbolicState | None = None
    reference_estimate: ReferenceStructure | None = None
    features: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> CaseSummary:
        return CaseSummary(detected=self.detected, failure_type=self.failure_type,
                           reason=self.reason, plan=self.plan)


class ReferenceRecoverer:
    """Detect, classify and plan from the two images alone (see the module docstring)."""

    name = "reference"
    MIN_FRACTION = 0.3  # of one brick's area, to count a colour as present
    TOP_BAND = 0.12     # place view: the far pickup mat peeks in above this image fraction

    def recover(self, reference: np.ndarray | Path | str, observation: np.ndarray | Path | str,
                phase: str, target_color: str) -> Detection:
        ref = reference if isinstance(reference, np.ndarray) else load_rgb(reference)
        obs = observation if isinstance(observation, np.ndarray) else load_rgb(observation)
        det = (self._pick(ref, obs, target_color) if phase == "pick"
               else self._place(ref, obs, target_color))
        self._plan(det, phase, target_color)
        return det

    # ------------------------------------------------------------------ pick
    def _pick(self, ref: np.ndarray, obs: np.ndarray, target_color: str) -> Detection:
        ref_masks, obs_masks = color_masks(ref), color_masks(obs)
        h, w = ref.shape[:2]
        count, _, stats, _ = cv2.connectedComponentsWithStats(
            ref_masks[target_color].astype(np.uint8), 8)
        blobs = [i for i in range(1, count) if stats[i, cv2.CC_STAT_AREA] > 150]
        if not blobs:
            return Detection(True, "other",
                             f"no {target_color} brick in the gripper of the reference image")
        top = min(blobs, key=lambda i: stats[i, cv2.CC_STAT_TOP])  # the held brick
        x, y, bw, bh, unit = (int(v) for v in stats[top])
        gripper = np.zeros((h, w), bool)
        mat_top = y + int(2.6 * bh)
        gripper[max(0, y - bh): min(h, mat_top), max(0, x - bw // 2): min(w, x + bw + bw // 2)] = True
        features: dict[str, Any] = {"unit_area": unit,
                                    "gripper_roi": [x - bw // 2, y - bh, x + bw + bw // 2, mat_top]}
        held, features["held_areas"] = self._held_colors(obs_masks, gripper, unit)
        held.sort(key=lambda c: c != target_color)
        below = np.zeros((h, w), bool)
        below[mat_top:, :] = True
        spare = []
        for c in COLORS:
            n, _, blob_stats, _ = cv2.connectedComponentsWithStats(
                (obs_masks[c] & below).astype(np.uint8), 8)
            spare += [c] * sum(1 for i in range(1, n) if blob_stats[i, cv2.CC_STAT_AREA] > 0.3 * unit)
        features["spare"] = spare
        failure, why = _pick_verdict(held, target_color)
        return Detection(failure != "none", failure, why, held=held, features=features)

    def _held_colors(self, obs_masks: dict[str, np.ndarray], gripper: np.ndarray, unit: int
                     ) -> tuple[list[str], dict[str, int]]:
        """The bricks in the gripper region, one colour entry per brick (area / one brick's
        area, at least one for a colour covering a fraction of a brick), and each area."""
        held: list[str] = []
        areas = {}
        for c in COLORS:
            area = int((obs_masks[c] & gripper).sum())
            areas[c] = area
            bricks = int(round(area / unit)) if area > self.MIN_FRACTION * unit else 0
            if area > self.MIN_FRACTION * unit:
                bricks = max(1, bricks)
            held += [c] * bricks
        return held, areas

    # ------------------------------------------------------------------ place
    def _place(self, ref: np.ndarray, obs: np.ndarray, target_color: str) -> Detection:
        ref_masks, obs_masks = color_masks(ref), color_masks(obs)
        zones = self._place_zones(ref_masks, ref.shape[:2])
        if zones is None:
            return Detection(True, "other", "no structure in the reference image")
        structure, held_zone, structure_zone = zones
        features: dict[str, Any] = {"structure_bbox": list(structure.bbox)}
        ref_regions = {c: Region.of(ref_masks[c] & structure_zone) for c in COLORS}
        obs_regions = {c: Region.of(obs_masks[c] & structure_zone) for c in COLORS}
        unit = max(ref_regions[target_color].area, 1)
        held = [c for c in COLORS
                if (obs_masks[c] & held_zone).sum() > self.MIN_FRACTION * unit]
        features["unit_area"] = unit
        features["ref"] = {c: r.as_dict() for c, r in ref_regions.items() if r.area}
        features["obs"] = {c: r.as_dict() for c, r in obs_regions.items() if r.area}
        features["held"] = held
        features["existing"] = [c for c in COLORS if c != target_color
                                and ref_regions[c].area > self.MIN_FRACTION * unit]
        # A brick of another colour where the reference shows the target brick.
        target_zone = cv2.dilate((ref_masks[target_color] & structure_zone).astype(np.uint8),
                                 np.ones((5, 5), np.uint8)) > 0
        overlap = {c: int((obs_masks[c] & target_zone).sum()) for c in COLORS if c != target_color}
        features["overlap_with_target"] = {c: a for c, a in overlap.items() if a}
        intruders = [c for c, a in sorted(overlap.items(), key=lambda kv: -kv[1])
                     if a > self.MIN_FRACTION * unit]
        target_ref, target_obs = ref_regions[target_color], obs_regions[target_color]
        det = Detection(False, "none", "", held=held, features=features)
        target_missing = target_obs.area < 0.4 * target_ref.area
        if target_color in held and target_missing:
            det.failure_type = "fail_to_place"
            det.reason = f"the {target_color} brick is still in the gripper, not on the structure"
        elif intruders and target_missing:
            det.failure_type = "place_wrong_color"
            det.reason = f"a {intruders[0]} brick stands where the {target_color} brick belongs"
            features["wrong_color"] = intruders[0]
        elif target_missing:
            det.failure_type = "other"
            det.reason = f"the {target_color} brick is missing from the structure"
        else:
            det.failure_type, det.reason = self._seated_target(
                ref, obs, ref_masks[target_color] & structure_zone,
                obs_masks[target_color] & structure_zone, target_ref, target_obs,
                target_color, features)
        det.detected = det.failure_type != "none"
        return det

    def _place_zones(self, ref_masks: dict[str, np.ndarray], shape: tuple[int, ...]
                     ) -> tuple[Region, np.ndarray, np.ndarray] | None:
        """The structure in the reference (its largest coloured blob below the far pickup
        mat), the band above it where a held brick shows, and the band of the structure;
        None when the reference shows no structure."""
        h, w = shape[:2]
        band = int(self.TOP_BAND * h)
        any_color = np.zeros((h, w), bool)
        for c in COLORS:
            any_color |= ref_masks[c]
        any_color[:band] = False
        structure = Region.of(_largest_component(any_color))
        if structure.area == 0:
            return None
        top_v = structure.bbox[1]
        held_zone = np.zeros((h, w), bool)
        held_zone[band: max(band, top_v - 8)] = True
        structure_zone = np.zeros((h, w), bool)
        structure_zone[max(band, top_v - 8):] = True
        return structure, held_zone, structure_zone

    @staticmethod
    def _seated_target(ref: np.ndarray, obs: np.ndarray, ref_target: np.ndarray,
                       obs_target: np.ndarray, target_ref: Region, target_obs: Region,
                       target_color: str, features: dict[str, Any]) -> tuple[str, str]:
        """The target brick is on the structure: seated where it belongs, seated elsewhere,
        or tilted (collapse). Returns the failure type (``none`` when seated) and why."""
        shift = float(np.hypot(target_obs.u - target_ref.u, target_obs.v - target_ref.v))
        ref_blob = _largest_component(ref_target)
        obs_blob = _largest_component(obs_target)
        iou = _aligned_iou(ref_blob, obs_blob)
        features |= {"shift_px": round(shift, 1), "aligned_iou": round(iou, 3),
                     "brick_width_px": target_ref.width}
        if not (ref_blob.any() and obs_blob.any()):
            # the brick shows nowhere on the structure (it is in the frame, elsewhere): nothing
            # is seated where the reference's brick was, so nothing to compare its faces with
            return "collapse", f"the {target_color} brick is not seated on the structure"
        ref_value = cv2.cvtColor(ref, cv2.COLOR_RGB2HSV)[..., 2]
        obs_value = cv2.cvtColor(obs, cv2.COLOR_RGB2HSV)[..., 2]
        delta_value = float(obs_value[obs_blob].mean() - ref_value[ref_blob].mean())  # same light
        delta_bright = float((obs_value[obs_blob] > 170).mean() - (ref_value[ref_blob] > 170).mean())
        features |= {"delta_value": round(delta_value, 1), "delta_bright": round(delta_bright, 3)}
        # A brick on its side turns its lit, studded top away: its outline changes, or it
        # shows a darker face than the seated brick did.
        moved = shift > 0.45 * target_ref.width
        if moved and iou >= 0.85:
            return "place_wrong_position", (f"the {target_color} brick is seated, but at a "
                                            "different position than in the reference")
        if iou < 0.8 or delta_value < -3.0 or delta_bright < -0.05:
            return "collapse", f"the {target_color} brick lies tilted, knocked over instead of seated"
        if moved:
            return "place_wrong_position", (f"the {target_color} brick is at a different "
                                            "position than in the reference")
        return "none", f"the {target_color} brick is seated as in the reference"

    # ------------------------------------------------------------------ planning
    def _plan(self, det: Detection, phase: str, target_color: str) -> None:
        stock = [Brick(color=target_color), Brick(color=target_color)]
        if phase == "pick":
            spare = det.features.get("spare", [])
            pickup = [Brick(color=c) for c in spare] or stock
            if target_color not in spare:
                pickup += stock  # blobs touching each other can hide a brick; assume stock
            state = SymbolicState(gripper_location="pickup", held=[Brick(color=c) for c in det.held],
                                  pickup_area=pickup, target_color=target_color)
            reference = ReferenceStructure(structure=[], held=[target_color])
        else:
            place_slot = Slot(x=0, y=0, level=0)
            existing = [Brick(color=c, slot=Slot(x=10 + i, y=0, level=0))
                        for i, c in enumerate(det.features.get("existing", []))]
            failure = det.failure_type
            extra: list[Brick] = []
            held: list[Brick] = []
            if failure in ("none", "other"):
                extra = [Brick(color=target_color, slot=place_slot)] if failure == "none" else []
            elif failure == "fail_to_place":
                held = [Brick(color=target_color)]
            elif failure == "place_wrong_color":
                extra = [Brick(color=det.features.get("wrong_color", "red"), slot=place_slot)]
            elif failure == "place_wrong_position":
                extra = [Brick(color=target_color, slot=Slot(x=5, y=0, level=0))]
            elif failure == "collapse":
                extra = [Brick(color=target_color, slot=place_slot, tilted=True)]
            state = SymbolicState(gripper_location="place", held=held, structure=existing + extra,
                                  pickup_area=stock, target_color=target_color, place_slot=place_slot)
            reference = ReferenceStructure(
                structure=[PlacedBrick(color=b.color, slot=b.slot) for b in existing]
                + [PlacedBrick(color=target_color, slot=place_slot)], held=[])
        det.state_estimate, det.reference_estimate = state, reference
        try:
            det.plan = [str(c) for c in search_plan(state, reference)]
        except NoPlanError as err:
            det.plan = []
            det.features["plan_error"] = str(err)


def _pick_verdict(held: list[str], target_color: str) -> tuple[str, str]:
    """The pick failure the held bricks show (``none``: exactly one of the target colour)."""
    wrong = [c for c in held if c != target_color]
    if not held:
        return "fail_to_pick", "the gripper is empty: it closed without a brick"
    if len(held) == 1 and not wrong:
        return "none", f"the gripper holds exactly one {target_color} brick, as in the reference"
    if len(held) == 1:
        return "pick_wrong_color", f"the gripper holds a {wrong[0]} brick instead of a {target_color} one"
    if wrong:
        return ("pick_multiple_wrong_color",
                f"the gripper holds {len(held)} bricks ({', '.join(held)}), one not {target_color}")
    return "pick_multiple", f"the gripper holds {len(held)} {target_color} bricks instead of one"


class ReferencePolicy:
    """:class:`ReferenceRecoverer` behind the suite runner's recoverer interface.

    Its free-text analysis (what the judge grades for A) is the reason sentence its
    detection produced; its closed-set answer (``analysis_closed``) the type it detected. It
    is deterministic, so repeats give the same answers."""

    name = "reference"
    strategy: str | None = None
    model: str | None = None
    closed_set_source = "detection"  # its closed-set answer is the type it detected

    def __init__(self) -> None:
        self.recoverer = ReferenceRecoverer()

    def run_trial(self, trial, repeat: int = 0):  # -> suite.TrialOutcome (late: no cycle)
        from .suite import TrialOutcome

        ref, obs = trial.image_paths()
        det = self.recoverer.recover(ref, obs, trial.phase, trial.target_color)
        extra = {"features": det.features, "held_estimate": det.held,
                 "state_estimate": det.state_estimate.model_dump() if det.state_estimate else None}
        return TrialOutcome(summary=det.summary(), extra=extra, analysis_text=det.reason)


@RECOVERERS.register("reference")
def build(strategy: str | None, model: ModelOptions, replan_rounds: int,
          sampling: str | None, closed_set: bool = True) -> ReferencePolicy:
    """The offline recoverer reads no model options: there is nothing for them to change."""
    return ReferencePolicy()
