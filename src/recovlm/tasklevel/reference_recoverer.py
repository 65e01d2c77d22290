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
    def _pick(self, ref: np.ndarray, obs: np.ndarray, tc: str) -> Detection:
        mr, mo = color_masks(ref), color_masks(obs)
        h, w = ref.shape[:2]
        n, lab, stats, cents = cv2.connectedComponentsWithStats(mr[tc].astype(np.uint8), 8)
        cand = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] > 150]
        if not cand:
            return Detection(True, "other", f"no {tc} brick in the gripper of the reference image")
        top = min(cand, key=lambda i: stats[i, cv2.CC_STAT_TOP])  # the held brick
        x, y, bw, bh, unit = (int(v) for v in stats[top])
        roi = np.zeros((h, w), bool)
        roi[max(0, y - bh): min(h, y + int(2.6 * bh)), max(0, x - bw // 2): min(w, x + bw + bw // 2)] = True
        mat_top = y + int(2.6 * bh)
        held: list[str] = []
        feats: dict[str, Any] = {"unit_area": unit, "gripper_roi": [x - bw // 2, y - bh, x + bw + bw // 2, mat_top]}
        areas = {}
        for c in COLORS:
            a = int((mo[c] & roi).sum())
            areas[c] = a
            k = int(round(a / unit)) if a > self.MIN_FRACTION * unit else 0
            if a > self.MIN_FRACTION * unit:
                k = max(1, k)
            held += [c] * k
        feats["held_areas"] = areas
        held.sort(key=lambda c: c != tc)
        spare = []
        below = np.zeros((h, w), bool)
        below[mat_top:, :] = True
        for c in COLORS:
            nn, _, st, _ = cv2.connectedComponentsWithStats((mo[c] & below).astype(np.uint8), 8)
            spare += [c] * sum(1 for i in range(1, nn) if st[i, cv2.CC_STAT_AREA] > 0.3 * unit)
        feats["spare"] = spare
        wrong = [c for c in held if c != tc]
        if not held:
            f, why = "fail_to_pick", "the gripper is empty: it closed without a brick"
        elif len(held) == 1 and not wrong:
            f, why = "none", f"the gripper holds exactly one {tc} brick, as in the reference"
        elif len(held) == 1:
            f, why = "pick_wrong_color", f"the gripper holds a {wrong[0]} brick instead of a {tc} one"
        elif wrong:
            f, why = ("pick_multiple_wrong_color",
                      f"the gripper holds {len(held)} bricks ({', '.join(held)}), one not {tc}")
        else:
            f, why = "pick_multiple", f"the gripper holds {len(held)} {tc} bricks instead of one"
        return Detection(f != "none", f, why, held=held, features=feats)

    # ------------------------------------------------------------------ place
    def _place(self, ref: np.ndarray, obs: np.ndarray, tc: str) -> Detection:
        mr, mo = color_masks(ref), color_masks(obs)
        h, w = ref.shape[:2]
        band = int(self.TOP_BAND * h)
        any_ref = np.zeros((h, w), bool)
        for c in COLORS:
            any_ref |= mr[c]
        any_ref[:band] = False
        struct = Region.of(_largest_component(any_ref))
        if struct.area == 0:
            return Detection(True, "other", "no structure in the reference image")
        top_v = struct.bbox[1]
        held_zone = np.zeros((h, w), bool)
        held_zone[band: max(band, top_v - 8)] = True
        struct_zone = np.zeros((h, w), bool)
        struct_zone[max(band, top_v - 8):] = True
        feats: dict[str, Any] = {"structure_bbox": list(struct.bbox)}
        rr = {c: Region.of(mr[c] & struct_zone) for c in COLORS}
        ro = {c: Region.of(mo[c] & struct_zone) for c in COLORS}
        unit = max(rr[tc].area, 1)
        held = [c for c in COLORS if (mo[c] & held_zone).sum() > self.MIN_FRACTION * unit]
        feats["unit_area"] = unit
        feats["ref"] = {c: r.as_dict() for c, r in rr.items() if r.area}
        feats["obs"] = {c: r.as_dict() for c, r in ro.items() if r.area}
        feats["held"] = held
        existing = [c for c in COLORS if c != tc and rr[c].area > self.MIN_FRACTION * unit]
        feats["existing"] = existing
        # A brick of another colour where the reference shows the target brick.
        t_zone = cv2.dilate((mr[tc] & struct_zone).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        overlap = {c: int((mo[c] & t_zone).sum()) for c in COLORS if c != tc}
        feats["overlap_with_target"] = {c: a for c, a in overlap.items() if a}
        new = [c for c, a in sorted(overlap.items(), key=lambda kv: -kv[1])
               if a > self.MIN_FRACTION * unit]
        t_ref, t_obs = rr[tc], ro[tc]
        det = Detection(False, "none", "", held=held, features=feats)
        if tc in held and t_obs.area < 0.4 * t_ref.area:
            det.failure_type = "fail_to_place"
            det.reason = f"the {tc} brick is still in the gripper, not on the structure"
        elif new and t_obs.area < 0.4 * t_ref.area:
            det.failure_type = "place_wrong_color"
            det.reason = f"a {new[0]} brick stands where the {tc} brick belongs"
            feats["wrong_color"] = new[0]
        elif t_obs.area < 0.4 * t_ref.area:
            det.failure_type = "other"
            det.reason = f"the {tc} brick is missing from the structure"
        else:
            shift = float(np.hypot(t_obs.u - t_ref.u, t_obs.v - t_ref.v))
            a = _largest_component(mr[tc] & struct_zone)
            b = _largest_component(mo[tc] & struct_zone)
            iou = _aligned_iou(a, b)
            hv_r = cv2.cvtColor(ref, cv2.COLOR_RGB2HSV)[..., 2]
            hv_o = cv2.cvtColor(obs, cv2.COLOR_RGB2HSV)[..., 2]
            d_v = float(hv_o[b].mean() - hv_r[a].mean())  # same light in both images
            d_bright = float((hv_o[b] > 170).mean() - (hv_r[a] > 170).mean())
            feats |= {"shift_px": round(shift, 1), "aligned_iou": round(iou, 3),
                      "delta_value": round(d_v, 1), "delta_bright": round(d_bright, 3),
                      "brick_width_px": t_ref.width}
            # A brick on its side turns its lit, studded top away: its outline changes, or
            # it shows a darker face than the seated brick did.
            moved = shift > 0.45 * t_ref.width
            if moved and iou >= 0.85:
                det.failure_type = "place_wrong_position"
                det.reason = (f"the {tc} brick is seated, but at a different position than "
                              "in the reference")
            elif iou < 0.8 or d_v < -3.0 or d_bright < -0.05:
                det.failure_type = "collapse"
                det.reason = f"the {tc} brick lies tilted, knocked over instead of seated"
            elif moved:
                det.failure_type = "place_wrong_position"
                det.reason = f"the {tc} brick is at a different position than in the reference"
            else:
                det.reason = f"the {tc} brick is seated as in the reference"
        det.detected = det.failure_type != "none"
        return det

    # ------------------------------------------------------------------ planning
    def _plan(self, det: Detection, phase: str, tc: str) -> None:
        spares = [Brick(color=tc), Brick(color=tc)]
        if phase == "pick":
            spare = det.features.get("spare", [])
            pickup = [Brick(color=c) for c in spare] or spares
            if tc not in spare:
                pickup += spares  # blobs touching each other can hide a brick; assume stock
            state = SymbolicState(gripper_location="pickup", held=[Brick(color=c) for c in det.held],
                                  pickup_area=pickup, target_color=tc)
            reference = ReferenceStructure(structure=[], held=[tc])
        else:
            T = Slot(x=0, y=0, level=0)
            existing = [Brick(color=c, slot=Slot(x=10 + i, y=0, level=0))
                        for i, c in enumerate(det.features.get("existing", []))]
            ft = det.failure_type
            extra: list[Brick] = []
            held: list[Brick] = []
            if ft in ("none", "other"):
                extra = [Brick(color=tc, slot=T)] if ft == "none" else []
            elif ft == "fail_to_place":
                held = [Brick(color=tc)]
            elif ft == "place_wrong_color":
                extra = [Brick(color=det.features.get("wrong_color", "red"), slot=T)]
            elif ft == "place_wrong_position":
                extra = [Brick(color=tc, slot=Slot(x=5, y=0, level=0))]
            elif ft == "collapse":
                extra = [Brick(color=tc, slot=T, tilted=True)]
            state = SymbolicState(gripper_location="place", held=held, structure=existing + extra,
                                  pickup_area=spares, target_color=tc, place_slot=T)
            reference = ReferenceStructure(
                structure=[PlacedBrick(color=b.color, slot=b.slot) for b in existing]
                + [PlacedBrick(color=tc, slot=T)], held=[])
        det.state_estimate, det.reference_estimate = state, reference
        try:
            det.plan = [str(c) for c in search_plan(state, reference)]
        except NoPlanError as e:
            det.plan = []
            det.features["plan_error"] = str(e)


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
