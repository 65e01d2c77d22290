"""Episode wall time per motion task with the reference controller (no model, no frames saved).

Usage: python benchmarks/bench_episode_time.py [--repeats 5] [--out FILE]   (Markdown; paste into docs/benchmarks.md)

Each task is built once (model compile and renderer are not counted), then ``repeats``
episodes run on the CLI's default seeds; the median and range of the episode wall time are
reported with the steps per episode and the metric reached, beside the command and machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import recovlm  # noqa: F401  (GL backend before mujoco)
from recovlm.eval.runner import episode_seeds, run_episode
from recovlm.policies.reference import ReferencePolicy
from recovlm.tasks.registry import make_task

TASKS = ("target-reach", "lego-assembly", "rotation", "grasp-1d", "grasp-2d", "grasp-3d")


def bench(task_id: str, repeats: int) -> dict:
    t0 = time.perf_counter()
    task = make_task(task_id)
    build_s = time.perf_counter() - t0
    try:
        walls, steps, metric = [], [], []
        for seed in episode_seeds(0, repeats):
            t = time.perf_counter()
            ep = run_episode(task, ReferencePolicy(), seed)
            walls.append(time.perf_counter() - t)
            steps.append(ep["n_steps"])
            metric.append(ep["metrics"][task.protocol.metric])
    finally:
        task.close()
    return {"task": task_id, "build_s": build_s, "median_s": statistics.median(walls),
            "min_s": min(walls), "max_s": max(walls), "steps": statistics.mean(steps),
            "metric": task.protocol.metric, "metric_mean": statistics.mean(metric),
            "per_step_s": sum(walls) / max(1, sum(steps))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="write the Markdown here (default: print it)")
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    args = ap.parse_args()
    rows = [bench(t, args.repeats) for t in args.tasks]
    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
               f"Python {platform.python_version()}, MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}")
    lines = [
        "# Episode wall time per motion task (reference controller)",
        "",
        f"Command: `python benchmarks/bench_episode_time.py --repeats {args.repeats}`  ",
        f"Machine: {machine}  ",
        "Episodes on the CLI's default seeds (run seed 0); frames not saved; the task is built once",
        "(build = model compile; the renderer is made in the first episode, hence its higher max).",
        "Times include rendering every observation at 640x480.",
        "",
        "| task | median episode (s) | min-max (s) | steps/episode | s/step | build (s) | metric (mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['task']} | {r['median_s']:.2f} | {r['min_s']:.2f}-{r['max_s']:.2f} | "
                     f"{r['steps']:.1f} | {r['per_step_s']:.3f} | {r['build_s']:.2f} | "
                     f"{r['metric']} = {r['metric_mean']:.4g} |")
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    sys.stdout.write(text)


if __name__ == "__main__":
    main()
