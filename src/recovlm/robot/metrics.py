"""Task metrics where no simulator measures them: from the images, or from the operator.

On a real arm nobody knows the cube's pose to the millimetre, so a run through a robot that
reports no metrics gets them one of two ways:

- **from the images** (:func:`image_metrics`), by the reference perception the task spec names
  (``perception:``) where one can measure the metric: target-reach's ``coverage`` (the share
  of the blue cube's box inside the green goal area's box in the top view) and
  ``pixel_distance`` (cube centre to the goal area's centre). They are image-plane
  measures: with a camera looking straight down they are the paper's; at a slant they are an
  approximation, and the episode log says ``metrics_source: images``;
- **from the operator** (:func:`grade_run`, ``recovlm grade RUN``): one question per episode
  for the task's metric (e.g. grasp ``success``: y/n), written into the episode's record
  (``metrics_source: operator``) and the run's ``summary.json``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from recovlm import numerics

ImageMetricFn = Callable[[dict[str, np.ndarray]], dict[str, float]]
_IMAGE_METRICS: dict[str, ImageMetricFn] = {}


def image_metric(*names: str) -> Callable[[ImageMetricFn], ImageMetricFn]:
    def register(fn: ImageMetricFn) -> ImageMetricFn:
        for name in names:
            _IMAGE_METRICS[name] = fn
        return fn

    return register


def image_metrics(perception: str | None, images: dict[str, np.ndarray]) -> dict[str, float]:
    """The metrics the named perception can read from ``images``; ``{}`` if none applies or
    a key element is not in view (the metric is then the operator's to give)."""
    fn = _IMAGE_METRICS.get(perception or "")
    if fn is None:
        return {}
    try:
        return fn(images)
    except (KeyError, LookupError):
        return {}


@image_metric("target-reach", "target-reach-wide")
def _target_reach(images: dict[str, np.ndarray]) -> dict[str, float]:
    from recovlm.perception.color import largest_blob

    image = images["top"]
    goal = largest_blob(image, "green", min_area=200)
    cube = largest_blob(image, "blue", min_area=20)
    if goal is None or cube is None:
        return {}
    gx0, gy0, gx1, gy1 = goal.bbox
    cx0, cy0, cx1, cy1 = cube.bbox
    inter = max(0, min(gx1, cx1) - max(gx0, cx0)) * max(0, min(gy1, cy1) - max(gy0, cy0))
    area = max(1, (cx1 - cx0) * (cy1 - cy0))
    # the goal area's box centre, not the red marker's: the cube hides part of the marker
    # as it arrives, which would pull the marker's blob centre away from the true centre
    centre = np.array([(gx0 + gx1) / 2, (gy0 + gy1) / 2])
    return {"coverage": float(min(1.0, inter / area)),
            "pixel_distance": numerics.norm(np.asarray(cube.center) - centre)}


# ----------------------------------------------------------------------- operator grading
class GradeError(ValueError):
    """A run that cannot be graded (no log, unknown metric): one line saying why."""


def parse_grade(metric: str, text: str) -> float:
    """An operator's answer for ``metric`` as a number; ``success``-like metrics take y/n."""
    t = text.strip().lower()
    if metric in ("success", "knocked_over") or metric.endswith("_rate"):
        if t in ("y", "yes", "1", "true"):
            return 1.0
        if t in ("n", "no", "0", "false"):
            return 0.0
        raise ValueError(f"{metric}: answer y or n, not {text!r}")
    try:
        value = float(t)
    except ValueError:
        raise ValueError(f"{metric}: answer a number, not {text!r}") from None
    if not np.isfinite(value):
        raise ValueError(f"{metric}: answer a finite number, not {text!r}")
    if metric == "coverage" and not 0.0 <= value <= 1.0:
        raise ValueError("coverage: a share between 0 and 1")
    return value


def grade_run(run: Path, ask: Callable[[str], str], say: Callable[[str], None],
              metric: str | None = None, regrade: bool = False) -> dict[str, Any]:
    """Ask ``ask(question)`` once per episode of ``run`` that lacks the task's metric (all
    of them with ``regrade``), record the answers, rewrite the log and the summary. A bad
    answer is asked again. Returns the new summary."""
    from recovlm.eval.records import dumps, read_episodes, write_json_atomic
    from recovlm.eval.runner import summarize

    log = Path(run) / "episodes.jsonl"
    if not log.is_file():
        raise GradeError(f"{run} has no episodes.jsonl (a folder written by recovlm run)")
    episodes = read_episodes(log)
    if not episodes or "episode" not in episodes[0]:
        raise GradeError(f"{log} holds no motion episodes to grade")
    name = metric or _task_metric(episodes[0]["task"])
    if not name:
        raise GradeError(f"task {episodes[0]['task']} names no metric; pass --metric NAME")
    for ep in episodes:
        if name in ep.get("metrics", {}) and not regrade:
            continue
        frames = ep["steps"][-1].get("frames") if ep.get("steps") else ep.get("start_frames")
        say(f"episode {ep['episode']} (seed {ep['seed']}, {ep.get('n_steps', 0)} steps"
            + (f"; last frames: {', '.join((frames or {}).values())}" if frames else "") + ")")
        while True:
            try:
                value = parse_grade(name, ask(f"{name} for episode {ep['episode']}"))
                break
            except ValueError as err:
                say(str(err))
        ep.setdefault("metrics", {})[name] = value
        ep["metrics_source"] = "operator"
    tmp = log.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(dumps(ep) + "\n" for ep in episodes))
    tmp.replace(log)
    old = {}
    summary_path = Path(run) / "summary.json"
    if summary_path.is_file():
        import json

        old = json.loads(summary_path.read_text())
    meta = {k: old.get(k, episodes[0].get(k)) for k in ("task", "policy", "strategy", "model",
                                                         "seed")}
    summary = summarize(sorted(episodes, key=lambda e: e["episode"]), meta)
    write_json_atomic(summary_path, summary)
    return summary


def _task_metric(task: str) -> str | None:
    from recovlm.tasks.registry import UnknownTaskError, get_task_class

    try:
        return get_task_class(task).protocol.metric or None
    except UnknownTaskError:
        return None
