"""Render docs/img/variation_grid.jpg: the first observation of each motion task at clean, mild
and hard (rows: tasks and cameras; columns: levels), and of one Lego success trial's reference
and observation photos at each level, from the same seeds as `recovlm run --seed 0`.

Usage: python scripts/variation_grid.py [--seed 0] [--out docs/img/variation_grid.jpg]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

import recovlm  # noqa: F401  (GL backend before mujoco)
from recovlm.eval.runner import episode_seeds
from recovlm.tasks.registry import make_task

LEVELS = ("clean", "mild", "hard")
ROWS = (("target-reach", "top"), ("rotation", "top"), ("lego-assembly", "top"),
        ("lego-assembly", "side"), ("grasp-1d", "side"), ("grasp-3d", "top"))
SCALE = 3  # each 640x480 frame shown at 1/3


def _label(img: Image.Image, text: str) -> Image.Image:
    d = ImageDraw.Draw(img)
    d.rectangle([0, 0, 8 + 6 * len(text), 14], fill=(0, 0, 0))
    d.text((4, 2), text, fill=(255, 255, 255))
    return img


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/img/variation_grid.jpg"))
    a = ap.parse_args()
    seed = episode_seeds(a.seed, 1)[0]
    w, h = 640 // SCALE, 480 // SCALE
    tiles: list[list[Image.Image]] = []
    frames: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    for task_id in dict.fromkeys(t for t, _ in ROWS):
        for lv in LEVELS:
            task = make_task(task_id, variation=lv)
            frames[task_id, lv] = task.reset(seed).images
            task.close()
    for task_id, cam in ROWS:
        tiles.append([_label(Image.fromarray(frames[task_id, lv][cam]).resize((w, h)),
                             f"{task_id} {cam} | {lv}") for lv in LEVELS])
    from recovlm.tasklevel.trials import generate_trial
    with tempfile.TemporaryDirectory() as tmp:
        for photo in (0, 1):
            row = []
            for lv in LEVELS:
                t = generate_trial("lego-pick", "single", "none", a.seed, root=Path(tmp), variation=lv)
                path = t.image_paths()[photo]
                row.append(_label(Image.open(path).convert("RGB").resize((w, h)),
                                  f"lego-pick success {'reference' if photo == 0 else 'observation'} | {lv}"))
            tiles.append(row)
    grid = Image.new("RGB", (w * len(LEVELS), h * len(tiles)), (255, 255, 255))
    for r, row in enumerate(tiles):
        for c, img in enumerate(row):
            grid.paste(img, (c * w, r * h))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    grid.save(a.out, quality=88, optimize=True)
    print(f"{a.out}: {grid.width}x{grid.height}")


if __name__ == "__main__":
    main()
