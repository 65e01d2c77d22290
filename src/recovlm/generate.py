"""``recovlm generate``: labelled failures at scale, as a dataset.

A sweep of the reference policies, written as a config (``DIR/generate.yaml``, so what was
generated is on record and ``--resume`` continues it), then exported:

- every task-level failure type (and the success trials) of both suites, on every structure
  set, at every variation level asked for, over N trial seeds: each trial's label is its
  ground truth and the reference recoverer's plan executed in physics (``recovered``);
- motion episodes of every motion task from N seeded perturbed starts at each level, the
  reference controller's recovery as the trajectory.

The sweep runs on the sweep's executors (worker processes, or Ray with ``--executor ray``),
resumes like one, and lands in ``DIR/runs``; the dataset goes to ``DIR/dataset``
(:mod:`recovlm.export`: ``hf`` or ``qa``).
"""

from __future__ import annotations

from pathlib import Path

import yaml

SUITES = ("lego-pick", "lego-place")


def generate_config(seeds: int, variation: list[str], motion: bool = True,
                    seed: int = 0) -> dict:
    """The sweep config of a generation run."""
    from recovlm.skills.failures import STRUCTURE_SETS
    from recovlm.tasks.registry import task_ids

    groups = [{"name": "failures", "tasks": list(SUITES), "policies": ["reference"],
               "options": {"structure_sets": list(STRUCTURE_SETS)}}]
    if motion:
        groups.append({"name": "motion", "tasks": task_ids(), "policies": ["reference"]})
    return {"name": "generate", "description": "recovlm generate: labelled failures",
            "episodes": seeds, "seed": seed, "save_frames": True,
            "groups": [{**g, "variation": list(variation)} for g in groups]}


def write_config(out: Path, seeds: int, variation: list[str], motion: bool = True,
                 seed: int = 0) -> Path:
    """``DIR/generate.yaml``; a resumed run must ask for the same (a clear error if not)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "generate.yaml"
    text = yaml.safe_dump(generate_config(seeds, variation, motion, seed), sort_keys=False)
    if path.is_file() and path.read_text(encoding="utf-8") != text:
        raise ValueError(f"{path} asked for another generation (seeds, levels or tasks); "
                         "choose another --out, or remove the folder")
    path.write_text(text, encoding="utf-8")
    return path
