"""``recovlm export RUN_DIR --format qa|hf --out DIR``: a run's failures as training data.

``hf``: a Hugging Face ``datasets.DatasetDict`` saved with ``save_to_disk`` (load it with
``datasets.load_from_disk(DIR)``), images embedded as ``datasets.Image`` features:

- ``motion``: one row per step of every motion episode: the images the policy decided on (one
  per camera, ``cameras`` names them), the action, the move asked for and the move achieved,
  the model's first answer, the episode's headline metric after its last step, and the
  labels (task, episode, seed, variation, policy, strategy, model);
- ``tasklevel``: one row per trial: the reference and observation images, the failure type,
  whether it is one (the detection ground truth), a shortest viable recovery plan, the
  executed outcome of the run's own plan (``recovered``), variation, seed, structure set.

The run must have saved its frames for the motion rows (``recovlm run`` does by default).

``qa``: failure question-answer pairs for training failure-reasoning VLMs.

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

from recovlm.eval.records import EpisodeRecord, TrialRecord, read_records

FORMATS = ("qa", "hf")
QUESTIONS = {
    "detection": "The first image shows how the {phase} should end; the second shows what "
                 "the robot did. Did the {phase} succeed? Answer yes or no.",
    "analysis": "The first image shows how the {phase} should end; the second shows what the "
                "robot did. What went wrong?",
    "planning": "The first image shows how the {phase} should end; the second shows what the "
                "robot did. Which skills, in order, bring it to the first image? Choose from "
                "{skills}.",
}


def cell_dirs(run: Path) -> list[Path]:
    """The folder itself when it is a run, else the cells of the sweep it holds."""
    run = Path(run)
    if (run / "episodes.jsonl").is_file():
        return [run]
    return sorted(p.parent for p in run.glob("*/episodes.jsonl"))


def trial_records(run: Path) -> list[TrialRecord]:
    """The trials of a run folder or of every cell of a sweep (typed), each trial (at each
    variation level: the same trial id at another level is another scene) once; a trial
    without its ground truth is refused (it was not written by recovlm's suites)."""
    seen, out = set(), []
    for log in (c / "episodes.jsonl" for c in cell_dirs(run)):
        for rec in read_records(log):
            if not isinstance(rec, TrialRecord) or (rec.trial, rec.level) in seen:
                continue
            if rec.ground_truth is None:
                raise ValueError(f"{log}: trial {rec.trial} has no ground_truth to label it")
            seen.add((rec.trial, rec.level))
            out.append(rec)
    return out


def qa_pairs(rec: TrialRecord, images: dict[str, str]) -> list[dict[str, Any]]:
    """The three question-answer pairs of one trial, answered from its ground truth."""
    from recovlm.skills.failures import FAILURES, FailureType

    failure = FailureType(rec.true_type)
    phase = "pick" if rec.task == "lego-pick" else "place"
    answers = {"detection": "no" if failure is not FailureType.NONE else "yes",
               "analysis": FAILURES[failure].name,
               "planning": ", ".join(reference_plan(rec)) or "none: nothing to recover"}
    labels = {"trial": rec.trial, "task": rec.task, "failure_type": failure.value,
              "structure_set": rec.structure_set, "seed": rec.seed, "variation": rec.level}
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
            src = Path(getattr(rec.images, name))
            if not src.is_file():
                raise FileNotFoundError(f"trial {rec.trial}: its {name} image {src} is "
                                        "gone (the trial cache was cleared?); rerun the cell "
                                        "to render it again")
            dest = out / "images" / rec.level / rec.trial / src.name
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dest)
            images[name] = str(dest.relative_to(out))
        lines += qa_pairs(rec, images)
    with open(out / "qa.jsonl", "w", encoding="utf-8") as fh:
        for pair in lines:
            fh.write(json.dumps(pair, ensure_ascii=False) + "\n")
    counts = {"trials": len(records), "pairs": len(lines),
              "failure_types": dict(Counter(r.true_type for r in records)),
              "seeds": sorted({r.seed for r in records if r.seed is not None}),
              "variation": sorted({r.level for r in records})}
    (out / "README.md").write_text(dataset_card(run, counts, "qa"), encoding="utf-8")
    return counts


def reference_plan(rec: TrialRecord) -> list[str]:
    """A shortest viable recovery plan from a trial's ground truth (empty for a success)."""
    from recovlm.skills.planner import search_plan
    from recovlm.skills.state import ReferenceStructure, SymbolicState

    truth = rec.ground_truth
    return [str(c) for c in search_plan(SymbolicState.model_validate(truth.state),
                                        ReferenceStructure.model_validate(truth.reference))]


def _image(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"image {path} is gone: rerun the cell (a motion run needs "
                                "its frames saved; a trial's are in the trial cache)")
    return {"bytes": path.read_bytes(), "path": path.name}


def motion_rows(cell: Path) -> list[dict[str, Any]]:
    """One row per step of each motion episode in ``cell`` (its saved frames embedded)."""
    from recovlm.eval.compare import task_metrics

    rows = []
    for rec in read_records(cell / "episodes.jsonl"):
        if not isinstance(rec, EpisodeRecord) or not rec.start_frames:
            continue
        metric = next(iter(task_metrics(rec.task or "")), None)
        final = rec.metrics.get(metric) if metric else None
        seen = rec.start_frames
        for s in rec.steps:
            answers = [q.answer for q in s.queries if q.answer]
            rows.append({"images": [_image(cell / seen[c]) for c in sorted(seen)],
                         "cameras": sorted(seen), "task": rec.task,
                         "episode": rec.episode, "seed": rec.seed,
                         "step": s.step, "action": s.action or "",
                         "requested": [float(x) for x in s.requested or []],
                         "achieved": [float(x) for x in s.achieved or []],
                         "answer": answers[0] if answers else "",
                         "episode_metric": metric or "",
                         "episode_value": None if final is None else float(final),
                         "variation": rec.level, "policy": rec.policy,
                         "strategy": rec.strategy or "", "model": rec.model or ""})
            seen = s.frames or seen
    return rows


def trial_rows(records: list[TrialRecord]) -> list[dict[str, Any]]:
    rows = []
    for rec in records:
        truth = rec.true_type
        rows.append({"reference": _image(Path(rec.images.reference)),
                     "observation": _image(Path(rec.images.observation)),
                     "task": rec.task, "trial": rec.trial, "failure_type": truth,
                     "is_failure": truth != "none", "reference_plan": reference_plan(rec),
                     "recovered": rec.metrics.get("recovered"), "variation": rec.level,
                     "seed": rec.seed, "structure_set": rec.structure_set})
    return rows


def export_hf(run: Path, out: Path) -> dict[str, Any]:
    """Save the run as a ``datasets.DatasetDict`` (``motion``, ``tasklevel``) in ``out``."""
    try:
        import datasets
    except ImportError:
        raise ValueError("--format hf needs the datasets package: pip install "
                         "'recovlm[export]'") from None
    datasets.disable_progress_bars()
    run = Path(run)
    motion = [row for c in cell_dirs(run) for row in motion_rows(c)]
    trials = trial_rows(trial_records(run))
    if not motion and not trials:
        raise ValueError(f"{run} holds no episodes with saved frames and no task-level trials")
    img = datasets.Image()
    parts = {}
    if motion:
        parts["motion"] = datasets.Dataset.from_list(motion, features=datasets.Features({
            "images": datasets.Sequence(img), "cameras": datasets.Sequence(datasets.Value("string")),
            **{k: datasets.Value(t) for k, t in (
                ("task", "string"), ("episode", "int64"), ("seed", "int64"), ("step", "int64"),
                ("action", "string"), ("answer", "string"), ("episode_metric", "string"),
                ("episode_value", "float64"), ("variation", "string"), ("policy", "string"),
                ("strategy", "string"), ("model", "string"))},
            "requested": datasets.Sequence(datasets.Value("float64")),
            "achieved": datasets.Sequence(datasets.Value("float64"))}))
    if trials:
        parts["tasklevel"] = datasets.Dataset.from_list(trials, features=datasets.Features({
            "reference": img, "observation": img,
            **{k: datasets.Value(t) for k, t in (
                ("task", "string"), ("trial", "string"), ("failure_type", "string"),
                ("is_failure", "bool"), ("recovered", "float64"), ("variation", "string"),
                ("seed", "int64"), ("structure_set", "string"))},
            "reference_plan": datasets.Sequence(datasets.Value("string"))}))
    out = Path(out)
    datasets.DatasetDict(parts).save_to_disk(str(out))
    counts = {"motion_rows": len(motion), "trials": len(trials), "pairs": 0,
              "failure_types": dict(Counter(r["failure_type"] for r in trials)),
              "seeds": sorted({r["seed"] for r in [*motion, *trials] if r["seed"] is not None}),
              "variation": sorted({r["variation"] for r in [*motion, *trials]})}
    (out / "README.md").write_text(dataset_card(run, counts, "hf"), encoding="utf-8")
    return counts


def dataset_card(run: Path, counts: dict[str, Any], kind: str = "qa") -> str:
    """The export's README.md: what made it, what is in it, how to load it, the licence."""
    from recovlm import __version__
    from recovlm.eval.provenance import collect

    prov = collect()
    types = ", ".join(f"{k} ({v})" for k, v in sorted(counts["failure_types"].items())) or "-"
    what = (f"{counts['pairs']} failure question-answer pairs from {counts['trials']} "
            "simulated Lego pick and place trials" if kind == "qa" else
            f"{counts['motion_rows']} motion steps and {counts['trials']} task-level trials")
    return f"""# recovlm failures: {Path(run).name}

{what} (recovlm {__version__}); every label comes from the simulator's ground truth, never
from a model.

- Failure types (trials): {types}
- Seeds: {counts['seeds']}; scene variation: {', '.join(counts['variation'])}
- Made by: `recovlm export {run} --format {kind}` with recovlm {prov['recovlm'].get('version')}
  (commit {prov['recovlm'].get('commit')}), MuJoCo {prov['mujoco']}, rendered by
  {prov['gl'].get('renderer')} ({prov['gl'].get('backend')})

{_CARD_FILES[kind]}

## Licence

The images are renders of the Kinova Gen3 and Robotiq 2F-85 models shipped in robosuite's
wheel (MIT) and of recovlm's own scene; the labels are generated data, free to use.
"""


_CARD_FILES = {
    "qa": """## Files and loading

- `qa.jsonl`: one object per pair: `images` (the reference, then the observation, paths
  relative to this folder), `kind` (detection: yes/no; analysis: the failure type's name as
  the paper writes it; planning: a shortest viable skill plan), `question`, `answer`,
  `trial`, `task`, `failure_type`, `structure_set`, `seed`, `variation`.
- `images/<variation>/<trial>/reference.png`, `observation.png`: the rendered views.

```python
import json
pairs = [json.loads(line) for line in open("qa.jsonl")]
# or: datasets.load_dataset("json", data_files="qa.jsonl")
```""",
    "hf": """## Splits and loading

- `motion`: one row per step: `images` (one per camera, `cameras` names them: what the
  policy decided on), `action`, `requested` and `achieved` moves, `answer` (the model's first),
  `episode_metric` and `episode_value` (after the last step), `task`, `episode`, `seed`,
  `step`, `variation`, `policy`, `strategy`, `model`.
- `tasklevel`: one row per trial: `reference` and `observation` images, `failure_type`,
  `is_failure`, `reference_plan` (a shortest viable recovery), `recovered` (the run's own plan
  executed in physics), `task`, `trial`, `variation`, `seed`, `structure_set`.

```python
import datasets
data = datasets.load_from_disk(".")  # this folder
```""",
}
