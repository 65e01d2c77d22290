"""The ceiling of the words: the literal answerer (``literal:``) on every motion task.

Usage: python benchmarks/bench_literal_ceiling.py [--episodes 10] [--seed 2026]
       [--strategies full,decomposed] [--tasks ...] [--out FILE]   (Markdown for docs/benchmarks.md)

The literal answerer reads only the pixels it is sent and the words of each query (see
``recovlm.vlm.literal``): its score is what a perfect perceiver that trusts the prompt
reaches. It runs the real policy, prompts and episode loop; the geometric ceiling (what a
perfect controller reaches under the shrinking-step protocol) is printed beside it. The
default seed is one nobody tuned on.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import recovlm  # noqa: F401  (GL backend before mujoco)
from recovlm.eval.runner import episode_seeds, run_episode
from recovlm.eval.stats import summarize_metric
from recovlm.policies.vlm_policy import VLMPolicy
from recovlm.prompting import PRESETS, visual_elements_for
from recovlm.tasks.registry import make_task
from recovlm.vlm.literal import LiteralClient

TASKS = ("target-reach", "lego-assembly", "rotation", "grasp-1d", "grasp-2d", "grasp-3d")
METRIC = {"target-reach": "coverage", "lego-assembly": "final_distance_m",
          "rotation": "final_angle_error_deg", "grasp-1d": "success", "grasp-2d": "success",
          "grasp-3d": "success"}
BAR = {"target-reach": ">= 0.95", "lego-assembly": "<= 0.002 m", "rotation": "<= 3 deg",
       "grasp-1d": ">= 0.9", "grasp-2d": ">= 0.9", "grasp-3d": ">= 0.9"}


def run(task_id: str, strategy: str, episodes: int, seed: int) -> dict:
    spec = PRESETS[strategy]
    task = make_task(task_id, key_visual_elements=visual_elements_for(spec, task_id))
    policy = VLMPolicy(LiteralClient(), spec, task)
    t0 = time.perf_counter()
    try:
        eps = [run_episode(task, policy, s) for s in episode_seeds(seed, episodes)]
    finally:
        task.close()
    m = METRIC[task_id]
    s = summarize_metric(m, [e["metrics"][m] for e in eps])
    extra = ""
    if task_id == "target-reach":
        px = summarize_metric("pixel_distance", [e["metrics"]["pixel_distance"] for e in eps])
        extra = f", {px['mean']:.1f} px"
    return {"task": task_id, "strategy": strategy, "metric": m, "mean": s["mean"],
            "ci95": s["ci95"], "extra": extra, "ceiling": eps[0]["ceiling"].get(m),
            "parse_failures": sum(e["parse_failures"] for e in eps),
            "seconds": time.perf_counter() - t0, "n": len(eps)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--strategies", default="full,decomposed")
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    lines = [f"`{' '.join(['python', *sys.argv])}` on {platform.node()} "
             f"({os.cpu_count()} cores, {platform.python_version()}), {a.episodes} episodes "
             f"from run seed {a.seed}:", "",
             "| task | strategy | metric | literal answerer (95% CI) | bar | geometric ceiling "
             "| parse failures | time (s) |", "|---|---|---|---|---|---|---|---|"]
    for task_id in a.tasks.split(","):
        for strategy in a.strategies.split(","):
            r = run(task_id, strategy, a.episodes, a.seed)
            lo, hi = r["ci95"]
            lines.append(f"| {task_id} | {strategy} | {r['metric']} | {r['mean']:.4g} "
                         f"[{lo:.3g}, {hi:.3g}]{r['extra']} | {BAR[task_id]} | "
                         f"{r['ceiling']:.4g} | {r['parse_failures']} | {r['seconds']:.0f} |")
            print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if a.out:
        a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
