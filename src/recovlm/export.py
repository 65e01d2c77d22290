"""``recovlm export RUN_DIR --format qa --out DIR``: a run's task-level trials as failure
question-answer pairs for training failure-reasoning VLMs.

Each trial (a sample of ``lego-pick`` or ``lego-place``, whoever ran it) gives three pairs,
in the shape the failure-reasoning datasets use (one JSON object per line: images, question,
answer, and the labels), every answer from the trial's ground truth, never from a model:

- ``detection``: did the pick (place) succeed, as the reference image shows it should end?
  ``yes`` for a success trial, else ``no``;
- ``analysis``: what went wrong? the failure type's name as the paper writes it (``No
  failure`` for a success);
- ``planning``: which skills recover? a shortest viable plan from the trial's symbolic state
  to its reference (:func:`recovlm.skills.planner.search_plan`), the skills comma-separated.

The two images of each trial (the reference and the observation) are copied into
``DIR/images/<trial>/`` and named relative to ``DIR``, so the folder travels. A repeat of a
trial (``--repeats``) has the same ground truth: each trial is exported once. ``DIR/README.md``
is a dataset card: what made it, its seeds, variation levels and failure types, the licence
of the rendered assets, and how to load it.
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path
from typing import Any

from recovlm.eval.records import is_trial, read_episodes

FORMATS = ("qa",)
QUESTIONS = {
    "detection": "The first image shows how the {phase} should end; the second shows what "
                 "the robot did. Did the {phase} succeed? Answer yes or no.",
    "analysis": "The first image shows how the {phase} should end; the second shows what the "
                "robot did. What went wrong?",
    "planning": "The first image shows how the {phase} should end; the second shows what the "
                "robot did. Which skills, in order, bring it to the first image? Choose from "
                "{skills}.",
}


def trial_records(run: Path) -> list[dict[str, Any]]:
    """The trials of a run folder or of every cell of a sweep, each trial id once."""
    run = Path(run)
    logs = [run / "episodes.jsonl"] if (run / "episodes.jsonl").is_file() else sorted(
        run.glob("*/episodes.jsonl"))
    seen, out = set(), []
    for log in logs:
        for rec in read_episodes(log):
            if is_trial(rec) and rec["trial"] not in seen:
                seen.add(rec["trial"])
                out.append(rec)
    return out


def qa_pairs(rec: dict[str, Any], images: dict[str, str]) -> list[dict[str, Any]]:
    """The three question-answer pairs of one trial, answered from its ground truth."""
    from recovlm.skills.failures import FAILURES, FailureType
    from recovlm.skills.planner import search_plan
    from recovlm.skills.state import ReferenceStructure, SymbolicState

    truth = rec["ground_truth"]
    failure = FailureType(truth["failure_type"])
    phase = "pick" if rec.get("task") == "lego-pick" else "place"
    plan = search_plan(SymbolicState.model_validate(truth["state"]),
                       ReferenceStructure.model_validate(truth["reference"]))
    answers = {"detection": "no" if failure is not FailureType.NONE else "yes",
               "analysis": FAILURES[failure].name,
               "planning": ", ".join(str(c) for c in plan) or "none: nothing to recover"}
    labels = {"trial": rec["trial"], "task": rec.get("task"), "failure_type": failure.value,
              "structure_set": rec.get("structure_set"), "seed": rec.get("seed"),
              "variation": rec.get("variation") or "clean"}
    from recovlm.skills.library import SKILL_NAMES

    skills = ", ".join(SKILL_NAMES.values())
    return [{"images": [images["reference"], images["observation"]], "kind": kind,
             "question": QUESTIONS[kind].format(phase=phase, skills=skills),
             "answer": answers[kind], **labels}
            for kind in ("detection", "analysis", "planning")]


def export_qa(run: Path, out: Path) -> dict[str, Any]:
    """Write ``DIR/qa.jsonl``, the images and the dataset card; returns the card's counts."""
    records = trial_records(run)
    if not records:
        raise ValueError(f"{run} holds no task-level trials (lego-pick, lego-place) to export "
                         "as question-answer pairs")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = []
    for rec in records:
        images = {}
        for name in ("reference", "observation"):
            src = Path((rec.get("images") or {}).get(name, ""))
            if not src.is_file():
                raise FileNotFoundError(f"trial {rec['trial']}: its {name} image {src} is "
                                        "gone (the trial cache was cleared?); rerun the cell "
                                        "to render it again")
            dest = out / "images" / rec["trial"] / src.name
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dest)
            images[name] = str(dest.relative_to(out))
        lines += qa_pairs(rec, images)
    with open(out / "qa.jsonl", "w", encoding="utf-8") as fh:
        for pair in lines:
            fh.write(json.dumps(pair, ensure_ascii=False) + "\n")
    counts = {"trials": len(records), "pairs": len(lines),
              "failure_types": dict(Counter(r["ground_truth"]["failure_type"] for r in records)),
              "seeds": sorted({r.get("seed") for r in records}),
              "variation": sorted({r.get("variation") or "clean" for r in records})}
    (out / "README.md").write_text(dataset_card(run, counts), encoding="utf-8")
    return counts


def dataset_card(run: Path, counts: dict[str, Any]) -> str:
    from recovlm import __version__
    from recovlm.eval.provenance import collect

    prov = collect()
    types = ", ".join(f"{k} ({v})" for k, v in sorted(counts["failure_types"].items()))
    return f"""# recovlm failure QA: {Path(run).name}

Failure question-answer pairs from simulated Lego pick and place trials (recovlm {__version__}),
{counts['pairs']} pairs from {counts['trials']} trials; every answer comes from the trial's
ground truth, never from a model.

- Failure types (trials): {types}
- Trial seeds: {counts['seeds']}; scene variation: {', '.join(counts['variation'])}
- Made by: `recovlm export {run} --format qa` with recovlm {prov['recovlm'].get('version')}
  (commit {prov['recovlm'].get('commit')}), MuJoCo {prov['mujoco']}, rendered by
  {prov['gl'].get('renderer')} ({prov['gl'].get('backend')})
- Questions: detection (yes/no), analysis (the failure type's name as the paper writes it),
  planning (a shortest viable skill plan from the trial's symbolic state)

## Files

- `qa.jsonl`: one object per pair: `images` (the reference, then the observation, paths
  relative to this folder), `kind`, `question`, `answer`, `trial`, `task`, `failure_type`,
  `structure_set`, `seed`, `variation`.
- `images/<trial>/reference.png`, `observation.png`: the rendered views.

## Load

```python
import json
pairs = [json.loads(line) for line in open("qa.jsonl")]
```

or `datasets.load_dataset("json", data_files="qa.jsonl")`.

## Licence

The images are renders of the Kinova Gen3 and Robotiq 2F-85 models shipped in robosuite's
wheel (MIT) and of recovlm's own scene; the pairs are generated data, free to use.
"""
